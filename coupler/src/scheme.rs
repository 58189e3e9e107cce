//! The coupling loop: per time step, block Gauss–Seidel iterations over the fictitious-particle
//! velocities (paper Algorithm 1, with the residual of physics notes §2), or one staggered pass
//! (CSS).

use crate::accelerator::{self, Accelerator};
use crate::convergence::{self, Measure, norm, rms};
use crate::output::{IterationRow, Logs, StepRow, Summary};
use crate::stability::{self, Report};
use protocol::scene::Scene;
use protocol::scene::coupling::{Coupling, OnMaxIterations, Scheme};
use protocol::{CouplerLink, DriverError, Status, StepInfo};
use std::fmt;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Why a coupled run stopped early.
#[derive(Debug)]
pub enum RunError {
    /// The step did not converge within `max_iterations` and the scene says `fail`.
    NotConverged {
        step: u64,
        iterations: u32,
        residual: f64,
        relative: f64,
    },
    /// The interface velocity left the scene's `velocity_limit`.
    Diverged {
        step: u64,
        time: f64,
        iteration: u32,
        rms: f64,
        limit: f64,
    },
    /// The exchange failed (a participant died, refused, or reported an error).
    Exchange(DriverError),
    /// Output could not be written.
    Output(std::io::Error),
    /// A checkpoint could not be written or read.
    Checkpoint(String),
}

