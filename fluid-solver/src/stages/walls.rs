//! Rigid walls made of particles at rest (`[[fluid.walls]]`).
//!
//! **Pressure.** Every wall particle w carries one pressure, an unknown of the PPE tied to
//! the fluid around it by the extrapolation of Adami, Hu & Adams (2012, J. Comput. Phys.
//! 231, 7057), with a_w = 0 for walls at rest:
//!
//!   p_w = Σ_f ω_wf [p_f + ρ (g − a_w) · (x_w − x_f)],  ω_wf = W(|x_w − x_f|) / Σ_f W,
//!
//! over the fluid particles f within the kernel support (p_w = 0 where there are none).
//! Fluid rows then treat wall neighbours like fluid ones: the Laplacian, the divergence
//! (with the wall's predicted velocity v_w + Δt g, the velocity the projection brings to
//! v_w under the hydrostatic gradient) and the gradient use p_w. A wall particle thus has
//! one pressure for all its fluid neighbours, which falls to zero where the wall meets the
//! free surface. (The pairwise extension p_j = p_i + ρ g · r_ij used before gave each fluid
//! particle its own hydrostatic continuation into the wall, also above the water line;
//! `docs/free-surface-stability.md`.)
//!
//! **Separation** (`fluid.wall_separation`, off by default; measured at 1.5 spacings). Where
//! the liquid has left a wall, the air between them is at p = 0, but the extrapolation above
//! would still hand the wall particle the pressure of the nearest liquid: in the corner of a
//! drained column the walls echoed one interior particle 0.74 d off the wall, its row saw no
//! pressure difference towards them, and the one-sided gradient of its fluid neighbours
//! drove a runaway (docs/free-surface-stability.md §2, "The corner event"). With the option,
//! a wall particle none of whose sources comes closer than the separation distance to the
//! wall's face layer, along the wall particle's normal, has no sources: p_w = 0. Liquid
//! touching a wall sits one spacing from the face layer, so nothing changes where it does.
//! Not the default: the flow it changes meets a pressure spike in the jet at the elastic
//! obstacle's face at d = 4 mm (measured there too, away from every wall).
//!
//! **Viscosity.** In the viscous term a wall particle takes the no-slip mirror of the fluid
//! velocity around it, −Σ_f ω_wf u_f ([`WallFrame::mirrored_velocity`]).
//!
//! **Impermeability of walls for free-surface particles.** A free-surface particle carries
//! p = 0 and no incompressibility row, so nothing in the PPE stops it from running into a
//! wall: at the toe of a dam break such particles sank through the floor (measured:
//! y = −0.03 m after 0.5 s at d = 10 mm) and the run failed. After the projection, a free-surface
//! particle closer than one spacing to a wall particle loses the part of its velocity that
//! points into the wall (an inelastic contact; it can only lower the kinetic energy). The
//! wall normal there is the kernel-weighted mean of the wall particles' normals. With
//! `fluid.wall_contact = "attached"` it loses the outward normal velocity too: the contact
//! line then runs along the wall. Without it, in the sloshing tank the free-surface
//! particle at the wall drifted off it whenever the surface there fell (0.03 m/s sideways
//! at d = 20 mm; its operators have no wall neighbours), a hole opened at the contact
//! line, and the run failed after four periods; attached, it ran eight.

use crate::kernel::Kernel;
use crate::neighbours::Neighbours;
use crate::operators::Stencil;
use crate::particles::{Kind, Particles};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The walls stage: the wall particles' normals (fixed: walls do not move).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Walls {
    /// Unit normal of every wall particle pointing into the wall, away from the open side
    /// (`wall_count × D`); zero deep inside a wall block, where the wall particles around
    /// are balanced.
    pub normals: Vec<f64>,
    /// `fluid.wall_contact = "attached"`: free-surface particles at a wall lose their whole
    /// normal velocity, not only the part into the wall.
    #[serde(default)]
    pub attached: bool,
    /// How far every wall particle lies below the outermost wall particle around it, along
    /// its normal (m; `wall_count`): 0 in the layer that faces the fluid, one spacing in the
    /// next. Empty when `separation` is 0, the only place it is read.
    #[serde(default)]
    pub depth: Vec<f64>,
    /// Separation distance (m; 0 = off): a wall particle none of whose fluid sources lies
    /// within it of the wall's face layer, along the normal, extrapolates no pressure.
    #[serde(default)]
    pub separation: f64,
}

