//! Preconditioners of the PPE: ILU(0) with a two-level coarse correction (for BiCGSTAB),
//! and the sparse LU or multigrid hierarchy of an earlier step's matrix (for GMRES).

use super::SparseMatrix;
use super::multigrid::Multigrid;
use super::symmetric_lu::{KeptOrdering, Stored, SymmetricLu};
use crate::error::FluidError;
use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use protocol::scene::fluid::LuOrdering;
use rayon::prelude::*;

/// ILU(0): L (unit lower) and U share the sparsity of A.
#[derive(Debug, Clone)]
pub(super) struct IncompleteLu {
    factors: SparseMatrix,
    diagonal: Vec<usize>,
}

impl IncompleteLu {
    pub(super) fn new(matrix: &SparseMatrix) -> Option<Self> {
        let n = matrix.size();
        let mut factors = matrix.clone();
        let mut diagonal = vec![usize::MAX; n];
        for r in 0..n {
            for k in matrix.row_offsets[r]..matrix.row_offsets[r + 1] {
                if matrix.columns[k] as usize == r {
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
                position[factors.columns[k] as usize] = k;
            }
            for k in range.clone() {
                let c = factors.columns[k] as usize;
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
                    let p = position[factors.columns[m] as usize];
                    if p != usize::MAX {
                        factors.values[p] -= factor * factors.values[m];
                    }
                }
            }
            for k in range {
                position[factors.columns[k] as usize] = usize::MAX;
            }
        }
        Some(Self { factors, diagonal })
    }

