//! The hard scenes of `scenes/hard/` through the three real processes at CI size, and the
//! coupler's stability report (coupler/src/stability.rs) checked against what the iterations
//! actually do.
//!
//! Each scene must converge in every step, keep the oscillation about its mean from growing,
//! and settle on the structure solver's own static answer (which moves with the plate's self
//! weight, thickness and the water depth). The benchmark's coarse CI size is used
//! (d = 25 mm, Δt = 1.25e-3 s, walls widened to four layers, 0.2 s) except for the thin
//! plate, whose 0.02 m section needs d ≤ 10 mm for the two particle layers a free side needs.

use fsi_tests::harness::{Finished, column, json_number, read_csv, real_run, repo_root, stability};
use std::path::PathBuf;
use std::time::Duration;

/// The benchmark's CI size (tests/tests/hydrostatic_plate.rs), 0.2 s.
const COARSE: &[&str] = &[
    "scene.spacing=0.025",
    "time.step=1.25e-3",
    "time.end=0.2",
    "fluid.walls.0.min=[-0.1, -0.05]",
    "fluid.walls.1.max=[1.1, 2.2]",
];
/// Watchdog: about ten times the slowest run here on a busy 2-core machine.
const TIMEOUT: Duration = Duration::from_secs(600);

fn scene(name: &str) -> PathBuf {
    repo_root().join("scenes").join(name)
}

fn sets(base: &[&str], extra: &[&str]) -> Vec<String> {
    base.iter().chain(extra).map(|s| s.to_string()).collect()
}

fn mean(values: &[f64]) -> f64 {
    assert!(!values.is_empty(), "mean of no values");
    values.iter().sum::<f64>() / values.len() as f64
}

/// What a hard scene's run must show, and the figures it showed.
struct Checked {
    iterations_mean: f64,
    amplification: f64,
}

/// Every step converged; the swing about the mean of the last half, measured in `windows`
/// equal windows, never grows by more than 5 % from one window to the next, and the first
/// really swings (≥ half the static deflection); the mean is within `tolerance` of the
/// structure's static answer. Returns the mean iterations per step and the measured
/// amplification.
fn check(run: &Finished, steps: usize, windows: usize, tolerance: f64) -> Checked {
    assert!(run.all_succeeded(), "{}", run.logs());
    let rows = run.steps();
    assert_eq!(rows.len(), steps, "{}", run.logs());
    let converged = column(&rows, "converged");
    let unconverged: Vec<usize> = (0..rows.len()).filter(|&i| converged[i] != 1.0).collect();
    assert!(
        unconverged.is_empty(),
        "steps not converged: {unconverged:?}"
    );

    let probes = read_csv(&run.out.join("probes.csv"));
    let time = column(&probes, "time");
    let deflection = column(&probes, "midspan_deflection");
    assert!(deflection.iter().all(|d| d.is_finite()));
    let end = *time.last().expect("probe rows");
    let static_answer = json_number(
        &run.out.join("structure-summary.json"),
        "static_midspan_deflection",
    );
    let last_half: Vec<f64> = time
        .iter()
        .zip(&deflection)
        .filter(|(t, _)| **t > end / 2.0)
        .map(|(_, d)| *d)
        .collect();
    let level = mean(&last_half);
    let swings: Vec<f64> = (0..windows)
        .map(|w| {
            let (from, to) = (
                end * w as f64 / windows as f64,
                end * (w + 1) as f64 / windows as f64,
            );
            time.iter()
                .zip(&deflection)
                .filter(|(t, _)| **t > from && **t <= to)
                .map(|(_, d)| (d - level).abs())
                .fold(0.0, f64::max)
        })
        .collect();
    let shown: Vec<String> = swings.iter().map(|s| format!("{s:.3e}")).collect();
    assert!(
        swings[0] > 0.5 * static_answer.abs(),
        "no initial swing: {shown:?} against the static {static_answer:.3e} m"
    );
    for w in 1..windows {
        assert!(
            swings[w] <= 1.05 * swings[w - 1],
            "the swing grows: max |δ − mean| per window {shown:?} m"
        );
    }
    let error = level / static_answer - 1.0;
    assert!(
        error.abs() < tolerance,
        "mean deflection {level:.4e} m is {:+.2} % off the static {static_answer:.4e} m",
        100.0 * error
    );
    let report = stability(&run.out);
    let amplification = report["amplification"]
        .as_f64()
        .expect("a measured amplification");
    let bound = report["mu_max_bound"].as_f64().expect("a geometric bound");
    let mu = report["mu_max"].as_f64().expect("μ_max");
    assert!(
        mu <= bound,
        "measured μ_max = {mu} above its geometric bound {bound}"
    );
    println!(
        "{}: {:.2} iterations/step, amplification {amplification:.3}, μ_max {mu:.3} (bound {bound:.2}), mean {:+.2} % off static, swings {shown:?}",
        run.run_id,
        mean(&column(&rows, "iterations")),
        100.0 * error
    );
    Checked {
        iterations_mean: mean(&column(&rows, "iterations")),
        amplification,
    }
}

