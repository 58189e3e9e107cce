//! The pressure Poisson equation (eq. 19): its rows, right-hand side and solve.
//!
//! Rows in particle order:
//! * fluid, interior: ⟨∇²p⟩_i = ρ/Δt ⟨∇·u*⟩_i over fluid and wall neighbours; a body
//!   neighbour j enters through the Neumann extension p_j = p_i + ρ (g − a_j) · r_ij;
//! * fluid, free surface: p_i = 0;
//! * wall: p_w − Σ_f ω_wf p_f = ρ Σ_f ω_wf g · (x_w − x_f) (walls stage, `stages/walls.rs`);
//! * fictitious: the body rows of `stages/bodies.rs`.

use super::frame::StepFrame;
use super::{FluidSolver, check_finite};
use crate::error::FluidError;
use crate::neighbours::Neighbours;
use crate::operators::Operators;
use crate::pressure::{SolveContext, SparseMatrix, distance};
use crate::stages::{BodyFrame, BodyRow, WallFrame};
use crate::timing::Stage;
use rayon::prelude::*;

/// The velocity change, as a fraction of the lattice speed h/Δt, below which a pressure
/// residual is round-off (see `solve_pressure`).
const ROUNDOFF_SPEED: f64 = 1e-15;

/// Relative residual to which the density-invariance correction's PPE is solved. The
/// correction is a small drift repair of the positions (a fraction α of the density error
/// per step): a residual of 1e-2 of its source changes it by about that fraction of itself,
/// 1e-4 of the density error per step. Solved to the velocity PPE's 1e-9, it took three
/// preconditioner applications per step (GMRES with the lagged LU, from zero). From the last
/// step's correction the first application leaves 1e-3–3e-3 of the source on the benchmark
/// (d = 10 mm): at a tolerance of 1e-3 most steps took a second one, at 1e-2 none does. Measured
/// with 1e-2 against 1e-3: the benchmark's mean deflection to 0.1 s −7.010680e-5 against
/// −7.010678e-5 m; the dam break at 40 across the same front (worst 9.5 %), volume drift
/// (1.26 %) and energy rise (+0.52 %).
const CORRECTION_TOLERANCE: f64 = 1e-2;

/// The rms density error |1 − σ_i/σ⁰| (over the rows with a density-invariance source)
/// that the correction leaves alone. The correction exists for drifts of 1e-3–1e-2 (the
/// dam break's volume); a liquid at rest carries 1e-8–1e-7 from round-off in its positions
/// (the benchmark at d = 10 mm: 7e-8), and correcting that cost a PPE solve per step (a
/// fifth of the step) for displacements of 1e-10 d. Below this error the step skips the
/// solve; above it the solve may leave the same error's share α per step.
const SETTLED_DENSITY_ERROR: f64 = 1e-6;

impl<const D: usize> FluidSolver<D> {
    /// The factor 1/d² of the algebraic rows (p = 0, wall extrapolation): it brings them
    /// to the magnitude of the Laplacian rows (≈ 2D/d² on the diagonal), which keeps the
    /// relative residual of a solve meaningful at any spacing (measured: at d = 1.4 mm
    /// unscaled rows left GMRES stalled at 4e-9 against the 1e-9 tolerance).
    fn row_scale(&self) -> f64 {
        1.0 / (self.settings.spacing * self.settings.spacing)
    }

    /// The PPE matrix (eq. 19), one row per particle.
    pub(super) fn assemble_ppe(
        &self,
        neighbours: &Neighbours,
        operators: &Operators<D>,
        walls: Option<&WallFrame>,
        body: Option<&BodyFrame<D>>,
        free_surface: &[bool],
    ) -> SparseMatrix {
        let particles = &self.particles;
        let (nf, start) = (particles.fluid_count, particles.fictitious_start());
        let scale = self.row_scale();
        SparseMatrix::from_row_writer(particles.len(), |row, entries| {
            if row < nf {
                fluid_row(
                    neighbours,
                    operators,
                    row,
                    start,
                    free_surface[row],
                    scale,
                    entries,
                )
            } else if row < start {
                let sources = walls.map_or(&[][..], |w| w.sources(row - nf));
                entries.push((row, scale));
                entries.extend(
                    sources
                        .iter()
                        .map(|&(f, omega)| (f as usize, -scale * omega)),
                );
            } else {
                let body = body.expect("fictitious particles only with the bodies stage");
                body_row(neighbours, body, row, start, entries)
            }
        })
    }

