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

/// The bound for a 2D coupled scene, or why there is none.
pub fn bound(scene: &Scene) -> Result<Bound, String> {
    let (Some(fluid), Some(structure)) = (&scene.fluid, &scene.structure) else {
        return Err("not a coupled scene".into());
    };
    if scene.scene.dimension != 2 {
        return Err("the geometric bound is implemented for 2D scenes".into());
    }
    let d = scene.scene.spacing;
    let obstacles: Vec<(&[f64], &[f64])> = fluid
        .walls
        .iter()
        .map(|w| (&w.min[..], &w.max[..]))
        .chain(fluid.rigid_bodies.iter().map(|b| (&b.min[..], &b.max[..])))
        .collect();
    let in_box =
        |p: [f64; 2], min: &[f64], max: &[f64]| (0..2).all(|a| p[a] >= min[a] && p[a] <= max[a]);
    let in_water = |p: [f64; 2]| {
        fluid
            .blocks
            .iter()
            .any(|b: &Block| in_box(p, &b.min, &b.max))
            && !obstacles.iter().any(|(lo, hi)| in_box(p, lo, hi))
    };
    let in_obstacle = |p: [f64; 2]| obstacles.iter().any(|(lo, hi)| in_box(p, lo, hi));
    let mut best: Option<Bound> = None;
    for (i, beam) in structure.beams.iter().enumerate() {
        let axis = [beam.end[0] - beam.start[0], beam.end[1] - beam.start[1]];
        let length = axis[0].hypot(axis[1]);
        let t = [axis[0] / length, axis[1] / length];
        let normal = [-t[1], t[0]];
        // Which faces can be wet: `free_side` names the one with the lower or higher
        // coordinate along y (below/above) or x (left/right).
        let faces: Vec<f64> = [1.0, -1.0]
            .into_iter()
            .filter(|&sign: &f64| match beam.free_side.axis() {
                None => true,
                Some((axis, side)) => sign * normal[axis] * side <= 0.0 || normal[axis] == 0.0,
            })
            .collect();
        let stations = (length / d).round().max(1.0) as usize;
        let mut column_max: f64 = 0.0;
        for k in 0..stations {
            let s = (k as f64 + 0.5) / stations as f64 * length;
            let on_axis = [beam.start[0] + s * t[0], beam.start[1] + s * t[1]];
            let mut column = 0.0;
            for &sign in &faces {
                let n = [sign * normal[0], sign * normal[1]];
                let face = 0.5 * beam.height;
                let at = |r: f64| [on_axis[0] + r * n[0], on_axis[1] + r * n[1]];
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
                        "the water over beam {i} at {:.3} m from its start ends at a wall, not at a free surface (enclosed water has no bound)",
                        s
                    ));
                }
                column += inside - face;
            }
            column_max = column_max.max(column);
        }
        let mass_per_area = structure.material.density * beam.height;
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
    best.ok_or_else(|| "the scene has no beams".into())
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