impl fmt::Display for RunError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RunError::NotConverged {
                step,
                iterations,
                residual,
                relative,
            } => write!(
                f,
                "step {step} did not converge in {iterations} iterations: residual {residual:.3e} m/s ({relative:.3e} of the first)"
            ),
            RunError::Diverged {
                step,
                time,
                iteration,
                rms,
                limit,
            } => write!(
                f,
                "diverged at step {step} (t = {time:.6} s), iteration {iteration}: RMS interface velocity {rms:.3e} m/s exceeds coupling.velocity_limit = {limit} m/s"
            ),
            RunError::Exchange(e) => write!(f, "{e}"),
            RunError::Output(e) => write!(f, "output: {e}"),
            RunError::Checkpoint(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for RunError {}

impl From<DriverError> for RunError {
    fn from(e: DriverError) -> Self {
        RunError::Exchange(e)
    }
}

impl From<std::io::Error> for RunError {
    fn from(e: std::io::Error) -> Self {
        RunError::Output(e)
    }
}

/// State of the coupling loop between steps.
struct Loop {
    coupling: Coupling,
    accelerator: Box<dyn Accelerator>,
    measure: Box<dyn Measure>,
    implicit: bool,
    dt: f64,
    /// The structure's velocities ũ of the last accepted step: the predictor of the next step.
    predictor: Vec<f64>,
    /// Current iterate u^l, next iterate, residual, unrelaxed structural velocity ũ.
    u: Vec<f64>,
    next: Vec<f64>,
    residual: Vec<f64>,
    tilde: Vec<f64>,
    /// Coupler-side wall time of all exchanges (s), and of the Iterate exchanges alone.
    exchange_wall: f64,
    iterate_wall: f64,
    /// Solver compute time inside the Iterate exchanges (s).
    iterate_compute: f64,
    /// Of `iterate_wall` less compute: the fluid leg (u out, forces read) and the structure
    /// leg (forces read, ũ read), each less its solver's compute (s).
    fluid_leg_ipc: f64,
    structure_leg_ipc: f64,
    coupler_seconds: f64,
    /// Iterations computed by this process (a restarted run's totals include earlier ones).
    iterations_here: u64,
    /// Solver seconds of the steps before a restart (in the summary totals, not in the
    /// exchange times of this process).
    restored_compute: f64,
    /// Iterate exchanges already sent in the current step before its own iterations (the
    /// stability probe's, at step 1): the step's iterations are numbered after them.
    iteration_offset: u32,
}

impl Loop {
    /// Advances one step: iterations until the convergence test (or one pass for CSS), then
    /// accept. Returns the step's row of `coupling.csv`.
    fn advance(
        &mut self,
        link: &mut CouplerLink,
        logs: &mut Logs,
        step: u64,
    ) -> Result<StepRow, RunError> {
        let time = step as f64 * self.dt;
        let started = Instant::now();
        let mut row = StepRow {
            step,
            time,
            omega_last: f64::NAN,
            ..StepRow::default()
        };
        self.u.copy_from_slice(&self.predictor);
        self.accelerator.start_step();
        self.measure.start_step();
        let max = if self.implicit {
            self.coupling.max_iterations
        } else {
            1
        };
        loop {
            let info = StepInfo {
                step,
                iteration: self.iteration_offset + row.iterations,
                time,
                dt: self.dt,
            };
            let (reply, times) = link.iterate(&info, &self.u)?;
            self.tilde.copy_from_slice(reply.payload());
            drop(reply);
            row.iterations += 1;
            self.iterations_here += 1;
            row.fluid_seconds += times.fluid;
            row.structure_seconds += times.structure;
            self.exchange_wall += times.wall;
            self.iterate_wall += times.wall;
            self.iterate_compute += times.fluid + times.structure;
            self.fluid_leg_ipc += times.fluid_leg - times.fluid;
            self.structure_leg_ipc += times.wall - times.fluid_leg - times.structure;

            let coupler_start = Instant::now();
            if let Some(limit) = self.coupling.velocity_limit {
                let speed = rms(&self.tilde);
                if speed > limit {
                    return Err(RunError::Diverged {
                        step,
                        time,
                        iteration: row.iterations,
                        rms: speed,
                        limit,
                    });
                }
            }
            for ((r, t), u) in self.residual.iter_mut().zip(&self.tilde).zip(&self.u) {
                *r = t - u;
            }
            row.residual_last = norm(&self.residual);
            if row.iterations == 1 {
                row.residual_first = row.residual_last;
            }
            let relative = if row.residual_first > 0.0 {
                row.residual_last / row.residual_first
            } else {
                0.0
            };
            row.converged = self.implicit && self.measure.met(&self.residual);
            let finished = row.converged && row.iterations >= self.coupling.min_iterations;
            let done = !self.implicit || finished || row.iterations == max;
            let omega = if done {
                None
            } else {
                let w = self
                    .accelerator
                    .update(&self.u, &self.residual, &mut self.next);
                std::mem::swap(&mut self.u, &mut self.next);
                row.omega_last = w;
                Some(w)
            };
            logs.iteration(&IterationRow {
                step,
                iteration: row.iterations,
                residual: row.residual_last,
                residual_relative: relative,
                // rms(r) = ‖r‖ / √len from the norm just taken.
                residual_rms: if self.residual.is_empty() {
                    0.0
                } else {
                    row.residual_last / (self.residual.len() as f64).sqrt()
                },
                omega,
            })?;
            self.coupler_seconds += coupler_start.elapsed().as_secs_f64();
            if !done {
                continue;
            }
            if self.implicit && !finished {
                row.converged = false;
                if self.coupling.on_max_iterations == OnMaxIterations::Fail {
                    row.wall_seconds = started.elapsed().as_secs_f64();
                    logs.step(&row)?;
                    return Err(RunError::NotConverged {
                        step,
                        iterations: row.iterations,
                        residual: row.residual_last,
                        relative,
                    });
                }
                tracing::warn!(
                    step,
                    iterations = row.iterations,
                    residual = row.residual_last,
                    relative,
                    "step accepted without convergence (coupling.on_max_iterations = \"continue\")"
                );
            }
            break;
        }
        // The fluid keeps the velocities it imposed in the last iteration (its state is F(u));
        // the structure's ũ predicts the next step. At convergence the two agree to within
        // the tolerance; in CSS the fluid lags one step behind, which is what makes CSS
        // unstable under strong added mass.
        self.predictor.copy_from_slice(&self.tilde);
        let info = StepInfo {
            step,
            iteration: self.iteration_offset + row.iterations,
            time,
            dt: self.dt,
        };
        self.iteration_offset = 0;
        let times = link.accept(&info, &self.u)?;
        row.fluid_seconds += times.fluid;
        row.structure_seconds += times.structure;
        self.exchange_wall += times.wall;
        row.wall_seconds = started.elapsed().as_secs_f64();
        Ok(row)
    }
}

/// Checkpoints of a run: where they go, how often, and the one a restart resumes from.
#[derive(Debug, Clone, Default)]
pub struct Checkpointing {
    pub out: PathBuf,
    /// `output.checkpoint_every` (0: none).
    pub every: u64,
    /// `--restart DIR`.
    pub restart: Option<PathBuf>,
}

/// What the coupler carries from one step to the next: the predictor, the accelerator's
/// state, and the totals of the summary.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct CouplerState {
    accelerator: String,
    accelerator_state: Vec<u8>,
    predictor: Vec<f64>,
    converged_steps: u64,
    iterations_total: u64,
    iterations_max: u32,
    fluid_seconds: f64,
    structure_seconds: f64,
    stability: Option<Report>,
}

