//! Accelerators: how the next interface velocity u^{l+1} is made from the current iterate u^l
//! and its residual r^{l+1} = ũ^{l+1} − u^l (physics notes §2: sign-corrected eqs. 43–45).

use crate::vector::{dot, subtract_then_dot};
use protocol::scene::coupling::Accelerator as AcceleratorConfig;

/// Turns an iterate and its residual into the next iterate.
pub trait Accelerator: Send {
    /// Called before the first iteration of every time step.
    fn start_step(&mut self);
    /// Writes u^{l+1} into `next` from u^l (`current`) and r^{l+1} (`residual`); returns the
    /// relaxation factor used (1 for plain Gauss–Seidel, NaN for a quasi-Newton update).
    fn update(&mut self, current: &[f64], residual: &[f64], next: &mut [f64]) -> f64;
    /// Number of times the factor was clamped to its bound so far.
    fn clamped(&self) -> u64 {
        0
    }
    /// Number of times a quasi-Newton model was thrown away within a step so far.
    fn restarts(&self) -> u64 {
        0
    }
    /// Short name for logs and summaries.
    fn name(&self) -> &'static str;
    /// Everything that carries over from one step to the next (Aitken's ω, IQN-ILS's
    /// columns), encoded for a checkpoint; empty for an accelerator without such state.
    fn save_state(&self) -> Vec<u8> {
        Vec::new()
    }
    /// Restores what [`Accelerator::save_state`] wrote.
    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), String> {
        if bytes.is_empty() {
            Ok(())
        } else {
            Err(format!(
                "`{}` keeps no state, the checkpoint holds some",
                self.name()
            ))
        }
    }
}

fn encode<T: serde::Serialize>(state: &T) -> Vec<u8> {
    bincode::serde::encode_to_vec(state, bincode::config::standard())
        .expect("accelerator state is plain data")
}

fn decode<T: serde::de::DeserializeOwned>(name: &str, bytes: &[u8]) -> Result<T, String> {
    bincode::serde::decode_from_slice(bytes, bincode::config::standard())
        .map(|(state, _)| state)
        .map_err(|e| format!("the checkpoint's `{name}` state does not decode: {e}"))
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
        AcceleratorConfig::IqnIls {
            initial,
            reuse_steps,
            filter,
            max_columns,
        } => Box::new(IqnIls::new(
            *initial,
            *reuse_steps as usize,
            *filter,
            *max_columns as usize,
        )),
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
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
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

    fn save_state(&self) -> Vec<u8> {
        encode(self)
    }

    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), String> {
        *self = decode(self.name(), bytes)?;
        Ok(())
    }
}

/// One column pair of the quasi-Newton model: a change of residual and the change of output
/// that came with it.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Column {
    residual: Vec<f64>,
    output: Vec<f64>,
}

/// A residual this many times the smallest of its step makes IQN-ILS restart from that
/// smallest one (see [`IqnIls`]).
const RESTART_GROWTH: f64 = 10.0;

/// IQN-ILS: u^{l+1} = ũ^l + W α, α = argmin ‖V α + r^l‖ (V: residual differences, W: output
/// differences), solved by modified Gram–Schmidt with a filter that drops near-dependent
/// columns; the columns of the last `reuse_steps` steps are kept.
///
/// Restart (at most once per step): when a residual exceeds [`RESTART_GROWTH`] times the
/// smallest of the step, or the model would correct the output by more than that many
/// times the residual, the model (this step's columns and the reused ones) no longer
/// describes the interface map — reused columns of steps whose free surface or contact
/// differed can point far off. The columns are dropped and the next iterate is the
/// constant-relaxation step from the best iterate of the step, as at a step's start. Measured on `scenes/elastic-gate.toml` (d = 1 mm, reuse 8): without
/// it the first update of step 751 raised the residual 965-fold and the run diverged; with
/// the residual test alone, the first update of step 769 gave an iterate of 12.5 m/s RMS,
/// which the coupler's velocity limit stopped before its residual was known.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct IqnIls {
    initial: f64,
    reuse_steps: usize,
    filter: f64,
    max_columns: usize,
    /// Columns of this step, oldest first.
    current: Vec<Column>,
    /// Columns of earlier steps, the newest step first.
    history: Vec<Vec<Column>>,
    /// Residual and output of the previous iteration of this step.
    previous: Option<(Vec<f64>, Vec<f64>)>,
    /// Columns dropped by the filter so far.
    filtered: u64,
    /// The iterate of this step with the smallest residual: (‖r‖, u, r).
    #[serde(default)]
    best: Option<(f64, Vec<f64>, Vec<f64>)>,
    /// Restarts so far.
    #[serde(default)]
    restarts: u64,
    /// Whether this step restarted already (once per step: after it the columns are this
    /// step's own, and a second restart would only repeat the relaxation step).
    #[serde(default)]
    restarted: bool,
    /// [`RESTART_GROWTH`] (infinite: never restart).
    #[serde(default = "restart_growth")]
    restart_growth: f64,
    /// Buffers reused from iteration to iteration (no state).
    #[serde(skip)]
    work: Workspace,
}

