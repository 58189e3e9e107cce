//! The structure participant: pure iterations, call sequence, and a damped run under
//! constant particle forces that settles on the static answer; the binary's modes.

mod common;

use common::*;
use protocol::{StepInfo, StructureHandler};
use std::process::Command;
use structure_solver::{StaticLoad, StructureSolver};

fn plate_solver(overrides: &[&str]) -> StructureSolver<2> {
    let scene = scene(&plate_text(20), overrides);
    StructureSolver::<2>::from_scene(&scene).unwrap()
}

fn top_layer_pressure(solver: &mut StructureSolver<2>, pressure: f64) -> Vec<f64> {
    let geometry = solver.declare().unwrap();
    let top = geometry
        .positions
        .chunks_exact(2)
        .map(|c| c[1])
        .fold(f64::MIN, f64::max);
    let mut forces = vec![0.0; geometry.positions.len()];
    for (p, chunk) in geometry.positions.chunks_exact(2).enumerate() {
        if (chunk[1] - top).abs() < 1e-12 {
            forces[2 * p + 1] = -pressure * 0.01;
        }
    }
    forces
}

#[test]
fn every_coupling_iteration_restarts_from_the_step_start() {
    let mut solver = plate_solver(&["structure.beams.0.distributed_load=[0.0, 0.0]"]);
    let forces = top_layer_pressure(&mut solver, LOAD);
    let count = solver.particles.count();
    let info = |iteration| StepInfo {
        step: 1,
        iteration,
        time: 5e-4,
        dt: 5e-4,
    };
    let mut first = vec![0.0; 2 * count];
    let mut other = vec![0.0; 2 * count];
    let mut again = vec![0.0; 2 * count];
    solver.iterate(&info(0), &forces, &mut first).unwrap();
    let doubled: Vec<f64> = forces.iter().map(|f| 2.0 * f).collect();
    solver.iterate(&info(1), &doubled, &mut other).unwrap();
    solver.iterate(&info(2), &forces, &mut again).unwrap();
    assert_eq!(
        first, again,
        "an iteration must be a pure function of its forces"
    );
    assert!(first.iter().any(|v| *v != 0.0));
    // Linear response: twice the force, twice the velocity (start at rest, no applied load).
    for (a, b) in first.iter().zip(&other) {
        assert!((2.0 * a - b).abs() <= 1e-12 * b.abs().max(1e-30));
    }
}

#[test]
fn out_of_order_calls_and_wrong_lengths_are_errors() {
    let mut solver = plate_solver(&[]);
    let count = solver.particles.count();
    let (mut positions, mut volumes) = (vec![0.0; 2 * count], vec![0.0; count]);
    let info = StepInfo {
        step: 1,
        iteration: 0,
        time: 5e-4,
        dt: 5e-4,
    };
    assert!(
        solver.accept(&info, &mut positions, &mut volumes).is_err(),
        "accept before any iteration"
    );
    let forces = vec![0.0; 2 * count];
    let mut velocities = vec![0.0; 2 * count];
    let skipped = StepInfo { step: 3, ..info };
    assert!(
        solver.iterate(&skipped, &forces, &mut velocities).is_err(),
        "a skipped step"
    );
    assert!(
        solver
            .iterate(&info, &forces[1..], &mut velocities)
            .is_err(),
        "short force buffer"
    );
    solver.iterate(&info, &forces, &mut velocities).unwrap();
    assert!(
        solver
            .accept(&info, &mut positions[1..], &mut volumes)
            .is_err(),
        "short position buffer"
    );
    solver.accept(&info, &mut positions, &mut volumes).unwrap();
    assert!(
        solver.accept(&info, &mut positions, &mut volumes).is_err(),
        "accepting twice"
    );
}

