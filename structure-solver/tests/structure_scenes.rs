//! The structure-only scenes `scenes/cantilever.toml` and `scenes/clamped-beam.toml`, run
//! by the executable (`structure-solver --standalone`) and checked against closed forms.
//!
//! The test builds nothing itself: Cargo builds the package's binary before its
//! integration tests, and `CARGO_BIN_EXE_structure-solver` is that binary (with
//! `cargo test --release`, as `scripts/test` runs it, `target/release/structure-solver`).
//! Every expected value is computed from the scene file's own parameters (read with the
//! protocol crate's scene parser), so a wrong load sign or magnitude, material constant or
//! mass in the solver shows up as a failure.

use protocol::scene::Scene;
use protocol::scene::structure::{Beam, Structure, Support};
use std::collections::HashMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// Repository root (the parent of this package's manifest directory).
fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// An output directory under `target/<profile>/test-runs`, removed at the end of a passing
/// test and kept (for inspection) after a failing one.
struct OutputDir(PathBuf);

impl OutputDir {
    fn new(name: &str) -> Self {
        let binary = Path::new(env!("CARGO_BIN_EXE_structure-solver"));
        let dir = binary
            .parent()
            .expect("target/<profile>")
            .join("test-runs")
            .join(format!("structure-scenes-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create output directory");
        Self(dir)
    }
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        } else {
            eprintln!("outputs kept in {}", self.0.display());
        }
    }
}

/// The outputs of one standalone run.
struct Run {
    scene: Scene,
    /// `probes.csv`: the time column and one column per probe.
    time: Vec<f64>,
    probes: HashMap<String, Vec<f64>>,
    /// `structure-summary.json`.
    summary: serde_json::Value,
    _out: OutputDir,
}

impl Run {
    fn probe(&self, name: &str) -> &[f64] {
        self.probes
            .get(name)
            .unwrap_or_else(|| panic!("probes.csv has no column `{name}`"))
    }

    fn summary_number(&self, key: &str) -> f64 {
        self.summary[key]
            .as_f64()
            .unwrap_or_else(|| panic!("structure-summary.json has no number `{key}`"))
    }
}

/// Runs `structure-solver --standalone --scene scenes/<name>.toml --out <dir>` from the
/// repository root and reads its outputs.
fn run_scene(name: &str) -> Run {
    let root = repo_root();
    let relative = format!("scenes/{name}.toml");
    let scene = Scene::load(&root.join(&relative), &[]).unwrap_or_else(|e| panic!("{e}"));
    let out = OutputDir::new(name);
    let start = Instant::now();
    let output = Command::new(env!("CARGO_BIN_EXE_structure-solver"))
        .current_dir(&root)
        .args(["--standalone", "--scene", &relative, "--out"])
        .arg(&out.0)
        .env("RUST_LOG", "warn")
        .output()
        .expect("start structure-solver");
    let seconds = start.elapsed().as_secs_f64();
    assert!(
        output.status.success(),
        "structure-solver on {relative} failed ({}):\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    eprintln!("{relative}: standalone run took {seconds:.3} s");

    let mut reader = csv::Reader::from_path(out.0.join("probes.csv")).expect("probes.csv");
    let header: Vec<String> = reader
        .headers()
        .expect("probes.csv header")
        .iter()
        .map(String::from)
        .collect();
    assert_eq!(header[0], "time", "first column of probes.csv");
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); header.len()];
    for (number, record) in reader.records().enumerate() {
        let record = record.unwrap_or_else(|e| panic!("probes.csv row {}: {e}", number + 2));
        let values: Vec<f64> = record
            .iter()
            .map(|v| {
                v.parse()
                    .unwrap_or_else(|e| panic!("probes.csv row {}: `{v}`: {e}", number + 2))
            })
            .collect();
        assert_eq!(values.len(), header.len(), "probes.csv row {}", number + 2);
        for (column, value) in columns.iter_mut().zip(values) {
            column.push(value);
        }
    }
    let steps = scene.time.steps() as usize;
    assert_eq!(columns[0].len(), steps, "one probes.csv row per step");
    let time = columns.remove(0);
    let probes = header[1..]
        .iter()
        .map(|name| name.to_string())
        .zip(columns)
        .collect();
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.0.join("structure-summary.json"))
            .expect("structure-summary.json"),
    )
    .expect("structure-summary.json is JSON");
    Run {
        scene,
        time,
        probes,
        summary,
        _out: out,
    }
}

