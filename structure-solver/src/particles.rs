//! Fictitious particles: the beams as seen by the fluid (paper Fig. 2, eqs. 35–40).
//!
//! Every beam's volume is filled with particles on the scene's lattice of spacing d: along
//! the axis at s = (i + ½) d, across the height at r₂ = −h/2 + (j + ½) d (and across the
//! width at r₃ = −b/2 + (k + ½) d in 3D). A particle belongs to the element that contains
//! its s, at natural coordinate ξ, with offset r = r₂ e₂ (+ r₃ e₃) from the neutral axis and
//! reference volume V⁰ = d^D.
//!
//! Kinematics, with linear interpolation u(ξ) = N₁ u₁ + N₂ u₂, θ(ξ) = N₁ θ₁ + N₂ θ₂:
//!
//! * displacement (eq. 35): δ = u(ξ) + (R(θ(ξ)) − 1) r, R the rotation of the vector θ —
//!   exact rigid motion for any rigid nodal motion;
//! * velocity and acceleration (eq. 35 differentiated for the linear beam): v = v(ξ) + ω(ξ) × r;
//! * loads (eqs. 37–39): F_α = Σ N_α f, m_α = Σ N_α r × f — the adjoint of the velocity map,
//!   so Σ f·v = Σ F_α·v_α + m_α·ω_α and the resultant force and moment are preserved. The
//!   optional paper form m_α = Σ N_α r × (1 − t⊗t) f drops the moment of the tangential
//!   force components;
//! * volume (eq. 40): V = det(G) V⁰, with G = ∂x/∂X of x = X_M + u(s) + R(θ(s)) r:
//!   det G = t · Rᵀ(t + u′) + t · (θ′ × r) (linear in the curvature), which is 1 for rigid motion.

use crate::dimension::{add_node_values, node_dofs, node_values, rotate, write_vector};
use crate::error::StructureError;
use crate::model::BeamModel;
use nalgebra::Vector3;
use protocol::{FLAG_FREE_SIDE, Geometry};
use serde::{Deserialize, Serialize};

/// The fictitious particles of all beams.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FictitiousParticles {
    /// Dimension of the positions written and read (2 or 3).
    pub dimension: usize,
    /// Lattice spacing d (m).
    pub spacing: f64,
    /// Reference volume V⁰ = d^D (m³; m² per unit depth in 2D).
    pub reference_volume: f64,
    /// Element of each particle.
    pub element: Vec<usize>,
    /// Natural coordinate ξ ∈ [−1, 1] of each particle in its element.
    pub natural_coordinate: Vec<f64>,
    /// Offset r from the neutral axis in the reference configuration (m), global axes.
    pub offset: Vec<Vector3<f64>>,
    /// Reference position X (m).
    pub reference_position: Vec<Vector3<f64>>,
    /// Flags ([`FLAG_FREE_SIDE`]).
    pub flags: Vec<u32>,
    /// Use the moment projection (1 − t⊗t) of eq. (39) as printed.
    pub paper_moment_projection: bool,
}

/// Number of lattice cells of size `spacing` in `extent`, or an error naming `key`.
fn cells(extent: f64, spacing: f64, key: String) -> Result<usize, StructureError> {
    let ratio = extent / spacing;
    let count = ratio.round();
    if count < 1.0 || (ratio - count).abs() > 1e-9 * ratio.max(1.0) {
        return Err(StructureError::Input {
            key,
            message: format!(
                "{extent} m is not a whole multiple of the particle spacing {spacing} m"
            ),
        });
    }
    Ok(count as usize)
}

