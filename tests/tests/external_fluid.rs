//! The fluid side replaced: `examples/python-fluid/added_mass_fluid.py`, a Python participant
//! built on the `fsi_participant` library (python/), runs the paper's hydrostatic plate with
//! the real coupler and the real `structure-solver` (20 Timoshenko elements).
//!
//! The model is hydrostatic pressure ρgH plus the linear potential-flow added mass of the
//! column, with the plate acceleration taken as the backward difference of the imposed
//! velocities. Its own analytic answers, each checked here:
//!
//! * **Mean deflection** = the structure's static answer under ρgH plus self weight
//!   (`static_midspan_deflection` of `structure-summary.json`, 7.0413e-5 m): the model's
//!   load is exactly that, and the swing about it decays (below). Tolerance 0.3 %: over the
//!   last half (0.15–0.3 s) the swing's amplitude is below 2 % of the mean and the window holds
//!   about 12 periods, so its average is below 2 %/(π·12) ≈ 0.05 %; the rest is the coupling
//!   tolerance (relative residual 1e-3 of the first per step).
//! * **Wet period** = the Rayleigh quotient of the clamped static shape x²(L−x)² with the
//!   added mass of every cosine mode, ρ tanh(kH)/k (ρH for the uniform part), and the
//!   stiffness lowered by the Timoshenko beam's shear flexibility (the ratio of its static
//!   answer to the Euler–Bernoulli qL⁴/384D). Tolerance 2 %: Rayleigh with an approximate
//!   shape overestimates the frequency by a second-order amount (≈ 0.5 % here), Newmark's
//!   period elongation is (ωΔt)²/12 ≈ 0.5 %.
//! * **Damping**: the backward difference is the acceleration half a step late, an added-mass
//!   force −M_a a(t − Δt/2) whose part in phase with the velocity damps with
//!   ζ = ωΔt/4 · M_a/(M_s + M_a). Tolerance 10 % of ζ (the Rayleigh mass ratio and the
//!   first-order expansion in ωΔt ≈ 0.25).
//!
//! Every step must converge and the swing about the mean must shrink from each period to
//! the next. `kill -9` of the Python fluid must stop the coupler and the structure within 3 s,
//! naming the fluid, with nothing of the run left in shared memory.

use fsi_tests::harness::{
    Outcome, Process, assert_no_stale_resources, assert_stopped_naming, bin, column, json_number,
    output_dir, process_args, python, read_csv, repo_root, resolve_scene, serial, shm_entries,
    spawn, unique_run_id, wait_all, wait_for_steps,
};
use std::path::PathBuf;
use std::time::Duration;

/// The scene's plate and water (scenes/hydrostatic-plate.toml).
const LENGTH: f64 = 1.0;
const DEPTH: f64 = 2.0;
const RHO_FLUID: f64 = 1000.0;
const RHO_PLATE: f64 = 2700.0;
const THICKNESS: f64 = 0.05;
const YOUNG: f64 = 6.75e10;
const POISSON: f64 = 0.34;
const GRAVITY: f64 = 9.81;
const DT: f64 = 5.0e-4;
const END: f64 = 0.3;

fn start(tag: &str, end: f64) -> (String, PathBuf, Vec<Process>) {
    let python = python();
    let run_id = unique_run_id(tag);
    let out = output_dir(&run_id);
    let sets = [
        format!("time.end={end}"),
        "output.fields_every=0".to_string(),
    ];
    let resolved = resolve_scene(
        &repo_root().join("scenes/hydrostatic-plate.toml"),
        &sets,
        &out,
    );
    let args = process_args(&resolved, &run_id, &out);
    let mut fluid_args = vec![
        repo_root()
            .join("examples/python-fluid/added_mass_fluid.py")
            .display()
            .to_string(),
    ];
    fluid_args.extend(args.iter().cloned());
    let processes = vec![
        spawn("coupler", &bin("coupler"), &args, &out),
        spawn("fluid", &python, &fluid_args, &out),
        spawn("structure", &bin("structure-solver"), &args, &out),
    ];
    (run_id, out, processes)
}

