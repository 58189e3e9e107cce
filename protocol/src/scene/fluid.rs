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
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A physical effect of the fluid step. Each is a stage built only when listed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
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
    /// Approaching fluid particles closer than `fluid.collision_distance` × d collide
    /// (momentum-conserving, restitution `fluid.collision_restitution`): the thin tip of
    /// a surge on a floor. A fluid particle that close to a wall or body particle rebounds
    /// off it as off a partner of infinite mass (a sheet running along a floor or a gate).
    Collisions,
}

/// The SPH smoothing kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum KernelKind {
    /// Wendland C2, support 2h (default).
    #[default]
    WendlandC2,
    /// Cubic B-spline, support 2h.
    CubicSpline,
}

/// How free-surface particles meet a wall (`fluid.wall_contact`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum WallContact {
    /// A free-surface particle within one spacing of a wall loses the velocity component
    /// into the wall and may leave it (splashes, jets running off a wall). Default.
    #[default]
    Inelastic,
    /// A free-surface particle within one spacing of a wall loses its whole normal velocity:
    /// the contact line runs along the wall and the liquid does not peel off it (sloshing
    /// and other flows where the liquid stays on the walls).
    Attached,
}

/// Which partners a fluid particle collides with (`fluid.collision_partners`, effect
/// `collisions`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum CollisionPartners {
    /// Other fluid particles (momentum-conserving pairs) and wall and body particles
    /// (rebounds). Default.
    #[default]
    All,
    /// Wall and body particles only: a fluid particle closer than the collision distance
    /// to one rebounds off it, and fluid pairs are left to the pressure. It keeps fluid
    /// particles out of the walls without handing a trailing particle's momentum to the
    /// one ahead, which makes a surge front lead (docs/free-surface-stability.md §2,
    /// "Rebounds off the walls only").
    Solids,
}

/// How the lagged LU of the pressure Poisson equation pivots.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum LuPivoting {
    /// No row interchanges: supernodal LU on the structure of A + Aᵀ (ordered by AMD), a
    /// pivot below √ε · max|a_ij| replaced by that size (static pivoting). Default.
    #[default]
    Static,
    /// faer's supernodal LU with partial pivoting (its structure bounded by AᵀA's).
    Partial,
}

/// The fill-reducing ordering of the static-pivoting LU (`fluid.pressure_lu_pivoting =
/// "static"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum LuOrdering {
    /// Approximate minimum degree on A + Aᵀ (faer), computed at every factorisation. Default.
    #[default]
    Amd,
    /// Nested dissection for the first factorisation and for one that follows an LU which
    /// served at least five steps (computing the ordering costs about one to three numeric
    /// factorisations; it is kept for the next ones), minimum degree after an LU that
    /// served fewer (flows whose free surface changes the matrix every step). The choice
    /// for 3D scenes and fine 2D ones (docs/pressure-solvers.md).
    Auto,
    /// Nested dissection of the graph of A + Aᵀ (METIS) at every factorisation, kept from
    /// one to the next while the factors it gives stay within 10 % of their size when it
    /// was computed.
    NestedDissection,
}

/// How the pressure Poisson equation is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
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
    /// GMRES preconditioned by one V-cycle of smoothed-aggregation algebraic multigrid
    /// (wall and free-surface rows eliminated first, the fictitious particles' rows solved
    /// exactly), built from an earlier step's matrix and rebuilt as the lagged LU is (its
    /// iteration allowance counted beyond a fresh hierarchy's own). Its set-up costs a
    /// fifth to a seventh of the LU's at 89 000–357 000 unknowns, but a solve takes 9–15
    /// V-cycles where the lagged LU takes 2–3 solves: it wins where the preconditioner must
    /// be rebuilt often (free surfaces that move: the dam break at 80 across in 0.69 of
    /// the lagged LU's fluid time) and loses where one LU serves many steps (the benchmark).
    Multigrid,
}

