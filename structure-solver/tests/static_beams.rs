//! Static answers of the linear Timoshenko element against closed forms.

mod common;

use common::*;
use structure_solver::{BeamModel, Parameters, StructureError, TimeStepper};

fn static_probe<const D: usize>(text: &str, overrides: &[&str]) -> Vec<f64> {
    let scene = scene(text, overrides);
    let structure = scene.structure().unwrap();
    let model = BeamModel::<D>::from_scene(structure, &scene.scene).unwrap();
    let mut stepper = TimeStepper::new(Parameters::from_scene(structure), model.dofs());
    let displacement = stepper
        .static_solution(&model, &model.applied_load)
        .unwrap();
    model
        .probe_values(&displacement)
        .into_iter()
        .map(|(_, v)| v)
        .collect()
}

/// Reduced shear integration gives w = (qL⁴/384EI)(1 − 4/N²) + qL²/(8κGA) at mid-span.
fn discrete_plate_deflection(elements: usize) -> f64 {
    let q = LOAD;
    let n = elements as f64;
    q * LENGTH.powi(4) / (384.0 * plate_bending_stiffness()) * (1.0 - 4.0 / (n * n))
        + q * LENGTH.powi(2) / (8.0 * plate_shear_stiffness())
}

#[test]
fn paper_plate_with_20_elements_matches_the_discrete_closed_form() {
    let w = static_probe::<2>(&plate_text(20), &[])[0];
    let expected = -discrete_plate_deflection(20);
    assert!(
        (expected + 7.041e-5).abs() < 5e-4 * 7.041e-5,
        "closed form itself {expected}"
    );
    assert!(
        relative_error(w, expected) < 1e-6,
        "mid-span {w:e} m vs {expected:e} m"
    );
}

#[test]
fn paper_plate_with_macneal_correction_is_exact_timoshenko() {
    let w = static_probe::<2>(&plate_text(20), &["structure.macneal=true"])[0];
    let exact =
        -(LOAD / (384.0 * plate_bending_stiffness()) + LOAD / (8.0 * plate_shear_stiffness()));
    assert!(
        (exact + 7.110e-5).abs() < 5e-4 * 7.110e-5,
        "closed form itself {exact}"
    );
    assert!(
        relative_error(w, exact) < 1e-6,
        "mid-span {w:e} m vs {exact:e} m"
    );
    // And the Kirchhoff value of eq. (46) is 3.6 % below it: a Timoshenko beam cannot match it.
    let kirchhoff = -LOAD / (384.0 * plate_bending_stiffness());
    assert!((kirchhoff + 6.8604e-5).abs() < 1e-8);
    assert!(relative_error(w, kirchhoff) > 0.03);
}

#[test]
fn shear_rigid_plate_gives_eq_46_on_every_mesh() {
    // Euler–Bernoulli / Kirchhoff limit: MacNeal's term alone makes the nodal values exact,
    // so mid-span is qL⁴/(384 D) = 6.8604e-5 m (eq. 46) for odd and even meshes alike.
    let kirchhoff = -LOAD / (384.0 * plate_bending_stiffness());
    assert!((kirchhoff + 6.8604e-5).abs() < 1e-8);
    for elements in [2, 4, 6, 10, 20, 40, 80] {
        let w = static_probe::<2>(&plate_text(elements), &["structure.shear_rigid=true"])[0];
        assert!(
            relative_error(w, kirchhoff) < 1e-6,
            "N = {elements}: {w:e} m vs eq. (46) {kirchhoff:e} m"
        );
    }
}

#[test]
fn discrete_closed_form_holds_for_every_even_mesh_from_4_to_80_elements() {
    for elements in (4..=80).step_by(2) {
        let w = static_probe::<2>(&plate_text(elements), &[])[0];
        let expected = -discrete_plate_deflection(elements);
        assert!(
            relative_error(w, expected) < 1e-6,
            "N = {elements}: {w:e} vs {expected:e}"
        );
    }
}

#[test]
fn full_plate_in_3d_with_unit_width_equals_the_2d_answer() {
    let text = plate_text(20)
        .replace("dimension = 2", "dimension = 3")
        .replace("gravity = [0.0, -9.81]", "gravity = [0.0, -9.81, 0.0]")
        .replace(
            "start = [0.0, -0.025]",
            "start = [0.0, -0.025, 0.5]\nwidth = 1.0",
        )
        .replace("end = [1.0, -0.025]", "end = [1.0, -0.025, 0.5]")
        .replace(
            "distributed_load = [0.0, -20944.35]",
            "distributed_load = [0.0, -20944.35, 0.0]",
        );
    let w3 = static_probe::<3>(&text, &[])[0];
    let w2 = static_probe::<2>(&plate_text(20), &[])[0];
    assert!(relative_error(w3, w2) < 1e-9, "3D {w3:e} vs 2D {w2:e}");
}

