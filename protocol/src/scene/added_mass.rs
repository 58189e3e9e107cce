//! An upper bound on the added-mass ratio of a coupled scene, from its geometry alone.
//!
//! A partitioned Dirichlet–Neumann iteration multiplies the interface error by about −μ,
//! μ the eigenvalues of (M_s + βΔt²K)⁻¹ M_a (physics notes §6). M_a is the fluid's added
//! mass: the kinetic energy of the flow the structure's velocity v sets up is ½ vᵀ M_a v.
//! Kelvin's minimum-energy theorem says that of all incompressible flows that meet the
//! structure's normal velocity and do not cross rigid walls, the potential flow has the least
//! kinetic energy. The plug flow that moves every water column straight along the beam's
//! normal with the velocity of the beam below it, up to the free surface where it ends, is
//! such a flow (its columns slide past each other and along side walls). Its kinetic energy is
//! ½ ρ_f ∫ ℓ(s) v(s)² ds, ℓ(s) the height of water over the beam at s, so
//! vᵀ M_a v ≤ ρ_f ℓ_max ∫ v² ds. The beam's translational mass alone is ρ_s h ∫ v² ds per unit
//! width and K is positive semi-definite, hence
//!
//!   μ_max ≤ ρ_f ℓ_max / (ρ_s h).
//!
//! The bound is sharp when the first mode moves nearly uniformly and βΔt²K is small against
//! M_s; the benchmark's measured μ_max (≈ 9–11, physics notes §6) is 0.6–0.7 of its 14.8.
//! Where a column ends at a wall or a rigid body instead of a free surface, no plug flow exists
//! (the enclosed case) and there is no bound.

use super::Scene;
use super::fluid::Block;

/// The bound and what it rests on.
#[derive(Debug, Clone, PartialEq)]
pub struct Bound {
    /// ρ_f ℓ_max / (ρ_s h), the largest over the beams.
    pub mu: f64,
    /// The beam that gives it.
    pub beam: usize,
    /// ℓ_max over that beam (m): its deepest water column, both faces together.
    pub column: f64,
    /// ρ_s h of that beam (kg/m²).
    pub mass_per_area: f64,
}

impl std::fmt::Display for Bound {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "μ_max ≤ ρ_f ℓ / (ρ_s h) = {:.4} (beam {}: {:.4} m of water over {:.4} kg/m² of plate)",
            self.mu, self.beam, self.column, self.mass_per_area
        )
    }
}