/// An axis-aligned box `[min, max]` (m), filled with particles at the lattice cell centres
/// `min + (k + ½) d`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Block {
    /// Lower corner (m), one component per dimension.
    pub min: Vec<f64>,
    /// Upper corner (m), one component per dimension.
    pub max: Vec<f64>,
    /// Water blocks only: a cosine-shaped top face (a standing wave at rest).
    #[serde(default)]
    pub wave: Option<Wave>,
}

/// The top face of a water block displaced to max + amplitude · cos(2π (x − min_x) / length)
/// along the first axis; the lattice is stretched vertically to fill it, the particle
/// volumes with it (the mass per column follows the local depth).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Wave {
    /// Amplitude (m), below the block's height.
    pub amplitude: f64,
    /// Wavelength along the first axis (m); twice the tank length for the first sloshing mode.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub length: f64,
}

/// A rigid body made of fictitious particles at rest, for fluid-only runs (the structure
/// provides the bodies in coupled runs).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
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

/// What a fluid probe measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum FluidProbeKind {
    /// The leading edge of the liquid along `direction`: the largest coordinate of a fluid
    /// particle with at least 4 fluid neighbours within the kernel support (isolated
    /// droplets and spray do not count), plus d/2 (m).
    Front,
    /// The free-surface elevation above `at`: the highest fluid particle within one spacing
    /// of the vertical line through `at` (the last axis is vertical), plus d/2 (m).
    Surface,
    /// The liquid's centre of mass along the axis of `direction` (m): the whole-tank
    /// measure of a sloshing mode, free of the spacing-sized steps of a surface probe.
    Center,
}

/// A fluid probe: one column of `fluid-probes.csv`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FluidProbe {
    /// Column name (letters, digits, `_`).
    pub name: String,
    /// What is measured.
    pub kind: FluidProbeKind,
    /// `front`, `center`: the direction (its axis for `center`), `"+x"`, `"-x"`, `"+y"`, …
    /// Default `"+x"`.
    #[serde(default = "default_direction")]
    pub direction: String,
    /// `surface`: a point on the vertical line (m), one component per dimension (the
    /// vertical component is ignored).
    #[serde(default)]
    pub at: Vec<f64>,
}

fn default_direction() -> String {
    "+x".to_string()
}

/// Viscous limit coefficient of Δt ≤ C h² / ν (Morris, Fox & Zhu 1997).
pub const VISCOUS_LIMIT: f64 = 0.125;
/// Body-force limit coefficient of Δt ≤ C √(h / |g|) (Monaghan 1992).
pub const BODY_FORCE_LIMIT: f64 = 0.25;

