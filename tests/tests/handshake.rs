//! A structure whose declaration breaks PROTOCOL.md §3 is refused at the handshake, end to
//! end: `tests/python/faulty.py` (a structure on the `fsi_participant` library)
//! declares the benchmark plate shifted 0.3 d off the fluid's lattice, or with a layer
//! missing, to the real coupler and fluid-solver. The fluid refuses it once (its answer to
//! Initialize, no Abort after it), the coupler stops the run with the fluid's reason, every
//! process exits non-zero within a few seconds, and nothing of the run is left behind.

use fsi_tests::harness::{
    Outcome, assert_no_stale_resources, bin, output_dir, process_args, python, repo_root,
    resolve_scene, serial, shm_entries, spawn, unique_run_id, wait_all,
};
use std::time::Duration;

fn logs(outcomes: &[Outcome]) -> String {
    outcomes
        .iter()
        .map(|o| format!("--- {} ({:?})\n{}\n", o.name, o.status, o.log))
        .collect()
}

/// Runs the wrong declaration `mode`; returns the outcomes of coupler, fluid and structure.
fn refused(mode: &str) -> Vec<Outcome> {
    let python = python();
    let _guard = serial();
    let before = shm_entries();
    let run_id = unique_run_id(&format!("decl-{mode}"));
    let out = output_dir(&run_id);
    let sets = ["output.fields_every=0".to_string()];
    let scene = resolve_scene(
        &repo_root().join("scenes/hydrostatic-plate.toml"),
        &sets,
        &out,
    );
    let args = process_args(&scene, &run_id, &out);
    let mut structure_args = vec![
        repo_root()
            .join("tests/python/faulty.py")
            .display()
            .to_string(),
        "--role".into(),
        "structure".into(),
        "--fault".into(),
        mode.into(),
    ];
    structure_args.extend(args.iter().cloned());
    let mut processes = vec![
        spawn("coupler", &bin("coupler"), &args, &out),
        spawn("fluid", &bin("fluid-solver"), &args, &out),
        spawn("structure", &python, &structure_args, &out),
    ];
    let outcomes = wait_all(&mut processes, Duration::from_secs(30));
    let all = logs(&outcomes);
    for o in &outcomes {
        assert!(
            o.status.is_some(),
            "{} still ran at the watchdog\n{all}",
            o.name
        );
        assert!(
            !o.success(),
            "{} exited 0 after a refused declaration\n{all}",
            o.name
        );
        assert!(
            o.exited_after < 10.0,
            "{} took {:.1} s to stop\n{all}",
            o.name,
            o.exited_after
        );
    }
    // Refused once: the structure learns of it from the coupler's Abort, not from the fluid.
    assert!(
        outcomes[2].log.contains("run aborted by `coupler`")
            && outcomes[2].log.contains("fluid refused the declaration"),
        "the structure must be stopped by the coupler with the fluid's reason\n{all}"
    );
    assert!(
        !outcomes[2].log.contains("aborted by `fluid`"),
        "the fluid sent an Abort after its refusal\n{all}"
    );
    assert_no_stale_resources(&run_id, &before);
    outcomes
}

#[test]
fn a_declaration_off_the_lattice_is_refused_at_the_handshake() {
    let outcomes = refused("shifted");
    let coupler = &outcomes[0].log;
    assert!(
        coupler.contains("fluid refused the declaration")
            && coupler.contains("off the fluid's particle lattice by (+0.300, +0.000) spacings"),
        "the coupler must say what is wrong:\n{}",
        logs(&outcomes)
    );
}

#[test]
fn a_declaration_with_a_missing_layer_is_refused_at_the_handshake() {
    let outcomes = refused("missing-layer");
    let coupler = &outcomes[0].log;
    assert!(
        coupler.contains("the structure declares 400 fictitious particles")
            && coupler.contains("hold 500 (beam 0: 100 × 5)"),
        "the coupler must say what is wrong:\n{}",
        logs(&outcomes)
    );
}
