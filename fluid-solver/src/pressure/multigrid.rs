//! Smoothed-aggregation algebraic multigrid (Vaněk, Mandel & Brezina 1996) as an
//! approximate inverse of the PPE matrix, applied as one V-cycle per GMRES iteration.
//!
//! Its set-up costs a fifth to a seventh of the sparse LU's at 89 000–357 000 unknowns, so
//! it pays where the preconditioner must be rebuilt often (moving free surfaces); a solve
//! takes 9–15 V-cycles where the lagged LU takes 2–3 solves (measurements in
//! `docs/pressure-solvers.md`). The PPE matrix is not symmetric (the SPH(2) weights are per
//! particle) and not all of it is a Laplacian, so the hierarchy is built on a reduced
//! system:
//!
//! * the algebraic rows (positive diagonal, entries only in Laplacian rows: the walls'
//!   pressure extension, p = 0 at the free surface) are eliminated exactly, leaving the
//!   Schur complement S = A_KK − A_KE D_E⁻¹ A_EK;
//! * the rows of S are scaled to a positive diagonal;
//! * strength of connection: j is a strong neighbour of i when −a_ij ≥ θ √|a_ii a_jj|;
//! * aggregates of strongly connected particles, built greedily in three passes (roots with
//!   an untouched neighbourhood, then neighbours of those, then whatever is left);
//! * prolongation P = (I − ω D⁻¹ S) P₀ with P₀ piecewise constant on the aggregates and
//!   ω = 4 / (3 ρ(D⁻¹ S)), restriction R = Pᵀ, coarse matrix R S P (Galerkin);
//! * smoothing by Gauss–Seidel within blocks of rows and Jacobi between blocks (the rows of
//!   a block are swept in order, blocks in parallel): forward before the coarse correction,
//!   backward after it;
//! * the coarsest matrix (a few hundred unknowns) factorised densely;
//! * after the V-cycle, the fictitious particles' rows (whose stencils on the body's
//!   truncated neighbourhoods Gauss–Seidel does not smooth) solved exactly with the
//!   sparse LU of their block of S.
//!
//! The V-cycle is a fixed linear operator, so a stale hierarchy (an earlier step's matrix,
//! as with the lagged LU) still preconditions GMRES; GMRES keeps the preconditioned
//! directions, so it does not need the V-cycle to be symmetric.

use super::SparseMatrix;
use super::matrix::merge_entries;
use crate::error::FluidError;
use faer::linalg::solvers::Solve;
use rayon::prelude::*;

/// Strength threshold θ.
const STRENGTH: f64 = 0.08;
/// Coarsening stops at this many unknowns; the coarsest matrix is factorised densely.
const COARSEST: usize = 400;
/// Coarsening stops when a level keeps more than this fraction of its unknowns.
const STALLED: f64 = 0.7;
/// Most levels.
const MAX_LEVELS: usize = 12;
/// Rows per Gauss–Seidel block of the smoother.
const BLOCK: usize = 2048;

/// A sparse matrix in CSR form with `width` columns (P and R are rectangular).
#[derive(Debug, Clone, Default)]
struct Csr {
    offsets: Vec<usize>,
    columns: Vec<u32>,
    values: Vec<f64>,
    width: usize,
}

impl Csr {
    fn rows(&self) -> usize {
        self.offsets.len() - 1
    }

    fn from_rows(rows: Vec<Vec<(u32, f64)>>, width: usize) -> Self {
        let mut offsets = Vec::with_capacity(rows.len() + 1);
        offsets.push(0);
        for row in &rows {
            offsets.push(offsets.last().copied().unwrap_or(0) + row.len());
        }
        let mut columns = Vec::with_capacity(*offsets.last().unwrap_or(&0));
        let mut values = Vec::with_capacity(columns.capacity());
        for row in rows {
            for (c, v) in row {
                columns.push(c);
                values.push(v);
            }
        }
        Self {
            offsets,
            columns,
            values,
            width,
        }
    }

    fn from_square(a: &SparseMatrix) -> Self {
        Self {
            offsets: a.row_offsets.clone(),
            columns: a.columns.clone(),
            values: a.values.clone(),
            width: a.size(),
        }
    }

