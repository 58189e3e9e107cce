//! The real coupler, over iceoryx2, against the linear added-mass model (tests/src/model.rs)
//! whose iteration counts follow in closed form: with one added-mass ratio
//! μ = A / (m + k Δt²), plain Gauss–Seidel multiplies the residual by −μ per iteration,
//! constant relaxation by 1 − ω(1 + μ), and Aitken finds the root after two updates.
//! Every test checks each step's iteration count and convergence flag from `coupling.csv`.

use fsi_tests::harness::{ModelRun, column};

/// Model defaults (model binaries and tests/scenes/added-mass.toml): A = 5 kg, m = 1 kg,
/// k = 1000 N/m, Δt = 1 ms, ε = 1e-3, 100 steps.
const ADDED_MASS: f64 = 5.0;
const MASS: f64 = 1.0;
const STIFFNESS: f64 = 1000.0;
const DT: f64 = 1e-3;
const EPSILON: f64 = 1e-3;
const STEPS: usize = 100;

fn mu() -> f64 {
    ADDED_MASS / (MASS + STIFFNESS * DT * DT)
}

/// Iterations until ρ^{l−1} < ε (the first residual is iteration 1).
fn iterations_for_rate(rho: f64, epsilon: f64) -> u32 {
    let mut l = 1;
    while rho.powi(l as i32 - 1) >= epsilon {
        l += 1;
    }
    l
}

fn ints(rows: &[std::collections::HashMap<String, String>], name: &str) -> Vec<u32> {
    column(rows, name).into_iter().map(|v| v as u32).collect()
}

#[test]
fn aitken_converges_in_three_iterations_in_each_of_100_steps() {
    let run = ModelRun::new(&[]).run("aitken");
    assert!(run.all_succeeded(), "{}", run.logs());
    let steps = run.steps();
    assert_eq!(steps.len(), STEPS);
    assert!(
        ints(&steps, "iterations").iter().all(|&n| n == 3),
        "{:?}",
        ints(&steps, "iterations")
    );
    assert!(ints(&steps, "converged").iter().all(|&c| c == 1));
    // The secant step recovers ω = 1/(1 + μ) exactly.
    for omega in column(&steps, "omega_last") {
        assert!((omega - 1.0 / (1.0 + mu())).abs() < 1e-9, "ω = {omega}");
    }
    let summary = std::fs::read_to_string(run.out.join("summary.json")).unwrap();
    assert!(summary.contains("\"converged_steps\": 100"), "{summary}");
}

#[test]
fn constant_relaxation_below_its_bound_contracts_at_the_predicted_rate() {
    let omega = 0.12;
    let rho = (1.0 - omega * (1.0 + mu())).abs();
    assert!(omega < 2.0 / (1.0 + mu()));
    let run = ModelRun::new(&[
        "coupling.accelerator.kind=\"constant\"",
        "coupling.accelerator.omega=0.12",
    ])
    .run("constant");
    assert!(run.all_succeeded(), "{}", run.logs());
    let expected = iterations_for_rate(rho, EPSILON);
    assert_eq!(expected, 7);
    let steps = run.steps();
    assert_eq!(steps.len(), STEPS);
    assert!(
        ints(&steps, "iterations").iter().all(|&n| n == expected),
        "{:?}",
        ints(&steps, "iterations")
    );
    // Residual ratio of successive iterations equals |1 − ω(1 + μ)|.
    let rows = run.iterations();
    let residual = column(&rows, "residual");
    let iteration = ints(&rows, "iteration");
    for i in 1..rows.len() {
        if iteration[i] > 1 {
            assert!(
                (residual[i] / residual[i - 1] - rho).abs() < 1e-9,
                "row {i}"
            );
        }
    }
}

