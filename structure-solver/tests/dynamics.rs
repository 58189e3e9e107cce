//! Free vibration of the paper's plate: natural frequency, energy conservation at α = 0,
//! numerical damping of Newmark with the HHT parameters and of true HHT-α.

mod common;

use common::*;
use nalgebra::{DMatrix, DVector};
use structure_solver::{BeamModel, Parameters, State, TimeStepper};

struct Run {
    model: BeamModel<2>,
    stepper: TimeStepper,
}

fn plate_run(elements: usize, overrides: &[&str]) -> Run {
    let scene = scene(&plate_text(elements), overrides);
    let structure = scene.structure().unwrap();
    let model = BeamModel::<2>::from_scene(structure, &scene.scene).unwrap();
    let stepper = TimeStepper::new(Parameters::from_scene(structure), model.dofs());
    Run { model, stepper }
}

impl Run {
    /// Integrates `steps` steps of `dt` without load from (δ⁰, v⁰), calling `visit` on each state.
    fn free_vibration(
        &mut self,
        displacement: Vec<f64>,
        velocity: Vec<f64>,
        dt: f64,
        steps: usize,
        mut visit: impl FnMut(&State),
    ) {
        let zero = vec![0.0; self.model.dofs()];
        let mut state = self
            .stepper
            .initial_state(&self.model, displacement, velocity, &zero)
            .unwrap();
        let mut next = state.clone();
        visit(&state);
        for n in 1..=steps {
            let report = self
                .stepper
                .step(&self.model, &state, &zero, dt, n as f64 * dt, &mut next)
                .unwrap();
            assert!(
                report.iterations <= 2,
                "linear element: {} Newton iterations",
                report.iterations
            );
            std::mem::swap(&mut state, &mut next);
            visit(&state);
        }
    }

    fn energy(&self, state: &State) -> f64 {
        self.model.strain_energy(&state.displacement) + self.model.kinetic_energy(&state.velocity)
    }
}

#[test]
fn first_natural_frequency_of_the_clamped_plate_matches_timoshenko_theory_within_1_percent() {
    let mut run = plate_run(20, &[]);
    let initial = run
        .stepper
        .static_solution(&run.model, &run.model.applied_load)
        .unwrap();
    let probe = run.model.probes[0].dof;
    let dt = 2e-5;
    let mut series = Vec::new();
    run.free_vibration(initial, vec![0.0; run.model.dofs()], dt, 5000, |s| {
        series.push((s.time, s.displacement[probe]))
    });
    // Upward zero crossings, linearly interpolated.
    let crossings: Vec<f64> = series
        .windows(2)
        .filter(|w| w[0].1 < 0.0 && w[1].1 >= 0.0)
        .map(|w| w[0].0 + (w[1].0 - w[0].0) * (-w[0].1) / (w[1].1 - w[0].1))
        .collect();
    let periods = (crossings.len() - 1) as f64;
    let measured = periods / (crossings.last().unwrap() - crossings[0]);

    let ei = plate_bending_stiffness();
    let rho_a = DENSITY * THICKNESS;
    let rho_i = DENSITY * THICKNESS.powi(3) / 12.0;
    let timoshenko =
        timoshenko_clamped_frequency(LENGTH, ei, plate_shear_stiffness(), rho_a, rho_i);
    let euler = euler_clamped_frequency(LENGTH, ei, rho_a);
    println!(
        "first frequency: FE {measured:.2} Hz, Timoshenko {timoshenko:.2} Hz, Euler-Bernoulli {euler:.2} Hz"
    );
    assert!(
        (euler - 273.3).abs() < 0.5,
        "the paper's dry frequency ≈ 273 Hz, got {euler}"
    );
    assert!(timoshenko < euler && timoshenko > 0.95 * euler);
    assert!(
        relative_error(measured, timoshenko) < 0.01,
        "FE {measured} Hz vs Timoshenko {timoshenko} Hz"
    );
}

#[test]
fn trapezoidal_rule_alpha_zero_conserves_energy_over_1000_steps() {
    for scheme in ["newmark", "hht"] {
        for mass in ["consistent", "lumped"] {
            let set_scheme = format!("structure.integrator=\"{scheme}\"");
            let set_mass = format!("structure.mass=\"{mass}\"");
            let mut run = plate_run(20, &[&set_scheme, &set_mass]);
            let displacement = run
                .stepper
                .static_solution(&run.model, &run.model.applied_load)
                .unwrap();
            // Some velocity in every free DOF, to excite high modes too.
            let mut velocity: Vec<f64> = (0..run.model.dofs())
                .map(|i| ((i * 7919) % 13) as f64 * 1e-4 - 6e-4)
                .collect();
            run.model.zero_constrained(&mut velocity);
            let mut energies = Vec::new();
            let mut states = Vec::new();
            run.free_vibration(displacement, velocity, 5e-4, 1000, |s| {
                states.push(s.clone())
            });
            for s in &states {
                energies.push(run.energy(s));
            }
            let e0 = energies[0];
            let drift = energies.iter().map(|e| (e - e0).abs()).fold(0.0, f64::max) / e0;
            assert!(
                drift < 1e-9,
                "{scheme}/{mass}: relative energy drift {drift:e}"
            );
        }
    }
}

