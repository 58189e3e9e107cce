//! A linear added-mass model of the fluid–structure interface, with a known fixed point, for
//! testing the coupler (physics notes §6; Causin, Gerbeau & Nobile 2005).
//!
//! Every interface component j is an independent oscillator:
//!
//! * fluid:     f_j = F − A_j (u_j − uⁿ_j) / Δt      (added mass A_j reacting to acceleration)
//! * structure: m (v_j − vⁿ_j) / Δt + k (xⁿ_j + Δt v_j) = f_j   (backward Euler)
//!
//! so ũ = S(F(u)) = c_j − μ_j u_j with μ_j = A_j / (m + k Δt²). Plain Gauss–Seidel multiplies
//! the error by −μ_j per iteration; constant relaxation ω by 1 − ω(1 + μ_j); Aitken with one
//! distinct μ finds the root after two updates.

use protocol::{FluidHandler, Geometry, HandlerError, StepInfo, StructureHandler};

/// The structure half: mass `mass` and stiffness `stiffness` per component.
#[derive(Debug, Clone)]
pub struct ModelStructure {
    pub dimension: usize,
    pub count: usize,
    pub mass: f64,
    pub stiffness: f64,
    displacement: Vec<f64>,
    velocity: Vec<f64>,
    trial: Vec<f64>,
    /// Report a non-finite velocity at this step (to test the check).
    pub poison_step: Option<u64>,
}

impl ModelStructure {
    pub fn new(dimension: usize, count: usize, mass: f64, stiffness: f64) -> Self {
        let n = dimension * count;
        Self {
            dimension,
            count,
            mass,
            stiffness,
            displacement: vec![0.0; n],
            velocity: vec![0.0; n],
            trial: vec![0.0; n],
            poison_step: None,
        }
    }

    fn rest_position(&self, i: usize) -> f64 {
        // Particles on a line along x, spaced 1 cm.
        if i.is_multiple_of(self.dimension) {
            0.01 * (i / self.dimension) as f64
        } else {
            0.0
        }
    }
}

impl StructureHandler for ModelStructure {
    fn declare(&mut self) -> Result<Geometry, HandlerError> {
        let positions = (0..self.dimension * self.count)
            .map(|i| self.rest_position(i))
            .collect();
        Ok(Geometry {
            dimension: self.dimension,
            positions,
            volumes: vec![1e-4; self.count],
            flags: vec![0; self.count],
        })
    }

    fn iterate(
        &mut self,
        info: &StepInfo,
        forces: &[f64],
        velocities: &mut [f64],
    ) -> Result<(), HandlerError> {
        let (m, k, dt) = (self.mass, self.stiffness, info.dt);
        for j in 0..velocities.len() {
            velocities[j] = (forces[j] + m * self.velocity[j] / dt - k * self.displacement[j])
                / (m / dt + k * dt);
        }
        if self.poison_step == Some(info.step) {
            velocities[0] = f64::NAN;
        }
        self.trial.copy_from_slice(velocities);
        Ok(())
    }

    fn accept(
        &mut self,
        info: &StepInfo,
        positions: &mut [f64],
        volumes: &mut [f64],
    ) -> Result<(), HandlerError> {
        for j in 0..self.velocity.len() {
            self.velocity[j] = self.trial[j];
            self.displacement[j] += info.dt * self.velocity[j];
            positions[j] = self.rest_position(j) + self.displacement[j];
        }
        volumes.fill(1e-4);
        Ok(())
    }

    fn finish(&mut self) -> Result<(), HandlerError> {
        Ok(())
    }
}

/// The fluid half: load `load` (N) and added mass A_j spread linearly over the components
/// from `added_mass_min` to `added_mass_max` (kg).
#[derive(Debug, Clone)]
pub struct ModelFluid {
    pub load: f64,
    pub added_mass_min: f64,
    pub added_mass_max: f64,
    /// Refuse a declaration with another particle count.
    pub expect_count: Option<usize>,
    /// Every iteration takes at least this long, busy (see [`busy_wait`]).
    pub busy: std::time::Duration,
    added_mass: Vec<f64>,
    previous: Vec<f64>,
}

impl ModelFluid {
    pub fn new(load: f64, added_mass_min: f64, added_mass_max: f64) -> Self {
        Self {
            load,
            added_mass_min,
            added_mass_max,
            expect_count: None,
            busy: std::time::Duration::ZERO,
            added_mass: Vec::new(),
            previous: Vec::new(),
        }
    }
}

impl FluidHandler for ModelFluid {
    fn initialize(&mut self, geometry: &Geometry) -> Result<(), HandlerError> {
        if let Some(n) = self.expect_count
            && n != geometry.count()
        {
            return Err(format!(
                "expected {n} fictitious particles, the structure declares {}",
                geometry.count()
            )
            .into());
        }
        let len = geometry.count() * geometry.dimension;
        let span = (len.max(2) - 1) as f64;
        self.added_mass = (0..len)
            .map(|j| {
                self.added_mass_min + (self.added_mass_max - self.added_mass_min) * j as f64 / span
            })
            .collect();
        self.previous = vec![0.0; len];
        Ok(())
    }

    fn iterate(
        &mut self,
        info: &StepInfo,
        velocities: &[f64],
        forces: &mut [f64],
    ) -> Result<(), HandlerError> {
        let start = std::time::Instant::now();
        for j in 0..forces.len() {
            forces[j] =
                self.load - self.added_mass[j] * (velocities[j] - self.previous[j]) / info.dt;
        }
        busy_wait(start, self.busy);
        Ok(())
    }

    fn accept(
        &mut self,
        _: &StepInfo,
        velocities: &[f64],
        _: &[f64],
        _: &[f64],
    ) -> Result<(), HandlerError> {
        self.previous.copy_from_slice(velocities);
        Ok(())
    }

    fn finish(&mut self) -> Result<(), HandlerError> {
        Ok(())
    }
}

/// Spins until `duration` has passed since `start`: a stand-in for a solver's compute when a
/// round trip is measured, since a process that slept for a millisecond while its peer
/// computed wakes more slowly than one that slept for microseconds (`raw-roundtrip
/// --busy-microseconds`, `model-fluid --busy-microseconds`).
pub fn busy_wait(start: std::time::Instant, duration: std::time::Duration) {
    while start.elapsed() < duration {
        std::hint::spin_loop();
    }
}
