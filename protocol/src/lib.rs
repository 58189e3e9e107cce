//! The contract between the coupler and the two solvers of the SPH–FEM co-simulation.
//!
//! * [`scene`]: the scene-file schema, parsed once for every process.
//!
//! Units are SI throughout (m, kg, s, N, Pa). In 2D, extensive quantities (forces,
//! volumes, masses) are per unit depth of 1 m.

pub mod scene;
pub mod handler;

pub use handler::{FluidHandler, Geometry, HandlerError, StepInfo, StructureHandler, FLAG_FREE_SIDE};
