//! The `[coupling]` section: scheme, accelerator, convergence test, timeouts.

use super::{Check, SceneError};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How the two solvers are combined within a time step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Scheme {
    /// Block Gauss–Seidel iteration to convergence in every step (the paper's method).
    Implicit,
    /// Conventional serial staggered (CSS): one fluid and one structure solve per step.
    Explicit,
}

/// What to do when a step reaches `max_iterations` without converging.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum OnMaxIterations {
    /// Stop the run with an error naming the step, iteration and residual (default).
    Fail,
    /// Accept the step, log a warning and mark it unconverged in `coupling.csv`.
    Continue,
}

/// The accelerator that turns the unrelaxed structural velocity into the next iterate.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Accelerator {
    /// Plain block Gauss–Seidel: u ← ũ.
    None,
    /// Constant under-relaxation u ← u + ω r. Converges on the added-mass model when
    /// ω < 2 / (1 + μ_max).
    Constant {
        /// Relaxation factor ω, in [1e-6, 2].
        #[schemars(range(min = 1e-6, max = 2.0))]
        omega: f64,
    },
    /// Aitken's dynamic relaxation (paper eq. 45, sign-corrected residual).
    Aitken {
        /// ω⁰, used in the first iteration of every step (default 0.1, the paper's value).
        #[serde(default = "default_initial_omega")]
        #[schemars(range(min = 1e-06, max = 2.0))]
        initial: f64,
        /// |ω| is clamped to this bound (default 2).
        #[serde(default = "default_omega_bound")]
        #[schemars(range(min = 1e-06, max = 100.0))]
        bound: f64,
        /// If true (default false), the first iteration of a step uses
        /// min(initial, |ω of the last step|) instead of `initial`.
        #[serde(default)]
        reuse_last_step: bool,
    },
    /// Interface quasi-Newton with an inverse Jacobian from least squares (IQN-ILS,
    /// Degroote et al. 2009): the next iterate is ũ + W α with α = argmin ‖V α + r‖, V and W
    /// the differences of residuals and of outputs over the iterations of this step (and of
    /// the last `reuse_steps` steps).
    IqnIls {
        /// Relaxation of the very first iteration, before any difference exists (default 0.1).
        #[serde(default = "default_initial_omega")]
        #[schemars(range(min = 1e-06, max = 2.0))]
        initial: f64,
        /// Steps whose columns are kept for the following steps (default 0).
        #[serde(default)]
        #[schemars(range(min = 0, max = 100))]
        reuse_steps: u32,
        /// A column is dropped when orthogonalising it leaves less than this fraction of its
        /// norm (QR filter; default 1e-3). With 1e-8, reused columns that were nearly
        /// dependent made IQN-ILS diverge within a step on the light-plate-500 and deep-water
        /// hard scenes (reuse_steps = 8, CI size); 1e-3 and 1e-2 converge every step there.
        #[serde(default = "default_filter")]
        #[schemars(range(min = 1e-16, max = 0.5))]
        filter: f64,
        /// At most this many columns, newest first (default 100).
        #[serde(default = "default_max_columns")]
        #[schemars(range(min = 1, max = 10000))]
        max_columns: u32,
    },
}

fn default_filter() -> f64 {
    1e-3
}
fn default_max_columns() -> u32 {
    100
}

fn default_initial_omega() -> f64 {
    0.1
}
fn default_omega_bound() -> f64 {
    2.0
}

impl Default for Accelerator {
    fn default() -> Self {
        Accelerator::Aitken {
            initial: default_initial_omega(),
            bound: default_omega_bound(),
            reuse_last_step: false,
        }
    }
}

/// How the convergence measures are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default, Serialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Require {
    /// Converged when any configured measure is met (e.g. relative, with an absolute floor).
    #[default]
    Any,
    /// Converged only when all configured measures are met.
    All,
}

/// Convergence test on the residual r = ũ − u of the fictitious-particle velocities.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Convergence {
    /// ‖r^l‖ / ‖r^1‖ < relative (the paper: 1e-3). Default 1e-3.
    #[serde(default = "default_relative")]
    #[schemars(range(min = 1e-14, max = 1.0))]
    pub relative: Option<f64>,
    /// RMS of r over all components < absolute (m/s). Default: not used.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub absolute: Option<f64>,
    /// Combine the measures with `any` (default) or `all`.
    #[serde(default)]
    pub require: Require,
}

fn default_relative() -> Option<f64> {
    Some(1e-3)
}

impl Default for Convergence {
    fn default() -> Self {
        Self {
            relative: default_relative(),
            absolute: None,
            require: Require::Any,
        }
    }
}

/// Timeouts that detect a participant that is gone or hangs.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Timeouts {
    /// Seconds to wait for all participants to connect and complete the handshake. Default 60.
    #[serde(default = "default_startup")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub startup: f64,
    /// Seconds to wait for one reply of a live peer before declaring it hung. Default 600.
    #[serde(default = "default_reply")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub reply: f64,
}

