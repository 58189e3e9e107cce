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

#[test]
fn multigrid_solves_the_benchmark_ppe_as_the_lu_does() {
    let (matrices, body_rows) = matrices(4);
    let a = matrices.last().expect("a matrix");
    let n = a.size();
    // A smooth pressure field with a hydrostatic part and a wave on it.
    let p: Vec<f64> = (0..n)
        .map(|i| 1.0 + 0.3 * (i as f64 * 0.37).sin())
        .collect();
    let mut b = vec![0.0; n];
    a.multiply(&p, &mut b);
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
