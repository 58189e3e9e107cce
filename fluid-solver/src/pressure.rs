//! The pressure Poisson equation (eq. 19): a non-symmetric sparse system, built and
//! factorised (or preconditioned) once per step and solved once per coupling iteration.
//!
//! Three solvers, chosen by `fluid.pressure_solver`:
//! * [`PressureSolverKind::Lu`]: faer's sparse LU with partial pivoting. The CSR matrix of
//!   the PPE is the CSC matrix of its transpose, so Aᵀ is factorised and Aᵀᵀ x = b solved.
//! * [`PressureSolverKind::Bicgstab`]: BiCGSTAB with an ILU(0) preconditioner (right
//!   preconditioning), warm-started from the previous solution.
//! * [`PressureSolverKind::LaggedLu`] (default): restarted GMRES (right preconditioning)
//!   with the sparse LU of an *earlier* step's matrix as the preconditioner. Particle
//!   indices are stable and the particles move a fraction of a percent of d per step, so the
//!   old LU stays an excellent approximate inverse (measured at d = 10 mm: one
//!   preconditioned sweep reduces the residual by 1e-4 even ten steps after factorising).
//!   A solve then costs 1–3 LU solves instead of ~20 ILU(0) BiCGSTAB iterations, and the
//!   LU is rebuilt only when a step needed more than `fluid.pressure_refactor_iterations`
//!   GMRES iterations in one solve, after `fluid.pressure_refactor_steps` steps, when the
//!   number of unknowns changes, or when a solve with the stale LU fails. The factors are
//!   single precision by default (`fluid.pressure_lu_single_precision`): the triangular
//!   solves are memory-bound and twice as fast, and the lag, not the precision, limits
//!   the preconditioner's quality.
//!
//! Every solve starts from the [`Recycler`] guess: the minimal-residual combination of
//! the step's earlier solutions and the last steps' (re-imaged with this step's matrix).
//! After the first coupling iteration of a step a solve may also stop at an absolute
//! residual [`SolveContext::floor`]: the solver sets it to
//! `fluid.pressure_increment_tolerance` × ‖b − b′‖, so the increment of the pressure from
//! one coupling iteration to the next is solved to that relative accuracy (often by the
//! recycled guess alone, without an LU application).

use crate::error::FluidError;
use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use protocol::scene::fluid::PressureSolverKind;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// A square sparse matrix in CSR form with sorted column indices.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct SparseMatrix {
    /// `rows + 1` offsets.
    pub row_offsets: Vec<usize>,
    /// Column of every entry, sorted within a row.
    pub columns: Vec<usize>,
    /// Value of every entry.
    pub values: Vec<f64>,
}

impl SparseMatrix {
    /// Number of rows (= columns).
    pub fn size(&self) -> usize {
        self.row_offsets.len().saturating_sub(1)
    }

    /// Builds a matrix from per-row entry lists (columns need not be sorted; duplicates are
    /// summed).
    pub fn from_rows(mut rows: Vec<Vec<(usize, f64)>>) -> Self {
        // Sort and merge every row in place (in parallel), then concatenate.
        rows.par_iter_mut().for_each(|row| {
            row.sort_unstable_by_key(|e| e.0);
            row.dedup_by(|later, kept| {
                let same = later.0 == kept.0;
                if same {
                    kept.1 += later.1;
                }
                same
            });
        });
        let mut row_offsets = Vec::with_capacity(rows.len() + 1);
        row_offsets.push(0);
        for row in &rows {
            row_offsets.push(row_offsets.last().copied().unwrap_or(0) + row.len());
        }
        let total = row_offsets.last().copied().unwrap_or(0);
        let (mut columns, mut values) = (vec![0; total], vec![0.0; total]);
        let mut column_parts: Vec<&mut [usize]> = Vec::with_capacity(rows.len());
        let mut value_parts: Vec<&mut [f64]> = Vec::with_capacity(rows.len());
        let (mut c_rest, mut v_rest) = (columns.as_mut_slice(), values.as_mut_slice());
        for row in &rows {
            let (c, c_tail) = std::mem::take(&mut c_rest).split_at_mut(row.len());
            let (v, v_tail) = std::mem::take(&mut v_rest).split_at_mut(row.len());
            column_parts.push(c);
            value_parts.push(v);
            (c_rest, v_rest) = (c_tail, v_tail);
        }
        rows.par_iter()
            .zip(column_parts.into_par_iter().zip(value_parts))
            .with_min_len(256)
            .for_each(|(row, (c, v))| {
                for (k, &(column, value)) in row.iter().enumerate() {
                    c[k] = column;
                    v[k] = value;
                }
            });
        Self {
            row_offsets,
            columns,
            values,
        }
    }