const STEEL: &str = r#"
[scene]
name = "cantilever"
dimension = 2
spacing = 0.05
gravity = [0.0, -9.81]

[time]
step = 1e-4
end = 0.01

[structure]
self_weight = false

[structure.material]
density = 7850.0
young = 2.1e11
poisson = 0.3

[[structure.beams]]
start = [0.0, 0.0]
end = [2.0, 0.0]
elements = 8
height = 0.1
start_support = "clamped"
nodal_loads = [{ position = 1.0, force = [0.0, -1000.0] }]

[[structure.probes]]
name = "tip_deflection"
beam = 0
position = 1.0
component = "displacement_y"

[[structure.probes]]
name = "tip_rotation"
beam = 0
position = 1.0
component = "rotation_z"
"#;

#[test]
fn cantilever_tip_load_matches_timoshenko_with_and_without_correction() {
    let (p, l, h, e, nu): (f64, f64, f64, f64, f64) = (1000.0, 2.0, 0.1, 2.1e11, 0.3);
    let ei = e * h.powi(3) / 12.0;
    let kga = 5.0 / 6.0 * e / (2.0 * (1.0 + nu)) * h;
    for elements in [1usize, 2, 8, 33] {
        let set = format!("structure.beams.0.elements={elements}");
        let n = elements as f64;
        // The one-point element is the exact element with shear flexibility 1/κGA − ℓ²/12EI.
        let plain = static_probe::<2>(STEEL, &[&set]);
        let expected = -(p * l.powi(3) / (3.0 * ei) * (1.0 - 1.0 / (4.0 * n * n)) + p * l / kga);
        assert!(
            relative_error(plain[0], expected) < 1e-9,
            "N = {elements}: {} vs {expected}",
            plain[0]
        );
        let corrected = static_probe::<2>(STEEL, &[&set, "structure.macneal=true"]);
        let exact = -(p * l.powi(3) / (3.0 * ei) + p * l / kga);
        assert!(
            relative_error(corrected[0], exact) < 1e-9,
            "N = {elements}: {} vs {exact}",
            corrected[0]
        );
        // The tip rotation −PL²/2EI does not depend on the shear flexibility: exact in both.
        let rotation = -p * l * l / (2.0 * ei);
        assert!(relative_error(plain[1], rotation) < 1e-9);
        assert!(relative_error(corrected[1], rotation) < 1e-9);
    }
}

#[test]
fn simply_supported_uniform_load_matches_the_discrete_closed_form() {
    let (q, l, h, e, nu): (f64, f64, f64, f64, f64) = (5000.0, 2.0, 0.1, 2.1e11, 0.3);
    let ei = e * h.powi(3) / 12.0;
    let kga = 5.0 / 6.0 * e / (2.0 * (1.0 + nu)) * h;
    let text = STEEL
        .replace(
            "start_support = \"clamped\"",
            "start_support = \"pinned\"\nend_support = \"pinned\"",
        )
        .replace(
            "nodal_loads = [{ position = 1.0, force = [0.0, -1000.0] }]",
            "distributed_load = [0.0, -5000.0]",
        )
        .replace(
            "position = 1.0\ncomponent = \"displacement_y\"",
            "position = 0.5\ncomponent = \"displacement_y\"",
        );
    for elements in [2usize, 4, 10] {
        let set = format!("structure.beams.0.elements={elements}");
        let n = elements as f64;
        let w = static_probe::<2>(&text, &[&set])[0];
        // Two discrete effects, each −qL⁴/(96N²EI): the shear flexibility of the one-point
        // element is 1/κGA − ℓ²/12EI, and the consistent load qℓ/2 per node lacks the end
        // moments qℓ²/12 of the exact element, which at pinned ends are not cancelled
        // (equal end moments M deflect the mid-span by ML²/8EI and rotate the ends by ML/2EI).
        let expected = -(5.0 * q * l.powi(4) / (384.0 * ei) + q * l * l / (8.0 * kga)
            - q * l.powi(4) / (48.0 * n * n * ei));
        assert!(
            relative_error(w, expected) < 1e-9,
            "N = {elements}: {w} vs {expected}"
        );
        // End rotation qL³/24EI (1 − 1/N²): only the missing end moments change it.
        let rotation = static_probe::<2>(
            &text.replace(
                "position = 1.0\ncomponent = \"rotation_z\"",
                "position = 0.0\ncomponent = \"rotation_z\"",
            ),
            &[&set],
        )[1];
        let expected = -q * l.powi(3) / (24.0 * ei) * (1.0 - 1.0 / (n * n));
        assert!(
            relative_error(rotation, expected) < 1e-9,
            "rotation {rotation} vs {expected}"
        );
    }
}

