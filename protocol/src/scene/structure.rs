//! The `[structure]` section: linear Timoshenko beams for the structure solver.
//!
//! ```toml
//! [structure]
//! integrator = "newmark"        # or "hht"; default "newmark"
//! alpha = 0.0                   # in [-1/3, 0]; default 0
//! mass = "consistent"           # or "lumped"; default "consistent"
//! self_weight = true            # default true
//! plate = true                  # weak-axis I / (1 - ν²); default false
//! macneal = false               # residual-bending-flexibility correction; default false
//! shear_rigid = false           # Euler–Bernoulli / Kirchhoff limit (no shear); default false
//!
//! [structure.material]
//! density = 2700.0
//! young = 6.75e10
//! poisson = 0.34
//!
//! [[structure.beams]]
//! start = [0.0, -0.025]
//! end = [1.0, -0.025]
//! elements = 20
//! height = 0.05
//! start_support = "clamped"
//! end_support = "clamped"
//! free_side = "below"
//! analytic_load = [0.0, -19620.0]
//!
//! [[structure.probes]]
//! name = "midspan_deflection"
//! beam = 0
//! position = 0.5
//! component = "displacement_y"
//! ```
//!
//! Global values come from `[scene]` (dimension, spacing d of the fictitious particles,
//! gravity) and `[time]` (step, end).

use super::{Check, SceneError, SceneInfo};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Relative tolerance for "is an integer multiple" checks (lattice fits, probe positions).
const FIT_TOLERANCE: f64 = 1e-9;

/// The `[structure]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Structure {
    /// Material of every beam.
    pub material: Material,
    /// Time integrator. Default [`Integrator::Newmark`].
    #[serde(default)]
    pub integrator: Integrator,
    /// Numerical damping parameter α ∈ [−1/3, 0] (paper eqs. 33–34: β = (1−α)²/4,
    /// γ = ½ − α). 0 = no numerical damping. Default 0.
    #[serde(default)]
    #[schemars(range(min = -0.3333333333333333, max = 0.0))]
    pub alpha: f64,
    /// Mass matrix. Default [`MassMatrix::Consistent`].
    #[serde(default)]
    pub mass: MassMatrix,
    /// Apply the beams' own weight ρ A g (g from `scene.gravity`). Default true.
    #[serde(default = "default_true")]
    pub self_weight: bool,
    /// Plate option: the weak-axis second moment is multiplied by 1/(1−ν²), so that the
    /// beam has the plate's bending stiffness D = E h³ / (12 (1−ν²)) per unit width.
    /// Default false.
    #[serde(default)]
    pub plate: bool,
    /// MacNeal's residual-bending-flexibility correction 1/(κGA)_eff = 1/(κGA) + ℓ²/(12 EI),
    /// which makes nodal displacements of the linear element exact. Default false.
    #[serde(default)]
    pub macneal: bool,
    /// Euler–Bernoulli (with `plate`: Kirchhoff plate strip) limit: no shear deformation
    /// (κGA → ∞); the element keeps MacNeal's residual bending flexibility, i.e. shear
    /// stiffness 12 EI/ℓ², which makes its nodal displacements and rotations exact
    /// Euler–Bernoulli values on any mesh. The benchmark's static mid-span deflection is
    /// then eq. (46). Default false.
    #[serde(default)]
    pub shear_rigid: bool,
    /// Kinematics of the beams: `linear` (small displacements and rotations, the paper) or
    /// `corotational` (2D: large displacements and rotations with small strains; each
    /// element's linear Timoshenko stiffness acts in a frame that follows its chord, with
    /// Newton on the full nonlinear residual and the consistent tangent; static answers by
    /// load increments; the fictitious particles' offsets rotate with the section).
    /// Default `linear`.
    #[serde(default)]
    pub geometry: BeamGeometry,
    /// Shear correction factor κ. Default 5/6 (rectangular section).
    #[serde(default = "default_shear_coefficient")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub shear_coefficient: f64,
    /// Map particle moments with the projection (1 − t⊗t) of paper eq. (39) as printed.
    /// Default false: the moment is Σ N r × f, the exact adjoint of the velocity mapping
    /// (power-consistent; resultants of the particle forces preserved).
    #[serde(default)]
    pub paper_moment_projection: bool,
    /// Newton–Raphson loop of paper eqs. (26)–(29).
    #[serde(default)]
    pub newton: Newton,
    /// The beams; at least one.
    pub beams: Vec<Beam>,
    /// Named outputs written to `probes.csv`, one column each.
    #[serde(default)]
    pub probes: Vec<Probe>,
}

