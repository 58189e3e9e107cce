//! Free-surface detection: which fluid particles carry the Dirichlet condition p = 0.
//!
//! A fluid particle is on the free surface when any of these holds:
//! * it has fewer than D + 1 neighbours (no operator can be built on it);
//! * its uncorrected position divergence ∇·r = Σ_j V_j |W′/r| |r_ij|² (= D in a full
//!   neighbourhood) is below `threshold` × D (Lind et al. 2012 use 0.75);
//! * some cone of half-angle `cone_angle` around it holds no particle of any kind within
//!   the kernel support (an open sector of air).
//!
//! The cone test catches what ∇·r misses where the surface meets a wall: wall particles fill
//! the neighbourhood's sum, so a particle at the toe of a dam break (air above and ahead,
//! the floor below) or at a wall-surface corner can have ∇·r above the threshold and yet an
//! air gap of 90° or more. Treated as interior, such a particle gets an incompressibility
//! row on a one-sided stencil, whose pressure swings by 10⁴–10⁶ Pa from one step to the
//! next (measured in the dam break at d = 10 mm: the toe particle's row went to −1.3 MPa
//! and threw it off at 40 m/s). The test runs only where ∇·r < 0.9 D: an empty cone of
//! half-angle 45° removes at least 15 % (3D) to 25 % (2D) of a full neighbourhood's sum.
//!
//! In the cone test a *dry* wall particle — one with no fluid neighbour at or above its own
//! height less d/2 (along −g), the part of a wall that stands above the water — is air, not
//! a neighbour: it bounds the air, it does not fill it. Where the surface meets two walls
//! (the edges of a 3D tank) the walls above the water otherwise close every 45° cone over
//! the corner particle, whose ∇·r (2.47 in a resting cube at d = 50 mm, 3 inside) is above
//! the threshold 2.25: it became an interior particle on a one-sided stencil, and from
//! t ≈ 2.5 s a mode grew from round-off at the four corners, ×8.9 every 0.5 s, to 4.7e-3 m/s
//! at 6 s (docs/free-surface-stability.md §3b).