    /// y = A x (rows in parallel).
    pub fn multiply(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut()
            .enumerate()
            .with_min_len(1024)
            .for_each(|(r, out)| {
                let range = self.row_offsets[r]..self.row_offsets[r + 1];
                *out = self.columns[range.clone()]
                    .iter()
                    .zip(&self.values[range])
                    .map(|(&c, &v)| v * x[c])
                    .sum();
            });
    }
}

/// ILU(0): L (unit lower) and U share the sparsity of A.
#[derive(Debug, Clone)]
struct IncompleteLu {
    factors: SparseMatrix,
    diagonal: Vec<usize>,
}

impl IncompleteLu {
    fn new(matrix: &SparseMatrix) -> Option<Self> {
        let n = matrix.size();
        let mut factors = matrix.clone();
        let mut diagonal = vec![usize::MAX; n];
        for r in 0..n {
            for k in matrix.row_offsets[r]..matrix.row_offsets[r + 1] {
                if matrix.columns[k] == r {
                    diagonal[r] = k;
                }
            }
            if diagonal[r] == usize::MAX {
                return None;
            }
        }
        let mut position = vec![usize::MAX; n];
        for r in 0..n {
            let range = factors.row_offsets[r]..factors.row_offsets[r + 1];
            for k in range.clone() {
                position[factors.columns[k]] = k;
            }
            for k in range.clone() {
                let c = factors.columns[k];
                if c >= r {
                    break;
                }
                let pivot = factors.values[diagonal[c]];
                if pivot == 0.0 {
                    return None;
                }
                let factor = factors.values[k] / pivot;
                factors.values[k] = factor;
                for m in diagonal[c] + 1..factors.row_offsets[c + 1] {
                    let p = position[factors.columns[m]];
                    if p != usize::MAX {
                        factors.values[p] -= factor * factors.values[m];
                    }
                }
            }
            for k in range {
                position[factors.columns[k]] = usize::MAX;
            }
        }
        Some(Self { factors, diagonal })
    }

    /// x = (LU)⁻¹ x.
    fn apply(&self, x: &mut [f64]) {
        let f = &self.factors;
        for r in 0..x.len() {
            let mut sum = x[r];
            for k in f.row_offsets[r]..self.diagonal[r] {
                sum -= f.values[k] * x[f.columns[k]];
            }
            x[r] = sum;
        }
        for r in (0..x.len()).rev() {
            let mut sum = x[r];
            for k in self.diagonal[r] + 1..f.row_offsets[r + 1] {
                sum -= f.values[k] * x[f.columns[k]];
            }
            x[r] = sum / f.values[self.diagonal[r]];
        }
    }
}

/// Two-level correction: piecewise-constant aggregates, Galerkin coarse matrix
/// A_c = Pᵀ A P factorised densely. It removes the smooth error modes (the whole-column
/// pressure shift of the added-mass response) that ILU(0) alone reduces slowly.
#[derive(Debug)]
pub struct CoarseCorrection {
    /// Aggregate of every unknown (`u32::MAX`: not in the coarse space).
    aggregate: Vec<u32>,
    size: usize,
    lu: faer::linalg::solvers::PartialPivLu<f64>,
}

impl CoarseCorrection {
    /// Builds A_c from `aggregate` (one id per unknown, ids `0..size`).
    pub fn new(matrix: &SparseMatrix, aggregate: Vec<u32>, size: usize) -> Self {
        let mut coarse = faer::Mat::<f64>::zeros(size, size);
        for r in 0..matrix.size() {
            let ar = aggregate[r];
            if ar == u32::MAX {
                continue;
            }
            for k in matrix.row_offsets[r]..matrix.row_offsets[r + 1] {
                let ac = aggregate[matrix.columns[k]];
                if ac != u32::MAX {
                    coarse[(ar as usize, ac as usize)] += matrix.values[k];
                }
            }
        }
        Self {
            aggregate,
            size,
            lu: coarse.partial_piv_lu(),
        }
    }