#[test]
fn damped_run_under_constant_particle_forces_settles_on_the_static_answer() {
    // α = −1/3 damps the first mode by ξ ≈ (γ − ½)Ω/2 ≈ 0.14 at Δt = 5e-4 s.
    let mut solver = plate_solver(&[
        "structure.beams.0.distributed_load=[0.0, 0.0]",
        "structure.alpha=-0.3333333333333333",
    ]);
    let forces = top_layer_pressure(&mut solver, LOAD);
    let count = solver.particles.count();
    let (mut velocities, mut positions, mut volumes) =
        (vec![0.0; 2 * count], vec![0.0; 2 * count], vec![0.0; count]);
    let dt = 5e-4;
    for step in 1..=400u64 {
        let info = StepInfo {
            step,
            iteration: 0,
            time: step as f64 * dt,
            dt,
        };
        solver.iterate(&info, &forces, &mut velocities).unwrap();
        solver.accept(&info, &mut positions, &mut volumes).unwrap();
    }
    let expected = -(LOAD / (384.0 * plate_bending_stiffness()) * (1.0 - 4.0 / 400.0)
        + LOAD / (8.0 * plate_shear_stiffness()));
    let w = solver.state().displacement[solver.model.probes[0].dof];
    assert!(
        relative_error(w, expected) < 1e-6,
        "settled at {w:e} vs static {expected:e}"
    );
    assert!(velocities.iter().all(|v| v.abs() < 1e-9));
    // The particle nearest mid-span moved down with the beam; volumes stay near d².
    let geometry = solver.particles.geometry();
    let (index, _) = geometry
        .positions
        .chunks_exact(2)
        .enumerate()
        .map(|(i, c)| (i, (c[0] - 0.495).abs() + (c[1] + 0.025).abs()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    let moved = positions[2 * index + 1] - geometry.positions[2 * index + 1];
    assert!(
        relative_error(moved, expected) < 0.01,
        "mid-span particle moved {moved:e}"
    );
    for v in &volumes {
        assert!((v / 1e-4 - 1.0).abs() < 1e-3);
    }
    // The library's static answer with the same uniform load applied as the beam's
    // distributed load (which this run replaced by particle forces) is the same number.
    let answer = plate_solver(&[])
        .static_solution(StaticLoad::Applied)
        .unwrap()
        .probes[0]
        .1;
    assert!(
        relative_error(answer, expected) < 1e-6,
        "static answer {answer:e} vs {expected:e}"
    );
}

fn write_scene(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "structure-solver-test-{}-{name}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("scene.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn standalone_binary_writes_probes_that_swing_about_the_static_answer() {
    let path = write_scene("standalone", &plate_text(20));
    let out = path.parent().unwrap().join("out");
    let status = Command::new(env!("CARGO_BIN_EXE_structure-solver"))
        .args([
            "--scene",
            path.to_str().unwrap(),
            "--standalone",
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--set", "time.step=2e-5", "--set", "time.end=0.0375"])
        .status()
        .unwrap();
    assert!(status.success());
    let mut reader = csv::Reader::from_path(out.join("probes.csv")).unwrap();
    assert_eq!(
        reader.headers().unwrap(),
        vec!["time", "midspan_deflection"]
    );
    let rows: Vec<(f64, f64)> = reader
        .records()
        .map(|r| {
            let r = r.unwrap();
            (r[0].parse().unwrap(), r[1].parse().unwrap())
        })
        .collect();
    assert_eq!(rows.len(), 1875, "one row per step");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("structure-summary.json")).unwrap())
            .unwrap();
    let static_w = summary["static_midspan_deflection"].as_f64().unwrap();
    assert!(relative_error(static_w, -7.0413e-5) < 1e-4, "{static_w}");
    // Sudden load, no damping: 0 ↔ 2δ about the mean δ (10 periods of 3.7 ms).
    let mean = rows.iter().map(|r| r.1).sum::<f64>() / rows.len() as f64;
    let peak = rows.iter().map(|r| r.1).fold(0.0_f64, f64::min);
    println!("mean {mean:e}, peak {peak:e}, static {static_w:e}");
    assert!(relative_error(mean, static_w) < 0.03, "mean {mean:e}");
    assert!(
        (1.9..2.1).contains(&(peak / static_w)),
        "peak/static {}",
        peak / static_w
    );
}

#[test]
fn static_flag_prints_the_answer_under_the_analytic_load() {
    let text = plate_text(20)
        .replace(
            "distributed_load = [0.0, -20944.35]",
            "analytic_load = [0.0, -19620.0]",
        )
        .replace("self_weight = false", "self_weight = true");
    let path = write_scene("static", &text);
    let output = Command::new(env!("CARGO_BIN_EXE_structure-solver"))
        .args(["--scene", path.to_str().unwrap(), "--static"])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let w = json["static"]["midspan_deflection"].as_f64().unwrap();
    // (ρ_f g H + ρ_s h g) = 19 620 + 1 324.35 = 20 944.35 N/m: the same 7.041e-5 m.
    assert!(relative_error(w, -7.0413e-5) < 1e-4, "{w}");
}

#[test]
fn bad_scene_exits_non_zero_naming_the_key() {
    let path = write_scene(
        "bad",
        &plate_text(20).replace("elements = 20", "elements = 0"),
    );
    let output = Command::new(env!("CARGO_BIN_EXE_structure-solver"))
        .args(["--scene", path.to_str().unwrap(), "--standalone"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("structure.beams.0.elements"), "{stderr}");
}

#[test]
fn three_dimensional_plate_strip_runs_as_a_participant() {
    let text = plate_text(20)
        .replace("dimension = 2", "dimension = 3")
        .replace("gravity = [0.0, -9.81]", "gravity = [0.0, -9.81, 0.0]")
        .replace(
            "start = [0.0, -0.025]",
            "start = [0.0, -0.025, 0.05]\nwidth = 0.1",
        )
        .replace("end = [1.0, -0.025]", "end = [1.0, -0.025, 0.05]")
        .replace(
            "distributed_load = [0.0, -20944.35]",
            "distributed_load = [0.0, -2094.435, 0.0]",
        );
    let scene = scene(&text, &[]);
    let mut solver = StructureSolver::<3>::from_scene(&scene).unwrap();
    let geometry = solver.declare().unwrap();
    assert_eq!(geometry.count(), 100 * 5 * 10);
    let free: Vec<f64> = geometry
        .positions
        .chunks_exact(3)
        .zip(&geometry.flags)
        .filter(|(_, f)| **f == protocol::FLAG_FREE_SIDE)
        .map(|(x, _)| x[1])
        .collect();
    assert_eq!(free.len(), 100 * 10);
    assert!(free.iter().all(|y| (y + 0.045).abs() < 1e-12));
    // Per unit width the strip carries the 2D load, so its static answer is the 2D one.
    let w = solver.static_solution(StaticLoad::Applied).unwrap().probes[0].1;
    assert!(relative_error(w, -7.0413e-5) < 1e-4, "{w}");
    let count = geometry.count();
    let (forces, mut velocities) = (vec![0.0; 3 * count], vec![0.0; 3 * count]);
    let (mut positions, mut volumes) = (vec![0.0; 3 * count], vec![0.0; count]);
    let info = StepInfo {
        step: 1,
        iteration: 0,
        time: 5e-4,
        dt: 5e-4,
    };
    solver.iterate(&info, &forces, &mut velocities).unwrap();
    solver.accept(&info, &mut positions, &mut volumes).unwrap();
    // Under the sudden load the plate starts to move down, uniformly across the width.
    let down: Vec<f64> = velocities.chunks_exact(3).map(|v| v[1]).collect();
    assert!(down.iter().all(|v| *v <= 1e-15) && down.iter().any(|v| *v < 0.0));
    let x: Vec<f64> = geometry.positions.chunks_exact(3).map(|p| p[0]).collect();
    let scale = down.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for a in 0..count {
        for b in a + 1..count {
            if (x[a] - x[b]).abs() < 1e-12 {
                assert!(
                    (down[a] - down[b]).abs() <= 1e-12 * scale,
                    "particles {a} and {b} at x = {} move differently: {} vs {}",
                    x[a],
                    down[a],
                    down[b]
                );
            }
        }
    }
}
