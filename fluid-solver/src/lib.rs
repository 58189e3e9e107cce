//! Incompressible SPH with SPH(2) operators and fictitious-domain particles: the fluid side
//! of the partitioned SPH–FEM co-simulation (Omura et al., eqs. 16–24 and 36).
//!
//! * [`particles`]: the particle set (fluid, wall, fictitious) as structure-of-arrays.
//! * [`neighbours`]: uniform-grid neighbour search into CSR lists.
//! * [`operators`]: SPH(2) gradient/Laplacian weights with a first-order fallback.
//!
//! One generic implementation serves 2D and 3D (`const D: usize`). Units are SI; in 2D
//! extensive quantities are per unit depth.

// Loops over the dimension index `a` read naturally in the formulas; keep them.
#![allow(clippy::needless_range_loop)]

pub mod allocator;
pub mod declaration;
pub mod error;
pub mod kernel;
pub mod neighbours;
pub mod operators;
pub mod output;
pub mod participant;
pub mod particles;
pub mod pressure;
pub mod probes;
pub mod safety;
pub mod setup;
pub mod solver;
pub mod stability;
pub mod stages;
pub mod timing;

pub use error::FluidError;
