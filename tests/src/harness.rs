//! Starting the real executables of a run, watching them, reading their outputs.

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// Directory holding the workspace's executables for the profile the tests were built with.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> → target/<profile>
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf()
}

/// Path of a workspace executable; panics with the build command if it is missing.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: build the executables first (`cargo build --release --workspace --bins`, as scripts/test does)",
        path.display()
    );
    path
}

/// Repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// A run id no other run of this machine uses.
pub fn unique_run_id(tag: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!(
        "{tag}-{}-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed),
        nanos % 1_000_000
    )
}

/// A fresh output directory under `target/test-runs/<run id>`.
pub fn output_dir(run_id: &str) -> PathBuf {
    let dir = bin_dir().join("test-runs").join(run_id);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create output directory");
    dir
}

/// One started process with its log file.
#[derive(Debug)]
pub struct Process {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
    pub started: Instant,
}

/// How a process ended.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub name: String,
    pub status: Option<ExitStatus>,
    /// Seconds from the start of the wait until the exit.
    pub exited_after: f64,
    /// Seconds from the spawn until the exit (what a process's own start-up timeout counts).
    pub lived: f64,
    pub log: String,
}

impl Outcome {
    pub fn success(&self) -> bool {
        self.status.map(|s| s.success()).unwrap_or(false)
    }
}

/// A test that panics must not leave its processes running: a process still alive when its
/// `Process` is dropped is killed.
impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A `scripts/run` started by a test: stopped with SIGTERM (which stops its participants)
/// if it still runs when the test ends, then killed.
#[derive(Debug)]
pub struct ScriptGuard(pub Child);

