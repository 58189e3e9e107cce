//! "Bring your own solver": the structure participant replaced by an external code that knows
//! only PROTOCOL.md — `examples/python-beam/beam_participant.py`, an Euler–Bernoulli plate
//! strip (cubic Hermite elements) in Python with the PyPI packages iceoryx2 and numpy.
//!
//! The real coupler and fluid-solver run the paper's hydrostatic plate at a coarse resolution
//! (d = 25 mm, Δt = 1.25 ms, Δt/d as in the paper; 3 200 water particles, 80 plate particles),
//! once with the Python beam and once with the Rust Timoshenko beam (`structure-solver`).
//!
//! **The model difference.** Under the same load the two beams differ in flexibility only:
//! the Euler–Bernoulli beam has no shear deformation and its cubic Hermite elements are
//! nodally exact, δ = qL⁴/(384 D) = 6.8604e-5 m under the hydrostatic load plus self weight;
//! 20 linear Timoshenko elements with reduced integration give 7.0413e-5 m (shear flexibility
//! qL²/(8κGA) adds +3.6 %, the linear element's discretisation −4/N² of the bending part
//! takes about −1 % off; physics notes §3). Both are linear, so the ratio of their mean
//! deflections under the same water column is the ratio of the static answers,
//! 6.8604 / 7.0413 = 0.9743 (the Python beam deflects 2.57 % less). The test requires the
//! measured ratio of the last-half mean deflections to match it within 1 %: the two coupled
//! runs are different dynamical systems (wet periods differ by the shear flexibility and the
//! rotary inertia, so a finite averaging window catches the oscillation differently), and the
//! load the coarse fluid transfers carries noise of that order.
//!
//! The Python environment is made by `scripts/python-env` (a pinned venv, created on first
//! use); if it cannot be made the tests fail and say why.

use fsi_tests::harness::{
    Outcome, Process, assert_no_stale_resources, assert_stopped_naming, bin, column, json_number,
    output_dir, python, read_csv, repo_root, serial, shm_entries, spawn, unique_run_id, wait_all,
    wait_for_steps,
};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Coarse hydrostatic plate: d = 25 mm (plate h = 50 mm = 2 particle layers), Δt = 1.25 ms.
/// The side walls are widened to 0.1 m = 4 layers on the water's lattice, as in
/// `hydrostatic_plate.rs` (the scene's 40 mm would be one layer, off the wall face).
const COARSE: &[&str] = &[
    "scene.spacing=0.025",
    "time.step=1.25e-3",
    "fluid.walls.0.min=[-0.1, -0.05]",
    "fluid.walls.1.max=[1.1, 2.0]",
    "output.fields_every=0",
];
/// Simulated time of the comparison runs (240 steps; the wet plate period is ≈ 6–12 ms).
const END: f64 = 0.3;

/// Static mid-span deflections (m, magnitudes) of the two models under the scene's analytic
/// load plus self weight; the summaries of both runs must report them.
const STATIC_EULER_BERNOULLI: f64 = 6.8604e-5;
const STATIC_TIMOSHENKO_20: f64 = 7.0413e-5;
/// Allowed deviation of the measured mean-deflection ratio from the static ratio.
const RATIO_TOLERANCE: f64 = 0.01;

fn scene() -> PathBuf {
    repo_root().join("scenes/hydrostatic-plate.toml")
}

fn participant() -> PathBuf {
    repo_root().join("examples/python-beam/beam_participant.py")
}

enum Structure {
    Rust,
    Python(PathBuf),
}

/// Starts coupler, fluid-solver and the structure participant; returns them in that order.
fn start(tag: &str, structure: &Structure, sets: &[String]) -> (String, PathBuf, Vec<Process>) {
    let run_id = unique_run_id(tag);
    let out = output_dir(&run_id);
    // As scripts/run does: the scene is resolved once, and every process reads the result.
    let resolved = out.join("scene.toml");
    let mut check = std::process::Command::new(bin("fsi-scene"));
    check
        .arg("check")
        .arg(scene())
        .arg("--write")
        .arg(&resolved);
    for s in sets {
        check.arg("--set").arg(s);
    }
    let checked = check.output().expect("fsi-scene runs");
    assert!(
        checked.status.success(),
        "{}",
        String::from_utf8_lossy(&checked.stderr)
    );
    let args = vec![
        "--scene".to_string(),
        resolved.display().to_string(),
        "--run-id".into(),
        run_id.clone(),
        "--out".into(),
        out.display().to_string(),
    ];
    let structure = match structure {
        Structure::Rust => spawn("structure", &bin("structure-solver"), &args, &out),
        Structure::Python(python) => {
            let mut with_script = vec![participant().display().to_string()];
            with_script.extend(args.iter().cloned());
            spawn("structure", python, &with_script, &out)
        }
    };
    let processes = vec![
        spawn("coupler", &bin("coupler"), &args, &out),
        spawn("fluid", &bin("fluid-solver"), &args, &out),
        structure,
    ];
    (run_id, out, processes)
}

fn coarse(end: f64) -> Vec<String> {
    let mut sets: Vec<String> = COARSE.iter().map(|s| s.to_string()).collect();
    sets.push(format!("time.end={end}"));
    sets
}

fn logs(outcomes: &[Outcome]) -> String {
    outcomes
        .iter()
        .map(|o| format!("--- {} ({:?})\n{}\n", o.name, o.status, o.log))
        .collect()
}