    fn row(&self, r: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let range = self.offsets[r]..self.offsets[r + 1];
        self.columns[range.clone()]
            .iter()
            .zip(&self.values[range])
            .map(|(&c, &v)| (c as usize, v))
    }

    /// Σ_{c ≠ r} a_rc x_c.
    fn off_diagonal_dot(&self, r: usize, x: &[f64]) -> f64 {
        self.row(r)
            .filter(|&(c, _)| c != r)
            .map(|(c, v)| v * x[c])
            .sum()
    }

    /// y = A x (rows in parallel).
    fn multiply(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut()
            .enumerate()
            .with_min_len(1024)
            .for_each(|(r, out)| *out = self.row(r).map(|(c, v)| v * x[c]).sum());
    }

    /// y += A x.
    fn multiply_add(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut()
            .enumerate()
            .with_min_len(1024)
            .for_each(|(r, out)| *out += self.row(r).map(|(c, v)| v * x[c]).sum::<f64>());
    }

    fn transpose(&self) -> Self {
        let mut counts = vec![0usize; self.width + 1];
        for &c in &self.columns {
            counts[c as usize + 1] += 1;
        }
        for k in 0..self.width {
            counts[k + 1] += counts[k];
        }
        let offsets = counts.clone();
        let mut next = counts;
        let mut columns = vec![0u32; self.columns.len()];
        let mut values = vec![0.0; self.values.len()];
        for r in 0..self.rows() {
            for (c, v) in self.row(r) {
                let k = next[c];
                next[c] += 1;
                columns[k] = r as u32;
                values[k] = v;
            }
        }
        Self {
            offsets,
            columns,
            values,
            width: self.rows(),
        }
    }

    /// C = A B (rows of C in parallel, a dense accumulator per thread).
    fn product(&self, b: &Csr) -> Csr {
        let width = b.width;
        let rows: Vec<Vec<(u32, f64)>> = (0..self.rows())
            .into_par_iter()
            .with_min_len(256)
            .map_init(
                || (vec![0.0f64; width], vec![false; width], Vec::new()),
                |(accumulator, used, touched), r| {
                    for (k, a) in self.row(r) {
                        for (c, v) in b.row(k) {
                            if !used[c] {
                                used[c] = true;
                                touched.push(c as u32);
                            }
                            accumulator[c] += a * v;
                        }
                    }
                    touched.sort_unstable();
                    let row = touched
                        .iter()
                        .map(|&c| (c, accumulator[c as usize]))
                        .filter(|&(_, v)| v != 0.0)
                        .collect();
                    for &c in touched.iter() {
                        accumulator[c as usize] = 0.0;
                        used[c as usize] = false;
                    }
                    touched.clear();
                    row
                },
            )
            .collect();
        Csr::from_rows(rows, width)
    }
}

/// One level of the hierarchy: its matrix, the smoother's inverse diagonal, and the
/// transfers to the next coarser level.
#[derive(Debug)]
struct Level {
    a: Csr,
    inverse_diagonal: Vec<f64>,
    prolongation: Csr,
    restriction: Csr,
}

/// The smoothed-aggregation hierarchy of a matrix whose rows have been scaled to a
/// positive diagonal.
#[derive(Debug)]
struct Hierarchy {
    levels: Vec<Level>,
    coarsest: faer::linalg::solvers::PartialPivLu<f64>,
    coarsest_size: usize,
}

impl Hierarchy {
    fn new(mut a: Csr, fail: impl Fn(String) -> FluidError) -> Result<Self, FluidError> {
        let mut levels = Vec::new();
        while a.rows() > COARSEST && levels.len() < MAX_LEVELS {
            let inverse_diagonal = inverse_diagonal(&a).ok_or_else(|| {
                fail(format!(
                    "multigrid level {}: a zero or non-finite diagonal entry",
                    levels.len()
                ))
            })?;
            let (aggregate, count) = aggregates(&a);
            if count == 0 || count as f64 > STALLED * a.rows() as f64 {
                break;
            }
            let prolongation = smoothed_prolongation(&a, &inverse_diagonal, &aggregate, count);
            let restriction = prolongation.transpose();
            let coarse = restriction.product(&a.product(&prolongation));
            levels.push(Level {
                a: std::mem::replace(&mut a, coarse),
                inverse_diagonal,
                prolongation,
                restriction,
            });
        }
        let size = a.rows();
        let mut dense = faer::Mat::<f64>::zeros(size, size);
        for r in 0..size {
            for (c, v) in a.row(r) {
                dense[(r, c)] += v;
            }
        }
        Ok(Self {
            levels,
            coarsest: dense.partial_piv_lu(),
            coarsest_size: size,
        })
    }