fn restart_growth() -> f64 {
    RESTART_GROWTH
}

/// The buffers of an IQN-ILS update, kept between iterations so that an iteration allocates
/// nothing once they have grown to size: the orthonormal basis Q and the triangle R of the
/// filtered QR, the indices of the kept columns, the output ũ, and columns dropped from the
/// history for reuse as new ones.
#[derive(Debug, Clone, Default)]
struct Workspace {
    q: Vec<Vec<f64>>,
    /// R by columns: `r[j][i]`, the coefficient of q_i in kept column j (i ≤ j).
    r: Vec<Vec<f64>>,
    kept: Vec<usize>,
    rhs: Vec<f64>,
    alpha: Vec<f64>,
    output: Vec<f64>,
    spare: Vec<Column>,
}

/// `buffer` resized to the length of `values` and filled with them (no allocation once grown).
fn copy_into(buffer: &mut Vec<f64>, values: &[f64]) {
    buffer.clear();
    buffer.extend_from_slice(values);
}

impl IqnIls {
    pub fn new(initial: f64, reuse_steps: usize, filter: f64, max_columns: usize) -> Self {
        Self {
            initial,
            reuse_steps,
            filter,
            max_columns,
            current: Vec::new(),
            history: Vec::new(),
            previous: None,
            filtered: 0,
            best: None,
            restarts: 0,
            restarted: false,
            restart_growth: RESTART_GROWTH,
            work: Workspace::default(),
        }
    }

    /// Columns filtered out as nearly dependent so far.
    pub fn filtered(&self) -> u64 {
        self.filtered
    }

    /// Drops every column and writes the constant-relaxation step from the step's best
    /// iterate into `next` (see the type's description).
    fn restart(&mut self, next: &mut [f64]) -> f64 {
        let (_, best_current, best_residual) = self.best.as_ref().expect("a best iterate");
        self.restarts += 1;
        self.restarted = true;
        self.work.spare.append(&mut self.current);
        self.work.spare.extend(self.history.drain(..).flatten());
        let (mut residual, mut output) = self.previous.take().unwrap_or_default();
        copy_into(&mut residual, best_residual);
        copy_into(&mut output, best_current);
        output
            .iter_mut()
            .zip(best_residual)
            .for_each(|(u, r)| *u += r);
        self.previous = Some((residual, output));
        relax(best_current, best_residual, self.initial, next);
        self.initial
    }
}

impl Accelerator for IqnIls {
    fn start_step(&mut self) {
        let finished = std::mem::take(&mut self.current);
        if self.reuse_steps > 0 && !finished.is_empty() {
            self.history.insert(0, finished);
            if self.history.len() > self.reuse_steps {
                let dropped = self.history.split_off(self.reuse_steps);
                self.work.spare.extend(dropped.into_iter().flatten());
            }
        } else {
            self.work.spare.extend(finished);
        }
        // This step's first iteration has no predecessor; its buffers wait in `spare`.
        if let Some((residual, output)) = self.previous.take() {
            self.work.spare.push(Column { residual, output });
        }
        self.best = None;
        self.restarted = false;
    }