const ROLE: &str = "coupler";

impl Loop {
    fn save(&self, summary: &Summary) -> CouplerState {
        CouplerState {
            accelerator: self.accelerator.name().to_string(),
            accelerator_state: self.accelerator.save_state(),
            predictor: self.predictor.clone(),
            converged_steps: summary.converged_steps,
            iterations_total: summary.iterations_total,
            iterations_max: summary.iterations_max,
            fluid_seconds: summary.seconds.fluid,
            structure_seconds: summary.seconds.structure,
            stability: summary.stability.clone(),
        }
    }

    /// Restores the state of a checkpoint; returns its step.
    fn restore(&mut self, dir: &std::path::Path, summary: &mut Summary) -> Result<u64, RunError> {
        let (step, time, saved): (u64, f64, CouplerState) =
            protocol::checkpoint::read(dir, ROLE)
                .map_err(|e| RunError::Checkpoint(e.to_string()))?;
        let refuse = |what: String| {
            RunError::Checkpoint(format!(
                "checkpoint {}: {what}; restart with the scene of the run that wrote it",
                dir.display()
            ))
        };
        if saved.accelerator != self.accelerator.name() {
            return Err(refuse(format!(
                "written with accelerator `{}`, the scene asks for `{}`",
                saved.accelerator,
                self.accelerator.name()
            )));
        }
        if saved.predictor.len() != self.predictor.len() {
            return Err(refuse(format!(
                "holds {} interface values, the handshake {}",
                saved.predictor.len(),
                self.predictor.len()
            )));
        }
        self.accelerator
            .restore_state(&saved.accelerator_state)
            .map_err(refuse)?;
        self.predictor = saved.predictor;
        summary.steps = step;
        summary.simulated_seconds = time;
        summary.converged_steps = saved.converged_steps;
        summary.iterations_total = saved.iterations_total;
        summary.iterations_max = saved.iterations_max;
        summary.seconds.fluid = saved.fluid_seconds;
        summary.seconds.structure = saved.structure_seconds;
        summary.restarted_after_step = Some(step);
        summary.stability = saved.stability;
        self.restored_compute = saved.fluid_seconds + saved.structure_seconds;
        Ok(step)
    }
}

