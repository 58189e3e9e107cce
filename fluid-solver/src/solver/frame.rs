//! The step frame: everything that depends on the step-start positions xⁿ only, built on
//! the first coupling iteration of a step and reused by the others.

use super::{COARSE_AGGREGATES, FluidSolver, check_finite};
use crate::error::FluidError;
use crate::neighbours::Neighbours;
use crate::operators::{Operators, Order, Stencil};
use crate::particles::Kind;
use crate::pressure::{PreparedSolver, Recycler, SolverOptions, SparseMatrix};
use crate::stages::{BodyFrame, WallFrame};
use crate::timing::Stage;
use protocol::scene::fluid::PressureSolverKind;
use rayon::prelude::*;

/// Step-frozen data of one step.
#[derive(Debug)]
pub(super) struct StepFrame<const D: usize> {
    pub step: u64,
    pub dt: f64,
    pub neighbours: Neighbours,
    pub operators: Operators<D>,
    pub body: Option<BodyFrame<D>>,
    pub walls: Option<WallFrame>,
    /// p = 0 rows (fluid particles).
    pub free_surface: Vec<bool>,
    /// u* of the fluid particles (eq. 18), `fluid × D`.
    pub predicted: Vec<f64>,
    /// The PPE right-hand side without the body-acceleration part.
    pub base_rhs: Vec<f64>,
    pub matrix: SparseMatrix,
    /// `None` only while it is being replaced.
    pub solver: Option<PreparedSolver>,
    /// Pressure of every particle from the last solve (warm start).
    pub pressure: Vec<f64>,
    /// u** of the fluid particles: of the last iteration on `near_body`, of all of them
    /// after the projection in `accept`.
    pub projected: Vec<f64>,
    /// Fluid particles with a fictitious neighbour: the only rows whose right-hand side
    /// and u** depend on the body velocities between iterations.
    pub near_body: Vec<u32>,
    /// The previous iteration's PPE right-hand side (empty before the first).
    pub last_rhs: Vec<f64>,
    /// Fictitious velocities of the last iteration.
    pub body_velocity: Vec<f64>,
    pub iterations: u32,
    /// First guesses: the minimal-residual combination of recent solutions.
    pub recycler: Recycler,
}

/// cos 45°: a wall particle whose normal is within 45° of gravity is part of a floor.
pub(super) const FLOOR_COSINE: f64 = std::f64::consts::FRAC_1_SQRT_2;

impl<const D: usize> FluidSolver<D> {
    /// Builds the step's frozen data from xⁿ, uⁿ (first coupling iteration of a step).
    pub(super) fn begin_step(&mut self, step: u64, dt: f64) -> Result<StepFrame<D>, FluidError> {
        let neighbours = self.find_neighbours();
        let mut free_surface = self.detect_free_surface(&neighbours);
        let operators = self.build_operators(&neighbours, &mut free_surface);
        let (walls, body) = self.boundary_frames(&neighbours);
        let predicted = self.predict(&neighbours, &operators, walls.as_ref(), dt); // eq. 18
        check_finite(&predicted, step, 0, "predicted velocity u*", D)?;

        let timer = self.timing.start();
        let matrix = self.assemble_ppe(
            &neighbours,
            &operators,
            walls.as_ref(),
            body.as_ref(),
            &free_surface,
        ); // eq. 19
        let base_rhs = self.ppe_source(
            &neighbours,
            &operators,
            walls.as_ref(),
            &free_surface,
            &predicted,
            dt,
        ); // eq. 19
        self.timing.stop(Stage::PressureAssembly, timer);

        let previous = self.previous_solver.take();
        let solver =
            self.prepare_pressure_solver(&matrix, step, &free_surface, walls.as_ref(), previous)?;
        let recycler = self.first_guess_basis(&matrix);
        let near_body = self.fluid_next_to_body(&neighbours);
        Ok(StepFrame {
            step,
            dt,
            neighbours,
            operators,
            body,
            walls,
            free_surface,
            projected: predicted.clone(),
            predicted,
            base_rhs,
            matrix,
            solver: Some(solver),
            pressure: self.particles.pressure.clone(),
            near_body,
            last_rhs: Vec::new(),
            body_velocity: Vec::new(),
            iterations: 0,
            recycler,
        })
    }

    fn stencil<'a>(&'a self, neighbours: &'a Neighbours) -> Stencil<'a, D> {
        Stencil {
            particles: &self.particles,
            neighbours,
            kernel: &self.settings.kernel,
        }
    }

