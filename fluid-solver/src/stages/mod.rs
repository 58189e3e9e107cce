//! The physical effects of the fluid step, each a stage built only when the scene lists it
//! (`fluid.effects`). An absent stage (`None`) contributes nothing: no term, no row, no pass.
//!
//! * [`Gravity`]: ρ g in the predictor (eq. 18) and in the solid boundary conditions.
//! * [`Viscosity`]: μ ∇²u in the predictor (eq. 18) and in the body force (eq. 36).
//! * [`FreeSurface`]: which fluid particles carry p = 0 (`free_surface.rs`).
//! * [`Walls`]: wall particles as a pressure field extrapolated from the fluid, and the
//!   impermeability of walls for free-surface particles (`walls.rs`).
//! * [`FictitiousBodies`]: the structure's particles (`bodies.rs`).
//! * [`Shifting`]: particle shifting against clustering (`shifting.rs`).
//! * [`Collisions`]: approaching close pairs of fluid particles collide, and fluid particles
//!   rebound off wall and body particles (`collisions.rs`).

mod bodies;
mod collisions;
mod free_surface;
mod shifting;
mod walls;

pub use bodies::{BodyFrame, BodyRow, FictitiousBodies};
pub use collisions::Collisions;
pub use free_surface::{FreeSurface, position_divergence};
pub use shifting::{Shifting, concentration_gradient, plain_gradient};
pub use walls::{WallFrame, Walls};

use serde::{Deserialize, Serialize};

/// Body force ρ g in the predictor (eq. 18) and in the boundary conditions of walls and bodies.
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
    /// `collisions`.
    #[serde(default)]
    pub collisions: Option<Collisions>,
}

impl Stages {
    /// Names of the stages that run, in the order of the step (for logs and reports).
    pub fn names(&self) -> Vec<&'static str> {
        let mut names = Vec::new();
        if self.gravity.is_some() {
            names.push("gravity");
        }
        if self.viscosity.is_some() {
            names.push("viscosity");
        }
        if self.free_surface.is_some() {
            names.push("free-surface");
        }
        if self.walls.is_some() {
            names.push("walls");
        }
        if self.bodies.is_some() {
            names.push("fictitious-bodies");
        }
        if self.collisions.is_some() {
            names.push("collisions");
        }
        if self.shifting.is_some() {
            names.push("shifting");
        }
        names
    }
}
