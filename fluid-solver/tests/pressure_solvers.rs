//! The PPE solvers on the benchmark's own matrix (tests/plate.toml at d = 25 mm, 3 600
//! unknowns, walls, a free surface and the plate's fictitious particles): GMRES with the
//! multigrid preconditioner reaches the lagged LU's solution, in few iterations, also
//! with a hierarchy built from an older step's matrix.

use fluid_solver::pressure::{PreparedSolver, SolveContext, SolverOptions, SparseMatrix};
use fluid_solver::setup;
use protocol::scene::Scene;
use protocol::scene::fluid::PressureSolverKind;
use std::path::Path;

/// The PPE matrices of the first `steps` steps of the plate scene (the plate moving up
/// and down a little, so that the matrices drift as in a coupled run), and the rows of its
/// fictitious particles.
fn matrices(steps: u64) -> (Vec<SparseMatrix>, (usize, usize)) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/plate.toml");
    let sets = [
        "scene.spacing=0.025".to_string(),
        "time.step=1.25e-3".to_string(),
    ];
    let scene = Scene::load(&path, &sets).expect("plate scene parses");
    let mut solver = setup::solver::<2>(&scene, None).expect("solver builds");
    let start = solver.particles.fictitious_start();
    let out = solver
        .pressure_matrices_with_oscillating_bodies(scene.time.step, steps)
        .expect("steps run");
    let n = out[0].size();
    (out, (start, n))
}

fn options(kind: PressureSolverKind, body_rows: (usize, usize)) -> SolverOptions {
    SolverOptions {
        kind,
        tolerance: 1e-10,
        max_iterations: 100,
        refactor_iterations: 100,
        refactor_steps: 1000,
        single_precision: false,
        pivoting: protocol::scene::fluid::LuPivoting::Partial,
        ordering: protocol::scene::fluid::LuOrdering::Auto,
        body_rows,
    }
}

/// Solves the last matrix with a solver prepared from `built`; returns x and the GMRES
/// iterations.
fn solve(
    options: SolverOptions,
    built: &SparseMatrix,
    a: &SparseMatrix,
    b: &[f64],
) -> (Vec<f64>, usize) {
    let old = PreparedSolver::prepare(built, options, 1, None, None).expect("prepares");
    let mut solver = PreparedSolver::prepare(a, options, 2, None, Some(old)).expect("reuses");
    assert_eq!(solver.built_at(2), 1, "the older preconditioner is kept");
    let mut x = vec![0.0; a.size()];
    let context = SolveContext {
        step: 2,
        iteration: 0,
        floor: 0.0,
    };
    let report = solver.solve(a, b, &mut x, context).expect("solves");
    assert!(report.residual <= 1e-10, "{:?}: {report:?}", options.kind);
    (x, report.iterations)
}

/// A smooth pressure field with a hydrostatic part and a wave on it, and b = A p.
fn smooth_pressure(a: &SparseMatrix) -> (Vec<f64>, Vec<f64>) {
    let p: Vec<f64> = (0..a.size())
        .map(|i| 1.0 + 0.3 * (i as f64 * 0.37).sin())
        .collect();
    let mut b = vec![0.0; a.size()];
    a.multiply(&p, &mut b);
    (p, b)
}

#[test]
fn multigrid_solves_the_benchmark_ppe_as_the_lu_does() {
    let (matrices, body_rows) = matrices(4);
    let a = matrices.last().expect("a matrix");
    let (_, b) = smooth_pressure(a);
    let (reference, lu_iterations) = solve(
        options(PressureSolverKind::LaggedLu, body_rows),
        &matrices[0],
        a,
        &b,
    );
    for (built, age) in [(a, 0), (&matrices[0], 3)] {
        let (x, iterations) = solve(
            options(PressureSolverKind::Multigrid, body_rows),
            built,
            a,
            &b,
        );
        let scale = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let difference = x
            .iter()
            .zip(&reference)
            .fold(0.0f64, |m, (x, r)| m.max((x - r).abs()));
        println!(
            "multigrid from a {age}-step-old matrix: {iterations} GMRES iterations to 1e-10 \
             (lagged LU: {lu_iterations}), largest difference {:.1e} of the largest pressure",
            difference / scale
        );
        assert!(
            difference <= 1e-7 * scale,
            "solutions differ by {difference:e}"
        );
        // Measured: 9 here. In the benchmark at d = 10, 5 and 2.5 mm (22 k, 89 k, 357 k
        // unknowns): 9, 15, 15 to 1e-9. Without the rows scaled to one sign (the wall rows'
        // diagonal is positive, the Laplacian's negative) GMRES stalled at 0.2 after 200.
        assert!(iterations <= 20, "{iterations} GMRES iterations");
    }
}

/// The LU without row interchanges on A + Aᵀ's structure preconditions the benchmark's PPE
/// as faer's partial-pivoting LU does, from the same 3-step-old matrix: no pivot needed
/// replacing, as many GMRES iterations (±1), the same solution, and fewer stored factors.
#[test]
fn static_pivoting_lu_preconditions_the_benchmark_ppe_as_partial_pivoting_does() {
    use fluid_solver::pressure::SymmetricLu;
    use protocol::scene::fluid::LuPivoting;
    let (matrices, body_rows) = matrices(4);
    let a = matrices.last().expect("a matrix");
    let n = a.size();
    let (p, b) = smooth_pressure(a);
    let mut results = Vec::new();
    for pivoting in [LuPivoting::Partial, LuPivoting::Static] {
        for single_precision in [false, true] {
            let options = SolverOptions {
                pivoting,
                single_precision,
                ..options(PressureSolverKind::LaggedLu, body_rows)
            };
            let (x, iterations) = solve(options, &matrices[0], a, &b);
            println!("{pivoting:?}, single {single_precision}: {iterations} GMRES iterations");
            results.push((x, iterations));
        }
    }
    for (k, (x, iterations)) in results.iter().enumerate().skip(2) {
        let (reference, reference_iterations) = &results[k - 2];
        assert!(
            iterations.abs_diff(*reference_iterations) <= 1,
            "{iterations} against {reference_iterations} GMRES iterations"
        );
        let error = x
            .iter()
            .zip(&p)
            .fold(0.0f64, |m, (x, p)| m.max((x - p).abs()));
        let reference_error = reference
            .iter()
            .zip(&p)
            .fold(0.0f64, |m, (x, p)| m.max((x - p).abs()));
        assert!(error < 1e-6, "largest error {error:e}");
        println!("largest error {error:.1e} (partial pivoting {reference_error:.1e})");
    }
    let lu = SymmetricLu::<f32>::new(&matrices[0]).expect("factorises");
    assert_eq!(lu.perturbed, 0, "pivots replaced");
    println!("{} factor entries stored for {n} unknowns", lu.stored());
}