impl FictitiousParticles {
    /// Generates the particles of every beam of `model` on the lattice of `spacing` d (m).
    pub fn generate<const D: usize>(
        model: &BeamModel<D>,
        spacing: f64,
        paper_moment_projection: bool,
    ) -> Result<Self, StructureError> {
        let mut particles = Self {
            dimension: D,
            spacing,
            reference_volume: spacing.powi(D as i32),
            element: Vec::new(),
            natural_coordinate: Vec::new(),
            offset: Vec::new(),
            reference_position: Vec::new(),
            flags: Vec::new(),
            paper_moment_projection,
        };
        let mut first_element = 0;
        for (index, beam) in model.beams.iter().enumerate() {
            let key = |name: &str| format!("structure.beams.{index}.{name}");
            let along = cells(beam.length, spacing, key("end"))?;
            let across = cells(beam.height, spacing, key("height"))?;
            let deep = if D == 3 {
                cells(beam.width, spacing, key("width"))?
            } else {
                1
            };
            let tangent = beam.frame.row(0).transpose();
            let e2 = beam.frame.row(1).transpose();
            let e3 = beam.frame.row(2).transpose();
            let element_length = beam.length / beam.elements as f64;
            // The face no fluid touches: the outermost layer across the section direction
            // (e₂, or e₃ in 3D) with the larger component along the free side's global
            // axis (y for below/above, x for left/right), on that side.
            let free_layer = match beam.free_side.axis() {
                None => None,
                Some((axis, side)) => {
                    let use_e3 = D == 3 && e3[axis].abs() > e2[axis].abs();
                    let component = if use_e3 { e3[axis] } else { e2[axis] };
                    if component.abs() < 1e-9 {
                        return Err(StructureError::Input {
                            key: key("free_side"),
                            message: format!(
                                "\"{}\" needs a section direction with a component along {}",
                                beam.free_side.name(),
                                ["x", "y", "z"][axis]
                            ),
                        });
                    }
                    let layers = if use_e3 { deep } else { across };
                    // Layer 0 has the lowest coordinate along the axis when the section
                    // direction points up it.
                    let lowest = if component > 0.0 { 0 } else { layers - 1 };
                    let highest = layers - 1 - lowest;
                    Some((use_e3, if side < 0.0 { lowest } else { highest }))
                }
            };
            for i in 0..along {
                let s = (i as f64 + 0.5) * spacing;
                let local = ((s / element_length).floor() as usize).min(beam.elements - 1);
                let xi = 2.0 * (s - local as f64 * element_length) / element_length - 1.0;
                for j in 0..across {
                    for k in 0..deep {
                        let r2 = -0.5 * beam.height + (j as f64 + 0.5) * spacing;
                        let r3 = if D == 3 {
                            -0.5 * beam.width + (k as f64 + 0.5) * spacing
                        } else {
                            0.0
                        };
                        let offset = e2 * r2 + e3 * r3;
                        let free = free_layer
                            .is_some_and(|(use_e3, free)| free == if use_e3 { k } else { j });
                        particles.element.push(first_element + local);
                        particles.natural_coordinate.push(xi);
                        particles.offset.push(offset);
                        particles
                            .reference_position
                            .push(beam.start + tangent * s + offset);
                        particles.flags.push(if free { FLAG_FREE_SIDE } else { 0 });
                    }
                }
            }
            first_element += beam.elements;
        }
        Ok(particles)
    }

    /// Number of particles.
    pub fn count(&self) -> usize {
        self.element.len()
    }

    /// The geometry declared to the fluid at the handshake (reference configuration).
    pub fn geometry(&self) -> Geometry {
        let mut positions = vec![0.0; self.count() * self.dimension];
        for (chunk, x) in positions
            .chunks_exact_mut(self.dimension)
            .zip(&self.reference_position)
        {
            chunk.copy_from_slice(&x.as_slice()[..self.dimension]);
        }
        Geometry {
            dimension: self.dimension,
            positions,
            volumes: vec![self.reference_volume; self.count()],
            flags: self.flags.clone(),
        }
    }

    /// Interpolated translation and rotation fields of particle `p` from a nodal vector.
    #[inline]
    fn interpolate<const D: usize>(
        &self,
        model: &BeamModel<D>,
        values: &[f64],
        p: usize,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let per_node = node_dofs(D);
        let [a, b] = model.elements[self.element[p]].nodes;
        let xi = self.natural_coordinate[p];
        let (n1, n2) = (0.5 * (1.0 - xi), 0.5 * (1.0 + xi));
        let (ua, ta) = node_values::<D>(&values[a * per_node..(a + 1) * per_node]);
        let (ub, tb) = node_values::<D>(&values[b * per_node..(b + 1) * per_node]);
        (ua * n1 + ub * n2, ta * n1 + tb * n2)
    }

