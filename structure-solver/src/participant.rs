//! The structure solver as a coupling participant ([`protocol::StructureHandler`]) and in
//! standalone mode, with its output files.
//!
//! One coupling iteration is a pure function of its input: it always starts from the
//! accepted state of the step start, maps the particle forces to nodal loads, takes one
//! time step into a trial state and returns the trial particle velocities. An accept makes
//! the trial state the accepted one and writes a row of `probes.csv`.

use crate::dynamics::{Parameters, State, StepReport, TimeStepper};
use crate::error::StructureError;
use crate::model::BeamModel;
use crate::particles::FictitiousParticles;
use protocol::scene::Scene;
use protocol::{Geometry, HandlerError, StepInfo, StructureHandler};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Wall-clock time spent per stage (s).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageSeconds {
    /// Particle forces → nodal loads.
    pub load_mapping: f64,
    /// Time step (Newton loop, factorisations, solves).
    pub solve: f64,
    /// Nodal values → particle velocities, positions, volumes.
    pub particle_mapping: f64,
    /// Output files.
    pub output: f64,
}

/// A static answer: nodal displacements and the probe values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StaticSolution {
    /// Global displacement vector (m, rad).
    pub displacement: Vec<f64>,
    /// Probe name and value, in scene order.
    pub probes: Vec<(String, f64)>,
}

/// Which loads a static answer is computed for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StaticLoad {
    /// The loads applied in every step (self weight, distributed, nodal).
    Applied,
    /// Applied loads plus the beams' `analytic_load` (the fluid's stand-in).
    Analytic,
}

#[derive(Debug)]
struct Output {
    directory: PathBuf,
    probes: csv::Writer<File>,
    /// `output.checkpoint_every` (0: none).
    checkpoint_every: u64,
}

/// What a checkpoint holds: the accepted state and the run's counters (the model, the
/// particles and the factorised matrices are rebuilt from the scene).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Saved {
    state: State,
    iterations: u64,
    newton_iterations: u64,
}

const ROLE: &str = "structure";

/// The structure participant for dimension `D`.
#[derive(Debug)]
pub struct StructureSolver<const D: usize> {
    /// The FE model.
    pub model: BeamModel<D>,
    /// The fictitious particles.
    pub particles: FictitiousParticles,
    stepper: TimeStepper,
    state: State,
    trial: State,
    /// Step index of the trial state, if one was computed since the last accept.
    trial_step: Option<u64>,
    nodal: Vec<f64>,
    output: Option<Output>,
    scene_name: String,
    iterations: u64,
    newton_iterations: u64,
    /// Time per stage.
    pub seconds: StageSeconds,
}

fn elapsed(start: Instant) -> f64 {
    Duration::as_secs_f64(&start.elapsed())
}

impl<const D: usize> StructureSolver<D> {
    /// Builds the solver of a scene with a `[structure]` section; the structure starts at
    /// rest, undeformed, with a⁰ from the applied loads.
    pub fn from_scene(scene: &Scene) -> Result<Self, StructureError> {
        let structure = scene.structure().map_err(|e| StructureError::Input {
            key: e.key,
            message: e.message,
        })?;
        let model = BeamModel::<D>::from_scene(structure, &scene.scene)?;
        let particles = FictitiousParticles::generate(
            &model,
            scene.scene.spacing,
            structure.paper_moment_projection,
        )?;
        let mut solver = Self::new(model, particles, Parameters::from_scene(structure))?;
        solver.scene_name = scene.scene.name.clone();
        Ok(solver)
    }

    /// A solver at rest for a model, its particles and integration parameters.
    pub fn new(
        model: BeamModel<D>,
        particles: FictitiousParticles,
        parameters: Parameters,
    ) -> Result<Self, StructureError> {
        let dofs = model.dofs();
        let mut stepper = TimeStepper::new(parameters, dofs);
        let state = stepper.initial_state(
            &model,
            vec![0.0; dofs],
            vec![0.0; dofs],
            &model.applied_load,
        )?;
        Ok(Self {
            trial: state.clone(),
            state,
            stepper,
            trial_step: None,
            nodal: vec![0.0; dofs],
            output: None,
            scene_name: String::new(),
            iterations: 0,
            newton_iterations: 0,
            seconds: StageSeconds::default(),
            model,
            particles,
        })
    }

