//! Large deflections with `structure.geometry = "corotational"`.
//!
//! * Static: a slender cantilever (L = 1 m, h = 10 mm, Euler–Bernoulli limit) under a tip
//!   load P that stays vertical, for k = P L²/(E I) = 1, 2, 5 and 10, against the elastica —
//!   the tip's horizontal and vertical displacement and rotation of Mattiasson (1981,
//!   *Int. J. Numer. Meth. Eng.* 17, 145–153, table 1; the exact solution by elliptic
//!   integrals). The same numbers come out of an independent shooting integration of
//!   E I θ″ = −P cos θ (RK4, 4 000 steps), which this file also runs, so the table is checked
//!   too. With 40 elements the tip values are within 0.3 % (measured worst 0.1x %).
//! * The linear option under the same load is off by the rotation of the beam (at k = 2
//!   its vertical deflection is k/3 = 0.667 L against 0.493 L) — the test tells them apart.
//! * Dynamic: the cantilever released under a sudden tip load of k = 2 swings through large
//!   rotations about its nonlinear static shape with the total energy
//!   ½ vᵀ M v + U(δ) − F·δ kept to 0.5 % by the trapezoidal rule (α = 0), and the Newton
//!   loop on the full residual converges in every step.

mod common;

use protocol::scene::Scene;
use std::path::Path;
use structure_solver::{Parameters, StaticLoad, StructureSolver, TimeStepper};

const E: f64 = 2.1e11;
const H: f64 = 0.01;

fn stiffness() -> f64 {
    E * H.powi(3) / 12.0
}

/// A 2D cantilever scene with a tip load P (downward) and the given kinematics.
fn scene(k: f64, geometry: &str, elements: u32) -> Scene {
    let load = k * stiffness();
    let text = format!(
        r#"
[scene]
name = "large-cantilever"
dimension = 2
spacing = 0.01
gravity = [0.0, -9.81]
[time]
step = 1e-4
end = 0.1
[structure]
geometry = "{geometry}"
self_weight = false
shear_rigid = true
material = {{ density = 7850.0, young = {E}, poisson = 0.3 }}
[[structure.beams]]
start = [0.0, 0.0]
end = [1.0, 0.0]
elements = {elements}
height = {H}
start_support = "clamped"
nodal_loads = [{{ position = 1.0, force = [0.0, {force}] }}]
[[structure.probes]]
name = "tip_x"
beam = 0
position = 1.0
component = "displacement_x"
[[structure.probes]]
name = "tip_y"
beam = 0
position = 1.0
component = "displacement_y"
[[structure.probes]]
name = "tip_rotation"
beam = 0
position = 1.0
component = "rotation_z"
"#,
        force = -load
    );
    common::scene(&text, &[])
}

/// The elastica of a cantilever (L = 1, E I = 1) under a vertical tip load k: (u/L, w/L, θ)
/// by shooting on the root curvature (bisection) with RK4 on θ″ = −k cos θ.
fn elastica(k: f64) -> (f64, f64, f64) {
    let integrate = |curvature: f64, steps: usize| {
        let h = 1.0 / steps as f64;
        let mut s = [0.0, curvature, 0.0, 0.0]; // θ, θ′, x, y
        let f = |s: [f64; 4]| [s[1], -k * s[0].cos(), s[0].cos(), s[0].sin()];
        for _ in 0..steps {
            let add = |a: [f64; 4], b: [f64; 4], c: f64| std::array::from_fn(|i| a[i] + c * b[i]);
            let k1 = f(s);
            let k2 = f(add(s, k1, h / 2.0));
            let k3 = f(add(s, k2, h / 2.0));
            let k4 = f(add(s, k3, h));
            s = std::array::from_fn(|i| {
                s[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            });
        }
        s
    };
    let (mut lo, mut hi) = (0.0, k);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if integrate(mid, 1000)[1] > 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    let s = integrate(0.5 * (lo + hi), 4000);
    (1.0 - s[2], s[3], s[0])
}

/// Mattiasson (1981), table 1: k, u/L, w/L, θ (rad).
const MATTIASSON: [(f64, f64, f64, f64); 4] = [
    (1.0, 0.05643, 0.30172, 0.46135),
    (2.0, 0.16064, 0.49346, 0.78175),
    (5.0, 0.38763, 0.71379, 1.21537),
    (10.0, 0.55500, 0.81061, 1.43029),
];

fn tip(solver: &mut StructureSolver<2>) -> (f64, f64, f64) {
    let answer = solver
        .static_solution(StaticLoad::Applied)
        .expect("static solution");
    let value = |name: &str| {
        answer
            .probes
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| *v)
            .expect("probe")
    };
    (-value("tip_x"), -value("tip_y"), -value("tip_rotation"))
}

#[test]
fn the_elastica_integration_reproduces_mattiassons_table() {
    for (k, u, w, theta) in MATTIASSON {
        let (eu, ew, et) = elastica(k);
        for (got, table) in [(eu, u), (ew, w), (et, theta)] {
            assert!(
                (got - table).abs() < 1.5e-5,
                "k = {k}: {got:.6} against {table}"
            );
        }
    }
}