    /// The part of the PPE right-hand side that does not depend on the body velocities:
    /// ρ/Δt ⟨∇·u*⟩ on interior fluid rows (the density-invariance term is solved apart, see
    /// [`FluidSolver::density_correction`]) — wall neighbours with the predicted velocity of
    /// `WallFrame::predicted_velocity`, body neighbours with v + Δt g — minus the Neumann
    /// gravity terms Σ_body a_ij ρ g · r_ij; the walls' hydrostatic extrapolation terms.
    pub(super) fn ppe_source(
        &self,
        neighbours: &Neighbours,
        operators: &Operators<D>,
        walls: Option<&WallFrame>,
        free_surface: &[bool],
        predicted: &[f64],
        dt: f64,
    ) -> Vec<f64> {
        let particles = &self.particles;
        let (nf, start) = (particles.fluid_count, particles.fictitious_start());
        let rho = self.settings.rest_density;
        let g = self.gravity();
        let scale = self.row_scale();
        let wall_stage = self.stages.walls.as_ref();
        let gravity_step: [f64; D] = std::array::from_fn(|a| dt * g[a]);
        let surface_viscosity = (self.stages.free_surface.as_ref()).map_or(0.0, |f| f.damping);
        let mut rhs = vec![0.0; particles.len()];
        let (fluid, rest) = rhs.split_at_mut(nf);
        fluid.par_iter_mut().enumerate().for_each(|(i, out)| {
            if free_surface[i] {
                if surface_viscosity > 0.0 {
                    let stretch = normal_stretch(neighbours, operators, nf, predicted, i);
                    *out = scale * 2.0 * rho * surface_viscosity * stretch;
                }
                return;
            }
            let xi = particles.x(i);
            let ui: [f64; D] = std::array::from_fn(|a| predicted[i * D + a]);
            let divergence = operators.divergence(neighbours, i, |j| {
                let uj: [f64; D] = if j < nf {
                    std::array::from_fn(|a| predicted[j * D + a])
                } else if let (true, Some(frame), Some(stage)) = (j < start, walls, wall_stage) {
                    let w = j - nf;
                    frame.predicted_velocity(predicted, w, stage.normal(w), gravity_step)
                } else {
                    let vj = particles.u(j);
                    std::array::from_fn(|a| vj[a] + dt * g[a])
                };
                std::array::from_fn(|a| uj[a] - ui[a])
            });
            let known = operators.laplacian(neighbours, i, |j| {
                if j < start {
                    return 0.0;
                }
                let xj = particles.x(j);
                rho * (0..D).map(|a| g[a] * (xj[a] - xi[a])).sum::<f64>()
            });
            *out = rho / dt * divergence - known;
        });
        if let Some(walls) = walls {
            for (w, out) in rest[..start - nf].iter_mut().enumerate() {
                *out = scale * rho * walls.pressure_head(w);
            }
        }
        rhs
    }

