//! The ISPH fractional step over all particles (eqs. 18–24) and the fluid force on the
//! fictitious particles (eq. 36).
//!
//! A step n → n+1 is split the way the coupler drives it:
//! * [`FluidSolver::iterate`] (once per coupling iteration): on the first call of a step,
//!   [`frame`] freezes xⁿ and builds everything that depends on it only — neighbours, free
//!   surface, operators, wall extrapolation, body rows, the viscous predictor u* (eq. 18),
//!   the PPE matrix and its preconditioner. Every call then imposes the body velocities,
//!   completes the PPE right-hand side, solves eq. 19, projects (eq. 20) the fluid
//!   particles next to the body and returns the forces (eq. 36). Only rows with a
//!   fictitious neighbour depend on the body velocities, so a later iteration touches those
//!   rows, the PPE solve and the body.
//! * [`FluidSolver::accept`]: the projection of every fluid particle with the last
//!   iteration's pressure, the walls' impermeability, direct forcing (eqs. 23–24), the
//!   position update (eq. 22), the density-invariance correction of the positions and
//!   shifting.
//!
//! [`FluidSolver::step`] chains both for fluid-only runs.
//!
//! The PPE unknowns are indexed like the particles: fluid, wall, fictitious.

mod frame;
mod ppe;
mod projection;

use crate::error::FluidError;
use crate::kernel::Kernel;
use crate::operators::Stencil;
use crate::particles::{Kind, Particles};
use crate::pressure::{PreparedSolver, SolveReport, SparseMatrix};
use crate::stages::{BodyRow, Stages};
use crate::timing::{Stage, Timing};
use frame::StepFrame;
use protocol::scene::fluid::PressureSolverKind;
use serde::{Deserialize, Serialize};

/// Target number of coarse aggregates of the two-level PPE preconditioner (a dense LU of
/// this size is factorised once per step).
pub const COARSE_AGGREGATES: usize = 200;

/// Material and numerical settings of the fluid.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Settings {
    /// Rest density ρ_f (kg/m³).
    pub rest_density: f64,
    /// Particle spacing d (m).
    pub spacing: f64,
    /// Smoothing kernel (h = smoothing_ratio × d).
    pub kernel: Kernel,
    /// Reciprocal condition floor of the SPH(2) moment matrix.
    pub conditioning_floor: f64,
    /// PPE solver.
    pub pressure_solver: PressureSolverKind,
    /// Krylov relative tolerance.
    pub pressure_tolerance: f64,
    /// Later coupling iterations: the PPE solve may stop at this fraction of the change of
    /// its right-hand side since the previous iteration (0: never).
    pub pressure_increment_tolerance: f64,
    /// Krylov iteration limit.
    pub pressure_max_iterations: usize,
    /// `lagged-lu`: refactorise after a solve needed more GMRES iterations than this.
    pub pressure_refactor_iterations: usize,
    /// `lagged-lu`: refactorise at the latest after this many steps.
    pub pressure_refactor_steps: u64,
    /// Recent PPE solutions kept across steps for the first guesses.
    pub pressure_recycled_solutions: usize,
    /// `lagged-lu`: factorise in single precision.
    pub pressure_lu_single_precision: bool,
    /// `lagged-lu`: static (symmetric structure) or partial pivoting.
    #[serde(default)]
    pub pressure_lu_pivoting: protocol::scene::fluid::LuPivoting,
    /// `lagged-lu` with static pivoting: the fill-reducing ordering.
    #[serde(default)]
    pub pressure_lu_ordering: protocol::scene::fluid::LuOrdering,
    /// Courant number of the advective time-step limit.
    #[serde(default = "default_courant")]
    pub courant: f64,
    /// α of the PPE's density-invariance term (`fluid.density_relaxation`).
    #[serde(default)]
    pub density_relaxation: f64,
    /// α on the rows with wall neighbours (`fluid.wall_density_relaxation`); `None` in
    /// checkpoints written before it, which then resume with `density_relaxation` there.
    #[serde(default)]
    pub wall_density_relaxation: Option<f64>,
    /// σ⁰, the lattice number density the density-invariance term restores.
    #[serde(default)]
    pub reference_number_density: f64,
    /// Cap the reference pressure of first-order rows' gradients at their neighbours'
    /// largest (`fluid.pressure_peak_limit`; checkpoints written before it resume without).
    #[serde(default)]
    pub pressure_peak_limit: bool,
    /// Also cap peaks of two particles (`fluid.pressure_peak_pairs`; off in checkpoints
    /// written before it).
    #[serde(default)]
    pub pressure_peak_pairs: bool,
}