    /// z += P A_c⁻¹ Pᵀ r.
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        let mut coarse = vec![0.0; self.size];
        for (value, &a) in r.iter().zip(&self.aggregate) {
            if a != u32::MAX {
                coarse[a as usize] += value;
            }
        }
        self.lu
            .solve_in_place(faer::MatMut::from_column_major_slice_mut(
                &mut coarse,
                self.size,
                1,
            ));
        for (value, &a) in z.iter_mut().zip(&self.aggregate) {
            if a != u32::MAX {
                *value += coarse[a as usize];
            }
        }
    }
}

/// ILU(0) smoothing followed by the coarse correction.
#[derive(Debug)]
pub struct Preconditioner {
    ilu: IncompleteLu,
    coarse: Option<CoarseCorrection>,
}

impl Preconditioner {
    /// z = M⁻¹ r; `scratch` has the length of r.
    fn apply(&self, matrix: &SparseMatrix, r: &[f64], z: &mut [f64], scratch: &mut [f64]) {
        z.copy_from_slice(r);
        self.ilu.apply(z);
        if let Some(coarse) = &self.coarse {
            matrix.multiply(z, scratch);
            scratch.par_iter_mut().zip(r).for_each(|(s, r)| *s = r - *s);
            coarse.apply(scratch, z);
        }
    }
}

/// First guesses from earlier solutions: an orthonormal basis q_k of images A y_k of
/// earlier solutions y_k, so that x₀ = Σ_k (q_k · b) y_k minimises ‖b − A x‖ over their
/// span. Built at the start of a step from the last steps' solutions re-imaged with the
/// new matrix (the PPE solutions of consecutive steps and coupling iterations live close
/// to a low-dimensional space: hydrostatic part plus the added-mass responses to the
/// plate's few modes), then grown by every solve of the step (A p = b exactly).
#[derive(Debug, Default)]
pub struct Recycler {
    /// (q_k, y_k) with A y_k = q_k and q orthonormal.
    pairs: Vec<(Vec<f64>, Vec<f64>)>,
}

impl Recycler {
    /// A basis from earlier `solutions` (any step), imaged with `matrix`.
    pub fn new(matrix: &SparseMatrix, solutions: &[Vec<f64>]) -> Self {
        let mut recycler = Self::default();
        let n = matrix.size();
        for y in solutions.iter().filter(|y| y.len() == n) {
            let mut q = vec![0.0; n];
            matrix.multiply(y, &mut q);
            recycler.add(q, y.clone());
        }
        recycler
    }

    /// Adds a pair with A y = q, orthogonalised against the basis by classical Gram–Schmidt
    /// applied twice (one fused pass over the basis each); dropped if dependent.
    pub fn add(&mut self, mut q: Vec<f64>, mut y: Vec<f64>) {
        let original = norm(&q);
        if original == 0.0 || !original.is_finite() {
            return;
        }
        for _ in 0..2 {
            let c = self.coefficients(&q);
            self.subtract(&c, &mut q, Some(&mut y));
        }
        let length = norm(&q);
        if length <= 1e-10 * original {
            return;
        }
        q.par_iter_mut()
            .zip(y.par_iter_mut())
            .with_min_len(RECYCLER_CHUNK)
            .for_each(|(q, y)| {
                *q /= length;
                *y /= length;
            });
        self.pairs.push((q, y));
    }