/// Modal decomposition of the lumped-mass model (M diagonal): K φ = ω² M φ, φᵀ M φ = 1.
fn modes(model: &BeamModel<2>) -> (Vec<usize>, Vec<f64>, DMatrix<f64>) {
    let free: Vec<usize> = (0..model.dofs())
        .filter(|&i| !model.constrained[i])
        .collect();
    let n = free.len();
    let mut k = DMatrix::zeros(n, n);
    let mut m = vec![0.0; n];
    let mut unit = vec![0.0; model.dofs()];
    let mut column = vec![0.0; model.dofs()];
    for (j, &dof) in free.iter().enumerate() {
        unit[dof] = 1.0;
        model.stiffness_times(&unit, &mut column);
        for (i, &row) in free.iter().enumerate() {
            k[(i, j)] = column[row];
        }
        model.mass_times(&unit, &mut column);
        m[j] = column[dof];
        unit[dof] = 0.0;
    }
    let scaled = DMatrix::from_fn(n, n, |i, j| k[(i, j)] / (m[i] * m[j]).sqrt());
    let eigen = scaled.symmetric_eigen();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let omegas = order.iter().map(|&i| eigen.eigenvalues[i].sqrt()).collect();
    let shapes = DMatrix::from_fn(n, n, |i, j| eigen.eigenvectors[(i, order[j])] / m[i].sqrt());
    (free, omegas, shapes)
}

/// Modal coordinate q = φᵀ M u of a global vector.
fn modal(model: &BeamModel<2>, free: &[usize], shape: &DVector<f64>, u: &[f64]) -> f64 {
    let mut mu = vec![0.0; model.dofs()];
    model.mass_times(u, &mut mu);
    free.iter()
        .enumerate()
        .map(|(i, &dof)| shape[i] * mu[dof])
        .sum()
}

fn mode_run(
    run: &mut Run,
    free: &[usize],
    shape: &DVector<f64>,
    dt: f64,
    steps: usize,
) -> Vec<f64> {
    let mut u0 = vec![0.0; run.model.dofs()];
    for (i, &dof) in free.iter().enumerate() {
        u0[dof] = shape[i];
    }
    let mut q = Vec::new();
    let model = run.model.clone();
    run.free_vibration(u0, vec![0.0; model.dofs()], dt, steps, |s| {
        q.push(modal(&model, free, shape, &s.displacement))
    });
    q
}

#[test]
fn newmark_with_hht_parameters_follows_its_amplification_and_damps_high_modes() {
    let alpha: f64 = -0.1;
    let dt = 5e-4;
    let set = format!("structure.alpha={alpha}");
    let mut run = plate_run(8, &[&set, "structure.mass=\"lumped\""]);
    let (free, omegas, shapes) = modes(&run.model);
    let (beta, gamma) = ((1.0 - alpha).powi(2) / 4.0, 0.5 - alpha);
    let rho_infinity = (1.0 + alpha) / (1.0 - alpha);
    for j in [0, free.len() / 2, free.len() - 1] {
        let big_omega = omegas[j] * dt;
        // Newmark on q̈ + ω²q = 0: q_{k+1} − 2A₁ q_k + A₂ q_{k−1} = 0 with
        // A₁ = 1 − Ω²(γ + ½)/(2(1 + βΩ²)), A₂ = 1 − Ω²(γ − ½)/(1 + βΩ²).
        let d = 1.0 + beta * big_omega * big_omega;
        let a1 = 1.0 - big_omega * big_omega * (gamma + 0.5) / (2.0 * d);
        let a2 = 1.0 - big_omega * big_omega * (gamma - 0.5) / d;
        let q = mode_run(&mut run, &free, &shapes.column(j).into_owned(), dt, 60);
        let scale = q.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        for k in 1..q.len() - 1 {
            let residual = q[k + 1] - 2.0 * a1 * q[k] + a2 * q[k - 1];
            assert!(
                residual.abs() < 1e-9 * scale,
                "mode {j} (Ω = {big_omega:.3}) step {k}: recurrence residual {residual:e}"
            );
        }
        assert!(a2 < 1.0, "α < 0 must damp (A₂ = {a2})");
        println!(
            "mode {j}: Ω = {big_omega:.3}, spectral radius {:.4}",
            a2.sqrt()
        );
        if j == free.len() - 1 {
            assert!(big_omega > 50.0);
            assert!(
                (a2.sqrt() - rho_infinity).abs() < 1e-3,
                "ρ(Ω_max) = {} vs ρ∞ = {rho_infinity}",
                a2.sqrt()
            );
            assert!(
                q[60].abs() < 1e-4 * q[0].abs(),
                "highest mode after 60 steps: {}",
                q[60] / q[0]
            );
        }
    }
}