/// The `[fluid]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Fluid {
    /// Rest density ρ_f (kg/m³). Default 1000.
    #[serde(default = "default_density")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub density: f64,
    /// Dynamic viscosity μ (Pa·s). Default 1e-3 (water).
    #[serde(default = "default_viscosity")]
    #[schemars(range(min = 0.0))]
    pub viscosity: f64,
    /// Smoothing length over particle spacing, h / d, in [1, 2]. Default 1.3.
    #[serde(default = "default_smoothing_ratio")]
    #[schemars(range(min = 1.0, max = 2.0))]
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
    /// Probes written as extra columns of `fluid-probes.csv`.
    #[serde(default)]
    pub probes: Vec<FluidProbe>,
    /// Pressure Poisson solver. Default `"lagged-lu"`.
    #[serde(default)]
    pub pressure_solver: PressureSolverKind,
    /// Relative residual ‖b − A p‖ / ‖b‖ at which the Krylov solver stops. Default 1e-9.
    #[serde(default = "default_pressure_tolerance")]
    #[schemars(extend("exclusiveMinimum" = 0, "maximum" = 0.01))]
    pub pressure_tolerance: f64,
    /// Coupling iterations after the first of a step: the Krylov solve also stops once
    /// ‖b − A p‖ ≤ this × ‖b − b′‖, with b′ the previous iteration's right-hand side (the
    /// increment of the solution is then solved to this relative accuracy, and the
    /// accepted iterate's residual shrinks with the coupling residual). In [0, 0.1]; 0
    /// keeps `pressure_tolerance` for every solve. Default 1e-3.
    #[serde(default = "default_pressure_increment_tolerance")]
    #[schemars(range(min = 0.0, max = 0.1))]
    pub pressure_increment_tolerance: f64,
    /// Krylov iteration limit per solve. Default 2000.
    #[serde(default = "default_pressure_max_iterations")]
    #[schemars(range(min = 1, max = 1000000))]
    pub pressure_max_iterations: u64,
    /// `lagged-lu` and `multigrid`: the LU or the hierarchy is rebuilt at the next step once
    /// a solve needed more than this many GMRES iterations (for `multigrid`: more than this
    /// many beyond the first solve with the fresh hierarchy), in [1, 100]. Default 4.
    #[serde(default = "default_pressure_refactor_iterations")]
    #[schemars(range(min = 1, max = 100))]
    pub pressure_refactor_iterations: u64,
    /// `lagged-lu` and `multigrid`: the LU or the hierarchy is rebuilt at the latest after
    /// this many steps, in
    /// [1, 100 000]. Default 200.
    #[serde(default = "default_pressure_refactor_steps")]
    #[schemars(range(min = 1, max = 100000))]
    pub pressure_refactor_steps: u64,
    /// Recent PPE solutions (of earlier steps and coupling iterations) whose span gives the
    /// first guess of a solve, in [0, 64]; 0 keeps only the current step's. Default 8.
    #[serde(default = "default_pressure_recycled_solutions")]
    #[schemars(range(min = 0, max = 64))]
    pub pressure_recycled_solutions: u64,
    /// `lagged-lu` only: factorise in single precision (f32 factors; the Krylov solver and
    /// its tolerance stay in f64). Halves the cost of a preconditioner application; the
    /// lag, not the precision, limits its quality. Default true.
    #[serde(default = "default_true")]
    pub pressure_lu_single_precision: bool,
    /// `lagged-lu` only: how the LU pivots. With `"static"` the factors take about half
    /// the memory and a solve 0.62–0.73 of the time of `"partial"` at 22 300–89 200
    /// unknowns, and precondition as well (docs/pressure-solvers.md).
    #[serde(default)]
    pub pressure_lu_pivoting: LuPivoting,
    /// `lagged-lu` with `"static"` pivoting only: the LU's fill-reducing ordering, `"amd"`
    /// (default), `"auto"` or `"nested-dissection"`. Nested dissection gives the
    /// benchmark's factors 15 % fewer entries than minimum degree and, in 3D, a
    /// factorisation in 0.56 of the time; it is not the default because it changes the
    /// round-off of every run, and two CI runs whose results sit at their bounds (the
    /// d = 4 mm elastic obstacle, the 40-across dam break) then cross them
    /// (docs/pressure-solvers.md).
    #[serde(default)]
    pub pressure_lu_ordering: LuOrdering,
    /// A fluid particle is on the free surface when its uncorrected ∇·r falls below this
    /// fraction of the dimension (Lind et al. 2012 use 0.75). Default 0.75.
    #[serde(default = "default_free_surface_threshold")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub free_surface_threshold: f64,
    /// A fluid particle is also on the free surface when a cone of this half-angle (degrees)
    /// around it holds no particle within the kernel support: the air gaps that wall
    /// particles hide from ∇·r where the surface meets a wall. In [0, 90]; 0 turns the test
    /// off. Default 45.
    #[serde(default = "default_free_surface_cone_angle")]
    #[schemars(range(min = 0.0, max = 90.0))]
    pub free_surface_cone_angle: f64,
    /// `free-surface`: the normal viscous stress of the free surface, p = 2 ρ ν_s ∂u_n/∂n on
    /// the free-surface particles instead of p = 0, at a grid-scale viscosity ν_s = β √(|g| d) d
    /// for this β. Without it the discrete free surface acts on its standing waves like a
    /// negative viscosity (about 2.5e-4 m²/s × k² at d = 25 mm): every wave of a liquid at
    /// rest grows from round-off, the short ones fastest (0.2–0.4 /s); β = 0.05 damps them all
    /// (docs/free-surface-stability.md §1, "The step's spectrum"). It damps a long wave too,
    /// at about ν_s k² (the first mode of a 1 m tank at d = 25 mm at 0.004 /s). In [0, 1];
    /// 0 (the default) keeps p = 0; needs `gravity` for its velocity scale √(|g| d).
    #[serde(default)]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub free_surface_damping: f64,
    /// How free-surface particles meet walls: `inelastic` (default) or `attached`.
    #[serde(default)]
    pub wall_contact: WallContact,
    /// `walls`: a wall particle none of whose fluid neighbours comes closer to the wall's
    /// face layer than this many spacings, measured along the wall normal, takes p = 0 —
    /// the air's pressure — instead of echoing the fluid it has separated from. 0 (the rule
    /// off) or in [1, 3]; 1.5 is the value measured (a fluid particle touching the wall sits
    /// one spacing from the face layer). Default 0: the rule removes the collapsing column's
    /// corner event, but with it the elastic obstacle at d = 4 mm meets a pressure spike at
    /// the obstacle's face (docs/free-surface-stability.md §2).
    #[serde(default = "default_wall_separation")]
    #[schemars(range(min = 0.0, max = 3.0))]
    pub wall_separation: f64,
    /// Particle shifting coefficient A of δr = −A h |u| Δt ∇C (Lind et al. 2012 with the
    /// velocity scaling of Skillen et al. 2013), in [0, 10]. Default 2.
    #[serde(default = "default_shifting_coefficient")]
    #[schemars(range(min = 0.0, max = 10.0))]
    pub shifting_coefficient: f64,
    /// Relaxation coefficient α of the density-invariance term (Asai et al. 2012), α ρ (1 −
    /// σ/σ⁰)/Δt² on interior rows, σ the kernel-summation number density and σ⁰ its
    /// lattice value. After the position update the step's PPE matrix is solved again with
    /// this term alone as its source and the particles are moved by −Δt²/ρ ∇p_α, their
    /// velocities untouched. It returns the volume that the divergence-free projection
    /// loses to drift (a dam break lost 5 % in 0.25 s without it). A density error below
    /// 1e-6 rms (round-off in a liquid at rest) is left alone and costs no solve. In
    /// [0, 1]; 0 turns it off. Default 0.01.
    #[serde(default = "default_density_relaxation")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub density_relaxation: f64,
    /// The same relaxation coefficient on the interior rows that have wall particles among
    /// their neighbours. Next to a wall the projected velocity drives the layer into it
    /// faster than the lattice can make way (a dam break's floor rows: +1.1–1.7e-4 of
    /// kernel-sum density per step, against 0.7–2.2e-5 in the bulk), so at one α those rows
    /// settle 1.9 % denser than the lattice; this α restores them as fast as they crowd
    /// (docs/free-surface-stability.md §2, "The floor layer"). In [0, 1]; 0 turns the
    /// correction off on those rows. Default 5 × `density_relaxation`, at most 1 (0.05; off
    /// where `density_relaxation` is 0 and this key is not given).
    #[serde(default)]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub wall_density_relaxation: Option<f64>,
    /// Limit pressure peaks in the projection: on first-order rows that are not on the free
    /// surface (truncated neighbourhoods: the free-surface band, thin sheets) the pressure
    /// a particle's gradient is taken relative to is capped at the largest pressure of its
    /// neighbours. Without the cap a particle whose pressure stands above all its
    /// neighbours' is driven into them by the gradient's self-term, and the peak grows step
    /// by step (the tip of a dam break's surge; docs/free-surface-stability.md §2). It
    /// changes nothing where a particle's pressure lies within its neighbours' range.
    /// Default true.
    #[serde(default = "default_true")]
    pub pressure_peak_limit: bool,
    /// With `pressure_peak_limit`, also cap peaks of two particles: a neighbour on such a
    /// row counts with its own cap taken without the particle, so that two neighbouring
    /// rows standing above everything around them are capped at what surrounds them
    /// instead of at each other's pressure (found in the jet on the elastic obstacle's
    /// face; docs/free-surface-stability.md §2, "Peaks of two particles"). Off by default:
    /// the full-resolution obstacle scene stops at t = 0.319 s with it. Default false.
    #[serde(default)]
    pub pressure_peak_pairs: bool,
    /// `collisions`: pairs of fluid particles closer than this fraction of the spacing that
    /// approach each other collide, in [0.05, 0.99]. Default 0.7.
    #[serde(default = "default_collision_distance")]
    #[schemars(range(min = 0.05, max = 0.99))]
    pub collision_distance: f64,
    /// `collisions`: coefficient of restitution of a collision, in [0, 1] (0: the pair
    /// moves on with its common normal velocity; 1: elastic). Default 0.2.
    #[serde(default = "default_collision_restitution")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub collision_restitution: f64,
    /// `collisions`: which particles a fluid particle collides with: `all` (fluid, wall and
    /// body particles; default) or `solids` (wall and body particles only).
    #[serde(default)]
    pub collision_partners: CollisionPartners,
    /// Fluid-only runs without bodies stop with an error when the total energy (kinetic +
    /// potential, measured from the lowest fluid particle at the start) rises above its
    /// initial value by more than this fraction of it: nothing supplies energy to such a
    /// flow, so the rise is a numerical event (an adaptive Δt would otherwise follow a
    /// blown-up flow at ever shorter steps). The initial value is that of the state the run
    /// starts or resumes from. In [0, 100]; 0 turns the check off; coupled runs and scenes
    /// with bodies are not checked. Default 0.1.
    #[serde(default = "default_energy_rise_limit")]
    #[schemars(range(min = 0.0, max = 100.0))]
    pub energy_rise_limit: f64,
    /// Reciprocal condition number of the SPH(2) moment matrix below which a particle falls
    /// back to the first-order corrected operators. Default 1e-6.
    #[serde(default = "default_conditioning_floor")]
    #[schemars(range(min = 0.0, max = 0.01))]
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
fn default_free_surface_cone_angle() -> f64 {
    45.0
}
fn default_shifting_coefficient() -> f64 {
    2.0
}
fn default_density_relaxation() -> f64 {
    0.01
}
/// `wall_density_relaxation` where the scene does not give it, as a multiple of
/// `density_relaxation`: the wall rows crowd about ten times as fast as the bulk in a dam
/// break; 5 × α brings its volume error at 40 across from 1.19–1.29 % to 0.55–0.71 % with
/// no energy event in four runs, where 10 × had one in two.
pub const WALL_DENSITY_RELAXATION_FACTOR: f64 = 5.0;
fn default_wall_separation() -> f64 {
    0.0
}
fn default_energy_rise_limit() -> f64 {
    0.1
}