/// Step-frozen wall data: the fluid particles each wall particle's pressure extrapolates from.
#[derive(Debug, Clone, Default)]
pub struct WallFrame {
    /// `wall_count + 1` offsets into `sources`.
    pub offsets: Vec<usize>,
    /// (fluid particle, ω_wf) pairs, ω summing to 1 per wall particle.
    pub sources: Vec<(u32, f64)>,
    /// The hydrostatic head Σ_f ω_wf g · (x_w − x_f) of every wall particle (m²/s²).
    pub head: Vec<f64>,
}

impl WallFrame {
    /// The (fluid particle, ω) sources of wall particle `w` (0-based among the walls).
    #[inline]
    pub fn sources(&self, w: usize) -> &[(u32, f64)] {
        &self.sources[self.offsets[w]..self.offsets[w + 1]]
    }

    /// The hydrostatic term Σ_f ω_wf g · (x_w − x_f) of wall particle `w`'s extrapolation.
    #[inline]
    pub fn pressure_head(&self, w: usize) -> f64 {
        self.head[w]
    }

    /// The predicted velocity wall particle `w` takes in the divergence of the PPE source:
    /// the fluid's (Shepard-interpolated u* of its sources) along the wall, the wall's own
    /// v_w + Δt g = Δt g across it (normal `n`):
    ///
    ///   u*_w = ũ* − (ũ* · n) n + (Δt g · n) n.
    ///
    /// The wall then closes the fluid's velocity field without a jump in the tangential
    /// component: with u*_w = Δt g throughout, fluid sliding along a wall saw a shear layer
    /// there, whose divergence on the disordered one-sided stencil is not zero; in the
    /// sloshing tank that spurious source drove an odd-even velocity mode up the wall
    /// column. At rest ũ* = Δt g and u*_w = Δt g, as before.
    pub fn predicted_velocity<const D: usize>(
        &self,
        predicted: &[f64],
        w: usize,
        normal: [f64; D],
        gravity_step: [f64; D],
    ) -> [f64; D] {
        let mut mean = [0.0; D];
        for &(f, omega) in self.sources(w) {
            for a in 0..D {
                mean[a] += omega * predicted[f as usize * D + a];
            }
        }
        let along: f64 = (0..D).map(|a| mean[a] * normal[a]).sum();
        let wall: f64 = (0..D).map(|a| gravity_step[a] * normal[a]).sum();
        std::array::from_fn(|a| mean[a] + (wall - along) * normal[a])
    }

    /// The velocity wall particle `w` takes in the viscous term: the no-slip mirror
    /// 2 v_w − Σ_f ω_wf u_f of the fluid around it, with v_w = 0 (Adami et al. 2012, §2.3).
    /// The shear at the wall is then that of a velocity vanishing on the wall face rather
    /// than at the wall particle, half a spacing or more further out.
    pub fn mirrored_velocity<const D: usize>(
        &self,
        particles: &Particles<D>,
        w: usize,
    ) -> [f64; D] {
        let mut mean = [0.0; D];
        for &(f, omega) in self.sources(w) {
            let u = particles.u(f as usize);
            for a in 0..D {
                mean[a] += omega * u[a];
            }
        }
        std::array::from_fn(|a| -mean[a])
    }
}

impl Walls {
    /// Normals of the wall particles of `particles`: the direction from each wall particle to
    /// the kernel-weighted centroid of its wall neighbours; with a separation distance
    /// `separation` (m, 0: off) also the wall particles' depths below the face layer.
    pub fn new<const D: usize>(
        particles: &Particles<D>,
        kernel: &Kernel,
        attached: bool,
        separation: f64,
    ) -> Self {
        let (nf, nw) = (particles.fluid_count, particles.wall_count);
        let walls_only: Vec<([f64; D], f64)> = (nf..nf + nw)
            .map(|w| (particles.x(w), particles.volume[w]))
            .collect();
        let set = Particles::<D>::from_parts(&[], &walls_only, &[]);
        let neighbours = Neighbours::build(&set, kernel.support_radius());
        let h = kernel.smoothing_length;
        let normals: Vec<f64> = (0..nw)
            .into_par_iter()
            .flat_map_iter(|w| {
                let n = super::plain_gradient(&set, &neighbours, kernel, w);
                let length = n.iter().map(|v| v * v).sum::<f64>().sqrt();
                // |n| ≈ 0.5/h next to a flat face; below 1e-3/h the neighbours are balanced.
                let scale = if length * h > 1e-3 { 1.0 / length } else { 0.0 };
                n.into_iter().map(move |v| v * scale)
            })
            .collect();
        let depth: Vec<f64> = if separation > 0.0 {
            (0..nw)
                .into_par_iter()
                .map(|w| {
                    let n: [f64; D] = std::array::from_fn(|a| normals[w * D + a]);
                    let (xw, rows) = (set.x(w), neighbours.of(w).iter());
                    rows.map(|&v| offset_along(&xw, &set.x(v as usize), &n))
                        .fold(0.0, f64::max)
                })
                .collect()
        } else {
            Vec::new()
        };
        Self {
            normals,
            attached,
            depth,
            separation,
        }
    }

