//! Hydrostatic tank, fluid only (scenes/hydrostatic-tank.toml): 1 m × 2 m of water at
//! d = 10 mm in a rigid tank whose side walls rise 0.2 m above the water, free surface. After
//! 0.5 s (1 000 steps) the fluid must still be at rest and the pressure hydrostatic; at the
//! CI size d = 25 mm it must stay at rest for 5 s, where the surface–wall corners used to
//! set off an exponential mode (docs/free-surface-stability.md).

use fluid_solver::setup;
use fluid_solver::solver::FluidSolver;
use protocol::scene::Scene;
use std::path::Path;

const DENSITY: f64 = 1000.0;
const GRAVITY: f64 = 9.81;
const DEPTH: f64 = 2.0;

fn scene(overrides: &[&str]) -> Scene {
    let path = tank_scene();
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scene::load(&path, &overrides).expect("tank scene parses")
}

fn tank_scene() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/hydrostatic-tank.toml")
}

#[test]
fn hydrostatic_tank_stays_at_rest_with_hydrostatic_pressure() {
    let scene = scene(&["time.end=0.5"]);
    let mut solver = setup::solver::<2>(&scene, None).expect("solver builds");
    let nf = solver.particles.fluid_count;
    assert_eq!(nf, 20_000);
    let steps = scene.time.steps();
    assert_eq!(steps, 1000);
    let mut max_speed: f64 = 0.0;
    for _ in 0..steps {
        solver.step(scene.time.step).expect("step succeeds");
        for i in 0..nf {
            let u = solver.particles.u(i);
            max_speed = max_speed.max(u[0].hypot(u[1]));
        }
    }
    assert!((solver.time - 0.5).abs() < 1e-12);
    // Least-squares line p = p0 + s y over all fluid particles: p0 is the bottom pressure.
    let (mut sy, mut sp, mut syy, mut syp) = (0.0, 0.0, 0.0, 0.0);
    let (mut worst, mut worst_surface_corrected): (f64, f64) = (0.0, 0.0);
    let scale = DENSITY * GRAVITY * DEPTH;
    let surface = DEPTH - 0.5 * scene.scene.spacing; // p = 0 on the top particle layer
    for i in 0..nf {
        let y = solver.particles.x(i)[1];
        let p = solver.particles.pressure[i];
        sy += y;
        sp += p;
        syy += y * y;
        syp += y * p;
        worst = worst.max((p - DENSITY * GRAVITY * (DEPTH - y)).abs() / scale);
        worst_surface_corrected =
            worst_surface_corrected.max((p - DENSITY * GRAVITY * (surface - y)).abs() / scale);
    }
    let n = nf as f64;
    let slope = (n * syp - sy * sp) / (n * syy - sy * sy);
    let bottom = (sp - slope * sy) / n;
    let bottom_error = (bottom - scale) / scale;
    println!(
        "hydrostatic tank after {steps} steps: max speed {max_speed:.2e} m/s; bottom pressure {bottom:.1} Pa vs \
         ρgH = {scale:.1} Pa ({:+.3} %); dp/dy = {slope:.2} Pa/m vs −ρg = {:.2}; max |p − ρg(H − y)| = {:.3} % \
         of ρgH ({:.1e} against the discrete surface y = H − d/2)",
        100.0 * bottom_error,
        -DENSITY * GRAVITY,
        100.0 * worst,
        worst_surface_corrected
    );
    assert!(max_speed < 1e-3, "spurious speed {max_speed} m/s");
    assert!(
        bottom_error.abs() < 0.01,
        "bottom pressure off by {:.3} %",
        100.0 * bottom_error
    );
    assert!((slope + DENSITY * GRAVITY).abs() < 1e-3 * DENSITY * GRAVITY);
    // The only profile error is the half spacing between the top particle layer (p = 0)
    // and the water line: 0.25 % of ρgH.
    assert!(
        worst < 0.003,
        "pressure profile error {:.3} %",
        100.0 * worst
    );
}