#[test]
fn constant_relaxation_above_its_bound_diverges_and_fails_the_step() {
    // 2/(1 + μ) ≈ 0.334 < 0.4: the error grows by |1 − 0.4(1 + μ)| ≈ 1.40 per iteration.
    let run = ModelRun::new(&[
        "coupling.accelerator.kind=\"constant\"",
        "coupling.accelerator.omega=0.4",
        "coupling.max_iterations=30",
    ])
    .run("constant-unstable");
    assert!(
        !run.coupler.success() && !run.fluid.success() && !run.structure.success(),
        "{}",
        run.logs()
    );
    assert!(
        run.coupler
            .log
            .contains("step 1 did not converge in 30 iterations"),
        "{}",
        run.coupler.log
    );
    let rows = run.iterations();
    let residual = column(&rows, "residual");
    let rho = (1.0 - 0.4 * (1.0 + mu())).abs();
    assert!((residual[29] / residual[28] - rho).abs() < 1e-6);
    let steps = run.steps();
    assert_eq!(steps.len(), 1);
    assert_eq!(ints(&steps, "converged"), vec![0]);
}

#[test]
fn plain_gauss_seidel_amplifies_the_residual_by_the_added_mass_ratio() {
    let run = ModelRun::new(&[
        "coupling.accelerator.kind=\"none\"",
        "coupling.max_iterations=12",
    ])
    .run("plain");
    assert!(!run.coupler.success(), "{}", run.logs());
    assert!(
        run.coupler
            .log
            .contains("step 1 did not converge in 12 iterations"),
        "{}",
        run.coupler.log
    );
    let residual = column(&run.iterations(), "residual");
    assert_eq!(residual.len(), 12, "{residual:?}");
    for w in residual.windows(2) {
        assert!((w[1] / w[0] - mu()).abs() < 1e-6 * mu(), "{residual:?}");
    }
}

#[test]
fn css_diverges_and_reports_the_step() {
    let run = ModelRun::new(&[
        "coupling.scheme=\"explicit\"",
        "coupling.velocity_limit=1.0",
    ])
    .run("css");
    assert!(
        !run.coupler.success() && !run.fluid.success() && !run.structure.success(),
        "{}",
        run.logs()
    );
    assert!(
        run.coupler.log.contains("diverged at step"),
        "{}",
        run.coupler.log
    );
    let steps = run.steps();
    assert!(
        steps.len() < 20,
        "CSS ran {} steps before the limit",
        steps.len()
    );
    assert!(ints(&steps, "iterations").iter().all(|&n| n == 1));
    // One pass per step amplifies the interface error by about μ per step.
    let first = column(&steps, "residual_first");
    let n = first.len();
    assert!(n >= 3);
    let growth = first[n - 1] / first[n - 2];
    assert!(
        (growth - mu()).abs() < 0.1 * mu(),
        "growth {growth} vs μ {}",
        mu()
    );
}

#[test]
fn min_iterations_are_honoured() {
    let run = ModelRun::new(&["coupling.min_iterations=5"]).run("min-iterations");
    assert!(run.all_succeeded(), "{}", run.logs());
    let steps = run.steps();
    assert!(ints(&steps, "iterations").iter().all(|&n| n == 5));
    assert!(ints(&steps, "converged").iter().all(|&c| c == 1));
}

#[test]
fn max_iterations_with_continue_accepts_unconverged_steps_with_a_warning() {
    let run = ModelRun::new(&[
        "coupling.accelerator.kind=\"constant\"",
        "coupling.accelerator.omega=0.12",
        "coupling.max_iterations=4",
        "coupling.on_max_iterations=\"continue\"",
    ])
    .run("max-continue");
    assert!(run.all_succeeded(), "{}", run.logs());
    let steps = run.steps();
    assert_eq!(steps.len(), STEPS);
    assert!(ints(&steps, "iterations").iter().all(|&n| n == 4));
    assert!(ints(&steps, "converged").iter().all(|&c| c == 0));
    assert!(run.coupler.log.contains("accepted without convergence"));
    let summary = std::fs::read_to_string(run.out.join("summary.json")).unwrap();
    assert!(summary.contains("\"converged_steps\": 0"), "{summary}");
}

#[test]
fn max_iterations_with_fail_stops_at_the_first_step() {
    let run = ModelRun::new(&[
        "coupling.accelerator.kind=\"constant\"",
        "coupling.accelerator.omega=0.12",
        "coupling.max_iterations=4",
    ])
    .run("max-fail");
    assert!(
        !run.coupler.success() && !run.fluid.success() && !run.structure.success(),
        "{}",
        run.logs()
    );
    assert!(
        run.coupler
            .log
            .contains("step 1 did not converge in 4 iterations: residual"),
        "{}",
        run.coupler.log
    );
    assert!(run.fluid.log.contains("NotConverged"), "{}", run.fluid.log);
    let summary = std::fs::read_to_string(run.out.join("summary.json")).unwrap();
    assert!(summary.contains("\"status\": \"failed\""), "{summary}");
}

