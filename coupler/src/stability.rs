//! The stability report of a coupled scene: how strong its added-mass effect is, what that
//! allows a constant relaxation, and whether CSS can be stable at all.
//!
//! A Dirichlet–Neumann iteration maps the interface velocity u to the structure's answer
//! ũ = S(F(u)); near a solution its Jacobian J = ∂ũ/∂u ≈ −(M_s + βΔt²K)⁻¹M_a (physics notes
//! §6), whose eigenvalues are −μ. The report rests on two figures:
//!
//! * before anything runs, the geometric bound μ_max ≤ ρ_f ℓ/(ρ_s h) of
//!   [`protocol::scene::added_mass`];
//! * at step 1, before its iterations, the probe: Arnoldi's method on J with the real
//!   solvers, J v ≈ (ũ(u⁰ + εv) − ũ(u⁰))/ε, from `coupling.stability_probe` probe velocities.
//!   Each probe is one ordinary Iterate exchange of step 1 (the participants roll back to the
//!   start of the step for every iteration after the first, so probes change nothing they
//!   compute afterwards); the step's own iterations follow with the next iteration numbers.
//!   The Ritz value of largest modulus estimates −μ_max; for a spectrum led by one mode, as
//!   added mass is (the uniform mode carries the whole water column), a few vectors suffice.
//!
//! The largest |Ritz value| is the interface amplification λ_max = γ_eff μ_max: the beam's
//! velocity answers a force through ũ = uⁿ + Δt((1 − γ)aⁿ + γ a), so with the fluid's
//! f = −M_a (u − uⁿ)/Δt the map's Jacobian is −γ (M_s + βΔt²K)⁻¹M_a (physics notes §6 write
//! the operator without γ; its μ_max ≈ 9.2 at the benchmark's d = 10 mm is what the probe
//! finds divided by γ = ½). From λ_max: constant relaxation converges only for
//! ω < 2/(1 + λ_max) (its dominant error is multiplied by 1 − ω(1 + λ_max)), and CSS, which
//! passes the interface error on to the next step multiplied by about λ_max, can be stable
//! only for λ_max < 1.

use crate::convergence::{norm, rms};
use crate::vector::dot;
use protocol::scene::Scene;
use protocol::scene::added_mass;
use protocol::{CouplerLink, DriverError, StepInfo};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::time::Instant;

/// The report, printed before the first step and written to `summary.json` (`stability`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Report {
    /// Measured: the spectral radius of the interface map ∂ũ/∂u, the factor by which one
    /// plain Gauss–Seidel iteration multiplies the dominant interface error.
    pub amplification: Option<f64>,
    /// The structure's velocity weight γ_eff = ∂ũ/∂(Δt a): γ = ½ − α (Newmark), (½ − α)(1 + α)
    /// (HHT-α); absent without a `[structure]` section (an external model).
    pub newmark_gamma: Option<f64>,
    /// μ_max, the largest eigenvalue of (M_s + βΔt²K)⁻¹M_a with the fluid's force
    /// f = −M_a (u − uⁿ)/Δt: the amplification divided by γ_eff.
    pub mu_max: Option<f64>,
    /// The geometric bound ρ_f ℓ/(ρ_s h) on μ_max, where the scene has one.
    pub mu_max_bound: Option<f64>,
    /// What the bound rests on, or why the scene has none.
    pub bound_basis: String,
    /// The probe's Ritz values [re, im] of ∂ũ/∂u, largest modulus first (≈ −γ μ).
    pub ritz_values: Vec<[f64; 2]>,
    /// Iterate exchanges the probe took (probe velocities + 1), at step 1.
    pub probe_iterations: u32,
    /// Wall time of the probe (s).
    pub probe_seconds: f64,
    /// `measured` (the probe), `bound` (the geometric bound alone) or `none`.
    pub basis: String,
    /// 2/(1 + amplification): the largest constant relaxation that converges (from the
    /// bound: a value that is safe but may be small).
    pub constant_relaxation_limit: Option<f64>,
    /// CSS can be stable only if the amplification is below 1: `false` when the measured one
    /// exceeds 1, `true` when it (or, with no probe, the bound's) is below 1, absent when
    /// only a bound above 1 is known.
    pub css_can_be_stable: Option<bool>,
}

/// The probe's measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// Ritz values [re, im], largest modulus first.
    pub ritz_values: Vec<[f64; 2]>,
    pub iterations: u32,
    pub seconds: f64,
    /// Compute time the fluid and the structure reported for the probe exchanges (s).
    pub fluid_seconds: f64,
    pub structure_seconds: f64,
}

/// γ_eff of the scene's structure integrator.
fn newmark_gamma(scene: &Scene) -> Option<f64> {
    use protocol::scene::structure::Integrator;
    scene.structure.as_ref().map(|s| {
        let gamma = 0.5 - s.alpha;
        match s.integrator {
            Integrator::Newmark => gamma,
            Integrator::Hht => gamma * (1.0 + s.alpha),
        }
    })
}