    /// c_k = q_k · b for every basis vector, in one pass over the rows.
    fn coefficients(&self, b: &[f64]) -> Vec<f64> {
        let m = self.pairs.len();
        let pairs = &self.pairs;
        b.par_chunks(RECYCLER_CHUNK)
            .enumerate()
            .map(|(chunk, b)| {
                let offset = chunk * RECYCLER_CHUNK;
                pairs
                    .iter()
                    .map(|(q, _)| {
                        q[offset..offset + b.len()]
                            .iter()
                            .zip(b)
                            .map(|(q, b)| q * b)
                            .sum::<f64>()
                    })
                    .collect::<Vec<f64>>()
            })
            .reduce(
                || vec![0.0; m],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                    a
                },
            )
    }

    /// q −= Σ c_k q_k and y −= Σ c_k y_k (or, with `y = None`, only q), one pass.
    fn subtract(&self, c: &[f64], q: &mut [f64], y: Option<&mut [f64]>) {
        let pairs = &self.pairs;
        q.par_chunks_mut(RECYCLER_CHUNK)
            .enumerate()
            .for_each(|(chunk, q)| {
                let offset = chunk * RECYCLER_CHUNK;
                for ((qk, _), c) in pairs.iter().zip(c) {
                    for (q, qk) in q.iter_mut().zip(&qk[offset..]) {
                        *q -= c * qk;
                    }
                }
            });
        if let Some(y) = y {
            y.par_chunks_mut(RECYCLER_CHUNK)
                .enumerate()
                .for_each(|(chunk, y)| {
                    let offset = chunk * RECYCLER_CHUNK;
                    for ((_, yk), c) in pairs.iter().zip(c) {
                        for (y, yk) in y.iter_mut().zip(&yk[offset..]) {
                            *y -= c * yk;
                        }
                    }
                });
        }
    }

    /// The minimal-residual guess for `b` over the basis (`None` if empty).
    pub fn guess(&self, b: &[f64]) -> Option<Vec<f64>> {
        if self.pairs.is_empty() {
            return None;
        }
        let coefficients = self.coefficients(b);
        let pairs = &self.pairs;
        let mut x = vec![0.0; b.len()];
        x.par_chunks_mut(RECYCLER_CHUNK)
            .enumerate()
            .for_each(|(chunk, x)| {
                let offset = chunk * RECYCLER_CHUNK;
                for ((_, yk), c) in pairs.iter().zip(&coefficients) {
                    for (x, yk) in x.iter_mut().zip(&yk[offset..]) {
                        *x += c * yk;
                    }
                }
            });
        Some(x)
    }

    /// Size of the basis.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// Whether the basis is empty.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }
}

/// Rows per parallel chunk of the recycler's fused passes.
const RECYCLER_CHUNK: usize = 4096;

/// Where a solve ended.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SolveReport {
    /// Krylov iterations (0 for LU).
    pub iterations: usize,
    /// Final relative residual ‖b − A x‖ / ‖b‖.
    pub residual: f64,
}

/// How the PPE is solved (from the `[fluid]` scene section).
#[derive(Debug, Clone, Copy)]
pub struct SolverOptions {
    /// Solver kind.
    pub kind: PressureSolverKind,
    /// Krylov relative tolerance ‖b − A x‖ / ‖b‖.
    pub tolerance: f64,
    /// Krylov iteration limit per solve.
    pub max_iterations: usize,
    /// `LaggedLu`: refactorise at the next step after a solve needed more iterations.
    pub refactor_iterations: usize,
    /// `LaggedLu`: refactorise at the latest after this many steps.
    pub refactor_steps: u64,
    /// `LaggedLu`: factorise in single precision.
    pub single_precision: bool,
}

/// The sparse LU of an earlier step's PPE matrix, kept across steps as a preconditioner.
#[derive(Debug)]
pub struct LaggedLu {
    factors: LuFactors,
    /// Step whose matrix was factorised.
    built: u64,
    /// Unknowns of that matrix.
    size: usize,
    /// Most GMRES iterations of one solve since the last [`PreparedSolver::prepare`].
    worst: usize,
}

/// The factors of a [`LaggedLu`].
#[derive(Debug)]
enum LuFactors {
    /// f32 values, u32 indices: half the memory traffic of a triangular solve (the solve is
    /// memory-bound) at no cost in preconditioning quality, which the lag limits to ~1e-4
    /// anyway. GMRES keeps the preconditioned directions (flexible form) and works in f64.
    Single(faer::sparse::linalg::solvers::Lu<u32, f32>),
    /// f64 values.
    Double(faer::sparse::linalg::solvers::Lu<usize, f64>),
}