    /// The density-invariance term α ρ (1 − σ_i/σ⁰)/Δt² of Asai et al. (2012, J. Appl. Math.
    /// 139583, eq. 3.10 with ρ ∝ σ) on the rows outside the free-surface band (no
    /// free-surface neighbour) and away from bodies: σ_i = Σ_j V_j W_ij (self included) over fluid and wall particles,
    /// σ⁰ its lattice value. The projection makes u divergence-free but the positions
    /// integrated from it drift; particles crowd or spread, and the liquid's volume,
    /// counted by its particles, goes with it. The term pushes crowded particles apart and
    /// draws spread ones together, a fraction α of the error per step; on rows with wall
    /// neighbours the fraction is `wall_density_relaxation`, since the layer next to a wall
    /// is driven into it faster than the bulk crowds. In the free-surface
    /// band σ is truncated and next to a body it counts the fictitious particles' own
    /// lattice, so those rows keep ρ/Δt ∇·u* alone. It is the source of the positional
    /// correction of [`FluidSolver::density_correction`], not a term of the velocity PPE.
    ///
    /// `scratch` holds the kernel values of the neighbours (no allocation per particle once
    /// grown): the squared distances first, then W of all of them in one vector loop.
    /// Returns the source and the row's α (both 0 on rows without a source).
    fn density_invariance(
        &self,
        neighbours: &Neighbours,
        free_surface: &[bool],
        i: usize,
        dt: f64,
        scratch: &mut Vec<f64>,
    ) -> (f64, f64) {
        let reference = self.settings.reference_number_density;
        if reference <= 0.0 {
            return (0.0, 0.0);
        }
        let particles = &self.particles;
        let (nf, start) = (particles.fluid_count, particles.fictitious_start());
        let kernel = &self.settings.kernel;
        let of = neighbours.of(i);
        // One pass over the neighbours: no source next to a body or the free surface, the
        // wall rows' α next to a wall.
        let mut walled = false;
        for &j in of {
            let j = j as usize;
            if j >= start || (j < nf && free_surface[j]) {
                return (0.0, 0.0);
            }
            walled |= j >= nf;
        }
        let alpha = match self.settings.wall_density_relaxation {
            Some(wall) if walled => wall,
            _ => self.settings.density_relaxation,
        };
        if alpha == 0.0 {
            return (0.0, 0.0);
        }
        let xi = particles.x(i);
        scratch.clear();
        scratch.extend(of.iter().map(|&j| {
            let xj = particles.x(j as usize);
            (0..D)
                .map(|a| (xj[a] - xi[a]) * (xj[a] - xi[a]))
                .sum::<f64>()
        }));
        kernel.values_at_squared(scratch);
        let mut sigma = particles.volume[i] * kernel.value(0.0);
        for (&j, w) in of.iter().zip(scratch.iter()) {
            sigma += particles.volume[j as usize] * w;
        }
        let source = alpha * self.settings.rest_density * (1.0 - sigma / reference) / (dt * dt);
        (source, alpha)
    }

