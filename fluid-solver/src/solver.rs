//! The ISPH fractional step over all particles (eqs. 18–24) and the fluid force on the
//! fictitious particles (eq. 36).
//!
//! A step n → n+1 is split the way the coupler drives it:
//! * [`FluidSolver::iterate`] (once per coupling iteration): on the first call of a step,
//!   freeze xⁿ and build everything that depends on it only — neighbours, operators, free
//!   surface, the viscous predictor u* (eq. 18), the PPE matrix and its factorisation. Every
//!   call then imposes the body velocities, builds the PPE right-hand side, solves eq. 19,
//!   projects (eq. 20) on the fluid particles next to the body and returns the forces
//!   (eq. 36). Only rows with a fictitious neighbour depend on the body velocities, so
//!   a later iteration touches those rows, the PPE solve and the body.
//! * [`FluidSolver::accept`]: the projection of every fluid particle with the last
//!   iteration's pressure, direct forcing (eqs. 23–24) and the position update (eq. 22).
//!
//! [`FluidSolver::step`] chains both for fluid-only runs.

use crate::error::FluidError;
use crate::kernel::Kernel;
use crate::neighbours::Neighbours;
use crate::operators::{Operators, Order, Stencil};
use crate::particles::{Kind, Particles};
use crate::pressure::{
    PreparedSolver, Recycler, SolveContext, SolveReport, SolverOptions, SparseMatrix, distance,
};
use crate::stages::{BodyFrame, BodyRow, Stages};
use crate::timing::{Stage, Timing};
use protocol::scene::fluid::PressureSolverKind;
use rayon::prelude::*;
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
}