/// Section and material constants of the scene's single 2D beam, as the solver defines
/// them: A = h·1 m, I = h³/12 (plate option off), G = E/(2(1+ν)), κ from the scene.
struct BeamConstants {
    length: f64,
    elements: f64,
    /// E I (N·m² per m depth).
    bending: f64,
    /// κ G A (N per m depth).
    shear: f64,
    /// ρ A (kg/m per m depth).
    mass_per_length: f64,
}

fn beam_constants(scene: &Scene) -> (BeamConstants, &Structure, &Beam) {
    assert_eq!(scene.scene.dimension, 2, "2D scene (per unit depth)");
    let structure = scene.structure().expect("[structure]");
    assert!(
        scene.fluid.is_none() && scene.coupling.is_none(),
        "structure only"
    );
    // The closed forms below are for a beam (E I, not the plate's D) with shear
    // flexibility, loaded only by the scene's explicit loads.
    assert!(!structure.plate, "closed forms use E I (plate = false)");
    assert!(!structure.shear_rigid, "closed forms include shear");
    assert!(
        !structure.macneal,
        "the discrete forms below assume macneal = false"
    );
    assert!(
        !structure.self_weight,
        "only the scene's explicit loads act"
    );
    assert_eq!(structure.beams.len(), 1, "one beam");
    let beam = &structure.beams[0];
    let m = structure.material;
    let length = beam
        .start
        .iter()
        .zip(&beam.end)
        .map(|(a, b)| (b - a).powi(2))
        .sum::<f64>()
        .sqrt();
    let area = beam.height;
    let second_moment = beam.height.powi(3) / 12.0;
    let shear_modulus = m.young / (2.0 * (1.0 + m.poisson));
    let constants = BeamConstants {
        length,
        elements: beam.elements as f64,
        bending: m.young * second_moment,
        shear: structure.shear_coefficient * shear_modulus * area,
        mass_per_length: m.density * area,
    };
    (constants, structure, beam)
}

/// Times where `w − level` crosses zero from below, linearly interpolated.
fn upward_crossings(time: &[f64], w: &[f64], level: f64) -> Vec<f64> {
    (1..w.len())
        .filter_map(|i| {
            let (a, b) = (w[i - 1] - level, w[i] - level);
            (a < 0.0 && b >= 0.0).then(|| time[i - 1] + (time[i] - time[i - 1]) * (-a / (b - a)))
        })
        .collect()
}

/// Piecewise-linear value of the series at `t` (inside its range).
fn interpolate(time: &[f64], w: &[f64], t: f64) -> f64 {
    let i = time.partition_point(|&x| x < t).clamp(1, time.len() - 1);
    let s = (t - time[i - 1]) / (time[i] - time[i - 1]);
    w[i - 1] + s * (w[i] - w[i - 1])
}

/// Time average of the piecewise-linear series over [t0, t1] (trapezoidal rule).
fn time_average(time: &[f64], w: &[f64], t0: f64, t1: f64) -> f64 {
    let mut points = vec![(t0, interpolate(time, w, t0))];
    points.extend(
        time.iter()
            .zip(w)
            .filter(|&(&t, _)| t > t0 && t < t1)
            .map(|(&t, &v)| (t, v)),
    );
    points.push((t1, interpolate(time, w, t1)));
    let integral: f64 = points
        .windows(2)
        .map(|p| 0.5 * (p[0].1 + p[1].1) * (p[1].0 - p[0].0))
        .sum();
    integral / (t1 - t0)
}

