//! Time integration: Newmark with the HHT-derived parameters of the paper (eqs. 26–34,
//! with the corrected 1/(βΔt²)), or true HHT-α, inside a Newton–Raphson loop.
//!
//! One step from (δⁿ, vⁿ, aⁿ) to t^{n+1}:
//!
//! 1. predictor (eqs. 30–32): δ⁰ = δⁿ, v⁰ = (1 − γ/β) vⁿ + Δt (1 − γ/2β) aⁿ,
//!    a⁰ = −vⁿ/(βΔt) + (1 − 1/2β) aⁿ;
//! 2. Newton iterations k (eqs. 26–29): residual R = F − Q(δᵏ) − M aᵏ; stop when
//!    ‖R‖ ≤ tol (‖F‖ + ‖Q‖ + ‖M a‖); else solve (c K + M/(βΔt²)) Δδ = R and update
//!    δ += Δδ, v += γ/(βΔt) Δδ, a += Δδ/(βΔt²).
//!
//! Newmark: F = F^{n+1}, Q = K δ, c = 1. HHT-α: F = (1+α) F^{n+1} − α Fⁿ + α K δⁿ,
//! Q = (1+α) K δ, c = 1 + α. The linear element reaches the tolerance in one iteration;
//! the loop still checks it, and its effective matrix is factorised once per Δt. With
//! `structure.geometry = "corotational"` Q is the nonlinear internal force f(δ) (K δ →
//! f(δ), α K δⁿ → α f(δⁿ)) and every iteration factorises c K_T(δ) + M/(βΔt²) with the
//! consistent tangent K_T: full Newton on the nonlinear residual.

use crate::error::StructureError;
use crate::linear::{Cholesky, FactorError};
use crate::model::{BeamModel, norm};
use protocol::scene::structure::{Integrator, Structure};
use serde::{Deserialize, Serialize};

/// Integration parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Parameters {
    /// Newmark (the paper) or true HHT-α.
    pub scheme: Integrator,
    /// α ∈ [−1/3, 0]; 0 = trapezoidal rule, no numerical damping.
    pub alpha: f64,
    /// β = (1 − α)²/4 (eq. 33).
    pub beta: f64,
    /// γ = ½ − α (eq. 34).
    pub gamma: f64,
    /// Relative residual tolerance of the Newton loop.
    pub tolerance: f64,
    /// Newton iterations before the step fails.
    pub max_iterations: u32,
}

impl Parameters {
    /// β and γ from α (eqs. 33–34).
    pub fn new(scheme: Integrator, alpha: f64, tolerance: f64, max_iterations: u32) -> Self {
        Self {
            scheme,
            alpha,
            beta: (1.0 - alpha).powi(2) / 4.0,
            gamma: 0.5 - alpha,
            tolerance,
            max_iterations,
        }
    }

    /// The parameters of a `[structure]` section.
    pub fn from_scene(structure: &Structure) -> Self {
        Self::new(
            structure.integrator,
            structure.alpha,
            structure.newton.tolerance,
            structure.newton.max_iterations,
        )
    }

    /// Factor c of K in the effective matrix and of the internal force: 1 + α for HHT.
    fn stiffness_factor(&self) -> f64 {
        match self.scheme {
            Integrator::Newmark => 1.0,
            Integrator::Hht => 1.0 + self.alpha,
        }
    }
}

/// The structural state at one time (global, node-major vectors; constrained entries 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Time step index n (0 = initial state).
    pub step: u64,
    /// Time tⁿ (s).
    pub time: f64,
    /// Nodal displacements and rotations δ (m, rad).
    pub displacement: Vec<f64>,
    /// Nodal velocities v (m/s, rad/s).
    pub velocity: Vec<f64>,
    /// Nodal accelerations a (m/s², rad/s²).
    pub acceleration: Vec<f64>,
    /// External nodal load Fⁿ that acted at this time (N, N·m); HHT-α needs it.
    pub load: Vec<f64>,
}

/// What a step's Newton loop did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Linear solves performed.
    pub iterations: u32,
    /// Final residual norm relative to the force scale.
    pub relative_residual: f64,
}

