//! Fault soak: 30 trials, each killing (`kill -9`) one of the three real processes —
//! coupler, fluid-solver, structure-solver — of a coarse hydrostatic-plate run (d = 25 mm,
//! 80 steps) at a pseudo-random moment of a phase that rotates through the trials:
//!
//! * **start-up**: 0–400 ms after the processes were started (node creation, the start-up
//!   barrier, the handshake; `coupling.timeouts.startup` = 2 s);
//! * **running**: between two coupling rows, at a random point of the run's steps;
//! * **finishing**: as soon as the last row of `coupling.csv` is written (the Finish exchange).
//!
//! Every trial must end within 3 s of the kill for every survivor (2 s of start-up timeout
//! for a process that never met its peer, plus the abort); a survivor that fails names the
//! killed role; the survivors of a kill after the run finished may succeed. The CSV outputs
//! parse, and `probes.csv` holds the rows of every step the coupler logged (one more if the
//! structure accepted a step the coupler did not log yet); nothing of the run is left in
//! shared memory (the check filters by run id). The seed is printed; `FSI_SOAK_SEED=N`
//! repeats a sequence.
//!
//! Beside the kills: a hung coupler (SIGSTOP; the participants stop after their reply
//! timeout, naming it) and a participant that never starts (the others stop after the
//! start-up timeout, naming it). NaN and wrong-length buffers are in `wire_checks.rs`.

use fsi_tests::harness::{
    Outcome, assert_no_stale_resources, assert_no_stale_resources_but_port_lifecycle, bin,
    csv_rows_so_far, read_csv, repo_root, serial, shm_entries, signal, start_real_roles,
    start_real_run, wait_all, wait_until,
};
use std::path::Path;
use std::time::{Duration, Instant};

const TRIALS: usize = 30;
const STEPS: usize = 80;

fn sets(extra: &[&str]) -> Vec<String> {
    [
        "scene.spacing=0.025",
        "time.step=1.25e-3",
        "time.end=0.1",
        "fluid.walls.0.min=[-0.1, -0.05]",
        "fluid.walls.1.max=[1.1, 2.0]",
        "output.fields_every=0",
        "coupling.timeouts.startup=2.0",
        "coupling.timeouts.reply=2.0",
    ]
    .iter()
    .chain(extra)
    .map(|s| s.to_string())
    .collect()
}

fn scene() -> std::path::PathBuf {
    repo_root().join("scenes/hydrostatic-plate.toml")
}

/// SplitMix64: a small, well-mixed sequence for reproducible trials.
struct Sequence(u64);