/// The walls stage is needed: without it the scene's wall boxes are rejected by name.
#[test]
fn wall_boxes_without_the_walls_effect_are_rejected() {
    let path = tank_scene();
    let error =
        Scene::load(&path, &["fluid.effects=[\"gravity\"]".to_string()]).expect_err("rejected");
    assert_eq!(error.key, "fluid.walls");
    let error = Scene::load(
        &path,
        &["fluid.effects=[\"gravity\", \"surface-tension\"]".to_string()],
    )
    .expect_err("unknown effect rejected");
    assert!(error.key.starts_with("fluid.effects"), "{error}");
    let error = Scene::load(&path, &["fluid.smoothing_ratio=3.0".to_string()]).expect_err("range");
    assert_eq!(error.key, "fluid.smoothing_ratio");
    assert!(error.message.contains("[1, 2]"), "{error}");
    let error = Scene::load(&path, &["fluid.free_surface_damping=2.0".to_string()])
        .expect_err("damping out of range");
    assert_eq!(error.key, "fluid.free_surface_damping");
    assert!(error.message.contains("[0, 1]"), "{error}");
    let effects = "fluid.effects=[\"gravity\", \"viscosity\", \"walls\"]".to_string();
    let error = Scene::load(&path, &[effects]).expect_err("damping without a free surface");
    assert_eq!(error.key, "fluid.free_surface_damping");
    assert!(error.message.contains("\"free-surface\""), "{error}");
}

/// Walls above the water, 5 s at d = 25 mm (Δt = 1.25e-3 s, 4 000 steps): the largest fluid
/// speed stays below 1e-3 m/s and does not grow — its maximum over the last second is no
/// more than twice that over the second before, or below 1e-8 m/s (round-off). Before the
/// fix it grew ×9.5 every 0.1 s from the two top corners and reached 3.6e5 m/s.
#[test]
fn tank_with_walls_above_the_water_stays_at_rest_for_five_seconds() {
    let scene = scene(&["scene.spacing=0.025", "time.step=1.25e-3"]);
    let mut solver = setup::solver::<2>(&scene, None).expect("solver builds");
    let steps = scene.time.steps();
    assert_eq!(steps, 4000);
    let per_second = largest_speed_per_window(&mut solver, scene.time.step, steps, 5);
    let listed: Vec<String> = per_second.iter().map(|v| format!("{v:.2e}")).collect();
    println!(
        "tank, walls above the water, d = 25 mm: largest speed per second [{}] m/s",
        listed.join(", ")
    );
    assert_at_rest_and_not_growing(&per_second);
}

/// Runs `steps` steps of `dt`; the largest fluid speed in each of `windows` equal windows.
fn largest_speed_per_window<const D: usize>(
    solver: &mut FluidSolver<D>,
    dt: f64,
    steps: u64,
    windows: usize,
) -> Vec<f64> {
    let nf = solver.particles.fluid_count;
    let mut largest = vec![0.0f64; windows];
    for step in 0..steps {
        solver.step(dt).expect("step succeeds");
        let window = (step as usize * windows) / steps as usize;
        for i in 0..nf {
            let speed = solver
                .particles
                .u(i)
                .iter()
                .map(|v| v * v)
                .sum::<f64>()
                .sqrt();
            largest[window] = largest[window].max(speed);
        }
    }
    largest
}

/// The largest speed of every window below 1e-3 m/s, and that of the last window no more
/// than twice that of the one before, or below 1e-8 m/s (round-off).
fn assert_at_rest_and_not_growing(per_window: &[f64]) {
    let largest = per_window.iter().fold(0.0f64, |m, v| m.max(*v));
    assert!(largest < 1e-3, "spurious speed {largest:.3e} m/s");
    let (last, before) = (
        per_window[per_window.len() - 1],
        per_window[per_window.len() - 2],
    );
    assert!(
        last <= 2.0 * before || last < 1e-8,
        "speed still growing: {last:.3e} m/s in the last window after {before:.3e} m/s"
    );
}