    /// The accepted state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// Writes `probes.csv` (and at [`StructureSolver::finish_outputs`] the summary) into
    /// `directory`, created if needed.
    pub fn write_outputs_to(&mut self, directory: &Path) -> Result<(), StructureError> {
        self.open_outputs(directory, false)
    }

    /// Checkpoints every `every` steps into `directory/checkpoints/` (0: none).
    pub fn checkpoint_every(&mut self, every: u64) {
        if let Some(output) = &mut self.output {
            output.checkpoint_every = every;
        }
    }

    fn open_outputs(&mut self, directory: &Path, append: bool) -> Result<(), StructureError> {
        let io = |source| StructureError::Io {
            path: directory.to_path_buf(),
            source,
        };
        std::fs::create_dir_all(directory).map_err(io)?;
        let path = directory.join("probes.csv");
        let file = if append {
            std::fs::OpenOptions::new().append(true).open(&path)
        } else {
            File::create(&path)
        }
        .map_err(|source| StructureError::Io {
            path: path.clone(),
            source,
        })?;
        let mut probes = csv::Writer::from_writer(file);
        if !append {
            let header =
                std::iter::once("time").chain(self.model.probes.iter().map(|p| p.name.as_str()));
            probes
                .write_record(header)
                .map_err(|e| StructureError::Io {
                    path,
                    source: e.into(),
                })?;
        }
        self.output = Some(Output {
            directory: directory.to_path_buf(),
            probes,
            checkpoint_every: 0,
        });
        Ok(())
    }

    /// Resumes from the checkpoint directory `dir` (`…/checkpoints/step-<n>`): the accepted
    /// state of step n; `probes.csv` in `directory` is cut back to n rows and appended to.
    pub fn restart_from(&mut self, dir: &Path, directory: &Path) -> Result<(), StructureError> {
        let bad = |message: String| StructureError::Input {
            key: "--restart".into(),
            message,
        };
        let (step, _, saved): (u64, f64, Saved) =
            protocol::checkpoint::read(dir, ROLE).map_err(|e| bad(e.to_string()))?;
        if saved.state.displacement.len() != self.model.dofs() {
            return Err(bad(format!(
                "the checkpoint holds {} degrees of freedom, the scene's model {}",
                saved.state.displacement.len(),
                self.model.dofs()
            )));
        }
        protocol::checkpoint::truncate_rows(&directory.join("probes.csv"), step)
            .map_err(|e| bad(e.to_string()))?;
        self.open_outputs(directory, true)?;
        self.trial = saved.state.clone();
        self.state = saved.state;
        self.trial_step = None;
        self.iterations = saved.iterations;
        self.newton_iterations = saved.newton_iterations;
        Ok(())
    }

    /// Writes the checkpoint of the accepted step if it is due; the probe rows up to it are
    /// flushed first, so that a restart finds all of them on disk.
    fn checkpoint_if_due(&mut self) -> Result<(), StructureError> {
        let Some(output) = &mut self.output else {
            return Ok(());
        };
        let step = self.state.step;
        if !protocol::checkpoint::due(output.checkpoint_every, step) {
            return Ok(());
        }
        output.probes.flush().map_err(|source| StructureError::Io {
            path: output.directory.join("probes.csv"),
            source,
        })?;
        let dir = protocol::checkpoint::directory(&output.directory, step);
        let saved = Saved {
            state: self.state.clone(),
            iterations: self.iterations,
            newton_iterations: self.newton_iterations,
        };
        protocol::checkpoint::write(&dir, ROLE, step, self.state.time, &saved)
            .map_err(|e| StructureError::Backend(e.to_string()))?;
        Ok(())
    }