impl Report {
    /// The report from the scene's bound and, where a probe ran, its measurement.
    pub fn new(scene: &Scene, measured: Option<Measured>) -> Report {
        let (mu_max_bound, bound_basis) = match added_mass::bound(scene) {
            Ok(b) => (Some(b.mu), b.to_string()),
            Err(why) => (None, format!("no geometric bound: {why}")),
        };
        let gamma = newmark_gamma(scene);
        let mut report = Report {
            mu_max_bound,
            bound_basis,
            newmark_gamma: gamma,
            ..Report::default()
        };
        if let Some(m) = measured {
            report.amplification = m.ritz_values.first().map(|&[re, im]| re.hypot(im));
            report.ritz_values = m.ritz_values;
            report.probe_iterations = m.iterations;
            report.probe_seconds = m.seconds;
        }
        report.mu_max = report.amplification.zip(gamma).map(|(a, g)| a / g);
        let bound_amplification = mu_max_bound.zip(gamma).map(|(b, g)| b * g);
        let (amplification, basis) = match (report.amplification, bound_amplification) {
            (Some(a), _) => (Some(a), "measured"),
            (None, Some(b)) => (Some(b), "bound"),
            (None, None) => (None, "none"),
        };
        report.basis = basis.into();
        report.constant_relaxation_limit = amplification.map(|a| 2.0 / (1.0 + a));
        report.css_can_be_stable = match (report.amplification, bound_amplification) {
            (Some(a), _) => Some(a < 1.0),
            (None, Some(b)) if b < 1.0 => Some(true),
            _ => None,
        };
        report
    }

    /// Warnings for a scene whose own coupling settings the report says cannot work.
    pub fn warnings(&self, scene: &Scene) -> Vec<String> {
        use protocol::scene::coupling::{Accelerator, Scheme};
        let coupling = scene.coupling().cloned().unwrap_or_default();
        let mut out = Vec::new();
        if let (Scheme::Explicit, Some(false), Some(a)) =
            (coupling.scheme, self.css_can_be_stable, self.amplification)
        {
            out.push(format!(
                "the scene asks for CSS, which cannot be stable with an interface amplification of {a:.3} > 1: expect it to diverge"
            ));
        }
        if let (Scheme::Implicit, Accelerator::Constant { omega }, Some(limit), "measured") = (
            coupling.scheme,
            &coupling.accelerator,
            self.constant_relaxation_limit,
            self.basis.as_str(),
        ) && *omega >= limit
        {
            out.push(format!(
                "constant relaxation ω = {omega} is at or above its limit 2/(1 + amplification) = {limit:.4}: the iterations will not converge"
            ));
        }
        out
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "stability report")?;
        writeln!(f, "  added mass, from the geometry: {}", self.bound_basis)?;
        match (self.amplification, self.ritz_values.first()) {
            (Some(a), Some([re, im])) => {
                write!(
                    f,
                    "  measured at step 1 ({} probe iterations, {:.2} s): the interface map ∂ũ/∂u has spectral radius {a:.4} (Ritz value {re:.4}{im:+.4}i)",
                    self.probe_iterations, self.probe_seconds
                )?;
                match (self.mu_max, self.newmark_gamma) {
                    (Some(mu), Some(g)) => {
                        writeln!(f, ", i.e. μ_max = {a:.4}/γ = {mu:.4} (γ = {g})")?
                    }
                    _ => writeln!(f)?,
                }
            }
            _ => writeln!(f, "  measured: no probe (coupling.stability_probe = 0)")?,
        }
        match self.constant_relaxation_limit {
            Some(limit) => writeln!(
                f,
                "  constant relaxation converges only for ω < 2/(1 + amplification) = {limit:.4}{}",
                if self.basis == "bound" {
                    " (from the bound: safe, possibly small)"
                } else {
                    ""
                }
            )?,
            None => writeln!(f, "  constant relaxation: no limit known")?,
        }
        match (self.css_can_be_stable, self.amplification) {
            (Some(false), Some(a)) => write!(
                f,
                "  CSS cannot be stable: each staggered step passes the interface error on multiplied by about {a:.3} > 1"
            ),
            (Some(true), Some(a)) => write!(
                f,
                "  CSS can be stable: the interface amplification {a:.3} is below 1"
            ),
            (Some(true), None) => write!(f, "  CSS can be stable: even the bound is below 1"),
            _ => write!(f, "  CSS: unknown (no probe, and the bound exceeds 1)"),
        }
    }
}

/// A fixed pseudo-random unit vector (for an interface whose first residual is zero).
fn fallback_direction(n: usize) -> Vec<f64> {
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut v: Vec<f64> = (0..n)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        })
        .collect();
    let length = norm(&v);
    v.iter_mut().for_each(|x| *x /= length);
    v
}

