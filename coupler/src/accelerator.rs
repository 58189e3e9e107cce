//! Accelerators: how the next interface velocity u^{l+1} is made from the current iterate u^l
//! and its residual r^{l+1} = ũ^{l+1} − u^l (physics notes §2: sign-corrected eqs. 43–45).

use protocol::scene::coupling::Accelerator as AcceleratorConfig;

/// Turns an iterate and its residual into the next iterate.
pub trait Accelerator: Send {
    /// Called before the first iteration of every time step.
    fn start_step(&mut self);
    /// Writes u^{l+1} into `next` from u^l (`current`) and r^{l+1} (`residual`); returns the
    /// relaxation factor used (1 for plain Gauss–Seidel).
    fn update(&mut self, current: &[f64], residual: &[f64], next: &mut [f64]) -> f64;
    /// Number of times the factor was clamped to its bound so far.
    fn clamped(&self) -> u64 {
        0
    }
    /// Short name for logs and summaries.
    fn name(&self) -> &'static str;
}

/// Builds the accelerator a scene asks for.
pub fn build(config: &AcceleratorConfig) -> Box<dyn Accelerator> {
    match config {
        AcceleratorConfig::None => Box::new(Constant {
            omega: 1.0,
            name: "none",
        }),
        AcceleratorConfig::Constant { omega } => Box::new(Constant {
            omega: *omega,
            name: "constant",
        }),
        AcceleratorConfig::Aitken {
            initial,
            bound,
            reuse_last_step,
        } => Box::new(Aitken::new(*initial, *bound, *reuse_last_step)),
    }
}

fn relax(current: &[f64], residual: &[f64], omega: f64, next: &mut [f64]) {
    for ((n, u), r) in next.iter_mut().zip(current).zip(residual) {
        *n = u + omega * r;
    }
}

/// Constant relaxation u^{l+1} = u^l + ω r^{l+1}; ω = 1 is plain block Gauss–Seidel.
#[derive(Debug, Clone)]
pub struct Constant {
    pub omega: f64,
    name: &'static str,
}

impl Constant {
    pub fn new(omega: f64) -> Self {
        Self {
            omega,
            name: "constant",
        }
    }
}

impl Accelerator for Constant {
    fn start_step(&mut self) {}
    fn update(&mut self, current: &[f64], residual: &[f64], next: &mut [f64]) -> f64 {
        relax(current, residual, self.omega, next);
        self.omega
    }
    fn name(&self) -> &'static str {
        self.name
    }
}

/// Aitken's dynamic relaxation (paper eq. 45):
/// ω^{l+1} = −ω^l · r^l·(r^{l+1} − r^l) / ‖r^{l+1} − r^l‖², clamped to |ω| ≤ bound.
#[derive(Debug, Clone)]
pub struct Aitken {
    initial: f64,
    bound: f64,
    reuse_last_step: bool,
    omega: f64,
    previous_residual: Vec<f64>,
    has_previous: bool,
    clamped: u64,
}

impl Aitken {
    pub fn new(initial: f64, bound: f64, reuse_last_step: bool) -> Self {
        Self {
            initial,
            bound,
            reuse_last_step,
            omega: initial,
            previous_residual: Vec::new(),
            has_previous: false,
            clamped: 0,
        }
    }
}

impl Accelerator for Aitken {
    fn start_step(&mut self) {
        self.omega = if self.reuse_last_step && self.has_previous {
            self.initial.min(self.omega.abs())
        } else {
            self.initial
        };
        self.has_previous = false;
    }

    fn update(&mut self, current: &[f64], residual: &[f64], next: &mut [f64]) -> f64 {
        if self.has_previous {
            let (mut numerator, mut denominator) = (0.0, 0.0);
            for (r_new, r_old) in residual.iter().zip(&self.previous_residual) {
                let change = r_new - r_old;
                numerator += r_old * change;
                denominator += change * change;
            }
            if denominator > 0.0 && denominator.is_finite() {
                let omega = -self.omega * numerator / denominator;
                if omega.abs() > self.bound {
                    self.clamped += 1;
                    self.omega = self.bound.copysign(omega);
                } else {
                    self.omega = omega;
                }
            }
        }
        self.previous_residual.clear();
        self.previous_residual.extend_from_slice(residual);
        self.has_previous = true;
        relax(current, residual, self.omega, next);
        self.omega
    }