/// The time stepper with its factorisations and work vectors (no allocation per step).
#[derive(Debug)]
pub struct TimeStepper {
    /// Integration parameters.
    pub parameters: Parameters,
    effective: Option<Cholesky>,
    effective_step: f64,
    static_factor: Option<Cholesky>,
    values: Vec<f64>,
    external: Vec<f64>,
    residual: Vec<f64>,
    internal: Vec<f64>,
    inertial: Vec<f64>,
    /// Co-rotational: the tangent stiffness at the current iterate (pattern values).
    tangent: Vec<f64>,
    predictor: PredictorCache,
}

/// K δ⁰ and M a⁰ of the predictor depend only on the step-start state and Δt, so every
/// coupling iteration of a step after the first reuses them (one matrix pass saved).
#[derive(Debug, Default)]
struct PredictorCache {
    valid: bool,
    dt: f64,
    displacement: Vec<f64>,
    velocity: Vec<f64>,
    acceleration: Vec<f64>,
    internal: Vec<f64>,
    inertial: Vec<f64>,
}

impl PredictorCache {
    fn matches(&self, start: &State, dt: f64) -> bool {
        self.valid
            && self.dt == dt
            && self.displacement == start.displacement
            && self.velocity == start.velocity
            && self.acceleration == start.acceleration
    }
}

fn singular(matrix: &'static str, hint: &'static str) -> impl Fn(FactorError) -> StructureError {
    move |error| match error {
        FactorError::NotPositiveDefinite { pivot } => StructureError::Singular {
            matrix,
            pivot,
            hint,
        },
        FactorError::Backend(message) => StructureError::Backend(message),
    }
}

impl TimeStepper {
    /// A stepper for a model with `dofs` degrees of freedom.
    pub fn new(parameters: Parameters, dofs: usize) -> Self {
        Self {
            parameters,
            effective: None,
            effective_step: f64::NAN,
            static_factor: None,
            values: Vec::new(),
            external: vec![0.0; dofs],
            residual: vec![0.0; dofs],
            internal: vec![0.0; dofs],
            inertial: vec![0.0; dofs],
            tangent: Vec::new(),
            predictor: PredictorCache::default(),
        }
    }

    /// The state at rest-or-given (δ⁰, v⁰) under the load F⁰, with a⁰ = M⁻¹ (F⁰ − K δ⁰).
    pub fn initial_state<const D: usize>(
        &mut self,
        model: &BeamModel<D>,
        displacement: Vec<f64>,
        velocity: Vec<f64>,
        load: &[f64],
    ) -> Result<State, StructureError> {
        let mut values = Vec::new();
        model.combination(0.0, 1.0, &mut values);
        let mut mass =
            Cholesky::analyse(&model.pattern).map_err(singular("the mass matrix", ""))?;
        mass.factorise(&model.pattern, &values).map_err(singular(
            "the mass matrix",
            "every beam needs positive density, area and length",
        ))?;
        let mut acceleration = vec![0.0; model.dofs()];
        model.internal_force(&displacement, &mut acceleration, None);
        for (a, f) in acceleration.iter_mut().zip(load) {
            *a = f - *a;
        }
        model.zero_constrained(&mut acceleration);
        mass.solve_in_place(&mut acceleration);
        model.zero_constrained(&mut acceleration);
        let state = State {
            step: 0,
            time: 0.0,
            displacement,
            velocity,
            acceleration,
            load: load.to_vec(),
        };
        check_finite(&state, 0, 0)?;
        Ok(state)
    }

