//! Failure handling over the real transport: refused handshakes, non-finite values, a killed,
//! hung or interrupted participant, concurrent runs. A killed process must be reported by the other
//! two within 3 s, naming it, and leave no iceoryx2 node or shared-memory file behind.
//!
//! The tests of this file compare the shared-memory directories before and after a run, so
//! they run one at a time (cargo runs test binaries one after another).

use fsi_tests::harness::{
    ModelRun, assert_no_stale_resources, assert_stopped_naming, column, serial, shm_entries,
    wait_all, wait_for_steps,
};
use std::time::Duration;

#[test]
fn a_mismatched_protocol_version_is_refused_at_the_handshake() {
    let _guard = serial();
    let before = shm_entries();
    let run = ModelRun::new(&[])
        .structure(&["--protocol-version", "99"])
        .run("version");
    for o in [&run.coupler, &run.fluid, &run.structure] {
        assert!(!o.success(), "{} should fail\n{}", o.name, run.logs());
    }
    assert!(
        run.coupler
            .log
            .contains("structure speaks protocol version 99, this process version 1"),
        "{}",
        run.logs()
    );
    assert!(
        run.fluid.log.contains("protocol version 99"),
        "{}",
        run.fluid.log
    );
    assert!(run.coupler.exited_after < 5.0);
    assert_no_stale_resources(&run.run_id, &before);
}

#[test]
fn a_mismatched_particle_count_is_refused_at_the_handshake() {
    let _guard = serial();
    let run = ModelRun::new(&[])
        .fluid(&["--expect-count", "10"])
        .structure(&["--count", "50"])
        .run("count");
    for o in [&run.coupler, &run.fluid, &run.structure] {
        assert!(!o.success(), "{} should fail\n{}", o.name, run.logs());
    }
    assert!(
        run.coupler
            .log
            .contains("expected 10 fictitious particles, the structure declares 50"),
        "{}",
        run.coupler.log
    );
    assert!(
        run.structure
            .log
            .contains("expected 10 fictitious particles"),
        "{}",
        run.structure.log
    );
}

#[test]
fn a_non_finite_velocity_stops_the_run_naming_step_and_iteration() {
    let _guard = serial();
    let run = ModelRun::new(&[])
        .structure(&["--poison-step", "3"])
        .run("nan");
    for o in [&run.coupler, &run.fluid, &run.structure] {
        assert!(!o.success(), "{} should fail\n{}", o.name, run.logs());
    }
    assert!(
        run.coupler
            .log
            .contains("non-finite velocities from the structure solver at step 3, iteration 0"),
        "{}",
        run.coupler.log
    );
    // The two steps before are kept.
    assert_eq!(run.steps().len(), 2);
}

/// Starts a long run, sends `signal` to `victim` once 50 steps are logged, and checks the
/// other two.
fn kill_one(victim: &str, signal: &str) {
    let _guard = serial();
    let before = shm_entries();
    let (run_id, out, mut processes) =
        ModelRun::new(&["time.end=1000.0"]).start(&format!("kill-{victim}"));
    assert!(
        wait_for_steps(&mut processes, &out, 50, Duration::from_secs(30)),
        "the run did not reach step 50"
    );
    let index = processes
        .iter()
        .position(|p| p.name == victim)
        .expect("victim");
    let pid = processes[index].child.id().to_string();
    let status = std::process::Command::new("kill")
        .args([signal, &pid])
        .status()
        .expect("kill");
    assert!(status.success());
    let outcomes = wait_all(&mut processes, Duration::from_secs(10));
    let logs: String = outcomes
        .iter()
        .map(|o| format!("--- {} ({:?})\n{}\n", o.name, o.status, o.log))
        .collect();
    for o in outcomes.iter().filter(|o| o.name != victim) {
        assert_stopped_naming(o, victim, 0.0..3.0, &logs);
    }
    // What was computed before the kill is on disk.
    let rows = fsi_tests::harness::read_csv(&out.join("coupling.csv"));
    assert!(rows.len() > 10, "{} steps logged\n{logs}", rows.len());
    assert!(column(&rows, "iterations").iter().all(|&n| n == 3.0));
    if victim != "coupler" {
        let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
        assert!(summary.contains("\"status\": \"failed\""), "{summary}");
    }
    assert_no_stale_resources(&run_id, &before);
}