impl LaggedLu {
    fn factorise(matrix: &SparseMatrix, step: u64, single: bool) -> Result<Self, FluidError> {
        let n = matrix.size();
        let fail = |reason: String| FluidError::Factorisation {
            step,
            unknowns: n,
            reason,
        };
        let factors = if single && u32::try_from(matrix.values.len()).is_ok() {
            let symbolic = SymbolicSparseColMat::new_checked(
                n,
                n,
                matrix.row_offsets.iter().map(|&v| v as u32).collect(),
                None,
                matrix.columns.iter().map(|&v| v as u32).collect(),
            );
            let values = matrix.values.iter().map(|&v| v as f32).collect();
            let lu = SparseColMat::new(symbolic, values)
                .sp_lu()
                .map_err(|e| fail(format!("{e:?}")))?;
            LuFactors::Single(lu)
        } else {
            LuFactors::Double(sparse_lu(matrix, step)?)
        };
        Ok(Self {
            factors,
            built: step,
            size: n,
            worst: 0,
        })
    }

    /// z = (LU)⁻¹ z.
    fn apply(&self, z: &mut [f64]) {
        let n = z.len();
        match &self.factors {
            LuFactors::Single(lu) => {
                let mut w: Vec<f32> = z.iter().map(|&v| v as f32).collect();
                lu.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(
                    &mut w, n, 1,
                ));
                z.iter_mut().zip(&w).for_each(|(z, w)| *z = f64::from(*w));
            }
            LuFactors::Double(lu) => {
                lu.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(z, n, 1))
            }
        }
    }
}

/// faer's sparse LU of Aᵀ (the CSR arrays of A are the CSC arrays of Aᵀ).
fn sparse_lu(
    matrix: &SparseMatrix,
    step: u64,
) -> Result<faer::sparse::linalg::solvers::Lu<usize, f64>, FluidError> {
    let n = matrix.size();
    let symbolic = SymbolicSparseColMat::new_checked(
        n,
        n,
        matrix.row_offsets.clone(),
        None,
        matrix.columns.clone(),
    );
    let transpose = SparseColMat::new(symbolic, matrix.values.clone());
    transpose.sp_lu().map_err(|e| FluidError::Factorisation {
        step,
        unknowns: n,
        reason: format!("{e:?}"),
    })
}

/// The per-step prepared solver: factorisation or preconditioner of the step's matrix.
#[derive(Debug)]
pub enum PreparedSolver {
    /// Sparse LU of Aᵀ.
    Lu(Box<faer::sparse::linalg::solvers::Lu<usize, f64>>),
    /// ILU(0) (+ coarse correction) of A for BiCGSTAB.
    Bicgstab {
        preconditioner: Box<Preconditioner>,
        tolerance: f64,
        max_iterations: usize,
    },
    /// GMRES with a (possibly earlier step's) sparse LU as preconditioner.
    LaggedLu {
        lu: Box<LaggedLu>,
        options: SolverOptions,
    },
}

/// Identifies a solve in error messages.
#[derive(Debug, Clone, Copy)]
pub struct SolveContext {
    /// Time step index.
    pub step: u64,
    /// Coupling iteration.
    pub iteration: u32,
    /// Absolute residual ‖b − A x‖ at which the solve may stop even above the relative
    /// tolerance (0: the relative tolerance only).
    pub floor: f64,
}

impl PreparedSolver {
    /// Factorises or preconditions `matrix` (once per step). `aggregates` (one coarse id
    /// per unknown and the number of ids) enables the two-level BiCGSTAB preconditioner.
    /// `previous` is the last step's solver: a [`PreparedSolver::LaggedLu`] keeps its
    /// factorisation while it still served well (see the module docs).
    pub fn prepare(
        matrix: &SparseMatrix,
        options: SolverOptions,
        step: u64,
        aggregates: Option<(Vec<u32>, usize)>,
        previous: Option<Self>,
    ) -> Result<Self, FluidError> {
        let n = matrix.size();
        let fail = |reason: String| FluidError::Factorisation {
            step,
            unknowns: n,
            reason,
        };
        match options.kind {
            PressureSolverKind::Lu => Ok(Self::Lu(Box::new(sparse_lu(matrix, step)?))),
            PressureSolverKind::Bicgstab => {
                let ilu =
                    IncompleteLu::new(matrix).ok_or_else(|| fail("zero pivot in ILU(0)".into()))?;
                let coarse = aggregates
                    .filter(|a| a.1 > 0)
                    .map(|(a, size)| CoarseCorrection::new(matrix, a, size));
                Ok(Self::Bicgstab {
                    preconditioner: Box::new(Preconditioner { ilu, coarse }),
                    tolerance: options.tolerance,
                    max_iterations: options.max_iterations,
                })
            }
            PressureSolverKind::LaggedLu => {
                let reusable = match previous {
                    Some(Self::LaggedLu { mut lu, .. })
                        if lu.size == n
                            && lu.worst <= options.refactor_iterations
                            && step.saturating_sub(lu.built) < options.refactor_steps =>
                    {
                        lu.worst = 0;
                        Some(lu)
                    }
                    _ => None,
                };
                let lu = match reusable {
                    Some(lu) => lu,
                    None => Box::new(LaggedLu::factorise(matrix, step, options.single_precision)?),
                };
                Ok(Self::LaggedLu { lu, options })
            }
        }
    }