fn logs(outcomes: &[Outcome]) -> String {
    outcomes
        .iter()
        .map(|o| format!("--- {} ({:?})\n{}\n", o.name, o.status, o.log))
        .collect()
}

/// ∫₀ᴸ f dx by the trapezoidal rule on `n` intervals.
fn integrate(f: impl Fn(f64) -> f64, n: usize) -> f64 {
    let h = LENGTH / n as f64;
    (0..=n)
        .map(|i| {
            let w = if i == 0 || i == n { 0.5 } else { 1.0 };
            w * f(i as f64 * h)
        })
        .sum::<f64>()
        * h
}

/// Rayleigh estimate of the wet fundamental mode with the shape x²(L−x)²: returns
/// (ω, M_a/(M_s + M_a)) for bending stiffness `stiffness`.
fn rayleigh(stiffness: f64) -> (f64, f64) {
    let n = 20_000;
    let shape = |x: f64| x * x * (LENGTH - x) * (LENGTH - x);
    let curvature = |x: f64| 2.0 * (LENGTH * LENGTH - 6.0 * LENGTH * x + 6.0 * x * x);
    let strain = integrate(|x| stiffness * curvature(x).powi(2), n);
    let plate = integrate(|x| RHO_PLATE * THICKNESS * shape(x).powi(2), n);
    // Added mass: Σ m_n c_n² ∫cos², c_n the cosine coefficients of the shape.
    let mut added = 0.0;
    for mode in 0..400 {
        let k = mode as f64 * std::f64::consts::PI / LENGTH;
        let norm = if mode == 0 { LENGTH } else { LENGTH / 2.0 };
        let c = integrate(|x| shape(x) * (k * x).cos(), n) / norm;
        let m = if mode == 0 {
            RHO_FLUID * DEPTH
        } else {
            RHO_FLUID * (k * DEPTH).tanh() / k
        };
        added += m * c * c * norm;
    }
    ((strain / (plate + added)).sqrt(), added / (plate + added))
}