/// Runs to the end; checks that all three succeeded and every step converged. Returns the
/// last-half mean mid-span deflection, the mean iterations per step and the static answer of
/// the structure's summary.
fn converged_run(tag: &str, structure: &Structure) -> (f64, f64, f64) {
    let (_, out, mut processes) = start(tag, structure, &coarse(END));
    let outcomes = wait_all(&mut processes, Duration::from_secs(240));
    for o in &outcomes {
        assert!(o.success(), "{} failed\n{}", o.name, logs(&outcomes));
    }
    let steps = read_csv(&out.join("coupling.csv"));
    let expected_steps = (END / 1.25e-3).round() as usize;
    assert_eq!(steps.len(), expected_steps, "{}", logs(&outcomes));
    let converged = column(&steps, "converged");
    assert!(
        converged.iter().all(|&c| c == 1.0),
        "{tag}: steps {:?} did not converge",
        converged
            .iter()
            .enumerate()
            .filter(|(_, c)| **c != 1.0)
            .map(|(i, _)| i + 1)
            .collect::<Vec<_>>()
    );
    let iterations = column(&steps, "iterations");
    let per_step = iterations.iter().sum::<f64>() / iterations.len() as f64;
    (
        last_half_mean(&out),
        per_step,
        json_number(
            &out.join("structure-summary.json"),
            "static_midspan_deflection",
        ),
    )
}

fn last_half_mean(out: &Path) -> f64 {
    let probes = read_csv(&out.join("probes.csv"));
    let time = column(&probes, "time");
    let deflection = column(&probes, "midspan_deflection");
    let end = *time.last().expect("probe rows");
    let half: Vec<f64> = time
        .iter()
        .zip(&deflection)
        .filter(|(t, _)| **t > 0.5 * end)
        .map(|(_, w)| *w)
        .collect();
    half.iter().sum::<f64>() / half.len() as f64
}

#[test]
fn the_python_beam_replaces_the_rust_beam_on_the_hydrostatic_plate() {
    let python = python();
    let _guard = serial();
    let (py_mean, py_iterations, py_static) =
        converged_run("ext-python", &Structure::Python(python));
    let (rs_mean, rs_iterations, rs_static) = converged_run("ext-rust", &Structure::Rust);

    // The stated model difference: the static answers of the two structure codes.
    assert!(
        (py_static.abs() / STATIC_EULER_BERNOULLI - 1.0).abs() < 1e-3,
        "Euler–Bernoulli static answer {py_static}"
    );
    assert!(
        (rs_static.abs() / STATIC_TIMOSHENKO_20 - 1.0).abs() < 1e-3,
        "Timoshenko static answer {rs_static}"
    );
    let model_ratio = py_static / rs_static;
    let measured_ratio = py_mean / rs_mean;
    println!(
        "mean mid-span deflection over the last half: Python (Euler–Bernoulli) {py_mean:.5e} m, \
         Rust (Timoshenko) {rs_mean:.5e} m; difference {:+.3} % vs the models' static \
         difference {:+.3} %; iterations per step {py_iterations:.2} (Python) vs \
         {rs_iterations:.2} (Rust)",
        100.0 * (measured_ratio - 1.0),
        100.0 * (model_ratio - 1.0)
    );
    assert!(
        py_mean < 0.0 && rs_mean < 0.0,
        "both plates must sag: {py_mean}, {rs_mean}"
    );
    assert!(
        (measured_ratio / model_ratio - 1.0).abs() < RATIO_TOLERANCE,
        "Python/Rust mean deflection ratio {measured_ratio:.5} differs from the static model \
         ratio {model_ratio:.5} by more than {} %",
        100.0 * RATIO_TOLERANCE
    );
}

#[test]
fn killing_the_python_beam_stops_the_rust_processes_within_3_s() {
    let python = python();
    let _guard = serial();
    let before = shm_entries();
    let (run_id, out, mut processes) =
        start("ext-kill", &Structure::Python(python), &coarse(1000.0));
    // Wait until the run is well under way (a few accepted steps), then kill -9 the Python beam.
    if !wait_for_steps(&mut processes, &out, 10, Duration::from_secs(60)) {
        let outcomes = wait_all(&mut processes, Duration::from_secs(5));
        panic!("the run did not get going\n{}", logs(&outcomes));
    }
    let victim = processes
        .iter()
        .position(|p| p.name == "structure")
        .expect("structure");
    let pid = processes[victim].child.id().to_string();
    let status = std::process::Command::new("kill")
        .args(["-KILL", &pid])
        .status()
        .expect("kill");
    assert!(status.success());
    let outcomes = wait_all(&mut processes, Duration::from_secs(10));
    let all = logs(&outcomes);
    for o in outcomes.iter().filter(|o| o.name != "structure") {
        // exited_after counts from the start of wait_all, right after the kill.
        assert_stopped_naming(o, "structure", 0.0..3.0, &all);
        println!("{} exited {:.2} s after the kill", o.name, o.exited_after);
    }
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    assert!(summary.contains("\"status\": \"failed\""), "{summary}");
    // No iceoryx2 node of the run and no new shared-memory file is left (the survivors clean
    // up the dead node of the killed process).
    assert_no_stale_resources(&run_id, &before);
}