/// The 3D tank (scenes/hydrostatic-tank-3d.toml, d = 50 mm, walls 0.2 m above the water on
/// all four sides), 6 s (2 400 steps): the largest fluid speed stays below 1e-3 m/s and does
/// not grow — its maximum over the last half second is no more than twice that over the
/// half second before, or below 1e-8 m/s (round-off) — and the bottom layer (z = d/2)
/// carries ρ g ((H − d/2) − d/2) within 1 %, p = 0 sitting on the top layer z = H − d/2.
/// 6 s, not 2: while the walls above the water closed the cone test over the four corner
/// particles, the tank was quiet to about 3.5 s and then a mode grew there ×8.9 every half
/// second (4.7e-3 m/s at 6 s; measured 1.4e-9 m/s in the last half second now, with the
/// scene's free-surface damping, which keeps the slower surface waves from growing,
/// docs/free-surface-stability.md §3b).
#[test]
fn tank_in_3d_stays_at_rest_for_six_seconds() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/hydrostatic-tank-3d.toml");
    let scene = Scene::load(&path, &["time.end=6.0".to_string()]).expect("3D tank scene parses");
    let mut solver = setup::solver::<3>(&scene, None).expect("solver builds");
    let nf = solver.particles.fluid_count;
    assert_eq!(nf, 1000);
    let steps = scene.time.steps();
    assert_eq!(steps, 2400);
    let per_half_second = largest_speed_per_window(&mut solver, scene.time.step, steps, 12);
    let listed: Vec<String> = per_half_second.iter().map(|v| format!("{v:.2e}")).collect();
    let depth = 0.5;
    let spacing = scene.scene.spacing;
    let bottom: Vec<f64> = (0..nf)
        .filter(|&i| solver.particles.x(i)[2] < spacing)
        .map(|i| solver.particles.pressure[i])
        .collect();
    let mean = bottom.iter().sum::<f64>() / bottom.len() as f64;
    let expected = DENSITY * GRAVITY * (depth - spacing);
    println!(
        "3D tank, d = 50 mm: largest speed per half second [{}] m/s; bottom layer {mean:.1} Pa \
         against ρ g (H − d) = {expected:.1} Pa",
        listed.join(", ")
    );
    assert_at_rest_and_not_growing(&per_half_second);
    assert!(
        ((mean - expected) / expected).abs() < 0.01,
        "bottom pressure {mean:.1} Pa against {expected:.1} Pa"
    );
}

/// The growth rates of every mode of the small tank of `tests/wave-tank.toml` at rest (200
/// fluid particles, d = 25 mm, Δt = 2.5e-3 s): the eigenvalues of one step's Jacobian
/// (`FluidSolver::step_jacobian`), σ = ln|λ|/Δt. Without `fluid.free_surface_damping`
/// every standing wave grows, the short ones fastest (0.34 /s at ω = 17.2 rad/s measured):
/// the discrete free surface acts like a negative viscosity, which is what made the 1 m ×
/// 2 m tank pass 1e-3 m/s after about a minute. With the scene's β = 0.05 every
/// oscillating mode decays (the slowest, the tank's first mode at ω = 7.2 rad/s, at
/// −0.0100 /s measured). Modes that do not turn (|ω| < 0.5 rad/s) are the displacements
/// and vortices a liquid at rest keeps, λ = 1 in pairs of a Jordan block, which the
/// differences' error splits into 1 ± √(error) (σ up to +2.6e-5 /s measured, on one
/// thread and on two; +4e-4 /s when the perturbed steps did not share their first
/// guesses); they are held below 2e-4 /s, an e-folding time of over an hour.
#[test]
fn every_standing_wave_of_a_resting_tank_decays() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/wave-tank.toml");
    let rates = |overrides: &[String]| -> (f64, f64, f64) {
        let scene = Scene::load(&path, overrides).expect("wave tank parses");
        let mut solver = setup::solver::<2>(&scene, None).expect("solver builds");
        assert_eq!(solver.particles.fluid_count, 200);
        let dt = scene.time.step;
        for _ in 0..2 {
            solver.step(dt).expect("step succeeds");
        }
        let jacobian = solver.step_jacobian(dt).expect("Jacobian");
        assert_eq!(
            jacobian.flipped, 0,
            "a perturbation changed the free surface"
        );
        let modes = jacobian.modes().expect("eigenvalues converge");
        let fastest = modes
            .iter()
            .find(|m| m.frequency.abs() > 0.5)
            .expect("oscillating modes");
        let still = modes
            .iter()
            .filter(|m| m.frequency.abs() <= 0.5)
            .fold(f64::NEG_INFINITY, |top, m| top.max(m.rate));
        (fastest.rate, fastest.frequency.abs(), still)
    };
    let (damped, at, still) = rates(&[]);
    println!(
        "wave tank, β = 0.05: fastest oscillating mode {damped:+.4} /s at {at:.2} rad/s; \
         modes that do not turn up to {still:+.1e} /s"
    );
    assert!(
        damped < 0.0,
        "a standing wave grows at {damped:.4} /s ({at:.2} rad/s)"
    );
    assert!(
        still < 2e-4,
        "a mode that does not turn grows at {still:.2e} /s"
    );
    let (undamped, at, _) = rates(&["fluid.free_surface_damping=0.0".to_string()]);
    println!("wave tank, no damping: fastest oscillating mode {undamped:+.4} /s at {at:.2} rad/s");
    assert!(
        undamped > 0.2 && (14.0..20.0).contains(&at),
        "without damping the short waves grew at 0.34 /s near 17 rad/s; now {undamped:.4} /s at {at:.2} rad/s"
    );
}