fn default_courant() -> f64 {
    0.25
}

/// The fluid solver: particles, stages and the current step's frozen data.
#[derive(Debug, Serialize, Deserialize)]
pub struct FluidSolver<const D: usize> {
    /// Settings.
    pub settings: Settings,
    /// Stages built from `fluid.effects`.
    pub stages: Stages,
    /// The particle set at tⁿ.
    pub particles: Particles<D>,
    /// Simulated time tⁿ (s).
    pub time: f64,
    /// Index n of the last accepted step.
    pub step: u64,
    /// Fluid force on every fictitious particle from the last iteration (N; N/m in 2D).
    pub forces: Vec<f64>,
    /// Stage timers.
    pub timing: Timing,
    /// Last PPE solve report.
    pub last_solve: SolveReport,
    /// Free-surface flags of the last accepted step: the fluid particles with p = 0 and,
    /// with bodies, the fictitious particles on a dry face (walls false).
    #[serde(default)]
    pub free_surface: Vec<bool>,
    #[serde(skip)]
    frame: Option<StepFrame<D>>,
    /// The last accepted step's PPE solver, offered to the next step for reuse (lagged LU).
    #[serde(skip)]
    previous_solver: Option<PreparedSolver>,
    /// The last `settings.pressure_recycled_solutions` PPE solutions, oldest first (kept in
    /// checkpoints: they seed the next step's first guesses).
    pub(crate) recent_solutions: std::collections::VecDeque<Vec<f64>>,
    /// The last step's density-invariance correction pressure (kept in checkpoints: it is
    /// the first guess of the next step's correction solve).
    #[serde(default)]
    pub(crate) last_correction: Vec<f64>,
}

impl<const D: usize> FluidSolver<D> {
    /// A solver over `particles` with the given settings and stages.
    pub fn new(settings: Settings, stages: Stages, particles: Particles<D>) -> Self {
        let forces = vec![0.0; particles.fictitious_count() * D];
        Self {
            settings,
            stages,
            particles,
            time: 0.0,
            step: 0,
            forces,
            timing: Timing::default(),
            last_solve: SolveReport::default(),
            free_surface: Vec::new(),
            frame: None,
            previous_solver: None,
            recent_solutions: std::collections::VecDeque::new(),
            last_correction: Vec::new(),
        }
    }

    /// At a checkpoint step: the next step factorises its PPE preconditioner afresh instead
    /// of reusing the lagged one (which a checkpoint does not hold), so that a run restarted
    /// from the checkpoint computes exactly what an uninterrupted run does.
    pub fn forget_preconditioner(&mut self) {
        self.previous_solver = None;
    }

    /// Gravity vector g (zero without the gravity stage).
    fn gravity(&self) -> [f64; D] {
        match &self.stages.gravity {
            Some(g) => std::array::from_fn(|a| g.acceleration[a]),
            None => [0.0; D],
        }
    }

    /// Velocities of the fictitious particles at tⁿ (`count × D`).
    pub fn fictitious_velocities(&self) -> Vec<f64> {
        self.particles.velocity[self.particles.fictitious_start() * D..].to_vec()
    }

    /// The largest Δt ≤ `largest` within the fluid's stability limits at tⁿ.
    pub fn stable_step(&self, largest: f64) -> f64 {
        crate::safety::stable_step(&self.particles, &self.settings, &self.stages, largest)
    }

    /// The time-step limits' error (`FluidError::TimeStep`) if a next step of `dt` exceeds one.
    pub fn check_step(&self, dt: f64) -> Result<(), FluidError> {
        crate::safety::check(
            &self.particles,
            &self.settings,
            &self.stages,
            self.step + 1,
            dt,
        )
    }

    /// The energy guard's check after a fluid-only step (`fluid.energy_rise_limit`), with
    /// the fastest fluid particles named when it fails.
    pub fn check_energy(&self, guard: &crate::safety::EnergyGuard) -> Result<(), FluidError> {
        guard
            .check(self)
            .map_err(|error| self.diagnose(error, None))
    }

    /// One fluid-only step of size `dt`: the bodies keep their velocities and positions.
    pub fn step(&mut self, dt: f64) -> Result<(), FluidError> {
        let info = protocol::StepInfo {
            step: self.step + 1,
            iteration: 0,
            time: self.time + dt,
            dt,
        };
        let velocities = self.fictitious_velocities();
        let start = self.particles.fictitious_start();
        let positions = self.particles.position[start * D..].to_vec();
        let volumes = self.particles.volume[start..].to_vec();
        let mut forces = vec![0.0; velocities.len()];
        self.iterate(&info, &velocities, &mut forces)?; // eqs. 18–20, 36
        self.accept(&info, &velocities, &positions, &volumes) // eqs. 20, 22–24
    }