    fn find_neighbours(&mut self) -> Neighbours {
        let timer = self.timing.start();
        let mut neighbours =
            Neighbours::build(&self.particles, self.settings.kernel.support_radius());
        neighbours.measure(&self.particles, &self.settings.kernel);
        self.timing.stop(Stage::Neighbours, timer);
        neighbours
    }

    /// The p = 0 rows: the free-surface stage's detection (none without it).
    fn detect_free_surface(&mut self, neighbours: &Neighbours) -> Vec<bool> {
        let timer = self.timing.start();
        let flags = match &self.stages.free_surface {
            Some(stage) => stage.detect(self.stencil(neighbours)),
            None => vec![false; self.particles.fluid_count],
        };
        self.timing.stop(Stage::Predictor, timer);
        flags
    }

    /// The operator weights: SPH(2) in the interior, first order in the free-surface band
    /// (free-surface particles and the fluid particles next to them). On the truncated
    /// neighbourhood of a free-surface particle the SPH(2) fit extrapolates: next to a wall
    /// above the water its gradient's response to the particle's own pressure points out
    /// of the liquid, which turns the surface's restoring force into a negative stiffness
    /// (`docs/free-surface-stability.md`). A free-surface particle's operators take the
    /// wall particles under the liquid (floors: wall normal within 45° of gravity) and
    /// leave out the others; in its pressure gradient a floor particle enters with
    /// max(p_w, 0) (`projection.rs`), so the floor bears a free particle by the pressure
    /// extrapolated from the liquid on it but never holds it by suction. Without them a
    /// free particle met floors only through the kinematic contact condition of
    /// `stages/walls.rs`, which stops it but does not lift it: the sheet at the tip of a
    /// dam break was squashed to 0.02–0.4 d above the floor and threw particles off when
    /// they left the surface. Side walls stay out: there the extrapolation is a
    /// hydrostatic continuation along the wall, negative above the water, which held the
    /// particle by suction or pushed it off (with every wall in, the sloshing tank at
    /// d = 20 mm failed at t = 3 s). Free particles meet side walls only through the contact
    /// condition. A fluid particle left without any operator is free.
    fn build_operators(
        &mut self,
        neighbours: &Neighbours,
        free_surface: &mut [bool],
    ) -> Operators<D> {
        let timer = self.timing.start();
        let particles = &self.particles;
        let nf = particles.fluid_count;
        let band: Vec<bool> = (0..nf)
            .into_par_iter()
            .map(|i| {
                free_surface[i]
                    || neighbours
                        .of(i)
                        .iter()
                        .any(|&j| (j as usize) < nf && free_surface[j as usize])
            })
            .collect();
        // Wall particles under the liquid (normal within 45° of gravity): the only ones a
        // free-surface particle takes as neighbours.
        let g = self.gravity();
        let g_norm = g.iter().map(|v| v * v).sum::<f64>().sqrt();
        let floor_like: Vec<bool> = match (&self.stages.walls, g_norm > 0.0) {
            (Some(walls), true) => (0..particles.wall_count)
                .map(|w| {
                    let n = walls.normal::<D>(w);
                    (0..D).map(|a| n[a] * g[a]).sum::<f64>() > FLOOR_COSINE * g_norm
                })
                .collect(),
            _ => Vec::new(),
        };
        let operators = Operators::build(
            self.stencil(neighbours),
            self.settings.conditioning_floor,
            |i| match particles.kind[i] {
                Kind::Wall => Order::None,
                Kind::Fluid if band[i] => Order::First,
                _ => Order::Second,
            },
            |i, j| {
                !(i < nf && free_surface[i] && particles.kind[j] == Kind::Wall)
                    || floor_like.get(j - nf).copied().unwrap_or(false)
            },
        );
        for (flag, order) in free_surface.iter_mut().zip(&operators.order) {
            *flag |= *order == Order::None;
        }
        self.timing.stop(Stage::Operators, timer);
        operators
    }

    /// The walls' extrapolation weights and the bodies' rows (with their stages).
    fn boundary_frames(
        &mut self,
        neighbours: &Neighbours,
    ) -> (Option<WallFrame>, Option<BodyFrame<D>>) {
        let timer = self.timing.start();
        let stencil = self.stencil(neighbours);
        let gravity = self.gravity();
        let walls = self
            .stages
            .walls
            .as_ref()
            .map(|w| w.frame(stencil, gravity));
        let floor = self.settings.conditioning_floor;
        let air = self.stages.free_surface.as_ref();
        let body = (self.stages.bodies.as_ref()).map(|b| b.frame(stencil, floor, air));
        self.timing.stop(Stage::Operators, timer);
        (walls, body)
    }

