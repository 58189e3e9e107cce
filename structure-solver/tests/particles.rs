//! Fictitious particles: the lattice of the paper's benchmark, rigid-motion exactness,
//! preserved resultants, volumes, and the static answer under particle loads.

mod common;

use common::*;
use nalgebra::Vector3;
use protocol::FLAG_FREE_SIDE;
use structure_solver::dimension::node_dofs;
use structure_solver::{BeamModel, FictitiousParticles, Parameters, TimeStepper};

fn plate(overrides: &[&str]) -> (BeamModel<2>, FictitiousParticles) {
    let scene = scene(&plate_text(20), overrides);
    let structure = scene.structure().unwrap();
    let model = BeamModel::<2>::from_scene(structure, &scene.scene).unwrap();
    let particles = FictitiousParticles::generate(&model, scene.scene.spacing, false).unwrap();
    (model, particles)
}

/// A skew 3D cantilever with a 2 × 3 particle section.
fn skew_3d() -> (BeamModel<3>, FictitiousParticles) {
    let text = r#"
[scene]
name = "skew"
dimension = 3
spacing = 0.1
gravity = [0.0, -9.81, 0.0]
[time]
step = 1e-3
end = 0.01
[structure]
[structure.material]
density = 1000.0
young = 1e9
poisson = 0.3
[[structure.beams]]
start = [0.1, 0.2, 0.3]
end = [0.9, 1.6, 0.3]
height_direction = [0.2, 0.0, 1.0]
elements = 5
height = 0.2
width = 0.3
start_support = "clamped"
"#;
    // The axis (0.8, 1.4, 0) has length √2.6 — not a multiple of d; use a 3-4-0 axis instead.
    let text = text.replace("end = [0.9, 1.6, 0.3]", "end = [0.7, 1.0, 0.3]");
    let scene = scene(&text, &[]);
    let structure = scene.structure().unwrap();
    let model = BeamModel::<3>::from_scene(structure, &scene.scene).unwrap();
    let particles = FictitiousParticles::generate(&model, scene.scene.spacing, false).unwrap();
    (model, particles)
}

#[test]
fn plate_particles_sit_on_the_fluid_lattice_with_the_bottom_layer_free() {
    for (spacing, count) in [(0.01_f64, 500usize), (0.00625, 1280), (0.005, 2000)] {
        let set = format!("scene.spacing={spacing}");
        let (_, particles) = plate(&[&set]);
        assert_eq!(particles.count(), count, "d = {spacing}");
        let geometry = particles.geometry();
        assert_eq!(geometry.dimension, 2);
        let layers = (0.05 / spacing).round() as usize;
        for (i, chunk) in geometry.positions.chunks_exact(2).enumerate() {
            let (x, y) = (chunk[0], chunk[1]);
            let column = (x / spacing - 0.5).round();
            let row = (-y / spacing - 0.5).round();
            assert!((x - (column + 0.5) * spacing).abs() < 1e-12, "x = {x}");
            assert!((y + (row + 0.5) * spacing).abs() < 1e-12, "y = {y}");
            assert!((0.0..1.0).contains(&x) && (-0.05..0.0).contains(&y));
            let bottom = row as usize == layers - 1;
            assert_eq!(
                geometry.flags[i] == FLAG_FREE_SIDE,
                bottom,
                "particle at ({x}, {y})"
            );
            assert!((geometry.volumes[i] - spacing * spacing).abs() < 1e-18);
        }
        assert_eq!(
            geometry
                .flags
                .iter()
                .filter(|&&f| f == FLAG_FREE_SIDE)
                .count(),
            count / layers
        );
        let total: f64 = geometry.volumes.iter().sum();
        assert!(relative_error(total, 0.05) < 1e-12, "section area {total}");
    }
}

