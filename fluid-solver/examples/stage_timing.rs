//! Stage-by-stage time per step of the paper's tank with the plate at rest, and the cost of
//! the coupling iterations that reuse the step's PPE operator.
//!
//! `cargo run -p fluid-solver --release --example stage_timing -- [SPACING] [STEPS] [ITERATIONS] [KEY=VALUE …]`
//! (defaults 0.01 m, 40 steps, 7 coupling iterations per step). SPACING 0.01 gives 20 000
//! fluid particles, 0.005 gives 80 000; Δt follows the paper (Δt/d fixed).

use fluid_solver::setup;
use protocol::StepInfo;
use protocol::scene::Scene;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    fluid_solver::allocator::keep_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let spacing: f64 = args.get(1).map_or(Ok(0.01), |s| s.parse())?;
    let steps: u64 = args.get(2).map_or(Ok(40), |s| s.parse())?;
    let iterations: u32 = args.get(3).map_or(Ok(7), |s| s.parse())?;
    if iterations == 0 {
        return Err("ITERATIONS (the third argument) must be at least 1".into());
    }
    let dt = 5.0e-4 * spacing / 0.01;
    let mut overrides = vec![
        format!("scene.spacing={spacing}"),
        format!("time.step={dt}"),
    ];
    overrides.extend(args.iter().skip(4).cloned());
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/plate.toml");
    let scene = Scene::load(&path, &overrides)?;
    let mut solver = setup::solver::<2>(&scene, None)?;
    let count = solver.particles.fictitious_count();
    let total = solver.particles.len();
    println!(
        "d = {spacing} m, Δt = {dt:.3e} s: {} fluid + {} wall + {count} fictitious = {total} particles, \
         {iterations} coupling iterations per step",
        solver.particles.fluid_count, solver.particles.wall_count
    );
    let rest = vec![0.0; 2 * count];
    let mut forces = vec![0.0; 2 * count];
    let start = solver.particles.fictitious_start();
    let positions = solver.particles.position[start * 2..].to_vec();
    let volumes = solver.particles.volume[start..].to_vec();
    let mut krylov = 0;
    let mut krylov_first = 0;
    let mut velocities = rest.clone();
    for n in 1..=steps {
        for l in 0..iterations {
            // Plate velocity guesses converging geometrically (ratio 0.4, like Aitken) to a
            // step-dependent value of the benchmark's magnitude (~1e-2 m/s changes per step).
            let target = 1e-2 * (0.3 * n as f64).sin();
            let w = target * (1.0 - 0.4f64.powi(l as i32 + 1));
            velocities = rest
                .iter()
                .enumerate()
                .map(|(k, _)| if k % 2 == 1 { w } else { 0.0 })
                .collect();
            let info = StepInfo {
                step: n,
                iteration: l,
                time: n as f64 * dt,
                dt,
            };
            solver.iterate(&info, &velocities, &mut forces)?;
            if n > 1 {
                krylov += solver.last_solve.iterations;
                if l == 0 {
                    krylov_first += solver.last_solve.iterations;
                }
            }
        }
        let info = StepInfo {
            step: n,
            iteration: iterations,
            time: n as f64 * dt,
            dt,
        };
        // Accept with the last iteration's velocities, as the coupler does.
        solver.accept(&info, &velocities, &positions, &volumes)?;
    }
    let timing = &solver.timing;
    let mean = timing.mean(1);
    let measured = &timing.steps[1..];
    let first: f64 =
        measured.iter().map(|s| s.first_iteration).sum::<f64>() / measured.len() as f64;
    let later: f64 = measured.iter().map(|s| s.later_iterations).sum::<f64>()
        / (measured.len() as f64 * f64::from(iterations.saturating_sub(1)).max(1.0));
    let ms = |s: f64| 1e3 * s;
    let per_step = mean.total();
    println!("mean per step over {} steps (ms):", measured.len());
    println!("  neighbours            {:8.2}", ms(mean.neighbours));
    println!("  operators             {:8.2}", ms(mean.operators));
    println!("  free surface+predict  {:8.2}", ms(mean.predictor));
    println!(
        "  PPE assembly          {:8.2}  (matrix once + {iterations} right-hand sides)",
        ms(mean.pressure_assembly)
    );
    println!(
        "  PPE preconditioner/LU {:8.2}",
        ms(mean.pressure_factorisation)
    );
    println!(
        "  PPE solve             {:8.2}  ({iterations} solves, {:.1} Krylov iterations each)",
        ms(mean.pressure_solve),
        krylov as f64 / (measured.len() as f64 * f64::from(iterations))
    );
    println!(
        "                               ({:.1} in the first solve of a step, {:.1} in later ones)",
        krylov_first as f64 / measured.len() as f64,
        (krylov - krylov_first) as f64
            / (measured.len() as f64 * f64::from(iterations.saturating_sub(1)).max(1.0))
    );
    println!("  projection + forces   {:8.2}", ms(mean.projection));
    println!("  update                {:8.2}", ms(mean.update));
    println!("  total                 {:8.2}", ms(per_step));
    println!(
        "first coupling iteration {:.2} ms; each later iteration {:.2} ms ({:.1} % of the first)",
        ms(first),
        ms(later),
        100.0 * later / first
    );
    let fluid_only = per_step - later * f64::from(iterations - 1);
    println!(
        "one-iteration step: {:.2} ms = {:.2} µs per particle-step",
        ms(fluid_only),
        1e6 * fluid_only / total as f64
    );
    Ok(())
}
