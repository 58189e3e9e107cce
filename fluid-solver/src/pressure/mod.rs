//! The pressure Poisson equation (eq. 19): a non-symmetric sparse system, built and
//! factorised (or preconditioned) once per step and solved once per coupling iteration.
//!
//! Four solvers, chosen by `fluid.pressure_solver`:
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
//!   the preconditioner's quality. By default the LU does not interchange rows
//!   (`fluid.pressure_lu_pivoting = "static"`, `symmetric_lu.rs`): it is factorised on
//!   the structure of A + Aᵀ, about half of what partial pivoting must allow for.
//! * [`PressureSolverKind::Multigrid`]: the same GMRES, preconditioned by one V-cycle of
//!   smoothed-aggregation multigrid (`multigrid.rs`) of an earlier step's matrix, rebuilt
//!   by the same rules. Set-up and V-cycle cost O(N), so it wins at large N.
//!
//! Every solve starts from the [`Recycler`] guess: the minimal-residual combination of
//! the step's earlier solutions and the last steps' (re-imaged with this step's matrix).
//! After the first coupling iteration of a step a solve may also stop at an absolute
//! residual [`SolveContext::floor`]: the solver sets it to
//! `fluid.pressure_increment_tolerance` × ‖b − b′‖, so the increment of the pressure from
//! one coupling iteration to the next is solved to that relative accuracy (often by the
//! recycled guess alone, without an LU application).

mod krylov;
mod matrix;
mod multigrid;
mod preconditioner;
mod recycling;
mod symmetric_lu;

pub(crate) use krylov::{distance, norm};
pub use matrix::SparseMatrix;
pub use preconditioner::{CoarseCorrection, Lagged, LaggedKind, Preconditioner};
pub use recycling::Recycler;
pub use symmetric_lu::{KeptOrdering, SymmetricLu, symmetric_pattern};

use crate::error::FluidError;
use faer::linalg::solvers::Solve;
use krylov::{bicgstab, gmres, relax};
use preconditioner::{IncompleteLu, sparse_lu};
use protocol::scene::fluid::{LuOrdering, LuPivoting, PressureSolverKind};
use serde::{Deserialize, Serialize};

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
    /// `LaggedLu`, `Multigrid`: rebuild at the next step after a solve needed more
    /// iterations.
    pub refactor_iterations: usize,
    /// `LaggedLu`, `Multigrid`: rebuild at the latest after this many steps.
    pub refactor_steps: u64,
    /// `LaggedLu`: factorise in single precision.
    pub single_precision: bool,
    /// `LaggedLu`: static pivoting on A + Aᵀ's structure, or faer's partial pivoting.
    pub pivoting: LuPivoting,
    /// `LaggedLu` with static pivoting: the fill-reducing ordering.
    pub ordering: LuOrdering,
    /// `Multigrid`: the rows `[start, end)` of the fictitious particles, whose SPH(2)
    /// stencils on the body's truncated neighbourhoods are no Laplacian's: they are solved
    /// exactly (their block's sparse LU) after every V-cycle.
    pub body_rows: (usize, usize),
}

