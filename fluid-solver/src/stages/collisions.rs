//! Particle collisions: a kinematic guard against fluid particles running into each other
//! (the `collisions` effect), after the collision models of particle methods — the MPS
//! collision model (Koshizuka, Nobe & Oka 1998, Int. J. Numer. Methods Fluids 26, 751) and
//! its SPH form by Kruisbrink, Korzilius, Pearce & Morvan (2018, J. Appl. Math. Phys.
//! 6(9), doi:10.4236/jamp.2018.69158).
//!
//! After the projection (eq. 20), every pair of fluid particles closer than `distance` × d
//! that is approaching, (u_i − u_j)·e_ij < 0 with e_ij = (x_i − x_j)/|x_i − x_j|, exchanges
//! momentum as two equal masses in a collision with restitution e:
//!
//!   u_i ← u_i − ½ (1 + e) Σ_j min(0, (u_i − u_j)·e_ij) e_ij.
//!
//! All pairs are resolved at once from the projected velocities (one Jacobi pass), each
//! pair symmetrically, so the total momentum is unchanged; the kinetic energy of an
//! isolated pair falls by ¼ (1 − e²) m ((u_i − u_j)·e_ij)², and the pass never adds energy
//! to a pair. Particles at the lattice spacing and separating pairs are untouched, so a
//! tank at rest and any smooth flow are left alone.
//!
//! A wall particle, or a fictitious particle s of a body, closer than `distance` × d is a
//! partner of infinite mass moving with its own velocity v_s (zero for the walls, which are
//! at rest; the body velocity of the step, the structure's, for a body): the fluid particle
//! loses its approach speed relative to it and rebounds with restitution e,
//!
//!   u_i ← u_i − (1 + e) min(0, (u_i − v_s)·e_is) e_is,
//!
//! in the same pass. The PPE keeps fluid particles out of walls and bodies only through the
//! pressure, and in a thin fast sheet that is not enough: in the outflow under the elastic
//! gate (`scenes/elastic-gate.toml`, d = 1 mm) an interior fluid particle ran along the
//! floor 0.47 d from a wall particle, below the floor's face, at step 800, and was thrown
//! up at 4.1 m/s at step 1 003; at the gate's lower end a fluid particle ran into the gate,
//! 1.9 d → 0.21 d from the nearest fictitious particle over 160 steps, and with 19–21
//! fictitious neighbours its pressure ran away to 169 kPa (docs/hard-cases.md §8). (The
//! walls stage's contact condition holds only free-surface particles, within one spacing.)
//! The impulse a body gives is not handed to the structure: it is a kinematic guard for a
//! rare close pair, and the structure's load stays eq. 36.
//!
//! What it is for: at the thin tip of a surge on a floor, a faster particle catches the one
//! ahead of it; the pressure between them then grows exponentially (255 → 12 088 Pa over
//! 25 steps at 20 particles across) and both are thrown up at 4–6 m/s, each event adding
//! energy. With collisions a dam break at 80 particles across runs to T = 3.3 instead of
//! blowing up at T = 2.3; the price is a front that runs ahead late in the run, because a
//! collision hands the trailing particle's momentum to the one ahead
//! (`docs/free-surface-stability.md` §2).
//!
//! With `fluid.collision_partners = "solids"` only the rebounds off wall and body
//! particles are kept. The dam break's remaining failures at 80 particles across were
//! interior particles crossing the floor's face, which the rebounds stop; the fluid pairs'
//! exchange, which makes the front lead, is left out (the dam-break scene's setting).

use crate::neighbours::Neighbours;
use crate::particles::Particles;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Collision settings (`fluid.collision_distance`, `fluid.collision_restitution`,
/// `fluid.collision_partners`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Collisions {
    /// Pairs closer than this fraction of the spacing collide.
    pub distance: f64,
    /// Coefficient of restitution e of a collision, in [0, 1].
    pub restitution: f64,
    /// Rebounds off wall and body particles only; fluid pairs are left alone
    /// (`fluid.collision_partners = "solids"`; false in checkpoints written before it).
    #[serde(default)]
    pub solids_only: bool,
}