/// Expected count when the relative test (ε) and an absolute RMS test are combined, from
/// each step's first residual (as logged) and the contraction rate ρ.
fn combined_counts(
    first_norms: &[f64],
    rho: f64,
    absolute: f64,
    components: f64,
    all: bool,
) -> Vec<u32> {
    first_norms
        .iter()
        .map(|first| {
            let rms1 = first / components.sqrt();
            let mut l = 1u32;
            loop {
                let factor = rho.powi(l as i32 - 1);
                let relative_met = factor < EPSILON;
                let absolute_met = rms1 * factor < absolute;
                if (all && relative_met && absolute_met) || (!all && (relative_met || absolute_met))
                {
                    return l;
                }
                l += 1;
            }
        })
        .collect()
}

#[test]
fn relative_and_absolute_measures_combine_with_any_and_all() {
    let omega = 0.12;
    let rho = (1.0 - omega * (1.0 + mu())).abs();
    let components = 100.0; // 50 particles × 2 components
    // The first residual's RMS is ≈ 1e-3 m/s: an absolute limit of 1e-5 is met before the
    // relative one (5 iterations against 7), 1e-7 after it (9 iterations).
    for (require, all, absolute) in [("any", false, 1e-5), ("all", true, 1e-7)] {
        let run = ModelRun::new(&[
            "coupling.accelerator.kind=\"constant\"",
            "coupling.accelerator.omega=0.12",
            &format!("coupling.convergence.absolute={absolute:e}"),
            &format!("coupling.convergence.require=\"{require}\""),
        ])
        .run(&format!("measure-{require}"));
        assert!(run.all_succeeded(), "{}", run.logs());
        let steps = run.steps();
        let expected = combined_counts(
            &column(&steps, "residual_first"),
            rho,
            absolute,
            components,
            all,
        );
        assert_eq!(ints(&steps, "iterations"), expected, "require = {require}");
        let relative_only = iterations_for_rate(rho, EPSILON);
        if all {
            assert!(
                expected.iter().all(|&n| n >= relative_only)
                    && expected.iter().any(|&n| n > relative_only)
            );
        } else {
            assert!(
                expected.iter().all(|&n| n <= relative_only)
                    && expected.iter().any(|&n| n < relative_only)
            );
        }
    }
}

#[test]
fn aitken_needs_fewer_iterations_than_a_safe_constant_on_a_spread_of_added_masses() {
    // μ from 2 to 8 over the components: constant ω must stay below 2/(1 + 8) ≈ 0.22.
    let spread = ["--added-mass-min", "2", "--added-mass-max", "8"];
    let aitken = ModelRun::new(&[]).fluid(&spread).run("spread-aitken");
    let constant = ModelRun::new(&[
        "coupling.accelerator.kind=\"constant\"",
        "coupling.accelerator.omega=0.2",
    ])
    .fluid(&spread)
    .run("spread-constant");
    for run in [&aitken, &constant] {
        assert!(run.all_succeeded(), "{}", run.logs());
        assert!(ints(&run.steps(), "converged").iter().all(|&c| c == 1));
    }
    let mean = |run: &fsi_tests::harness::Finished| {
        let n = ints(&run.steps(), "iterations");
        n.iter().sum::<u32>() as f64 / n.len() as f64
    };
    let (a, c) = (mean(&aitken), mean(&constant));
    assert!(a < c, "Aitken {a} vs constant {c} iterations per step");
    assert!(
        a > 3.0,
        "a spread spectrum needs more than the 3 iterations of one μ (got {a})"
    );
}