/// Everything that depends on the step-start positions xⁿ only, built on the first
/// coupling iteration of a step and reused by the others.
#[derive(Debug)]
struct StepFrame<const D: usize> {
    step: u64,
    dt: f64,
    neighbours: Neighbours,
    operators: Operators<D>,
    body: Option<BodyFrame<D>>,
    free_surface: Vec<bool>,
    /// u* of the fluid particles (eq. 18), `fluid × D`.
    predicted: Vec<f64>,
    /// ρ/Δt ⟨∇·u*⟩ − (known wall terms), per unknown, without the body-acceleration part.
    base_rhs: Vec<f64>,
    matrix: SparseMatrix,
    solver: PreparedSolver,
    /// Pressure unknowns of the last solve (warm start): fluid, then fictitious.
    pressure: Vec<f64>,
    /// u** of the fluid particles: of the last iteration on `near_body`, of all of them
    /// after [`FluidSolver::accept`].
    projected: Vec<f64>,
    /// Fluid particles with a fictitious neighbour: the only rows whose right-hand side
    /// and u** depend on the body velocities between iterations.
    near_body: Vec<u32>,
    /// The previous iteration's PPE right-hand side (empty before the first).
    last_rhs: Vec<f64>,
    /// Fictitious velocities of the last iteration.
    body_velocity: Vec<f64>,
    iterations: u32,
    /// First guesses: the minimal-residual combination of recent solutions (this step's
    /// and the last steps', re-imaged with this step's matrix).
    recycler: Recycler,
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
    #[serde(skip)]
    frame: Option<StepFrame<D>>,
    /// The last accepted step's PPE solver, offered to the next step for reuse (lagged LU).
    #[serde(skip)]
    previous_solver: Option<PreparedSolver>,
    /// The last `settings.pressure_recycled_solutions` PPE solutions, oldest first.
    #[serde(skip)]
    recent_solutions: std::collections::VecDeque<Vec<f64>>,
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
            frame: None,
            previous_solver: None,
            recent_solutions: std::collections::VecDeque::new(),
        }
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
        self.accept(&info, &velocities, &positions, &volumes) // eqs. 22–24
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
            self.frame = Some(self.begin_step(info.step, info.dt)?);
        }
        let mut frame = self.frame.take().expect("frame just built");
        let result = self.solve_iteration(&mut frame, info, velocities, forces);
        frame.iterations += 1;
        self.frame = Some(frame);
        self.timing
            .record_iteration(info.iteration, started.elapsed().as_secs_f64());
        result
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
        let frame = match self.frame.take() {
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
        let mut frame = frame;
        // Eq. 20 for every fluid particle with the last iteration's pressure and body
        // velocities (the iterations projected only the particles next to the body).
        let acceleration = self.body_accelerations(&frame.body_velocity, frame.dt);
        let projected: Vec<f64> = (0..self.particles.fluid_count)
            .into_par_iter()
            .flat_map_iter(|i| self.projected_velocity(&frame, &acceleration, i))
            .collect();
        let last = frame.iterations.saturating_sub(1);
        check_finite(&projected, info.step, last, "velocity u**", D)?;
        frame.projected = projected;
        self.timing.stop(Stage::Projection, timer);
        let timer = self.timing.start();
        let (nf, start) = (
            self.particles.fluid_count,
            self.particles.fictitious_start(),
        );
        let dt = frame.dt;
        // Eq. 24 (fluid) and eq. 22.
        self.particles.velocity[..nf * D].copy_from_slice(&frame.projected);
        self.particles.position[..nf * D]
            .par_iter_mut()
            .zip(&frame.projected)
            .for_each(|(x, u)| *x += dt * u);
        self.particles.pressure[..nf].copy_from_slice(&frame.pressure[..nf]);
        // Eq. 24 (fictitious particles, direct forcing): from the structure.
        self.particles.velocity[start * D..].copy_from_slice(velocities);
        self.particles.position[start * D..].copy_from_slice(positions);
        self.particles.volume[start..].copy_from_slice(volumes);
        if count > 0 {
            self.particles.pressure[start..].copy_from_slice(&frame.pressure[nf..]);
        }
        if let Some(shifting) = &self.stages.shifting {
            shifting.apply(
                &mut self.particles,
                &frame.neighbours,
                &self.settings.kernel,
                &frame.free_surface,
                self.settings.spacing,
            );
        }
        self.time = info.time;
        self.step = info.step;
        self.timing.stop(Stage::Update, timer);
        self.timing.end_step(info.step, frame.iterations);
        self.previous_solver = Some(frame.solver);
        Ok(())
    }

    /// Builds the step's frozen data from xⁿ, uⁿ (first coupling iteration of a step).
    fn begin_step(&mut self, step: u64, dt: f64) -> Result<StepFrame<D>, FluidError> {
        let kernel = self.settings.kernel;
        let particles = &self.particles;
        let timer = self.timing.start();
        let neighbours = Neighbours::build(particles, kernel.support_radius());
        self.timing.stop(Stage::Neighbours, timer);

        let timer = self.timing.start();
        let stencil = Stencil {
            particles,
            neighbours: &neighbours,
            kernel: &kernel,
        };
        let floor = self.settings.conditioning_floor;
        let operators = Operators::build(
            stencil,
            floor,
            |i| particles.kind[i] != Kind::Wall,
            |_, _| true,
        );
        let body = self.stages.bodies.as_ref().map(|b| b.frame(stencil, floor));
        self.timing.stop(Stage::Operators, timer);

        let timer = self.timing.start();
        let free_surface = match &self.stages.free_surface {
            Some(stage) => stage.detect(stencil, &operators),
            None => operators.order[..particles.fluid_count]
                .iter()
                .map(|o| *o == Order::None)
                .collect(),
        };
        let predicted = self.predict(&neighbours, &operators, dt); // eq. 18
        check_finite(&predicted, step, 0, "predicted velocity u*", D)?;
        self.timing.stop(Stage::Predictor, timer);

        let timer = self.timing.start();
        let matrix = self.assemble_matrix(&neighbours, &operators, body.as_ref(), &free_surface);
        let base_rhs = self.base_rhs(&neighbours, &operators, &free_surface, &predicted, dt);
        self.timing.stop(Stage::PressureAssembly, timer);

        let timer = self.timing.start();
        let s = &self.settings;
        let aggregates = (s.pressure_solver == PressureSolverKind::Bicgstab)
            .then(|| self.aggregates(&free_surface, body.as_ref()));
        let options = SolverOptions {
            kind: s.pressure_solver,
            tolerance: s.pressure_tolerance,
            max_iterations: s.pressure_max_iterations,
            refactor_iterations: s.pressure_refactor_iterations,
            refactor_steps: s.pressure_refactor_steps,
            single_precision: s.pressure_lu_single_precision,
        };
        let previous = self.previous_solver.take();
        let solver = PreparedSolver::prepare(&matrix, options, step, aggregates, previous)?;
        self.recent_solutions.make_contiguous();
        let recycler = Recycler::new(&matrix, self.recent_solutions.as_slices().0);
        self.timing.stop(Stage::PressureFactorisation, timer);

        let (nf, start) = (
            self.particles.fluid_count,
            self.particles.fictitious_start(),
        );
        let mut pressure = self.particles.pressure[..nf].to_vec();
        pressure.extend_from_slice(&self.particles.pressure[start..]);
        let near_body: Vec<u32> = if self.stages.bodies.is_some() {
            (0..nf as u32)
                .into_par_iter()
                .filter(|&i| {
                    neighbours
                        .of(i as usize)
                        .iter()
                        .any(|&j| j as usize >= start)
                })
                .collect()
        } else {
            Vec::new()
        };
        Ok(StepFrame {
            step,
            dt,
            neighbours,
            operators,
            body,
            free_surface,
            projected: predicted.clone(),
            predicted,
            near_body,
            last_rhs: Vec::new(),
            base_rhs,
            matrix,
            solver,
            pressure,
            body_velocity: Vec::new(),
            iterations: 0,
            recycler,
        })
    }

    /// Coarse aggregates of the PPE unknowns for the two-level preconditioner: boxes of a
    /// uniform grid sized for about [`COARSE_AGGREGATES`] boxes. Dirichlet (free-surface)
    /// unknowns stay out of the coarse space.
    fn aggregates(&self, free_surface: &[bool], body: Option<&BodyFrame<D>>) -> (Vec<u32>, usize) {
        let particles = &self.particles;
        let (nf, start) = (particles.fluid_count, particles.fictitious_start());
        let count = if body.is_some() {
            particles.fictitious_count()
        } else {
            0
        };
        let particle = |u: usize| if u < nf { u } else { start + u - nf };
        let unknowns = nf + count;
        let mut lo = [f64::INFINITY; D];
        let mut hi = [f64::NEG_INFINITY; D];
        for u in 0..unknowns {
            let x = particles.x(particle(u));
            for a in 0..D {
                lo[a] = lo[a].min(x[a]);
                hi[a] = hi[a].max(x[a]);
            }
        }
        let volume: f64 = (0..D)
            .map(|a| (hi[a] - lo[a]).max(self.settings.spacing))
            .product();
        let edge = (volume / COARSE_AGGREGATES as f64)
            .powf(1.0 / D as f64)
            .max(2.0 * self.settings.spacing);
        let cells: [usize; D] =
            std::array::from_fn(|a| ((hi[a] - lo[a]) / edge).floor() as usize + 1);
        let mut id_of_cell = std::collections::HashMap::new();
        let mut aggregate = vec![u32::MAX; unknowns];
        for (u, slot) in aggregate.iter_mut().enumerate() {
            if u < nf && free_surface[u] {
                continue;
            }
            let x = particles.x(particle(u));
            let mut cell = 0;
            for a in (0..D).rev() {
                cell =
                    cell * cells[a] + (((x[a] - lo[a]) / edge).floor() as usize).min(cells[a] - 1);
            }
            let next = id_of_cell.len() as u32;
            *slot = *id_of_cell.entry(cell).or_insert(next);
        }
        (aggregate, id_of_cell.len())
    }

    /// Eq. 18 on the fluid particles: u* = uⁿ + Δt (ν ⟨∇²uⁿ⟩ + g). Walls have u = 0, bodies
    /// their velocity at tⁿ.
    fn predict(&self, neighbours: &Neighbours, operators: &Operators<D>, dt: f64) -> Vec<f64> {
        let particles = &self.particles;
        let g = self.gravity();
        let nu = self
            .stages
            .viscosity
            .as_ref()
            .map_or(0.0, |v| v.dynamic_viscosity / self.settings.rest_density);
        let mut predicted = particles.velocity[..particles.fluid_count * D].to_vec();
        predicted.par_chunks_mut(D).enumerate().for_each(|(i, u)| {
            let mut acceleration = g;
            if nu > 0.0 {
                let ui = particles.u(i);
                for (k, &j) in neighbours.range(i).zip(neighbours.of(i)) {
                    let uj = particles.u(j as usize);
                    for a in 0..D {
                        acceleration[a] += nu * operators.laplacian[k] * (uj[a] - ui[a]);
                    }
                }
            }
            for a in 0..D {
                u[a] += dt * acceleration[a];
            }
        });
        predicted
    }

    /// The PPE matrix (eq. 19): fluid rows first, then the body pressure rows.
    fn assemble_matrix(
        &self,
        neighbours: &Neighbours,
        operators: &Operators<D>,
        body: Option<&BodyFrame<D>>,
        free_surface: &[bool],
    ) -> SparseMatrix {
        let particles = &self.particles;
        let (nf, start) = (particles.fluid_count, particles.fictitious_start());
        let count = if body.is_some() {
            particles.fictitious_count()
        } else {
            0
        };
        let unknown = |j: usize| if j < nf { j } else { nf + (j - start) };
        let rows: Vec<Vec<(usize, f64)>> = (0..nf + count)
            .into_par_iter()
            .map(|row| {
                if row < nf {
                    let i = row;
                    if free_surface[i] {
                        return vec![(i, 1.0)];
                    }
                    let mut entries = Vec::with_capacity(neighbours.of(i).len() + 1);
                    let mut diagonal = 0.0;
                    for (k, &j) in neighbours.range(i).zip(neighbours.of(i)) {
                        if (j as usize) < nf {
                            entries.push((j as usize, operators.laplacian[k]));
                            diagonal -= operators.laplacian[k];
                        }
                    }
                    entries.push((i, diagonal));
                    return entries;
                }
                let body = body.expect("body rows only with the bodies stage");
                let k = row - nf;
                let s = start + k;
                let ops = &body.operators;
                match body.rows[k] {
                    BodyRow::Isolated => vec![(row, 1.0)],
                    BodyRow::Interior => {
                        let mut entries = Vec::new();
                        let mut diagonal = 0.0;
                        for (pair, &j) in neighbours.range(s).zip(neighbours.of(s)) {
                            if ops.a(pair) != 0.0 {
                                entries.push((unknown(j as usize), ops.a(pair)));
                                diagonal -= ops.a(pair);
                            }
                        }
                        entries.push((row, diagonal));
                        entries
                    }
                    BodyRow::FreeSide | BodyRow::Wetted => {
                        // p_s + δ n · Σ_j g_sj (p_j − p_s) [− Σ_f ω_sf p_f] = …
                        let delta = body.face_distance[k];
                        let n = &body.normals[k * D..(k + 1) * D];
                        let mut entries = Vec::new();
                        let mut diagonal = 1.0;
                        for (pair, &j) in neighbours.range(s).zip(neighbours.of(s)) {
                            let g = ops.g(pair);
                            let w: f64 = (0..D).map(|a| delta * n[a] * g[a]).sum();
                            if w != 0.0 {
                                entries.push((unknown(j as usize), w));
                                diagonal -= w;
                            }
                        }
                        entries.push((row, diagonal));
                        for &(f, omega) in
                            &body.face_sources[body.face_offsets[k]..body.face_offsets[k + 1]]
                        {
                            entries.push((f as usize, -omega));
                        }
                        entries
                    }
                }
            })
            .collect();
        SparseMatrix::from_rows(rows)
    }

    /// The part of the PPE right-hand side that does not depend on the body velocities:
    /// ρ/Δt ⟨∇·u*⟩ on fluid rows with the no-slip extension ũ_j = v_jⁿ + Δt g on solid
    /// neighbours, minus the Neumann gravity terms Σ_solid a_ij ρ g · r_ij.
    fn base_rhs(
        &self,
        neighbours: &Neighbours,
        operators: &Operators<D>,
        free_surface: &[bool],
        predicted: &[f64],
        dt: f64,
    ) -> Vec<f64> {
        let particles = &self.particles;
        let nf = particles.fluid_count;
        let count = if self.stages.bodies.is_some() {
            particles.fictitious_count()
        } else {
            0
        };
        let rho = self.settings.rest_density;
        let g = self.gravity();
        let mut rhs = vec![0.0; nf + count];
        rhs[..nf].par_iter_mut().enumerate().for_each(|(i, out)| {
            if free_surface[i] {
                return;
            }
            let xi = particles.x(i);
            let ui: [f64; D] = std::array::from_fn(|a| predicted[i * D + a]);
            let (mut divergence, mut known) = (0.0, 0.0);
            for (k, &j) in neighbours.range(i).zip(neighbours.of(i)) {
                let j = j as usize;
                let uj: [f64; D] = if j < nf {
                    std::array::from_fn(|a| predicted[j * D + a])
                } else {
                    let vj = particles.u(j);
                    std::array::from_fn(|a| vj[a] + dt * g[a])
                };
                let gk = operators.g(k);
                for a in 0..D {
                    divergence += gk[a] * (uj[a] - ui[a]);
                }
                if j >= nf {
                    let xj = particles.x(j);
                    let gr: f64 = (0..D).map(|a| g[a] * (xj[a] - xi[a])).sum();
                    known += operators.laplacian[k] * rho * gr;
                }
            }
            *out = rho / dt * divergence - known;
        });
        rhs
    }

    /// Eqs. 19, 20 and 36 for one set of body velocities.
    fn solve_iteration(
        &mut self,
        frame: &mut StepFrame<D>,
        info: &protocol::StepInfo,
        velocities: &[f64],
        forces: &mut [f64],
    ) -> Result<(), FluidError> {
        let particles = &self.particles;
        let (nf, start) = (particles.fluid_count, particles.fictitious_start());
        let rho = self.settings.rest_density;
        let dt = frame.dt;
        let acceleration = self.body_accelerations(velocities, dt);

        let timer = self.timing.start();
        let neighbours = &frame.neighbours;
        let operators = &frame.operators;
        let mut rhs = frame.base_rhs.clone();
        // Fluid rows: the body-acceleration part of the Neumann terms, + Σ a_ij ρ a_j · r_ij
        // (only rows with a fictitious neighbour have one).
        let near_terms: Vec<f64> = frame
            .near_body
            .par_iter()
            .map(|&i| {
                let i = i as usize;
                if frame.free_surface[i] {
                    return 0.0;
                }
                let xi = particles.x(i);
                let mut sum = 0.0;
                for (k, &j) in neighbours.range(i).zip(neighbours.of(i)) {
                    let j = j as usize;
                    if j >= start {
                        let xj = particles.x(j);
                        let a = &acceleration[(j - start) * D..(j - start + 1) * D];
                        let ar: f64 = (0..D).map(|c| a[c] * (xj[c] - xi[c])).sum();
                        sum += operators.laplacian[k] * rho * ar;
                    }
                }
                sum
            })
            .collect();
        for (&i, term) in frame.near_body.iter().zip(&near_terms) {
            rhs[i as usize] += term;
        }
        // Wetted body rows: ρ (g − a_s) · Σ_f ω_sf (x_face − x_f).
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
                let mut value = 0.0;
                for &(f, omega) in
                    &body.face_sources[body.face_offsets[k]..body.face_offsets[k + 1]]
                {
                    let xf = particles.x(f as usize);
                    value += omega
                        * (0..D)
                            .map(|c| (g[c] - a[c]) * (face[c] - xf[c]))
                            .sum::<f64>();
                }
                rhs[nf + k] = rho * value;
            }
        }
        self.timing.stop(Stage::PressureAssembly, timer);

        let timer = self.timing.start();
        // Later iterations solve the increment b − b′ to `pressure_increment_tolerance`.
        let increment_tolerance = self.settings.pressure_increment_tolerance;
        let floor = if increment_tolerance > 0.0 && frame.last_rhs.len() == rhs.len() {
            increment_tolerance * distance(&rhs, &frame.last_rhs)
        } else {
            0.0
        };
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
        let report = frame
            .solver
            .solve(&frame.matrix, &rhs, &mut frame.pressure, context)?; // eq. 19
        check_finite(&frame.pressure, info.step, info.iteration, "pressure", 1)?;
        if !(guessed && report.iterations == 0) {
            // A guess taken as it is adds nothing to the span. The pair is (A p, p): with
            // an increment tolerance p solves b only approximately.
            let mut image = vec![0.0; rhs.len()];
            frame.matrix.multiply(&frame.pressure, &mut image);
            frame.recycler.add(image, frame.pressure.clone());
        }
        frame.last_rhs = rhs;
        let keep = self.settings.pressure_recycled_solutions;
        while self.recent_solutions.len() >= keep.max(1) {
            self.recent_solutions.pop_front();
        }
        if keep > 0 {
            self.recent_solutions.push_back(frame.pressure.clone());
        }
        self.last_solve = report;
        self.timing.add_krylov(report.iterations);
        self.timing.stop(Stage::PressureSolve, timer);

        let timer = self.timing.start();
        // Eq. 20 where the forces need it; `accept` projects every particle.
        frame.body_velocity.clear();
        frame.body_velocity.extend_from_slice(velocities);
        if !frame.near_body.is_empty() {
            let near: Vec<[f64; D]> = frame
                .near_body
                .par_iter()
                .map(|&i| self.projected_velocity(frame, &acceleration, i as usize))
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
        }

        // Eq. 36: f_s = V_s (−⟨∇p⟩_s + μ ⟨∇²u**⟩_s).
        forces.fill(0.0);
        let pressure = &frame.pressure;
        if let Some(body) = &frame.body {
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
                let ps = pressure[nf + k];
                let us = velocity_of(s);
                let mut gradient = [0.0; D];
                let mut laplacian = [0.0; D];
                for (pair, &j) in neighbours.range(s).zip(neighbours.of(s)) {
                    let j = j as usize;
                    if j >= start {
                        let g = body.operators.g(pair);
                        for c in 0..D {
                            gradient[c] += g[c] * (pressure[nf + j - start] - ps);
                        }
                    }
                    if mu > 0.0 {
                        let uj = velocity_of(j);
                        for c in 0..D {
                            laplacian[c] += operators.laplacian[pair] * (uj[c] - us[c]);
                        }
                    }
                }
                let volume = particles.volume[s];
                for c in 0..D {
                    f[c] = volume * (-gradient[c] + mu * laplacian[c]);
                }
            });
            check_finite(forces, info.step, info.iteration, "fictitious force", D)?;
        }
        self.forces.copy_from_slice(forces);
        self.timing.stop(Stage::Projection, timer);
        Ok(())
    }

    /// Body accelerations a_s = (v_s^{n+1} − v_sⁿ) / Δt from imposed velocities.
    fn body_accelerations(&self, velocities: &[f64], dt: f64) -> Vec<f64> {
        let start = self.particles.fictitious_start();
        velocities
            .iter()
            .zip(&self.particles.velocity[start * D..])
            .map(|(v, vn)| (v - vn) / dt)
            .collect()
    }

    /// Eq. 20 for fluid particle `i`: u** = u* − Δt/ρ ⟨∇p⟩ with the Neumann extension
    /// p_j − p_i = ρ (g − a_j) · r_ij on solid neighbours (a_j = 0 on walls).
    fn projected_velocity(&self, frame: &StepFrame<D>, acceleration: &[f64], i: usize) -> [f64; D] {
        let particles = &self.particles;
        let (nf, start) = (particles.fluid_count, particles.fictitious_start());
        let (rho, g, dt) = (self.settings.rest_density, self.gravity(), frame.dt);
        let (neighbours, operators, pressure) =
            (&frame.neighbours, &frame.operators, &frame.pressure);
        let xi = particles.x(i);
        let mut gradient = [0.0; D];
        for (k, &j) in neighbours.range(i).zip(neighbours.of(i)) {
            let j = j as usize;
            let difference = if j < nf {
                pressure[j] - pressure[i]
            } else {
                let xj = particles.x(j);
                let a: [f64; D] = if j >= start {
                    std::array::from_fn(|c| acceleration[(j - start) * D + c])
                } else {
                    [0.0; D]
                };
                rho * (0..D).map(|c| (g[c] - a[c]) * (xj[c] - xi[c])).sum::<f64>()
            };
            let gk = operators.g(k);
            for c in 0..D {
                gradient[c] += gk[c] * difference;
            }
        }
        std::array::from_fn(|c| frame.predicted[i * D + c] - dt / rho * gradient[c])
    }

    /// The current step's PPE matrix, fluid rows then body rows (for diagnostics and
    /// benchmarks; `None` before the first iteration of a step).
    pub fn pressure_matrix(&self) -> Option<&SparseMatrix> {
        self.frame.as_ref().map(|f| &f.matrix)
    }

    /// Free-surface flags of the fluid particles in the current step (empty before the first
    /// iteration of a step).
    pub fn free_surface(&self) -> &[bool] {
        self.frame.as_ref().map_or(&[], |f| &f.free_surface)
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