    fn clamped(&self) -> u64 {
        self.clamped
    }

    fn name(&self) -> &'static str {
        "aitken"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The linear fixed point ũ = a − μ u (added-mass model, notes §6) has the root
    /// u* = a / (1 + μ). Each helper returns the residual norms of successive iterations.
    fn residuals(acc: &mut dyn Accelerator, a: &[f64], mu: &[f64], iterations: usize) -> Vec<f64> {
        let mut u = vec![0.0; a.len()];
        let mut next = u.clone();
        acc.start_step();
        let mut norms = Vec::new();
        for _ in 0..iterations {
            let r: Vec<f64> = u
                .iter()
                .zip(a)
                .zip(mu)
                .map(|((u, a), m)| a - m * u - u)
                .collect();
            norms.push(r.iter().map(|x| x * x).sum::<f64>().sqrt());
            acc.update(&u, &r, &mut next);
            std::mem::swap(&mut u, &mut next);
        }
        norms
    }

    #[test]
    fn constant_relaxation_contracts_by_one_minus_omega_times_one_plus_mu() {
        // |1 − ω(1 + μ)| = |1 − 0.12 · 6| = 0.28 per iteration.
        let mut c = Constant::new(0.12);
        let n = residuals(&mut c, &[1.0, -2.0, 0.5], &[5.0; 3], 6);
        for w in n.windows(2) {
            assert!((w[1] / w[0] - 0.28).abs() < 1e-12, "{n:?}");
        }
    }

    #[test]
    fn plain_gauss_seidel_amplifies_by_mu() {
        let mut c = Constant::new(1.0);
        let n = residuals(&mut c, &[1.0, 2.0], &[9.0, 9.0], 4);
        for w in n.windows(2) {
            assert!((w[1] / w[0] - 9.0).abs() < 1e-9, "{n:?}");
        }
    }

    #[test]
    fn aitken_solves_a_uniform_linear_problem_in_two_updates() {
        // One secant step recovers ω = 1/(1 + μ) exactly, so the third residual vanishes.
        let mut a = Aitken::new(0.1, 2.0, false);
        let n = residuals(&mut a, &[1.0, -3.0, 2.0], &[5.0; 3], 3);
        assert!((n[1] / n[0] - 0.4).abs() < 1e-12);
        assert!(n[2] / n[0] < 1e-14, "{n:?}");
        assert!((a.omega - 1.0 / 6.0).abs() < 1e-14);
    }

    #[test]
    fn aitken_beats_the_best_safe_constant_on_a_spread_spectrum() {
        let mu: Vec<f64> = (0..20).map(|i| 2.0 + 8.0 * i as f64 / 19.0).collect();
        let a: Vec<f64> = (0..20).map(|i| 1.0 + (i as f64).sin()).collect();
        let below = |n: &[f64]| n.iter().position(|x| x / n[0] < 1e-3).expect("converges");
        let aitken = below(&residuals(&mut Aitken::new(0.1, 2.0, false), &a, &mu, 200));
        let constant = below(&residuals(
            &mut Constant::new(0.9 * 2.0 / 11.0),
            &a,
            &mu,
            200,
        ));
        assert!(aitken < constant, "aitken {aitken} vs constant {constant}");
    }

    #[test]
    fn aitken_factor_is_clamped_and_counted() {
        let mut a = Aitken::new(0.1, 0.15, false);
        residuals(&mut a, &[1.0], &[5.0], 3);
        assert_eq!(a.omega, 0.15);
        assert!(a.clamped() >= 1);
    }

    #[test]
    fn aitken_restarts_from_the_initial_factor_each_step_unless_told_to_reuse() {
        let mut a = Aitken::new(0.1, 2.0, false);
        residuals(&mut a, &[1.0], &[5.0], 3);
        a.start_step();
        assert_eq!(a.omega, 0.1);
        let mut b = Aitken::new(0.5, 2.0, true);
        residuals(&mut b, &[1.0], &[5.0], 3); // ends at 1/6
        b.start_step();
        assert!((b.omega - 1.0 / 6.0).abs() < 1e-12);
    }
}
