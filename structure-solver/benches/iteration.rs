//! Cost of one structure solve per coupling iteration (`StructureHandler::iterate`: particle
//! forces → nodal loads, Newton step with the factorised effective matrix, nodal velocities →
//! particle velocities) for the paper's plate with 20, 200 and 2 000 elements.
//!
//! Run with `cargo bench -p structure-solver --bench iteration`. Prints the median and the
//! 10th/90th percentiles in µs per solve.

use protocol::scene::Scene;
use protocol::{StepInfo, StructureHandler};
use std::hint::black_box;
use std::path::Path;
use std::time::Instant;
use structure_solver::StructureSolver;

fn scene(elements: usize, spacing: f64) -> Scene {
    let text = format!(
        r#"
[scene]
name = "bench"
dimension = 2
spacing = {spacing}
gravity = [0.0, -9.81]
[time]
step = 5e-4
end = 1.0
[structure]
plate = true
[structure.material]
density = 2700.0
young = 6.75e10
poisson = 0.34
[[structure.beams]]
start = [0.0, -0.025]
end = [1.0, -0.025]
elements = {elements}
height = 0.05
start_support = "clamped"
end_support = "clamped"
free_side = "below"
"#
    );
    Scene::parse(&text, Path::new("bench.toml"), &[]).expect("bench scene")
}

fn percentile(sorted: &[f64], fraction: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * fraction).round() as usize]
}

fn main() {
    println!(
        "{:>9} {:>10} {:>6} {:>12} {:>10} {:>10}",
        "elements", "particles", "dofs", "median µs", "p10 µs", "p90 µs"
    );
    for (elements, spacing) in [
        (20, 0.01),
        (200, 0.01),
        (2000, 0.01),
        (20, 0.005),
        (2000, 0.005),
    ] {
        let mut solver =
            StructureSolver::<2>::from_scene(&scene(elements, spacing)).expect("solver");
        let count = solver.particles.count();
        let forces: Vec<f64> = (0..2 * count)
            .map(|i| if i % 2 == 1 { -2.0 } else { 0.01 })
            .collect();
        let mut velocities = vec![0.0; 2 * count];
        let info = |iteration| StepInfo {
            step: 1,
            iteration,
            time: 5e-4,
            dt: 5e-4,
        };
        // The first call factorises the effective matrix; it is not part of the per-iteration cost.
        solver
            .iterate(&info(0), &forces, &mut velocities)
            .expect("first iteration");
        let samples = if elements >= 2000 { 300 } else { 3000 };
        let mut times = Vec::with_capacity(samples);
        for k in 0..samples {
            let start = Instant::now();
            solver
                .iterate(&info(k as u32 + 1), black_box(&forces), &mut velocities)
                .expect("iteration");
            times.push(start.elapsed().as_secs_f64() * 1e6);
            black_box(&velocities);
        }
        times.sort_by(f64::total_cmp);
        println!(
            "{:>9} {:>10} {:>6} {:>12.2} {:>10.2} {:>10.2}",
            elements,
            count,
            solver.model.dofs(),
            percentile(&times, 0.5),
            percentile(&times, 0.1),
            percentile(&times, 0.9)
        );
    }
}