impl Sequence {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

fn logs(outcomes: &[Outcome]) -> String {
    outcomes
        .iter()
        .map(|o| {
            format!(
                "--- {} ({:?}, {:.2} s)\n{}\n",
                o.name, o.status, o.exited_after, o.log
            )
        })
        .collect()
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    StartUp,
    Running,
    Finishing,
}

/// The outputs of a run that stopped: every CSV parses, probes.csv has a row per logged step.
fn check_outputs(out: &Path, context: &str) {
    let steps = read_csv(&out.join("coupling.csv")).len();
    let probes = if out.join("probes.csv").exists() {
        read_csv(&out.join("probes.csv")).len()
    } else {
        0
    };
    let _ = read_csv(&out.join("iterations.csv"));
    assert!(
        probes >= steps && probes <= steps + 1,
        "{context}: coupling.csv has {steps} steps, probes.csv {probes} rows"
    );
}

#[test]
fn thirty_random_kills_of_the_real_processes_are_each_detected_within_3_s() {
    let _guard = serial();
    let seed = std::env::var("FSI_SOAK_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(1)
        });
    println!("fault soak seed {seed} (FSI_SOAK_SEED={seed} repeats it)");
    let mut random = Sequence(seed);
    let roles = ["coupler", "fluid", "structure"];
    let mut detection: Vec<(Phase, &str, f64)> = Vec::new();
    // Files of nodes or services whose creation a start-up kill interrupted (see
    // assert_no_stale_resources_but_port_lifecycle).
    let mut partial_nodes = 0;
    for trial in 0..TRIALS {
        let phase = [Phase::StartUp, Phase::Running, Phase::Finishing][trial % 3];
        let victim = roles[random.below(3) as usize];
        let before = shm_entries();
        let (run_id, out, mut processes) =
            start_real_run(&format!("soak-{trial}"), &scene(), &sets(&[]));
        let coupling = out.join("coupling.csv");
        let context = format!("trial {trial} (seed {seed}): {victim} killed in {phase:?}");
        match phase {
            Phase::StartUp => {
                std::thread::sleep(Duration::from_millis(random.below(400)));
            }
            Phase::Running => {
                let at = 1 + random.below(STEPS as u64 - 2) as usize;
                assert!(
                    wait_until(&mut processes, Duration::from_secs(30), || {
                        csv_rows_so_far(&coupling) >= at
                    }),
                    "{context}: the run did not reach step {at}"
                );
            }
            Phase::Finishing => {
                assert!(
                    wait_until(&mut processes, Duration::from_secs(30), || {
                        csv_rows_so_far(&coupling) >= STEPS
                    }),
                    "{context}: the run did not reach its last step"
                );
            }
        }
        let index = roles.iter().position(|r| *r == victim).expect("role");
        signal(&processes[index], "-KILL");
        let outcomes = wait_all(&mut processes, Duration::from_secs(15));
        let all = logs(&outcomes);
        let mut slowest = 0.0f64;
        for o in outcomes.iter().filter(|o| o.name != victim) {
            assert!(o.status.is_some(), "{context}: {} still ran\n{all}", o.name);
            assert!(
                o.exited_after < 3.0,
                "{context}: {} stopped {:.2} s after the kill\n{all}",
                o.name,
                o.exited_after
            );
            if !o.success() {
                assert!(
                    o.log.contains(victim),
                    "{context}: {} failed without naming {victim}\n{all}",
                    o.name
                );
            }
            slowest = slowest.max(o.exited_after);
        }
        if phase != Phase::StartUp {
            check_outputs(&out, &context);
        }
        if phase != Phase::Running {
            // Killed after its peers had finished and left, or before they met it: nobody
            // is there to clean up after it. scripts/run runs fsi-cleanup after every run
            // for these cases, and so does the test.
            let cleanup = std::process::Command::new(bin("fsi-cleanup"))
                .arg(&run_id)
                .output()
                .expect("fsi-cleanup runs");
            assert!(
                cleanup.status.success(),
                "{context}: fsi-cleanup failed: {}",
                String::from_utf8_lossy(&cleanup.stderr)
            );
        }
        // No node of the run and no shared memory; small files of a half-created node or
        // service (a kill inside iceoryx2's creation, or a cleanup of one) are counted. A
        // kill in the finishing phase can land while the victim drops its ports, the mirror
        // of a kill during their creation: an event segment left that way (seen twice in
        // clean-clone CI, trial 11 of seed 1797597496706180221 among them) is counted too.
        let in_port_lifecycle = matches!(phase, Phase::StartUp | Phase::Finishing);
        partial_nodes +=
            assert_no_stale_resources_but_port_lifecycle(&run_id, &before, in_port_lifecycle);
        detection.push((phase, victim, slowest));
    }
    println!(
        "the kills left {partial_nodes} file(s) of half-created nodes or services (markers in /tmp/iceoryx2, or an event segment of a start-up or finishing kill)"
    );
    for phase in [Phase::StartUp, Phase::Running, Phase::Finishing] {
        let times: Vec<f64> = detection
            .iter()
            .filter(|d| d.0 == phase)
            .map(|d| d.2)
            .collect();
        println!(
            "{phase:?}: {} trials, slowest survivor {:.2} s after the kill",
            times.len(),
            times.iter().copied().fold(0.0, f64::max)
        );
    }
}