#[test]
fn a_hung_participant_is_reported_after_the_reply_timeout() {
    // A fluid that is alive but stops answering (SIGSTOP): with coupling.timeouts.reply = 2 s
    // the coupler and the structure stop after 2 s (+ one 100 ms poll and the abort), naming
    // it; once it runs again it sees the abort, exits non-zero and removes its resources.
    let _guard = serial();
    let before = shm_entries();
    let (run_id, out, mut processes) =
        ModelRun::new(&["time.end=1000.0", "coupling.timeouts.reply=2.0"]).start("hang-fluid");
    assert!(
        wait_for_steps(&mut processes, &out, 50, Duration::from_secs(30)),
        "the run did not reach step 50"
    );
    let index = processes
        .iter()
        .position(|p| p.name == "fluid")
        .expect("fluid");
    let mut fluid = processes.remove(index);
    let pid = fluid.child.id().to_string();
    let signal = |name: &str| {
        let status = std::process::Command::new("kill")
            .args([name, &pid])
            .status()
            .expect("kill");
        assert!(status.success(), "kill {name} {pid}");
    };
    signal("-STOP");
    let outcomes = wait_all(&mut processes, Duration::from_secs(10));
    signal("-CONT");
    let fluid_outcome = wait_all(std::slice::from_mut(&mut fluid), Duration::from_secs(10));
    let logs: String = outcomes
        .iter()
        .chain(&fluid_outcome)
        .map(|o| format!("--- {} ({:?})\n{}\n", o.name, o.status, o.log))
        .collect();
    for o in &outcomes {
        // The reply timeout is 2 s; then one poll, the abort and the linger of the coupler.
        assert_stopped_naming(o, "fluid", 2.0..5.0, &logs);
    }
    let coupler = outcomes
        .iter()
        .find(|o| o.name == "coupler")
        .expect("coupler");
    assert!(
        coupler
            .log
            .contains("participant `fluid` did not answer within 2 s"),
        "{logs}"
    );
    let fluid_outcome = &fluid_outcome[0];
    assert!(
        fluid_outcome.status.is_some() && !fluid_outcome.success(),
        "the resumed fluid must stop with an error\n{logs}"
    );
    // What was computed before the hang is on disk.
    let rows = fsi_tests::harness::read_csv(&out.join("coupling.csv"));
    assert!(rows.len() > 10, "{} steps logged\n{logs}", rows.len());
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    assert!(summary.contains("\"status\": \"failed\""), "{summary}");
    assert_no_stale_resources(&run_id, &before);
}

#[test]
fn killing_the_fluid_stops_the_others_within_3_s() {
    kill_one("fluid", "-KILL");
}

#[test]
fn killing_the_structure_stops_the_others_within_3_s() {
    kill_one("structure", "-KILL");
}

#[test]
fn killing_the_coupler_stops_the_others_within_3_s() {
    kill_one("coupler", "-KILL");
}

#[test]
fn terminating_the_fluid_stops_the_others_within_3_s() {
    kill_one("fluid", "-TERM");
}

#[test]
fn terminating_the_structure_stops_the_others_within_3_s() {
    kill_one("structure", "-TERM");
}

#[test]
fn terminating_the_coupler_stops_the_run_cleanly() {
    let _guard = serial();
    let before = shm_entries();
    let (run_id, out, mut processes) = ModelRun::new(&["time.end=1000.0"]).start("term");
    assert!(
        wait_for_steps(&mut processes, &out, 50, Duration::from_secs(30)),
        "the run did not reach step 50"
    );
    let pid = processes[0].child.id().to_string();
    std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill");
    let outcomes = wait_all(&mut processes, Duration::from_secs(10));
    for o in &outcomes {
        assert!(
            o.status.is_some() && !o.success(),
            "{}: {:?}\n{}",
            o.name,
            o.status,
            o.log
        );
        assert!(o.exited_after < 3.0, "{} took {} s", o.name, o.exited_after);
    }
    assert!(
        outcomes[1].log.contains("interrupted"),
        "{}",
        outcomes[1].log
    );
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    assert!(summary.contains("interrupted by a signal"), "{summary}");
    assert_no_stale_resources(&run_id, &before);
}

