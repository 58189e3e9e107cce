//! The fluid refuses a fictitious-particle declaration that breaks the contract of
//! PROTOCOL.md §3 (`fluid-solver/src/declaration.rs`), naming what is wrong: the
//! structure solver's own declaration of the benchmark plate is accepted; the same shifted
//! off the lattice, with a layer missing, with a wrong volume or moved into the water is
//! refused. (At the handshake the refusal travels to the coupler and the structure as the
//! fluid's answer to Initialize.)

use fluid_solver::setup;
use protocol::Geometry;
use protocol::scene::Scene;
use std::path::Path;
use structure_solver::StructureSolver;

fn plate() -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/hydrostatic-plate.toml");
    Scene::load(&path, &[]).unwrap()
}

fn declared(scene: &Scene) -> Geometry {
    StructureSolver::<2>::from_scene(scene)
        .unwrap()
        .particles
        .geometry()
}

fn refusal(scene: &Scene, geometry: &Geometry) -> String {
    match setup::solver::<2>(scene, Some(geometry)) {
        Ok(_) => panic!("the declaration was accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn the_structure_solvers_own_declaration_is_accepted() {
    let scene = plate();
    let geometry = declared(&scene);
    assert_eq!(geometry.count(), 500);
    let solver = setup::solver::<2>(&scene, Some(&geometry)).expect("accepted");
    assert_eq!(solver.particles.fictitious_count(), 500);
}

#[test]
fn a_declaration_off_the_lattice_is_refused() {
    let scene = plate();
    let mut geometry = declared(&scene);
    for x in geometry.positions.iter_mut().step_by(2) {
        *x += 0.3 * scene.scene.spacing;
    }
    let message = refusal(&scene, &geometry);
    assert!(
        message.contains("off the fluid's particle lattice by (+0.300, +0.000)"),
        "{message}"
    );
}

#[test]
fn a_missing_layer_is_refused() {
    let scene = plate();
    let mut geometry = declared(&scene);
    // Drop the top layer (y = −0.005, the layer under the water).
    let keep: Vec<usize> = (0..geometry.count())
        .filter(|&k| geometry.positions[2 * k + 1] < -0.006)
        .collect();
    assert_eq!(keep.len(), 400);
    geometry = Geometry {
        dimension: 2,
        positions: keep
            .iter()
            .flat_map(|&k| [geometry.positions[2 * k], geometry.positions[2 * k + 1]])
            .collect(),
        volumes: keep.iter().map(|&k| geometry.volumes[k]).collect(),
        flags: keep.iter().map(|&k| geometry.flags[k]).collect(),
    };
    let message = refusal(&scene, &geometry);
    assert!(
        message.contains("declares 400 fictitious particles"),
        "{message}"
    );
    assert!(message.contains("hold 500 (beam 0: 100 × 5)"), "{message}");
}

#[test]
fn a_wrong_volume_is_refused() {
    let scene = plate();
    let mut geometry = declared(&scene);
    geometry.volumes[17] *= 2.0;
    let message = refusal(&scene, &geometry);
    assert!(
        message.contains("fictitious particle 17 declares the volume"),
        "{message}"
    );
}

#[test]
fn a_body_moved_into_the_water_is_refused() {
    let scene = plate();
    let mut geometry = declared(&scene);
    for y in geometry.positions.iter_mut().skip(1).step_by(2) {
        *y += 0.5; // 50 spacings up: on the lattice, inside the water column
    }
    let message = refusal(&scene, &geometry);
    assert!(
        message.contains("lies in no beam of the scene"),
        "{message}"
    );
}
