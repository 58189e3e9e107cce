//! The errors of the structure solver.

use std::path::PathBuf;

/// Everything that can go wrong in building or running the structure model.
#[derive(Debug, thiserror::Error)]
pub enum StructureError {
    /// The scene describes something this solver cannot build.
    #[error("invalid structure input at `{key}`: {message}")]
    Input { key: String, message: String },
    /// A system matrix is singular or not positive definite (e.g. a beam without enough
    /// supports in a static solve).
    #[error("{matrix} is singular or not positive definite (pivot {pivot}); {hint}")]
    Singular {
        matrix: &'static str,
        pivot: usize,
        hint: &'static str,
    },
    /// The linear-algebra backend failed for a non-numerical reason.
    #[error("linear algebra backend failed: {0}")]
    Backend(String),
    /// A state or input value is NaN or infinite.
    #[error("non-finite {what} at step {step}, Newton iteration {iteration}")]
    NonFinite {
        what: &'static str,
        step: u64,
        iteration: u32,
    },
    /// The Newton–Raphson loop did not reach the residual tolerance.
    #[error(
        "Newton–Raphson did not converge at step {step}: residual {residual:.3e} > tolerance {tolerance:.3e} \
         after {iterations} iterations"
    )]
    NewtonNotConverged {
        step: u64,
        iterations: u32,
        residual: f64,
        tolerance: f64,
    },
    /// Calls out of order (e.g. an accept without an iteration for that step).
    #[error("protocol sequence error: {0}")]
    Sequence(String),
    /// A buffer has the wrong length.
    #[error("{what} has {actual} entries, expected {expected}")]
    Length {
        what: &'static str,
        actual: usize,
        expected: usize,
    },
    /// Reading or writing an output file failed.
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}