impl Drop for ScriptGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = Command::new("kill")
                .args(["-TERM", &self.0.id().to_string()])
                .status();
            let deadline = Instant::now() + Duration::from_secs(8);
            while Instant::now() < deadline && matches!(self.0.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// The three real processes (coupler, fluid-solver, structure-solver) of `scene` resolved
/// with `sets`, started under a fresh run id; returns (run id, output directory, processes).
pub fn start_real_run(tag: &str, scene: &Path, sets: &[String]) -> (String, PathBuf, Vec<Process>) {
    start_real_roles(tag, scene, sets, &["coupler", "fluid", "structure"])
}

/// Runs the three real processes on `scene` with `sets` and waits for them (watchdog
/// `timeout`).
pub fn real_run(tag: &str, scene: &Path, sets: &[String], timeout: Duration) -> Finished {
    let (run_id, out, processes) = start_real_run(tag, scene, sets);
    Finished::wait(run_id, out, processes, timeout)
}

/// `summary.json`'s `stability` report of a finished run (coupler/src/stability.rs).
pub fn stability(out: &Path) -> serde_json::Value {
    let path = out.join("summary.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let summary: serde_json::Value = serde_json::from_str(&text).expect("summary.json is JSON");
    summary["stability"].clone()
}

/// As [`start_real_run`], but only the processes of `roles` (in that order).
pub fn start_real_roles(
    tag: &str,
    scene: &Path,
    sets: &[String],
    roles: &[&str],
) -> (String, PathBuf, Vec<Process>) {
    let run_id = unique_run_id(tag);
    let out = output_dir(&run_id);
    let resolved = resolve_scene(scene, sets, &out);
    let args = process_args(&resolved, &run_id, &out);
    let processes = roles
        .iter()
        .map(|role| {
            let program = match *role {
                "coupler" => bin("coupler"),
                "fluid" => bin("fluid-solver"),
                _ => bin("structure-solver"),
            };
            spawn(role, &program, &args, &out)
        })
        .collect();
    (run_id, out, processes)
}

/// The options every process of a run takes: `--scene SCENE --run-id ID --out OUT`.
pub fn process_args(scene: &Path, run_id: &str, out: &Path) -> Vec<String> {
    vec![
        "--scene".to_string(),
        scene.display().to_string(),
        "--run-id".into(),
        run_id.to_string(),
        "--out".into(),
        out.display().to_string(),
    ]
}

/// Sends `signal` (e.g. `-KILL`) to a process.
pub fn signal(process: &Process, signal: &str) {
    let status = Command::new("kill")
        .args([signal, &process.child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(
        status.success(),
        "kill {signal} {} ({})",
        process.child.id(),
        process.name
    );
}

/// Starts `program args…` with stdout and stderr in `<dir>/<name>.log`.
pub fn spawn(name: &str, program: &Path, args: &[String], dir: &Path) -> Process {
    let log = dir.join(format!("{name}.log"));
    let file = File::create(&log).expect("log file");
    let child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(file.try_clone().expect("log handle"))
        .stderr(file)
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()),
        )
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", program.display()));
    Process {
        name: name.to_string(),
        child,
        log,
        started: Instant::now(),
    }
}

/// Waits for every process; kills all that are still running after `timeout` (watchdog)
/// and reports them with `status: None`.
pub fn wait_all(processes: &mut [Process], timeout: Duration) -> Vec<Outcome> {
    let start = Instant::now();
    let mut outcomes: Vec<Option<Outcome>> = vec![None; processes.len()];
    loop {
        for (p, o) in processes.iter_mut().zip(outcomes.iter_mut()) {
            if o.is_none()
                && let Ok(Some(status)) = p.child.try_wait()
            {
                *o = Some(Outcome {
                    name: p.name.clone(),
                    status: Some(status),
                    exited_after: start.elapsed().as_secs_f64(),
                    lived: p.started.elapsed().as_secs_f64(),
                    log: String::new(),
                });
            }
        }
        if outcomes.iter().all(Option::is_some) {
            break;
        }
        if start.elapsed() > timeout {
            for (p, o) in processes.iter_mut().zip(outcomes.iter_mut()) {
                if o.is_none() {
                    let _ = p.child.kill();
                    let _ = p.child.wait();
                    *o = Some(Outcome {
                        name: p.name.clone(),
                        status: None,
                        exited_after: f64::INFINITY,
                        lived: f64::INFINITY,
                        log: String::new(),
                    });
                }
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    processes
        .iter()
        .zip(outcomes)
        .map(|(p, o)| {
            let mut o = o.expect("filled");
            o.log = std::fs::read_to_string(&p.log).unwrap_or_default();
            o
        })
        .collect()
}

/// Asserts that `o`, a survivor of the failure of participant `lost`, exited non-zero after
/// a time (from the start of the wait) in `seconds` and names `lost` in its log; `logs` (all
/// logs of the run) goes into the failure message.
pub fn assert_stopped_naming(o: &Outcome, lost: &str, seconds: std::ops::Range<f64>, logs: &str) {
    assert!(
        o.status.is_some(),
        "{} still ran at the watchdog\n{logs}",
        o.name
    );
    assert!(
        !o.success(),
        "{} exited 0 after losing {lost}\n{logs}",
        o.name
    );
    assert!(
        seconds.contains(&o.exited_after),
        "{} exited after {:.2} s, expected within {seconds:?} s\n{logs}",
        o.name,
        o.exited_after
    );
    assert!(
        o.log.contains(&format!("`{lost}`")),
        "{} does not name {lost}\n{logs}",
        o.name
    );
}

/// The number after `"key":` in a flat JSON file.
pub fn json_number(path: &Path, key: &str) -> f64 {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let pattern = format!("\"{key}\":");
    let start = text
        .find(&pattern)
        .unwrap_or_else(|| panic!("no {key} in {}", path.display()))
        + pattern.len();
    let value: String = text[start..]
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit() || "+-.eE".contains(*c))
        .collect();
    value
        .parse()
        .unwrap_or_else(|_| panic!("{key} = `{value}` in {} is not a number", path.display()))
}

/// Waits until the run's nodes are gone (cleanup after a kill is done by the survivors) and
/// no shared-memory file has appeared in `/dev/shm` since `before`; panics after 3 s.
///
/// Files under iceoryx2's directory `/tmp/iceoryx2` are counted, not failed on: a process
/// killed while iceoryx2 0.10 was creating its node or a service (or while it cleaned up
/// after a dead one) can leave small marker or static-config files that iceoryx2 neither
/// attributes to a node nor removes, and their names do not carry the run id. Returns how
/// many appeared.
pub fn assert_no_stale_resources(run_id: &str, before: &[String]) -> usize {
    assert_no_stale_resources_but_port_lifecycle(run_id, before, false)
}

/// As [`assert_no_stale_resources`]; with `in_port_lifecycle` (the run was killed during
/// its start-up, or at its end while the processes drop their ports) an event service's
/// management segment in `/dev/shm` (`….event_mgmt`) is counted with the marker files
/// instead of failing: iceoryx2 0.10 writes it before the service's static configuration,
/// so a kill between the two leaves a segment that no node owns and whose name does not
/// carry the service (seen once in about 150 start-up kills, twice in finishing kills).
pub fn assert_no_stale_resources_but_port_lifecycle(
    run_id: &str,
    before: &[String],
    in_port_lifecycle: bool,
) -> usize {
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        let nodes = nodes_of_run(run_id);
        let new: Vec<_> = shm_entries()
            .into_iter()
            .filter(|e| !before.contains(e))
            .collect();
        let (markers, shared): (Vec<_>, Vec<_>) = new.into_iter().partition(|e| {
            e.starts_with("/tmp/iceoryx2/") || (in_port_lifecycle && e.ends_with(".event_mgmt"))
        });
        if nodes.is_empty() && shared.is_empty() {
            return markers.len();
        }
        if Instant::now() > deadline {
            panic!("stale iceoryx2 resources of run {run_id}: nodes {nodes:?}, files {shared:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Serialises the tests of one test binary that compare the shared-memory directories
/// before and after a run (cargo runs test binaries one after another).
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A CSV file as rows of column → value (read with the `csv` crate).
pub fn read_csv(path: &Path) -> Vec<HashMap<String, String>> {
    let mut reader = csv::Reader::from_path(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let header: Vec<String> = reader
        .headers()
        .unwrap_or_else(|e| panic!("{}: no header: {e}", path.display()))
        .iter()
        .map(str::to_string)
        .collect();
    reader
        .records()
        .map(|record| {
            let record = record.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            header
                .iter()
                .cloned()
                .zip(record.iter().map(str::to_string))
                .collect()
        })
        .collect()
}

/// A numeric column of CSV rows.
pub fn column(rows: &[HashMap<String, String>], name: &str) -> Vec<f64> {
    rows.iter()
        .map(|r| {
            let v = r.get(name).unwrap_or_else(|| panic!("no column {name}"));
            v.parse()
                .unwrap_or_else(|_| panic!("column {name}: `{v}` is not a number"))
        })
        .collect()
}

/// Names of iceoryx2 nodes (alive or dead) whose name contains `run_id`.
pub fn nodes_of_run(run_id: &str) -> Vec<String> {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    set_log_level(LogLevel::Error);
    let mut found = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        let name = match &state {
            NodeState::Alive(v) => v.details().as_ref().map(|d| d.name().as_str().to_string()),
            NodeState::Dead(v) => v.details().as_ref().map(|d| d.name().as_str().to_string()),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => None,
        };
        if let Some(name) = name
            && name.contains(run_id)
        {
            found.push(name);
        }
        CallbackProgression::Continue
    });
    found
}

/// Entries of `/dev/shm` and of iceoryx2's directory whose names contain any of `needles`.
pub fn shm_entries() -> Vec<String> {
    let mut entries = Vec::new();
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/services",
        "/tmp/iceoryx2/nodes",
    ] {
        if let Ok(read) = std::fs::read_dir(dir) {
            for e in read.flatten() {
                entries.push(format!("{dir}/{}", e.file_name().to_string_lossy()));
            }
        }
    }
    entries.sort();
    entries
}

/// A run of the real coupler with the two model participants (`tests/scenes/added-mass.toml`).
#[derive(Debug, Default, Clone)]
pub struct ModelRun {
    /// `--set` overrides for the coupler's scene.
    pub scene: Vec<String>,
    /// Extra arguments of `model-fluid`.
    pub fluid: Vec<String>,
    /// Extra arguments of `model-structure`.
    pub structure: Vec<String>,
}

/// The three outcomes (coupler, fluid, structure) and the output directory of a run.
#[derive(Debug)]
pub struct Finished {
    pub run_id: String,
    pub out: PathBuf,
    pub coupler: Outcome,
    pub fluid: Outcome,
    pub structure: Outcome,
}

impl Finished {
    /// Waits for the coupler, fluid and structure `processes` (in that order) of a run.
    pub fn wait(
        run_id: String,
        out: PathBuf,
        mut processes: Vec<Process>,
        timeout: Duration,
    ) -> Finished {
        let mut outcomes = wait_all(&mut processes, timeout).into_iter();
        Finished {
            run_id,
            out,
            coupler: outcomes.next().expect("coupler"),
            fluid: outcomes.next().expect("fluid"),
            structure: outcomes.next().expect("structure"),
        }
    }

    pub fn all_succeeded(&self) -> bool {
        self.coupler.success() && self.fluid.success() && self.structure.success()
    }

    /// Rows of `coupling.csv`.
    pub fn steps(&self) -> Vec<HashMap<String, String>> {
        read_csv(&self.out.join("coupling.csv"))
    }

    /// Rows of `iterations.csv`.
    pub fn iterations(&self) -> Vec<HashMap<String, String>> {
        read_csv(&self.out.join("iterations.csv"))
    }

    /// All three logs, for failure messages.
    pub fn logs(&self) -> String {
        format!(
            "--- coupler ({:?})\n{}\n--- fluid ({:?})\n{}\n--- structure ({:?})\n{}",
            self.coupler.status,
            self.coupler.log,
            self.fluid.status,
            self.fluid.log,
            self.structure.status,
            self.structure.log
        )
    }
}

impl ModelRun {
    pub fn new(scene: &[&str]) -> Self {
        Self {
            scene: scene.iter().map(|s| s.to_string()).collect(),
            ..Self::default()
        }
    }

    pub fn fluid(mut self, args: &[&str]) -> Self {
        self.fluid.extend(args.iter().map(|s| s.to_string()));
        self
    }

    pub fn structure(mut self, args: &[&str]) -> Self {
        self.structure.extend(args.iter().map(|s| s.to_string()));
        self
    }

    /// Starts the three processes with a fresh run id.
    pub fn start(&self, tag: &str) -> (String, PathBuf, Vec<Process>) {
        self.start_as(unique_run_id(tag), "")
    }

    /// Starts the three processes with run id `run_id`, outputs in
    /// `target/test-runs/<run id><suffix>`.
    pub fn start_as(&self, run_id: String, suffix: &str) -> (String, PathBuf, Vec<Process>) {
        let out = output_dir(&format!("{run_id}{suffix}"));
        let scene = repo_root().join("tests/scenes/added-mass.toml");
        let mut coupler_args = process_args(&scene, &run_id, &out);
        for s in &self.scene {
            coupler_args.push("--set".into());
            coupler_args.push(s.clone());
        }
        let with_id = |extra: &[String]| {
            let mut a = vec!["--run-id".to_string(), run_id.clone()];
            a.extend(extra.iter().cloned());
            a
        };
        let processes = vec![
            spawn("coupler", &bin("coupler"), &coupler_args, &out),
            spawn("fluid", &bin("model-fluid"), &with_id(&self.fluid), &out),
            spawn(
                "structure",
                &bin("model-structure"),
                &with_id(&self.structure),
                &out,
            ),
        ];
        (run_id, out, processes)
    }

    /// Starts the run and waits for it (watchdog: 60 s).
    pub fn run(&self, tag: &str) -> Finished {
        let (run_id, out, processes) = self.start(tag);
        Finished::wait(run_id, out, processes, Duration::from_secs(60))
    }
}

/// The project venv's interpreter (with numpy, iceoryx2 and the `fsi_participant` library),
/// made by `scripts/python-env` if needed; panics with the reason if it cannot be made.
pub fn python() -> PathBuf {
    let script = repo_root().join("scripts/python-env");
    let output = Command::new(&script)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", script.display()));
    assert!(
        output.status.success(),
        "{} could not create the Python environment (it needs python3 ≥ 3.11 with venv and \
         access to PyPI):\n{}",
        script.display(),
        String::from_utf8_lossy(&output.stderr)
    );
    let path = PathBuf::from(String::from_utf8_lossy(&output.stdout).trim());
    assert!(
        path.exists(),
        "{} printed `{}`, which does not exist",
        script.display(),
        path.display()
    );
    path
}

/// Resolves `scene` with `--set` overrides into `<out>/scene.toml`, as scripts/run does, and
/// returns its path.
pub fn resolve_scene(scene: &Path, sets: &[String], out: &Path) -> PathBuf {
    let resolved = out.join("scene.toml");
    let mut check = Command::new(bin("fsi-scene"));
    check.arg("check").arg(scene).arg("--write").arg(&resolved);
    for s in sets {
        check.arg("--set").arg(s);
    }
    let checked = check.output().expect("fsi-scene runs");
    assert!(
        checked.status.success(),
        "fsi-scene check {}: {}",
        scene.display(),
        String::from_utf8_lossy(&checked.stderr)
    );
    resolved
}

/// Waits until `ready()` holds, polling every 2 ms; gives up when a process of `processes`
/// has exited (then returns `ready()`) or after `limit` (false).
pub fn wait_until(processes: &mut [Process], limit: Duration, ready: impl Fn() -> bool) -> bool {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if ready() {
            return true;
        }
        if processes
            .iter_mut()
            .any(|p| matches!(p.child.try_wait(), Ok(Some(_))))
        {
            return ready();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    false
}

/// Waits until the run in `out` has logged `rows` steps in `coupling.csv` (see
/// [`wait_until`]).
pub fn wait_for_steps(processes: &mut [Process], out: &Path, rows: usize, limit: Duration) -> bool {
    let coupling = out.join("coupling.csv");
    wait_until(processes, limit, || csv_rows_so_far(&coupling) >= rows)
}

/// Data rows written so far to a CSV file that a running process appends to (0 if it does not
/// exist yet).
pub fn csv_rows_so_far(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}
