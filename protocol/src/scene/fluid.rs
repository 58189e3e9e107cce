//! The `[fluid]` section: material, discretisation, effects and the particle set.
//!
//! ```toml
//! [fluid]
//! density = 1000.0            # kg/m³
//! viscosity = 1.0e-3          # dynamic, Pa·s
//! smoothing_ratio = 1.3       # h / d
//! kernel = "wendland-c2"
//! effects = ["gravity", "viscosity", "free-surface", "walls", "fictitious-bodies"]
//!
//! [[fluid.blocks]]            # water, filled on a lattice at cell centres
//! min = [0.0, 0.0]
//! max = [1.0, 2.0]
//!
//! [[fluid.walls]]             # rigid wall particles, same lattice
//! min = [-0.04, -0.05]
//! max = [0.0, 2.2]
//! ```
//!
//! The spacing d, the dimension and gravity come from `[scene]`; the time step from
//! `[time].step` (standalone) or from the coupler.

use super::{Check, SceneError, SceneInfo};
use serde::{Deserialize, Serialize};

/// A physical effect of the fluid step. Each is a stage built only when listed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Effect {
    /// Body force ρ g (eq. 18), g from `scene.gravity`.
    Gravity,
    /// Viscous term μ ∇²u in the predictor (eq. 18) and in the force on bodies (eq. 36).
    Viscosity,
    /// Free-surface detection with p = 0 rows in the pressure Poisson equation.
    FreeSurface,
    /// Rigid wall particles (`[[fluid.walls]]`) with a Neumann pressure condition.
    Walls,
    /// Fictitious-domain bodies: the structure's particles (coupled) or
    /// `[[fluid.rigid_bodies]]` (standalone), with direct forcing (eqs. 23–24, 36).
    FictitiousBodies,
    /// Particle shifting (Lind et al. 2012) against clustering in violent flows.
    Shifting,
}

/// The SPH smoothing kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KernelKind {
    /// Wendland C2, support 2h (default).
    #[default]
    WendlandC2,
    /// Cubic B-spline, support 2h.
    CubicSpline,
}

/// How the pressure Poisson equation is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PressureSolverKind {
    /// Sparse LU (faer), factorised once per step and reused by every coupling iteration.
    /// Exact, but its factorisation costs ≈ 0.46 s per step at 20 000 particles (2D).
    Lu,
    /// BiCGSTAB with an ILU(0) + coarse-grid preconditioner built once per step,
    /// warm-started from the previous pressure (≈ 20 Krylov iterations per solve).
    Bicgstab,
    /// GMRES preconditioned by the sparse LU of an earlier step's matrix (default). The PPE
    /// matrix drifts slowly with the particles, so one factorisation serves many steps: a
    /// solve costs 1–3 LU solves, and the LU is rebuilt from the current matrix when a step
    /// needed more than `pressure_refactor_iterations` Krylov iterations in a solve.
    #[default]
    LaggedLu,
}

/// An axis-aligned box `[min, max]` (m), filled with particles at the lattice cell centres
/// `min + (k + ½) d`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Block {
    /// Lower corner (m), one component per dimension.
    pub min: Vec<f64>,
    /// Upper corner (m), one component per dimension.
    pub max: Vec<f64>,
}

/// A rigid body made of fictitious particles at rest, for fluid-only runs (the structure
/// provides the bodies in coupled runs).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidBody {
    /// Lower corner (m).
    pub min: Vec<f64>,
    /// Upper corner (m).
    pub max: Vec<f64>,
    /// Faces that no fluid touches, as `"-y"`, `"+x"`, …: the particle layer on such a face
    /// is treated as free surface (p = 0 at the face). Default none.
    #[serde(default)]
    pub free_sides: Vec<String>,
}