#[test]
fn a_hung_coupler_is_reported_by_both_participants_after_the_reply_timeout() {
    let _guard = serial();
    let before = shm_entries();
    let (run_id, out, mut processes) =
        start_real_run("soak-hang", &scene(), &sets(&["time.end=10.0"]));
    let coupling = out.join("coupling.csv");
    assert!(
        wait_until(&mut processes, Duration::from_secs(30), || csv_rows_so_far(
            &coupling
        ) >= 10),
        "the run did not get going"
    );
    let mut coupler = processes.remove(0);
    signal(&coupler, "-STOP");
    let outcomes = wait_all(&mut processes, Duration::from_secs(15));
    signal(&coupler, "-CONT");
    let resumed = wait_all(std::slice::from_mut(&mut coupler), Duration::from_secs(15));
    let all = logs(&outcomes) + &logs(&resumed);
    for o in &outcomes {
        // The reply timeout is 2 s; then one 100 ms poll and the abort.
        assert!(
            o.status.is_some() && !o.success() && (2.0..5.0).contains(&o.exited_after),
            "{} must stop 2–5 s after the coupler hung\n{all}",
            o.name
        );
        assert!(
            o.log
                .contains("participant `coupler` did not answer within 2 s"),
            "{} must name the hung coupler\n{all}",
            o.name
        );
    }
    assert!(
        resumed[0].status.is_some() && !resumed[0].success(),
        "the resumed coupler must stop with an error\n{all}"
    );
    check_outputs(&out, "hung coupler");
    assert_no_stale_resources(&run_id, &before);
}

#[test]
fn a_participant_that_never_starts_is_reported_after_the_startup_timeout() {
    let _guard = serial();
    let before = shm_entries();
    // The structure is never started.
    let (run_id, _, mut processes) =
        start_real_roles("soak-missing", &scene(), &sets(&[]), &["coupler", "fluid"]);
    let outcomes = wait_all(&mut processes, Duration::from_secs(15));
    let all = logs(&outcomes);
    for o in &outcomes {
        // A process counts its start-up timeout from its own start (`lived` counts from the
        // spawn; `exited_after`, from the wait that begins after both spawns, can be shorter).
        assert!(
            o.status.is_some() && !o.success() && (2.0..5.0).contains(&o.lived),
            "{} must stop 2–5 s after its start (start-up timeout 2 s), stopped after {:.2} s\n{all}",
            o.name,
            o.lived
        );
        assert!(
            o.log.contains("structure") && o.log.contains("did not connect within 2 s"),
            "{} must name the missing structure\n{all}",
            o.name
        );
    }
    assert_no_stale_resources(&run_id, &before);
}