    /// The density-invariance correction of the positions after the position update: the
    /// PPE matrix of the step solved once more with the density-invariance term alone as
    /// its source (zero on every other row, walls extrapolating without a head), and every
    /// fluid particle moved by δx_i = −Δt²/ρ ⟨∇p_α⟩_i; the velocities are left alone.
    /// Returns δx (`fluid × D`), all zero when α = 0, no row has a source, or the density
    /// error is below [`SETTLED_DENSITY_ERROR`] (no solve then).
    ///
    /// The term used to sit in the right-hand side of the velocity PPE (Asai et al.'s
    /// form): it then moves the particles by the same δx in the step, but as a velocity
    /// that they keep, and that kinetic energy is not paid for — the drift it undoes
    /// never took any from the flow. Measured in the dam break at 40 across
    /// (`docs/free-surface-stability.md` §2): the projection, which can only remove kinetic
    /// energy in the continuum, added +0.6 % of the initial energy by T = 1.5 with the term
    /// and took −0.7 % without it; with the correction on the positions the energy's
    /// largest rise to T = 1.5 fell from +0.98–1.00 % to +0.60–0.61 % (five runs each).
    pub(super) fn density_correction(
        &mut self,
        frame: &mut StepFrame<D>,
    ) -> Result<Vec<f64>, FluidError> {
        let nf = self.particles.fluid_count;
        let start = self.particles.fictitious_start();
        let dt = frame.dt;
        let mut rhs = vec![0.0; frame.matrix.size()];
        // Each row's α (0 where it has no source).
        let mut alphas = vec![0.0; nf];
        let wall_alpha = self.settings.wall_density_relaxation.unwrap_or(0.0);
        if self.settings.density_relaxation > 0.0 || wall_alpha > 0.0 {
            let (neighbours, free) = (&frame.neighbours, &frame.free_surface);
            (rhs[..nf]
                .par_iter_mut()
                .zip(alphas.par_iter_mut())
                .enumerate())
            .for_each_init(Vec::new, |scratch, (i, (out, alpha))| {
                if !free[i] {
                    (*out, *alpha) = self.density_invariance(neighbours, free, i, dt, scratch);
                }
            });
        }
        let sources = rhs.iter().filter(|&&b| b != 0.0).count();
        let rho = self.settings.rest_density;
        // ‖b‖ of an rms density error SETTLED_DENSITY_ERROR over the rows with a source,
        // each row weighted by its α.
        let weights = (rhs[..nf].iter().zip(&alphas))
            .filter(|(b, _)| **b != 0.0)
            .map(|(_, a)| a * a)
            .sum::<f64>();
        let settled = rho * SETTLED_DENSITY_ERROR / (dt * dt) * weights.sqrt();
        let source_norm = crate::pressure::norm(&rhs);
        if sources == 0 || source_norm <= settled {
            return Ok(vec![0.0; nf * D]);
        }
        let timer = self.timing.start();
        // The last step's correction is the first guess: the density error drifts slowly.
        let mut correction = std::mem::take(&mut self.last_correction);
        correction.resize(rhs.len(), 0.0);
        // CORRECTION_TOLERANCE of the source, or the settled error's share α of it (the
        // density error a skipped correction leaves), or the round-off floor of
        // `solve_pressure` (a residual below it moves nothing), whichever is largest.
        let roundoff = rho * ROUNDOFF_SPEED / (dt * dt) * (rhs.len() as f64).sqrt();
        let floor = (CORRECTION_TOLERANCE * source_norm)
            .max(settled)
            .max(roundoff);
        let context = SolveContext {
            step: frame.step,
            iteration: frame.iterations.saturating_sub(1),
            floor,
        };
        frame
            .solver
            .as_mut()
            .expect("the step's PPE solver")
            .solve(&frame.matrix, &rhs, &mut correction, context)?;
        check_finite(
            &correction,
            frame.step,
            context.iteration,
            "density correction",
            1,
        )?;
        self.timing.stop(Stage::PressureSolve, timer);
        self.last_correction = correction;
        let correction = &self.last_correction;
        let operators = &frame.operators;
        let neighbours = &frame.neighbours;
        let mut displacement = vec![0.0; nf * D];
        displacement
            .par_chunks_mut(D)
            .enumerate()
            .for_each(|(i, dx)| {
                let gradient = operators.gradient(neighbours, i, |j| {
                    if j < start {
                        correction[j] - correction[i]
                    } else {
                        0.0
                    }
                });
                for (dx, g) in dx.iter_mut().zip(gradient) {
                    *dx = -dt * dt / rho * g;
                }
            });
        Ok(displacement)
    }

    /// The full right-hand side for body accelerations `acceleration`: the base plus, on
    /// fluid rows next to the body, Σ_body a_ij ρ a_j · r_ij, and on wetted body rows
    /// ρ (g − a_s) · Σ_f ω_sf (x_face − x_f).
    pub(super) fn ppe_rhs(&self, frame: &StepFrame<D>, acceleration: &[f64]) -> Vec<f64> {
        let particles = &self.particles;
        let start = particles.fictitious_start();
        let rho = self.settings.rest_density;
        let mut rhs = frame.base_rhs.clone();
        let near_terms: Vec<f64> = frame
            .near_body
            .par_iter()
            .map(|&i| {
                let i = i as usize;
                if frame.free_surface[i] {
                    return 0.0;
                }
                let xi = particles.x(i);
                frame.operators.laplacian(&frame.neighbours, i, |j| {
                    if j < start {
                        return 0.0;
                    }
                    let xj = particles.x(j);
                    let a = &acceleration[(j - start) * D..(j - start + 1) * D];
                    rho * (0..D).map(|c| a[c] * (xj[c] - xi[c])).sum::<f64>()
                })
            })
            .collect();
        for (&i, term) in frame.near_body.iter().zip(&near_terms) {
            rhs[i as usize] += term;
        }
        if let Some(body) = &frame.body {
            let g = self.gravity();
            for (k, row) in body.rows.iter().enumerate() {
                if *row != BodyRow::Wetted {
                    continue;
                }
                let s = start + k;
                let xs = particles.x(s);
                let a = &acceleration[k * D..(k + 1) * D];
                let n = &body.normals[k * D..(k + 1) * D];
                let face: [f64; D] = std::array::from_fn(|c| xs[c] + body.face_distance[k] * n[c]);
                let value: f64 = body.face_sources[body.face_offsets[k]..body.face_offsets[k + 1]]
                    .iter()
                    .map(|&(f, omega)| {
                        let xf = particles.x(f as usize);
                        omega
                            * (0..D)
                                .map(|c| (g[c] - a[c]) * (face[c] - xf[c]))
                                .sum::<f64>()
                    })
                    .sum();
                rhs[s] = rho * value;
            }
        }
        rhs
    }