    /// Eq. 18 on the fluid particles: u* = uⁿ + Δt (ν ⟨∇²uⁿ⟩ + g). A wall neighbour takes
    /// the no-slip mirror of the fluid velocity around it (`stages/walls.rs`), a body
    /// particle its velocity at tⁿ.
    fn predict(
        &mut self,
        neighbours: &Neighbours,
        operators: &Operators<D>,
        walls: Option<&WallFrame>,
        dt: f64,
    ) -> Vec<f64> {
        let timer = self.timing.start();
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
                let laplacian = operators.vector_laplacian(neighbours, i, |j| {
                    let uj = match walls {
                        Some(walls) if particles.kind[j] == Kind::Wall => {
                            walls.mirrored_velocity(particles, j - particles.fluid_count)
                        }
                        _ => particles.u(j),
                    };
                    std::array::from_fn(|a| uj[a] - ui[a])
                });
                for a in 0..D {
                    acceleration[a] += nu * laplacian[a];
                }
            }
            for a in 0..D {
                u[a] += dt * acceleration[a];
            }
        });
        self.timing.stop(Stage::Predictor, timer);
        predicted
    }

    /// The PPE solver of the step: factorisation or preconditioner (with the last step's
    /// lagged LU offered for reuse).
    pub(super) fn prepare_pressure_solver(
        &mut self,
        matrix: &SparseMatrix,
        step: u64,
        free_surface: &[bool],
        walls: Option<&WallFrame>,
        previous: Option<PreparedSolver>,
    ) -> Result<PreparedSolver, FluidError> {
        let timer = self.timing.start();
        let s = &self.settings;
        let aggregates = (s.pressure_solver == PressureSolverKind::Bicgstab)
            .then(|| self.aggregates(free_surface, walls));
        let options = SolverOptions {
            kind: s.pressure_solver,
            tolerance: s.pressure_tolerance,
            max_iterations: s.pressure_max_iterations,
            refactor_iterations: s.pressure_refactor_iterations,
            refactor_steps: s.pressure_refactor_steps,
            single_precision: s.pressure_lu_single_precision,
            pivoting: s.pressure_lu_pivoting,
            ordering: s.pressure_lu_ordering,
            body_rows: (self.particles.fictitious_start(), matrix.size()),
        };
        let solver = PreparedSolver::prepare(matrix, options, step, aggregates, previous);
        self.timing.stop(Stage::PressureFactorisation, timer);
        solver
    }

    /// The first-guess basis from the last steps' solutions, re-imaged with this matrix.
    fn first_guess_basis(&mut self, matrix: &SparseMatrix) -> Recycler {
        let timer = self.timing.start();
        self.recent_solutions.make_contiguous();
        let recycler = Recycler::new(matrix, self.recent_solutions.as_slices().0);
        self.timing.stop(Stage::PressureFactorisation, timer);
        recycler
    }

    /// Fluid particles with a fictitious neighbour.
    fn fluid_next_to_body(&self, neighbours: &Neighbours) -> Vec<u32> {
        if self.stages.bodies.is_none() {
            return Vec::new();
        }
        let start = self.particles.fictitious_start();
        (0..self.particles.fluid_count as u32)
            .into_par_iter()
            .filter(|&i| {
                neighbours
                    .of(i as usize)
                    .iter()
                    .any(|&j| j as usize >= start)
            })
            .collect()
    }

    /// Coarse aggregates of the PPE unknowns for the two-level preconditioner: boxes of a
    /// uniform grid sized for about [`COARSE_AGGREGATES`] boxes. Dirichlet rows (free
    /// surface, walls without fluid) stay out of the coarse space.
    fn aggregates(&self, free_surface: &[bool], walls: Option<&WallFrame>) -> (Vec<u32>, usize) {
        let particles = &self.particles;
        let nf = particles.fluid_count;
        let unknowns = particles.len();
        let fixed = |u: usize| {
            (u < nf && free_surface[u])
                || (particles.kind[u] == Kind::Wall
                    && walls.is_none_or(|w| w.sources(u - nf).is_empty()))
        };
        let mut lo = [f64::INFINITY; D];
        let mut hi = [f64::NEG_INFINITY; D];
        for u in 0..unknowns {
            let x = particles.x(u);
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
            if fixed(u) {
                continue;
            }
            let x = particles.x(u);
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
}