#[test]
fn two_runs_at_the_same_time_do_not_interfere() {
    let _guard = serial();
    let slow = ModelRun::new(&["time.end=2.0"]);
    let other = ModelRun::new(&[
        "time.end=2.0",
        "coupling.accelerator.kind=\"constant\"",
        "coupling.accelerator.omega=0.12",
    ]);
    let (_, out_a, mut a) = slow.start("concurrent-a");
    let (_, out_b, mut b) = other.start("concurrent-b");
    let outcomes_a = wait_all(&mut a, Duration::from_secs(60));
    let outcomes_b = wait_all(&mut b, Duration::from_secs(60));
    for o in outcomes_a.iter().chain(&outcomes_b) {
        assert!(o.success(), "{} failed: {}", o.name, o.log);
    }
    let rows_a = fsi_tests::harness::read_csv(&out_a.join("coupling.csv"));
    let rows_b = fsi_tests::harness::read_csv(&out_b.join("coupling.csv"));
    assert_eq!(rows_a.len(), 2000);
    assert_eq!(rows_b.len(), 2000);
    assert!(column(&rows_a, "iterations").iter().all(|&n| n == 3.0));
    assert!(column(&rows_b, "iterations").iter().all(|&n| n == 7.0));
}

/// A second process started with the run id of a live run is refused at once with a message
/// that says so, and the live run is not disturbed.
#[test]
fn a_run_id_in_use_is_refused_and_the_live_run_goes_on() {
    let _guard = serial();
    let before = shm_entries();
    let live = ModelRun::new(&["time.end=2.0"]);
    let (run_id, out, mut processes) = live.start("in-use");
    assert!(
        wait_for_steps(&mut processes, &out, 10, Duration::from_secs(30)),
        "the run did not reach step 10"
    );
    let second_out = fsi_tests::harness::output_dir(&format!("{run_id}-second"));
    let scene = fsi_tests::harness::repo_root().join("tests/scenes/added-mass.toml");
    let args = vec![
        "--scene".to_string(),
        scene.display().to_string(),
        "--run-id".into(),
        run_id.clone(),
        "--out".into(),
        second_out.display().to_string(),
    ];
    let mut second = vec![fsi_tests::harness::spawn(
        "coupler",
        &fsi_tests::harness::bin("coupler"),
        &args,
        &second_out,
    )];
    let refused = wait_all(&mut second, Duration::from_secs(10));
    let o = &refused[0];
    assert!(
        !o.success(),
        "a second coupler of run {run_id} ran: {}",
        o.log
    );
    assert!(
        o.exited_after < 3.0,
        "refused after {:.1} s",
        o.exited_after
    );
    assert!(
        o.log.contains(&format!(
            "the run id `{run_id}` is in use: a coupler of that run is alive"
        )),
        "{}",
        o.log
    );
    let outcomes = wait_all(&mut processes, Duration::from_secs(60));
    for o in &outcomes {
        assert!(o.success(), "{} of the live run failed: {}", o.name, o.log);
    }
    let rows = fsi_tests::harness::read_csv(&out.join("coupling.csv"));
    assert_eq!(rows.len(), 2000, "the live run completed");
    assert_no_stale_resources(&run_id, &before);
}

/// A run whose three processes all die at once (as in a machine crash) leaves dead nodes and
/// their shared memory behind; the next run with the same id is not blocked by them: it
/// removes them at start, says so, and runs to the end.
#[test]
fn a_stale_run_left_by_a_crash_is_cleaned_by_the_next_run_with_its_id() {
    let _guard = serial();
    let before = shm_entries();
    let crashed = ModelRun::new(&["time.end=1000.0"]);
    let (run_id, out, mut processes) = crashed.start("stale");
    assert!(
        wait_for_steps(&mut processes, &out, 20, Duration::from_secs(30)),
        "the run did not get going"
    );
    for p in &processes {
        let _ = std::process::Command::new("kill")
            .args(["-KILL", &p.child.id().to_string()])
            .status();
    }
    let _ = wait_all(&mut processes, Duration::from_secs(5));
    let stale = fsi_tests::harness::nodes_of_run(&run_id);
    assert_eq!(
        stale.len(),
        3,
        "the crash should leave the three dead nodes: {stale:?}"
    );

    let next = ModelRun::new(&["time.end=0.2"]);
    let (_, next_out, mut processes) = next.start_as(run_id.clone(), "-next");
    let outcomes = wait_all(&mut processes, Duration::from_secs(60));
    let logs: String = outcomes
        .iter()
        .map(|o| format!("--- {}\n{}\n", o.name, o.log))
        .collect();
    for o in &outcomes {
        assert!(o.success(), "{} of the next run failed\n{logs}", o.name);
    }
    assert!(
        logs.contains(&format!(
            "run `{run_id}`: found 3 dead process(es) of an earlier run with this id, left by \
             a crash"
        )) && logs.contains("their stale shared memory is removed"),
        "the next run must say that it cleaned up\n{logs}"
    );
    assert_eq!(
        fsi_tests::harness::read_csv(&next_out.join("coupling.csv")).len(),
        200
    );
    assert_no_stale_resources(&run_id, &before);
}