    /// Normal of wall particle `w` (0-based among the walls).
    #[inline]
    pub fn normal<const D: usize>(&self, w: usize) -> [f64; D] {
        std::array::from_fn(|a| self.normals[w * D + a])
    }

    /// The extrapolation weights ω_wf and hydrostatic heads of every wall particle for the
    /// current positions.
    pub fn frame<const D: usize>(&self, stencil: Stencil<'_, D>, gravity: [f64; D]) -> WallFrame {
        let particles = stencil.particles;
        let nf = particles.fluid_count;
        let lists: Vec<(Vec<(u32, f64)>, f64)> = (nf..nf + particles.wall_count)
            .into_par_iter()
            .map(|w| {
                let xw = particles.x(w);
                let mut list: Vec<(u32, f64)> = stencil
                    .neighbours
                    .of(w)
                    .iter()
                    .filter(|&&f| (f as usize) < nf)
                    .map(|&f| {
                        let r = crate::operators::distance(&xw, &particles.x(f as usize));
                        (f, stencil.kernel.value(r))
                    })
                    .filter(|&(_, weight)| weight > 0.0)
                    .collect();
                if self.separation > 0.0 {
                    let n = self.normal::<D>(w - nf);
                    let gap = |f: u32| {
                        offset_along(&xw, &particles.x(f as usize), &n) - self.depth[w - nf]
                    };
                    if n.iter().any(|&v| v != 0.0)
                        && !list.iter().any(|&(f, _)| gap(f) < self.separation)
                    {
                        list.clear();
                    }
                }
                let total: f64 = list.iter().map(|e| e.1).sum();
                list.iter_mut().for_each(|e| e.1 /= total);
                let head: f64 = list
                    .iter()
                    .map(|&(f, omega)| {
                        let xf = particles.x(f as usize);
                        omega * (0..D).map(|a| gravity[a] * (xw[a] - xf[a])).sum::<f64>()
                    })
                    .sum();
                (list, head)
            })
            .collect();
        let mut frame = WallFrame {
            offsets: Vec::with_capacity(lists.len() + 1),
            sources: Vec::with_capacity(lists.iter().map(|l| l.0.len()).sum()),
            head: Vec::with_capacity(lists.len()),
        };
        frame.offsets.push(0);
        for (list, head) in lists {
            frame.sources.extend_from_slice(&list);
            frame.offsets.push(frame.sources.len());
            frame.head.push(head);
        }
        frame
    }

    /// Removes from the velocity `velocity` (fluid particles, `fluid × D`) of every
    /// free-surface particle within one `spacing` of a wall particle the component that
    /// points into the wall.
    pub fn enforce_contact<const D: usize>(
        &self,
        stencil: Stencil<'_, D>,
        free_surface: &[bool],
        spacing: f64,
        velocity: &mut [f64],
    ) {
        let attached = self.attached;
        velocity
            .par_chunks_mut(D)
            .enumerate()
            .filter(|(i, _)| free_surface[*i])
            .for_each(|(i, u)| {
                let Some((normal, closest)) = self.contact_normal(stencil, i) else {
                    return;
                };
                if closest >= spacing {
                    return;
                }
                let inward: f64 = (0..D).map(|a| u[a] * normal[a]).sum();
                if inward > 0.0 || attached {
                    for a in 0..D {
                        u[a] -= inward * normal[a];
                    }
                }
            });
    }