/// Whole periods of the oscillation of `w` about its mean: (mean over the whole periods,
/// period, number of periods). The mean is first taken over all samples, then over the
/// span between the first and last upward crossing of that level, and the crossings are
/// found again about the refined mean.
fn whole_periods(time: &[f64], w: &[f64]) -> (f64, f64, usize) {
    let mut level = w.iter().sum::<f64>() / w.len() as f64;
    for _ in 0..3 {
        let crossings = upward_crossings(time, w, level);
        assert!(crossings.len() >= 2, "no full period in the record");
        level = time_average(time, w, crossings[0], crossings[crossings.len() - 1]);
    }
    let crossings = upward_crossings(time, w, level);
    let periods = crossings.len() - 1;
    let period = (crossings[periods] - crossings[0]) / periods as f64;
    (level, period, periods)
}

fn relative_error(measured: f64, expected: f64) -> f64 {
    (measured - expected).abs() / expected.abs()
}

#[test]
fn cantilever_step_load_oscillates_about_the_timoshenko_static_deflection() {
    let run = run_scene("cantilever");
    let (c, structure, beam) = beam_constants(&run.scene);
    assert_eq!(beam.start_support, Support::Clamped);
    assert_eq!(beam.end_support, Support::Free);
    assert_eq!(structure.alpha, 0.0, "undamped: no numerical damping");
    assert!(beam.distributed_load.is_none());
    // The tip load P (N per m depth, signed: negative = down), from the scene.
    assert_eq!(beam.nodal_loads.len(), 1, "one tip load");
    let load = &beam.nodal_loads[0];
    assert_eq!(load.position, 1.0, "the load acts at the tip");
    assert!(load.moment.is_none());
    let force = load.force.as_deref().expect("tip force");
    assert_eq!(force[0], 0.0, "transverse load only");
    let p = force[1];
    let (l, n) = (c.length, c.elements);

    // Timoshenko cantilever under a tip load: w = P L³/(3EI) + P L/(κGA), θ = P L²/(2EI)
    // (shear adds no section rotation). Signs: a downward P bends the tip down (w < 0)
    // and turns the section clockwise (θ_z < 0).
    let bending_part = p * l.powi(3) / (3.0 * c.bending);
    let static_deflection = bending_part + p * l / c.shear;
    let static_rotation = p * l * l / (2.0 * c.bending);

    // The static answer of the summary (K δ = F of the assembled model). The one-point
    // shear rule stiffens the linear element by ℓ²/(12EI) in shear flexibility, which for
    // a tip load takes P L ℓ²/(12EI) = bending part × 1/(4N²) off the tip deflection
    // (0.06 % for N = 20); the rotation at the nodes is exact (the element's constant
    // curvature is the midpoint value of the linear moment). So the closed form holds to
    // 1/(4N²) + round-off, and the discrete form to round-off.
    let solver_static = run.summary_number("static_tip_deflection");
    let discrete = bending_part * (1.0 - 1.0 / (4.0 * n * n)) + p * l / c.shear;
    eprintln!(
        "cantilever static tip deflection: closed form {static_deflection:.6e} m, \
         solver {solver_static:.6e} m (discrete form {discrete:.6e} m)"
    );
    assert!(
        relative_error(solver_static, static_deflection) < 1.0 / (4.0 * n * n) + 1e-6,
        "static tip deflection {solver_static:e} m vs closed form {static_deflection:e} m"
    );
    assert!(
        relative_error(solver_static, discrete) < 1e-6,
        "static tip deflection {solver_static:e} m vs discrete form {discrete:e} m"
    );
    let solver_rotation = run.summary_number("static_tip_rotation");
    assert!(
        relative_error(solver_rotation, static_rotation) < 1e-6,
        "static tip rotation {solver_rotation:e} rad vs closed form {static_rotation:e} rad"
    );

    // The undamped response to a step load: w(t) = Σ_k w_k (1 − cos ω_k t) with all
    // modal static parts w_k of the tip load of the same sign, Σ w_k = w_static. Its mean
    // over whole periods of the first mode is w_static up to the residue of the higher
    // modes (≈ 3 % of w_static in modes whose frequencies are ≥ 6.3 ω₁; their average over
    // ≥ 5 periods of mode 1 is < 0.1 % of w_static). With the 0.06 % of the mesh, 1 % is a
    // safe bound that still fails for any error in the load, stiffness or support.
    let time = &run.time;
    let w = run.probe("tip_deflection");
    let (mean, period, periods) = whole_periods(time, w);
    assert!(
        periods >= 5,
        "only {periods} whole periods in the record (scene: 5–10)"
    );
    eprintln!(
        "cantilever dynamic mean tip deflection over {periods} periods: {mean:.6e} m \
         ({:+.3} % vs closed form)",
        100.0 * (mean / static_deflection - 1.0)
    );
    assert!(
        relative_error(mean, static_deflection) < 0.01,
        "mean tip deflection {mean:e} m vs static {static_deflection:e} m"
    );
    let theta = run.probe("tip_rotation");
    let (mean_rotation, _, _) = whole_periods(time, theta);
    eprintln!(
        "cantilever dynamic mean tip rotation: {mean_rotation:.6e} rad vs closed form \
         {static_rotation:.6e} rad"
    );
    assert!(
        relative_error(mean_rotation, static_rotation) < 0.01,
        "mean tip rotation {mean_rotation:e} rad vs static {static_rotation:e} rad"
    );

    // Dynamic amplification factor 2: the peak in the load direction is ≤ 2 w_static
    // (each mode peaks at 2 w_k; the trapezoidal rule keeps every modal amplitude), and
    // reaches ≥ 2 w₁ ≈ 1.94 w_static when mode 1 peaks (w₁/w_static = 0.97 for a
    // cantilever under a tip load). So the ratio lies in [1.94, 2]: 2 within 3 %. The
    // opposite extreme is the start position, 0, within the same 3 % of w_static.
    let toward = |v: f64| v * p.signum();
    let peak = w.iter().map(|&v| toward(v)).fold(f64::MIN, f64::max);
    let back = w.iter().map(|&v| toward(v)).fold(f64::MAX, f64::min);
    let ratio = peak / static_deflection.abs();
    eprintln!(
        "cantilever peak / static = {ratio:.4}, return / static = {:.4}",
        back / static_deflection.abs()
    );
    assert!(
        (ratio - 2.0).abs() < 0.03,
        "dynamic amplification {ratio} (peak {peak:e} m), expected 2"
    );
    assert!(
        back.abs() < 0.03 * static_deflection.abs(),
        "the tip returns to {back:e} m, expected about 0"
    );

    // Period of the first bending mode vs Euler–Bernoulli ω₁ = 1.8751² √(EI/(ρA L⁴)).
    // The model differs by: shear flexibility and rotary inertia of the Timoshenko beam,
    // −0.20 % in ω at L/h = 20 (converged mesh); the 20 linear elements (one-point
    // shear, consistent mass), +0.03 % on top, i.e. ω₁ 0.17 % below Euler–Bernoulli
    // (inverse iteration on the assembled K, M); the trapezoidal rule's period
    // elongation (ω Δt)²/12, 0.006 % at 239 steps per period; the linear interpolation
    // of the crossings, < 0.01 %. Expected: T 0.18 % longer than 2π/ω₁. A 1 % bound
    // leaves margin and still catches a wrong mass or stiffness (T ∝ √(ρA/EI): either
    // off by 2 % moves T by 1 %).
    let beta_l: f64 = 1.875_104_068_711_961;
    let omega = beta_l.powi(2) * (c.bending / (c.mass_per_length * l.powi(4))).sqrt();
    let theory = 2.0 * PI / omega;
    eprintln!(
        "cantilever period {period:.6e} s vs Euler–Bernoulli {theory:.6e} s ({:+.3} %), \
         {:.0} steps per period",
        100.0 * (period / theory - 1.0),
        period / run.scene.time.step
    );
    assert!(
        relative_error(period, theory) < 0.01,
        "first-mode period {period:e} s vs Euler–Bernoulli {theory:e} s"
    );
    assert!(
        period / run.scene.time.step >= 40.0,
        "the scene must resolve the first mode with ≥ 40 steps"
    );

    // The summary's final state is the last row of probes.csv (10 significant digits).
    let last = *w.last().expect("rows");
    let final_value = run.summary_number("final_tip_deflection");
    assert!(
        relative_error(last, final_value) < 1e-9,
        "{last:e} vs {final_value:e}"
    );
}