/// `[structure.material]`: a linear elastic isotropic material.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// Mass density ρ_s (kg/m³).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub density: f64,
    /// Young's modulus E (Pa).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub young: f64,
    /// Poisson's ratio ν, in (−1, 0.5).
    #[schemars(extend("exclusiveMinimum" = -1, "exclusiveMaximum" = 0.5))]
    pub poisson: f64,
}

/// Time integrator of the structure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    /// Newmark with the HHT-derived β, γ, forces evaluated at t^{n+1} (the paper).
    #[default]
    Newmark,
    /// True HHT-α: internal and external forces evaluated at t_{n+1+α}.
    Hht,
}

/// Kinematics of the beam elements (`structure.geometry`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum BeamGeometry {
    /// Small displacements and rotations: one linear solve per step.
    #[default]
    Linear,
    /// Large displacements and rotations, small strains (co-rotational, Crisfield 1991):
    /// 2D only.
    Corotational,
}

/// Mass matrix of the beam element.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum MassMatrix {
    /// Consistent mass of the linear shape functions.
    #[default]
    Consistent,
    /// Row-sum lumped mass (half of the element's mass and rotary inertia per node).
    Lumped,
}

/// `[structure.newton]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Newton {
    /// Converged when ‖residual‖ ≤ tolerance × (‖F‖ + ‖K δ‖ + ‖M a‖). Default 1e-10.
    #[serde(default = "default_newton_tolerance")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub tolerance: f64,
    /// Iterations before the step fails with an error. Default 10.
    #[serde(default = "default_newton_iterations")]
    #[schemars(range(min = 1, max = 1000))]
    pub max_iterations: u32,
}

impl Default for Newton {
    fn default() -> Self {
        Self {
            tolerance: default_newton_tolerance(),
            max_iterations: default_newton_iterations(),
        }
    }
}

/// Boundary condition at a beam end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Support {
    /// Translations and rotations fixed.
    Clamped,
    /// Translations fixed, rotations free.
    Pinned,
    /// Nothing fixed.
    #[default]
    Free,
}

/// Which face of a beam no fluid touches (its outermost particle layer gets
/// [`crate::FLAG_FREE_SIDE`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum FreeSide {
    /// Fluid may touch every face.
    #[default]
    None,
    /// The face across the height with the lower global y (vertical) coordinate.
    Below,
    /// The face across the height with the higher global y (vertical) coordinate.
    Above,
    /// The face across the height with the lower global x coordinate (a wall or gate
    /// with water on its right).
    Left,
    /// The face across the height with the higher global x coordinate (a wall or gate
    /// with water on its left).
    Right,
}

impl FreeSide {
    /// The global axis along which the free face is told apart (0: x, 1: y) and the sign
    /// of its side (−1: the lower coordinate); `None` for [`FreeSide::None`].
    pub fn axis(self) -> Option<(usize, f64)> {
        match self {
            Self::None => None,
            Self::Below => Some((1, -1.0)),
            Self::Above => Some((1, 1.0)),
            Self::Left => Some((0, -1.0)),
            Self::Right => Some((0, 1.0)),
        }
    }

    /// The scene's name of the side.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Below => "below",
            Self::Above => "above",
            Self::Left => "left",
            Self::Right => "right",
        }
    }
}

