//! `structure-solver`: the Timoshenko beam participant, or a structure-only run.

use anyhow::{Context, Result, bail};
use clap::Parser;
use protocol::cli::{CommonArgs, run_main};
use protocol::scene::{RunKind, Scene};
use protocol::summary::RunSummary;
use protocol::{ConnectOptions, drive_structure};
use std::process::ExitCode;
use structure_solver::{StaticLoad, StructureSolver};

/// Linear Timoshenko beams (Newmark / HHT-α) as the structure participant of a coupled run,
/// or alone with `--standalone`.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Structure only: apply the scene loads, integrate to `time.end`, write `probes.csv`
    /// and `structure-summary.json`.
    #[arg(long, conflicts_with = "static_answer")]
    standalone: bool,
    /// Print the static answer (applied loads plus each beam's `analytic_load`) as JSON and exit.
    #[arg(long = "static")]
    static_answer: bool,
}

fn main() -> ExitCode {
    run_main("structure-solver", "structure", || run(Args::parse()))
}

fn run(args: Args) -> Result<()> {
    let scene = args.common.load_scene()?;
    match scene.scene.dimension {
        2 => run_dimension::<2>(&args, &scene),
        3 => run_dimension::<3>(&args, &scene),
        other => bail!("unsupported dimension {other}"),
    }
}

fn run_dimension<const D: usize>(args: &Args, scene: &Scene) -> Result<()> {
    let mut solver =
        StructureSolver::<D>::from_scene(scene).context("building the structure model")?;
    tracing::info!(
        scene = %scene.scene.name,
        dimension = D,
        elements = solver.model.elements.len(),
        particles = solver.particles.count(),
        "structure model built"
    );
    if args.static_answer {
        let answer = solver.static_solution(StaticLoad::Analytic)?;
        let probes: serde_json::Map<String, serde_json::Value> = answer
            .probes
            .into_iter()
            .map(|(name, value)| (name, value.into()))
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({ "static": probes }))?
        );
        return Ok(());
    }
    let out = args.common.output_directory(scene);
    match &args.common.restart {
        Some(dir) => {
            solver.restart_from(dir, &out)?;
            tracing::info!(
                step = solver.accepted().0,
                "resuming from the checkpoint {}",
                dir.display()
            );
        }
        None => solver.write_outputs_to(&out)?,
    }
    solver.checkpoint_every(scene.output.checkpoint_every);
    if args.standalone {
        let started = std::time::Instant::now();
        let steps = scene.time.steps();
        let result = solver
            .run_standalone(steps, scene.time.step)
            .context("standalone run")
            .and_then(|()| solver.finish_outputs().map_err(anyhow::Error::from));
        let (steps_done, time) = solver.accepted();
        let summary = RunSummary::new(
            scene,
            RunKind::StructureOnly,
            &result,
            steps_done,
            time,
            started.elapsed().as_secs_f64(),
            serde_json::json!({
                "elements": solver.model.elements.len(),
                "degrees_of_freedom": solver.model.dofs(),
                "newton_iterations": solver.newton_iterations(),
            }),
        );
        summary
            .write(&out)
            .with_context(|| format!("writing summary.json into {}", out.display()))?;
        result?;
        tracing::info!(steps, out = %out.display(), "standalone run complete");
        return Ok(());
    }
    let run_id = args.common.require_run_id().map_err(anyhow::Error::msg)?;
    let stats = drive_structure(&ConnectOptions::for_scene(run_id, scene), &mut solver)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("coupled run")?;
    stats.log();
    Ok(())
}