#[test]
fn clamped_beam_under_uniform_load_settles_at_the_timoshenko_static_deflection() {
    let run = run_scene("clamped-beam");
    let (c, structure, beam) = beam_constants(&run.scene);
    assert_eq!(beam.start_support, Support::Clamped);
    assert_eq!(beam.end_support, Support::Clamped);
    assert!(beam.nodal_loads.is_empty() && beam.analytic_load.is_none());
    let load = beam.distributed_load.as_deref().expect("distributed_load");
    assert_eq!(load[0], 0.0, "transverse load only");
    let q = load[1];
    let (l, n) = (c.length, c.elements);

    // Clamped–clamped Timoshenko beam under a uniform load, mid-span:
    // w = q L⁴/(384EI) + q L²/(8κGA) (the shear force is q(L/2 − x), the shear deflection
    // ∫ V/κGA dx to mid-span).
    let bending_part = q * l.powi(4) / (384.0 * c.bending);
    let static_deflection = bending_part + q * l * l / (8.0 * c.shear);
    // One-point shear integration: the bending part is (1 − 4/N²) of the closed form
    // (0.25 % for N = 40); the nodal loads q ℓ/2 are the exact equivalent loads (the
    // end moments q ℓ²/12 of interior nodes cancel, those of the clamps are reactions).
    let discrete = bending_part * (1.0 - 4.0 / (n * n)) + q * l * l / (8.0 * c.shear);
    let solver_static = run.summary_number("static_midspan_deflection");
    assert!(
        relative_error(solver_static, discrete) < 1e-6,
        "static mid-span deflection {solver_static:e} m vs discrete form {discrete:e} m"
    );

    // The run: the paper's damped Newmark (α < 0 gives γ > 1/2) removes the step
    // response's oscillation, about 15 % of the first mode's amplitude per period at the
    // scene's step. Settled means the last 5 % of the record (4 periods of the first mode)
    // moves by < 0.1 % of the static deflection (expected ~1e-5).
    assert!(structure.alpha < 0.0, "the scene uses numerical damping");
    let w = run.probe("midspan_deflection");
    let tail = &w[w.len() - w.len() / 20..];
    let spread = tail.iter().cloned().fold(f64::MIN, f64::max)
        - tail.iter().cloned().fold(f64::MAX, f64::min);
    assert!(
        spread < 1e-3 * static_deflection.abs(),
        "not settled: the last 5 % of the record spans {spread:e} m"
    );
    // It is a dynamic response, not a quasi-static one: the first swing overshoots to
    // nearly 2 w_static (≤ 2 undamped; the damping takes ~8 % of the first half period).
    let toward = |v: f64| v * q.signum();
    let peak = w.iter().map(|&v| toward(v)).fold(f64::MIN, f64::max) / static_deflection.abs();
    assert!(
        (1.8..=2.0 + 1e-3).contains(&peak),
        "first overshoot {peak} × static, expected 1.8–2"
    );

    // The settled deflection vs the closed form: the mesh's 0.24 % (discrete form) plus
    // the residual oscillation; 1 % is the bound. The shear term is 3 % of the total, so
    // an Euler–Bernoulli answer (or κ, G wrong by a factor) would fail, as would a wrong
    // sign or magnitude of q.
    let last = *w.last().expect("rows");
    eprintln!(
        "clamped beam mid-span deflection: closed form {static_deflection:.6e} m, \
         solver static {solver_static:.6e} m, final {last:.6e} m ({:+.3} %), \
         first peak {peak:.4} × static",
        100.0 * (last / static_deflection - 1.0)
    );
    assert!(
        relative_error(last, static_deflection) < 0.01,
        "final mid-span deflection {last:e} m vs closed form {static_deflection:e} m"
    );
    assert!(
        relative_error(solver_static, static_deflection) < 0.01,
        "static mid-span deflection {solver_static:e} m vs closed form {static_deflection:e} m"
    );
    let final_value = run.summary_number("final_midspan_deflection");
    assert!(
        relative_error(last, final_value) < 1e-9,
        "{last:e} vs {final_value:e}"
    );
}