    /// x = V(b) from a zero guess at `level`.
    fn cycle(&self, level: usize, b: &[f64], x: &mut [f64]) {
        let Some(l) = self.levels.get(level) else {
            x.copy_from_slice(b);
            self.coarsest
                .solve_in_place(faer::MatMut::from_column_major_slice_mut(
                    x,
                    self.coarsest_size,
                    1,
                ));
            return;
        };
        x.fill(0.0);
        smooth(&l.a, &l.inverse_diagonal, b, x, false);
        let mut residual = vec![0.0; b.len()];
        l.a.multiply(x, &mut residual);
        residual
            .par_iter_mut()
            .zip(b)
            .for_each(|(r, b)| *r = b - *r);
        let mut coarse_b = vec![0.0; l.restriction.rows()];
        l.restriction.multiply(&residual, &mut coarse_b);
        let mut coarse_x = vec![0.0; coarse_b.len()];
        self.cycle(level + 1, &coarse_b, &mut coarse_x);
        l.prolongation.multiply_add(&coarse_x, x);
        smooth(&l.a, &l.inverse_diagonal, b, x, true);
    }
}

/// The multigrid preconditioner of a PPE matrix A (see the module docs): algebraic rows
/// eliminated, the V-cycle on the Schur complement S, then the body rows solved exactly.
#[derive(Debug)]
pub(super) struct Multigrid {
    full: Csr,
    /// Eliminated rows of A and their 1 / a_ii.
    eliminated: Vec<(usize, f64)>,
    /// The kept rows of A, in order (row of S → row of A).
    kept: Vec<usize>,
    /// S with its rows scaled to a positive diagonal (by `signs`).
    reduced: Csr,
    signs: Vec<f64>,
    hierarchy: Hierarchy,
    /// Rows of S solved exactly after the V-cycle, and the LU of their block of S.
    exact: Option<(Vec<usize>, faer::sparse::linalg::solvers::Lu<usize, f64>)>,
}

