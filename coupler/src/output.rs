//! Coupler output files: `coupling.csv` (one row per step), `iterations.csv` (one row per
//! coupling iteration) and `summary.json`. Rows are flushed every step, so a run that stops
//! early keeps everything it computed.

use serde::Serialize;
use std::fs::File;
use std::path::{Path, PathBuf};

/// Columns of `coupling.csv`.
pub const STEP_COLUMNS: &str = "step,time,iterations,converged,residual_first,residual_last,omega_last,fluid_seconds,structure_seconds,wall_seconds";
/// Columns of `iterations.csv`.
pub const ITERATION_COLUMNS: &str = "step,iteration,residual,residual_relative,residual_rms,omega";

/// One row of `coupling.csv`. Residuals are Euclidean norms of r = ũ − u (m/s).
#[derive(Debug, Clone, Copy, Default)]
pub struct StepRow {
    pub step: u64,
    pub time: f64,
    pub iterations: u32,
    pub converged: bool,
    pub residual_first: f64,
    pub residual_last: f64,
    pub omega_last: f64,
    pub fluid_seconds: f64,
    pub structure_seconds: f64,
    pub wall_seconds: f64,
}

/// One row of `iterations.csv`. `omega` is the factor applied after this iteration (empty
/// when the step was accepted after it).
#[derive(Debug, Clone, Copy)]
pub struct IterationRow {
    pub step: u64,
    pub iteration: u32,
    pub residual: f64,
    pub residual_relative: f64,
    pub residual_rms: f64,
    pub omega: Option<f64>,
}

/// The two CSV logs.
#[derive(Debug)]
pub struct Logs {
    steps: csv::Writer<File>,
    iterations: csv::Writer<File>,
}

fn create(path: &Path, append: bool) -> std::io::Result<csv::Writer<File>> {
    let file = if append {
        std::fs::OpenOptions::new().append(true).open(path)
    } else {
        File::create(path)
    };
    file.map(csv::Writer::from_writer).map_err(|e| {
        std::io::Error::new(e.kind(), format!("cannot create {}: {e}", path.display()))
    })
}

/// A row of formatted values.
fn write<I: IntoIterator<Item = String>>(
    writer: &mut csv::Writer<File>,
    row: I,
) -> std::io::Result<()> {
    writer.write_record(row).map_err(std::io::Error::from)
}

impl Logs {
    pub fn create(directory: &Path) -> std::io::Result<Logs> {
        Self::open(directory, None)
    }

    /// New files, or with `restart = Some(n)` the files of the run being resumed, cut back to
    /// the rows of steps 1..=n and then appended to.
    pub fn open(directory: &Path, restart: Option<u64>) -> std::io::Result<Logs> {
        std::fs::create_dir_all(directory).map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("cannot create {}: {e}", directory.display()),
            )
        })?;
        let (steps_path, iterations_path) = (
            directory.join("coupling.csv"),
            directory.join("iterations.csv"),
        );
        if let Some(n) = restart {
            let up_to_n = |fields: &[&str]| fields[0].parse::<u64>().is_ok_and(|s| s <= n);
            for path in [&steps_path, &iterations_path] {
                protocol::checkpoint::truncate_csv(path, up_to_n).map_err(std::io::Error::other)?;
            }
        }
        let append = restart.is_some();
        let mut steps = create(&steps_path, append)?;
        let mut iterations = create(&iterations_path, append)?;
        if !append {
            write(&mut steps, STEP_COLUMNS.split(',').map(String::from))?;
            write(
                &mut iterations,
                ITERATION_COLUMNS.split(',').map(String::from),
            )?;
        }
        Ok(Logs { steps, iterations })
    }

    pub fn iteration(&mut self, r: &IterationRow) -> std::io::Result<()> {
        let omega = r.omega.map(|w| format!("{w:.9e}")).unwrap_or_default();
        write(
            &mut self.iterations,
            [
                r.step.to_string(),
                r.iteration.to_string(),
                format!("{:.9e}", r.residual),
                format!("{:.9e}", r.residual_relative),
                format!("{:.9e}", r.residual_rms),
                omega,
            ],
        )
    }

    pub fn step(&mut self, r: &StepRow) -> std::io::Result<()> {
        write(
            &mut self.steps,
            [
                r.step.to_string(),
                format!("{:.9e}", r.time),
                r.iterations.to_string(),
                (r.converged as u8).to_string(),
                format!("{:.9e}", r.residual_first),
                format!("{:.9e}", r.residual_last),
                format!("{:.9e}", r.omega_last),
                format!("{:.6e}", r.fluid_seconds),
                format!("{:.6e}", r.structure_seconds),
                format!("{:.6e}", r.wall_seconds),
            ],
        )?;
        self.steps.flush()?;
        self.iterations.flush()
    }
}

/// Where the wall time went, in seconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Seconds {
    /// Computing in the fluid solver (as it reports).
    pub fluid: f64,
    /// Computing in the structure solver (as it reports).
    pub structure: f64,
    /// Residuals, accelerator, convergence test and logs in the coupler.
    pub coupler: f64,
    /// The rest of the exchanges: shared-memory transfer, wake-ups, waiting.
    pub ipc_wait: f64,
    /// Connecting and the handshake.
    pub startup: f64,
}

/// `summary.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    pub scene: String,
    /// Always `coupled` (single-solver runs write `fluid-only` or `structure-only`).
    pub kind: String,
    /// `completed` or `failed`.
    pub status: String,
    /// The error of a failed run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    pub scheme: String,
    pub accelerator: String,
    pub convergence: String,
    pub dimension: usize,
    pub fictitious_particles: usize,
    pub dt: f64,
    pub steps: u64,
    pub converged_steps: u64,
    pub iterations_total: u64,
    pub iterations_mean: f64,
    pub iterations_max: u32,
    pub omega_clamped: u64,
    /// Times IQN-ILS threw its model away within a step (a residual 10× the step's best).
    pub accelerator_restarts: u64,
    pub simulated_seconds: f64,
    pub wall_seconds: f64,
    /// Mean coupler-side wall time of one Iterate exchange (µs): u out, ũ back, both solvers
    /// included.
    pub microseconds_per_iteration: f64,
    /// The same less the compute time the two solvers report: transfer, wake-ups, waiting.
    pub ipc_microseconds_per_iteration: f64,
    /// Its fluid leg: from sending u until the fluid's forces are read, less the fluid's
    /// compute (two hops: coupler → fluid, fluid → coupler).
    #[serde(default)]
    pub ipc_fluid_leg_microseconds_per_iteration: f64,
    /// Its structure leg: from reading the forces until ũ is read, less the structure's
    /// compute. The structure reads the forces when the coupler does, so this leg is the
    /// structure's wake-up and answer beyond the coupler's own wake-up; it can be slightly
    /// negative when the structure was woken first.
    #[serde(default)]
    pub ipc_structure_leg_microseconds_per_iteration: f64,
    pub seconds: Seconds,
    /// The checkpoint step this process resumed after (`--restart`): step and iteration
    /// counts and the solvers' seconds cover the whole run, the wall, IPC and per-iteration
    /// figures this process only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub restarted_after_step: Option<u64>,
    /// The stability report (coupler/src/stability.rs), made before step 1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stability: Option<crate::stability::Report>,
}

impl Summary {
    pub fn write(&self, directory: &Path) -> std::io::Result<PathBuf> {
        let path = directory.join("summary.json");
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(&path, text + "\n")?;
        Ok(path)
    }
}
