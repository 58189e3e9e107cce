//! What a solver implements to take part in a coupled run.
//!
//! The protocol drives the message loop ([`crate::drive_fluid`], [`crate::drive_structure`]);
//! a solver only implements one of these traits. Every method returns an error instead of
//! panicking; the driver reports it to the coupler, which stops the run.
//!
//! Buffers are flat `f64` slices, particle-major: `[x0, y0, x1, y1, …]` in 2D and
//! `[x0, y0, z0, x1, …]` in 3D. Particle `i` is the `i`-th particle of the structure's
//! declaration, in every message of the run.

/// Error type of handler methods: any error, with its message shown to the user.
pub type HandlerError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Per-particle flag: the particle lies on a side of a body that no fluid touches (e.g. the
/// underside of the tank-bottom plate). The fluid puts p = 0 on that face, half a spacing
/// outside the particle (PROTOCOL.md §3), not at the particle itself.
pub const FLAG_FREE_SIDE: u32 = 1;

/// Fictitious particles as declared by the structure at the handshake (and updated on
/// every accepted step).
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    /// 2 or 3.
    pub dimension: usize,
    /// Positions (m), `count × dimension`, particle-major.
    pub positions: Vec<f64>,
    /// Volumes (m³; m² per unit depth in 2D), `count`.
    pub volumes: Vec<f64>,
    /// Bit flags per particle (see [`FLAG_FREE_SIDE`]), `count`.
    pub flags: Vec<u32>,
}

impl Geometry {
    /// Number of fictitious particles.
    pub fn count(&self) -> usize {
        self.volumes.len()
    }
}

/// Where in the run a coupling iteration or an accept happens.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    /// Time step index n + 1 of the step being computed (the first step is 1).
    pub step: u64,
    /// Coupling iteration within the step, from 0. Iteration > 0 means: restart from the
    /// state at the start of the step (every iteration is a pure function of its input).
    pub iteration: u32,
    /// Time at the end of the step, t^{n+1} (s).
    pub time: f64,
    /// Step size Δt (s).
    pub dt: f64,
}

/// The structure side: forces in, velocities out.
pub trait StructureHandler {
    /// The fictitious particles at t = 0 (sent to the fluid and the coupler at the handshake).
    fn declare(&mut self) -> Result<Geometry, HandlerError>;

    /// One coupling iteration from the state at the start of the step: read the fluid force
    /// on every fictitious particle (N; N per unit depth in 2D), write the velocity of every
    /// fictitious particle at t^{n+1} (m/s). Both slices have `count × dimension` entries.
    fn iterate(
        &mut self,
        info: &StepInfo,
        forces: &[f64],
        velocities: &mut [f64],
    ) -> Result<(), HandlerError>;

    /// Accept the last iteration as the state at `info.time`; write the particle positions
    /// (`count × dimension`) and volumes (`count`) at t^{n+1}.
    fn accept(
        &mut self,
        info: &StepInfo,
        positions: &mut [f64],
        volumes: &mut [f64],
    ) -> Result<(), HandlerError>;

    /// The run ends normally: flush outputs.
    fn finish(&mut self) -> Result<(), HandlerError>;
}

/// The fluid side: fictitious-particle velocities in, forces out.
pub trait FluidHandler {
    /// Build the particle set with the structure's fictitious particles. Return an error to
    /// refuse the handshake (e.g. the declared dimension does not match the scene).
    fn initialize(&mut self, geometry: &Geometry) -> Result<(), HandlerError>;

    /// One coupling iteration from (xⁿ, uⁿ): impose `velocities` (m/s, `count × dimension`)
    /// on the fictitious particles, solve the fluid step, write the force on every fictitious
    /// particle (N; N per unit depth in 2D, paper eq. 36).
    fn iterate(
        &mut self,
        info: &StepInfo,
        velocities: &[f64],
        forces: &mut [f64],
    ) -> Result<(), HandlerError>;

    /// Accept the last iteration as the state at `info.time`. `velocities` are the fictitious
    /// velocities that the last iteration imposed (the fluid state is the result of them);
    /// `positions` and `volumes` are the structure's fictitious particles at t^{n+1}.
    fn accept(
        &mut self,
        info: &StepInfo,
        velocities: &[f64],
        positions: &[f64],
        volumes: &[f64],
    ) -> Result<(), HandlerError>;

    /// The run ends normally: flush outputs.
    fn finish(&mut self) -> Result<(), HandlerError>;
}