/// Nodal displacement of a rigid motion x ↦ c + p + R(x − p) and its velocity field
/// V + ω × (x − p).
fn rigid_nodal<const D: usize>(
    model: &BeamModel<D>,
    translation: Vector3<f64>,
    rotation: Vector3<f64>,
    pivot: Vector3<f64>,
) -> Vec<f64> {
    let per_node = node_dofs(D);
    let rotation_matrix = nalgebra::Rotation3::new(rotation);
    let mut values = vec![0.0; model.dofs()];
    for (node, x) in model.nodes.iter().enumerate() {
        let u = translation + rotation_matrix * (x - pivot) - (x - pivot);
        let six = [u.x, u.y, u.z, rotation.x, rotation.y, rotation.z];
        let active: &[usize] = if D == 2 {
            &[0, 1, 5]
        } else {
            &[0, 1, 2, 3, 4, 5]
        };
        for (local, &global) in active.iter().enumerate() {
            values[node * per_node + local] = six[global];
        }
    }
    values
}

fn check_rigid<const D: usize>(
    model: &BeamModel<D>,
    particles: &FictitiousParticles,
    rotation: Vector3<f64>,
) {
    let translation = Vector3::new(0.3, -0.2, if D == 3 { 0.1 } else { 0.0 });
    let pivot = Vector3::new(0.4, 0.1, 0.0);
    let displacement = rigid_nodal(model, translation, rotation, pivot);
    let mut positions = vec![0.0; particles.count() * D];
    let mut volumes = vec![0.0; particles.count()];
    particles.map_positions(model, &displacement, &mut positions);
    particles.map_volumes(model, &displacement, &mut volumes);
    let rotation_matrix = nalgebra::Rotation3::new(rotation);
    for (p, chunk) in positions.chunks_exact(D).enumerate() {
        let x = particles.reference_position[p];
        let expected = translation + pivot + rotation_matrix * (x - pivot);
        for c in 0..D {
            assert!(
                (chunk[c] - expected[c]).abs() < 1e-14,
                "particle {p}: {chunk:?} vs {expected}"
            );
        }
        assert!(
            (volumes[p] / particles.reference_volume - 1.0).abs() < 1e-14,
            "volume ratio {}",
            volumes[p] / particles.reference_volume
        );
    }
    // Velocity of a rigid motion: nodal (V + ω × (X − p), ω) → particles V + ω × (X − p).
    let mut nodal_velocity = vec![0.0; model.dofs()];
    let per_node = node_dofs(D);
    let active: &[usize] = if D == 2 {
        &[0, 1, 5]
    } else {
        &[0, 1, 2, 3, 4, 5]
    };
    for (node, x) in model.nodes.iter().enumerate() {
        let v = translation + rotation.cross(&(x - pivot));
        let six = [v.x, v.y, v.z, rotation.x, rotation.y, rotation.z];
        for (local, &global) in active.iter().enumerate() {
            nodal_velocity[node * per_node + local] = six[global];
        }
    }
    let mut velocities = vec![0.0; particles.count() * D];
    particles.map_rates(
        model,
        &nodal_velocity,
        &vec![0.0; model.dofs()],
        &mut velocities,
    );
    for (p, chunk) in velocities.chunks_exact(D).enumerate() {
        let expected = translation + rotation.cross(&(particles.reference_position[p] - pivot));
        for c in 0..D {
            assert!(
                (chunk[c] - expected[c]).abs() < 1e-14,
                "velocity of particle {p}"
            );
        }
    }
}

#[test]
fn rigid_nodal_motion_gives_exactly_rigid_particle_motion_in_2d_and_3d() {
    let (model, particles) = plate(&[]);
    for angle in [1e-9, 0.02, 0.7] {
        check_rigid(&model, &particles, Vector3::new(0.0, 0.0, angle));
    }
    let (model, particles) = skew_3d();
    for scale in [1e-9, 0.02, 0.7] {
        check_rigid(&model, &particles, Vector3::new(0.3, -0.5, 0.8) * scale);
    }
}

/// Deterministic pseudo-random numbers in [−1, 1].
fn noise(count: usize, seed: u64) -> Vec<f64> {
    let mut state = seed;
    (0..count)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        })
        .collect()
}