    /// Static equilibrium K δ = F (constrained entries 0). Fails with
    /// [`StructureError::Singular`] if the supports allow rigid-body motion.
    pub fn static_solution<const D: usize>(
        &mut self,
        model: &BeamModel<D>,
        load: &[f64],
    ) -> Result<Vec<f64>, StructureError> {
        if model.is_nonlinear() {
            return self.nonlinear_static_solution(model, load);
        }
        if self.static_factor.is_none() {
            let mut factor =
                Cholesky::analyse(&model.pattern).map_err(singular("the stiffness matrix", ""))?;
            model.combination(1.0, 0.0, &mut self.values);
            factor
                .factorise(&model.pattern, &self.values)
                .map_err(singular(
                    "the stiffness matrix",
                    "the supports do not prevent rigid-body motion of every beam",
                ))?;
            self.static_factor = Some(factor);
        }
        let mut displacement = load.to_vec();
        model.zero_constrained(&mut displacement);
        self.static_factor
            .as_mut()
            .expect("factorised above")
            .solve_in_place(&mut displacement);
        if displacement.iter().any(|v| !v.is_finite()) {
            return Err(StructureError::NonFinite {
                what: "static displacement",
                step: 0,
                iteration: 0,
            });
        }
        Ok(displacement)
    }

    /// Static equilibrium f(δ) = F of the co-rotational model: the load in increments, each
    /// solved by Newton on the full residual with the consistent tangent; an increment whose
    /// Newton loop does not converge within max(`newton.max_iterations`, 25) iterations is
    /// halved (down to 1/4096 of the load).
    fn nonlinear_static_solution<const D: usize>(
        &mut self,
        model: &BeamModel<D>,
        load: &[f64],
    ) -> Result<Vec<f64>, StructureError> {
        let n = model.dofs();
        let mut load = load.to_vec();
        model.zero_constrained(&mut load);
        let load_norm = super::model::norm(&load);
        let mut displacement = vec![0.0; n];
        if load_norm == 0.0 {
            return Ok(displacement);
        }
        let tolerance = self.parameters.tolerance.max(1e-12);
        let iterations = self.parameters.max_iterations.max(25);
        let mut factor =
            Cholesky::analyse(&model.pattern).map_err(singular("the tangent stiffness", ""))?;
        let (mut reached, mut increment) = (0.0_f64, 1.0_f64);
        let (mut force, mut residual) = (vec![0.0; n], vec![0.0; n]);
        let mut last_residual = f64::NAN;
        while reached < 1.0 {
            let target = (reached + increment).min(1.0);
            let saved = displacement.clone();
            let mut converged = false;
            let mut stall = RoundOff::default();
            for _ in 0..=iterations {
                model.internal_force(&displacement, &mut force, Some(&mut self.tangent));
                for ((r, f), q) in residual.iter_mut().zip(&load).zip(&force) {
                    *r = target * f - q;
                }
                model.zero_constrained(&mut residual);
                let size = super::model::norm(&residual);
                last_residual = size / (target * load_norm);
                if !size.is_finite() {
                    break;
                }
                let scale = target * load_norm + super::model::norm(&force);
                if size <= tolerance * scale || stall.reached(size, scale) {
                    converged = true;
                    break;
                }
                model.combination_with(&self.tangent, 1.0, 0.0, &mut self.values);
                if factor.factorise(&model.pattern, &self.values).is_err() {
                    break;
                }
                factor.solve_in_place(&mut residual);
                for (d, r) in displacement.iter_mut().zip(&residual) {
                    *d += r;
                }
            }
            if converged {
                reached = target;
                increment = (increment * 2.0).min(1.0);
            } else {
                displacement = saved;
                increment /= 2.0;
                if increment < 1.0 / 4096.0 {
                    return Err(StructureError::NewtonNotConverged {
                        step: 0,
                        iterations,
                        residual: last_residual,
                        tolerance,
                    });
                }
            }
        }
        Ok(displacement)
    }

    /// One step of size `dt` from `start` to `out` (time `time`) under the external nodal
    /// load `load` = F^{n+1}. `out` must have the model's sizes; it is overwritten.
    pub fn step<const D: usize>(
        &mut self,
        model: &BeamModel<D>,
        start: &State,
        load: &[f64],
        dt: f64,
        time: f64,
        out: &mut State,
    ) -> Result<StepReport, StructureError> {
        let step = start.step + 1;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(StructureError::Input {
                key: "time.step".into(),
                message: format!("must be > 0 (got {dt})"),
            });
        }
        if load.iter().any(|v| !v.is_finite()) {
            return Err(StructureError::NonFinite {
                what: "external load",
                step,
                iteration: 0,
            });
        }
        let p = self.parameters;
        let (beta, gamma, alpha) = (p.beta, p.gamma, p.alpha);
        let stiffness_factor = p.stiffness_factor();
        self.ensure_effective(model, dt)?;