    /// Step whose matrix the preconditioner or factorisation was built from.
    pub fn built_at(&self, step: u64) -> u64 {
        match self {
            Self::LaggedLu { lu, .. } => lu.built,
            _ => step,
        }
    }

    /// Solves A x = b; `x` holds the warm start on entry (used by BiCGSTAB).
    pub fn solve(
        &mut self,
        matrix: &SparseMatrix,
        rhs: &[f64],
        x: &mut [f64],
        context: SolveContext,
    ) -> Result<SolveReport, FluidError> {
        let n = matrix.size();
        let rhs_norm = norm(rhs);
        if rhs_norm == 0.0 {
            x.fill(0.0);
            return Ok(SolveReport::default());
        }
        match self {
            Self::Lu(lu) => {
                x.copy_from_slice(rhs);
                lu.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(x, n, 1));
                let mut ax = vec![0.0; n];
                matrix.multiply(x, &mut ax);
                let residual = distance(rhs, &ax) / rhs_norm;
                if !residual.is_finite() || residual > 1e-6 {
                    return Err(FluidError::NotConverged {
                        step: context.step,
                        iteration: context.iteration,
                        krylov_iterations: 0,
                        residual,
                        tolerance: 1e-6,
                    });
                }
                Ok(SolveReport {
                    iterations: 0,
                    residual,
                })
            }
            Self::Bicgstab {
                preconditioner,
                tolerance,
                max_iterations,
            } => bicgstab(
                matrix,
                preconditioner,
                rhs,
                rhs_norm,
                x,
                relax(*tolerance, context.floor, rhs_norm),
                *max_iterations,
                context,
            ),
            Self::LaggedLu { lu, options } => {
                // Kept only while a stale LU might have to be replaced and the solve retried.
                let guess = (lu.built != context.step).then(|| x.to_vec());
                let options = &SolverOptions {
                    tolerance: relax(options.tolerance, context.floor, rhs_norm),
                    ..*options
                };
                let first = gmres(matrix, lu, rhs, rhs_norm, x, options, context);
                let report = match first {
                    Ok(report) => report,
                    Err(_) if let Some(guess) = guess => {
                        // The stale LU no longer serves: factorise this step's matrix, retry.
                        **lu = LaggedLu::factorise(matrix, context.step, options.single_precision)?;
                        x.copy_from_slice(&guess);
                        gmres(matrix, lu, rhs, rhs_norm, x, options, context)?
                    }
                    Err(e) => return Err(e),
                };
                lu.worst = lu.worst.max(report.iterations);
                Ok(report)
            }
        }
    }
}

/// The relative tolerance `tolerance`, loosened to the absolute `floor` on ‖b‖ = `rhs_norm`.
fn relax(tolerance: f64, floor: f64, rhs_norm: f64) -> f64 {
    if floor > 0.0 {
        tolerance.max(floor / rhs_norm)
    } else {
        tolerance
    }
}