    /// Eq. 19: solves for the pressure from the recycled first guess; later iterations of a
    /// step solve the increment b − b′ to `pressure_increment_tolerance`.
    pub(super) fn solve_pressure(
        &mut self,
        frame: &mut StepFrame<D>,
        rhs: Vec<f64>,
        info: &protocol::StepInfo,
    ) -> Result<(), FluidError> {
        let timer = self.timing.start();
        let increment_tolerance = self.settings.pressure_increment_tolerance;
        let increment = if increment_tolerance > 0.0 && frame.last_rhs.len() == rhs.len() {
            increment_tolerance * distance(&rhs, &frame.last_rhs)
        } else {
            0.0
        };
        // Round-off: a residual r of the Laplacian rows moves the projected velocities by
        // about Δt h r / ρ; the residual that moves them by 1e-15 of the lattice speed h/Δt
        // (rms over the rows) is noise, whatever the relative tolerance asks of a
        // right-hand side that is itself round-off (a fluid at rest without gravity ran 66
        // Krylov iterations per step on one). With gravity or flow it lies orders of
        // magnitude below pressure_tolerance × ‖b‖ and changes nothing.
        let roundoff = self.settings.rest_density * ROUNDOFF_SPEED / (info.dt * info.dt)
            * (rhs.len() as f64).sqrt();
        let floor = increment.max(roundoff);
        let context = SolveContext {
            step: info.step,
            iteration: info.iteration,
            floor,
        };
        let guessed = match frame.recycler.guess(&rhs) {
            Some(guess) => {
                frame.pressure = guess;
                true
            }
            None => false,
        };
        frame.last_rhs = rhs;
        let mut image = vec![0.0; frame.last_rhs.len()];
        let report = frame
            .solver
            .as_mut()
            .expect("the step's PPE solver")
            .solve_imaged(
                &frame.matrix,
                &frame.last_rhs,
                &mut frame.pressure,
                Some(&mut image),
                context,
            )?;
        check_finite(&frame.pressure, info.step, info.iteration, "pressure", 1)?;
        if !(guessed && report.iterations == 0) {
            // A guess taken as it is adds nothing to the span. The pair is (A p, p): with
            // an increment tolerance p solves b only approximately.
            frame.recycler.add(image, frame.pressure.clone());
        }
        let keep = self.settings.pressure_recycled_solutions;
        let mut reused = None;
        while self.recent_solutions.len() >= keep.max(1) {
            reused = self.recent_solutions.pop_front();
        }
        if keep > 0 {
            // The oldest solution's buffer takes the new one: no allocation per solve.
            let mut kept = reused.unwrap_or_default();
            kept.clear();
            kept.extend_from_slice(&frame.pressure);
            self.recent_solutions.push_back(kept);
        }
        self.last_solve = report;
        self.timing.add_krylov(report.iterations);
        self.timing.stop(Stage::PressureSolve, timer);
        Ok(())
    }
}