    /// The offset of particle `p` from the neutral axis in the configuration `displacement`:
    /// r for linear kinematics, R(θ(ξ)) r for co-rotational (large-rotation) beams.
    fn current_offset<const D: usize>(
        &self,
        model: &BeamModel<D>,
        displacement: &[f64],
        p: usize,
    ) -> Vector3<f64> {
        if model.is_nonlinear() {
            let (_, theta) = self.interpolate(model, displacement, p);
            rotate(&theta, &self.offset[p])
        } else {
            self.offset[p]
        }
    }

    /// Particle velocities (or accelerations) v = v(ξ) + ω(ξ) × r from nodal velocities
    /// (or accelerations), r the offset in the configuration `displacement` (it matters
    /// only for co-rotational beams); `out` has `count × D` entries.
    pub fn map_rates<const D: usize>(
        &self,
        model: &BeamModel<D>,
        nodal: &[f64],
        displacement: &[f64],
        out: &mut [f64],
    ) {
        for (p, chunk) in out.chunks_exact_mut(D).enumerate() {
            let (v, omega) = self.interpolate(model, nodal, p);
            let r = self.current_offset(model, displacement, p);
            write_vector::<D>(&(v + omega.cross(&r)), chunk);
        }
    }

    /// Particle positions x = X + u(ξ) + (R(θ(ξ)) − 1) r from nodal displacements.
    pub fn map_positions<const D: usize>(
        &self,
        model: &BeamModel<D>,
        displacement: &[f64],
        out: &mut [f64],
    ) {
        for (p, chunk) in out.chunks_exact_mut(D).enumerate() {
            let (u, theta) = self.interpolate(model, displacement, p);
            let r = &self.offset[p];
            write_vector::<D>(
                &(self.reference_position[p] + u + rotate(&theta, r) - r),
                chunk,
            );
        }
    }

    /// Particle volumes V = det(G) V⁰ (eq. 40) from nodal displacements.
    pub fn map_volumes<const D: usize>(
        &self,
        model: &BeamModel<D>,
        displacement: &[f64],
        out: &mut [f64],
    ) {
        let per_node = node_dofs(D);
        for (p, volume) in out.iter_mut().enumerate() {
            let element = &model.elements[self.element[p]];
            let [a, b] = element.nodes;
            let (ua, ta) = node_values::<D>(&displacement[a * per_node..(a + 1) * per_node]);
            let (ub, tb) = node_values::<D>(&displacement[b * per_node..(b + 1) * per_node]);
            let (_, theta) = self.interpolate(model, displacement, p);
            let t = element.tangent();
            // t · Rᵀ (t + u′) = (R t) · (t + u′)
            let stretch = (t + (ub - ua) / element.length).dot(&rotate(&theta, &t));
            let bending = t.dot(&((tb - ta) / element.length).cross(&self.offset[p]));
            *volume = (stretch + bending) * self.reference_volume;
        }
    }

    /// Adds the nodal forces and moments of the particle forces `forces` (`count × D`, N)
    /// to the global nodal vector `nodal` (eqs. 37–39), the moment arms those of the
    /// configuration `displacement` (the adjoint of [`FictitiousParticles::map_rates`]).
    pub fn add_nodal_loads<const D: usize>(
        &self,
        model: &BeamModel<D>,
        forces: &[f64],
        displacement: &[f64],
        nodal: &mut [f64],
    ) {
        let per_node = node_dofs(D);
        for (p, f) in forces.chunks_exact(D).enumerate() {
            let element = &model.elements[self.element[p]];
            let xi = self.natural_coordinate[p];
            let mut force = Vector3::zeros();
            force.as_mut_slice()[..D].copy_from_slice(f);
            let lever = if self.paper_moment_projection {
                let t = element.tangent();
                force - t * t.dot(&force)
            } else {
                force
            };
            let moment = self.current_offset(model, displacement, p).cross(&lever);
            for (node, weight) in element
                .nodes
                .into_iter()
                .zip([0.5 * (1.0 - xi), 0.5 * (1.0 + xi)])
            {
                add_node_values::<D>(
                    &mut nodal[node * per_node..(node + 1) * per_node],
                    &(force * weight),
                    &(moment * weight),
                );
            }
        }
    }
}