impl Multigrid {
    /// Builds the preconditioner of `matrix` (step `step`, for errors); the rows in
    /// `exact_rows` (the fictitious particles') are solved exactly after every V-cycle.
    pub(super) fn new(
        matrix: &SparseMatrix,
        step: u64,
        exact_rows: std::ops::Range<usize>,
    ) -> Result<Self, FluidError> {
        let full = Csr::from_square(matrix);
        let n = full.rows();
        let fail = |reason: String| FluidError::Factorisation {
            step,
            unknowns: n,
            reason,
        };
        let diagonal: Vec<f64> = (0..n)
            .map(|r| full.row(r).filter(|&(c, _)| c == r).map(|(_, v)| v).sum())
            .collect();
        if let Some(r) = diagonal.iter().position(|d| *d == 0.0 || !d.is_finite()) {
            return Err(fail(format!(
                "multigrid: diagonal entry {} of row {r}",
                diagonal[r]
            )));
        }
        // Algebraic rows (positive diagonal) that reference only Laplacian rows: D_E.
        let algebraic: Vec<bool> = diagonal.iter().map(|&d| d > 0.0).collect();
        let eliminate: Vec<bool> = (0..n)
            .map(|r| algebraic[r] && full.row(r).all(|(c, _)| c == r || !algebraic[c]))
            .collect();
        let kept: Vec<usize> = (0..n).filter(|&r| !eliminate[r]).collect();
        let mut index = vec![u32::MAX; n];
        for (k, &r) in kept.iter().enumerate() {
            index[r] = k as u32;
        }
        let eliminated: Vec<(usize, f64)> = (0..n)
            .filter(|&r| eliminate[r])
            .map(|r| (r, 1.0 / diagonal[r]))
            .collect();
        // S = A_KK − A_KE D_E⁻¹ A_EK, rows scaled to a positive diagonal: the PPE's
        // Laplacian rows have a negative one, and an aggregate summing rows of both signs
        // would cancel them in the coarse matrix.
        let rows: Vec<Vec<(usize, f64)>> = kept
            .par_iter()
            .map(|&r| {
                let sign = diagonal[r].signum();
                let mut row = Vec::new();
                for (c, v) in full.row(r) {
                    if eliminate[c] {
                        let scale = sign * v / diagonal[c];
                        row.extend(
                            full.row(c)
                                .filter(|&(j, _)| j != c)
                                .map(|(j, w)| (index[j] as usize, -scale * w)),
                        );
                    } else {
                        row.push((index[c] as usize, sign * v));
                    }
                }
                row
            })
            .collect();
        let signs: Vec<f64> = kept.iter().map(|&r| diagonal[r].signum()).collect();
        let reduced = Csr::from_square(&SparseMatrix::from_rows(rows));
        let exact_rows: Vec<usize> = exact_rows
            .filter(|&r| r < n && !eliminate[r])
            .map(|r| index[r] as usize)
            .collect();
        let exact = if exact_rows.is_empty() {
            None
        } else {
            let first = exact_rows[0];
            let block = SparseMatrix::from_rows(
                exact_rows
                    .iter()
                    .map(|&r| {
                        reduced
                            .row(r)
                            .filter_map(|(c, v)| {
                                let k = c.checked_sub(first)?;
                                (k < exact_rows.len() && exact_rows[k] == c).then_some((k, v))
                            })
                            .collect()
                    })
                    .collect(),
            );
            Some((exact_rows, super::preconditioner::sparse_lu(&block, step)?))
        };
        Ok(Self {
            hierarchy: Hierarchy::new(reduced.clone(), fail)?,
            full,
            eliminated,
            kept,
            reduced,
            signs,
            exact,
        })
    }

    /// Unknowns per level, fine to coarse.
    #[cfg(test)]
    pub(super) fn sizes(&self) -> Vec<usize> {
        let h = &self.hierarchy;
        let mut sizes: Vec<usize> = h.levels.iter().map(|l| l.a.rows()).collect();
        sizes.push(h.coarsest_size);
        sizes
    }

    /// z = M⁻¹ z.
    pub(super) fn apply(&self, z: &mut [f64]) {
        // b_S = S-signs · (r_K − A_KE D_E⁻¹ r_E).
        let mut scaled = vec![0.0; z.len()];
        for &(r, inverse) in &self.eliminated {
            scaled[r] = z[r] * inverse;
        }
        let b: Vec<f64> = self
            .kept
            .par_iter()
            .zip(&self.signs)
            .with_min_len(1024)
            .map(|(&r, sign)| sign * (z[r] - self.full.off_diagonal_dot(r, &scaled)))
            .collect();
        let mut y_kept = vec![0.0; b.len()];
        self.hierarchy.cycle(0, &b, &mut y_kept);
        if let Some((rows, lu)) = &self.exact {
            let mut local: Vec<f64> = rows
                .par_iter()
                .map(|&i| b[i] - self.reduced.row(i).map(|(c, v)| v * y_kept[c]).sum::<f64>())
                .collect();
            let m = local.len();
            lu.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(
                &mut local, m, 1,
            ));
            for (k, &i) in rows.iter().enumerate() {
                y_kept[i] += local[k];
            }
        }
        // y_E = D_E⁻¹ (r_E − A_EK y_K).
        let mut y = vec![0.0; z.len()];
        for (k, &r) in self.kept.iter().enumerate() {
            y[r] = y_kept[k];
        }
        for &(r, inverse) in &self.eliminated {
            y[r] = (z[r] - self.full.off_diagonal_dot(r, &y)) * inverse;
        }
        z.copy_from_slice(&y);
    }
}

