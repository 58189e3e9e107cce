//! Krylov solvers of the PPE: restarted GMRES with the lagged LU, BiCGSTAB with ILU(0).

use super::preconditioner::{Lagged, Preconditioner};
use super::{SolveContext, SolveReport, SolverOptions, SparseMatrix};
use crate::error::FluidError;
use rayon::prelude::*;

/// The relative tolerance `tolerance`, loosened to the absolute `floor` on ‖b‖ = `rhs_norm`.
pub(super) fn relax(tolerance: f64, floor: f64, rhs_norm: f64) -> f64 {
    if floor > 0.0 {
        tolerance.max(floor / rhs_norm)
    } else {
        tolerance
    }
}

pub(crate) fn norm(v: &[f64]) -> f64 {
    v.par_iter()
        .with_min_len(4096)
        .map(|a| a * a)
        .sum::<f64>()
        .sqrt()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.par_iter()
        .zip(b)
        .with_min_len(4096)
        .map(|(x, y)| x * y)
        .sum()
}

/// ‖a − b‖ (rows in parallel).
pub(crate) fn distance(b: &[f64], ax: &[f64]) -> f64 {
    b.par_iter()
        .zip(ax)
        .with_min_len(4096)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// GMRES iterations between restarts.
pub(super) const GMRES_RESTART: usize = 30;

/// Restarted GMRES(m) with right preconditioning by `m` (Saad & Schultz 1986), modified
/// Gram–Schmidt and Givens rotations. Convergence is decided on the true residual
/// ‖b − A x‖ / ‖b‖, recomputed whenever the Arnoldi estimate falls below the tolerance;
/// `image`, when given, receives A x = b − r from that last residual.
#[allow(clippy::too_many_arguments)]
pub(super) fn gmres(
    a: &SparseMatrix,
    m: &Lagged,
    b: &[f64],
    b_norm: f64,
    x: &mut [f64],
    image: Option<&mut [f64]>,
    options: &SolverOptions,
    context: SolveContext,
) -> Result<SolveReport, FluidError> {
    let n = a.size();
    let tolerance = options.tolerance;
    let mut r = vec![0.0; n];
    let mut iterations = 0;
    let mut basis: Vec<Vec<f64>> = Vec::new();
    let mut directions: Vec<Vec<f64>> = Vec::new();
    let mut initial = None;
    loop {
        a.multiply(x, &mut r);
        r.par_iter_mut().zip(b).for_each(|(r, b)| *r = b - *r);
        let beta = norm(&r);
        let residual = beta / b_norm;
        let initial = *initial.get_or_insert(residual);
        if residual <= tolerance {
            tracing::debug!(
                step = context.step,
                iteration = context.iteration,
                initial,
                residual,
                iterations,
                "GMRES with lagged LU converged"
            );
            if let Some(image) = image {
                image
                    .par_iter_mut()
                    .zip(b)
                    .zip(&r)
                    .with_min_len(4096)
                    .for_each(|((ax, b), r)| *ax = b - r);
            }
            return Ok(SolveReport {
                iterations,
                residual,
            });
        }
        if iterations >= options.max_iterations || !residual.is_finite() {
            return Err(FluidError::NotConverged {
                step: context.step,
                iteration: context.iteration,
                krylov_iterations: iterations,
                residual,
                tolerance,
            });
        }
        // Arnoldi from v₀ = r / β.
        basis.truncate(0);
        let mut v0 = std::mem::take(&mut r);
        v0.par_iter_mut().for_each(|v| *v /= beta);
        basis.push(v0);
        let mut hessenberg: Vec<Vec<f64>> = Vec::new();
        let (mut cosines, mut sines): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
        let mut g = vec![beta];
        let mut used = 0;
        while used < GMRES_RESTART && iterations < options.max_iterations {
            let j = used;
            if directions.len() <= j {
                directions.push(vec![0.0; n]);
            }
            let z = &mut directions[j];
            z.copy_from_slice(&basis[j]);
            m.apply(z);
            let mut w = vec![0.0; n];
            a.multiply(z, &mut w);
            let mut h = vec![0.0; j + 2];
            for (i, v) in basis.iter().enumerate() {
                let hij = dot(&w, v);
                h[i] = hij;
                w.par_iter_mut().zip(v).for_each(|(w, v)| *w -= hij * v);
            }
            let w_norm = norm(&w);
            h[j + 1] = w_norm;
            for i in 0..j {
                let (c, s) = (cosines[i], sines[i]);
                let (hi, hk) = (h[i], h[i + 1]);
                h[i] = c * hi + s * hk;
                h[i + 1] = -s * hi + c * hk;
            }
            let radius = h[j].hypot(h[j + 1]);
            let (c, s) = if radius == 0.0 {
                (1.0, 0.0)
            } else {
                (h[j] / radius, h[j + 1] / radius)
            };
            h[j] = radius;
            h[j + 1] = 0.0;
            cosines.push(c);
            sines.push(s);
            g.push(-s * g[j]);
            g[j] *= c;
            hessenberg.push(h);
            used += 1;
            iterations += 1;
            let estimate = g[j + 1].abs() / b_norm;
            if estimate <= tolerance || w_norm == 0.0 || !estimate.is_finite() {
                break;
            }
            w.par_iter_mut().for_each(|w| *w /= w_norm);
            basis.push(w);
        }
        // y = H⁻¹ g (upper triangular), x += Z y.
        let mut y = vec![0.0; used];
        for i in (0..used).rev() {
            let tail: f64 = (i + 1..used).map(|k| hessenberg[k][i] * y[k]).sum();
            y[i] = (g[i] - tail) / hessenberg[i][i];
        }
        if y.iter().any(|v| !v.is_finite()) {
            return Err(FluidError::NotConverged {
                step: context.step,
                iteration: context.iteration,
                krylov_iterations: iterations,
                residual: f64::NAN,
                tolerance,
            });
        }
        let directions = &directions[..used];
        x.par_iter_mut()
            .enumerate()
            .with_min_len(1024)
            .for_each(|(i, x)| {
                *x += directions
                    .iter()
                    .zip(&y)
                    .map(|(z, y)| z[i] * y)
                    .sum::<f64>();
            });
        r = vec![0.0; n];
    }
}

/// Right-preconditioned BiCGSTAB (van der Vorst 1992).
pub(super) fn bicgstab(
    a: &SparseMatrix,
    m: &Preconditioner,
    b: &[f64],
    b_norm: f64,
    x: &mut [f64],
    tolerance: f64,
    max_iterations: usize,
    context: SolveContext,
) -> Result<SolveReport, FluidError> {
    let n = a.size();
    let mut r = vec![0.0; n];
    a.multiply(x, &mut r);
    r.par_iter_mut().zip(b).for_each(|(r, b)| *r = b - *r);
    let mut residual = norm(&r) / b_norm;
    if residual <= tolerance {
        return Ok(SolveReport {
            iterations: 0,
            residual,
        });
    }
    let r0 = r.clone();
    let (mut rho, mut alpha, mut omega) = (1.0, 1.0, 1.0);
    let mut v = vec![0.0; n];
    let mut p = vec![0.0; n];
    let mut p_hat = vec![0.0; n];
    let mut s_hat = vec![0.0; n];
    let mut t = vec![0.0; n];
    let mut scratch = vec![0.0; n];
    for iteration in 1..=max_iterations {
        let rho_next = dot(&r0, &r);
        if rho_next == 0.0 || !rho_next.is_finite() {
            break;
        }
        let beta = (rho_next / rho) * (alpha / omega);
        rho = rho_next;
        p.par_iter_mut()
            .zip(&r)
            .zip(&v)
            .for_each(|((p, r), v)| *p = r + beta * (*p - omega * v));
        m.apply(a, &p, &mut p_hat, &mut scratch);
        a.multiply(&p_hat, &mut v);
        alpha = rho / dot(&r0, &v);
        // s = r − α v, stored in r.
        r.par_iter_mut().zip(&v).for_each(|(r, v)| *r -= alpha * v);
        x.par_iter_mut()
            .zip(&p_hat)
            .for_each(|(x, p)| *x += alpha * p);
        residual = norm(&r) / b_norm;
        if residual <= tolerance {
            return Ok(SolveReport {
                iterations: iteration,
                residual,
            });
        }
        m.apply(a, &r, &mut s_hat, &mut scratch);
        a.multiply(&s_hat, &mut t);
        omega = dot(&t, &r) / dot(&t, &t);
        x.par_iter_mut()
            .zip(&s_hat)
            .for_each(|(x, s)| *x += omega * s);
        r.par_iter_mut().zip(&t).for_each(|(r, t)| *r -= omega * t);
        residual = norm(&r) / b_norm;
        if residual <= tolerance {
            return Ok(SolveReport {
                iterations: iteration,
                residual,
            });
        }
        if !residual.is_finite() || omega == 0.0 {
            break;
        }
    }
    Err(FluidError::NotConverged {
        step: context.step,
        iteration: context.iteration,
        krylov_iterations: max_iterations,
        residual,
        tolerance,
    })
}
