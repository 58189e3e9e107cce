//! `summary.json` of a single-solver run (fluid-only or structure-only), with the fields a
//! coupled run's summary (written by the coupler) also has, so that reports and scripts
//! read every kind of run the same way.

use serde::Serialize;
use std::path::{Path, PathBuf};

/// The summary of a fluid-only or structure-only run.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub scene: String,
    /// `fluid-only` or `structure-only` (`coupled` in the coupler's summary).
    pub kind: String,
    /// `completed` or `failed`.
    pub status: String,
    /// The error of a failed run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    pub dimension: usize,
    /// The scene's Δt (the largest one of an adaptive run).
    pub dt: f64,
    /// Accepted steps.
    pub steps: u64,
    pub simulated_seconds: f64,
    pub wall_seconds: f64,
    /// Solver-specific figures (particle counts, stages, time per stage, …).
    pub details: serde_json::Value,
}

impl RunSummary {
    /// The summary of a run of `scene` of the given kind that ended with `outcome`.
    #[allow(clippy::too_many_arguments)]
    pub fn new<E: std::fmt::Display>(
        scene: &crate::scene::Scene,
        kind: crate::scene::RunKind,
        outcome: &Result<(), E>,
        steps: u64,
        simulated_seconds: f64,
        wall_seconds: f64,
        details: serde_json::Value,
    ) -> Self {
        Self {
            scene: scene.scene.name.clone(),
            kind: kind.to_string(),
            status: if outcome.is_ok() {
                "completed"
            } else {
                "failed"
            }
            .into(),
            error: outcome.as_ref().err().map(|e| format!("{e:#}")),
            dimension: scene.scene.dimension,
            dt: scene.time.step,
            steps,
            simulated_seconds,
            wall_seconds,
            details,
        }
    }

    /// Writes `summary.json` into `directory`.
    pub fn write(&self, directory: &Path) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(directory)?;
        let path = directory.join("summary.json");
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(&path, text + "\n")?;
        Ok(path)
    }
}