    fn update(&mut self, current: &[f64], residual: &[f64], next: &mut [f64]) -> f64 {
        let norm = dot(residual, residual).sqrt();
        if self
            .best
            .as_ref()
            .is_some_and(|b| norm > self.restart_growth * b.0)
            && !self.restarted
        {
            return self.restart(next);
        }
        match &mut self.best {
            Some(best) if norm >= best.0 => {}
            Some(best) => {
                best.0 = norm;
                copy_into(&mut best.1, current);
                copy_into(&mut best.2, residual);
            }
            None => self.best = Some((norm, current.to_vec(), residual.to_vec())),
        }
        let Self {
            current: columns_now,
            history,
            previous,
            work,
            filter,
            filtered,
            max_columns,
            initial,
            ..
        } = self;
        let output = &mut work.output;
        copy_into(output, current);
        output.iter_mut().zip(residual).for_each(|(u, r)| *u += r);
        match previous {
            Some((r_old, out_old)) => {
                let mut column = work.spare.pop().unwrap_or_else(|| Column {
                    residual: Vec::new(),
                    output: Vec::new(),
                });
                column.residual.clear();
                column
                    .residual
                    .extend(residual.iter().zip(r_old.iter()).map(|(a, b)| a - b));
                column.output.clear();
                column
                    .output
                    .extend(output.iter().zip(out_old.iter()).map(|(a, b)| a - b));
                columns_now.push(column);
                copy_into(r_old, residual);
                copy_into(out_old, output);
            }
            None => {
                let (mut r_old, mut out_old) = work
                    .spare
                    .pop()
                    .map(|c| (c.residual, c.output))
                    .unwrap_or_default();
                copy_into(&mut r_old, residual);
                copy_into(&mut out_old, output);
                *previous = Some((r_old, out_old));
            }
        }

        // Newest first: this step's columns, then those of earlier steps.
        let max_columns = *max_columns;
        let columns = || {
            columns_now
                .iter()
                .rev()
                .chain(history.iter().flatten())
                .take(max_columns)
        };
        // Modified Gram–Schmidt of V with the filter: V_kept = Q R.
        work.kept.clear();
        let mut k = 0;
        for (position, column) in columns().enumerate() {
            if work.q.len() <= k {
                work.q.push(Vec::new());
                work.r.push(Vec::new());
            }
            let coefficients = &mut work.r[k];
            coefficients.clear();
            let (done, rest) = work.q.split_at_mut(k);
            let w = &mut rest[0];
            copy_into(w, &column.residual);
            let original = dot(w, w).sqrt();
            // Modified Gram–Schmidt, each subtraction fused with the next coefficient: one
            // pass over w per kept column (the last one's dot is not needed).
            let mut c = done.first().map_or(0.0, |q0| dot(q0, w));
            for (i, qi) in done.iter().enumerate() {
                coefficients.push(c);
                c = subtract_then_dot(w, c, qi, done.get(i + 1).unwrap_or(qi));
            }
            let length = dot(w, w).sqrt();
            if original == 0.0 || length < *filter * original {
                *filtered += 1;
                continue;
            }
            w.iter_mut().for_each(|x| *x /= length);
            coefficients.push(length);
            work.kept.push(position);
            k += 1;
        }
        if k == 0 {
            relax(current, residual, *initial, next);
            return *initial;
        }
        // R α = Qᵀ(−r) by back substitution.
        work.rhs.clear();
        work.rhs
            .extend(work.q[..k].iter().map(|qi| -dot(qi, residual)));
        work.alpha.clear();
        work.alpha.resize(k, 0.0);
        for i in (0..k).rev() {
            let mut s = work.rhs[i];
            for j in i + 1..k {
                s -= work.r[j][i] * work.alpha[j];
            }
            work.alpha[i] = s / work.r[i][i];
        }
        next.copy_from_slice(output);
        let mut kept = work.kept.iter().zip(&work.alpha).peekable();
        for (position, column) in columns().enumerate() {
            let Some(&(&at, &a)) = kept.peek() else {
                break;
            };
            if at == position {
                next.iter_mut()
                    .zip(&column.output)
                    .for_each(|(x, w)| *x += a * w);
                kept.next();
            }
        }
        // A sound model corrects the output by at most about ‖r‖ (−r μ/(1 + μ) on the
        // added-mass model); a correction of many ‖r‖ comes from columns that describe
        // another map, and the iterate it gives is not tried.
        let correction = next
            .iter()
            .zip(output.iter())
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        if correction > self.restart_growth * norm && !self.restarted {
            return self.restart(next);
        }
        f64::NAN
    }

    fn restarts(&self) -> u64 {
        self.restarts
    }

