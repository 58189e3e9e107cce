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
