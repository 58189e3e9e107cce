//! The paper's tank with the plate's fictitious particles held at rest (tests/plate.toml):
//! the vertical fluid force on the plate, Σ_s f_s (eq. 36), equals −ρ_f g H L.
//! Also the coupling function: iterations are pure and cheap, and an imposed plate
//! acceleration adds the added-mass load ρ_f H L a.

use fluid_solver::setup;
use protocol::StepInfo;
use protocol::scene::Scene;
use std::path::Path;

const LOAD: f64 = 1000.0 * 9.81 * 2.0 * 1.0; // ρ_f g H L per unit depth (N)

fn scene() -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/plate.toml");
    Scene::load(&path, &[]).expect("plate scene parses")
}

fn vertical(forces: &[f64]) -> f64 {
    forces.chunks(2).map(|f| f[1]).sum()
}

#[test]
fn rigid_plate_carries_the_hydrostatic_load() {
    let scene = scene();
    let mut solver = setup::solver::<2>(&scene, None).expect("solver builds");
    assert_eq!(solver.particles.fictitious_count(), 500);
    let flagged = solver
        .particles
        .flags
        .iter()
        .filter(|&&f| f & protocol::FLAG_FREE_SIDE != 0)
        .count();
    assert_eq!(flagged, 100, "the underside layer is free-side");
    let mut max_speed: f64 = 0.0;
    for _ in 0..scene.time.steps() {
        solver.step(scene.time.step).expect("step succeeds");
        for i in 0..solver.particles.fluid_count {
            let u = solver.particles.u(i);
            max_speed = max_speed.max(u[0].hypot(u[1]));
        }
    }
    let force = vertical(&solver.forces);
    let horizontal: f64 = solver.forces.chunks(2).map(|f| f[0]).sum();
    let error = (force + LOAD) / LOAD;
    println!(
        "rigid plate after {} steps: vertical force {force:.1} N/m vs −ρgHL = {:.1} N/m ({:+.3} %), \
         horizontal {horizontal:.2e} N/m, max fluid speed {max_speed:.1e} m/s",
        scene.time.steps(),
        -LOAD,
        100.0 * error
    );
    assert!(
        error.abs() < 0.01,
        "plate force off by {:.3} %",
        100.0 * error
    );
    assert!(horizontal.abs() < 1e-6 * LOAD);
    assert!(max_speed < 1e-3);
}

#[test]
fn coupling_iterations_are_pure_and_add_the_added_mass_load() {
    let scene = scene();
    let mut solver = setup::solver::<2>(&scene, None).expect("solver builds");
    let dt = scene.time.step;
    // Settle the pressure field first (one step at rest).
    solver.step(dt).expect("first step");
    let count = solver.particles.fictitious_count();
    let info = |iteration| StepInfo {
        step: 2,
        iteration,
        time: 2.0 * dt,
        dt,
    };
    let rest = vec![0.0; 2 * count];
    let mut at_rest = vec![0.0; 2 * count];
    solver
        .iterate(&info(0), &rest, &mut at_rest)
        .expect("iteration 0");
    // The plate moves up uniformly with w: acceleration a = w / Δt.
    let w = 1.0e-4;
    let moving: Vec<f64> = (0..count).flat_map(|_| [0.0, w]).collect();
    let mut pushed = vec![0.0; 2 * count];
    solver
        .iterate(&info(1), &moving, &mut pushed)
        .expect("iteration 1");
    let mut again = vec![0.0; 2 * count];
    solver
        .iterate(&info(2), &rest, &mut again)
        .expect("iteration 2");
    let purity = at_rest
        .iter()
        .zip(&again)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    let added = vertical(&at_rest) - vertical(&pushed);
    let expected = 1000.0 * 2.0 * 1.0 * w / dt; // ρ_f H L a
    println!(
        "coupling: same velocities → forces equal to {purity:.1e} N; added-mass load {added:.2} N/m vs \
         ρ_f H L a = {expected:.2} N/m ({:+.2} %)",
        100.0 * (added - expected) / expected
    );
    assert!(purity < 1e-6 * LOAD, "iteration not pure: {purity}");
    assert!(
        (added - expected).abs() < 0.02 * expected,
        "added-mass load {added} vs {expected}"
    );
    let positions = solver.particles.position[solver.particles.fictitious_start() * 2..].to_vec();
    solver
        .accept(&info(2), &rest, &positions, &vec![1e-4; count])
        .expect("accept after iterations");
    assert_eq!(solver.step, 2);
}

#[test]
fn increment_tolerance_keeps_forces_within_its_share_of_the_change() {
    // Later coupling iterations may stop the PPE solve at 1e-3 of the change of its
    // right-hand side (`fluid.pressure_increment_tolerance`): the plate load may then
    // differ from a strict solve by at most that share of its change between iterations.
    let strict_scene = {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/plate.toml");
        Scene::load(&path, &["fluid.pressure_increment_tolerance=0".to_string()]).expect("parses")
    };
    let scene = scene();
    assert_eq!(
        scene.fluid.as_ref().map(|f| f.pressure_increment_tolerance),
        Some(1.0e-3)
    );
    let mut loose = setup::solver::<2>(&scene, None).expect("solver builds");
    let mut strict = setup::solver::<2>(&strict_scene, None).expect("solver builds");
    let dt = scene.time.step;
    loose.step(dt).expect("first step");
    strict.step(dt).expect("first step");
    let count = loose.particles.fictitious_count();
    let start = loose.particles.fictitious_start();
    let xs: Vec<f64> = (0..count)
        .map(|k| loose.particles.x(start + k)[0])
        .collect();
    let info = |iteration| StepInfo {
        step: 2,
        iteration,
        time: 2.0 * dt,
        dt,
    };
    // A sequence of plate velocities like a converging coupling loop: a bending shape
    // whose amplitude and form change by less each iteration.
    let mut previous = None;
    let mut worst: f64 = 0.0;
    for iteration in 0..8u32 {
        let amplitude = 1.0e-4 * (1.0 - 0.5f64.powi(iteration as i32 + 1));
        let skew = 0.3 * 0.4f64.powi(iteration as i32);
        let v: Vec<f64> = xs
            .iter()
            .flat_map(|&x| {
                let shape = (std::f64::consts::PI * x).sin().powi(2) + skew * (x - 0.5);
                [0.0, amplitude * shape]
            })
            .collect();
        let (mut f_loose, mut f_strict) = (vec![0.0; 2 * count], vec![0.0; 2 * count]);
        loose
            .iterate(&info(iteration), &v, &mut f_loose)
            .expect("loose");
        strict
            .iterate(&info(iteration), &v, &mut f_strict)
            .expect("strict");
        let load = vertical(&f_strict);
        if let Some(last) = previous {
            let change = f64::abs(load - last);
            let error = (vertical(&f_loose) - load).abs();
            println!(
                "iteration {iteration}: load change {change:.3e} N/m, loose − strict {error:.3e} N/m \
                 ({:.2e} of the change)",
                error / change
            );
            worst = worst.max(error / change);
        }
        previous = Some(load);
    }
    assert!(
        worst <= 1.0e-3,
        "loose solves off by {worst:.2e} of the load change"
    );
}
