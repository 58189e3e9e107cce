//! Scenes shared by the integration tests.
#![allow(dead_code)]

use protocol::scene::Scene;
use std::path::Path;

/// The paper's plate (Table 1): L = 1 m, h = 0.05 m, E = 6.75e10 Pa, ν = 0.34, ρ = 2700.
pub const LENGTH: f64 = 1.0;
pub const THICKNESS: f64 = 0.05;
pub const YOUNG: f64 = 6.75e10;
pub const POISSON: f64 = 0.34;
pub const DENSITY: f64 = 2700.0;
/// Hydrostatic load plus self weight, (ρ_f H + ρ_s h) g (N/m per unit depth).
pub const LOAD: f64 = 20944.35;

/// Parses a scene from text with optional `--set` overrides.
pub fn scene(text: &str, overrides: &[&str]) -> Scene {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scene::parse(text, Path::new("test-scene.toml"), &overrides).unwrap_or_else(|e| panic!("{e}"))
}

/// The clamped–clamped plate of the paper under the uniform load `LOAD` (self weight off),
/// `elements` beam elements, 2D, d = 10 mm, Δt = 5e-4 s.
pub fn plate_text(elements: usize) -> String {
    format!(
        r#"
[scene]
name = "plate"
dimension = 2
spacing = 0.01
gravity = [0.0, -9.81]

[time]
step = 5e-4
end = 0.05

[structure]
self_weight = false
plate = true

[structure.material]
density = {DENSITY}
young = {YOUNG}
poisson = {POISSON}

[[structure.beams]]
start = [0.0, -0.025]
end = [1.0, -0.025]
elements = {elements}
height = {THICKNESS}
start_support = "clamped"
end_support = "clamped"
distributed_load = [0.0, -{LOAD}]
free_side = "below"

[[structure.probes]]
name = "midspan_deflection"
beam = 0
position = 0.5
component = "displacement_y"
"#
    )
}

/// Plate bending stiffness D = E h³ / (12 (1 − ν²)) per unit width (N·m).
pub fn plate_bending_stiffness() -> f64 {
    YOUNG * THICKNESS.powi(3) / (12.0 * (1.0 - POISSON * POISSON))
}

/// κ G A per unit width with κ = 5/6 (N/m).
pub fn plate_shear_stiffness() -> f64 {
    5.0 / 6.0 * YOUNG / (2.0 * (1.0 + POISSON)) * THICKNESS
}

pub fn relative_error(measured: f64, expected: f64) -> f64 {
    (measured - expected).abs() / expected.abs()
}

/// First natural frequency (Hz) of a clamped–clamped Timoshenko beam, from the exact
/// frequency equation: with w, θ ∝ e^{λx}, λ² = s solves
/// κGA·EI s² + ω² (κGA ρI + ρA EI) s + ρA ω² (ρI ω² − κGA) = 0, one root a² > 0 and one
/// −b² < 0 below the cut-off; the basis (cosh ax, sinh ax, cos bx, sin bx) for w with
/// θ = (r sinh, r cosh, q sin, −q cos), r = (κGA a² + ρAω²)/(κGA a),
/// q = (ρAω² − κGA b²)/(κGA b), and w = θ = 0 at both ends make a 4 × 4 determinant whose
/// first root in ω is found by bisection from the Euler–Bernoulli estimate.
pub fn timoshenko_clamped_frequency(length: f64, ei: f64, kga: f64, rho_a: f64, rho_i: f64) -> f64 {
    let determinant = |omega: f64| {
        let w2 = omega * omega;
        let (qa, qb, qc) = (
            kga * ei,
            w2 * (kga * rho_i + rho_a * ei),
            rho_a * w2 * (rho_i * w2 - kga),
        );
        let disc = (qb * qb - 4.0 * qa * qc).sqrt();
        let s1 = (-qb + disc) / (2.0 * qa);
        let s2 = (-qb - disc) / (2.0 * qa);
        let (a, b) = (s1.sqrt(), (-s2).sqrt());
        let r = (kga * a * a + rho_a * w2) / (kga * a);
        let q = (rho_a * w2 - kga * b * b) / (kga * b);
        let l = length;
        let m = nalgebra::Matrix4::new(
            1.0,
            0.0,
            1.0,
            0.0,
            0.0,
            r,
            0.0,
            -q,
            (a * l).cosh(),
            (a * l).sinh(),
            (b * l).cos(),
            (b * l).sin(),
            r * (a * l).sinh(),
            r * (a * l).cosh(),
            q * (b * l).sin(),
            -q * (b * l).cos(),
        );
        m.determinant()
    };
    let euler = 4.730_040_745_f64.powi(2) / (length * length) * (ei / rho_a).sqrt();
    // Bracket the first sign change below the Euler–Bernoulli value (shear and rotary
    // inertia only lower it), scanning up from half of it.
    let mut lo = 0.5 * euler;
    let step = 0.001 * euler;
    let mut hi = lo + step;
    while determinant(lo).signum() == determinant(hi).signum() {
        lo = hi;
        hi += step;
        assert!(
            hi < 1.01 * euler,
            "no root below the Euler-Bernoulli frequency"
        );
    }
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if determinant(lo).signum() == determinant(mid).signum() {
            lo = mid
        } else {
            hi = mid
        }
    }
    0.5 * (lo + hi) / (2.0 * std::f64::consts::PI)
}

/// Euler–Bernoulli first clamped–clamped frequency (Hz): (4.7300)² / (2π L²) √(EI/ρA).
pub fn euler_clamped_frequency(length: f64, ei: f64, rho_a: f64) -> f64 {
    4.730_040_745_f64.powi(2) / (2.0 * std::f64::consts::PI * length * length) * (ei / rho_a).sqrt()
}