impl Collisions {
    /// Resolves the collisions of the fluid particles at xⁿ (`particles`, with the step's
    /// neighbour lists) in the projected velocities `velocity` (`fluid × D`), with each
    /// other (unless `solids_only`), with the wall particles (at rest) and with the fictitious particles moving at
    /// `body_velocity` (`fictitious × D`; empty without bodies); returns how many fluid
    /// particles took part.
    pub fn apply<const D: usize>(
        &self,
        particles: &Particles<D>,
        neighbours: &Neighbours,
        spacing: f64,
        velocity: &mut [f64],
        body_velocity: &[f64],
    ) -> usize {
        let nf = particles.fluid_count;
        let start = particles.fictitious_start();
        let bodies = body_velocity.len() == particles.fictitious_count() * D;
        let at_rest = [0.0; D];
        let reach = self.distance * spacing;
        let share = 0.5 * (1.0 + self.restitution);
        let projected: &[f64] = velocity;
        let changes: Vec<Option<[f64; D]>> = (0..nf)
            .into_par_iter()
            .map(|i| {
                let xi = particles.x(i);
                let mut change = [0.0; D];
                let mut hit = false;
                for &j in neighbours.of(i) {
                    let j = j as usize;
                    let (partner, weight) = if j < nf {
                        if self.solids_only {
                            continue;
                        }
                        (&projected[j * D..(j + 1) * D], share)
                    } else if j < start {
                        (&at_rest[..], 2.0 * share)
                    } else if bodies {
                        let s = j - start;
                        (&body_velocity[s * D..(s + 1) * D], 2.0 * share)
                    } else {
                        continue;
                    };
                    let xj = particles.x(j);
                    let r = crate::operators::distance(&xi, &xj);
                    if r >= reach || r == 0.0 {
                        continue;
                    }
                    let approach: f64 = (0..D)
                        .map(|a| (projected[i * D + a] - partner[a]) * (xi[a] - xj[a]))
                        .sum::<f64>()
                        / r;
                    if approach < 0.0 {
                        hit = true;
                        for a in 0..D {
                            change[a] -= weight * approach * (xi[a] - xj[a]) / r;
                        }
                    }
                }
                hit.then_some(change)
            })
            .collect();
        let mut count = 0;
        for (i, change) in changes.into_iter().enumerate() {
            if let Some(change) = change {
                count += 1;
                for a in 0..D {
                    velocity[i * D + a] += change[a];
                }
            }
        }
        count
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::particles::Kind;

    fn pair(gap: f64, ua: [f64; 2], ub: [f64; 2]) -> (Particles<2>, Vec<f64>) {
        let mut p =
            Particles::<2>::from_parts(&[([0.0, 0.0], 1.0e-4), ([gap, 0.0], 1.0e-4)], &[], &[]);
        p.velocity = vec![ua[0], ua[1], ub[0], ub[1]];
        let velocity = p.velocity.clone();
        (p, velocity)
    }

    /// The scene defaults: 0.7 d, restitution 0.2.
    fn standard() -> Collisions {
        Collisions {
            distance: 0.7,
            restitution: 0.2,
            solids_only: false,
        }
    }

    /// One fluid particle at the origin and one wall or fictitious particle at `at`.
    fn fluid_next_to(at: [f64; 2], kind: Kind) -> (Particles<2>, Neighbours) {
        let fluid = [([0.0, 0.0], 1.0e-4)];
        let p = match kind {
            Kind::Wall => Particles::<2>::from_parts(&fluid, &[(at, 1.0e-4)], &[]),
            _ => Particles::<2>::from_parts(&fluid, &[], &[(at, 1.0e-4, 0)]),
        };
        let n = Neighbours::build(&p, 2.6e-2);
        (p, n)
    }

    fn energy(u: &[f64]) -> f64 {
        u.iter().map(|v| 0.5 * v * v).sum()
    }

    #[test]
    fn an_approaching_close_pair_loses_its_approach_speed_and_keeps_its_momentum() {
        let collisions = standard();
        let (p, mut u) = pair(0.5e-2, [1.0, 0.3], [-0.5, -0.1]);
        let before = u.clone();
        let n = Neighbours::build(&p, 2.6e-2);
        assert_eq!(collisions.apply(&p, &n, 1.0e-2, &mut u, &[]), 2);
        // Momentum along both axes is unchanged.
        assert!((u[0] + u[2] - (before[0] + before[2])).abs() < 1e-15);
        assert!((u[1] + u[3] - (before[1] + before[3])).abs() < 1e-15);
        // The relative normal speed reverses with restitution 0.2: 1.5 → −0.3.
        assert!(((u[0] - u[2]) - (-0.2 * 1.5)).abs() < 1e-12);
        // The tangential velocities are untouched.
        assert_eq!((u[1], u[3]), (before[1], before[3]));
        assert!(energy(&u) < energy(&before));
    }

    #[test]
    fn separating_or_distant_pairs_are_left_alone() {
        let collisions = standard();
        let n_of = |p: &Particles<2>| Neighbours::build(p, 2.6e-2);
        let (p, mut u) = pair(0.5e-2, [-1.0, 0.0], [1.0, 0.0]);
        let before = u.clone();
        assert_eq!(collisions.apply(&p, &n_of(&p), 1.0e-2, &mut u, &[]), 0);
        assert_eq!(u, before);
        let (p, mut u) = pair(1.0e-2, [1.0, 0.0], [-1.0, 0.0]);
        assert_eq!(collisions.apply(&p, &n_of(&p), 1.0e-2, &mut u, &[]), 0);
        assert_eq!(u, before.iter().map(|v| -v).collect::<Vec<_>>());
    }

    #[test]
    fn a_fluid_particle_rebounds_off_a_moving_body_and_a_body_at_lattice_spacing_is_left_alone() {
        let collisions = standard();
        // Fluid particle at the origin, fictitious particle 0.5 d to its right moving left.
        let (p, n) = fluid_next_to([0.5e-2, 0.0], Kind::Fictitious);
        let body = [-0.4, 0.7];
        let mut u = vec![1.0, 0.3];
        assert_eq!(collisions.apply(&p, &n, 1.0e-2, &mut u, &body), 1);
        // Relative normal speed 1.4 towards the body reverses with restitution 0.2; the
        // tangential part is untouched.
        assert!(((u[0] - body[0]) - (-0.2 * 1.4)).abs() < 1e-12);
        assert_eq!(u[1], 0.3);
        // Without body velocities (no bodies stage) fictitious neighbours are ignored.
        let mut u = vec![1.0, 0.3];
        assert_eq!(collisions.apply(&p, &n, 1.0e-2, &mut u, &[]), 0);
        // A particle moving away from the body, or at the lattice spacing, is left alone.
        let mut u = vec![-1.0, 0.3];
        assert_eq!(collisions.apply(&p, &n, 1.0e-2, &mut u, &body), 0);
        let (p, n) = fluid_next_to([1.0e-2, 0.0], Kind::Fictitious);
        let mut u = vec![1.0, 0.3];
        assert_eq!(collisions.apply(&p, &n, 1.0e-2, &mut u, &body), 0);
    }

    #[test]
    fn a_fluid_particle_rebounds_off_a_wall_particle_at_rest() {
        let collisions = standard();
        let (p, n) = fluid_next_to([0.0, -0.5e-2], Kind::Wall);
        let mut u = vec![0.5, -1.0];
        assert_eq!(collisions.apply(&p, &n, 1.0e-2, &mut u, &[]), 1);
        assert!((u[1] - 0.2).abs() < 1e-12);
        assert_eq!(u[0], 0.5);
    }

    /// With `solids_only` an approaching close fluid pair keeps its velocities, and a fluid
    /// particle still rebounds off a wall particle exactly as with every partner.
    #[test]
    fn with_solids_only_fluid_pairs_pass_and_walls_still_rebound() {
        let collisions = Collisions {
            solids_only: true,
            ..standard()
        };
        let (p, mut u) = pair(0.5e-2, [1.0, 0.3], [-0.5, -0.1]);
        let before = u.clone();
        let n = Neighbours::build(&p, 2.6e-2);
        assert_eq!(collisions.apply(&p, &n, 1.0e-2, &mut u, &[]), 0);
        assert_eq!(u, before);
        let (p, n) = fluid_next_to([0.0, -0.5e-2], Kind::Wall);
        let mut u = vec![0.5, -1.0];
        let mut all = u.clone();
        assert_eq!(collisions.apply(&p, &n, 1.0e-2, &mut u, &[]), 1);
        assert_eq!(standard().apply(&p, &n, 1.0e-2, &mut all, &[]), 1);
        assert!((u[1] - 0.2).abs() < 1e-12);
        assert_eq!(u, all);
    }
}