/// 1 / a_ii of every row (`None` if one is zero or not finite).
fn inverse_diagonal(a: &Csr) -> Option<Vec<f64>> {
    (0..a.rows())
        .into_par_iter()
        .map(|r| {
            let d: f64 = a.row(r).filter(|&(c, _)| c == r).map(|(_, v)| v).sum();
            (d != 0.0 && d.is_finite()).then(|| 1.0 / d)
        })
        .collect()
}

/// One Gauss–Seidel sweep of A x = b within blocks of rows, Jacobi between blocks
/// (forward, or backward with `backward`).
fn smooth(a: &Csr, inverse_diagonal: &[f64], b: &[f64], x: &mut [f64], backward: bool) {
    let old = x.to_vec();
    x.par_chunks_mut(BLOCK)
        .enumerate()
        .for_each(|(block, chunk)| {
            let start = block * BLOCK;
            let end = start + chunk.len();
            let mut update = |i: usize| {
                let r = start + i;
                let mut sum = b[r];
                for (c, v) in a.row(r) {
                    if c != r {
                        let value = if (start..end).contains(&c) {
                            chunk[c - start]
                        } else {
                            old[c]
                        };
                        sum -= v * value;
                    }
                }
                chunk[i] = sum * inverse_diagonal[r];
            };
            let len = end - start;
            if backward {
                (0..len).rev().for_each(&mut update);
            } else {
                (0..len).for_each(&mut update);
            }
        });
}

/// Whether a_rc is a strong connection of row r (diagonal `d`).
fn strong(a_rc: f64, d_r: f64, d_c: f64) -> bool {
    -a_rc * d_r.signum() >= STRENGTH * (d_r * d_c).abs().sqrt()
}

/// Aggregate id of every row (`u32::MAX`: not in the coarse space) and the number of ids.
fn aggregates(a: &Csr) -> (Vec<u32>, usize) {
    let n = a.rows();
    let diagonal: Vec<f64> = (0..n)
        .map(|r| a.row(r).filter(|&(c, _)| c == r).map(|(_, v)| v).sum())
        .collect();
    let neighbours: Vec<Vec<u32>> = (0..n)
        .into_par_iter()
        .map(|r| {
            a.row(r)
                .filter(|&(c, v)| c != r && strong(v, diagonal[r], diagonal[c]))
                .map(|(c, _)| c as u32)
                .collect()
        })
        .collect();
    const NONE: u32 = u32::MAX;
    let mut aggregate = vec![NONE; n];
    let mut count = 0u32;
    // Pass 1: roots whose strong neighbourhood is untouched.
    for r in 0..n {
        if aggregate[r] != NONE || neighbours[r].is_empty() {
            continue;
        }
        if neighbours[r].iter().all(|&c| aggregate[c as usize] == NONE) {
            aggregate[r] = count;
            for &c in &neighbours[r] {
                aggregate[c as usize] = count;
            }
            count += 1;
        }
    }
    // Pass 2: join the aggregate of the strongest aggregated neighbour (as of pass 1).
    let first = aggregate.clone();
    for r in 0..n {
        if aggregate[r] != NONE {
            continue;
        }
        let best = a
            .row(r)
            .filter(|&(c, _)| c != r && first[c] != NONE && neighbours[r].contains(&(c as u32)))
            .max_by(|x, y| x.1.abs().total_cmp(&y.1.abs()));
        if let Some((c, _)) = best {
            aggregate[r] = first[c];
        }
    }
    // Pass 3: what is left, with its still free neighbours.
    for r in 0..n {
        if aggregate[r] != NONE || neighbours[r].is_empty() {
            continue;
        }
        aggregate[r] = count;
        for &c in &neighbours[r] {
            if aggregate[c as usize] == NONE {
                aggregate[c as usize] = count;
            }
        }
        count += 1;
    }
    (aggregate, count as usize)
}

/// Largest |λ| of D⁻¹ A, estimated by power iteration.
fn spectral_radius(a: &Csr, inverse_diagonal: &[f64]) -> f64 {
    let n = a.rows();
    let mut v: Vec<f64> = (0..n)
        .map(|i| 1.0 + 0.5 * (i as f64 * 0.618).sin())
        .collect();
    let mut w = vec![0.0; n];
    let mut radius = 1.0;
    for _ in 0..12 {
        a.multiply(&v, &mut w);
        w.par_iter_mut()
            .zip(inverse_diagonal)
            .for_each(|(w, d)| *w *= d);
        let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
        let previous = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm == 0.0 || !norm.is_finite() {
            break;
        }
        radius = norm / previous;
        v.par_iter_mut().zip(&w).for_each(|(v, w)| *v = w / norm);
    }
    radius
}