    /// One coupling iteration from (xⁿ, uⁿ): impose `velocities` on the fictitious
    /// particles, solve eqs. 18–20 and write the force on every fictitious particle
    /// (eq. 36). A pure function of `velocities` apart from the PPE warm start.
    pub fn iterate(
        &mut self,
        info: &protocol::StepInfo,
        velocities: &[f64],
        forces: &mut [f64],
    ) -> Result<(), FluidError> {
        let count = self.particles.fictitious_count();
        if velocities.len() != count * D || forces.len() != count * D {
            return Err(FluidError::Geometry(format!(
                "expected {} velocity and force components ({count} particles), got {} and {}",
                count * D,
                velocities.len(),
                forces.len()
            )));
        }
        let started = std::time::Instant::now();
        if self.frame.as_ref().is_none_or(|f| f.step != info.step) {
            crate::safety::check(
                &self.particles,
                &self.settings,
                &self.stages,
                info.step,
                info.dt,
            )?;
            let frame = self.begin_step(info.step, info.dt);
            self.frame = Some(frame.map_err(|e| self.diagnose(e, None))?);
        }
        let mut frame = self.frame.take().expect("frame just built");
        let result = self
            .solve_iteration(&mut frame, info, velocities, forces)
            .map_err(|e| self.diagnose(e, Some(&frame)));
        frame.iterations += 1;
        self.frame = Some(frame);
        self.timing
            .record_iteration(info.iteration, started.elapsed().as_secs_f64());
        result
    }

    /// Eqs. 19, 20 and 36 for one set of body velocities (eqs. 23–24 impose them).
    fn solve_iteration(
        &mut self,
        frame: &mut StepFrame<D>,
        info: &protocol::StepInfo,
        velocities: &[f64],
        forces: &mut [f64],
    ) -> Result<(), FluidError> {
        let acceleration = self.body_accelerations(velocities, frame.dt); // eqs. 23–24
        let timer = self.timing.start();
        let rhs = self.ppe_rhs(frame, &acceleration); // eq. 19, right-hand side
        self.timing.stop(Stage::PressureAssembly, timer);
        self.solve_pressure(frame, rhs, info)?; // eq. 19
        if frame.iterations == 0 && self.stages.free_surface.is_some() {
            for _ in 0..ppe::TENSION_PASSES {
                if !self.release_tension(frame)? {
                    break;
                }
                let rhs = self.ppe_rhs(frame, &acceleration);
                self.solve_pressure(frame, rhs, info)?;
            }
        }
        let timer = self.timing.start();
        frame.body_velocity.clear();
        frame.body_velocity.extend_from_slice(velocities);
        self.project_near_body(frame, &acceleration, info)?; // eq. 20
        self.body_forces(frame, velocities, forces, info)?; // eq. 36
        self.forces.copy_from_slice(forces);
        self.timing.stop(Stage::Projection, timer);
        Ok(())
    }

    /// Accepts the last iteration as the state at t^{n+1}: fluid u^{n+1} = u** and
    /// x^{n+1} = xⁿ + Δt u^{n+1} (eqs. 22, 24); the fictitious particles take the
    /// structure's velocities, positions and volumes (eq. 24).
    pub fn accept(
        &mut self,
        info: &protocol::StepInfo,
        velocities: &[f64],
        positions: &[f64],
        volumes: &[f64],
    ) -> Result<(), FluidError> {
        let mut frame = match self.frame.take() {
            Some(frame) if frame.step == info.step && frame.iterations > 0 => frame,
            _ => {
                return Err(FluidError::Order(format!(
                    "accept of step {} before any iterate of it",
                    info.step
                )));
            }
        };
        let count = self.particles.fictitious_count();
        if velocities.len() != count * D || positions.len() != count * D || volumes.len() != count {
            return Err(FluidError::Geometry(format!(
                "accept of step {}: buffer sizes do not match {count} particles",
                info.step
            )));
        }
        let timer = self.timing.start();
        let acceleration = self.body_accelerations(&frame.body_velocity, frame.dt);
        self.project_fluid(&mut frame, &acceleration, info) // eq. 20
            .map_err(|e| self.diagnose(e, Some(&frame)))?;
        self.collide(&mut frame);
        self.enforce_wall_contact(&mut frame);
        self.timing.stop(Stage::Projection, timer);

        let timer = self.timing.start();
        self.advance_fluid(&frame); // eqs. 22, 24 (fluid)
        let correction = self
            .density_correction(&mut frame)
            .map_err(|e| self.diagnose(e, Some(&frame)))?;
        let nf = self.particles.fluid_count;
        for (x, dx) in self.particles.position[..nf * D]
            .iter_mut()
            .zip(&correction)
        {
            *x += dx;
        }
        self.impose_body(velocities, positions, volumes, &frame.pressure); // eq. 24 (bodies)
        self.shift(&frame);
        self.time = info.time;
        self.step = info.step;
        self.timing.stop(Stage::Update, timer);
        self.timing.end_step(info.step, frame.iterations);
        self.free_surface = std::mem::take(&mut frame.free_surface);
        if let Some(body) = &frame.body {
            let start = self.particles.fictitious_start();
            self.free_surface.resize(start, false);
            (self.free_surface).extend(body.rows.iter().map(|r| *r == BodyRow::FreeSide));
        }
        self.previous_solver = frame.solver.take();
        Ok(())
    }