        // Predictor, eqs. (30)–(32).
        out.displacement.copy_from_slice(&start.displacement);
        for ((v1, a1), (v, a)) in out
            .velocity
            .iter_mut()
            .zip(out.acceleration.iter_mut())
            .zip(start.velocity.iter().zip(&start.acceleration))
        {
            *v1 = (1.0 - gamma / beta) * v + dt * (1.0 - gamma / (2.0 * beta)) * a;
            *a1 = -v / (beta * dt) + (1.0 - 1.0 / (2.0 * beta)) * a;
        }
        model.zero_constrained(&mut out.velocity);
        model.zero_constrained(&mut out.acceleration);

        // K δ⁰ and M a⁰ of the predictor (δ⁰ = δⁿ), from the cache when the start is the same.
        // (Co-rotational: the tangent at δ⁰ is needed too, so the predictor is evaluated.)
        if !model.is_nonlinear() && self.predictor.matches(start, dt) {
            self.internal.copy_from_slice(&self.predictor.internal);
            self.inertial.copy_from_slice(&self.predictor.inertial);
        } else {
            self.evaluate(model, &out.displacement, &out.acceleration);
            let cache = &mut self.predictor;
            for (target, source) in [
                (&mut cache.displacement, &start.displacement),
                (&mut cache.velocity, &start.velocity),
                (&mut cache.acceleration, &start.acceleration),
                (&mut cache.internal, &self.internal),
                (&mut cache.inertial, &self.inertial),
            ] {
                target.clear();
                target.extend_from_slice(source);
            }
            cache.dt = dt;
            cache.valid = true;
        }

        // External force of the scheme (HHT: K δⁿ = K δ⁰, just computed).
        match p.scheme {
            Integrator::Newmark => self.external.copy_from_slice(load),
            Integrator::Hht => {
                for (((e, f1), f0), q0) in self
                    .external
                    .iter_mut()
                    .zip(load)
                    .zip(&start.load)
                    .zip(&self.internal)
                {
                    *e = (1.0 + alpha) * f1 - alpha * f0 + alpha * q0;
                }
            }
        }
        model.zero_constrained(&mut self.external);
        let external_norm = norm(&self.external);