fn check_resultants<const D: usize>(model: &BeamModel<D>, particles: &FictitiousParticles) {
    let forces: Vec<f64> = noise(particles.count() * D, 7)
        .iter()
        .map(|f| f * 100.0)
        .collect();
    let mut nodal = vec![0.0; model.dofs()];
    particles.add_nodal_loads(model, &forces, &vec![0.0; model.dofs()], &mut nodal);
    let per_node = node_dofs(D);
    let embed = |v: &[f64]| Vector3::new(v[0], v[1], if D == 3 { v[2] } else { 0.0 });
    let (mut force, mut moment) = (Vector3::zeros(), Vector3::zeros());
    for (p, f) in forces.chunks_exact(D).enumerate() {
        force += embed(f);
        moment += particles.reference_position[p].cross(&embed(f));
    }
    let (mut nodal_force, mut nodal_moment) = (Vector3::zeros(), Vector3::zeros());
    for (node, x) in model.nodes.iter().enumerate() {
        let values = &nodal[node * per_node..(node + 1) * per_node];
        let f = embed(&values[..D]);
        let m = if D == 2 {
            Vector3::new(0.0, 0.0, values[2])
        } else {
            Vector3::new(values[3], values[4], values[5])
        };
        nodal_force += f;
        nodal_moment += x.cross(&f) + m;
    }
    let scale = forces.iter().map(|f| f.abs()).sum::<f64>();
    assert!(
        (force - nodal_force).norm() < 1e-13 * scale,
        "force {force} vs {nodal_force}"
    );
    assert!(
        (moment - nodal_moment).norm() < 1e-13 * scale,
        "moment {moment} vs {nodal_moment}"
    );
    // Power consistency: Σ f · v = F · v_nodal for any nodal velocity.
    let nodal_velocity = noise(model.dofs(), 11);
    let mut velocities = vec![0.0; particles.count() * D];
    particles.map_rates(
        model,
        &nodal_velocity,
        &vec![0.0; model.dofs()],
        &mut velocities,
    );
    let particle_power: f64 = forces.iter().zip(&velocities).map(|(f, v)| f * v).sum();
    let nodal_power: f64 = nodal.iter().zip(&nodal_velocity).map(|(f, v)| f * v).sum();
    assert!(
        (particle_power - nodal_power).abs() < 1e-12 * scale,
        "{particle_power} vs {nodal_power}"
    );
}

#[test]
fn mapped_nodal_loads_keep_the_resultant_force_moment_and_power_of_particle_forces() {
    let (model, particles) = plate(&[]);
    check_resultants(&model, &particles);
    let (model, particles) = skew_3d();
    check_resultants(&model, &particles);
}

#[test]
fn volumes_follow_the_fibre_stretch_of_axial_strain_and_bending() {
    let (model, particles) = plate(&[]);
    let per_node = node_dofs(2);
    // Uniform axial strain ε: V = (1 + ε) V⁰ exactly.
    let strain = 1e-3;
    let mut d = vec![0.0; model.dofs()];
    for (node, x) in model.nodes.iter().enumerate() {
        d[node * per_node] = strain * x.x;
    }
    let mut volumes = vec![0.0; particles.count()];
    particles.map_volumes(&model, &d, &mut volumes);
    for v in &volumes {
        assert!((v / particles.reference_volume - (1.0 + strain)).abs() < 1e-14);
    }
    // Constant curvature κ (θ = κx, w = κx²/2): the fibre at r_y stretches by −κ r_y, up to
    // terms of second order in the rotation.
    let curvature = 1e-4;
    for (node, x) in model.nodes.iter().enumerate() {
        d[node * per_node] = 0.0;
        d[node * per_node + 1] = 0.5 * curvature * x.x * x.x;
        d[node * per_node + 2] = curvature * x.x;
    }
    particles.map_volumes(&model, &d, &mut volumes);
    for (p, v) in volumes.iter().enumerate() {
        let expected = 1.0 - curvature * particles.offset[p].y;
        let error = (v / particles.reference_volume - expected).abs();
        assert!(
            error < 2.0 * curvature * curvature,
            "particle {p}: error {error:e}"
        );
    }
}