/// `[[structure.beams]]`: a straight beam of equal linear Timoshenko elements.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Beam {
    /// Start point of the neutral axis (m), one component per dimension.
    pub start: Vec<f64>,
    /// End point of the neutral axis (m).
    pub end: Vec<f64>,
    /// Number of elements, ≥ 1.
    #[schemars(range(min = 1, max = 1000000))]
    pub elements: u64,
    /// Section height h (m): the thickness, in the plane in 2D. Length and height must be
    /// whole multiples of `scene.spacing` (the fictitious particles fill the section).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub height: f64,
    /// Section width b (m), out of plane. 2D: 1 m (per unit depth), the default; 3D: required.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub width: Option<f64>,
    /// 3D only: direction of the section height (projected normal to the axis). Default
    /// global y, or global x for a beam along y.
    #[serde(default)]
    pub height_direction: Option<Vec<f64>>,
    /// Support at the start node. Default free.
    #[serde(default)]
    pub start_support: Support,
    /// Support at the end node. Default free.
    #[serde(default)]
    pub end_support: Support,
    /// Uniform distributed load along the whole beam (N/m, global components; N/m per unit
    /// depth in 2D), applied in every step. Default none.
    #[serde(default)]
    pub distributed_load: Option<Vec<f64>>,
    /// Uniform distributed load (N/m) that stands in for the fluid in the static reference
    /// answer (`--static`, `structure-summary.json`); never applied in the time integration.
    /// E.g. ρ_f g H for a plate under a water column. Default none.
    #[serde(default)]
    pub analytic_load: Option<Vec<f64>>,
    /// Point loads at nodes, applied in every step.
    #[serde(default)]
    pub nodal_loads: Vec<NodalLoad>,
    /// Face of the beam that no fluid touches. Default none.
    #[serde(default)]
    pub free_side: FreeSide,
}

/// `[[structure.beams.nodal_loads]]`: a force and/or moment at one node.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodalLoad {
    /// Position along the beam as a fraction 0..1 of its length; must hit a node.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub position: f64,
    /// Force (N; N per unit depth in 2D), one component per dimension. Default zero.
    #[serde(default)]
    pub force: Option<Vec<f64>>,
    /// Moment (N·m): 1 component (about z) in 2D, 3 in 3D. Default zero.
    #[serde(default)]
    pub moment: Option<Vec<f64>>,
}

/// `[[structure.probes]]`: one nodal quantity written to `probes.csv` every step.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Probe {
    /// Column name, e.g. `midspan_deflection`.
    pub name: String,
    /// Index of the beam in `structure.beams`.
    #[schemars(range(min = 0))]
    pub beam: usize,
    /// Position along the beam as a fraction 0..1 of its length; must hit a node.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub position: f64,
    /// Which nodal value.
    pub component: ProbeComponent,
}

/// A nodal displacement (m) or rotation (rad) component, global axes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ProbeComponent {
    DisplacementX,
    DisplacementY,
    DisplacementZ,
    RotationX,
    RotationY,
    RotationZ,
}

impl ProbeComponent {
    /// Index of the component in the node's degrees of freedom (2D: u_x, u_y, θ_z; 3D: u_x,
    /// u_y, u_z, θ_x, θ_y, θ_z), or `None` if the dimension has no such component.
    pub fn node_dof(self, dimension: usize) -> Option<usize> {
        match (dimension, self) {
            (_, Self::DisplacementX) => Some(0),
            (_, Self::DisplacementY) => Some(1),
            (2, Self::RotationZ) => Some(2),
            (3, Self::DisplacementZ) => Some(2),
            (3, Self::RotationX) => Some(3),
            (3, Self::RotationY) => Some(4),
            (3, Self::RotationZ) => Some(5),
            _ => None,
        }
    }
}

fn default_true() -> bool {
    true
}

fn default_shear_coefficient() -> f64 {
    5.0 / 6.0
}

fn default_newton_tolerance() -> f64 {
    1e-10
}

fn default_newton_iterations() -> u32 {
    10
}

/// `value / unit` is a whole number ≥ 1 (to a relative tolerance).
fn whole_multiple(value: f64, unit: f64) -> bool {
    let ratio = value / unit;
    ratio.round() >= 1.0 && (ratio - ratio.round()).abs() <= FIT_TOLERANCE * ratio.max(1.0)
}

/// `fraction × elements` is a node index (to a relative tolerance).
fn hits_node(fraction: f64, elements: u64) -> bool {
    let at = fraction * elements as f64;
    (0.0..=1.0).contains(&fraction) && (at - at.round()).abs() <= FIT_TOLERANCE * (elements as f64)
}