/// SIGINT to `scripts/run` (Ctrl-C): it passes SIGTERM to the three processes, which abort
/// the run cleanly; it exits 130 with nothing of the run left running or in shared memory.
#[test]
fn interrupting_scripts_run_stops_every_process_cleanly() {
    let _guard = serial();
    let before = shm_entries();
    let run_id = fsi_tests::harness::unique_run_id("soak-sigint");
    let out = fsi_tests::harness::bin_dir()
        .join("test-runs")
        .join(&run_id);
    let mut args = vec![
        scene().display().to_string(),
        "--no-build".to_string(),
        "--run-id".into(),
        run_id.clone(),
        "--out".into(),
        out.display().to_string(),
    ];
    for s in sets(&["time.end=10.0"]) {
        args.push("--set".into());
        args.push(s);
    }
    let mut command = std::process::Command::new(repo_root().join("scripts/run"));
    command
        .args(&args)
        .env("FSI_NO_REPORT", "1")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    // A shell cannot trap a signal that was ignored when it started, and a test run started
    // as a background job of a non-interactive shell inherits SIGINT ignored (measured: the
    // script then ran on after the SIGINT below until its guard's SIGTERM). A Ctrl-C in a
    // terminal reaches a script with the default action, which this restores.
    // SAFETY: signal() is async-signal-safe, as pre_exec requires.
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(&mut command, || {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        });
    }
    let mut script = fsi_tests::harness::ScriptGuard(command.spawn().expect("scripts/run starts"));
    let coupling = out.join("coupling.csv");
    let deadline = Instant::now() + Duration::from_secs(30);
    while csv_rows_so_far(&coupling) < 10 {
        assert!(Instant::now() < deadline, "the run did not get going");
        std::thread::sleep(Duration::from_millis(10));
    }
    let interrupted = Instant::now();
    std::process::Command::new("kill")
        .args(["-INT", &script.0.id().to_string()])
        .status()
        .expect("kill");
    let status = loop {
        if let Some(status) = script.0.try_wait().expect("wait") {
            break status;
        }
        assert!(
            interrupted.elapsed() < Duration::from_secs(10),
            "scripts/run still ran 10 s after SIGINT"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let took = interrupted.elapsed().as_secs_f64();
    println!("scripts/run exited {took:.2} s after SIGINT");
    assert_eq!(status.code(), Some(130), "exit status after SIGINT");
    assert!(took < 3.0, "scripts/run took {took:.2} s to stop");
    let left = std::process::Command::new("pgrep")
        .args(["-f", &format!("--run-id {run_id}")])
        .output()
        .expect("pgrep");
    assert!(
        left.stdout.is_empty(),
        "processes of the run still alive: {}",
        String::from_utf8_lossy(&left.stdout)
    );
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    assert!(
        summary.contains("\"status\": \"failed\"") && summary.contains("interrupted"),
        "{summary}"
    );
    check_outputs(&out, "SIGINT to scripts/run");
    assert_no_stale_resources(&run_id, &before);
}

/// An output directory that cannot be written is an error before anything starts (through
/// `scripts/run`) or before the first step (each process started by hand). The test runs as
/// any user, so the directory is made unwritable by placing it under a regular file.
#[test]
fn an_unwritable_output_directory_is_an_error_before_the_first_step() {
    let _guard = serial();
    let before = shm_entries();
    let blocker = fsi_tests::harness::bin_dir()
        .join("test-runs")
        .join(format!("not-a-directory-{}", std::process::id()));
    std::fs::create_dir_all(blocker.parent().expect("parent")).expect("test-runs");
    std::fs::write(&blocker, "a file, not a directory\n").expect("blocker");
    let out = blocker.join("out");

    let started = Instant::now();
    let script = std::process::Command::new(repo_root().join("scripts/run"))
        .args([
            scene().display().to_string(),
            "--no-build".into(),
            "--out".into(),
            out.display().to_string(),
        ])
        .env("FSI_NO_REPORT", "1")
        .output()
        .expect("scripts/run runs");
    let stderr = String::from_utf8_lossy(&script.stderr);
    assert_eq!(script.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "cannot write the output directory {}",
            out.display()
        )),
        "{stderr}"
    );
    assert!(started.elapsed() < Duration::from_secs(5));

    // By hand: each process refuses before the first step; the run stops, nothing is left.
    let run_id = fsi_tests::harness::unique_run_id("soak-unwritable");
    let ok_out = fsi_tests::harness::output_dir(&run_id);
    let resolved = fsi_tests::harness::resolve_scene(&scene(), &sets(&[]), &ok_out);
    let args = fsi_tests::harness::process_args(&resolved, &run_id, &out);
    let mut processes = vec![
        fsi_tests::harness::spawn("coupler", &bin("coupler"), &args, &ok_out),
        fsi_tests::harness::spawn("fluid", &bin("fluid-solver"), &args, &ok_out),
        fsi_tests::harness::spawn("structure", &bin("structure-solver"), &args, &ok_out),
    ];
    let outcomes = wait_all(&mut processes, Duration::from_secs(15));
    let all = logs(&outcomes);
    for o in &outcomes {
        assert!(
            o.status.is_some() && !o.success(),
            "{} must fail\n{all}",
            o.name
        );
        assert!(
            o.exited_after < 5.0,
            "{} took {:.1} s\n{all}",
            o.name,
            o.exited_after
        );
    }
    for name in ["coupler", "structure"] {
        let o = outcomes.iter().find(|o| o.name == name).expect("process");
        assert!(
            o.log.contains(&out.display().to_string()),
            "{name} must name the directory it cannot write\n{all}"
        );
    }
    assert!(!out.exists());
    assert_no_stale_resources(&run_id, &before);
    let _ = std::fs::remove_file(&blocker);
}
