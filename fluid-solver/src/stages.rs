//! The physical effects of the fluid step, each a stage built only when the scene lists it
//! (`fluid.effects`). An absent stage (`None`) is the no-op.

use crate::kernel::Kernel;
use crate::neighbours::Neighbours;
use crate::operators::{Operators, Order, Stencil};
use crate::particles::{Kind, Particles};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Body force ρ g in the predictor (eq. 18) and in the Neumann wall condition.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Gravity {
    /// Gravitational acceleration g (m/s²), one component per dimension.
    pub acceleration: Vec<f64>,
}

/// Viscous term μ ∇²u in the predictor (eq. 18) and in the force on bodies (eq. 36).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Viscosity {
    /// Dynamic viscosity μ (Pa·s).
    pub dynamic_viscosity: f64,
}

/// Free-surface detection: p = 0 rows for particles whose uncorrected ∇·r is small
/// (Lind et al. 2012).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FreeSurface {
    /// Threshold as a fraction of the dimension D (∇·r = D inside the fluid).
    pub threshold: f64,
}

impl FreeSurface {
    /// Flags every fluid particle on the free surface. A fluid particle without a usable
    /// operator (isolated, e.g. a droplet) is also free.
    pub fn detect<const D: usize>(
        &self,
        stencil: Stencil<'_, D>,
        operators: &Operators<D>,
    ) -> Vec<bool> {
        let particles = stencil.particles;
        (0..particles.fluid_count)
            .into_par_iter()
            .map(|i| {
                if operators.order[i] == Order::None {
                    return true;
                }
                let divergence = position_divergence(stencil, i);
                divergence < self.threshold * D as f64
            })
            .collect()
    }
}

/// The uncorrected ∇·r = Σ_j V_j |W′/r| |r_ij|² (= D inside a full neighbourhood).
pub fn position_divergence<const D: usize>(stencil: Stencil<'_, D>, i: usize) -> f64 {
    let particles = stencil.particles;
    let xi = particles.x(i);
    stencil
        .neighbours
        .of(i)
        .iter()
        .map(|&j| {
            let j = j as usize;
            let r = crate::operators::distance(&xi, &particles.x(j));
            -particles.volume[j] * stencil.kernel.gradient_factor(r) * r * r
        })
        .sum()
}

/// Rigid wall particles at rest. A fluid row treats a wall neighbour j with the Neumann
/// extrapolation p_j = p_i + ρ g · r_ij and velocity 0 (no slip).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Walls;

/// Fictitious-domain bodies (paper §3–4): the fluid sees a body as a moving wall
/// (Neumann extrapolation p_j = p_i + ρ (g − a_j) · r_ij with the body acceleration a_j and
/// the no-slip velocity), and the body's own pressure field, solved in the same linear
/// system, carries the load to the structure through eq. 36.
///
/// Body pressure rows (fictitious particle s, body-only SPH(2) stencil, outward normal n_s,
/// half spacing δ_s = V_s^{1/D} / 2):
/// * free-side particle: p_s + δ_s n_s · ⟨∇p⟩_s = 0 (p = 0 on the dry face, not at the
///   particle: the face lies half a spacing further out);
/// * wetted particle (a fluid particle within 1.5 spacings): p_s + δ_s n_s · ⟨∇p⟩_s equals the
///   fluid pressure extrapolated to the face point x_s + δ_s n_s (kernel-weighted, with the
///   same Neumann gradient ρ (g − a_s));
/// * other particles: ⟨∇²p⟩_s = 0.
///
/// For a slab the solution is linear between the two faces, the SPH(2) gradient is exact
/// for it, and Σ_s V_s (−∂p/∂n) = −p_face × area: the load ρ_f g H L of physics notes §5.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct FictitiousBodies;

/// Role of a fictitious particle in the body pressure system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum BodyRow {
    /// On a face no fluid touches (protocol flag): p = 0 on the face.
    FreeSide,
    /// Next to the fluid: face pressure from the fluid.
    Wetted,
    /// Inside the body: Laplace.
    Interior,
    /// No usable body stencil: p = 0.
    Isolated,
}

/// Step-frozen body data (depends on xⁿ only).
#[derive(Debug, Clone, Default)]
pub struct BodyFrame<const D: usize> {
    /// Body-only SPH(2) operators (weights on fictitious neighbours only).
    pub operators: Operators<D>,
    /// Row type of every fictitious particle.
    pub rows: Vec<BodyRow>,
    /// Outward unit normal of every fictitious particle, `count × D`.
    pub normals: Vec<f64>,
    /// Distance δ_s from the particle to its face (m).
    pub face_distance: Vec<f64>,
    /// For wetted particles: offsets into `face_sources` (`count + 1`).
    pub face_offsets: Vec<usize>,
    /// (fluid particle, normalised kernel weight) pairs of the face extrapolation.
    pub face_sources: Vec<(u32, f64)>,
}