impl<const D: usize> FluidSolver<D> {
    /// The free surface where the liquid pulls away: a fluid particle next to the free
    /// surface whose solved pressure is negative joins it (p = 0) and the PPE is solved
    /// again, up to [`TENSION_PASSES`] times, in the first coupling iteration of a step.
    /// Returns whether any particle joined. (Wall particles keep their extrapolated
    /// pressure even where it is negative: releasing them too — p_w = 0 — made the
    /// sloshing tank fail within 1.5 s at d = 20 mm.)
    ///
    /// Next to the surface the one-sided divergence of a particle moving away from its
    /// neighbours asks for suction, and a particle with a large negative pressure is pushed
    /// away from the centroid of its neighbours — out of the surface (measured in the
    /// sloshing tank: −1.4 kPa at a particle one layer below the surface, which then left
    /// the water at 0.5 m/s). A free surface cannot carry tension; the particle is released.
    pub(super) fn release_tension(&mut self, frame: &mut StepFrame<D>) -> Result<bool, FluidError> {
        let nf = self.particles.fluid_count;
        let neighbours = &frame.neighbours;
        let free = &frame.free_surface;
        let released: Vec<usize> = (0..nf)
            .into_par_iter()
            .filter(|&i| {
                !free[i]
                    && frame.pressure[i] < 0.0
                    && neighbours
                        .of(i)
                        .iter()
                        .any(|&j| (j as usize) < nf && free[j as usize])
            })
            .collect();
        if released.is_empty() {
            return Ok(false);
        }
        for &i in &released {
            frame.free_surface[i] = true;
            frame.base_rhs[i] = 0.0;
            frame.pressure[i] = 0.0;
        }
        let timer = self.timing.start();
        frame.matrix = self.assemble_ppe(
            &frame.neighbours,
            &frame.operators,
            frame.walls.as_ref(),
            frame.body.as_ref(),
            &frame.free_surface,
        );
        self.timing.stop(Stage::PressureAssembly, timer);
        let previous = frame.solver.take();
        frame.solver = Some(self.prepare_pressure_solver(
            &frame.matrix,
            frame.step,
            &frame.free_surface,
            frame.walls.as_ref(),
            previous,
        )?);
        frame.recycler = crate::pressure::Recycler::new(&frame.matrix, &[]);
        frame.last_rhs.clear();
        Ok(true)
    }
}

/// Re-solves of the first iteration that may release tension (`release_tension`).
pub(super) const TENSION_PASSES: usize = 3;

/// ∂u_n/∂n = n · ⟨∇u⟩ · n at free-surface particle `i` for the velocities `velocity`
/// (`nf × D`): its operators' gradient over its fluid neighbours, and the outward normal
/// n = −c/|c| with c = Σ_j g_ij over them, which points from i towards its neighbours'
/// centroid (0 where c vanishes). The p = 2 ρ ν_s ∂u_n/∂n of `fluid.free_surface_damping`.
fn normal_stretch<const D: usize>(
    neighbours: &Neighbours,
    operators: &Operators<D>,
    nf: usize,
    velocity: &[f64],
    i: usize,
) -> f64 {
    let centroid = operators.gradient(neighbours, i, |j| if j < nf { 1.0 } else { 0.0 });
    let length = centroid.iter().map(|c| c * c).sum::<f64>().sqrt();
    if length == 0.0 {
        return 0.0;
    }
    let n: [f64; D] = std::array::from_fn(|a| -centroid[a] / length);
    let normal = |j: usize| (0..D).map(|a| n[a] * velocity[j * D + a]).sum::<f64>();
    let own = normal(i);
    let gradient = operators.gradient(
        neighbours,
        i,
        |j| {
            if j < nf { normal(j) - own } else { 0.0 }
        },
    );
    (0..D).map(|a| n[a] * gradient[a]).sum()
}

/// A fluid row: p = 0 on the free surface, else the Laplacian over fluid and wall
/// neighbours (bodies are known terms of the right-hand side).
fn fluid_row<const D: usize>(
    neighbours: &Neighbours,
    operators: &Operators<D>,
    i: usize,
    start: usize,
    free: bool,
    scale: f64,
    entries: &mut Vec<(usize, f64)>,
) {
    if free {
        entries.push((i, scale));
        return;
    }
    let mut diagonal = 0.0;
    for (k, j) in neighbours.pairs(i) {
        if j < start {
            let a = operators.a(k);
            entries.push((j, a));
            diagonal -= a;
        }
    }
    entries.push((i, diagonal));
}