/// P = (I − ω D⁻¹ A) P₀ with P₀ the aggregates' indicator columns.
fn smoothed_prolongation(
    a: &Csr,
    inverse_diagonal: &[f64],
    aggregate: &[u32],
    count: usize,
) -> Csr {
    let omega = 4.0 / (3.0 * spectral_radius(a, inverse_diagonal).max(1e-12));
    let rows: Vec<Vec<(u32, f64)>> = (0..a.rows())
        .into_par_iter()
        .with_min_len(256)
        .map(|r| {
            let mut row: Vec<(u32, f64)> = Vec::new();
            if aggregate[r] != u32::MAX {
                row.push((aggregate[r], 1.0));
            }
            let scale = omega * inverse_diagonal[r];
            for (c, v) in a.row(r) {
                if aggregate[c] != u32::MAX {
                    row.push((aggregate[c], -scale * v));
                }
            }
            merge_entries(&mut row);
            row.retain(|e| e.1 != 0.0);
            row
        })
        .collect();
    Csr::from_rows(rows, count)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 5-point Laplacian of an m × m grid with Dirichlet boundaries, plus a small
    /// non-symmetric (convective) part.
    fn poisson(m: usize, skew: f64) -> SparseMatrix {
        let index = |i: usize, j: usize| i * m + j;
        SparseMatrix::from_rows(
            (0..m * m)
                .map(|k| {
                    let (i, j) = (k / m, k % m);
                    let mut row = vec![(k, 4.0)];
                    if i > 0 {
                        row.push((index(i - 1, j), -1.0 - skew));
                    }
                    if i + 1 < m {
                        row.push((index(i + 1, j), -1.0 + skew));
                    }
                    if j > 0 {
                        row.push((index(i, j - 1), -1.0));
                    }
                    if j + 1 < m {
                        row.push((index(i, j + 1), -1.0));
                    }
                    row
                })
                .collect(),
        )
    }

    /// Richardson iteration with the V-cycle: its contraction per cycle stays bounded
    /// away from 1 as the grid is refined (the property that makes the cost O(N)).
    #[test]
    fn one_v_cycle_reduces_the_error_independently_of_the_grid() {
        let mut rates = Vec::new();
        for m in [32, 64, 128] {
            let a = poisson(m, 0.2);
            let n = m * m;
            let mg = Multigrid::new(&a, 1, 0..0).expect("builds");
            assert!(mg.sizes().len() >= 2, "{m}: levels {:?}", mg.sizes());
            let exact: Vec<f64> = (0..n)
                .map(|k| ((k * 7919) % 1000) as f64 / 1000.0)
                .collect();
            let mut b = vec![0.0; n];
            a.multiply(&exact, &mut b);
            let mut x = vec![0.0; n];
            let mut r = b.clone();
            let error = |x: &[f64]| {
                x.iter()
                    .zip(&exact)
                    .map(|(x, e)| (x - e) * (x - e))
                    .sum::<f64>()
                    .sqrt()
            };
            let mut last = error(&x);
            let mut rate: f64 = 0.0;
            for cycle in 0..8 {
                let mut z = r.clone();
                mg.apply(&mut z);
                x.iter_mut().zip(&z).for_each(|(x, z)| *x += z);
                a.multiply(&x, &mut r);
                r.iter_mut().zip(&b).for_each(|(r, b)| *r = b - *r);
                let now = error(&x);
                if cycle >= 2 {
                    rate = rate.max(now / last);
                }
                last = now;
            }
            rates.push(rate);
        }
        eprintln!("contraction per V-cycle: {rates:?}");
        for (m, rate) in [32, 64, 128].iter().zip(&rates) {
            assert!(
                *rate < 0.5,
                "grid {m}: contraction {rate:.3} per V-cycle ({rates:?})"
            );
        }
    }
}