/// Ritz values of the upper-Hessenberg `h` (m × m), largest modulus first.
fn ritz_values(h: &nalgebra::DMatrix<f64>) -> Vec<[f64; 2]> {
    let mut values: Vec<[f64; 2]> = h
        .complex_eigenvalues()
        .iter()
        .map(|z| [z.re, z.im])
        .collect();
    values.sort_by(|a, b| b[0].hypot(b[1]).total_cmp(&a[0].hypot(a[1])));
    values
}

/// Arnoldi on the interface map at the start of step 1: `vectors` probe velocities about
/// `u0` (the predictor) after one exchange at `u0` itself, sent as iterations 0, 1, …, m of
/// step 1. Returns the measurement; the step's own iterations continue at m + 1.
pub fn probe(
    link: &mut CouplerLink,
    dt: f64,
    u0: &[f64],
    vectors: u32,
) -> Result<Measured, DriverError> {
    let started = Instant::now();
    let n = u0.len();
    let info = |iteration: u32| StepInfo {
        step: 1,
        iteration,
        time: dt,
        dt,
    };
    let (mut fluid_seconds, mut structure_seconds) = (0.0, 0.0);
    let (reply, times) = link.iterate(&info(0), u0)?;
    (fluid_seconds, structure_seconds) = (
        fluid_seconds + times.fluid,
        structure_seconds + times.structure,
    );
    let tilde0 = reply.payload().to_vec();
    drop(reply);
    let mut iterations = 1;
    let residual: Vec<f64> = tilde0.iter().zip(u0).map(|(t, u)| t - u).collect();
    // Probes of 10 % of the step's own velocity scale: the map is linear in u for the
    // linear beam (and to O(ε) for the co-rotational one), far above the solvers' noise.
    let scale = rms(&residual).max(rms(&tilde0)).max(1e-6);
    let epsilon = 0.1 * scale * (n as f64).sqrt();
    let first = if norm(&residual) > 0.0 {
        let length = norm(&residual);
        residual.iter().map(|r| r / length).collect()
    } else {
        fallback_direction(n)
    };
    let k = (vectors as usize).min(n);
    let mut basis: Vec<Vec<f64>> = vec![first];
    let mut h = nalgebra::DMatrix::<f64>::zeros(k + 1, k);
    let mut m = 0;
    let mut trial = vec![0.0; n];
    for j in 0..k {
        for ((t, u), v) in trial.iter_mut().zip(u0).zip(&basis[j]) {
            *t = u + epsilon * v;
        }
        let (reply, times) = link.iterate(&info(iterations), &trial)?;
        fluid_seconds += times.fluid;
        structure_seconds += times.structure;
        iterations += 1;
        let mut w: Vec<f64> = reply
            .payload()
            .iter()
            .zip(&tilde0)
            .map(|(t, t0)| (t - t0) / epsilon)
            .collect();
        drop(reply);
        // Modified Gram–Schmidt, twice (the probes are few and the basis must stay orthogonal).
        for _ in 0..2 {
            for (i, v) in basis.iter().enumerate() {
                let c = dot(v, &w);
                h[(i, j)] += c;
                w.iter_mut().zip(v).for_each(|(x, y)| *x -= c * y);
            }
        }
        m = j + 1;
        let beta = norm(&w);
        h[(j + 1, j)] = beta;
        let size = h.view((0, 0), (j + 2, j + 1)).norm();
        if beta <= 1e-10 * size || j + 1 == k {
            break;
        }
        basis.push(w.iter().map(|x| x / beta).collect());
    }
    let square = h.view((0, 0), (m, m)).into_owned();
    Ok(Measured {
        ritz_values: ritz_values(&square),
        iterations,
        seconds: started.elapsed().as_secs_f64(),
        fluid_seconds,
        structure_seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ritz_values_of_a_diagonal_map_are_its_entries_largest_first() {
        let h = nalgebra::DMatrix::from_row_slice(
            3,
            3,
            &[-0.5, 1.0, 0.0, 0.0, -9.0, 2.0, 0.0, 0.0, 0.1],
        );
        let values = ritz_values(&h);
        assert_eq!(values.len(), 3);
        assert!((values[0][0] + 9.0).abs() < 1e-12 && values[0][1].abs() < 1e-12);
        assert!((values[1][0] + 0.5).abs() < 1e-12);
        assert!((values[2][0] - 0.1).abs() < 1e-12);
    }

    #[test]
    fn the_fallback_direction_is_a_unit_vector_with_every_component() {
        let v = fallback_direction(100);
        assert!((norm(&v) - 1.0).abs() < 1e-12);
        assert!(v.iter().all(|x| *x != 0.0));
    }
}