impl Structure {
    pub(crate) fn validate(&self, check: &Check, scene: &SceneInfo) -> Result<(), SceneError> {
        let dimension = scene.dimension;
        let m = &self.material;
        check.positive("structure.material.density", m.density)?;
        check.positive("structure.material.young", m.young)?;
        if !(m.poisson.is_finite() && m.poisson > -1.0 && m.poisson < 0.5) {
            return Err(check.error(
                "structure.material.poisson",
                format!("must be in (-1, 0.5) (got {})", m.poisson),
            ));
        }
        check.within("structure.alpha", self.alpha, -1.0 / 3.0, 0.0)?;
        if self.geometry == BeamGeometry::Corotational && dimension != 2 {
            return Err(check.error(
                "structure.geometry",
                format!("\"corotational\" is implemented in 2D only (the scene is {dimension}D); use \"linear\""),
            ));
        }
        check.positive("structure.shear_coefficient", self.shear_coefficient)?;
        check.positive("structure.newton.tolerance", self.newton.tolerance)?;
        check.within_int(
            "structure.newton.max_iterations",
            self.newton.max_iterations.into(),
            1,
            1000,
        )?;
        if self.beams.is_empty() {
            return Err(check.error("structure.beams", "at least one beam is required"));
        }
        for (index, beam) in self.beams.iter().enumerate() {
            beam.validate(check, scene, &format!("structure.beams.{index}"))?;
        }
        let mut names: Vec<&str> = Vec::new();
        for (index, probe) in self.probes.iter().enumerate() {
            let key = format!("structure.probes.{index}");
            let name = probe.name.as_str();
            if name.is_empty() || name.contains([',', '"', '\n']) || name == "time" {
                return Err(check.error(
                    format!("{key}.name"),
                    "must be a non-empty CSV column name other than `time` (no commas or quotes)",
                ));
            }
            if names.contains(&name) {
                return Err(check.error(
                    format!("{key}.name"),
                    format!("duplicate probe name `{name}`"),
                ));
            }
            names.push(name);
            let Some(beam) = self.beams.get(probe.beam) else {
                return Err(check.error(
                    format!("{key}.beam"),
                    format!(
                        "must be a beam index in [0, {}] (got {})",
                        self.beams.len() - 1,
                        probe.beam
                    ),
                ));
            };
            if !hits_node(probe.position, beam.elements) {
                return Err(check.error(
                    format!("{key}.position"),
                    format!(
                        "must be in [0, 1] and hit a node: a multiple of 1/{} (got {})",
                        beam.elements, probe.position
                    ),
                ));
            }
            if probe.component.node_dof(dimension).is_none() {
                return Err(check.error(
                    format!("{key}.component"),
                    format!("{:?} does not exist in {dimension}D", probe.component),
                ));
            }
        }
        Ok(())
    }
}