/// On a spread of 100 distinct added-mass ratios (1 + μ from 3 to 9) IQN-ILS without reuse is
/// about as fast as Aitken (measured 8.9 against 8.0 iterations per step): for a linear
/// problem it is GMRES on a well-conditioned operator, which Aitken's secant step already
/// handles well. Reusing the columns of past steps is what pays, since the inverse Jacobian
/// barely changes from step to step (measured 4.7). The bound of 10 leaves one iteration of
/// margin over the measured maximum.
#[test]
fn iqn_ils_converges_and_reusing_past_steps_cuts_the_iterations() {
    let spread = ["--added-mass-min", "2", "--added-mass-max", "8"];
    let aitken = ModelRun::new(&[]).fluid(&spread).run("iqn-aitken");
    let iqn = ModelRun::new(&["coupling.accelerator.kind=\"iqn-ils\""])
        .fluid(&spread)
        .run("iqn");
    let reuse = ModelRun::new(&[
        "coupling.accelerator.kind=\"iqn-ils\"",
        "coupling.accelerator.reuse_steps=2",
    ])
    .fluid(&spread)
    .run("iqn-reuse");
    let mean = |run: &fsi_tests::harness::Finished| {
        assert!(run.all_succeeded(), "{}", run.logs());
        let steps = run.steps();
        assert_eq!(steps.len(), STEPS);
        assert!(ints(&steps, "converged").iter().all(|&c| c == 1));
        let n = ints(&steps, "iterations");
        n.iter().sum::<u32>() as f64 / n.len() as f64
    };
    let (a, q, r) = (mean(&aitken), mean(&iqn), mean(&reuse));
    let max_iqn = ints(&iqn.steps(), "iterations").into_iter().max().unwrap();
    assert!(max_iqn <= 10, "IQN-ILS took {max_iqn} iterations in a step");
    assert!(
        r < 0.7 * a && r < 0.7 * q,
        "IQN-ILS reusing 2 steps {r}, without {q}, Aitken {a}"
    );
}

/// The coupler's stability probe (coupler/src/stability.rs) measures the model's added-mass
/// ratio: with one μ = A/(m + kΔt²) the interface map is −μ I and Arnoldi finds it exactly;
/// on the spread μ ∈ [2, 8]/(1 + kΔt²/m) its Ritz value of largest modulus lies within 3 %
/// below the top of the spectrum (measured 7.817 against 7.992 with 6 probe vectors). The
/// probe's exchanges come before the step's own iterations and change no count: with one μ
/// the first probe direction is already an eigenvector, so Arnoldi stops after it (one
/// exchange at the predictor and one probe).
#[test]
fn the_stability_probe_measures_the_added_mass_ratio() {
    let one = ModelRun::new(&[]).run("probe-one");
    assert!(one.all_succeeded(), "{}", one.logs());
    let report = fsi_tests::harness::stability(&one.out);
    let amplification = report["amplification"].as_f64().unwrap();
    assert!(
        (amplification / mu() - 1.0).abs() < 1e-9,
        "{amplification} against μ = {}",
        mu()
    );
    assert_eq!(report["probe_iterations"].as_u64(), Some(2));
    let limit = report["constant_relaxation_limit"].as_f64().unwrap();
    assert!((limit - 2.0 / (1.0 + mu())).abs() < 1e-9, "{limit}");
    assert_eq!(report["css_can_be_stable"].as_bool(), Some(false));
    assert!(ints(&one.steps(), "iterations").iter().all(|&n| n == 3));

    let spread = ModelRun::new(&[])
        .fluid(&["--added-mass-min", "2", "--added-mass-max", "8"])
        .run("probe-spread");
    assert!(spread.all_succeeded(), "{}", spread.logs());
    let top = 8.0 / (MASS + STIFFNESS * DT * DT);
    let measured = fsi_tests::harness::stability(&spread.out)["amplification"]
        .as_f64()
        .unwrap();
    assert!(
        measured <= top * (1.0 + 1e-9) && measured > 0.97 * top,
        "{measured} against the spectrum's top {top}"
    );

    // A light added mass (μ = 0.5): CSS is not ruled out, and indeed stays bounded.
    let light = ModelRun::new(&["coupling.scheme=\"explicit\""])
        .fluid(&["--added-mass-min", "0.5"])
        .run("probe-light");
    assert!(light.all_succeeded(), "{}", light.logs());
    let report = fsi_tests::harness::stability(&light.out);
    assert_eq!(
        report["css_can_be_stable"].as_bool(),
        Some(true),
        "{report}"
    );
}
