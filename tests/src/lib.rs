//! Test support: the linear added-mass model participants and helpers that start real
//! processes, watch them and read their outputs.

pub mod harness;
pub mod model;