    /// The static answer under the applied or the analytic loads.
    pub fn static_solution(&mut self, load: StaticLoad) -> Result<StaticSolution, StructureError> {
        let mut vector = self.model.applied_load.clone();
        if load == StaticLoad::Analytic {
            for (v, a) in vector.iter_mut().zip(&self.model.analytic_load) {
                *v += a;
            }
        }
        let displacement = self.stepper.static_solution(&self.model, &vector)?;
        let probes = self.model.probe_values(&displacement);
        Ok(StaticSolution {
            displacement,
            probes,
        })
    }

    /// One structure solve from the accepted state: the step to `time` of size `dt` under
    /// the applied loads plus the particle forces `forces` (`count × D`, N; none in
    /// standalone mode). The result is the trial state.
    pub fn solve(
        &mut self,
        step: u64,
        time: f64,
        dt: f64,
        forces: Option<&[f64]>,
    ) -> Result<StepReport, StructureError> {
        if step != self.state.step + 1 {
            return Err(StructureError::Sequence(format!(
                "asked for step {step} but the accepted state is step {}",
                self.state.step
            )));
        }
        let start = Instant::now();
        self.nodal.copy_from_slice(&self.model.applied_load);
        if let Some(forces) = forces {
            expect_length("particle forces", forces.len(), self.particles.count() * D)?;
            // The fluid's forces act on the particles where the step started.
            self.particles.add_nodal_loads(
                &self.model,
                forces,
                &self.state.displacement,
                &mut self.nodal,
            );
            self.model.zero_constrained(&mut self.nodal);
        }
        let mapped = Instant::now();
        self.seconds.load_mapping += (mapped - start).as_secs_f64();
        self.trial_step = None;
        let report = self.stepper.step(
            &self.model,
            &self.state,
            &self.nodal,
            dt,
            time,
            &mut self.trial,
        )?;
        self.seconds.solve += elapsed(mapped);
        self.trial_step = Some(step);
        self.iterations += 1;
        self.newton_iterations += u64::from(report.iterations);
        Ok(report)
    }

    /// Accepts the trial state of `step` and writes its probe row.
    pub fn accept_step(&mut self, step: u64) -> Result<(), StructureError> {
        if self.trial_step != Some(step) {
            return Err(StructureError::Sequence(format!(
                "accept of step {step} without a structure solve of that step"
            )));
        }
        std::mem::swap(&mut self.state, &mut self.trial);
        self.trial_step = None;
        let start = Instant::now();
        if let Some(output) = &mut self.output {
            let row = std::iter::once(self.state.time)
                .chain(
                    self.model
                        .probes
                        .iter()
                        .map(|p| self.state.displacement[p.dof]),
                )
                .map(|v| format!("{v:.9e}"));
            output
                .probes
                .write_record(row)
                .map_err(|e| StructureError::Io {
                    path: output.directory.join("probes.csv"),
                    source: e.into(),
                })?;
            // On disk every step, so that a run that dies keeps every accepted row.
            output.probes.flush().map_err(|source| StructureError::Io {
                path: output.directory.join("probes.csv"),
                source,
            })?;
        }
        self.checkpoint_if_due()?;
        self.seconds.output += elapsed(start);
        Ok(())
    }

    /// Structure-only run: `steps` steps of `dt` under the applied loads.
    /// After a restart the run goes on from the accepted step.
    pub fn run_standalone(&mut self, steps: u64, dt: f64) -> Result<(), StructureError> {
        for step in self.state.step + 1..=steps {
            self.solve(step, step as f64 * dt, dt, None)?;
            self.accept_step(step)?;
        }
        Ok(())
    }

    /// The last accepted step and its time (s).
    pub fn accepted(&self) -> (u64, f64) {
        (self.state.step, self.state.time)
    }

    /// Newton iterations over the whole run.
    pub fn newton_iterations(&self) -> u64 {
        self.newton_iterations
    }