    /// Eq. 22 and eq. 24 for the fluid: u^{n+1} = u**, x^{n+1} = xⁿ + Δt u^{n+1}; the
    /// pressures of the fluid and the walls.
    fn advance_fluid(&mut self, frame: &StepFrame<D>) {
        use rayon::prelude::*;
        let (nf, start) = (
            self.particles.fluid_count,
            self.particles.fictitious_start(),
        );
        let dt = frame.dt;
        self.particles.velocity[..nf * D].copy_from_slice(&frame.projected);
        self.particles.position[..nf * D]
            .par_iter_mut()
            .zip(&frame.projected)
            .for_each(|(x, u)| *x += dt * u);
        self.particles.pressure[..start].copy_from_slice(&frame.pressure[..start]);
    }

    /// Eq. 24 for the fictitious particles (direct forcing): the structure's velocities,
    /// positions and volumes, and their pressures of the last iteration.
    fn impose_body(
        &mut self,
        velocities: &[f64],
        positions: &[f64],
        volumes: &[f64],
        pressure: &[f64],
    ) {
        let start = self.particles.fictitious_start();
        self.particles.velocity[start * D..].copy_from_slice(velocities);
        self.particles.position[start * D..].copy_from_slice(positions);
        self.particles.volume[start..].copy_from_slice(volumes);
        if pressure.len() == self.particles.len() {
            self.particles.pressure[start..].copy_from_slice(&pressure[start..]);
        }
    }

    /// The walls' impermeability for free-surface particles (walls stage).
    fn enforce_wall_contact(&self, frame: &mut StepFrame<D>) {
        if let Some(walls) = &self.stages.walls {
            let stencil = Stencil {
                particles: &self.particles,
                neighbours: &frame.neighbours,
                kernel: &self.settings.kernel,
            };
            let spacing = self.settings.spacing;
            walls.enforce_contact(stencil, &frame.free_surface, spacing, &mut frame.projected);
        }
    }

    /// Collisions of approaching close fluid pairs, and of fluid particles with wall and
    /// body particles (collisions stage), after the projection.
    fn collide(&self, frame: &mut StepFrame<D>) {
        if let Some(collisions) = &self.stages.collisions {
            collisions.apply(
                &self.particles,
                &frame.neighbours,
                self.settings.spacing,
                &mut frame.projected,
                &frame.body_velocity,
            );
        }
    }

    /// Particle shifting (shifting stage), after the position update.
    fn shift(&mut self, frame: &StepFrame<D>) {
        if let Some(shifting) = &self.stages.shifting {
            shifting.apply(
                &mut self.particles,
                &frame.neighbours,
                &self.settings.kernel,
                &frame.free_surface,
                self.settings.spacing,
                frame.dt,
            );
        }
    }