    /// x = (LU)⁻¹ x.
    pub(super) fn apply(&self, x: &mut [f64]) {
        let f = &self.factors;
        for r in 0..x.len() {
            let mut sum = x[r];
            for k in f.row_offsets[r]..self.diagonal[r] {
                sum -= f.values[k] * x[f.columns[k] as usize];
            }
            x[r] = sum;
        }
        for r in (0..x.len()).rev() {
            let mut sum = x[r];
            for k in self.diagonal[r] + 1..f.row_offsets[r + 1] {
                sum -= f.values[k] * x[f.columns[k] as usize];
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
    pub(super) size: usize,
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
                let ac = aggregate[matrix.columns[k] as usize];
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
    pub(super) ilu: IncompleteLu,
    pub(super) coarse: Option<CoarseCorrection>,
}

impl Preconditioner {
    /// z = M⁻¹ r; `scratch` has the length of r.
    pub(super) fn apply(
        &self,
        matrix: &SparseMatrix,
        r: &[f64],
        z: &mut [f64],
        scratch: &mut [f64],
    ) {
        z.copy_from_slice(r);
        self.ilu.apply(z);
        if let Some(coarse) = &self.coarse {
            matrix.multiply(z, scratch);
            scratch.par_iter_mut().zip(r).for_each(|(s, r)| *s = r - *s);
            coarse.apply(scratch, z);
        }
    }
}

/// An approximate inverse of an earlier step's PPE matrix, kept across steps as the
/// preconditioner of GMRES: its sparse LU, or its multigrid hierarchy.
#[derive(Debug)]
pub struct Lagged {
    inverse: Inverse,
    /// Step whose matrix was factorised.
    pub(super) built: u64,
    /// Unknowns of that matrix.
    pub(super) size: usize,
    /// Most GMRES iterations of one solve since the last [`PreparedSolver::prepare`].
    pub(super) worst: usize,
    /// GMRES iterations of the first solve with a fresh multigrid hierarchy (the rebuild
    /// rule counts the iterations beyond these; `None` for an LU and before that solve).
    pub(super) baseline: Option<usize>,
}

/// What a [`Lagged`] preconditioner applies.
#[derive(Debug)]
enum Inverse {
    /// LU factors with f32 values, u32 indices: half the memory traffic of a triangular
    /// solve (the solve is memory-bound) at no cost in preconditioning quality, which the
    /// lag limits to ~1e-4 anyway. GMRES keeps the preconditioned directions (flexible form)
    /// and works in f64.
    Single(faer::sparse::linalg::solvers::Lu<u32, f32>),
    /// LU factors with f64 values.
    Double(faer::sparse::linalg::solvers::Lu<usize, f64>),
    /// LU without row interchanges on A + Aᵀ's structure, f32 factors.
    StaticSingle(SymmetricLu<f32>),
    /// The same with f64 factors.
    StaticDouble(SymmetricLu<f64>),
    /// One V-cycle of smoothed-aggregation multigrid.
    Multigrid(Box<Multigrid>),
}

/// Which approximate inverse a [`Lagged`] preconditioner builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaggedKind {
    /// Sparse LU with partial pivoting, f32 factors.
    SingleLu,
    /// Sparse LU with partial pivoting, f64 factors.
    DoubleLu,
    /// Sparse LU with static pivoting on A + Aᵀ's structure, f32 factors.
    StaticSingleLu,
    /// The same with f64 factors.
    StaticDoubleLu,
    /// Smoothed-aggregation multigrid.
    Multigrid,
}

impl Lagged {
    /// `body_rows`: the fictitious particles' rows (solved exactly by the multigrid);
    /// `ordering` and `kept`: the static-pivoting LU's fill-reducing ordering and an earlier
    /// factorisation's nested dissection ([`Lagged::take_ordering`]).
    pub(super) fn build(
        matrix: &SparseMatrix,
        step: u64,
        kind: LaggedKind,
        body_rows: std::ops::Range<usize>,
        ordering: LuOrdering,
        kept: Option<KeptOrdering>,
    ) -> Result<Self, FluidError> {
        let n = matrix.size();
        let fail = |reason: String| FluidError::Factorisation {
            step,
            unknowns: n,
            reason,
        };
        let inverse = match kind {
            LaggedKind::Multigrid => {
                Inverse::Multigrid(Box::new(Multigrid::new(matrix, step, body_rows)?))
            }
            LaggedKind::SingleLu if u32::try_from(matrix.values.len()).is_ok() => {
                let symbolic = SymbolicSparseColMat::new_checked(
                    n,
                    n,
                    matrix.row_offsets.iter().map(|&v| v as u32).collect(),
                    None,
                    matrix.columns.clone(),
                );
                let values = matrix.values.iter().map(|&v| v as f32).collect();
                let lu = SparseColMat::new(symbolic, values)
                    .sp_lu()
                    .map_err(|e| fail(format!("{e:?}")))?;
                Inverse::Single(lu)
            }
            LaggedKind::SingleLu | LaggedKind::DoubleLu => {
                Inverse::Double(sparse_lu(matrix, step)?)
            }
            LaggedKind::StaticSingleLu => {
                Inverse::StaticSingle(static_lu(matrix, step, ordering, kept).map_err(fail)?)
            }
            LaggedKind::StaticDoubleLu => {
                Inverse::StaticDouble(static_lu(matrix, step, ordering, kept).map_err(fail)?)
            }
        };
        Ok(Self {
            inverse,
            built: step,
            size: n,
            worst: 0,
            baseline: None,
        })
    }

    /// The nested-dissection ordering of a static-pivoting LU, for the next build.
    pub(super) fn take_ordering(&mut self) -> Option<KeptOrdering> {
        match &mut self.inverse {
            Inverse::StaticSingle(lu) => lu.take_ordering(),
            Inverse::StaticDouble(lu) => lu.take_ordering(),
            _ => None,
        }
    }

    /// Records a solve's GMRES iterations for the rebuild rule.
    pub(super) fn record(&mut self, iterations: usize) {
        if matches!(self.inverse, Inverse::Multigrid(_)) && self.baseline.is_none() {
            self.baseline = Some(iterations);
        }
        self.worst = self.worst.max(iterations);
    }

    /// Whether the preconditioner still serves: no solve since the last check needed more
    /// than `allowed` GMRES iterations (beyond a fresh hierarchy's own, for multigrid).
    pub(super) fn serves(&self, allowed: usize) -> bool {
        self.worst <= allowed + self.baseline.unwrap_or(0)
    }

    /// z = M⁻¹ z.
    pub(super) fn apply(&self, z: &mut [f64]) {
        let n = z.len();
        match &self.inverse {
            Inverse::Single(lu) => {
                let mut w: Vec<f32> = z.iter().map(|&v| v as f32).collect();
                lu.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(
                    &mut w, n, 1,
                ));
                z.iter_mut().zip(&w).for_each(|(z, w)| *z = f64::from(*w));
            }
            Inverse::Double(lu) => {
                lu.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(z, n, 1))
            }
            Inverse::StaticSingle(lu) => lu.apply(z),
            Inverse::StaticDouble(lu) => lu.apply(z),
            Inverse::Multigrid(mg) => mg.apply(z),
        }
    }
}

/// [`SymmetricLu`] of A; reports how many pivots it replaced.
fn static_lu<T: Stored>(
    matrix: &SparseMatrix,
    step: u64,
    ordering: LuOrdering,
    kept: Option<KeptOrdering>,
) -> Result<SymmetricLu<T>, String> {
    let lu = SymmetricLu::ordered(matrix, ordering, kept)?;
    if lu.perturbed > 0 {
        tracing::debug!(
            step,
            perturbed = lu.perturbed,
            "static-pivoting LU: pivots replaced by sqrt(eps) max|a_ij|"
        );
    }
    Ok(lu)
}

/// faer's sparse LU of Aᵀ (the CSR arrays of A are the CSC arrays of Aᵀ).
pub(super) fn sparse_lu(
    matrix: &SparseMatrix,
    step: u64,
) -> Result<faer::sparse::linalg::solvers::Lu<usize, f64>, FluidError> {
    let n = matrix.size();
    let symbolic = SymbolicSparseColMat::new_checked(
        n,
        n,
        matrix.row_offsets.clone(),
        None,
        matrix.columns.iter().map(|&c| c as usize).collect(),
    );
    let transpose = SparseColMat::new(symbolic, matrix.values.clone());
    transpose.sp_lu().map_err(|e| FluidError::Factorisation {
        step,
        unknowns: n,
        reason: format!("{e:?}"),
    })
}