    /// The unit wall normal at fluid particle `i` (pointing into the wall), the
    /// kernel-weighted mean of the normals of its wall neighbours, and the distance to the
    /// closest of them; `None` without wall neighbours.
    pub fn contact_normal<const D: usize>(
        &self,
        stencil: Stencil<'_, D>,
        i: usize,
    ) -> Option<([f64; D], f64)> {
        let particles = stencil.particles;
        let nf = particles.fluid_count;
        let xi = particles.x(i);
        let mut normal = [0.0; D];
        let mut closest = f64::INFINITY;
        for &j in stencil.neighbours.of(i) {
            let j = j as usize;
            if particles.kind[j] != Kind::Wall {
                continue;
            }
            let r = crate::operators::distance(&xi, &particles.x(j));
            closest = closest.min(r);
            let weight = stencil.kernel.value(r);
            let n = self.normal::<D>(j - nf);
            for a in 0..D {
                normal[a] += weight * n[a];
            }
        }
        let length = normal.iter().map(|v| v * v).sum::<f64>().sqrt();
        (length > 0.0).then(|| (std::array::from_fn(|a| normal[a] / length), closest))
    }
}

/// (x_w − x) · n: how far x lies from x_w against the wall normal n (outwards, towards the
/// fluid).
#[inline]
fn offset_along<const D: usize>(xw: &[f64; D], x: &[f64; D], n: &[f64; D]) -> f64 {
    (0..D).map(|a| (xw[a] - x[a]) * n[a]).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::KernelShape;

    const D_SPACING: f64 = 0.01;

    /// A floor of four layers of wall particles (at y = −d/2 … −7d/2, as the scenes' floors)
    /// under one fluid particle at height `y`, and the walls' extrapolation sources with the
    /// separation distance `separation` (spacings; 0: off).
    fn floor_under(y: f64, separation: f64) -> (Walls, WallFrame, usize) {
        let d = D_SPACING;
        let mut wall = Vec::new();
        for layer in 0..4 {
            for k in -6..=6 {
                wall.push(([k as f64 * d, -(layer as f64 + 0.5) * d], d * d));
            }
        }
        let particles = Particles::<2>::from_parts(&[([0.0, y], d * d)], &wall, &[]);
        let kernel = Kernel::new(KernelShape::WendlandC2, 1.3 * d, 2);
        let neighbours = Neighbours::build(&particles, kernel.support_radius());
        let walls = Walls::new(&particles, &kernel, false, separation * d);
        let stencil = Stencil {
            particles: &particles,
            neighbours: &neighbours,
            kernel: &kernel,
        };
        let frame = walls.frame(stencil, [0.0, -9.81]);
        (walls, frame, wall.len())
    }

    #[test]
    fn a_wall_extrapolates_from_the_liquid_on_it_and_not_from_liquid_that_left_it() {
        let d = D_SPACING;
        // Resting on the floor (one spacing above the face layer): every wall particle
        // within the kernel support extrapolates from it, the deeper layers too.
        let (walls, resting, count) = floor_under(0.5 * d, 1.5);
        let centre = 6; // the face-layer particle under the fluid particle
        assert!((walls.depth[centre]).abs() < 1e-12);
        assert!((walls.depth[centre + 13] - d).abs() < 1e-12);
        // (The third and fourth layers lie beyond the kernel support of liquid on the floor.)
        let wet = |frame: &WallFrame| (0..count).filter(|&w| !frame.sources(w).is_empty()).count();
        // Within the support 2.6 d: five particles of the face layer, three of the next.
        assert_eq!(wet(&resting), 8);
        assert_eq!(resting.sources(centre + 13).len(), 1);
        // Lifted to 1.6 spacings above the face layer: a gap of air under it, so no wall
        // particle echoes its pressure.
        let (_, lifted, _) = floor_under(1.1 * d, 1.5);
        assert_eq!(wet(&lifted), 0);
        // 1.4 spacings: still in contact.
        let (_, near, _) = floor_under(0.9 * d, 1.5);
        assert!(!near.sources(centre).is_empty());
        // The rule off: the lifted particle is echoed as before, and no depths are kept.
        let (off, echoed, _) = floor_under(1.1 * d, 0.0);
        assert!(off.depth.is_empty());
        assert!(wet(&echoed) > 0 && !echoed.sources(centre).is_empty());
    }
}
