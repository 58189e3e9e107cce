//! Field output (`fields/*.vtu`) read back by an independent reader: meshio (PyPI, in the
//! project venv of `scripts/python-env`) reads a binary VTU of a moving flow, in 2D and 3D,
//! and every field — positions, pressure, velocity, kind, volume, free-surface flag — must
//! equal the solver's values bit for bit (the file stores them raw).

use fluid_solver::output::vtu;
use fluid_solver::particles::Kind;
use fluid_solver::setup;
use protocol::scene::Scene;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The project venv's interpreter (created with meshio on first use).
fn python() -> PathBuf {
    let output = Command::new(root().join("scripts/python-env"))
        .output()
        .expect("scripts/python-env runs");
    assert!(
        output.status.success(),
        "scripts/python-env failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&output.stdout).trim())
}

/// meshio's view of a VTU: each array as the hexadecimal bit patterns of its values.
const READER: &str = r#"
import sys, json, meshio, numpy as np
m = meshio.read(sys.argv[1])
out = {"points": m.points.astype(np.float64).ravel().view(np.uint64).tolist()}
for name, data in m.point_data.items():
    a = np.asarray(data)
    out[name] = (a.astype(np.float64).ravel().view(np.uint64).tolist() if a.dtype.kind == "f"
                 else a.astype(np.int64).ravel().tolist())
out["cells"] = sum(len(c.data) for c in m.cells)
print(json.dumps(out))
"#;

fn read_back(file: &Path) -> serde_json::Value {
    let output = Command::new(python())
        .arg("-c")
        .arg(READER)
        .arg(file)
        .output()
        .expect("python runs");
    assert!(
        output.status.success(),
        "meshio could not read {}:\n{}",
        file.display(),
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("the reader prints JSON")
}

fn bits(values: impl IntoIterator<Item = f64>) -> Vec<u64> {
    values.into_iter().map(f64::to_bits).collect()
}

fn as_u64(value: &serde_json::Value) -> Vec<u64> {
    value
        .as_array()
        .expect("an array")
        .iter()
        .map(|v| v.as_u64().expect("an integer"))
        .collect()
}

fn check<const D: usize>(scene: &str, sets: &[&str], steps: usize) {
    let overrides: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let scene = Scene::load(&root().join("scenes").join(scene), &overrides).unwrap();
    let mut solver = setup::solver::<D>(&scene, None).unwrap();
    for _ in 0..steps {
        solver.step(scene.time.step).unwrap();
    }
    let particles = &solver.particles;
    let n = particles.len();
    let moving = (0..particles.fluid_count).any(|i| particles.u(i).iter().any(|v| v.abs() > 1e-3));
    assert!(moving, "the flow should move");
    let dir = std::env::temp_dir().join(format!("fsi-fields-{D}d-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("frame.vtu");
    std::fs::write(&file, vtu(particles, &solver.free_surface)).unwrap();
    let read = read_back(&file);
    let embed = |v: [f64; D]| [v[0], v[1], if D == 3 { v[D - 1] } else { 0.0 }];
    assert_eq!(read["cells"], n, "one vertex cell per particle");
    assert_eq!(
        as_u64(&read["points"]),
        bits((0..n).flat_map(|i| embed(particles.x(i))))
    );
    assert_eq!(
        as_u64(&read["pressure"]),
        bits(particles.pressure.iter().copied())
    );
    assert_eq!(
        as_u64(&read["velocity"]),
        bits((0..n).flat_map(|i| embed(particles.u(i))))
    );
    assert_eq!(
        as_u64(&read["volume"]),
        bits(particles.volume.iter().copied())
    );
    let kinds: Vec<u64> = particles
        .kind
        .iter()
        .map(|k| match k {
            Kind::Fluid => 0,
            Kind::Wall => 1,
            Kind::Fictitious => 2,
        })
        .collect();
    assert_eq!(as_u64(&read["kind"]), kinds);
    let flags: Vec<u64> = (0..n)
        .map(|i| u64::from(solver.free_surface.get(i).copied().unwrap_or(false)))
        .collect();
    assert_eq!(as_u64(&read["free_surface"]), flags);
    assert!(flags.contains(&1), "a free surface is flagged");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_moving_2d_frame_reads_back_bit_for_bit() {
    // The dam break at a/20 after 50 steps: the column has started to fall.
    check::<2>(
        "dam-break.toml",
        &[
            "scene.spacing=0.0028575",
            "time.adaptive=false",
            "time.step=4e-4",
        ],
        50,
    );
}

#[test]
fn a_moving_3d_frame_reads_back_bit_for_bit() {
    check::<3>(
        "dam-break-3d.toml",
        &["time.adaptive=false", "time.step=6e-4"],
        40,
    );
}