/// The `[fluid]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fluid {
    /// Rest density ρ_f (kg/m³). Default 1000.
    #[serde(default = "default_density")]
    pub density: f64,
    /// Dynamic viscosity μ (Pa·s). Default 1e-3 (water).
    #[serde(default = "default_viscosity")]
    pub viscosity: f64,
    /// Smoothing length over particle spacing, h / d, in [1, 2]. Default 1.3.
    #[serde(default = "default_smoothing_ratio")]
    pub smoothing_ratio: f64,
    /// Smoothing kernel. Default `"wendland-c2"`.
    #[serde(default)]
    pub kernel: KernelKind,
    /// The effects of the fluid step; only these stages are built. Default: gravity,
    /// viscosity, free-surface, walls, fictitious-bodies.
    #[serde(default = "default_effects")]
    pub effects: Vec<Effect>,
    /// Water boxes.
    #[serde(default)]
    pub blocks: Vec<Block>,
    /// Rigid wall boxes (need the `walls` effect).
    #[serde(default)]
    pub walls: Vec<Block>,
    /// Rigid bodies of fictitious particles at rest, used in standalone runs (need the
    /// `fictitious-bodies` effect).
    #[serde(default)]
    pub rigid_bodies: Vec<RigidBody>,
    /// Pressure Poisson solver. Default `"lagged-lu"`.
    #[serde(default)]
    pub pressure_solver: PressureSolverKind,
    /// Relative residual ‖b − A p‖ / ‖b‖ at which the Krylov solver stops. Default 1e-9.
    #[serde(default = "default_pressure_tolerance")]
    pub pressure_tolerance: f64,
    /// Coupling iterations after the first of a step: the Krylov solve also stops once
    /// ‖b − A p‖ ≤ this × ‖b − b′‖, with b′ the previous iteration's right-hand side (the
    /// increment of the solution is then solved to this relative accuracy, and the
    /// accepted iterate's residual shrinks with the coupling residual). In [0, 0.1]; 0
    /// keeps `pressure_tolerance` for every solve. Default 1e-3.
    #[serde(default = "default_pressure_increment_tolerance")]
    pub pressure_increment_tolerance: f64,
    /// Krylov iteration limit per solve. Default 2000.
    #[serde(default = "default_pressure_max_iterations")]
    pub pressure_max_iterations: u64,
    /// `lagged-lu` only: the LU is refactorised at the next step once a solve needed more
    /// than this many GMRES iterations, in [1, 100]. Default 4.
    #[serde(default = "default_pressure_refactor_iterations")]
    pub pressure_refactor_iterations: u64,
    /// `lagged-lu` only: the LU is refactorised at the latest after this many steps, in
    /// [1, 100 000]. Default 200.
    #[serde(default = "default_pressure_refactor_steps")]
    pub pressure_refactor_steps: u64,
    /// Recent PPE solutions (of earlier steps and coupling iterations) whose span gives the
    /// first guess of a solve, in [0, 64]; 0 keeps only the current step's. Default 8.
    #[serde(default = "default_pressure_recycled_solutions")]
    pub pressure_recycled_solutions: u64,
    /// `lagged-lu` only: factorise in single precision (f32 factors; the Krylov solver and
    /// its tolerance stay in f64). Halves the cost of a preconditioner application; the
    /// lag, not the precision, limits its quality. Default true.
    #[serde(default = "default_true")]
    pub pressure_lu_single_precision: bool,
    /// A fluid particle is on the free surface when its uncorrected ∇·r falls below this
    /// fraction of the dimension (Lind et al. 2012 use 0.75). Default 0.75.
    #[serde(default = "default_free_surface_threshold")]
    pub free_surface_threshold: f64,
    /// Particle shifting coefficient (dimensionless, Lind et al. 2012). Default 0.2.
    #[serde(default = "default_shifting_coefficient")]
    pub shifting_coefficient: f64,
    /// Reciprocal condition number of the SPH(2) moment matrix below which a particle falls
    /// back to the first-order corrected operators. Default 1e-6.
    #[serde(default = "default_conditioning_floor")]
    pub conditioning_floor: f64,
}

fn default_density() -> f64 {
    1000.0
}
fn default_viscosity() -> f64 {
    1.0e-3
}
fn default_smoothing_ratio() -> f64 {
    1.3
}
fn default_effects() -> Vec<Effect> {
    vec![
        Effect::Gravity,
        Effect::Viscosity,
        Effect::FreeSurface,
        Effect::Walls,
        Effect::FictitiousBodies,
    ]
}
fn default_pressure_tolerance() -> f64 {
    1.0e-9
}
fn default_pressure_increment_tolerance() -> f64 {
    1.0e-3
}
fn default_pressure_max_iterations() -> u64 {
    2000
}
fn default_pressure_refactor_iterations() -> u64 {
    4
}
fn default_pressure_refactor_steps() -> u64 {
    200
}
fn default_pressure_recycled_solutions() -> u64 {
    8
}
fn default_true() -> bool {
    true
}
fn default_free_surface_threshold() -> f64 {
    0.75
}
fn default_shifting_coefficient() -> f64 {
    0.2
}
fn default_conditioning_floor() -> f64 {
    1.0e-6
}

impl Default for Fluid {
    fn default() -> Self {
        Self {
            density: default_density(),
            viscosity: default_viscosity(),
            smoothing_ratio: default_smoothing_ratio(),
            kernel: KernelKind::default(),
            effects: default_effects(),
            blocks: Vec::new(),
            walls: Vec::new(),
            rigid_bodies: Vec::new(),
            pressure_solver: PressureSolverKind::default(),
            pressure_tolerance: default_pressure_tolerance(),
            pressure_increment_tolerance: default_pressure_increment_tolerance(),
            pressure_max_iterations: default_pressure_max_iterations(),
            pressure_refactor_iterations: default_pressure_refactor_iterations(),
            pressure_refactor_steps: default_pressure_refactor_steps(),
            pressure_recycled_solutions: default_pressure_recycled_solutions(),
            pressure_lu_single_precision: true,
            free_surface_threshold: default_free_surface_threshold(),
            shifting_coefficient: default_shifting_coefficient(),
            conditioning_floor: default_conditioning_floor(),
        }
    }
}