#[test]
fn true_hht_alpha_damps_high_modes_and_keeps_low_modes_better_than_newmark() {
    let alpha: f64 = -0.2;
    let rho_infinity = (1.0 + alpha) / (1.0 - alpha);
    let set = format!("structure.alpha={alpha}");
    let mut hht = plate_run(
        8,
        &[
            &set,
            "structure.mass=\"lumped\"",
            "structure.integrator=\"hht\"",
        ],
    );
    let mut newmark = plate_run(8, &[&set, "structure.mass=\"lumped\""]);
    let (free, omegas, shapes) = modes(&hht.model);
    // Algorithmic damping ratio of the lowest mode, ξ = −ln(A_end/A_0)/(2π periods), at two
    // step sizes: Newmark with γ = ½ − α is first-order dissipative, ξ ≈ (γ − ½)Ω/2, while
    // HHT-α is second-order accurate and its ξ grows as Ω³.
    let low = shapes.column(0).into_owned();
    let damping = |run: &mut Run, big_omega: f64| {
        let dt = big_omega / omegas[0];
        let per_period = (2.0 * std::f64::consts::PI / big_omega).ceil() as usize;
        let q = mode_run(run, &free, &low, dt, 20 * per_period);
        let last = q[q.len() - per_period - 2..]
            .iter()
            .fold(0.0_f64, |m, v| m.max(v.abs()));
        -(last / q[0].abs()).ln() / (2.0 * std::f64::consts::PI * 20.0)
    };
    let (hht_coarse, hht_fine) = (damping(&mut hht, 0.4), damping(&mut hht, 0.2));
    let (newmark_coarse, newmark_fine) = (damping(&mut newmark, 0.4), damping(&mut newmark, 0.2));
    println!(
        "damping ratio at Ω = 0.4, 0.2: HHT {hht_coarse:.3e}, {hht_fine:.3e}; Newmark {newmark_coarse:.3e}, {newmark_fine:.3e}"
    );
    assert!(
        relative_error(newmark_fine, -alpha * 0.2 / 2.0) < 0.1,
        "Newmark ξ {newmark_fine} vs (γ − ½)Ω/2"
    );
    assert!(
        (1.7..2.3).contains(&(newmark_coarse / newmark_fine)),
        "Newmark ξ ratio {}",
        newmark_coarse / newmark_fine
    );
    assert!(
        (6.0..10.0).contains(&(hht_coarse / hht_fine)),
        "HHT ξ ratio {}",
        hht_coarse / hht_fine
    );
    assert!(hht_fine > 0.0 && hht_fine < 0.05 * newmark_fine);
    // Highest mode: per-step decay → ρ∞ = (1 + α)/(1 − α). At Ω ≫ 1 the two principal roots
    // nearly coincide, so the amplitude goes as (c₀ + c₁k) ρ^k: fit the rate between windows
    // far apart to keep the k-factor small.
    let dt = 2e-3;
    let high = shapes.column(free.len() - 1).into_owned();
    assert!(omegas[free.len() - 1] * dt > 100.0);
    let q = mode_run(&mut hht, &free, &high, dt, 200);
    let window =
        |range: std::ops::Range<usize>| q[range].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    // Windows at k ≈ 105 and 155: the k-factor biases the rate by ln(155/105)/50 ≈ 0.8 %.
    let rate = (window(150..160).ln() - window(100..110).ln()) / 50.0;
    let measured = rate.exp();
    println!("highest mode: measured per-step decay {measured:.4}, ρ∞ = {rho_infinity:.4}");
    assert!(
        relative_error(measured, rho_infinity) < 0.015,
        "{measured} vs {rho_infinity}"
    );
}

#[test]
fn unreachable_newton_tolerance_and_non_finite_loads_are_errors_naming_the_step() {
    use structure_solver::StructureError;
    let mut run = plate_run(
        4,
        &[
            "structure.newton.tolerance=1e-300",
            "structure.newton.max_iterations=3",
        ],
    );
    let load = run.model.applied_load.clone();
    let start = run
        .stepper
        .initial_state(
            &run.model,
            vec![0.0; run.model.dofs()],
            vec![0.0; run.model.dofs()],
            &load,
        )
        .unwrap();
    let mut next = start.clone();
    match run
        .stepper
        .step(&run.model, &start, &load, 5e-4, 5e-4, &mut next)
    {
        Err(StructureError::NewtonNotConverged {
            step: 1,
            iterations: 3,
            residual,
            ..
        }) => assert!(residual < 1e-12),
        other => panic!("expected non-convergence at step 1, got {other:?}"),
    }
    let mut bad = load.clone();
    bad[4] = f64::NAN;
    match run
        .stepper
        .step(&run.model, &start, &bad, 5e-4, 5e-4, &mut next)
    {
        Err(StructureError::NonFinite { step: 1, .. }) => {}
        other => panic!("expected a non-finite error, got {other:?}"),
    }
}