fn default_collision_distance() -> f64 {
    0.7
}
fn default_collision_restitution() -> f64 {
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
            probes: Vec::new(),
            pressure_solver: PressureSolverKind::default(),
            pressure_tolerance: default_pressure_tolerance(),
            pressure_increment_tolerance: default_pressure_increment_tolerance(),
            pressure_max_iterations: default_pressure_max_iterations(),
            pressure_refactor_iterations: default_pressure_refactor_iterations(),
            pressure_refactor_steps: default_pressure_refactor_steps(),
            pressure_recycled_solutions: default_pressure_recycled_solutions(),
            pressure_lu_single_precision: true,
            pressure_lu_pivoting: LuPivoting::default(),
            pressure_lu_ordering: LuOrdering::default(),
            free_surface_threshold: default_free_surface_threshold(),
            free_surface_cone_angle: default_free_surface_cone_angle(),
            free_surface_damping: 0.0,
            wall_contact: WallContact::default(),
            wall_separation: default_wall_separation(),
            shifting_coefficient: default_shifting_coefficient(),
            density_relaxation: default_density_relaxation(),
            wall_density_relaxation: None,
            pressure_peak_limit: true,
            pressure_peak_pairs: false,
            collision_distance: default_collision_distance(),
            collision_restitution: default_collision_restitution(),
            collision_partners: CollisionPartners::default(),
            energy_rise_limit: default_energy_rise_limit(),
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
    /// α of the density-invariance correction on rows with wall neighbours: the scene's
    /// `wall_density_relaxation`, or [`WALL_DENSITY_RELAXATION_FACTOR`] × `density_relaxation`.
    pub fn wall_alpha(&self) -> f64 {
        self.wall_density_relaxation
            .unwrap_or(WALL_DENSITY_RELAXATION_FACTOR * self.density_relaxation)
            .min(1.0)
    }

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
            "fluid.free_surface_cone_angle",
            self.free_surface_cone_angle,
            0.0,
            90.0,
        )?;
        check.within(
            "fluid.free_surface_damping",
            self.free_surface_damping,
            0.0,
            1.0,
        )?;
        check.within("fluid.wall_separation", self.wall_separation, 0.0, 3.0)?;
        if self.wall_separation > 0.0 && self.wall_separation < 1.0 {
            return Err(check.error(
                "fluid.wall_separation",
                format!(
                    "must be 0 (off) or in [1, 3] spacings: below one spacing the walls \
                     would let go of the liquid resting on them (got {})",
                    self.wall_separation
                ),
            ));
        }
        check.within(
            "fluid.shifting_coefficient",
            self.shifting_coefficient,
            0.0,
            10.0,
        )?;
        check.within(
            "fluid.density_relaxation",
            self.density_relaxation,
            0.0,
            1.0,
        )?;
        if let Some(alpha) = self.wall_density_relaxation {
            check.within("fluid.wall_density_relaxation", alpha, 0.0, 1.0)?;
        }
        check.within(
            "fluid.energy_rise_limit",
            self.energy_rise_limit,
            0.0,
            100.0,
        )?;
        check.within(
            "fluid.collision_distance",
            self.collision_distance,
            0.05,
            0.99,
        )?;
        check.within(
            "fluid.collision_restitution",
            self.collision_restitution,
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
        for (i, block) in self.blocks.iter().enumerate() {
            if let Some(wave) = &block.wave {
                let height = block.max[scene.dimension - 1] - block.min[scene.dimension - 1];
                check.positive(&format!("fluid.blocks.{i}.wave.length"), wave.length)?;
                if !(wave.amplitude.abs() < height) {
                    return Err(check.error(
                        format!("fluid.blocks.{i}.wave.amplitude"),
                        format!(
                            "must be smaller than the block height {height} in magnitude (got {})",
                            wave.amplitude
                        ),
                    ));
                }
            }
        }
        if let Some(i) = self.walls.iter().position(|w| w.wave.is_some()) {
            return Err(check.error(
                format!("fluid.walls.{i}.wave"),
                "only water blocks take a wave",
            ));
        }
        if !self.walls.is_empty() && !self.has(Effect::Walls) {
            return Err(check.error(
                "fluid.walls",
                "wall boxes need the \"walls\" effect in fluid.effects",
            ));
        }
        if self.free_surface_damping > 0.0
            && !(self.has(Effect::FreeSurface) && self.has(Effect::Gravity))
        {
            return Err(check.error(
                "fluid.free_surface_damping",
                "acts on the free surface and takes its velocity scale from gravity: it needs \
                 the \"free-surface\" and \"gravity\" effects in fluid.effects (or 0)",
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
        for (i, probe) in self.probes.iter().enumerate() {
            let key = format!("fluid.probes.{i}");
            let valid_name = !probe.name.is_empty()
                && probe
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_');
            if !valid_name {
                return Err(check.error(
                    format!("{key}.name"),
                    format!(
                        "must be a non-empty column name of letters, digits and _ (got {:?})",
                        probe.name
                    ),
                ));
            }
            if self.probes[..i].iter().any(|p| p.name == probe.name) {
                return Err(check.error(format!("{key}.name"), "probe name used twice"));
            }
            match probe.kind {
                FluidProbeKind::Front | FluidProbeKind::Center => {
                    if parse_side(&probe.direction, scene.dimension).is_none() {
                        return Err(check.error(
                            format!("{key}.direction"),
                            format!("must be one of \"+x\", \"-x\", \"+y\", \"-y\" (and \"±z\" in 3D), got {:?}", probe.direction),
                        ));
                    }
                }
                FluidProbeKind::Surface => {
                    check.vector(&format!("{key}.at"), &probe.at, scene.dimension)?
                }
            }
        }
        // Water may touch walls and bodies but not share particles with them.
        let d = scene.spacing;
        let water = self.blocks.iter().enumerate().map(|(i, b)| {
            (
                format!("fluid.blocks.{i}"),
                b.min.as_slice(),
                b.max.as_slice(),
            )
        });
        let solids: Vec<(String, &[f64], &[f64])> = self
            .walls
            .iter()
            .enumerate()
            .map(|(i, b)| {
                (
                    format!("fluid.walls.{i}"),
                    b.min.as_slice(),
                    b.max.as_slice(),
                )
            })
            .chain(self.rigid_bodies.iter().enumerate().map(|(i, b)| {
                (
                    format!("fluid.rigid_bodies.{i}"),
                    b.min.as_slice(),
                    b.max.as_slice(),
                )
            }))
            .collect();
        let water: Vec<_> = water.collect();
        for (i, (key, min, max)) in water.iter().enumerate() {
            let others = water[..i].iter().chain(solids.iter());
            for (other, omin, omax) in others {
                if overlap(min, max, omin, omax, d) {
                    return Err(check.error(
                        key.clone(),
                        format!("overlaps `{other}` by more than half a spacing: water may touch walls, bodies and other water blocks but not fill the same space"),
                    ));
                }
            }
        }
        let (domain_min, domain_max) = self.domain(scene.dimension);
        for (key, min, max) in solids.iter().filter(|(k, _, _)| k.contains("rigid_bodies")) {
            if !inside(min, max, &domain_min, &domain_max, d) {
                return Err(check.error(
                    key.clone(),
                    format!("lies outside the fluid domain (the box of the water blocks and walls, {domain_min:?} to {domain_max:?}): no fluid can reach it"),
                ));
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

/// The boxes [amin, amax] and [bmin, bmax] share more than half a spacing in every axis.
fn overlap(amin: &[f64], amax: &[f64], bmin: &[f64], bmax: &[f64], d: f64) -> bool {
    (0..amin.len()).all(|a| amax[a].min(bmax[a]) - amin[a].max(bmin[a]) > 0.5 * d)
}

/// [min, max] lies within [dmin, dmax] widened by one spacing.
pub(crate) fn inside(min: &[f64], max: &[f64], dmin: &[f64], dmax: &[f64], d: f64) -> bool {
    (0..min.len()).all(|a| min[a] >= dmin[a] - d && max[a] <= dmax[a] + d)
}

impl Fluid {
    /// The fluid domain: the bounding box of the water blocks and walls.
    pub fn domain(&self, dimension: usize) -> (Vec<f64>, Vec<f64>) {
        let mut lo = vec![f64::INFINITY; dimension];
        let mut hi = vec![f64::NEG_INFINITY; dimension];
        for b in self.blocks.iter().chain(&self.walls) {
            for a in 0..dimension {
                lo[a] = lo[a].min(b.min[a]);
                hi[a] = hi[a].max(b.max[a]);
            }
        }
        (lo, hi)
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

#[cfg(test)]
mod tests {
    use super::Effect;
    use crate::scene::{Scene, test_support};

    const TANK: &str = r#"
[scene]
name = "tank"
dimension = 2
spacing = 0.05
gravity = [0.0, -9.81]
[time]
step = 1e-3
end = 0.01
[fluid]
effects = ["gravity", "free-surface", "walls", "collisions"]
[[fluid.blocks]]
min = [0.0, 0.0]
max = [1.0, 0.5]
[[fluid.walls]]
min = [-0.15, -0.15]
max = [1.15, 0.0]
"#;

    fn parse(overrides: &[&str]) -> Result<Scene, crate::scene::SceneError> {
        test_support::parse(TANK, "tank.toml", overrides)
    }

    #[test]
    fn collisions_are_an_effect_with_defaults() {
        let scene = parse(&[]).unwrap();
        let fluid = scene.fluid().unwrap();
        assert!(fluid.has(Effect::Collisions) && !fluid.has(Effect::Viscosity));
        assert_eq!(
            (fluid.collision_distance, fluid.collision_restitution),
            (0.7, 0.2)
        );
        assert_eq!(fluid.collision_partners, super::CollisionPartners::All);
        let solids = parse(&["fluid.collision_partners=\"solids\""]).unwrap();
        assert_eq!(
            solids.fluid().unwrap().collision_partners,
            super::CollisionPartners::Solids
        );
    }

    #[test]
    fn collision_keys_out_of_range_name_the_key() {
        test_support::assert_each_names_its_key(
            TANK,
            "tank.toml",
            &[
                ("fluid.collision_distance=1.0", "fluid.collision_distance"),
                ("fluid.collision_distance=0.0", "fluid.collision_distance"),
                (
                    "fluid.collision_restitution=-0.1",
                    "fluid.collision_restitution",
                ),
                (
                    "fluid.collision_restitution=1.5",
                    "fluid.collision_restitution",
                ),
                (
                    "fluid.collision_partners=\"fluid\"",
                    "fluid.collision_partners",
                ),
                ("fluid.energy_rise_limit=-0.1", "fluid.energy_rise_limit"),
                ("fluid.energy_rise_limit=101", "fluid.energy_rise_limit"),
            ],
        );
    }

    #[test]
    fn the_wall_rows_alpha_is_five_times_alpha_unless_the_scene_gives_it() {
        let alpha = |overrides: &[&str]| parse(overrides).unwrap().fluid().unwrap().wall_alpha();
        assert_eq!(alpha(&[]), 0.05);
        assert_eq!(alpha(&["fluid.density_relaxation=0.0"]), 0.0);
        assert_eq!(alpha(&["fluid.density_relaxation=0.5"]), 1.0);
        assert_eq!(
            alpha(&[
                "fluid.density_relaxation=0.0",
                "fluid.wall_density_relaxation=0.03"
            ]),
            0.03
        );
        test_support::assert_each_names_its_key(
            TANK,
            "tank.toml",
            &[
                (
                    "fluid.wall_density_relaxation=-0.1",
                    "fluid.wall_density_relaxation",
                ),
                (
                    "fluid.wall_density_relaxation=1.5",
                    "fluid.wall_density_relaxation",
                ),
            ],
        );
    }

    #[test]
    fn wall_separation_outside_off_or_one_to_three_spacings_names_the_key() {
        test_support::assert_each_names_its_key(
            TANK,
            "tank.toml",
            &[
                ("fluid.wall_separation=0.5", "fluid.wall_separation"),
                ("fluid.wall_separation=4.0", "fluid.wall_separation"),
                ("fluid.wall_separation=-1.0", "fluid.wall_separation"),
            ],
        );
    }
}
