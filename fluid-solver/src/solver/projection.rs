//! The projection (eq. 20) and the fluid force on the fictitious particles (eq. 36).

use super::frame::StepFrame;
use super::{FluidSolver, check_finite};
use crate::error::FluidError;
use crate::operators::Order;
use rayon::prelude::*;

impl<const D: usize> FluidSolver<D> {
    /// Body accelerations a_s = (v_s^{n+1} − v_sⁿ) / Δt from imposed velocities.
    pub(super) fn body_accelerations(&self, velocities: &[f64], dt: f64) -> Vec<f64> {
        let start = self.particles.fictitious_start();
        velocities
            .iter()
            .zip(&self.particles.velocity[start * D..])
            .map(|(v, vn)| (v - vn) / dt)
            .collect()
    }

    /// Eq. 20 for fluid particle `i`: u** = u* − Δt/ρ ⟨∇p⟩ over fluid and wall neighbours,
    /// with the Neumann extension p_j − p_i = ρ (g − a_j) · r_ij on body neighbours. On a
    /// free-surface particle a floor neighbour's pressure enters as max(p_w, 0): the floor
    /// can push it off but not pull it (`frame.rs`, `build_operators`). Other wall
    /// neighbours (of particles released to the surface after the operators were built,
    /// `release_tension`) keep p_w as it is.
    pub(super) fn projected_velocity(
        &self,
        frame: &StepFrame<D>,
        acceleration: &[f64],
        i: usize,
    ) -> [f64; D] {
        let particles = &self.particles;
        let start = particles.fictitious_start();
        let (rho, g, dt) = (self.settings.rest_density, self.gravity(), frame.dt);
        let pressure = &frame.pressure;
        let xi = particles.x(i);
        let nf = particles.fluid_count;
        let free = i < nf && frame.free_surface[i];
        let g_norm = g.iter().map(|v| v * v).sum::<f64>().sqrt();
        let floor = |j: usize| {
            self.stages.walls.as_ref().is_some_and(|walls| {
                let n = walls.normal::<D>(j - nf);
                (0..D).map(|a| n[a] * g[a]).sum::<f64>() > super::frame::FLOOR_COSINE * g_norm
            })
        };
        let own = self.reference_pressure(frame, i);
        let gradient = frame.operators.gradient(&frame.neighbours, i, |j| {
            if free && j >= nf && j < start && floor(j) {
                return pressure[j].max(0.0) - own;
            }
            if j < start {
                return pressure[j] - own;
            }
            let xj = particles.x(j);
            let a = &acceleration[(j - start) * D..(j - start + 1) * D];
            rho * (0..D).map(|c| (g[c] - a[c]) * (xj[c] - xi[c])).sum::<f64>()
        });
        std::array::from_fn(|c| frame.predicted[i * D + c] - dt / rho * gradient[c])
    }

    /// The pressure p_i that fluid particle `i`'s gradient ⟨∇p⟩_i = Σ_j g_ij (p_j − p_i)
    /// is taken relative to. On a first-order row that is not free-surface (a truncated,
    /// one-sided neighbourhood: the free-surface band, the tip of a sheet) with
    /// `fluid.pressure_peak_limit` it is capped at the largest pressure of its fluid and
    /// wall neighbours. The gradient holds the self-term −p_i Σ_j g_ij, and Σ_j g_ij =
    /// L_i⁻¹ Σ_j w_ij r_ij points from i towards its neighbours' centroid: a particle whose
    /// pressure stands above all its neighbours' is driven into them, which compresses its
    /// neighbourhood and raises its pressure again at the next step
    /// (docs/free-surface-stability.md §2, "The tip's pressure peak"). Where p_i lies within
    /// its neighbours' range — any smooth field, the hydrostatic band — nothing changes.
    pub(super) fn reference_pressure(&self, frame: &StepFrame<D>, i: usize) -> f64 {
        let pressure = &frame.pressure;
        let nf = self.particles.fluid_count;
        let limited = self.settings.pressure_peak_limit
            && i < nf
            && !frame.free_surface[i]
            && frame.operators.order[i] == Order::First;
        if !limited {
            return pressure[i];
        }
        let start = self.particles.fictitious_start();
        let top = frame
            .neighbours
            .of(i)
            .iter()
            .map(|&j| j as usize)
            .filter(|&j| j < start)
            .map(|j| pressure[j])
            .fold(f64::NEG_INFINITY, f64::max);
        pressure[i].min(top)
    }

