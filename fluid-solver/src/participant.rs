//! The fluid solver as a coupling participant ([`protocol::FluidHandler`]).
//!
//! Contract (see `protocol::handler`): `initialize` once with the structure's fictitious
//! particles; per step n → n+1 any number of `iterate` calls (iteration 0, 1, …), each from
//! (xⁿ, uⁿ) and a pure function of the imposed velocities apart from the PPE warm start;
//! then one `accept`. The step's neighbour lists, operators, free-surface set, predictor,
//! PPE matrix and preconditioner are built on the first iteration of a step (detected by
//! `info.step`) and reused by the others.

use crate::error::FluidError;
use crate::output::OutputWriter;
use crate::setup;
use crate::solver::FluidSolver;
use protocol::scene::Scene;
use protocol::{FluidHandler, Geometry, HandlerError, StepInfo};
use std::path::PathBuf;

/// A fluid participant for dimension `D`.
#[derive(Debug)]
pub struct FluidParticipant<const D: usize> {
    scene: Scene,
    directory: PathBuf,
    /// The solver, built at `initialize`.
    pub solver: Option<FluidSolver<D>>,
    output: Option<OutputWriter>,
    /// The checkpoint directory a restart resumes from.
    restart: Option<PathBuf>,
}

const ROLE: &str = "fluid";

/// The field frames written so far: (time, file).
type Frames = Vec<(f64, String)>;

impl<const D: usize> FluidParticipant<D> {
    /// A participant for `scene` writing into `directory`.
    pub fn new(scene: Scene, directory: PathBuf) -> Self {
        Self {
            scene,
            directory,
            solver: None,
            output: None,
            restart: None,
        }
    }

    /// Resumes from the checkpoint directory `dir` (`…/checkpoints/step-<n>`) once the
    /// handshake has checked the structure's declaration against the scene.
    pub fn restart_from(mut self, dir: PathBuf) -> Self {
        self.restart = Some(dir);
        self
    }

    /// Replaces the freshly built `solver` by the checkpoint's, after checking that both
    /// hold the same particle set.
    fn restore(
        &self,
        dir: &std::path::Path,
        built: &FluidSolver<D>,
    ) -> Result<(FluidSolver<D>, Frames), FluidError> {
        let (_, _, (solver, frames)): (u64, f64, (FluidSolver<D>, Frames)) =
            protocol::checkpoint::read(dir, ROLE)
                .map_err(|e| FluidError::Checkpoint(format!("--restart: {e}")))?;
        let counts = |s: &FluidSolver<D>| {
            (
                s.particles.fluid_count,
                s.particles.wall_count,
                s.particles.fictitious_count(),
            )
        };
        if counts(&solver) != counts(built) {
            return Err(FluidError::Checkpoint(format!(
                "--restart {}: the checkpoint holds (fluid, wall, fictitious) particles {:?}, \
                 the scene and the declaration {:?}; restart with the scene of the run that \
                 wrote it",
                dir.display(),
                counts(&solver),
                counts(built)
            )));
        }
        Ok((solver, frames))
    }

    /// At a checkpoint step: writes the solver and the frame list.
    fn checkpoint_if_due(&mut self) -> Result<(), FluidError> {
        let every = self.scene.output.checkpoint_every;
        let (Some(solver), Some(output)) = (self.solver.as_mut(), self.output.as_mut()) else {
            return Ok(());
        };
        if !protocol::checkpoint::due(every, solver.step) {
            return Ok(());
        }
        solver.forget_preconditioner();
        output.flush()?;
        let dir = protocol::checkpoint::directory(&self.directory, solver.step);
        protocol::checkpoint::write(
            &dir,
            ROLE,
            solver.step,
            solver.time,
            &(&*solver, output.frames()),
        )
        .map_err(|e| FluidError::Checkpoint(e.to_string()))?;
        Ok(())
    }

    fn solver(&mut self) -> Result<&mut FluidSolver<D>, FluidError> {
        self.solver
            .as_mut()
            .ok_or_else(|| FluidError::Order("iterate or accept before initialize".into()))
    }
}

impl<const D: usize> FluidHandler for FluidParticipant<D> {
    fn initialize(&mut self, geometry: &Geometry) -> Result<(), HandlerError> {
        let solver = setup::solver::<D>(&self.scene, Some(geometry))?;
        tracing::info!(
            fluid = solver.particles.fluid_count,
            wall = solver.particles.wall_count,
            fictitious = solver.particles.fictitious_count(),
            "fluid particle set built"
        );
        let probes = self
            .scene
            .fluid()
            .map(|f| f.probes.clone())
            .unwrap_or_default();
        let mut output =
            OutputWriter::new(&self.directory, self.scene.output.fields_every, probes)?;
        let solver = match &self.restart {
            Some(dir) => {
                let (restored, frames) = self.restore(dir, &solver)?;
                output.restore_frames(frames);
                output.resume_probes(restored.time)?;
                tracing::info!(
                    step = restored.step,
                    "resuming from the checkpoint {}",
                    dir.display()
                );
                restored
            }
            None => {
                output.maybe_write_fields(&solver)?;
                solver
            }
        };
        self.solver = Some(solver);
        self.output = Some(output);
        Ok(())
    }

    fn iterate(
        &mut self,
        info: &StepInfo,
        velocities: &[f64],
        forces: &mut [f64],
    ) -> Result<(), HandlerError> {
        self.solver()?.iterate(info, velocities, forces)?;
        Ok(())
    }

    fn accept(
        &mut self,
        info: &StepInfo,
        velocities: &[f64],
        positions: &[f64],
        volumes: &[f64],
    ) -> Result<(), HandlerError> {
        let solver = self
            .solver
            .as_mut()
            .ok_or_else(|| FluidError::Order("accept before initialize".into()))?;
        solver.accept(info, velocities, positions, volumes)?;
        if let Some(output) = self.output.as_mut() {
            output.maybe_write_fields(solver)?;
            let every = self.scene.output.probes_every.unwrap_or(0);
            if protocol::checkpoint::due(every, solver.step) {
                output.write_probes(solver)?;
            }
        }
        self.checkpoint_if_due()?;
        Ok(())
    }

    fn finish(&mut self) -> Result<(), HandlerError> {
        if let (Some(solver), Some(output)) = (self.solver.as_ref(), self.output.as_mut()) {
            output.write_timing(solver)?;
            output.flush()?;
        }
        Ok(())
    }
}