/// The bound for a coupled scene (2D or 3D), or why there is none.
///
/// In 3D a beam moves in both directions across its axis: along its height direction e_h
/// the plug flow stands on the two faces of width b, along e_b = t × e_h on the two faces
/// of height h. The two flows fill disjoint columns, so their energies add, and with the
/// beam's mass ρ_s b h per length
///
///   μ_max ≤ max(ρ_f ℓ_h / (ρ_s h), ρ_f ℓ_b / (ρ_s b)),
///
/// ℓ_h, ℓ_b the deepest water over the faces (both faces of a direction together, the
/// largest over the axis and across the face: by Cauchy–Schwarz this also covers the
/// rotation of the section about the axis, whose face velocities vary across the face).
/// In 2D only e_h moves and b is the unit depth.
pub fn bound(scene: &Scene) -> Result<Bound, String> {
    let (Some(fluid), Some(structure)) = (&scene.fluid, &scene.structure) else {
        return Err("not a coupled scene".into());
    };
    let dim = scene.scene.dimension;
    if !(dim == 2 || dim == 3) {
        return Err(format!("no bound for dimension {dim}"));
    }
    let d = scene.scene.spacing;
    let obstacles: Vec<(&[f64], &[f64])> = fluid
        .walls
        .iter()
        .map(|w| (&w.min[..], &w.max[..]))
        .chain(fluid.rigid_bodies.iter().map(|b| (&b.min[..], &b.max[..])))
        .collect();
    let in_box =
        |p: [f64; 3], min: &[f64], max: &[f64]| (0..dim).all(|a| p[a] >= min[a] && p[a] <= max[a]);
    let in_water = |p: [f64; 3]| {
        fluid
            .blocks
            .iter()
            .any(|b: &Block| in_box(p, &b.min, &b.max))
            && !obstacles.iter().any(|(lo, hi)| in_box(p, lo, hi))
    };
    let in_obstacle = |p: [f64; 3]| obstacles.iter().any(|(lo, hi)| in_box(p, lo, hi));
    let embed =
        |v: &[f64]| -> [f64; 3] { std::array::from_fn(|a| v.get(a).copied().unwrap_or(0.0)) };
    let mut best: Option<Bound> = None;
    for (i, beam) in structure.beams.iter().enumerate() {
        let (start, end) = (embed(&beam.start), embed(&beam.end));
        let axis: [f64; 3] = std::array::from_fn(|a| end[a] - start[a]);
        let length = dot3(axis, axis).sqrt();
        let t = axis.map(|v| v / length);
        let Some(e_h) = height_direction(dim, t, beam.height_direction.as_deref()) else {
            return Err(format!(
                "beam {i}: its height direction is parallel to its axis"
            ));
        };
        let e_b = cross3(t, e_h);
        let width = beam.width.unwrap_or(1.0);
        // (direction of motion, thickness along it, direction across the face, face extent)
        let mut directions = vec![(e_h, beam.height, e_b, width)];
        if dim == 3 {
            directions.push((e_b, width, e_h, beam.height));
        }
        let stations = (length / d).round().max(1.0) as usize;
        for (m, thickness, across, extent) in directions {
            // Which faces can be wet: `free_side` names the one with the lower or higher
            // coordinate along y (below/above) or x (left/right).
            let faces: Vec<f64> = [1.0, -1.0]
                .into_iter()
                .filter(|&sign: &f64| match beam.free_side.axis() {
                    None => true,
                    Some((axis, side)) => sign * m[axis] * side <= 0.0 || m[axis] == 0.0,
                })
                .collect();
            let across_stations = if dim == 2 {
                1
            } else {
                (extent / d).round().max(1.0) as usize
            };
            let mut column_max: f64 = 0.0;
            for k in 0..stations {
                let s = (k as f64 + 0.5) / stations as f64 * length;
                for w in 0..across_stations {
                    let offset = if dim == 2 {
                        0.0
                    } else {
                        ((w as f64 + 0.5) / across_stations as f64 - 0.5) * extent
                    };
                    let on_axis: [f64; 3] =
                        std::array::from_fn(|a| start[a] + s * t[a] + offset * across[a]);
                    let mut column = 0.0;
                    for &sign in &faces {
                        let n = m.map(|v| sign * v);
                        let face = 0.5 * thickness;
                        let at =
                            |r: f64| -> [f64; 3] { std::array::from_fn(|a| on_axis[a] + r * n[a]) };
                        // March in half spacings from half a spacing off the face while in water.
                        let step = 0.5 * d;
                        let mut r = face + step;
                        if !in_water(at(r)) {
                            continue;
                        }
                        while in_water(at(r + step)) {
                            r += step;
                        }
                        // The water ends between r and r + step: find where, to well below d.
                        let (mut inside, mut outside) = (r, r + step);
                        for _ in 0..40 {
                            let mid = 0.5 * (inside + outside);
                            if in_water(at(mid)) {
                                inside = mid;
                            } else {
                                outside = mid;
                            }
                        }
                        if (1..=2).any(|j| in_obstacle(at(r + j as f64 * step))) {
                            return Err(format!(
                                "the water over beam {i} at {s:.3} m from its start ends at a wall, not at a free surface (enclosed water has no bound)"
                            ));
                        }
                        column += inside - face;
                    }
                    column_max = column_max.max(column);
                }
            }
            let mass_per_area = structure.material.density * thickness;
            let mu = fluid.density * column_max / mass_per_area;
            if best.as_ref().is_none_or(|b| mu > b.mu) {
                best = Some(Bound {
                    mu,
                    beam: i,
                    column: column_max,
                    mass_per_area,
                });
            }
        }
    }
    best.ok_or_else(|| "the scene has no beams".into())
}

fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a.iter().zip(&b).map(|(x, y)| x * y).sum()
}

