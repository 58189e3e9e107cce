//! Structure solver of the SPH–FEM co-simulation: linear Timoshenko beams (2D and 3D, one
//! generic implementation), Newmark / HHT-α time integration in a Newton–Raphson loop, and
//! the fictitious particles that represent the beams in the fluid (paper eqs. 25–40).
//!
//! * [`element`]: the 2-node element (one-point shear integration, MacNeal correction,
//!   plate option, consistent or lumped mass);
//! * [`model`]: nodes, supports, assembled K and M, scene loads, the internal force and
//!   tangent of the co-rotational option (`corotational.rs`, 2D large rotations);
//! * [`dynamics`]: the time stepper and the static solution;
//! * [`particles`]: the fictitious particles and the beam ↔ particle mappings;
//! * [`participant`]: [`StructureSolver`], the [`protocol::StructureHandler`] and the
//!   standalone mode, with the output files `probes.csv` and `structure-summary.json`.
//!
//! Units are SI; in 2D forces, masses and volumes are per unit depth (1 m).

mod corotational;
pub mod dimension;
pub mod dynamics;
pub mod element;
pub mod error;
mod linear;
pub mod model;
pub mod participant;
pub mod particles;

pub use dynamics::{Parameters, State, StepReport, TimeStepper};
pub use error::StructureError;
pub use model::BeamModel;
pub use participant::{StaticLoad, StaticSolution, StructureSolver};
pub use particles::FictitiousParticles;