    /// Adds to a numerical failure the particles where it went wrong: the rows of the
    /// largest PPE residual (or its non-finite entries) and the fastest fluid particles.
    fn diagnose(&self, error: FluidError, frame: Option<&StepFrame<D>>) -> FluidError {
        if !matches!(
            error,
            FluidError::NotConverged { .. }
                | FluidError::NonFinite { .. }
                | FluidError::Factorisation { .. }
                | FluidError::EnergyRise { .. }
        ) {
            return error;
        }
        let mut lines = Vec::new();
        if let Some(frame) = frame
            && frame.last_rhs.len() == frame.matrix.size()
        {
            let mut image = vec![0.0; frame.matrix.size()];
            frame.matrix.multiply(&frame.pressure, &mut image);
            let mut rows: Vec<(f64, usize)> = image
                .iter()
                .zip(&frame.last_rhs)
                .enumerate()
                .map(|(r, (ax, b))| {
                    let residual = (b - ax).abs();
                    (
                        if residual.is_finite() {
                            residual
                        } else {
                            f64::INFINITY
                        },
                        r,
                    )
                })
                .collect();
            rows.sort_by(|a, b| b.0.total_cmp(&a.0));
            let worst: Vec<String> = rows
                .iter()
                .take(3)
                .map(|&(residual, r)| {
                    format!(
                        "{} (residual {residual:.3e})",
                        self.describe(r, Some(frame))
                    )
                })
                .collect();
            lines.push(format!("largest PPE residuals at {}", worst.join("; ")));
        }
        let mut speeds: Vec<(f64, usize)> = (0..self.particles.fluid_count)
            .map(|i| {
                let u = self.particles.u(i);
                let s = u.iter().map(|v| v * v).sum::<f64>().sqrt();
                (if s.is_finite() { s } else { f64::INFINITY }, i)
            })
            .collect();
        speeds.sort_by(|a, b| b.0.total_cmp(&a.0));
        let fastest: Vec<String> = speeds
            .iter()
            .take(2)
            .map(|&(_, i)| self.describe(i, frame))
            .collect();
        lines.push(format!("fastest fluid particles {}", fastest.join("; ")));
        FluidError::Diagnosed {
            error: Box::new(error),
            particles: lines.join("; "),
        }
    }

    /// Index, kind, position, speed, neighbour count and row type of particle `i`.
    fn describe(&self, i: usize, frame: Option<&StepFrame<D>>) -> String {
        let p = &self.particles;
        if i >= p.len() {
            return format!("row {i}");
        }
        let kind = match p.kind[i] {
            Kind::Fluid => "fluid",
            Kind::Wall => "wall",
            Kind::Fictitious => "fictitious",
        };
        let x: Vec<String> = p.x(i).iter().map(|v| format!("{v:.4}")).collect();
        let u = p.u(i);
        let speed = u.iter().map(|v| v * v).sum::<f64>().sqrt();
        let mut text = format!(
            "{kind} particle {i} at ({}), |u| = {speed:.3e} m/s",
            x.join(", ")
        );
        if let Some(frame) = frame {
            text += &format!(", {} neighbours", frame.neighbours.of(i).len());
            if i < p.fluid_count && frame.free_surface.get(i) == Some(&true) {
                text += ", free surface";
            }
        }
        text
    }

    /// The current step's PPE matrix, rows in particle order (for diagnostics and
    /// benchmarks; `None` before the first iteration of a step).
    pub fn pressure_matrix(&self) -> Option<&SparseMatrix> {
        self.frame.as_ref().map(|f| &f.matrix)
    }

    /// Runs `steps` steps of `dt` in which the fictitious particles move vertically at
    /// w = 1e-2 sin(0.3 n) m/s (their positions held), and returns every step's PPE matrix:
    /// the slowly drifting matrices of a coupled run without a structure solver, for
    /// benchmarks and tests of the pressure solvers.
    pub fn pressure_matrices_with_oscillating_bodies(
        &mut self,
        dt: f64,
        steps: u64,
    ) -> Result<Vec<SparseMatrix>, FluidError> {
        let count = self.particles.fictitious_count();
        let start = self.particles.fictitious_start();
        let positions = self.particles.position[start * D..].to_vec();
        let volumes = self.particles.volume[start..].to_vec();
        let mut forces = vec![0.0; D * count];
        let mut matrices = Vec::new();
        for n in 1..=steps {
            let w = 1e-2 * (0.3 * n as f64).sin();
            let v: Vec<f64> = (0..D * count)
                .map(|k| if k % D == 1 { w } else { 0.0 })
                .collect();
            let info = protocol::StepInfo {
                step: n,
                iteration: 0,
                time: n as f64 * dt,
                dt,
            };
            self.iterate(&info, &v, &mut forces)?;
            matrices.extend(self.pressure_matrix().cloned());
            self.accept(&info, &v, &positions, &volumes)?;
        }
        Ok(matrices)
    }
}

fn check_finite(
    values: &[f64],
    step: u64,
    iteration: u32,
    quantity: &'static str,
    width: usize,
) -> Result<(), FluidError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(k) => Err(FluidError::NonFinite {
            step,
            iteration,
            quantity,
            particle: k / width,
        }),
    }
}