/// A 3D cantilever along a skew axis (local frame not aligned with x, y, z), loaded at the
/// tip along e₂, along e₃, along the axis and by a torque about it.
#[test]
fn skew_3d_cantilever_bends_about_each_axis_stretches_and_twists_like_the_closed_forms() {
    use nalgebra::Vector3;
    let (l, h, b, e, nu): (f64, f64, f64, f64, f64) = (1.5, 0.1, 0.05, 7.0e10, 0.33);
    let axis = Vector3::new(1.0, 2.0, 2.0) / 3.0;
    let end = axis * l;
    let hint = Vector3::new(0.0, 0.0, 1.0);
    let e2 = (hint - axis * axis.dot(&hint)).normalize();
    let e3 = axis.cross(&e2);
    let g = e / (2.0 * (1.0 + nu));
    let area = h * b;
    let i3 = b * h.powi(3) / 12.0;
    let i2 = h * b.powi(3) / 12.0;
    let kga = 5.0 / 6.0 * g * area;
    let ratio: f64 = b / h;
    let j = h * b.powi(3) * (1.0 / 3.0 - 0.21 * ratio * (1.0 - ratio.powi(4) / 12.0));
    let cases: [(&str, Vector3<f64>, Vector3<f64>, f64); 4] = [
        (
            "force along e2",
            e2 * 100.0,
            Vector3::zeros(),
            100.0 * l.powi(3) / (3.0 * e * i3) + 100.0 * l / kga,
        ),
        (
            "force along e3",
            e3 * 100.0,
            Vector3::zeros(),
            100.0 * l.powi(3) / (3.0 * e * i2) + 100.0 * l / kga,
        ),
        (
            "tension",
            axis * 1.0e5,
            Vector3::zeros(),
            1.0e5 * l / (e * area),
        ),
        ("torque", Vector3::zeros(), axis * 50.0, 50.0 * l / (g * j)),
    ];
    for (name, force, moment, expected) in cases {
        let v = |x: Vector3<f64>| format!("[{}, {}, {}]", x.x, x.y, x.z);
        let text = format!(
            r#"
[scene]
name = "skew"
dimension = 3
spacing = 0.05
gravity = [0.0, -9.81, 0.0]
[time]
step = 1e-4
end = 0.01
[structure]
self_weight = false
macneal = true
[structure.material]
density = 2700.0
young = {e}
poisson = {nu}
[[structure.beams]]
start = [0.0, 0.0, 0.0]
end = {end}
height_direction = {hint}
elements = 6
height = {h}
width = {b}
start_support = "clamped"
nodal_loads = [{{ position = 1.0, force = {force}, moment = {moment} }}]
"#,
            end = v(end),
            hint = v(hint),
            force = v(force),
            moment = v(moment),
        );
        let scene = scene(&text, &[]);
        let structure = scene.structure().unwrap();
        let model = BeamModel::<3>::from_scene(structure, &scene.scene).unwrap();
        let mut stepper = TimeStepper::new(Parameters::from_scene(structure), model.dofs());
        let d = stepper
            .static_solution(&model, &model.applied_load)
            .unwrap();
        let tip = model.node_dof(0, 1.0, 0);
        let translation = Vector3::new(d[tip], d[tip + 1], d[tip + 2]);
        let rotation = Vector3::new(d[tip + 3], d[tip + 4], d[tip + 5]);
        let measured = if name == "torque" {
            rotation.dot(&axis)
        } else {
            translation.dot(&(force / force.norm()))
        };
        assert!(
            relative_error(measured, expected) < 1e-9,
            "{name}: {measured:e} vs {expected:e}"
        );
        // The response stays in the loaded direction: no spurious coupling.
        let along = if name == "torque" {
            rotation.dot(&axis) * axis
        } else {
            translation.dot(&(force / force.norm())) * force / force.norm()
        };
        let off = if name == "torque" {
            (rotation - along).norm() + translation.norm()
        } else {
            (translation - along).norm()
        };
        assert!(
            off < 1e-9 * along.norm(),
            "{name}: off-axis response {off:e}"
        );
    }
}

#[test]
fn unsupported_beam_static_solve_is_a_singular_error_not_a_panic() {
    let scene = scene(STEEL, &["structure.beams.0.start_support=\"free\""]);
    let structure = scene.structure().unwrap();
    let model = BeamModel::<2>::from_scene(structure, &scene.scene).unwrap();
    let mut stepper = TimeStepper::new(Parameters::from_scene(structure), model.dofs());
    match stepper.static_solution(&model, &model.applied_load) {
        Err(StructureError::Singular { .. }) => {}
        other => panic!("expected a singular-matrix error, got {other:?}"),
    }
}
