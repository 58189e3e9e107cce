//! The Jacobian of one fluid-only step about a tank of water at rest, by central
//! differences of [`FluidSolver::step`], for a linear stability analysis of the resting
//! surface (docs/free-surface-stability.md §1, "The step's spectrum").
//!
//! `cargo run -p fluid-solver --release --example step_jacobian -- OUT [WIDTH] [DEPTH] [SPACING] [DT] [ABOVE] [KEY=VALUE …]`
//! (defaults 1.0 m, 0.5 m, 0.025 m, 2.5e-3 s, 0.2 m). The tank is `tests/wave-tank.toml`
//! resized to `WIDTH × DEPTH` of water on a floor between walls `ABOVE` taller (0: walls
//! that end at the surface), effects gravity, free surface and walls, no free-surface
//! damping (the overrides after ABOVE come last: `fluid.effects=…`,
//! `fluid.free_surface_damping=0.05`). The state is the fluid's positions then velocities,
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
    // tests/wave-tank.toml resized: four wall layers, walls `above` over the water, the
    // effects without viscosity and free-surface damping.
    let (wall, top) = (4.0 * spacing, depth + above);
    let mut overrides = vec![
        format!("scene.spacing={spacing}"),
        format!("time.step={dt}"),
        "fluid.effects=[\"gravity\", \"free-surface\", \"walls\"]".to_string(),
        "fluid.free_surface_damping=0.0".to_string(),
        format!("fluid.blocks.0.max=[{width}, {depth}]"),
        format!("fluid.walls.0.min=[{}, {}]", -wall, -wall),
        format!("fluid.walls.0.max=[{}, 0.0]", width + wall),
        format!("fluid.walls.1.min=[{}, 0.0]", -wall),
        format!("fluid.walls.1.max=[0.0, {top}]"),
        format!("fluid.walls.2.min=[{width}, 0.0]"),
        format!("fluid.walls.2.max=[{}, {top}]", width + wall),
    ];
    overrides.extend(args.iter().skip(7).cloned());
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/wave-tank.toml");
    let scene = Scene::load(&path, &overrides)?;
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
        "free_surface": jacobian.free_surface,
        "columns_that_changed_a_free_surface_flag": flipped,
    });
    std::fs::write(format!("{out}.json"), serde_json::to_string(&meta)?)?;
    println!("wrote {out}.bin and {out}.json; {flipped} columns changed a free-surface flag");
    Ok(())
}