/// Runs all steps of `scene` over `link` (after the handshake), logging into `logs` and
/// accumulating into `summary`; writes and resumes checkpoints as `checkpoints` says.
pub fn run(
    scene: &Scene,
    link: &mut CouplerLink,
    logs: &mut Logs,
    summary: &mut Summary,
    checkpoints: &Checkpointing,
) -> Result<(), RunError> {
    let coupling = scene.coupling().cloned().unwrap_or_default();
    let accelerator = accelerator::build(&coupling.accelerator);
    let measure = convergence::build(&coupling.convergence);
    let implicit = coupling.scheme == Scheme::Implicit;
    summary.scheme = if implicit {
        "implicit"
    } else {
        "explicit (CSS)"
    }
    .into();
    summary.accelerator = if implicit {
        accelerator.name().into()
    } else {
        "-".into()
    };
    summary.convergence = if implicit {
        measure.describe()
    } else {
        "-".into()
    };
    let len = link
        .geometry()
        .map(|g| g.count() * g.dimension)
        .unwrap_or(0);
    let mut state = Loop {
        coupling,
        accelerator,
        measure,
        implicit,
        dt: scene.time.step,
        predictor: vec![0.0; len],
        u: vec![0.0; len],
        next: vec![0.0; len],
        residual: vec![0.0; len],
        tilde: vec![0.0; len],
        exchange_wall: 0.0,
        iterate_wall: 0.0,
        iterate_compute: 0.0,
        fluid_leg_ipc: 0.0,
        structure_leg_ipc: 0.0,
        coupler_seconds: 0.0,
        iterations_here: 0,
        restored_compute: 0.0,
        iteration_offset: 0,
    };

    let steps = scene.time.steps();
    let progress = Duration::from_secs_f64(scene.output.progress_seconds);
    let started = Instant::now();
    let mut last_progress = Instant::now();
    let result = (|| {
        let first = match &checkpoints.restart {
            Some(dir) => {
                let step = state.restore(dir, summary)?;
                tracing::info!(
                    "resuming after step {step} from the checkpoint {}",
                    dir.display()
                );
                step + 1
            }
            None => {
                let measured = if state.coupling.stability_probe > 0 && len > 0 {
                    let m = stability::probe(
                        link,
                        state.dt,
                        &state.predictor,
                        state.coupling.stability_probe,
                    )?;
                    state.iteration_offset = m.iterations;
                    state.exchange_wall += m.seconds;
                    summary.seconds.fluid += m.fluid_seconds;
                    summary.seconds.structure += m.structure_seconds;
                    Some(m)
                } else {
                    None
                };
                let report = Report::new(scene, measured);
                for line in report.to_string().lines() {
                    tracing::info!("{line}");
                }
                for warning in report.warnings(scene) {
                    tracing::warn!("{warning}");
                }
                summary.stability = Some(report);
                1
            }
        };
        for step in first..=steps {
            let row = state.advance(link, logs, step)?;
            let logged = Instant::now();
            logs.step(&row)?;
            summary.steps = step;
            summary.converged_steps += u64::from(row.converged);
            summary.iterations_total += u64::from(row.iterations);
            summary.iterations_max = summary.iterations_max.max(row.iterations);
            summary.seconds.fluid += row.fluid_seconds;
            summary.seconds.structure += row.structure_seconds;
            summary.simulated_seconds = row.time;
            if protocol::checkpoint::due(checkpoints.every, step) {
                // The participants wrote theirs before they answered the AcceptStep: this
                // file completes the checkpoint.
                let dir = protocol::checkpoint::directory(&checkpoints.out, step);
                protocol::checkpoint::write(&dir, ROLE, step, row.time, &state.save(summary))
                    .map_err(|e| RunError::Checkpoint(e.to_string()))?;
                protocol::checkpoint::prune(
                    &checkpoints.out,
                    step.saturating_sub(checkpoints.every),
                );
            }
            if last_progress.elapsed() >= progress {
                last_progress = Instant::now();
                let elapsed = started.elapsed().as_secs_f64();
                let left = elapsed / (step + 1 - first) as f64 * (steps - step) as f64;
                tracing::info!(
                    "step {step}/{steps}, t = {:.4} s, {:.2} iterations/step, {elapsed:.0} s elapsed, about {left:.0} s left",
                    row.time,
                    summary.iterations_total as f64 / step as f64
                );
            }
            state.coupler_seconds += logged.elapsed().as_secs_f64();
        }
        let info = StepInfo {
            step: steps,
            iteration: 0,
            time: steps as f64 * scene.time.step,
            dt: scene.time.step,
        };
        link.finish(&info)?;
        Ok(())
    })();
    summary.omega_clamped = state.accelerator.clamped();
    summary.accelerator_restarts = state.accelerator.restarts();
    summary.seconds.coupler = state.coupler_seconds;
    summary.seconds.ipc_wait = (state.exchange_wall + state.restored_compute
        - summary.seconds.fluid
        - summary.seconds.structure)
        .max(0.0);
    if state.iterations_here > 0 {
        let n = state.iterations_here as f64;
        summary.microseconds_per_iteration = 1e6 * state.iterate_wall / n;
        summary.ipc_microseconds_per_iteration =
            1e6 * (state.iterate_wall - state.iterate_compute).max(0.0) / n;
        summary.ipc_fluid_leg_microseconds_per_iteration = 1e6 * state.fluid_leg_ipc / n;
        summary.ipc_structure_leg_microseconds_per_iteration = 1e6 * state.structure_leg_ipc / n;
    }
    result
}

/// Status code sent to the participants for a run error.
pub fn status_of(error: &RunError) -> Status {
    match error {
        RunError::NotConverged { .. } => Status::NotConverged,
        RunError::Diverged { .. } => Status::Diverged,
        RunError::Exchange(e) => e.status(),
        RunError::Output(_) | RunError::Checkpoint(_) => Status::SolverError,
    }
}
