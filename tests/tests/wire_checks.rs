//! Bad data on the wire is caught by the receiver, not only by a well-behaved sender:
//! `tests/python/faulty.py` (participants on `fsi_participant` with the sender's own buffer
//! checks switched off) runs against the real coupler and solvers.
//!
//! * a NaN in the structure's velocities at step 3 → the coupler stops the run naming the
//!   structure, the step, the iteration and the value index;
//! * the structure's velocities one value short → the coupler names the lengths;
//! * a NaN in the structure's accepted geometry → fluid-solver stops the run;
//! * a fluid that acknowledges one particle fewer than declared → the coupler's own count
//!   check stops the run at the handshake (the participants never see the mismatch).
//!
//! Every process exits non-zero within 3 s of the fault and nothing of the run is left.

use fsi_tests::harness::{
    Outcome, assert_no_stale_resources, bin, output_dir, process_args, python, repo_root,
    resolve_scene, serial, shm_entries, spawn, unique_run_id, wait_all,
};
use std::time::Duration;

/// The coarse plate of `external_structure.rs`: d = 25 mm, Δt = 1.25 ms, walls on the lattice.
const COARSE: &[&str] = &[
    "scene.spacing=0.025",
    "time.step=1.25e-3",
    "time.end=0.05",
    "fluid.walls.0.min=[-0.1, -0.05]",
    "fluid.walls.1.max=[1.1, 2.0]",
    "output.fields_every=0",
];

fn logs(outcomes: &[Outcome]) -> String {
    outcomes
        .iter()
        .map(|o| format!("--- {} ({:?})\n{}\n", o.name, o.status, o.log))
        .collect()
}

/// Runs coupler, fluid and structure with the faulty participant in `role`; asserts that all
/// three fail within 3 s of each other and leave nothing behind; returns the outcomes (coupler, fluid,
/// structure).
fn faulty_run(role: &str, fault: &str) -> Vec<Outcome> {
    let python = python();
    let _guard = serial();
    let before = shm_entries();
    let run_id = unique_run_id(&format!("wire-{fault}"));
    let out = output_dir(&run_id);
    let sets: Vec<String> = COARSE.iter().map(|s| s.to_string()).collect();
    let scene = resolve_scene(
        &repo_root().join("scenes/hydrostatic-plate.toml"),
        &sets,
        &out,
    );
    let args = process_args(&scene, &run_id, &out);
    let mut faulty = vec![
        repo_root()
            .join("tests/python/faulty.py")
            .display()
            .to_string(),
        "--role".into(),
        role.into(),
        "--fault".into(),
        fault.into(),
    ];
    faulty.extend(args.iter().cloned());
    let mut processes = vec![spawn("coupler", &bin("coupler"), &args, &out)];
    if role == "fluid" {
        processes.push(spawn("fluid", &python, &faulty, &out));
        processes.push(spawn("structure", &bin("structure-solver"), &args, &out));
    } else {
        processes.push(spawn("fluid", &bin("fluid-solver"), &args, &out));
        processes.push(spawn("structure", &python, &faulty, &out));
    }
    let outcomes = wait_all(&mut processes, Duration::from_secs(60));
    let all = logs(&outcomes);
    let first = outcomes
        .iter()
        .map(|o| o.exited_after)
        .fold(f64::INFINITY, f64::min);
    for o in &outcomes {
        assert!(
            o.status.is_some(),
            "{} still ran at the watchdog\n{all}",
            o.name
        );
        assert!(!o.success(), "{} exited 0 after the fault\n{all}", o.name);
        assert!(
            o.exited_after - first < 3.0,
            "{} stopped {:.2} s after the first process\n{all}",
            o.name,
            o.exited_after - first
        );
    }
    assert_no_stale_resources(&run_id, &before);
    outcomes
}

fn assert_says(o: &Outcome, text: &str, outcomes: &[Outcome]) {
    assert!(
        o.log.contains(text),
        "{} must say `{text}`:\n{}",
        o.name,
        logs(outcomes)
    );
}

#[test]
fn non_finite_structure_velocities_are_caught_by_the_coupler() {
    let outcomes = faulty_run("structure", "nan-velocities");
    assert_says(
        &outcomes[0],
        "non-finite velocities from the structure solver at step 3, iteration 0 (value index 7)",
        &outcomes,
    );
    // Found by the receiver: the faulty sender hears of it from the coupler.
    assert_says(
        &outcomes[2],
        "run aborted by `coupler` (NON_FINITE)",
        &outcomes,
    );
}

#[test]
fn structure_velocities_of_the_wrong_length_are_caught_by_the_coupler() {
    let outcomes = faulty_run("structure", "short-velocities");
    assert_says(
        &outcomes[0],
        "structure velocities: payload has 159 values, expected 160",
        &outcomes,
    );
    assert_says(
        &outcomes[2],
        "run aborted by `coupler` (PROTOCOL_ERROR)",
        &outcomes,
    );
}

#[test]
fn a_non_finite_accepted_geometry_is_caught_by_the_fluid() {
    let outcomes = faulty_run("structure", "nan-geometry");
    assert_says(
        &outcomes[1],
        "non-finite geometry from the structure solver at step 3",
        &outcomes,
    );
    assert_says(
        &outcomes[2],
        "run aborted by `fluid` (NON_FINITE)",
        &outcomes,
    );
}

#[test]
fn a_particle_count_mismatch_is_caught_by_the_coupler_at_the_handshake() {
    let outcomes = faulty_run("fluid", "count-ack");
    assert_says(
        &outcomes[0],
        "fluid acknowledges 79 fictitious particles, structure declares 80",
        &outcomes,
    );
    // The structure hears it from the coupler: the check is the coupler's.
    assert_says(&outcomes[2], "fluid acknowledges 79", &outcomes);
}