    fn name(&self) -> &'static str {
        "iqn-ils"
    }

    fn save_state(&self) -> Vec<u8> {
        encode(self)
    }

    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), String> {
        *self = decode(self.name(), bytes)?;
        Ok(())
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

    fn iterations_to(norms: &[f64], epsilon: f64) -> usize {
        1 + norms
            .iter()
            .position(|x| x / norms[0] < epsilon)
            .expect("converges")
    }

    #[test]
    fn iqn_ils_solves_a_problem_with_three_distinct_added_masses_in_few_iterations() {
        // Three distinct eigenvalues: after three differences the least-squares model is the
        // exact inverse on the residual's Krylov space, so the residual vanishes.
        let mu: Vec<f64> = (0..30).map(|i| [2.0, 5.0, 8.0][i % 3]).collect();
        let a: Vec<f64> = (0..30).map(|i| 1.0 + 0.1 * i as f64).collect();
        let mut iqn = IqnIls::new(0.1, 0, 1e-10, 100);
        let n = residuals(&mut iqn, &a, &mu, 6);
        assert!(n[4] / n[0] < 1e-10, "{n:?}");
        let aitken = residuals(&mut Aitken::new(0.1, 2.0, false), &a, &mu, 200);
        assert!(iterations_to(&n, 1e-3) < iterations_to(&aitken, 1e-3));
    }

    #[test]
    fn iqn_ils_reusing_the_last_step_starts_converged_on_a_linear_problem() {
        let mu: Vec<f64> = (0..30).map(|i| [2.0, 5.0, 8.0][i % 3]).collect();
        let first: Vec<f64> = (0..30).map(|i| 1.0 + 0.1 * i as f64).collect();
        // A load pattern of the same shape (as between consecutive time steps): the residual
        // lies in the space the first step's differences spanned.
        let second: Vec<f64> = first.iter().map(|a| -3.0 * a).collect();
        let mut reuse = IqnIls::new(0.1, 1, 1e-10, 100);
        residuals(&mut reuse, &first, &mu, 6);
        // The next step's first update already uses the inverse learnt in the first.
        let n = residuals(&mut reuse, &second, &mu, 3);
        assert!(n[1] / n[0] < 1e-8, "{n:?}");
        let mut fresh = IqnIls::new(0.1, 0, 1e-10, 100);
        residuals(&mut fresh, &first, &mu, 6);
        let m = residuals(&mut fresh, &second, &mu, 3);
        assert!(m[1] / m[0] > 0.1, "{m:?}");
    }

    #[test]
    fn iqn_ils_restarts_when_reused_columns_describe_another_map() {
        // Step 1 learns light added masses 0.05, 0.1, 0.2; in step 2 they are 8, 12, 16 (a
        // contact or a new wetted face changed the interface map). The reused inverse then
        // overshoots and the residual grows tenfold. Built on, that iterate leads to another
        // as bad (on a nonlinear map, or against `coupling.velocity_limit`, that is where a
        // run is lost); the restart drops the model, goes back to the step's best iterate and
        // converges one iteration behind a fresh IQN-ILS.
        let first: Vec<f64> = (0..30).map(|i| [0.05, 0.1, 0.2][i % 3]).collect();
        let second: Vec<f64> = (0..30).map(|i| [8.0, 12.0, 16.0][i % 3]).collect();
        let a: Vec<f64> = (0..30).map(|i| 1.0 + 0.1 * i as f64).collect();
        let b: Vec<f64> = a.iter().map(|a| -3.0 * a).collect();
        let run = |growth: f64, reuse: usize| {
            let mut iqn = IqnIls::new(0.1, reuse, 1e-10, 100);
            iqn.restart_growth = growth;
            residuals(&mut iqn, &a, &first, 6);
            let n = residuals(&mut iqn, &b, &second, 12);
            (iqn.restarts(), n)
        };
        let (restarts, n) = run(RESTART_GROWTH, 1);
        let (_, stale) = run(f64::INFINITY, 1);
        let (fresh_restarts, fresh) = run(RESTART_GROWTH, 0);
        println!("step 2: restarted {n:?}\nstale model {stale:?}\nno reuse {fresh:?}");
        assert_eq!((restarts, fresh_restarts), (1, 0));
        let converged = |n: &[f64]| n.iter().position(|x| x / n[0] < 1e-8);
        let (with, without) = (converged(&n), converged(&fresh));
        assert!(
            with.is_some() && with <= without.map(|k| k + 1),
            "{n:?} vs {fresh:?}"
        );
        // The iterate after the jump: back below the step's first residual with the restart,
        // still ten times above it without.
        assert!(n[1] > RESTART_GROWTH * n[0] && stale[1] == n[1]);
        assert!(n[2] < n[0], "{n:?}");
        assert!(stale[2] > RESTART_GROWTH * n[0], "{stale:?}");
    }

    #[test]
    fn iqn_ils_filters_dependent_columns() {
        // With one added mass every residual difference is parallel to the first: reused
        // columns repeat it and must be dropped; every step still converges in two updates.
        let mut iqn = IqnIls::new(0.1, 3, 1e-8, 100);
        for _ in 0..3 {
            let n = residuals(&mut iqn, &[1.0, 2.0], &[5.0, 5.0], 4);
            assert!(n[2] / n[0] < 1e-10, "{n:?}");
        }
        assert!(iqn.filtered() > 0);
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