#[test]
fn the_python_fluid_replaces_the_rust_fluid_on_the_hydrostatic_plate() {
    let _guard = serial();
    let (_, out, mut processes) = start("extf-python", END);
    let outcomes = wait_all(&mut processes, Duration::from_secs(120));
    for o in &outcomes {
        assert!(o.success(), "{} failed\n{}", o.name, logs(&outcomes));
    }
    let steps = read_csv(&out.join("coupling.csv"));
    assert_eq!(
        steps.len(),
        (END / DT).round() as usize,
        "{}",
        logs(&outcomes)
    );
    let converged = column(&steps, "converged");
    assert!(
        converged.iter().all(|&c| c == 1.0),
        "steps that did not converge: {:?}",
        converged
            .iter()
            .enumerate()
            .filter(|(_, c)| **c != 1.0)
            .map(|(i, _)| i + 1)
            .collect::<Vec<_>>()
    );
    let fluid_rows = read_csv(&out.join("fluid.csv"));
    assert_eq!(fluid_rows.len(), steps.len(), "fluid.csv: a row per step");

    let stat = json_number(
        &out.join("structure-summary.json"),
        "static_midspan_deflection",
    );
    let probes = read_csv(&out.join("probes.csv"));
    let time = column(&probes, "time");
    let w = column(&probes, "midspan_deflection");
    let half: Vec<f64> = time
        .iter()
        .zip(&w)
        .filter(|(t, _)| **t > 0.5 * END)
        .map(|(_, w)| *w)
        .collect();
    let mean = half.iter().sum::<f64>() / half.len() as f64;
    let mean_error = mean / stat - 1.0;

    // The swing about the static answer: period from its upward zero crossings while it is
    // large (the first 0.1 s), amplitude per period, damping from the logarithmic decrement.
    let swing: Vec<f64> = w.iter().map(|w| w - stat).collect();
    let crossings: Vec<f64> = (1..swing.len())
        .filter(|&i| time[i] < 0.1 && swing[i - 1] < 0.0 && swing[i] >= 0.0)
        .map(|i| {
            let f = swing[i - 1] / (swing[i - 1] - swing[i]);
            time[i - 1] + f * (time[i] - time[i - 1])
        })
        .collect();
    assert!(crossings.len() >= 5, "too few swings: {crossings:?}");
    let period = (crossings[crossings.len() - 1] - crossings[0]) / (crossings.len() - 1) as f64;
    let per_period = (period / DT).round() as usize;
    let peaks: Vec<f64> = swing
        .chunks(per_period)
        .filter(|c| c.len() == per_period)
        .map(|c| c.iter().fold(0.0f64, |m, s| m.max(s.abs())))
        .collect();
    for (k, pair) in peaks.windows(2).enumerate() {
        if pair[0] > 0.01 * stat.abs() {
            assert!(
                pair[1] < pair[0],
                "the swing grew from period {k} to {}: {:.4e} → {:.4e} m",
                k + 1,
                pair[0],
                pair[1]
            );
        }
    }
    let decrements: Vec<f64> = peaks
        .windows(2)
        .skip(1)
        .take(8)
        .map(|p| (p[0] / p[1]).ln())
        .collect();
    let zeta = decrements.iter().sum::<f64>() / decrements.len() as f64 / std::f64::consts::TAU;

    // The model's analytic answers.
    let d = YOUNG * THICKNESS.powi(3) / 12.0 / (1.0 - POISSON * POISSON);
    let q = RHO_FLUID * GRAVITY * DEPTH + RHO_PLATE * THICKNESS * GRAVITY;
    let euler_bernoulli = q * LENGTH.powi(4) / (384.0 * d);
    let shear_factor = stat.abs() / euler_bernoulli;
    let (omega, added_fraction) = rayleigh(d / shear_factor);
    let expected_period = std::f64::consts::TAU / omega;
    let expected_zeta = omega * DT / 4.0 * added_fraction;
    println!(
        "mean {mean:.5e} m vs static {stat:.5e} m ({:+.3} %); period {:.3} ms vs Rayleigh {:.3} \
         ms ({:+.2} %); damping ratio {zeta:.4} vs {expected_zeta:.4} ({:+.1} %); M_a/(M_s+M_a) \
         {added_fraction:.3}; iterations per step {:.2}",
        100.0 * mean_error,
        1e3 * period,
        1e3 * expected_period,
        100.0 * (period / expected_period - 1.0),
        100.0 * (zeta / expected_zeta - 1.0),
        column(&steps, "iterations").iter().sum::<f64>() / steps.len() as f64
    );
    assert!(
        mean_error.abs() < 3e-3,
        "mean deflection {mean:.5e} m differs from the static answer {stat:.5e} m by {:+.3} %",
        100.0 * mean_error
    );
    assert!(
        (period / expected_period - 1.0).abs() < 0.02,
        "wet period {period:.5} s vs the Rayleigh estimate {expected_period:.5} s"
    );
    assert!(
        (zeta / expected_zeta - 1.0).abs() < 0.1,
        "damping ratio {zeta:.4} vs the backward-difference estimate {expected_zeta:.4}"
    );
}

#[test]
fn killing_the_python_fluid_stops_the_rust_processes_within_3_s() {
    let _guard = serial();
    let before = shm_entries();
    let (run_id, out, mut processes) = start("extf-kill", 1000.0);
    if !wait_for_steps(&mut processes, &out, 20, Duration::from_secs(60)) {
        let outcomes = wait_all(&mut processes, Duration::from_secs(5));
        panic!("the run did not get going\n{}", logs(&outcomes));
    }
    let pid = processes[1].child.id().to_string();
    let status = std::process::Command::new("kill")
        .args(["-KILL", &pid])
        .status()
        .expect("kill");
    assert!(status.success());
    let outcomes = wait_all(&mut processes, Duration::from_secs(10));
    let all = logs(&outcomes);
    for o in outcomes.iter().filter(|o| o.name != "fluid") {
        assert_stopped_naming(o, "fluid", 0.0..3.0, &all);
        println!("{} exited {:.2} s after the kill", o.name, o.exited_after);
    }
    // The steps accepted before the kill are on disk.
    let rows = read_csv(&out.join("probes.csv"));
    assert!(rows.len() >= 20, "probes.csv kept {} rows", rows.len());
    assert_no_stale_resources(&run_id, &before);
}
