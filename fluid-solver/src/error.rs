//! The fluid solver's error type: every numerical failure is a value, never a panic.

use thiserror::Error;

/// Why a fluid operation failed. Numerical failures name the step and coupling iteration.
#[derive(Debug, Error)]
pub enum FluidError {
    /// The scene cannot be turned into a particle set.
    #[error("scene: {0}")]
    Scene(String),
    /// The structure's geometry does not fit the fluid scene.
    #[error("geometry from the structure: {0}")]
    Geometry(String),
    /// A field became NaN or infinite.
    #[error("step {step}, iteration {iteration}: non-finite {quantity} at particle {particle}")]
    NonFinite {
        step: u64,
        iteration: u32,
        quantity: &'static str,
        particle: usize,
    },
    /// The sparse LU factorisation of the pressure Poisson matrix failed.
    #[error(
        "step {step}: pressure Poisson matrix ({unknowns} unknowns) could not be factorised: {reason}"
    )]
    Factorisation {
        step: u64,
        unknowns: usize,
        reason: String,
    },
    /// The Krylov solver did not reach its tolerance.
    #[error(
        "step {step}, iteration {iteration}: pressure solve did not converge after {krylov_iterations} \
         Krylov iterations (relative residual {residual:.3e}, tolerance {tolerance:.1e})"
    )]
    NotConverged {
        step: u64,
        iteration: u32,
        krylov_iterations: usize,
        residual: f64,
        tolerance: f64,
    },
    /// The time step exceeds a stability limit of the fluid step.
    #[error("step {step}: Δt = {dt:.3e} s exceeds the {limit} limit {bound:.3e} s ({detail})")]
    TimeStep {
        step: u64,
        dt: f64,
        limit: &'static str,
        bound: f64,
        detail: String,
    },
    /// The total energy of a run that nothing supplies energy to rose past its limit.
    #[error(
        "step {step} (t = {time:.6} s): the total energy rose {percent:.2} % above its initial \
         value, past `fluid.energy_rise_limit` = {limit} (a fraction of that value): nothing in \
         a fluid-only scene without bodies supplies energy, so this is a numerical event \
         (docs/free-surface-stability.md §4)",
        percent = 100.0 * rise
    )]
    EnergyRise {
        step: u64,
        time: f64,
        rise: f64,
        limit: f64,
    },
    /// A numerical failure, with the particles where it went wrong.
    #[error("{error}; {particles}")]
    Diagnosed {
        error: Box<FluidError>,
        particles: String,
    },
    /// A call came in the wrong order (e.g. `accept` before any `iterate` of the step).
    #[error("protocol order: {0}")]
    Order(String),
    /// A checkpoint could not be written or does not fit the run resumed from it.
    #[error("{0}")]
    Checkpoint(String),
    /// Writing an output file failed.
    #[error("writing {path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}