/// ρ_s = 1000, 500, 100 kg/m³: the added mass grows against the plate's mass. At this Δt the
/// βΔt²K term of the structure's operator carries most of the inertia of the light plates, so
/// the amplification rises from 2.5 (the benchmark) only to 3.5, 4.0 and 4.5 (measured; 24.6
/// for ρ_s = 100 at the full d = 10 mm, Δt = 5e-4 s); it must rise monotonically.
#[test]
fn lighter_plates_converge_every_step_and_settle_on_their_static_answer() {
    let mut last = 0.0;
    for density in ["1000", "500", "100"] {
        let run = real_run(
            &format!("light-{density}"),
            &scene(&format!("hard/light-plate-{density}.toml")),
            &sets(COARSE, &[]),
            TIMEOUT,
        );
        // Measured: −0.61 %, −0.62 %, −0.62 % (the benchmark at this size: −0.59 %).
        let checked = check(&run, 160, 2, 0.03);
        assert!(
            checked.amplification > last,
            "ρ_s = {density}: amplification {} not above the heavier plate's {last}",
            checked.amplification
        );
        assert!(
            checked.iterations_mean < 12.0,
            "{}",
            checked.iterations_mean
        );
        last = checked.amplification;
    }
}

/// H = 4 m: twice the load and the added mass. Measured: amplification 4.9, −0.37 %.
#[test]
fn deeper_water_converges_every_step_and_settles_on_its_static_answer() {
    let run = real_run(
        "deep-water",
        &scene("hard/deep-water.toml"),
        &sets(COARSE, &["fluid.walls.1.max=[1.1, 4.2]"]),
        TIMEOUT,
    );
    let checked = check(&run, 160, 2, 0.03);
    assert!(checked.amplification > 3.0, "{}", checked.amplification);
}

/// h = 0.02 m at d = 10 mm, Δt = 5e-4 s, 0.1 s (about two wet periods of 47.5 ms): the
/// hardest of the set (amplification 14.1, μ_max 28.2 against its bound 37.0). Measured: mean
/// −1.4 % off the static answer over the second period at 0.2 s.
#[test]
fn a_thinner_plate_converges_every_step_and_settles_on_its_static_answer() {
    let run = real_run(
        "thin-plate",
        &scene("hard/thin-plate.toml"),
        &sets(&["time.end=0.1", "output.fields_every=0"], &[]),
        TIMEOUT,
    );
    let checked = check(&run, 200, 2, 0.05);
    assert!(checked.amplification > 10.0, "{}", checked.amplification);
}

/// 2 s with α = 0 (no numerical damping), 1600 steps at the CI size: the swing must not grow
/// from any quarter of the run to the next.
#[test]
fn a_long_undamped_run_converges_every_step_and_its_swing_never_grows() {
    let run = real_run(
        "long-run",
        &scene("hard/long-run.toml"),
        &sets(COARSE, &["time.end=2.0"]),
        TIMEOUT,
    );
    check(&run, 1600, 4, 0.03);
}

/// The report's measured amplification λ predicts what constant relaxation does: its
/// dominant error is multiplied by 1 − ω(1 + λ) per iteration, so ω = 0.9 × 2/(1 + λ)
/// contracts and ω = 1.1 × 2/(1 + λ) grows, each at that rate (measured on the benchmark at
/// the CI size: λ = 2.499, ratios 0.80 and 1.20 against 0.799 and 1.199).
#[test]
fn the_stability_report_predicts_the_rate_of_constant_relaxation() {
    let benchmark = scene("hydrostatic-plate.toml");
    let one_step = ["time.end=1.25e-3"];
    let probe = real_run("report", &benchmark, &sets(COARSE, &one_step), TIMEOUT);
    assert!(probe.all_succeeded(), "{}", probe.logs());
    let report = stability(&probe.out);
    let lambda = report["amplification"].as_f64().unwrap();
    let limit = report["constant_relaxation_limit"].as_f64().unwrap();
    assert!((limit - 2.0 / (1.0 + lambda)).abs() < 1e-12);
    assert_eq!(report["probe_iterations"].as_u64(), Some(7));
    for factor in [0.9, 1.1] {
        let omega = factor * limit;
        let accelerator = format!("coupling.accelerator={{kind = \"constant\", omega = {omega}}}");
        let run = real_run(
            if factor < 1.0 {
                "constant-below"
            } else {
                "constant-above"
            },
            &benchmark,
            &sets(
                COARSE,
                &[
                    one_step[0],
                    &accelerator,
                    "coupling.max_iterations=12",
                    "coupling.on_max_iterations=\"continue\"",
                ],
            ),
            TIMEOUT,
        );
        assert!(run.all_succeeded(), "{}", run.logs());
        let residuals = column(&run.iterations(), "residual");
        assert_eq!(residuals.len(), 12);
        // The geometric mean ratio over iterations 4..12, after the faster modes have gone.
        let measured = (residuals[11] / residuals[3]).powf(1.0 / 8.0);
        let predicted = (1.0 - omega * (1.0 + lambda)).abs();
        assert!(
            (measured / predicted - 1.0).abs() < 0.03,
            "ω = {omega:.4}: residual ratio {measured:.4} per iteration, predicted {predicted:.4}"
        );
        assert_eq!(
            measured > 1.0,
            factor > 1.0,
            "ω = {omega}: ratio {measured}"
        );
    }
}