/// Parses a face name `"-x"`, `"+y"`, … into (axis, sign +1/−1).
pub fn parse_side(side: &str, dimension: usize) -> Option<(usize, f64)> {
    let mut chars = side.chars();
    let sign = match chars.next()? {
        '+' => 1.0,
        '-' => -1.0,
        _ => return None,
    };
    let axis = match chars.next()? {
        'x' => 0,
        'y' => 1,
        'z' => 2,
        _ => return None,
    };
    if chars.next().is_some() || axis >= dimension {
        return None;
    }
    Some((axis, sign))
}

impl Fluid {
    /// Whether the scene lists `effect`.
    pub fn has(&self, effect: Effect) -> bool {
        self.effects.contains(&effect)
    }

    pub(crate) fn validate(&self, check: &Check, scene: &SceneInfo) -> Result<(), SceneError> {
        check.positive("fluid.density", self.density)?;
        check.non_negative("fluid.viscosity", self.viscosity)?;
        check.within("fluid.smoothing_ratio", self.smoothing_ratio, 1.0, 2.0)?;
        check.positive("fluid.pressure_tolerance", self.pressure_tolerance)?;
        check.within(
            "fluid.pressure_tolerance",
            self.pressure_tolerance,
            0.0,
            1.0e-2,
        )?;
        check.within(
            "fluid.pressure_increment_tolerance",
            self.pressure_increment_tolerance,
            0.0,
            0.1,
        )?;
        check.within_int(
            "fluid.pressure_max_iterations",
            self.pressure_max_iterations,
            1,
            1_000_000,
        )?;
        check.within_int(
            "fluid.pressure_refactor_iterations",
            self.pressure_refactor_iterations,
            1,
            100,
        )?;
        check.within_int(
            "fluid.pressure_refactor_steps",
            self.pressure_refactor_steps,
            1,
            100_000,
        )?;
        check.within_int(
            "fluid.pressure_recycled_solutions",
            self.pressure_recycled_solutions,
            0,
            64,
        )?;
        check.within(
            "fluid.free_surface_threshold",
            self.free_surface_threshold,
            0.0,
            1.0,
        )?;
        check.within(
            "fluid.shifting_coefficient",
            self.shifting_coefficient,
            0.0,
            1.0,
        )?;
        check.within(
            "fluid.conditioning_floor",
            self.conditioning_floor,
            0.0,
            1.0e-2,
        )?;
        for (i, effect) in self.effects.iter().enumerate() {
            if self.effects[..i].contains(effect) {
                return Err(check.error(format!("fluid.effects.{i}"), "effect listed twice"));
            }
        }
        if self.blocks.is_empty() {
            return Err(check.error("fluid.blocks", "at least one water block is needed"));
        }
        let boxes = |name: &str, list: &[Block]| -> Result<(), SceneError> {
            for (i, b) in list.iter().enumerate() {
                check_box(check, &format!("fluid.{name}.{i}"), &b.min, &b.max, scene)?;
            }
            Ok(())
        };
        boxes("blocks", &self.blocks)?;
        boxes("walls", &self.walls)?;
        if !self.walls.is_empty() && !self.has(Effect::Walls) {
            return Err(check.error(
                "fluid.walls",
                "wall boxes need the \"walls\" effect in fluid.effects",
            ));
        }
        for (i, body) in self.rigid_bodies.iter().enumerate() {
            let key = format!("fluid.rigid_bodies.{i}");
            check_box(check, &key, &body.min, &body.max, scene)?;
            for (k, side) in body.free_sides.iter().enumerate() {
                if parse_side(side, scene.dimension).is_none() {
                    return Err(check.error(
                        format!("{key}.free_sides.{k}"),
                        format!("must be one of \"-x\", \"+x\", \"-y\", \"+y\" (and \"±z\" in 3D), got {side:?}"),
                    ));
                }
            }
        }
        if !self.rigid_bodies.is_empty() && !self.has(Effect::FictitiousBodies) {
            return Err(check.error(
                "fluid.rigid_bodies",
                "rigid bodies need the \"fictitious-bodies\" effect in fluid.effects",
            ));
        }
        Ok(())
    }
}

fn check_box(
    check: &Check,
    key: &str,
    min: &[f64],
    max: &[f64],
    scene: &SceneInfo,
) -> Result<(), SceneError> {
    check.vector(&format!("{key}.min"), min, scene.dimension)?;
    check.vector(&format!("{key}.max"), max, scene.dimension)?;
    for a in 0..scene.dimension {
        if max[a] - min[a] < scene.spacing * 0.999 {
            return Err(check.error(
                format!("{key}.max"),
                format!(
                    "must exceed min by at least one spacing d = {} in every component",
                    scene.spacing
                ),
            ));
        }
    }
    Ok(())
}