impl FictitiousBodies {
    /// Builds the body operators, normals and row types for the current positions.
    pub fn frame<const D: usize>(
        &self,
        stencil: Stencil<'_, D>,
        conditioning_floor: f64,
    ) -> BodyFrame<D> {
        let particles = stencil.particles;
        let start = particles.fictitious_start();
        let is_fictitious = |j: usize| particles.kind[j] == Kind::Fictitious;
        let operators = Operators::build_range(
            stencil,
            conditioning_floor,
            start..particles.len(),
            is_fictitious,
            |_, j| is_fictitious(j),
        );
        let count = particles.fictitious_count();
        let mut frame = BodyFrame {
            operators,
            rows: Vec::with_capacity(count),
            normals: Vec::with_capacity(count * D),
            face_distance: Vec::with_capacity(count),
            face_offsets: vec![0],
            face_sources: Vec::new(),
        };
        for s in start..particles.len() {
            let xs = particles.x(s);
            let spacing = particles.volume[s].powf(1.0 / D as f64);
            let mut normal = [0.0; D];
            let mut wetted = false;
            let mut sources = Vec::new();
            for &j in stencil.neighbours.of(s) {
                let j = j as usize;
                let xj = particles.x(j);
                let r = crate::operators::distance(&xs, &xj);
                match particles.kind[j] {
                    Kind::Fluid => {
                        wetted |= r < 1.5 * spacing;
                        sources.push((j as u32, stencil.kernel.value(r)));
                    }
                    Kind::Wall | Kind::Fictitious => {
                        let w = -particles.volume[j] * stencil.kernel.gradient_factor(r);
                        for a in 0..D {
                            normal[a] -= w * (xj[a] - xs[a]);
                        }
                    }
                }
            }
            let length = normal.iter().map(|v| v * v).sum::<f64>().sqrt();
            if length > 0.0 {
                normal.iter_mut().for_each(|v| *v /= length);
            }
            let row = if frame.operators.order_of(s) == Order::None {
                BodyRow::Isolated
            } else if particles.flags[s] & protocol::FLAG_FREE_SIDE != 0 {
                BodyRow::FreeSide
            } else if wetted {
                let total: f64 = sources.iter().map(|s| s.1).sum();
                frame
                    .face_sources
                    .extend(sources.iter().map(|&(j, w)| (j, w / total)));
                BodyRow::Wetted
            } else {
                BodyRow::Interior
            };
            frame.face_offsets.push(frame.face_sources.len());
            frame.rows.push(row);
            frame.normals.extend_from_slice(&normal);
            frame.face_distance.push(0.5 * spacing);
        }
        frame
    }
}

/// Particle shifting (Lind et al. 2012): δr_i = −A h² ∇C_i with the uncorrected
/// concentration gradient, on fluid particles off the free surface, capped at 0.1 d.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Shifting {
    /// Dimensionless coefficient A.
    pub coefficient: f64,
}

impl Shifting {
    /// Shifts fluid positions in place (after the position update).
    pub fn apply<const D: usize>(
        &self,
        particles: &mut Particles<D>,
        neighbours: &Neighbours,
        kernel: &Kernel,
        free_surface: &[bool],
        spacing: f64,
    ) {
        let h = kernel.smoothing_length;
        let cap = 0.1 * spacing;
        let shifts: Vec<[f64; D]> = (0..particles.fluid_count)
            .into_par_iter()
            .map(|i| {
                if free_surface[i]
                    || neighbours
                        .of(i)
                        .iter()
                        .any(|&j| (j as usize) < free_surface.len() && free_surface[j as usize])
                {
                    return [0.0; D];
                }
                let xi = particles.x(i);
                let mut gradient = [0.0; D];
                for &j in neighbours.of(i) {
                    let xj = particles.x(j as usize);
                    let r = crate::operators::distance(&xi, &xj);
                    let w = -particles.volume[j as usize] * kernel.gradient_factor(r);
                    for a in 0..D {
                        gradient[a] += w * (xj[a] - xi[a]);
                    }
                }
                let mut shift: [f64; D] =
                    std::array::from_fn(|a| -self.coefficient * h * h * gradient[a]);
                let length = shift.iter().map(|v| v * v).sum::<f64>().sqrt();
                if length > cap {
                    shift.iter_mut().for_each(|v| *v *= cap / length);
                }
                shift
            })
            .collect();
        for (i, shift) in shifts.iter().enumerate() {
            for a in 0..D {
                particles.position[i * D + a] += shift[a];
            }
        }
    }
}

/// All stages of a scene.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Stages {
    /// `gravity`.
    pub gravity: Option<Gravity>,
    /// `viscosity`.
    pub viscosity: Option<Viscosity>,
    /// `free-surface`.
    pub free_surface: Option<FreeSurface>,
    /// `walls`.
    pub walls: Option<Walls>,
    /// `fictitious-bodies`.
    pub bodies: Option<FictitiousBodies>,
    /// `shifting`.
    pub shifting: Option<Shifting>,
}