        let velocity_factor = gamma / (beta * dt);
        let acceleration_factor = 1.0 / (beta * dt * dt);
        let mut stall = RoundOff::default();
        for iteration in 0..=p.max_iterations {
            if iteration > 0 {
                self.evaluate(model, &out.displacement, &out.acceleration);
            }
            for (((r, e), q), m) in self
                .residual
                .iter_mut()
                .zip(&self.external)
                .zip(&self.internal)
                .zip(&self.inertial)
            {
                *r = e - stiffness_factor * q - m;
            }
            model.zero_constrained(&mut self.residual);
            let residual = norm(&self.residual);
            let scale =
                external_norm + stiffness_factor * norm(&self.internal) + norm(&self.inertial);
            if !(residual.is_finite() && scale.is_finite()) {
                return Err(StructureError::NonFinite {
                    what: "Newton residual",
                    step,
                    iteration,
                });
            }
            // The co-rotational force carries round-off of the axial stiffness times the
            // lengths; a loop stalled at that level has converged.
            let stalled = model.is_nonlinear() && stall.reached(residual, scale);
            if residual <= p.tolerance * scale || stalled {
                out.step = step;
                out.time = time;
                out.load.copy_from_slice(load);
                let relative_residual = if scale > 0.0 { residual / scale } else { 0.0 };
                return Ok(StepReport {
                    iterations: iteration,
                    relative_residual,
                });
            }
            if iteration == p.max_iterations {
                return Err(StructureError::NewtonNotConverged {
                    step,
                    iterations: iteration,
                    residual: residual / scale,
                    tolerance: p.tolerance,
                });
            }
            if model.is_nonlinear() {
                // The tangent of the current iterate (evaluated with its internal force).
                self.factorise_tangent(model, dt)?;
            }
            self.effective
                .as_mut()
                .expect("factorised above")
                .solve_in_place(&mut self.residual);
            for (((d, v), a), increment) in out
                .displacement
                .iter_mut()
                .zip(out.velocity.iter_mut())
                .zip(out.acceleration.iter_mut())
                .zip(&self.residual)
            {
                *d += increment;
                *v += velocity_factor * increment;
                *a += acceleration_factor * increment;
            }
        }
        unreachable!("the loop returns at iteration == max_iterations")
    }

    /// The internal force (and, co-rotational, the tangent) at `displacement` and M a.
    fn evaluate<const D: usize>(
        &mut self,
        model: &BeamModel<D>,
        displacement: &[f64],
        acceleration: &[f64],
    ) {
        if model.is_nonlinear() {
            model.internal_force(displacement, &mut self.internal, Some(&mut self.tangent));
            model.mass_times(acceleration, &mut self.inertial);
        } else {
            model.stiffness_and_mass_times(
                displacement,
                &mut self.internal,
                acceleration,
                &mut self.inertial,
            );
        }
    }

    /// Factorises c K_T + M/(βΔt²) with the tangent of the last evaluation.
    fn factorise_tangent<const D: usize>(
        &mut self,
        model: &BeamModel<D>,
        dt: f64,
    ) -> Result<(), StructureError> {
        let p = self.parameters;
        model.combination_with(
            &self.tangent,
            p.stiffness_factor(),
            1.0 / (p.beta * dt * dt),
            &mut self.values,
        );
        self.effective_step = f64::NAN;
        self.effective
            .as_mut()
            .expect("analysed by ensure_effective")
            .factorise(&model.pattern, &self.values)
            .map_err(singular(
                "the effective tangent stiffness K_T + M/(βΔt²)",
                "the beam buckled or a time step is too large for the deformation",
            ))
    }

    /// Factorises c K + M/(βΔt²) unless it is already factorised for this `dt`.
    fn ensure_effective<const D: usize>(
        &mut self,
        model: &BeamModel<D>,
        dt: f64,
    ) -> Result<(), StructureError> {
        if self.effective.is_some() && self.effective_step == dt {
            return Ok(());
        }
        let p = self.parameters;
        if self.effective.is_none() {
            self.effective = Some(
                Cholesky::analyse(&model.pattern)
                    .map_err(singular("the effective stiffness", ""))?,
            );
        }
        model.combination(
            p.stiffness_factor(),
            1.0 / (p.beta * dt * dt),
            &mut self.values,
        );
        let factor = self.effective.as_mut().expect("analysed above");
        self.effective_step = f64::NAN;
        factor
            .factorise(&model.pattern, &self.values)
            .map_err(singular(
                "the effective stiffness K + M/(βΔt²)",
                "check density, stiffness and time step",
            ))?;
        self.effective_step = dt;
        Ok(())
    }
}

fn check_finite(state: &State, step: u64, iteration: u32) -> Result<(), StructureError> {
    for (what, values) in [
        ("displacement", &state.displacement),
        ("velocity", &state.velocity),
        ("acceleration", &state.acceleration),
    ] {
        if values.iter().any(|v| !v.is_finite()) {
            return Err(StructureError::NonFinite {
                what,
                step,
                iteration,
            });
        }
    }
    Ok(())
}

/// Newton on the co-rotational residual ends at a round-off floor (the axial stiffness
/// times the rounding of the element lengths) that can lie above a tight tolerance. The
/// loop has reached it when, after three iterations, the residual no longer halves and is
/// below 1e-6 of the force scale (a loop that diverges or converges slowly is not stalled).
#[derive(Debug, Default)]
struct RoundOff {
    iterations: u32,
    best: f64,
}

impl RoundOff {
    fn reached(&mut self, residual: f64, scale: f64) -> bool {
        self.iterations += 1;
        let stalled = self.iterations > 3 && residual > 0.5 * self.best && residual <= 1e-6 * scale;
        if self.iterations == 1 || residual < self.best {
            self.best = residual;
        }
        stalled
    }
}