fn norm(v: &[f64]) -> f64 {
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
const GMRES_RESTART: usize = 30;

/// Restarted GMRES(m) with right preconditioning by `m` (Saad & Schultz 1986), modified
/// Gram–Schmidt and Givens rotations. Convergence is decided on the true residual
/// ‖b − A x‖ / ‖b‖, recomputed whenever the Arnoldi estimate falls below the tolerance.
fn gmres(
    a: &SparseMatrix,
    m: &LaggedLu,
    b: &[f64],
    b_norm: f64,
    x: &mut [f64],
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
fn bicgstab(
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

#[cfg(test)]
mod tests {
    use super::*;

    fn options(kind: PressureSolverKind) -> SolverOptions {
        SolverOptions {
            kind,
            tolerance: 1e-12,
            max_iterations: 500,
            refactor_iterations: 4,
            refactor_steps: 200,
            single_precision: false,
        }
    }

    /// An LU of a perturbed matrix still preconditions the exact one: GMRES reaches the
    /// tolerance in a few iterations, and a badly stale LU is replaced, not a failure.
    #[test]
    fn lagged_lu_preconditions_a_drifted_matrix() {
        let n = 300;
        let matrix = |shift: f64| {
            SparseMatrix::from_rows(
                (0..n)
                    .map(|i| {
                        let mut row = vec![(i, 2.5 + shift * (i as f64 * 0.1).sin())];
                        if i > 0 {
                            row.push((i - 1, -1.4));
                        }
                        if i + 1 < n {
                            row.push((i + 1, -0.6 - shift));
                        }
                        row
                    })
                    .collect(),
            )
        };
        let old = matrix(0.0);
        for (shift, step) in [(1e-3, 2), (0.5, 3)] {
            let new = matrix(shift);
            let exact: Vec<f64> = (0..n).map(|i| (i as f64 * 0.05).cos()).collect();
            let mut b = vec![0.0; n];
            new.multiply(&exact, &mut b);
            let mut solver = PreparedSolver::prepare(
                &new,
                SolverOptions {
                    max_iterations: 3,
                    ..options(PressureSolverKind::LaggedLu)
                },
                step,
                None,
                Some(
                    PreparedSolver::prepare(
                        &old,
                        options(PressureSolverKind::LaggedLu),
                        1,
                        None,
                        None,
                    )
                    .expect("factorises"),
                ),
            )
            .expect("prepares");
            assert_eq!(solver.built_at(step), 1, "the old LU is reused");
            let mut x = vec![0.0; n];
            let context = SolveContext {
                step,
                iteration: 0,
                floor: 0.0,
            };
            let report = solver.solve(&new, &b, &mut x, context).expect("solves");
            assert!(report.residual <= 1e-12, "{report:?}");
            if shift > 0.1 {
                assert_eq!(solver.built_at(step), step, "stale LU replaced");
            }
        }
    }

    /// A non-symmetric 1D convection–diffusion matrix: LU and BiCGSTAB agree with the
    /// manufactured solution.
    #[test]
    fn both_solvers_solve_a_nonsymmetric_system() {
        let n = 400;
        let rows: Vec<Vec<(usize, f64)>> = (0..n)
            .map(|i| {
                let mut row = vec![(i, 2.5)];
                if i > 0 {
                    row.push((i - 1, -1.4));
                }
                if i + 1 < n {
                    row.push((i + 1, -0.6));
                }
                row
            })
            .collect();
        let a = SparseMatrix::from_rows(rows);
        let exact: Vec<f64> = (0..n).map(|i| (i as f64 * 0.05).sin()).collect();
        let mut b = vec![0.0; n];
        a.multiply(&exact, &mut b);
        let context = SolveContext {
            step: 1,
            iteration: 0,
            floor: 0.0,
        };
        for (kind, single_precision) in [
            (PressureSolverKind::Lu, false),
            (PressureSolverKind::Bicgstab, false),
            (PressureSolverKind::LaggedLu, false),
            (PressureSolverKind::LaggedLu, true),
        ] {
            let aggregates = Some(((0..n).map(|i| (i / 20) as u32).collect(), n / 20));
            let options = SolverOptions {
                single_precision,
                ..options(kind)
            };
            let mut solver =
                PreparedSolver::prepare(&a, options, 1, aggregates, None).expect("prepares");
            let mut x = vec![0.0; n];
            solver.solve(&a, &b, &mut x, context).expect("solves");
            let error = x
                .iter()
                .zip(&exact)
                .map(|(x, e)| (x - e).abs())
                .fold(0.0, f64::max);
            assert!(error < 1e-9, "{kind:?}: error {error}");
        }
    }
}