impl SolverOptions {
    /// The approximate inverse a lagged preconditioner builds.
    fn lagged_kind(&self) -> LaggedKind {
        match (self.kind, self.pivoting, self.single_precision) {
            (PressureSolverKind::Multigrid, _, _) => LaggedKind::Multigrid,
            (_, LuPivoting::Static, true) => LaggedKind::StaticSingleLu,
            (_, LuPivoting::Static, false) => LaggedKind::StaticDoubleLu,
            (_, LuPivoting::Partial, true) => LaggedKind::SingleLu,
            (_, LuPivoting::Partial, false) => LaggedKind::DoubleLu,
        }
    }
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
    /// GMRES preconditioned by the sparse LU or the multigrid hierarchy of a (possibly
    /// earlier step's) matrix.
    Lagged {
        lu: Box<Lagged>,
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
    /// `previous` is the last step's solver: a [`PreparedSolver::Lagged`] keeps its
    /// factorisation or hierarchy while it still served well (see the module docs).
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
            PressureSolverKind::LaggedLu | PressureSolverKind::Multigrid => {
                let (mut kept, mut served) = (None, None);
                let reusable = match previous {
                    Some(Self::Lagged { mut lu, .. })
                        if lu.size == n
                            && lu.serves(options.refactor_iterations)
                            && step.saturating_sub(lu.built) < options.refactor_steps =>
                    {
                        lu.worst = 0;
                        Some(lu)
                    }
                    Some(Self::Lagged { mut lu, .. }) => {
                        kept = lu.take_ordering();
                        served = Some(step.saturating_sub(lu.built));
                        None
                    }
                    _ => None,
                };
                let lu = match reusable {
                    Some(lu) => lu,
                    None => Box::new(Lagged::build(
                        matrix,
                        step,
                        options.lagged_kind(),
                        options.body_rows.0..options.body_rows.1,
                        ordering_after(options.ordering, served),
                        kept,
                    )?),
                };
                Ok(Self::Lagged { lu, options })
            }
        }
    }

    /// Step whose matrix the preconditioner or factorisation was built from.
    pub fn built_at(&self, step: u64) -> u64 {
        match self {
            Self::Lagged { lu, .. } => lu.built,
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
        self.solve_imaged(matrix, rhs, x, None, context)
    }

    /// [`PreparedSolver::solve`] that also writes A x into `image` when given: the Krylov
    /// solvers have it from their last true residual, so the caller needs no product of
    /// its own (the first guesses' basis takes the pair (A x, x)).
    pub fn solve_imaged(
        &mut self,
        matrix: &SparseMatrix,
        rhs: &[f64],
        x: &mut [f64],
        image: Option<&mut [f64]>,
        context: SolveContext,
    ) -> Result<SolveReport, FluidError> {
        let n = matrix.size();
        let rhs_norm = norm(rhs);
        if rhs_norm == 0.0 {
            x.fill(0.0);
            if let Some(image) = image {
                image.fill(0.0);
            }
            return Ok(SolveReport::default());
        }
        match self {
            Self::Lu(lu) => {
                x.copy_from_slice(rhs);
                lu.solve_transpose_in_place(faer::MatMut::from_column_major_slice_mut(x, n, 1));
                let mut ax = vec![0.0; n];
                matrix.multiply(x, &mut ax);
                if let Some(image) = image {
                    image.copy_from_slice(&ax);
                }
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
            } => {
                let report = bicgstab(
                    matrix,
                    preconditioner,
                    rhs,
                    rhs_norm,
                    x,
                    relax(*tolerance, context.floor, rhs_norm),
                    *max_iterations,
                    context,
                )?;
                if let Some(image) = image {
                    matrix.multiply(x, image);
                }
                Ok(report)
            }
            Self::Lagged { lu, options } => {
                // Kept only while a stale LU might have to be replaced and the solve retried.
                let guess = (lu.built != context.step).then(|| x.to_vec());
                let options = &SolverOptions {
                    tolerance: relax(options.tolerance, context.floor, rhs_norm),
                    ..*options
                };
                // A preconditioner built at an earlier step gets one GMRES cycle: one that
                // needs more no longer serves, and refactorising costs less than crawling on
                // (measured on scenes/elastic-gate.toml at d = 1 mm: stale-LU solves of up
                // to 10 s a step, where a refactorisation takes 0.4 s).
                let attempt = &SolverOptions {
                    max_iterations: if guess.is_some() {
                        options.max_iterations.min(krylov::GMRES_RESTART)
                    } else {
                        options.max_iterations
                    },
                    ..*options
                };
                let mut image = image;
                let first = gmres(
                    matrix,
                    lu,
                    rhs,
                    rhs_norm,
                    x,
                    image.as_deref_mut(),
                    attempt,
                    context,
                );
                let report = match first {
                    Ok(report) => report,
                    Err(_) if let Some(guess) = guess => {
                        // The stale LU no longer serves: factorise this step's matrix, retry.
                        let served = Some(context.step.saturating_sub(lu.built));
                        let kept = lu.take_ordering();
                        **lu = Lagged::build(
                            matrix,
                            context.step,
                            options.lagged_kind(),
                            options.body_rows.0..options.body_rows.1,
                            ordering_after(options.ordering, served),
                            kept,
                        )?;
                        x.copy_from_slice(&guess);
                        gmres(matrix, lu, rhs, rhs_norm, x, image, options, context)?
                    }
                    Err(e) => return Err(e),
                };
                lu.record(report.iterations);
                Ok(report)
            }
        }
    }
}

/// Steps an LU must have served before `LuOrdering::Auto` orders its successor by nested
/// dissection: computing that ordering costs about three numeric factorisations at 13 600
/// unknowns (the 80-across dam break, 45–60 ms against 14–20 ms) and saves about 5 % of
/// the factors' entries there, against 15 % on the benchmark, whose LU serves hundreds of
/// steps (docs/pressure-solvers.md).
const NESTED_DISSECTION_AFTER_STEPS: u64 = 5;

/// The ordering of a factorisation that follows an LU which served `served` steps (`None`:
/// the run's first, or the first after a checkpoint).
fn ordering_after(ordering: LuOrdering, served: Option<u64>) -> LuOrdering {
    match (ordering, served) {
        (LuOrdering::Auto, Some(steps)) if steps < NESTED_DISSECTION_AFTER_STEPS => LuOrdering::Amd,
        (LuOrdering::Auto, _) => LuOrdering::NestedDissection,
        (chosen, _) => chosen,
    }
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
            pivoting: LuPivoting::Static,
            ordering: LuOrdering::default(),
            body_rows: (0, 0),
        }
    }

    /// `auto` orders by nested dissection first and after a long-lived LU, by minimum
    /// degree after one rebuilt within a few steps; the explicit choices are kept.
    #[test]
    fn auto_ordering_follows_how_long_the_last_lu_served() {
        use LuOrdering::{Amd, Auto, NestedDissection};
        assert_eq!(ordering_after(Auto, None), NestedDissection);
        assert_eq!(
            ordering_after(Auto, Some(NESTED_DISSECTION_AFTER_STEPS)),
            NestedDissection
        );
        assert_eq!(
            ordering_after(Auto, Some(NESTED_DISSECTION_AFTER_STEPS - 1)),
            Amd
        );
        assert_eq!(ordering_after(Auto, Some(1)), Amd);
        assert_eq!(ordering_after(Amd, None), Amd);
        assert_eq!(ordering_after(NestedDissection, Some(1)), NestedDissection);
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
        for (kind, single_precision, pivoting) in [
            (PressureSolverKind::Lu, false, LuPivoting::Partial),
            (PressureSolverKind::Bicgstab, false, LuPivoting::Partial),
            (PressureSolverKind::LaggedLu, false, LuPivoting::Partial),
            (PressureSolverKind::LaggedLu, true, LuPivoting::Partial),
            (PressureSolverKind::LaggedLu, false, LuPivoting::Static),
            (PressureSolverKind::LaggedLu, true, LuPivoting::Static),
            (PressureSolverKind::Multigrid, false, LuPivoting::Partial),
        ] {
            let aggregates = Some(((0..n).map(|i| (i / 20) as u32).collect(), n / 20));
            let options = SolverOptions {
                single_precision,
                pivoting,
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
