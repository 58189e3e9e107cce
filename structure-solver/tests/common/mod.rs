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