use crate::operators::Stencil;
use crate::particles::Kind;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Free-surface detection settings (`fluid.free_surface_threshold`, `fluid.free_surface_cone_angle`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FreeSurface {
    /// ∇·r threshold as a fraction of the dimension D.
    pub threshold: f64,
    /// Half-angle of the empty cone that marks an air gap (degrees); 0 disables the test.
    pub cone_angle: f64,
    /// Unit vector against gravity (empty without gravity): wall particles above every
    /// fluid neighbour of theirs are dry and do not close a cone of air.
    #[serde(default)]
    pub up: Vec<f64>,
    /// ν_s (m²/s) of the free surface's normal viscous stress p = 2 ρ ν_s ∂u_n/∂n
    /// (`fluid.free_surface_damping` β times √(|g| d) d); 0 keeps p = 0.
    #[serde(default)]
    pub damping: f64,
}

/// The cone test runs only on particles whose ∇·r is below this fraction of D.
const CONE_SCREEN: f64 = 0.9;

impl FreeSurface {
    /// Flags every fluid particle on the free surface.
    pub fn detect<const D: usize>(&self, stencil: Stencil<'_, D>) -> Vec<bool> {
        let directions = cone_directions::<D>();
        (0..stencil.particles.fluid_count)
            .into_par_iter()
            .map(|i| self.faces_air(stencil, i, &directions))
            .collect()
    }

    /// The particles among `candidates` (any kind) that face air by the same tests as the
    /// fluid's free surface: the fictitious particles on a body's dry faces.
    pub fn open_to_air<const D: usize>(
        &self,
        stencil: Stencil<'_, D>,
        candidates: &[usize],
    ) -> Vec<usize> {
        let directions = cone_directions::<D>();
        candidates
            .par_iter()
            .copied()
            .filter(|&i| self.faces_air(stencil, i, &directions))
            .collect()
    }

    /// Whether wall particle `j` is dry: no fluid neighbour of it lies at or above its
    /// height less half its spacing (never without gravity). Evaluated only for the wall
    /// neighbours of cone-test candidates, a few particles at the surface.
    fn dry<const D: usize>(&self, stencil: Stencil<'_, D>, j: usize) -> bool {
        if self.up.len() != D {
            return false;
        }
        let particles = stencil.particles;
        let xj = particles.x(j);
        let spacing = particles.volume[j].powf(1.0 / D as f64);
        let height = |x: &[f64; D]| (0..D).map(|a| x[a] * self.up[a]).sum::<f64>();
        let floor = height(&xj) - 0.5 * spacing;
        !stencil.neighbours.of(j).iter().any(|&f| {
            let f = f as usize;
            particles.kind[f] == Kind::Fluid && height(&particles.x(f)) >= floor
        })
    }

    /// The three tests of the module's description on particle `i`.
    fn faces_air<const D: usize>(
        &self,
        stencil: Stencil<'_, D>,
        i: usize,
        directions: &[[f64; D]],
    ) -> bool {
        if stencil.neighbours.of(i).len() <= D {
            return true;
        }
        let dimension = D as f64;
        let divergence = position_divergence(stencil, i);
        if divergence < self.threshold * dimension {
            return true;
        }
        self.cone_angle > 0.0
            && divergence < CONE_SCREEN * dimension
            && has_empty_cone(
                stencil,
                i,
                directions,
                self.cone_angle.to_radians().cos(),
                |j| stencil.particles.kind[j] == Kind::Wall && self.dry(stencil, j),
            )
    }
}

/// The uncorrected ∇·r = Σ_j V_j |W′/r| |r_ij|² (= D inside a full neighbourhood).
pub fn position_divergence<const D: usize>(stencil: Stencil<'_, D>, i: usize) -> f64 {
    let particles = stencil.particles;
    let xi = particles.x(i);
    let term = |j: usize, factor: f64, r: f64| -particles.volume[j] * factor * r * r;
    let of = stencil.neighbours.of(i).iter().map(|&j| {
        let j = j as usize;
        (j, crate::operators::distance(&xi, &particles.x(j)))
    });
    match stencil.neighbours.factors(i) {
        Some(factors) => of.zip(factors).map(|((j, r), &f)| term(j, f, r)).sum(),
        None => of
            .map(|(j, r)| term(j, stencil.kernel.gradient_factor(r), r))
            .sum(),
    }
}

/// Whether one of `directions` has no neighbour of `i` within the cone of cos(half-angle)
/// `cos`; neighbours for which `air` holds do not count.
fn has_empty_cone<const D: usize>(
    stencil: Stencil<'_, D>,
    i: usize,
    directions: &[[f64; D]],
    cos: f64,
    air: impl Fn(usize) -> bool,
) -> bool {
    let particles = stencil.particles;
    let xi = particles.x(i);
    let offsets: Vec<([f64; D], f64)> = stencil
        .neighbours
        .of(i)
        .iter()
        .filter(|&&j| !air(j as usize))
        .map(|&j| {
            let xj = particles.x(j as usize);
            let r: [f64; D] = std::array::from_fn(|a| xj[a] - xi[a]);
            (r, r.iter().map(|v| v * v).sum::<f64>().sqrt())
        })
        .collect();
    directions.iter().any(|d| {
        offsets
            .iter()
            .all(|(r, length)| (0..D).map(|a| r[a] * d[a]).sum::<f64>() < length * cos)
    })
}

/// Cone axes: 24 directions 15° apart in 2D, 64 near-uniform directions (Fibonacci sphere)
/// in 3D — both well inside a 45° half-angle, so an open sector of that size is found.
fn cone_directions<const D: usize>() -> Vec<[f64; D]> {
    if D == 2 {
        let count = 24;
        (0..count)
            .map(|k| {
                let angle = std::f64::consts::TAU * k as f64 / count as f64;
                std::array::from_fn(|a| if a == 0 { angle.cos() } else { angle.sin() })
            })
            .collect()
    } else {
        let count = 64;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..count)
            .map(|k| {
                let z = 1.0 - 2.0 * (k as f64 + 0.5) / count as f64;
                let radius = (1.0 - z * z).sqrt();
                let angle = golden * k as f64;
                std::array::from_fn(|a| match a {
                    0 => radius * angle.cos(),
                    1 => radius * angle.sin(),
                    _ => z,
                })
            })
            .collect()
    }
}