impl Beam {
    fn validate(&self, check: &Check, scene: &SceneInfo, key: &str) -> Result<(), SceneError> {
        let dimension = scene.dimension;
        let spacing = scene.spacing;
        check.vector(&format!("{key}.start"), &self.start, dimension)?;
        check.vector(&format!("{key}.end"), &self.end, dimension)?;
        let length = self
            .start
            .iter()
            .zip(&self.end)
            .map(|(a, b)| (b - a).powi(2))
            .sum::<f64>()
            .sqrt();
        if length <= 0.0 {
            return Err(check.error(
                format!("{key}.end"),
                "must differ from start (zero-length beam)",
            ));
        }
        check.within_int(&format!("{key}.elements"), self.elements, 1, 1_000_000)?;
        check.positive(&format!("{key}.height"), self.height)?;
        if !whole_multiple(length, spacing) {
            return Err(check.error(
                format!("{key}.end"),
                format!("the beam length {length} m must be a whole multiple of scene.spacing = {spacing} m"),
            ));
        }
        if !whole_multiple(self.height, spacing) {
            return Err(check.error(
                format!("{key}.height"),
                format!(
                    "must be a whole multiple of scene.spacing = {spacing} m (got {})",
                    self.height
                ),
            ));
        }
        match (dimension, self.width) {
            (2, Some(width)) if width != 1.0 => {
                return Err(check.error(
                    format!("{key}.width"),
                    format!("must be 1 m in 2D (quantities are per unit depth; got {width})"),
                ));
            }
            (3, None) => return Err(check.error(format!("{key}.width"), "is required in 3D")),
            (3, Some(width)) => {
                check.positive(&format!("{key}.width"), width)?;
                if !whole_multiple(width, spacing) {
                    return Err(check.error(
                        format!("{key}.width"),
                        format!(
                            "must be a whole multiple of scene.spacing = {spacing} m (got {width})"
                        ),
                    ));
                }
            }
            _ => {}
        }
        if let Some(direction) = &self.height_direction {
            let dkey = format!("{key}.height_direction");
            if dimension != 3 {
                return Err(check.error(
                    dkey,
                    "exists only in 3D (in 2D the height lies in the plane)",
                ));
            }
            check.vector(&dkey, direction, 3)?;
            let axis: Vec<f64> = self
                .start
                .iter()
                .zip(&self.end)
                .map(|(a, b)| (b - a) / length)
                .collect();
            let along: f64 = axis.iter().zip(direction).map(|(a, b)| a * b).sum();
            let norm2: f64 = direction.iter().map(|v| v * v).sum();
            if norm2 - along * along <= 1e-12 * norm2.max(f64::MIN_POSITIVE) {
                return Err(check.error(dkey, "must not be zero or parallel to the beam axis"));
            }
        }
        for (name, load) in [
            ("distributed_load", &self.distributed_load),
            ("analytic_load", &self.analytic_load),
        ] {
            if let Some(load) = load {
                check.vector(&format!("{key}.{name}"), load, dimension)?;
            }
        }
        let moment_components = if dimension == 2 { 1 } else { 3 };
        for (index, load) in self.nodal_loads.iter().enumerate() {
            let lkey = format!("{key}.nodal_loads.{index}");
            if !hits_node(load.position, self.elements) {
                return Err(check.error(
                    format!("{lkey}.position"),
                    format!(
                        "must be in [0, 1] and hit a node: a multiple of 1/{} (got {})",
                        self.elements, load.position
                    ),
                ));
            }
            if let Some(force) = &load.force {
                check.vector(&format!("{lkey}.force"), force, dimension)?;
            }
            if let Some(moment) = &load.moment {
                check.vector(&format!("{lkey}.moment"), moment, moment_components)?;
            }
        }
        // In 2D the height direction is the in-plane normal n = ẑ × t = (−t_y, t_x); the
        // 3D height direction is resolved (and checked) by the structure solver.
        if let Some((axis, _)) = self.free_side.axis()
            && dimension == 2
        {
            let t = [
                (self.end[0] - self.start[0]) / length,
                (self.end[1] - self.start[1]) / length,
            ];
            let normal = [-t[1], t[0]];
            if normal[axis].abs() < 1e-9 {
                return Err(check.error(
                    format!("{key}.free_side"),
                    format!(
                        "\"{}\" needs a section height with a component along {} (the beam runs along it); use {}",
                        self.free_side.name(),
                        ["x", "y"][axis],
                        if axis == 1 { "\"left\" or \"right\"" } else { "\"below\" or \"above\"" }
                    ),
                ));
            }
        }
        // The free-side layer is held at p = 0; with no other layer the fluid's pressure has
        // nothing to act on and the beam is not loaded (measured: the benchmark at d = 50 mm
        // sagged 6.5 % of its static answer and its added mass vanished).
        if self.free_side != FreeSide::None && (self.height / spacing).round() < 2.0 {
            return Err(check.error(
                format!("{key}.height"),
                format!(
                    "with free_side = \"{}\" the section needs at least two particle layers (height {} m = {} × scene.spacing {spacing} m): the free-side layer is held at p = 0, so a single layer carries no load; refine the spacing to at most {} m",
                    self.free_side.name(),
                    self.height,
                    (self.height / spacing).round(),
                    0.5 * self.height
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::scene::{Scene, test_support};

    const PLATE: &str = r#"
[scene]
name = "plate"
dimension = 2
spacing = 0.01
gravity = [0.0, -9.81]
[time]
step = 5e-4
end = 0.1
[structure]
plate = true
[structure.material]
density = 2700.0
young = 6.75e10
poisson = 0.34
[[structure.beams]]
start = [0.0, -0.025]
end = [1.0, -0.025]
elements = 20
height = 0.05
start_support = "clamped"
end_support = "clamped"
free_side = "below"
analytic_load = [0.0, -19620.0]
[[structure.probes]]
name = "midspan_deflection"
beam = 0
position = 0.5
component = "displacement_y"
"#;

    fn parse(overrides: &[&str]) -> Result<Scene, crate::scene::SceneError> {
        test_support::parse(PLATE, "plate.toml", overrides)
    }

    #[test]
    fn paper_plate_section_parses_with_defaults() {
        let scene = parse(&[]).unwrap();
        let s = scene.structure().unwrap();
        assert!(s.plate && s.self_weight && !s.macneal);
        assert_eq!(s.alpha, 0.0);
        assert_eq!(s.beams[0].width, None);
        assert_eq!(s.newton.max_iterations, 10);
    }

    #[test]
    fn range_errors_name_the_key() {
        test_support::assert_each_names_its_key(
            PLATE,
            "plate.toml",
            &[
                ("structure.alpha=-0.5", "structure.alpha"),
                (
                    "structure.material.poisson=0.5",
                    "structure.material.poisson",
                ),
                ("structure.beams.0.elements=0", "structure.beams.0.elements"),
                ("structure.beams.0.height=0.055", "structure.beams.0.height"),
                ("structure.beams.0.width=0.5", "structure.beams.0.width"),
                (
                    "structure.probes.0.position=0.525",
                    "structure.probes.0.position",
                ),
                ("structure.probes.0.beam=1", "structure.probes.0.beam"),
                (
                    "structure.probes.0.component=\"rotation_x\"",
                    "structure.probes.0.component",
                ),
                (
                    "structure.beams.0.end=[1.005, -0.025]",
                    "structure.beams.0.end",
                ),
            ],
        );
        let error = parse(&["structure.beams.0.supports=\"clamped\""]).expect_err("unknown key");
        assert!(error.to_string().contains("supports"), "{error}");
    }

    /// A vertical beam can have its left or right face free, not its lower or upper one
    /// (it has none across its height); a horizontal beam the other way round.
    #[test]
    fn a_free_side_must_lie_across_the_section_height() {
        let vertical = [
            "structure.beams.0.start=[0.5, 0.0]",
            "structure.beams.0.end=[0.5, 1.0]",
        ];
        let with = |side: &str| {
            let mut sets = vertical.to_vec();
            let set = format!("structure.beams.0.free_side=\"{side}\"");
            sets.push(&set);
            parse(&sets).map(|_| ())
        };
        assert!(with("right").is_ok() && with("left").is_ok());
        let error = with("below").expect_err("below on a vertical beam");
        let text = error.to_string();
        assert!(
            text.contains("structure.beams.0.free_side") && text.contains("\"left\" or \"right\""),
            "{text}"
        );
        let error = parse(&["structure.beams.0.free_side=\"left\""]).expect_err("horizontal");
        assert!(
            error.to_string().contains("\"below\" or \"above\""),
            "{error}"
        );
    }

    #[test]
    fn a_free_side_needs_two_particle_layers() {
        // h = 0.05 m at d = 0.05 m: one layer, the free-side one, would carry no load.
        let error = parse(&["scene.spacing=0.05", "structure.beams.0.end=[1.0, -0.025]"])
            .expect_err("one layer");
        assert_eq!(error.key, "structure.beams.0.height", "{error}");
        assert!(
            error.message.contains("at least two particle layers"),
            "{error}"
        );
        assert!(error.message.contains("at most 0.025 m"), "{error}");
        // Two layers (d = 25 mm), or one layer with fluid on both faces, are fine.
        parse(&["scene.spacing=0.025"]).expect("two layers");
        parse(&["scene.spacing=0.05", "structure.beams.0.free_side=\"none\""])
            .expect("no free side");
    }
}
