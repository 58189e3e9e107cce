//! `fluid-solver`: the SPH participant of a coupled run, or a fluid-only run.

use anyhow::{Context, Result, bail};
use clap::Parser;
use fluid_solver::output::OutputWriter;
use fluid_solver::participant::FluidParticipant;
use fluid_solver::setup;
use protocol::cli::{CommonArgs, run_main};
use protocol::scene::{RunKind, Scene};
use protocol::summary::RunSummary;
use protocol::{ConnectOptions, drive_fluid};
use std::process::ExitCode;

/// Incompressible SPH (SPH(2) operators, fictitious-domain bodies) as the fluid participant
/// of a coupled run, or alone with `--standalone`.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Fluid only (bodies from `fluid.rigid_bodies`, held at rest): integrate to `time.end`
    /// (with `time.adaptive`, at the largest stable Δt ≤ `time.step`), write
    /// `fluid-probes.csv`, `fluid-timing.json` and the fields.
    #[arg(long)]
    standalone: bool,
}

fn main() -> ExitCode {
    fluid_solver::allocator::keep_freed_memory();
    run_main("fluid-solver", "fluid", || run(Args::parse()))
}

fn run(args: Args) -> Result<()> {
    let scene = args.common.load_scene()?;
    scene.fluid()?;
    match scene.scene.dimension {
        2 => run_dimension::<2>(&args, scene),
        3 => run_dimension::<3>(&args, scene),
        other => bail!("unsupported dimension {other}"),
    }
}

fn run_dimension<const D: usize>(args: &Args, scene: Scene) -> Result<()> {
    let out = args.common.output_directory(&scene);
    if args.standalone {
        return standalone::<D>(&scene, &out);
    }
    let run_id = args
        .common
        .require_run_id()
        .map_err(anyhow::Error::msg)?
        .to_string();
    let options = ConnectOptions::for_scene(run_id, &scene);
    let mut participant = FluidParticipant::<D>::new(scene, out);
    if let Some(dir) = &args.common.restart {
        participant = participant.restart_from(dir.clone());
    }
    let stats = drive_fluid(&options, &mut participant)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("coupled run")?;
    stats.log();
    Ok(())
}

/// The smallest adaptive Δt, as a fraction of `time.step`.
const ADAPTIVE_FLOOR: f64 = 0.01;

/// A fluid-only run: writes `summary.json` whether it completes or fails.
fn standalone<const D: usize>(scene: &Scene, out: &std::path::Path) -> Result<()> {
    let started = std::time::Instant::now();
    let mut progress = Progress::default();
    let result = integrate::<D>(scene, out, &mut progress);
    let summary = RunSummary::new(
        scene,
        RunKind::FluidOnly,
        &result,
        progress.steps,
        progress.time,
        started.elapsed().as_secs_f64(),
        progress.details,
    );
    let written = summary
        .write(out)
        .with_context(|| format!("writing summary.json into {}", out.display()));
    result.and(written.map(|_| ()))
}

/// What a fluid-only run has done so far, for its summary.
#[derive(Debug, Default)]
struct Progress {
    steps: u64,
    time: f64,
    details: serde_json::Value,
}

fn integrate<const D: usize>(
    scene: &Scene,
    out: &std::path::Path,
    progress: &mut Progress,
) -> Result<()> {
    let mut solver = setup::solver::<D>(scene, None).context("building the particle set")?;
    progress.details = serde_json::json!({
        "fluid_particles": solver.particles.fluid_count,
        "wall_particles": solver.particles.wall_count,
        "fictitious_particles": solver.particles.fictitious_count(),
        "stages": solver.stages.names(),
        "adaptive": scene.time.adaptive,
    });
    let time = &scene.time;
    tracing::info!(
        fluid = solver.particles.fluid_count,
        wall = solver.particles.wall_count,
        fictitious = solver.particles.fictitious_count(),
        stages = ?solver.stages.names(),
        dt = time.step,
        adaptive = time.adaptive,
        "standalone fluid run"
    );
    let probes = scene.fluid()?.probes.clone();
    let mut output = OutputWriter::new(out, scene.output.fields_every, probes)?;
    output.maybe_write_fields(&solver)?;
    if scene.output.probes_every != Some(0) {
        output.write_probes(&solver)?;
    }
    let energy_guard =
        fluid_solver::safety::EnergyGuard::new(&solver, scene.fluid()?.energy_rise_limit);
    let started = std::time::Instant::now();
    let mut last_log = std::time::Instant::now();
    let fixed_steps = time.steps();
    loop {
        let dt = if time.adaptive {
            let remaining = time.end - solver.time;
            if remaining <= 1e-9 * time.step {
                break;
            }
            let stable = solver.stable_step(time.step);
            // A flow a hundred times faster than the scene's Δt was chosen for has blown up;
            // stop rather than crawl on at vanishing steps.
            if stable < ADAPTIVE_FLOOR * time.step {
                output.flush()?;
                solver
                    .check_step(ADAPTIVE_FLOOR * time.step)
                    .context(format!(
                        "adaptive Δt fell below {ADAPTIVE_FLOOR} × time.step"
                    ))?;
            }
            stable.min(remaining)
        } else {
            if solver.step >= fixed_steps {
                break;
            }
            time.step
        };
        let result = solver
            .step(dt)
            .with_context(|| format!("step {} (t = {:.6} s)", solver.step + 1, solver.time + dt));
        if let Err(error) = result {
            // Keep what was computed: the probes up to the last accepted step.
            output.flush()?;
            return Err(error);
        }
        progress.steps = solver.step;
        progress.time = solver.time;
        if protocol::checkpoint::due(scene.output.probes_every.unwrap_or(1), solver.step) {
            output.write_probes(&solver)?;
        }
        if let Some(guard) = &energy_guard
            && let Err(error) = solver.check_energy(guard)
        {
            // The probes up to and including this step are kept.
            output.flush()?;
            return Err(error.into());
        }
        output.maybe_write_fields(&solver)?;
        if last_log.elapsed().as_secs_f64() > scene.output.progress_seconds {
            tracing::info!(step = solver.step, time = solver.time, dt, "progress");
            last_log = std::time::Instant::now();
        }
    }
    output.write_timing(&solver)?;
    output.flush()?;
    let seconds = started.elapsed().as_secs_f64();
    let particle_steps = (solver.particles.len() as f64) * solver.step as f64;
    let mean = solver.timing.mean(1);
    if let serde_json::Value::Object(details) = &mut progress.details {
        details.insert(
            "microseconds_per_particle_step".into(),
            (1e6 * seconds / particle_steps).into(),
        );
        details.insert(
            "wall_seconds_per_simulated_second".into(),
            (seconds / solver.time).into(),
        );
    }
    tracing::info!(
        steps = solver.step,
        wall_seconds = seconds,
        wall_seconds_per_simulated_second = seconds / solver.time,
        microseconds_per_particle_step = 1e6 * seconds / particle_steps,
        neighbours_ms = 1e3 * mean.neighbours,
        operators_ms = 1e3 * mean.operators,
        predictor_ms = 1e3 * mean.predictor,
        ppe_assembly_ms = 1e3 * mean.pressure_assembly,
        ppe_factorisation_ms = 1e3 * mean.pressure_factorisation,
        ppe_solve_ms = 1e3 * mean.pressure_solve,
        projection_ms = 1e3 * mean.projection,
        update_ms = 1e3 * mean.update,
        out = %out.display(),
        "standalone run complete"
    );
    Ok(())
}