fn cross3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The unit height direction e_h ⟂ t as the structure solver builds it: in 2D the in-plane
/// normal ẑ × t; in 3D the given direction (default global y, or x for a beam along y) made
/// orthogonal to t. `None` if that direction is parallel to t.
fn height_direction(dim: usize, t: [f64; 3], given: Option<&[f64]>) -> Option<[f64; 3]> {
    if dim == 2 {
        return Some([-t[1], t[0], 0.0]);
    }
    let direction: [f64; 3] = match given {
        Some(v) => std::array::from_fn(|a| v.get(a).copied().unwrap_or(0.0)),
        None if t[1].abs() < 0.9 => [0.0, 1.0, 0.0],
        None => [1.0, 0.0, 0.0],
    };
    let along = dot3(direction, t);
    let normal: [f64; 3] = std::array::from_fn(|a| direction[a] - along * t[a]);
    let length = dot3(normal, normal).sqrt();
    (length > 1e-9 * dot3(direction, direction).sqrt().max(f64::MIN_POSITIVE))
        .then(|| normal.map(|v| v / length))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn benchmark(sets: &[&str]) -> Scene {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/hydrostatic-plate.toml");
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Scene::load(&file, &sets).expect("the benchmark scene")
    }

    #[test]
    fn the_benchmark_bound_is_its_water_column_over_the_plate_mass() {
        // ρ_f H / (ρ_s h) = 1000 · 2 / (2700 · 0.05) = 14.81.
        let b = bound(&benchmark(&[])).unwrap();
        assert!((b.column - 2.0).abs() < 1e-9, "{b}");
        assert!((b.mu - 2000.0 / 135.0).abs() < 1e-9, "{b}");
        // A lighter plate raises it in proportion.
        let light = bound(&benchmark(&["structure.material.density=100.0"])).unwrap();
        assert!((light.mu / b.mu - 27.0).abs() < 1e-9, "{light}");
    }

    /// The benchmark extruded into a channel `channel` wide (z) with walls down to
    /// y = −0.15 m, its plate's axis along x at height `y` and depth `z`, `width` wide, with
    /// `extra` lines added to the beam.
    fn benchmark_3d(tag: &str, channel: f64, y: f64, z: f64, width: f64, extra: &str) -> Scene {
        let text = format!(
            r#"
[scene]
name = "benchmark-3d"
dimension = 3
spacing = 0.01
gravity = [0.0, -9.81, 0.0]
[time]
step = 5.0e-4
end = 0.01
[fluid]
density = 1000.0
effects = ["gravity", "free-surface", "walls", "fictitious-bodies"]
[[fluid.blocks]]
min = [0.0, 0.0, 0.0]
max = [1.0, 2.0, {channel}]
[[fluid.walls]]
min = [-0.04, -0.15, -0.04]
max = [0.0, 2.2, {back}]
[[fluid.walls]]
min = [1.0, -0.15, -0.04]
max = [1.04, 2.2, {back}]
[[fluid.walls]]
min = [0.0, -0.15, -0.04]
max = [1.0, 2.2, 0.0]
[[fluid.walls]]
min = [0.0, -0.15, {channel}]
max = [1.0, 2.2, {back}]
[structure]
[structure.material]
density = 2700.0
young = 6.75e10
poisson = 0.34
[[structure.beams]]
start = [0.0, {y}, {z}]
end = [1.0, {y}, {z}]
elements = 20
height = 0.05
width = {width}
start_support = "clamped"
end_support = "clamped"
{extra}
"#,
            back = channel + 0.04,
        );
        Scene::parse(&text, Path::new(&format!("{tag}.toml")), &[]).expect("the 3D scene")
    }

    const BELOW: &str = "free_side = \"below\"";

    #[test]
    fn the_benchmark_extruded_into_a_channel_has_the_2d_bound() {
        // The plate (height 0.05 m along y) spans the channel: its side faces touch the
        // channel's walls (no water beside them), and the column over its top is the 2 m of
        // water, as in 2D: ρ_f H / (ρ_s h) = 14.81.
        let b = bound(&benchmark_3d("span", 0.1, -0.025, 0.05, 0.1, BELOW)).unwrap();
        assert!((b.column - 2.0).abs() < 1e-9, "{b}");
        assert!((b.mu - 2000.0 / 135.0).abs() < 1e-9, "{b}");
    }

    #[test]
    fn a_3d_plate_on_edge_is_bounded_through_its_width() {
        // Height 0.05 m along z spanning a 0.05 m channel, width 0.1 m along y (e_b = x × z
        // = −y): the water stands on its 0.1 m-thick edge, ρ_f H / (ρ_s b) = 7.41.
        let b = bound(&benchmark_3d(
            "edge",
            0.05,
            -0.05,
            0.025,
            0.1,
            "free_side = \"below\"\nheight_direction = [0.0, 0.0, 1.0]",
        ))
        .unwrap();
        assert!((b.column - 2.0).abs() < 1e-9, "{b}");
        assert!((b.mu - 2000.0 / 270.0).abs() < 1e-9, "{b}");
    }

    #[test]
    fn a_3d_plate_with_water_beside_it_up_to_walls_has_no_bound() {
        // The plate of the first test in mid-water (y = 1 m) and in a channel twice its
        // width: the water beside it runs sideways into the channel's walls, so no plug
        // flow carries its sideways motion.
        let e = bound(&benchmark_3d("narrow", 0.2, 1.0, 0.05, 0.1, "")).unwrap_err();
        assert!(e.contains("ends at a wall"), "{e}");
    }

    #[test]
    fn enclosed_water_has_no_bound() {
        // The lid on the water (scenes/hard/enclosed.toml) is refused by the scene check;
        // with the lid 0.2 m above the water the columns end at the free surface again.
        let open = benchmark(&[]);
        let mut closed = open.clone();
        closed.fluid.as_mut().unwrap().walls.push(Block {
            min: vec![-0.04, 2.0],
            max: vec![1.04, 2.04],
            wave: None,
        });
        let e = bound(&closed).unwrap_err();
        assert!(e.contains("ends at a wall"), "{e}");
    }
}