#[test]
fn corotational_cantilever_follows_the_elastica_to_large_rotations() {
    for (k, u, w, theta) in MATTIASSON {
        let mut solver = StructureSolver::<2>::from_scene(&scene(k, "corotational", 40)).unwrap();
        let (su, sw, st) = tip(&mut solver);
        println!("k = {k}: u/L {su:.5} ({u}), w/L {sw:.5} ({w}), θ {st:.5} ({theta})");
        assert!(
            (su - u).abs() < 3e-3 * u.max(0.1),
            "k = {k}: u/L {su} against {u}"
        );
        assert!((sw - w).abs() < 3e-3 * w, "k = {k}: w/L {sw} against {w}");
        assert!(
            (st - theta).abs() < 3e-3 * theta,
            "k = {k}: θ {st} against {theta}"
        );
    }
}

#[test]
fn the_linear_option_misses_the_large_deflection_and_agrees_when_small() {
    // k = 2: linear theory gives w = k L/3, no shortening; the elastica 0.493 L.
    let mut linear = StructureSolver::<2>::from_scene(&scene(2.0, "linear", 40)).unwrap();
    let (u, w, _) = tip(&mut linear);
    assert!(
        u.abs() < 1e-12 && (w - 2.0 / 3.0).abs() < 1e-3,
        "linear: {u} {w}"
    );
    // k = 0.01: both within 1e-4 of each other (the elastica's w = k/3 (1 − O(k²))).
    let mut small = StructureSolver::<2>::from_scene(&scene(0.01, "corotational", 40)).unwrap();
    let (_, ws, _) = tip(&mut small);
    assert!((ws / (0.01 / 3.0) - 1.0).abs() < 1e-4, "small load: {ws}");
}

#[test]
fn a_large_swing_keeps_its_energy_and_every_newton_loop_converges() {
    // scenes/cantilever-large.toml is this case (k = 2, 40 elements).
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/cantilever-large.toml");
    let scene = Scene::load(&path, &[]).expect("the committed scene is valid");
    let tip_load = scene.structure().unwrap().beams[0].nodal_loads[0]
        .force
        .clone()
        .unwrap()[1];
    assert!(
        (tip_load + 2.0 * stiffness()).abs() < 1e-9 * stiffness(),
        "k = 2 in the scene"
    );
    let mut solver = StructureSolver::<2>::from_scene(&scene).unwrap();
    let model = solver.model.clone();
    let parameters = Parameters::from_scene(scene.structure().unwrap());
    let mut stepper = TimeStepper::new(parameters, model.dofs());
    let n = model.dofs();
    let load = model.applied_load.clone();
    let start = stepper
        .initial_state(&model, vec![0.0; n], vec![0.0; n], &load)
        .unwrap();
    let energy = |state: &structure_solver::State| {
        let work: f64 = load
            .iter()
            .zip(&state.displacement)
            .map(|(f, d)| f * d)
            .sum();
        model.kinetic_energy(&state.velocity) + model.strain_energy(&state.displacement) - work
    };
    // The static shape's energy sets the scale of the swing (it is −U at equilibrium).
    let static_tip = tip(&mut solver);
    let statics = solver
        .static_solution(StaticLoad::Applied)
        .unwrap()
        .displacement;
    let scale = energy(&structure_solver::State {
        velocity: vec![0.0; n],
        displacement: statics,
        ..start.clone()
    })
    .abs();
    let dt = 2e-4;
    let (mut state, mut next) = (start.clone(), start.clone());
    let (mut lowest, mut most_iterations, mut worst) = (0.0_f64, 0, 0.0_f64);
    let tip_dof = model.node_dof(0, 1.0, 1);
    for step in 1..=1500 {
        let report = stepper
            .step(&model, &state, &load, dt, step as f64 * dt, &mut next)
            .unwrap_or_else(|e| panic!("step {step}: {e}"));
        most_iterations = most_iterations.max(report.iterations);
        std::mem::swap(&mut state, &mut next);
        lowest = lowest.min(state.displacement[tip_dof]);
        let drift = (energy(&state) - energy(&start)).abs() / scale;
        worst = worst.max(drift);
        assert!(
            drift < 5e-3,
            "step {step}: energy drift {drift:.2e} of the swing's scale"
        );
    }
    println!(
        "static tip deflection {:.4} m, lowest {:.4} m, Newton iterations ≤ {most_iterations}, \
         energy drift ≤ {worst:.2e}",
        static_tip.1, -lowest
    );
    // The swing goes well past the static shape (twice it in linear theory; less here, as
    // the beam stiffens when it turns towards the load).
    assert!(-lowest > 1.2 * static_tip.1, "lowest {lowest}");
    assert!(
        most_iterations > 1,
        "a nonlinear step needs more than one solve"
    );
}