/// A body row (`stages/bodies.rs`): p = 0 where isolated, Laplace inside, the face
/// condition p_s + δ n · ⟨∇p⟩_s [− Σ_f ω_sf p_f] on the free and wetted faces.
fn body_row<const D: usize>(
    neighbours: &Neighbours,
    body: &BodyFrame<D>,
    s: usize,
    start: usize,
    entries: &mut Vec<(usize, f64)>,
) {
    let k = s - start;
    let ops = &body.operators;
    match body.rows[k] {
        BodyRow::Isolated => entries.push((s, 1.0)),
        BodyRow::Interior => {
            let mut diagonal = 0.0;
            for (pair, j) in neighbours.pairs(s) {
                let a = ops.a(pair);
                if a != 0.0 {
                    entries.push((j, a));
                    diagonal -= a;
                }
            }
            entries.push((s, diagonal));
        }
        BodyRow::FreeSide | BodyRow::Wetted => {
            let delta = body.face_distance[k];
            let n = &body.normals[k * D..(k + 1) * D];
            let mut diagonal = 1.0;
            for (pair, j) in neighbours.pairs(s) {
                let g = ops.g(pair);
                let w: f64 = (0..D).map(|a| delta * n[a] * g[a]).sum();
                if w != 0.0 {
                    entries.push((j, w));
                    diagonal -= w;
                }
            }
            entries.push((s, diagonal));
            for &(f, omega) in &body.face_sources[body.face_offsets[k]..body.face_offsets[k + 1]] {
                entries.push((f as usize, -omega));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::setup;
    use protocol::StepInfo;
    use protocol::scene::Scene;
    use std::path::Path;

    /// The dam-break column (40 particles across, the scene's walls four layers thick)
    /// after its first coupling iteration, the frame taken out of the solver as `accept`
    /// takes it.
    fn column() -> (super::FluidSolver<2>, super::StepFrame<2>) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/dam-break.toml");
        let scene = Scene::load(&path, &[]).expect("scene");
        let mut solver = setup::solver::<2>(&scene, None).expect("solver");
        let info = StepInfo {
            step: 1,
            iteration: 0,
            time: 2.0e-4,
            dt: 2.0e-4,
        };
        solver
            .iterate(&info, &[], &mut [])
            .expect("first iteration");
        let frame = solver.frame.take().expect("the step's frame");
        (solver, frame)
    }

    /// The fluid shrunk by `strain` towards the column's centre, then the correction's
    /// displacements and the sum of their projections on the outward radius.
    fn corrected(strain: f64) -> (Vec<f64>, f64) {
        let (mut solver, mut frame) = column();
        let nf = solver.particles.fluid_count;
        let centre = [0.05715 / 2.0, 0.05715 / 2.0];
        for x in solver.particles.position[..2 * nf].chunks_mut(2) {
            for a in 0..2 {
                x[a] = centre[a] + (x[a] - centre[a]) * (1.0 - strain);
            }
        }
        let dx = solver.density_correction(&mut frame).expect("correction");
        let outward = (0..nf)
            .map(|i| {
                let x = solver.particles.x(i);
                (0..2)
                    .map(|a| dx[2 * i + a] * (x[a] - centre[a]))
                    .sum::<f64>()
            })
            .sum();
        (dx, outward)
    }

    #[test]
    fn a_settled_density_error_is_left_alone_and_a_drift_is_undone() {
        // On the lattice the interior kernel sums equal σ⁰ to round-off: no correction.
        let (dx, _) = corrected(0.0);
        assert!(dx.iter().all(|&d| d == 0.0));
        // A uniform compression of 1e-7 (a density error of 2e-7) is below the settled
        // error of 1e-6: left alone.
        let (dx, _) = corrected(1e-7);
        assert!(dx.iter().all(|&d| d == 0.0));
        // One of 1e-3 is corrected: the particles move apart, each by about α times the
        // strain times its distance from the centre, at most 0.01 × 1e-3 × 0.04 m = 4e-7 m
        // (4.45e-7 m measured); a factor of two either way is the bound.
        let (dx, outward) = corrected(1e-3);
        let largest = dx.iter().fold(0.0f64, |m, d| m.max(d.abs()));
        assert!(outward > 0.0, "the correction compresses: {outward:e}");
        assert!(
            largest > 2e-7 && largest < 8e-7,
            "largest displacement {largest:e} m"
        );
    }
}