fn default_startup() -> f64 {
    60.0
}
fn default_reply() -> f64 {
    600.0
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            startup: default_startup(),
            reply: default_reply(),
        }
    }
}

/// The `[coupling]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Coupling {
    /// `implicit` (default) or `explicit` (CSS).
    #[serde(default = "default_scheme")]
    pub scheme: Scheme,
    /// At least this many iterations per step (default 1).
    #[serde(default = "default_min_iterations")]
    #[schemars(range(min = 1))]
    pub min_iterations: u32,
    /// At most this many iterations per step (default 100).
    #[serde(default = "default_max_iterations")]
    #[schemars(range(min = 1, max = 100000))]
    pub max_iterations: u32,
    /// `fail` (default) or `continue` when `max_iterations` is reached.
    #[serde(default = "default_on_max")]
    pub on_max_iterations: OnMaxIterations,
    #[serde(default)]
    pub accelerator: Accelerator,
    #[serde(default)]
    pub convergence: Convergence,
    /// The run is declared divergent (error, non-zero exit) when the RMS interface velocity
    /// exceeds this value (m/s). Default: only non-finite values are an error.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub velocity_limit: Option<f64>,
    #[serde(default)]
    pub timeouts: Timeouts,
    /// Stability report: before the first step's iterations the coupler measures the
    /// added-mass ratio μ_max (largest eigenvalue of (M_s + βΔt²K)⁻¹M_a) from the two
    /// solvers' response to this many probe velocities (Arnoldi on the interface map; this
    /// many extra iterations plus one, at step 1 only). 0 = no probe (the report then rests
    /// on the geometric bound alone). Default 6.
    #[serde(default = "default_stability_probe")]
    #[schemars(range(min = 0, max = 50))]
    pub stability_probe: u32,
}

fn default_scheme() -> Scheme {
    Scheme::Implicit
}
fn default_min_iterations() -> u32 {
    1
}
fn default_max_iterations() -> u32 {
    100
}
fn default_stability_probe() -> u32 {
    6
}
fn default_on_max() -> OnMaxIterations {
    OnMaxIterations::Fail
}

impl Default for Coupling {
    fn default() -> Self {
        Self {
            scheme: default_scheme(),
            min_iterations: default_min_iterations(),
            max_iterations: default_max_iterations(),
            on_max_iterations: default_on_max(),
            accelerator: Accelerator::default(),
            convergence: Convergence::default(),
            velocity_limit: None,
            timeouts: Timeouts::default(),
            stability_probe: default_stability_probe(),
        }
    }
}

impl Coupling {
    pub(crate) fn validate(&self, check: &Check) -> Result<(), SceneError> {
        check.within_int(
            "coupling.max_iterations",
            self.max_iterations.into(),
            1,
            100_000,
        )?;
        check.within_int(
            "coupling.min_iterations",
            self.min_iterations.into(),
            1,
            self.max_iterations.into(),
        )?;
        match &self.accelerator {
            Accelerator::None => {}
            Accelerator::Constant { omega } => {
                check.within("coupling.accelerator.omega", *omega, 1e-6, 2.0)?
            }
            Accelerator::IqnIls {
                initial,
                reuse_steps,
                filter,
                max_columns,
            } => {
                check.within("coupling.accelerator.initial", *initial, 1e-6, 2.0)?;
                check.within_int(
                    "coupling.accelerator.reuse_steps",
                    (*reuse_steps).into(),
                    0,
                    100,
                )?;
                check.within("coupling.accelerator.filter", *filter, 1e-16, 0.5)?;
                check.within_int(
                    "coupling.accelerator.max_columns",
                    (*max_columns).into(),
                    1,
                    10_000,
                )?;
            }
            Accelerator::Aitken { initial, bound, .. } => {
                check.within("coupling.accelerator.initial", *initial, 1e-6, 2.0)?;
                check.within("coupling.accelerator.bound", *bound, *initial, 100.0)?;
            }
        }
        let c = &self.convergence;
        if c.relative.is_none() && c.absolute.is_none() {
            return Err(check.error(
                "coupling.convergence",
                "needs `relative`, `absolute` or both",
            ));
        }
        if let Some(r) = c.relative {
            check.within("coupling.convergence.relative", r, 1e-14, 1.0)?;
        }
        if let Some(a) = c.absolute {
            check.positive("coupling.convergence.absolute", a)?;
        }
        if let Some(v) = self.velocity_limit {
            check.positive("coupling.velocity_limit", v)?;
        }
        check.within_int(
            "coupling.stability_probe",
            self.stability_probe.into(),
            0,
            50,
        )?;
        check.positive("coupling.timeouts.startup", self.timeouts.startup)?;
        check.positive("coupling.timeouts.reply", self.timeouts.reply)?;
        Ok(())
    }
}