    /// Eq. 20 on the fluid particles next to the body, where the forces need it.
    pub(super) fn project_near_body(
        &self,
        frame: &mut StepFrame<D>,
        acceleration: &[f64],
        info: &protocol::StepInfo,
    ) -> Result<(), FluidError> {
        let near: Vec<[f64; D]> = frame
            .near_body
            .par_iter()
            .map(|&i| self.projected_velocity(frame, acceleration, i as usize))
            .collect();
        for (&i, u) in frame.near_body.iter().zip(&near) {
            let i = i as usize;
            if u.iter().any(|v| !v.is_finite()) {
                return Err(FluidError::NonFinite {
                    step: info.step,
                    iteration: info.iteration,
                    quantity: "velocity u**",
                    particle: i,
                });
            }
            frame.projected[i * D..(i + 1) * D].copy_from_slice(u);
        }
        Ok(())
    }

    /// Eq. 20 on every fluid particle with the last iteration's pressure and body velocities.
    pub(super) fn project_fluid(
        &self,
        frame: &mut StepFrame<D>,
        acceleration: &[f64],
        info: &protocol::StepInfo,
    ) -> Result<(), FluidError> {
        let projected: Vec<f64> = (0..self.particles.fluid_count)
            .into_par_iter()
            .flat_map_iter(|i| self.projected_velocity(frame, acceleration, i))
            .collect();
        let last = frame.iterations.saturating_sub(1);
        check_finite(&projected, info.step, last, "velocity u**", D)?;
        frame.projected = projected;
        Ok(())
    }

    /// Eq. 36: f_s = V_s (−⟨∇p⟩_s + μ ⟨∇²u**⟩_s) on every fictitious particle, the gradient
    /// with the body-only operators, the viscous term with the full ones.
    pub(super) fn body_forces(
        &self,
        frame: &StepFrame<D>,
        velocities: &[f64],
        forces: &mut [f64],
        info: &protocol::StepInfo,
    ) -> Result<(), FluidError> {
        forces.fill(0.0);
        let Some(body) = &frame.body else {
            return Ok(());
        };
        let particles = &self.particles;
        let (nf, start) = (particles.fluid_count, particles.fictitious_start());
        let pressure = &frame.pressure;
        let mu = self
            .stages
            .viscosity
            .as_ref()
            .map_or(0.0, |v| v.dynamic_viscosity);
        let velocity_of = |j: usize| -> [f64; D] {
            if j < nf {
                std::array::from_fn(|c| frame.projected[j * D + c])
            } else if j >= start {
                std::array::from_fn(|c| velocities[(j - start) * D + c])
            } else {
                [0.0; D]
            }
        };
        forces.par_chunks_mut(D).enumerate().for_each(|(k, f)| {
            let s = start + k;
            let gradient = body.operators.gradient(&frame.neighbours, s, |j| {
                if j >= start {
                    pressure[j] - pressure[s]
                } else {
                    0.0
                }
            });
            let laplacian = if mu > 0.0 {
                let us = velocity_of(s);
                frame.operators.vector_laplacian(&frame.neighbours, s, |j| {
                    let uj = velocity_of(j);
                    std::array::from_fn(|c| uj[c] - us[c])
                })
            } else {
                [0.0; D]
            };
            let volume = particles.volume[s];
            for c in 0..D {
                f[c] = volume * (-gradient[c] + mu * laplacian[c]);
            }
        });
        check_finite(forces, info.step, info.iteration, "fictitious force", D)
    }
}
