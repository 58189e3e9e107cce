//! Lab: the lagged sparse LU against lagged smoothed-aggregation multigrid as the GMRES
//! preconditioner of the benchmark's PPE: set-up time, time per solve and GMRES iterations
//! when the preconditioner is 1 and `STEPS − 1` steps old.
//!
//! `cargo run -p fluid-solver --release --example multigrid_lab -- [SPACING] [STEPS]`
//! (`LAB_ONLY=LaggedLu` or `LAB_ONLY=Multigrid` runs one of the two)

use fluid_solver::pressure::{PreparedSolver, SolveContext, SolverOptions};
use fluid_solver::setup;
use protocol::scene::Scene;
use protocol::scene::fluid::PressureSolverKind;
use std::path::Path;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let spacing: f64 = args.get(1).map_or(Ok(0.01), |s| s.parse())?;
    let steps: u64 = args.get(2).map_or(Ok(6), |s| s.parse())?;
    let dt = 5.0e-4 * spacing / 0.01;
    let overrides = vec![
        format!("scene.spacing={spacing}"),
        format!("time.step={dt}"),
    ];
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/plate.toml");
    let scene = Scene::load(&path, &overrides)?;
    let mut solver = setup::solver::<2>(&scene, None)?;
    let matrices = solver.pressure_matrices_with_oscillating_bodies(dt, steps)?;
    let start = solver.particles.fictitious_start();
    let last = matrices.last().expect("a step");
    let n = last.size();
    println!("spacing {spacing}: n = {n}, nnz = {}", last.values.len());
    let p: Vec<f64> = (0..n).map(|i| 1.0 + (i as f64 * 0.37).sin()).collect();
    let mut b = vec![0.0; n];
    last.multiply(&p, &mut b);
    let only = std::env::var("LAB_ONLY").ok();
    for kind in [PressureSolverKind::LaggedLu, PressureSolverKind::Multigrid] {
        if only.as_deref().is_some_and(|o| o != format!("{kind:?}")) {
            continue;
        }
        let options = SolverOptions {
            kind,
            tolerance: 1e-9,
            max_iterations: 200,
            refactor_iterations: 100,
            refactor_steps: 1000,
            single_precision: true,
            pivoting: protocol::scene::fluid::LuPivoting::Partial,
            ordering: protocol::scene::fluid::LuOrdering::default(),
            body_rows: (start, n),
        };
        for (age, built) in [(0, last), (steps - 1, &matrices[0])] {
            let t = Instant::now();
            let prepared = PreparedSolver::prepare(built, options, 1, None, None)?;
            let setup = t.elapsed().as_secs_f64();
            let mut solver = PreparedSolver::prepare(last, options, 2, None, Some(prepared))?;
            let mut x = vec![0.0; n];
            let context = SolveContext {
                step: 2,
                iteration: 0,
                floor: 0.0,
            };
            let t = Instant::now();
            let report = solver.solve(last, &b, &mut x, context)?;
            let solve = t.elapsed().as_secs_f64();
            println!(
                "{kind:?}, {age} step(s) old: set-up {:.1} ms, solve to 1e-9 {:.1} ms in {} GMRES iterations ({:.2} ms each)",
                1e3 * setup,
                1e3 * solve,
                report.iterations,
                1e3 * solve / report.iterations.max(1) as f64
            );
        }
    }
    Ok(())
}
