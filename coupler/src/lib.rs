//! The coupler: drives block Gauss–Seidel iterations between the fluid and the structure
//! participants over the `protocol` crate, with pluggable accelerators
//! ([`accelerator::Accelerator`]) and convergence measures ([`convergence::Measure`]).

pub mod accelerator;
pub mod convergence;
pub mod output;
pub mod scheme;
pub mod stability;
pub mod vector;
