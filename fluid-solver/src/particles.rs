//! The particle set as structure-of-arrays, generic over the dimension `D`.
//!
//! Particles are stored in three contiguous ranges: fluid `[0, fluid)`, wall
//! `[fluid, fluid + wall)` and fictitious `[fluid + wall, len)`. Fictitious particles keep
//! the order of the structure's declaration. Vector fields are flat, particle-major
//! (`[x0, y0, x1, y1, …]`), like the protocol's buffers.

use serde::{Deserialize, Serialize};

/// What a particle represents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Kind {
    /// A real fluid particle (set P_f of the paper).
    Fluid,
    /// A rigid wall (dummy) particle at rest.
    Wall,
    /// A fictitious fluid particle filling a structure (set P_s).
    Fictitious,
}

/// Particle fields. Units: m, m/s, Pa, m^D (m² per unit depth in 2D).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Particles<const D: usize> {
    /// Positions (m), `len × D`.
    pub position: Vec<f64>,
    /// Velocities (m/s), `len × D`.
    pub velocity: Vec<f64>,
    /// Pressure (Pa).
    pub pressure: Vec<f64>,
    /// Volume V (m^D).
    pub volume: Vec<f64>,
    /// Kind of every particle.
    pub kind: Vec<Kind>,
    /// Protocol flags of fictitious particles (see `protocol::FLAG_FREE_SIDE`); 0 otherwise.
    pub flags: Vec<u32>,
    /// Number of fluid particles (the first range).
    pub fluid_count: usize,
    /// Number of wall particles (the second range).
    pub wall_count: usize,
}

impl<const D: usize> Particles<D> {
    /// Total number of particles.
    pub fn len(&self) -> usize {
        self.volume.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.volume.is_empty()
    }

    /// Number of fictitious particles (the last range).
    pub fn fictitious_count(&self) -> usize {
        self.len() - self.fluid_count - self.wall_count
    }

    /// Index of the first fictitious particle.
    pub fn fictitious_start(&self) -> usize {
        self.fluid_count + self.wall_count
    }

    /// Position of particle `i`.
    #[inline]
    pub fn x(&self, i: usize) -> [f64; D] {
        std::array::from_fn(|a| self.position[i * D + a])
    }

    /// Velocity of particle `i`.
    #[inline]
    pub fn u(&self, i: usize) -> [f64; D] {
        std::array::from_fn(|a| self.velocity[i * D + a])
    }

    fn push(&mut self, x: [f64; D], volume: f64, kind: Kind, flags: u32) {
        self.position.extend_from_slice(&x);
        self.velocity.extend_from_slice(&[0.0; D]);
        self.pressure.push(0.0);
        self.volume.push(volume);
        self.kind.push(kind);
        self.flags.push(flags);
    }

    /// Builds a set from fluid, wall and fictitious particle lists (positions and volumes;
    /// fictitious particles also carry flags). Velocities and pressures start at zero.
    pub fn from_parts(
        fluid: &[([f64; D], f64)],
        wall: &[([f64; D], f64)],
        fictitious: &[([f64; D], f64, u32)],
    ) -> Self {
        let mut set = Self::default();
        for &(x, v) in fluid {
            set.push(x, v, Kind::Fluid, 0);
        }
        for &(x, v) in wall {
            set.push(x, v, Kind::Wall, 0);
        }
        for &(x, v, f) in fictitious {
            set.push(x, v, Kind::Fictitious, f);
        }
        set.fluid_count = fluid.len();
        set.wall_count = wall.len();
        set
    }
}

/// The points of the scene's lattice — cell centres (k + ½) d, k integer, in every direction —
/// that lie in the box `[min, max]`. Every box of a scene (water, walls, bodies) shares this
/// one lattice, so a box whose faces are not multiples of d still sits flush against its
/// neighbours instead of leaving a gap.
pub fn lattice<const D: usize>(min: [f64; D], max: [f64; D], spacing: f64) -> Vec<[f64; D]> {
    // Index range of the centres inside [min, max]; the tolerance keeps faces that are
    // multiples of d from gaining or losing a layer through round-off.
    let tolerance = 1e-9;
    let first: [i64; D] =
        std::array::from_fn(|a| (min[a] / spacing - 0.5 - tolerance).ceil() as i64);
    let counts: [usize; D] = std::array::from_fn(|a| {
        let last = (max[a] / spacing - 0.5 + tolerance).floor() as i64;
        (last - first[a] + 1).max(0) as usize
    });
    let total: usize = counts.iter().product();
    let mut points = Vec::with_capacity(total);
    for flat in 0..total {
        let mut rest = flat;
        let mut x = [0.0; D];
        for a in 0..D {
            let k = (rest % counts[a]) as i64;
            rest /= counts[a];
            x[a] = ((first[a] + k) as f64 + 0.5) * spacing;
        }
        points.push(x);
    }
    points
}

#[cfg(test)]
mod lattice_tests {
    use super::lattice;

    #[test]
    fn boxes_share_the_global_lattice_of_cell_centres() {
        let xs = |min: f64, max: f64, d: f64| -> Vec<f64> {
            lattice::<1>([min], [max], d)
                .into_iter()
                .map(|p| p[0])
                .collect()
        };
        // Aligned box: 100 centres from d/2.
        let water = xs(0.0, 1.0, 0.01);
        assert_eq!(water.len(), 100);
        assert!((water[0] - 0.005).abs() < 1e-15 && (water[99] - 0.995).abs() < 1e-12);
        // A 0.04 m wall at d = 6.25 mm: six layers, the last one d/2 from the water.
        let wall = xs(-0.04, 0.0, 0.00625);
        assert_eq!(wall.len(), 6);
        assert!((wall[5] + 0.003125).abs() < 1e-15, "{wall:?}");
        assert!((wall[0] + 0.034375).abs() < 1e-15, "{wall:?}");
        // The right wall from x = 1: flush on its left face.
        let right = xs(1.0, 1.04, 0.00625);
        assert_eq!(right.len(), 6);
        assert!((right[0] - 1.003125).abs() < 1e-12, "{right:?}");
        // An empty box is empty.
        assert!(xs(0.001, 0.002, 0.01).is_empty());
    }
}
