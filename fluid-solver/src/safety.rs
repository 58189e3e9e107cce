//! Time-step limits of the fluid step (physics notes §5), checked at every step:
//!
//! * advective: Δt ≤ C h / |u|max (C = `time.courant`, default 0.25), |u| over the fluid
//!   particles;
//! * viscous: Δt ≤ 0.125 h² / ν (with the viscosity stage);
//! * body force: Δt ≤ 0.25 √(h / |g|) (with the gravity stage).
//!
//! A step past a limit stops the run with the limit, its value and the particle that sets
//! it, instead of running on until a pressure solve fails far from the cause; fluid-only
//! runs with `time.adaptive = true` take the smallest limit instead.
//!
//! An adaptive Δt also follows a flow that has blown up (a particle thrown at twenty times
//! the flow's speed only shortens the step), so fluid-only runs without bodies also watch
//! their total energy ([`EnergyGuard`]).

use crate::error::FluidError;
use crate::particles::Particles;
use crate::solver::Settings;
use crate::stages::Stages;
use rayon::prelude::*;

/// One stability limit of Δt.
#[derive(Debug, Clone)]
pub struct Limit {
    /// `advective`, `viscous` or `body-force`.
    pub name: &'static str,
    /// The largest stable Δt (s).
    pub bound: f64,
    /// What sets it (quantities and the particle), for error messages.
    pub detail: String,
}

// The coefficients are the scene's, which checks a fixed Δt against them before a run.
use protocol::scene::fluid::{BODY_FORCE_LIMIT as BODY_FORCE, VISCOUS_LIMIT as VISCOUS};

/// The limits that apply to `particles` with `stages`, smallest first.
pub fn limits<const D: usize>(
    particles: &Particles<D>,
    settings: &Settings,
    stages: &Stages,
) -> Vec<Limit> {
    let h = settings.kernel.smoothing_length;
    let mut limits = Vec::new();
    let fastest = (0..particles.fluid_count)
        .into_par_iter()
        .map(|i| {
            let u = particles.u(i);
            (u.iter().map(|v| v * v).sum::<f64>().sqrt(), i)
        })
        .reduce(|| (0.0, 0), |a, b| if b.0 > a.0 { b } else { a });
    if fastest.0 > 0.0 {
        let (speed, i) = fastest;
        limits.push(Limit {
            name: "advective",
            bound: settings.courant * h / speed,
            detail: format!(
                "C h / |u| with C = {}, h = {h:.3e} m, |u| = {speed:.3e} m/s at fluid particle \
                 {i}, x = {:?}",
                settings.courant,
                rounded(&particles.x(i))
            ),
        });
    }
    if let Some(viscosity) = &stages.viscosity {
        let nu = viscosity.dynamic_viscosity / settings.rest_density;
        if nu > 0.0 {
            limits.push(Limit {
                name: "viscous",
                bound: VISCOUS * h * h / nu,
                detail: format!("0.125 h² / ν with h = {h:.3e} m, ν = {nu:.3e} m²/s"),
            });
        }
    }
    if let Some(gravity) = &stages.gravity {
        let g = gravity
            .acceleration
            .iter()
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt();
        if g > 0.0 {
            limits.push(Limit {
                name: "body-force",
                bound: BODY_FORCE * (h / g).sqrt(),
                detail: format!("0.25 √(h / |g|) with h = {h:.3e} m, |g| = {g} m/s²"),
            });
        }
    }
    limits.sort_by(|a, b| a.bound.total_cmp(&b.bound));
    limits
}

/// The largest Δt ≤ `largest` within every limit.
pub fn stable_step<const D: usize>(
    particles: &Particles<D>,
    settings: &Settings,
    stages: &Stages,
    largest: f64,
) -> f64 {
    limits(particles, settings, stages)
        .first()
        .map_or(largest, |l| l.bound.min(largest))
}

/// An error if step `step` of size `dt` exceeds a limit.
pub fn check<const D: usize>(
    particles: &Particles<D>,
    settings: &Settings,
    stages: &Stages,
    step: u64,
    dt: f64,
) -> Result<(), FluidError> {
    match limits(particles, settings, stages)
        .into_iter()
        .find(|l| dt > l.bound * (1.0 + 1e-9))
    {
        None => Ok(()),
        Some(limit) => Err(FluidError::TimeStep {
            step,
            dt,
            limit: limit.name,
            bound: limit.bound,
            detail: limit.detail,
        }),
    }
}

fn rounded<const D: usize>(x: &[f64; D]) -> Vec<f64> {
    x.iter().map(|v| (v * 1e4).round() / 1e4).collect()
}

/// The energy guard of a fluid-only run without bodies (`fluid.energy_rise_limit`): with the
/// walls at rest, nothing supplies energy to such a flow (gravity is conservative, viscosity
/// and the collisions only take energy out), so a total energy above its initial value by
/// more than the limit is a numerical event, not physics. Found on the dam break run past
/// its scene's end, where a particle thrown at 22 m/s (the flow moves at 1–3 m/s) raised the
/// energy fivefold while the adaptive Δt only shortened
/// (docs/free-surface-stability.md §4).
#[derive(Debug, Clone)]
pub struct EnergyGuard {
    /// E⁰, with the potential energy measured from the lowest fluid particle at the start.
    initial: f64,
    /// The potential energy of the whole fluid mass at the datum: M × (the lowest −g·x of
    /// the fluid particles at the start).
    datum: f64,
    /// The largest allowed (E − E⁰)/E⁰.
    limit: f64,
}

impl EnergyGuard {
    /// The guard for the run starting from `solver`'s state, or `None` where it does not
    /// apply: a limit of 0, a scene with bodies (they do work on the fluid), or no energy to
    /// compare with (no gravity and the fluid at rest).
    pub fn new<const D: usize>(solver: &crate::solver::FluidSolver<D>, limit: f64) -> Option<Self> {
        if limit <= 0.0 || solver.stages.bodies.is_some() || solver.particles.fluid_count == 0 {
            return None;
        }
        let g = crate::probes::gravity(solver);
        let p = &solver.particles;
        let lowest = (0..p.fluid_count)
            .map(|i| crate::probes::height(&g, &p.x(i)))
            .fold(f64::INFINITY, f64::min);
        let now = crate::probes::energies(solver);
        let datum = now.mass * lowest;
        let initial = now.kinetic + now.potential - datum;
        (initial > 0.0 && initial.is_finite()).then_some(Self {
            initial,
            datum,
            limit,
        })
    }

    /// (E − E⁰)/E⁰ of `solver`'s present state.
    pub fn rise<const D: usize>(&self, solver: &crate::solver::FluidSolver<D>) -> f64 {
        let now = crate::probes::energies(solver);
        (now.kinetic + now.potential - self.datum - self.initial) / self.initial
    }

    /// An error naming the step, the time and the rise when the energy is past the limit
    /// (or not finite).
    pub fn check<const D: usize>(
        &self,
        solver: &crate::solver::FluidSolver<D>,
    ) -> Result<(), FluidError> {
        let rise = self.rise(solver);
        if rise <= self.limit {
            return Ok(());
        }
        Err(FluidError::EnergyRise {
            step: solver.step,
            time: solver.time,
            rise,
            limit: self.limit,
        })
    }
}