#[test]
fn uniform_load_through_the_particles_reproduces_the_static_plate_answer() {
    let (model, particles) = plate(&["structure.beams.0.distributed_load=[0.0, 0.0]"]);
    let geometry = particles.geometry();
    let expected = -(LOAD / (384.0 * plate_bending_stiffness()) * (1.0 - 4.0 / 400.0)
        + LOAD / (8.0 * plate_shear_stiffness()));
    let top = geometry
        .positions
        .chunks_exact(2)
        .map(|c| c[1])
        .fold(f64::MIN, f64::max);
    type Distribution<'a> = Box<dyn Fn(usize) -> f64 + 'a>;
    let distributions: [(&str, Distribution); 2] = [
        // A body force q/h through the section: f = −q V / h.
        (
            "volume",
            Box::new(|p| -LOAD * geometry.volumes[p] / THICKNESS),
        ),
        // A pressure q on the wetted top layer: f = −q d.
        (
            "top layer",
            Box::new(|p| {
                if (geometry.positions[2 * p + 1] - top).abs() < 1e-12 {
                    -LOAD * 0.01
                } else {
                    0.0
                }
            }),
        ),
    ];
    for (name, distribution) in distributions {
        let mut forces = vec![0.0; particles.count() * 2];
        for p in 0..particles.count() {
            forces[2 * p + 1] = distribution(p);
        }
        let mut nodal = model.applied_load.clone();
        assert!(nodal.iter().all(|v| *v == 0.0));
        particles.add_nodal_loads(&model, &forces, &vec![0.0; model.dofs()], &mut nodal);
        let structure_parameters = Parameters::new(Default::default(), 0.0, 1e-10, 10);
        let mut stepper = TimeStepper::new(structure_parameters, model.dofs());
        let displacement = stepper.static_solution(&model, &nodal).unwrap();
        let w = displacement[model.probes[0].dof];
        assert!(
            relative_error(w, expected) < 1e-9,
            "{name}: {w:e} vs {expected:e}"
        );
    }
}

/// Co-rotational beams: after a rigid rotation by 1.2 rad of the whole plate about its
/// start, a rigid angular velocity maps to v = ω × (x − pivot) at the rotated particles
/// (exactly, not with the reference offsets), and the mapped loads keep the power of the
/// particle forces in that configuration.
#[test]
fn corotational_mapping_uses_the_rotated_offsets() {
    let (model, particles) = plate(&["structure.geometry=\"corotational\""]);
    assert!(model.is_nonlinear());
    let per_node = node_dofs(2);
    let angle: f64 = 1.2;
    let pivot = model.nodes[0];
    let (c, s) = (angle.cos(), angle.sin());
    let turn = |v: Vector3<f64>| Vector3::new(c * v.x - s * v.y, s * v.x + c * v.y, 0.0);
    let mut displacement = vec![0.0; model.dofs()];
    for (node, x) in model.nodes.iter().enumerate() {
        let moved = pivot + turn(x - pivot) - x;
        displacement[node * per_node] = moved.x;
        displacement[node * per_node + 1] = moved.y;
        displacement[node * per_node + 2] = angle;
    }
    let mut positions = vec![0.0; particles.count() * 2];
    particles.map_positions(&model, &displacement, &mut positions);
    let omega = 0.7;
    let mut nodal_velocity = vec![0.0; model.dofs()];
    for (node, x) in model.nodes.iter().enumerate() {
        let r = turn(x - pivot);
        nodal_velocity[node * per_node] = -omega * r.y;
        nodal_velocity[node * per_node + 1] = omega * r.x;
        nodal_velocity[node * per_node + 2] = omega;
    }
    let mut velocities = vec![0.0; particles.count() * 2];
    particles.map_rates(&model, &nodal_velocity, &displacement, &mut velocities);
    for p in 0..particles.count() {
        let (x, y) = (positions[2 * p] - pivot.x, positions[2 * p + 1] - pivot.y);
        let expected = [-omega * y, omega * x];
        for a in 0..2 {
            assert!(
                (velocities[2 * p + a] - expected[a]).abs() < 1e-12,
                "particle {p}: {} against {}",
                velocities[2 * p + a],
                expected[a]
            );
        }
    }
    let forces: Vec<f64> = noise(particles.count() * 2, 5);
    let mut nodal = vec![0.0; model.dofs()];
    particles.add_nodal_loads(&model, &forces, &displacement, &mut nodal);
    let check = noise(model.dofs(), 9);
    particles.map_rates(&model, &check, &displacement, &mut velocities);
    let particle_power: f64 = forces.iter().zip(&velocities).map(|(f, v)| f * v).sum();
    let nodal_power: f64 = nodal.iter().zip(&check).map(|(f, v)| f * v).sum();
    assert!((particle_power - nodal_power).abs() < 1e-12 * nodal_power.abs().max(1.0));
}