    /// The `structure-summary.json` document.
    pub fn summary(&mut self) -> Result<serde_json::Value, StructureError> {
        let analytic = self.static_solution(StaticLoad::Analytic)?;
        let applied = self.static_solution(StaticLoad::Applied)?;
        let mut summary = serde_json::Map::new();
        summary.insert("scene".into(), self.scene_name.clone().into());
        summary.insert("dimension".into(), D.into());
        summary.insert("elements".into(), self.model.elements.len().into());
        summary.insert("degrees_of_freedom".into(), self.model.dofs().into());
        summary.insert("fictitious_particles".into(), self.particles.count().into());
        summary.insert("steps".into(), self.state.step.into());
        summary.insert("time".into(), self.state.time.into());
        summary.insert("structure_solves".into(), self.iterations.into());
        summary.insert("newton_iterations".into(), self.newton_iterations.into());
        for (name, value) in &analytic.probes {
            summary.insert(format!("static_{name}"), (*value).into());
        }
        for (name, value) in &applied.probes {
            summary.insert(format!("static_applied_{name}"), (*value).into());
        }
        for (name, value) in self.model.probe_values(&self.state.displacement) {
            summary.insert(format!("final_{name}"), value.into());
        }
        summary.insert(
            "seconds".into(),
            serde_json::to_value(self.seconds)
                .map_err(|e| StructureError::Backend(e.to_string()))?,
        );
        Ok(serde_json::Value::Object(summary))
    }

    /// Flushes `probes.csv` and writes `structure-summary.json`.
    pub fn finish_outputs(&mut self) -> Result<(), StructureError> {
        let summary = self.summary()?;
        let s = self.seconds;
        tracing::info!(
            steps = self.state.step,
            solves = self.iterations,
            "structure time: load mapping {:.3} s, solve {:.3} s, particle mapping {:.3} s, output {:.3} s",
            s.load_mapping,
            s.solve,
            s.particle_mapping,
            s.output
        );
        if let Some(output) = &mut self.output {
            output.probes.flush().map_err(|source| StructureError::Io {
                path: output.directory.join("probes.csv"),
                source,
            })?;
            let path = output.directory.join("structure-summary.json");
            let text = serde_json::to_string_pretty(&summary)
                .map_err(|e| StructureError::Backend(e.to_string()))?;
            std::fs::write(&path, text + "\n")
                .map_err(|source| StructureError::Io { path, source })?;
        }
        Ok(())
    }
}

fn expect_length(what: &'static str, actual: usize, expected: usize) -> Result<(), StructureError> {
    if actual == expected {
        Ok(())
    } else {
        Err(StructureError::Length {
            what,
            actual,
            expected,
        })
    }
}

impl<const D: usize> StructureHandler for StructureSolver<D> {
    fn declare(&mut self) -> Result<Geometry, HandlerError> {
        Ok(self.particles.geometry())
    }

    fn iterate(
        &mut self,
        info: &StepInfo,
        forces: &[f64],
        velocities: &mut [f64],
    ) -> Result<(), HandlerError> {
        expect_length(
            "particle velocities",
            velocities.len(),
            self.particles.count() * D,
        )?;
        self.solve(info.step, info.time, info.dt, Some(forces))?;
        let start = Instant::now();
        // Velocities at the particles where the fluid holds them during the step (the
        // configuration of its start), as the loads.
        self.particles.map_rates(
            &self.model,
            &self.trial.velocity,
            &self.state.displacement,
            velocities,
        );
        self.seconds.particle_mapping += elapsed(start);
        Ok(())
    }

    fn accept(
        &mut self,
        info: &StepInfo,
        positions: &mut [f64],
        volumes: &mut [f64],
    ) -> Result<(), HandlerError> {
        expect_length(
            "particle positions",
            positions.len(),
            self.particles.count() * D,
        )?;
        expect_length("particle volumes", volumes.len(), self.particles.count())?;
        self.accept_step(info.step)?;
        let start = Instant::now();
        self.particles
            .map_positions(&self.model, &self.state.displacement, positions);
        self.particles
            .map_volumes(&self.model, &self.state.displacement, volumes);
        self.seconds.particle_mapping += elapsed(start);
        Ok(())
    }

    fn finish(&mut self) -> Result<(), HandlerError> {
        Ok(self.finish_outputs()?)
    }
}
