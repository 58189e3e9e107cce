//! Linear stability of the fluid step about a state: the Jacobian of one fluid-only step by
//! central differences, and its eigenvalues as growth rates and frequencies.
//!
//! About a liquid at rest the step is a linear map of the fluid's positions and velocities
//! for displacements far below a spacing, and an eigenvalue λ of its Jacobian is a mode
//! that grows like e^{σ t} and turns at ω, σ = ln|λ| / Δt and ω = arg λ / Δt. A run from
//! rest finds only its fastest mode, after tens of simulated seconds
//! (docs/free-surface-stability.md §1, "The step's spectrum"); the spectrum gives every
//! mode from a few hundred steps. Used by `examples/step_jacobian.rs` and the surface-wave
//! test of `tests/hydrostatic.rs`.

use crate::error::FluidError;
use crate::particles::Particles;
use crate::solver::FluidSolver;

/// A solver's first guesses: its recent PPE solutions and its last correction pressure.
type Guesses = (std::collections::VecDeque<Vec<f64>>, Vec<f64>);

/// Perturbation of a position (m) for the central differences: far below a spacing, and
/// its pressure (ρ g · 1e-7 m ≈ 1e-3 Pa) far above the solve's error.
const POSITION_STEP: f64 = 1e-7;
/// Perturbation of a velocity (m/s).
const VELOCITY_STEP: f64 = 1e-5;
/// The PPE tolerance the differences need: the default 1e-9 of a 2e4 Pa hydrostatic
/// pressure, 2e-5 Pa, is 2 % of the 1e-3 Pa that a displacement of 1e-7 m makes.
const TOLERANCE: f64 = 1e-13;

/// The Jacobian of one step with respect to the fluid's state `[x (nf × D), u (nf × D)]`.
#[derive(Debug, Clone)]
pub struct StepJacobian {
    /// Rows (= columns): 2 D nf.
    pub size: usize,
    /// Row-major entries.
    pub values: Vec<f64>,
    /// The step size Δt (s).
    pub dt: f64,
    /// Columns whose perturbations changed some particle's free-surface flag: there the
    /// step is not differentiable and the column is no derivative.
    pub flipped: usize,
    /// The fluid particles' free-surface flags that a step detects at the state.
    pub free_surface: Vec<bool>,
}

/// One eigenvalue of a step's Jacobian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    /// Growth rate σ = ln|λ| / Δt (1/s).
    pub rate: f64,
    /// Angular frequency ω = arg λ / Δt (rad/s; modes come in pairs ±ω).
    pub frequency: f64,
}

impl<const D: usize> FluidSolver<D> {
    /// The Jacobian of one fluid-only step of `dt` about the current state, by central
    /// differences of [`FluidSolver::step`] (4 D nf + 1 steps, every one from the same
    /// particles and first guesses). The PPE is solved to 1e-13 with double-precision
    /// factors for it. The solver is left with its particles, time, flags, first guesses and
    /// settings as they were; its timers count the steps, and its lagged preconditioner
    /// is the last one they built.
    pub fn step_jacobian(&mut self, dt: f64) -> Result<StepJacobian, FluidError> {
        let base = self.particles.clone();
        let (time, step) = (self.time, self.step);
        let (free, settings) = (self.free_surface.clone(), self.settings.clone());
        let guesses = (self.recent_solutions.clone(), self.last_correction.clone());
        self.settings.pressure_tolerance = TOLERANCE;
        self.settings.pressure_lu_single_precision = false;
        self.settings.pressure_max_iterations = self.settings.pressure_max_iterations.max(400);
        let result = self.differences(&base, &guesses, dt);
        self.particles = base;
        (self.recent_solutions, self.last_correction) = guesses;
        (self.time, self.step) = (time, step);
        self.free_surface = free;
        self.settings = settings;
        result
    }

    /// The central differences of [`FluidSolver::step_jacobian`] about `base`, every step
    /// from the first guesses `guesses`.
    fn differences(
        &mut self,
        base: &Particles<D>,
        guesses: &Guesses,
        dt: f64,
    ) -> Result<StepJacobian, FluidError> {
        let nf = base.fluid_count;
        let half = D * nf;
        let size = 2 * half;
        let (time, step) = (self.time, self.step);
        // The free-surface flags of an unperturbed step, which detects them at this state.
        self.step(dt)?;
        let reference = self.free_surface[..nf].to_vec();
        let mut values = vec![0.0; size * size];
        let mut flipped = 0;
        for k in 0..size {
            let epsilon = if k < half {
                POSITION_STEP
            } else {
                VELOCITY_STEP
            };
            let mut ends = Vec::with_capacity(2);
            for sign in [1.0, -1.0] {
                self.particles = base.clone();
                (self.time, self.step) = (time, step);
                (self.recent_solutions, self.last_correction) = guesses.clone();
                if k < half {
                    self.particles.position[k] += sign * epsilon;
                } else {
                    self.particles.velocity[k - half] += sign * epsilon;
                }
                self.step(dt)?;
                let mut state = self.particles.position[..half].to_vec();
                state.extend_from_slice(&self.particles.velocity[..half]);
                ends.push((state, self.free_surface[..nf] == reference[..]));
            }
            if !(ends[0].1 && ends[1].1) {
                flipped += 1;
            }
            for r in 0..size {
                values[r * size + k] = (ends[0].0[r] - ends[1].0[r]) / (2.0 * epsilon);
            }
        }
        Ok(StepJacobian {
            size,
            values,
            dt,
            flipped,
            free_surface: reference,
        })
    }
}

impl StepJacobian {
    /// Every eigenvalue as a growth rate and frequency, fastest growth first; `None` if the
    /// eigenvalue iteration did not converge.
    pub fn modes(&self) -> Option<Vec<Mode>> {
        let n = self.size;
        let matrix = faer::Mat::<f64>::from_fn(n, n, |r, c| self.values[r * n + c]);
        let eigenvalues = matrix.eigenvalues().ok()?;
        let mut modes: Vec<Mode> = eigenvalues
            .iter()
            .map(|l| Mode {
                rate: (l.re.hypot(l.im)).ln() / self.dt,
                frequency: l.im.atan2(l.re) / self.dt,
            })
            .collect();
        modes.sort_by(|a, b| b.rate.total_cmp(&a.rate));
        Some(modes)
    }
}
