//! `coupler`: the process that drives a coupled run.

use anyhow::{Context, Result};
use clap::Parser;
use coupler::output::{Logs, Summary};
use coupler::scheme::{self, RunError};
use protocol::cli::{CommonArgs, run_main};
use protocol::{ConnectOptions, CouplerLink, Timeouts};
use std::process::ExitCode;
use std::time::Instant;

/// Drives the block Gauss–Seidel coupling of a fluid and a structure participant.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> ExitCode {
    run_main("coupler", "coupler", || run(Args::parse()))
}

fn run(args: Args) -> Result<()> {
    let started = Instant::now();
    let scene = args.common.load_scene()?;
    let coupling = scene.coupling()?.clone();
    let run_id = args
        .common
        .require_run_id()
        .map_err(anyhow::Error::msg)?
        .to_string();
    let out = args.common.output_directory(&scene);
    let restart_step = match &args.common.restart {
        Some(dir) => Some(protocol::checkpoint::step_of(dir).with_context(|| {
            format!(
                "--restart {}: not a checkpoint directory (…/checkpoints/step-<n>)",
                dir.display()
            )
        })?),
        None => None,
    };
    let mut logs = Logs::open(&out, restart_step)?;
    let checkpoints = scheme::Checkpointing {
        out: out.clone(),
        every: scene.output.checkpoint_every,
        restart: args.common.restart.clone(),
    };
    let mut summary = Summary {
        scene: scene.scene.name.clone(),
        kind: "coupled".into(),
        dt: scene.time.step,
        ..Summary::default()
    };

    let options = ConnectOptions::new(&run_id, Timeouts::from(&coupling.timeouts));
    let outcome = (|| -> Result<(), RunError> {
        let mut link = CouplerLink::connect(&options)?;
        let geometry = link.handshake(Some(scene.scene.dimension))?;
        summary.dimension = geometry.dimension;
        summary.fictitious_particles = geometry.count();
        tracing::info!(
            run = %run_id,
            particles = geometry.count(),
            dimension = geometry.dimension,
            steps = scene.time.steps(),
            "handshake complete"
        );
        summary.seconds.startup = started.elapsed().as_secs_f64();
        let result = scheme::run(&scene, &mut link, &mut logs, &mut summary, &checkpoints);
        if let Err(e) = &result {
            // Tell the participants why we stop (unless they told us).
            if !matches!(e, RunError::Exchange(_)) {
                link.abort(scheme::status_of(e), &e.to_string());
            }
        }
        result
    })();

    summary.wall_seconds = started.elapsed().as_secs_f64();
    summary.iterations_mean = if summary.steps > 0 {
        summary.iterations_total as f64 / summary.steps as f64
    } else {
        0.0
    };
    summary.status = if outcome.is_ok() {
        "completed"
    } else {
        "failed"
    }
    .into();
    summary.error = outcome.as_ref().err().map(|e| e.to_string());
    let path = summary
        .write(&out)
        .with_context(|| format!("writing summary into {}", out.display()))?;
    let s = &summary.seconds;
    tracing::info!(
        "{} steps, {} converged, {:.2} iterations/step (max {}), wall {:.2} s: fluid {:.2} s, structure {:.2} s, coupler {:.3} s, IPC/wait {:.3} s",
        summary.steps,
        summary.converged_steps,
        summary.iterations_mean,
        summary.iterations_max,
        summary.wall_seconds,
        s.fluid,
        s.structure,
        s.coupler,
        s.ipc_wait
    );
    tracing::info!("outputs in {} (summary: {})", out.display(), path.display());
    outcome.map_err(anyhow::Error::from)
}
