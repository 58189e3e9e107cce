//! The Jacobian of one fluid-only step about a tank of water at rest, by central
//! differences of [`FluidSolver::step`], for a linear stability analysis of the resting
//! surface (docs/free-surface-stability.md §1, "The step's spectrum").
//!
//! `cargo run -p fluid-solver --release --example step_jacobian -- OUT [WIDTH] [DEPTH] [SPACING] [DT] [ABOVE] [KEY=VALUE …]`
//! (defaults 1.0 m, 0.5 m, 0.025 m, 2.5e-3 s, 0.2 m). The tank is `WIDTH × DEPTH` of water on a
//! floor between walls `ABOVE` taller (0: walls that end at the surface), effects gravity, free surface and walls (override
//! `fluid.effects` to add others). The state is the fluid's positions then velocities,
//! `[x (nf × 2), u (nf × 2)]`; column k of the Jacobian is
//! (step(s + ε e_k) − step(s − ε e_k)) / 2ε (`FluidSolver::step_jacobian`) about the state
//! after two steps from the lattice at rest.
//!
//! Prints the six fastest-growing modes and writes `OUT.bin` (the Jacobian, f64 little-endian, row-major, 4 nf × 4 nf) and
//! `OUT.json` (nf, Δt, the positions, the free-surface flags and how many columns changed
//! a free-surface flag; such a column is not a derivative). `scripts/step-spectrum OUT`
//! reads them.

use fluid_solver::setup;
use protocol::scene::Scene;
use std::io::Write;
use std::path::Path;

const TEMPLATE: &str = r#"
[scene]
name = "step-jacobian"
dimension = 2
spacing = {SPACING}
gravity = [0.0, -9.81]
[time]
step = {DT}
end = 1.0
[fluid]
density = 1000.0
viscosity = 1.0e-3
smoothing_ratio = 1.3
effects = ["gravity", "free-surface", "walls"]
pressure_tolerance = 1.0e-13
pressure_max_iterations = 400
pressure_lu_single_precision = false
[[fluid.blocks]]
min = [0.0, 0.0]
max = [{WIDTH}, {DEPTH}]
[[fluid.walls]]
min = [-{WALL}, -{WALL}]
max = [{WIDE}, 0.0]
[[fluid.walls]]
min = [-{WALL}, 0.0]
max = [0.0, {TOP}]
[[fluid.walls]]
min = [{WIDTH}, 0.0]
max = [{WIDE}, {TOP}]
[output]
fields_every = 0
"#;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = args
        .get(1)
        .ok_or("usage: step_jacobian OUT [WIDTH] [DEPTH] [SPACING] [DT] [ABOVE] [KEY=VALUE …]")?;
    let number = |k: usize, default: f64| -> Result<f64, Box<dyn std::error::Error>> {
        Ok(args.get(k).map_or(Ok(default), |s| s.parse())?)
    };
    let (width, depth) = (number(2, 1.0)?, number(3, 0.5)?);
    let (spacing, dt) = (number(4, 0.025)?, number(5, 2.5e-3)?);
    let above = number(6, 0.2)?;
    let wall = 4.0 * spacing;
    let text = TEMPLATE
        .replace("{SPACING}", &spacing.to_string())
        .replace("{DT}", &dt.to_string())
        .replace("{WIDTH}", &width.to_string())
        .replace("{DEPTH}", &depth.to_string())
        .replace("{WIDE}", &(width + wall).to_string())
        .replace("{WALL}", &wall.to_string())
        .replace("{TOP}", &(depth + above).to_string());
    let overrides: Vec<String> = args.iter().skip(7).cloned().collect();
    let scene = Scene::parse(&text, Path::new("step-jacobian.toml"), &overrides)?;
    let mut solver = setup::solver::<2>(&scene, None)?;
    let nf = solver.particles.fluid_count;
    for _ in 0..2 {
        solver.step(dt)?;
    }
    println!("{nf} fluid particles, state of {}; Δt = {dt:e} s", 4 * nf);
    let started = std::time::Instant::now();
    let jacobian = solver.step_jacobian(dt)?;
    let flipped = jacobian.flipped;
    println!(
        "{} steps in {:.1} s",
        2 * jacobian.size + 1,
        started.elapsed().as_secs_f64()
    );
    let base = &solver.particles;
    let base_free = &solver.free_surface[..nf];
    if let Some(modes) = jacobian.modes() {
        println!("fastest growth (1/s) and frequency (rad/s):");
        for mode in modes.iter().take(6) {
            println!("  {:+.4}  {:+8.3}", mode.rate, mode.frequency);
        }
    }
    let mut file = std::io::BufWriter::new(std::fs::File::create(format!("{out}.bin"))?);
    for v in &jacobian.values {
        file.write_all(&v.to_le_bytes())?;
    }
    file.flush()?;
    let meta = serde_json::json!({
        "fluid_count": nf,
        "dt": dt,
        "spacing": spacing,
        "width": width,
        "depth": depth,
        "position": base.position[..2 * nf],
        "free_surface": base_free,
        "columns_that_changed_a_free_surface_flag": flipped,
    });
    std::fs::write(format!("{out}.json"), serde_json::to_string(&meta)?)?;
    println!("wrote {out}.bin and {out}.json; {flipped} columns changed a free-surface flag");
    Ok(())
}
