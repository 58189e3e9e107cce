//! Per-stage wall-clock timers (totals and per step), written to `fluid-timing.json`.

use serde::{Deserialize, Serialize};
use std::time::Instant;

/// A stage of the fluid step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Neighbour search.
    Neighbours,
    /// SPH(2) operator weights (fluid and body stencils).
    Operators,
    /// Free-surface detection and the viscous predictor (eq. 18).
    Predictor,
    /// PPE matrix and right-hand sides.
    PressureAssembly,
    /// Sparse LU factorisation or ILU(0) preconditioner, and the first-guess basis.
    PressureFactorisation,
    /// PPE solves.
    PressureSolve,
    /// Projection (eq. 20) and body forces (eq. 36).
    Projection,
    /// Direct forcing and position update (eqs. 22–24), shifting.
    Update,
}

/// Seconds per stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageSeconds {
    pub neighbours: f64,
    pub operators: f64,
    pub predictor: f64,
    pub pressure_assembly: f64,
    pub pressure_factorisation: f64,
    pub pressure_solve: f64,
    pub projection: f64,
    pub update: f64,
}

impl StageSeconds {
    fn slot(&mut self, stage: Stage) -> &mut f64 {
        match stage {
            Stage::Neighbours => &mut self.neighbours,
            Stage::Operators => &mut self.operators,
            Stage::Predictor => &mut self.predictor,
            Stage::PressureAssembly => &mut self.pressure_assembly,
            Stage::PressureFactorisation => &mut self.pressure_factorisation,
            Stage::PressureSolve => &mut self.pressure_solve,
            Stage::Projection => &mut self.projection,
            Stage::Update => &mut self.update,
        }
    }

    /// Sum over stages.
    pub fn total(&self) -> f64 {
        self.neighbours
            + self.operators
            + self.predictor
            + self.pressure_assembly
            + self.pressure_factorisation
            + self.pressure_solve
            + self.projection
            + self.update
    }
}

/// One accepted step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepTiming {
    /// Step index.
    pub step: u64,
    /// Coupling iterations of the step.
    pub iterations: u32,
    /// Seconds per stage in this step.
    pub stages: StageSeconds,
    /// Wall time of the first coupling iteration (s).
    pub first_iteration: f64,
    /// Wall time of the later coupling iterations, summed (s).
    pub later_iterations: f64,
    /// Krylov iterations in this step (0 with LU).
    pub krylov_iterations: usize,
}

/// Stage totals and per-step records.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Timing {
    /// Totals over the run.
    pub totals: StageSeconds,
    /// Accepted steps.
    pub steps: Vec<StepTiming>,
    #[serde(skip)]
    current: StepTiming,
}

impl Timing {
    /// Starts a timer.
    pub fn start(&self) -> Instant {
        Instant::now()
    }

    /// Adds the time since `since` to `stage`.
    pub fn stop(&mut self, stage: Stage, since: Instant) {
        let seconds = since.elapsed().as_secs_f64();
        *self.totals.slot(stage) += seconds;
        *self.current.stages.slot(stage) += seconds;
    }

    /// Records one coupling iteration's wall time.
    pub fn record_iteration(&mut self, iteration: u32, seconds: f64) {
        if iteration == 0 {
            self.current.first_iteration += seconds;
        } else {
            self.current.later_iterations += seconds;
        }
    }

    /// Adds Krylov iterations to the current step.
    pub fn add_krylov(&mut self, iterations: usize) {
        self.current.krylov_iterations += iterations;
    }

    /// Closes the current step.
    pub fn end_step(&mut self, step: u64, iterations: u32) {
        let mut record = std::mem::take(&mut self.current);
        record.step = step;
        record.iterations = iterations;
        self.steps.push(record);
    }

    /// Mean seconds per step and stage over the recorded steps (skipping the first
    /// `warmup`).
    pub fn mean(&self, warmup: usize) -> StageSeconds {
        let steps = &self.steps[warmup.min(self.steps.len())..];
        let mut mean = StageSeconds::default();
        let n = steps.len().max(1) as f64;
        for s in steps {
            for stage in [
                Stage::Neighbours,
                Stage::Operators,
                Stage::Predictor,
                Stage::PressureAssembly,
                Stage::PressureFactorisation,
                Stage::PressureSolve,
                Stage::Projection,
                Stage::Update,
            ] {
                let mut copy = s.stages;
                *mean.slot(stage) += *copy.slot(stage) / n;
            }
        }
        mean
    }
}
