//! Scene files: one TOML file describes a whole run.
//!
//! Parsing happens here, once, for all three processes: the file is read into a
//! [`toml::Table`], command-line overrides (`--set key=value`) are applied, the table is
//! deserialised with unknown keys rejected (the error names the key path), and every
//! section then validates its ranges. Each process reads only the sections it needs.
//!
//! Adding a section means adding one module with a `serde` struct and a `validate`
//! function, and one field in [`Scene`]. A key's doc comment (unit, meaning) and its
//! `#[schemars(range(..))]` or `extend("exclusiveMinimum" = ..)` bounds are its reference
//! in SCENES.md (`fsi-scene keys > SCENES.md`); `validate` must enforce those bounds, which
//! a test checks for every bounded key. All quantities are SI (m, kg, s, N, Pa).

pub mod added_mass;
pub mod coupling;
pub mod fluid;
pub mod reference;
pub mod structure;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

pub use coupling::Coupling;
pub use fluid::Fluid;
pub use structure::Structure;

/// A scene error: which file, which key, what is wrong (and the allowed range).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneError {
    pub file: PathBuf,
    /// Line of the key in the file (1-based), where the file has it.
    pub line: Option<usize>,
    pub key: String,
    pub message: String,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if self.key.is_empty() {
            write!(f, ": {}", self.message)
        } else {
            write!(f, ": key `{}`: {}", self.key, self.message)
        }
    }
}

impl std::error::Error for SceneError {}

/// Range checks that produce [`SceneError`]s naming the file and key.
#[derive(Debug, Clone)]
pub struct Check {
    file: PathBuf,
}

impl Check {
    pub fn new(file: impl Into<PathBuf>) -> Self {
        Self { file: file.into() }
    }

    /// An error for `key` with a free-form message.
    pub fn error(&self, key: impl Into<String>, message: impl Into<String>) -> SceneError {
        SceneError {
            file: self.file.clone(),
            line: None,
            key: key.into(),
            message: message.into(),
        }
    }

    /// `value` must be finite and strictly positive.
    pub fn positive(&self, key: &str, value: f64) -> Result<(), SceneError> {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(self.error(key, format!("must be a finite number > 0 (got {value})")))
        }
    }

    /// `value` must be finite and ≥ 0.
    pub fn non_negative(&self, key: &str, value: f64) -> Result<(), SceneError> {
        if value.is_finite() && value >= 0.0 {
            Ok(())
        } else {
            Err(self.error(key, format!("must be a finite number >= 0 (got {value})")))
        }
    }

    /// `value` must lie in the closed interval [lo, hi].
    pub fn within(&self, key: &str, value: f64, lo: f64, hi: f64) -> Result<(), SceneError> {
        if value.is_finite() && (lo..=hi).contains(&value) {
            Ok(())
        } else {
            Err(self.error(key, format!("must be in [{lo}, {hi}] (got {value})")))
        }
    }

    /// Integer `value` must lie in [lo, hi].
    pub fn within_int(&self, key: &str, value: u64, lo: u64, hi: u64) -> Result<(), SceneError> {
        if (lo..=hi).contains(&value) {
            Ok(())
        } else {
            Err(self.error(
                key,
                format!("must be an integer in [{lo}, {hi}] (got {value})"),
            ))
        }
    }

    /// A vector must have `dimension` finite components.
    pub fn vector(&self, key: &str, value: &[f64], dimension: usize) -> Result<(), SceneError> {
        if value.len() != dimension {
            return Err(self.error(
                key,
                format!(
                    "must have {dimension} components, one per dimension (got {})",
                    value.len()
                ),
            ));
        }
        if let Some(bad) = value.iter().find(|v| !v.is_finite()) {
            return Err(self.error(key, format!("components must be finite (got {bad})")));
        }
        Ok(())
    }
}

/// The `[scene]` section: what every process needs to know.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SceneInfo {
    /// A short name used in logs and output file headers.
    pub name: String,
    /// Spatial dimension: 2 or 3. In 2D all extensive quantities are per unit depth (1 m).
    #[schemars(range(min = 2, max = 3))]
    pub dimension: usize,
    /// Particle spacing d (m): fluid lattice and fictitious particles of the bodies.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub spacing: f64,
    /// Gravitational acceleration vector (m/s²), one component per dimension.
    pub gravity: Vec<f64>,
}

/// The `[time]` section.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Time {
    /// Time step Δt (s); with `adaptive`, the largest one.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub step: f64,
    /// Simulated end time (s); the run takes round(end / step) steps (fixed Δt).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub end: f64,
    /// Courant number C of the fluid's advective limit Δt ≤ C h / |u|max, in [0.001, 1].
    /// Default 0.25.
    #[serde(default = "default_courant")]
    #[schemars(range(min = 0.001, max = 1.0))]
    pub courant: f64,
    /// Fluid-only runs: take Δt = min(`step`, the fluid's stability limits) every step
    /// instead of stopping when `step` exceeds a limit; a limit below `step`/100 stops the
    /// run with the time-step error. Default false.
    #[serde(default)]
    pub adaptive: bool,
}

fn default_courant() -> f64 {
    0.25
}

impl Time {
    /// Number of time steps of the run.
    pub fn steps(&self) -> u64 {
        (self.end / self.step).round() as u64
    }
}

/// The `[output]` section. Every process writes into the same directory.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Output {
    /// Output directory; the run script's `--out` overrides it. Default `out/<scene name>`.
    #[serde(default)]
    pub directory: Option<PathBuf>,
    /// Write particle fields (VTU) every this many steps; 0 = never. Default 0.
    #[serde(default)]
    #[schemars(range(min = 0))]
    pub fields_every: u64,
    /// Seconds between progress lines on the coupler's log. Default 10 s.
    #[serde(default = "default_progress_seconds")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub progress_seconds: f64,
    /// Write a checkpoint of every process every this many steps into
    /// `checkpoints/step-<n>/` of the output directory (the two newest are kept); 0 = never.
    /// `scripts/run --restart DIR` resumes from the newest complete one. Default 0.
    #[serde(default)]
    #[schemars(range(min = 0))]
    pub checkpoint_every: u64,
    /// Append a row to `fluid-probes.csv` every this many steps; 0 = never. Default: every
    /// step in a fluid-only run, never in a coupled one (each row costs a neighbour search,
    /// about a tenth of a coupled step). The columns include the total fluid force on the
    /// fictitious particles (`force_x`, …), the load the structure receives.
    #[serde(default)]
    #[schemars(range(min = 0))]
    pub probes_every: Option<u64>,
}

fn default_progress_seconds() -> f64 {
    10.0
}

impl Default for Output {
    fn default() -> Self {
        Self {
            directory: None,
            fields_every: 0,
            progress_seconds: default_progress_seconds(),
            checkpoint_every: 0,
            probes_every: None,
        }
    }
}

/// The kind of run a scene asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunKind {
    /// Fluid, structure and coupler.
    Coupled,
    /// The fluid solver alone (`fluid-solver --standalone`).
    FluidOnly,
    /// The structure solver alone (`structure-solver --standalone`).
    StructureOnly,
}

impl fmt::Display for RunKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            RunKind::Coupled => "coupled",
            RunKind::FluidOnly => "fluid-only",
            RunKind::StructureOnly => "structure-only",
        })
    }
}

/// A whole scene, parsed and validated.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub scene: SceneInfo,
    pub time: Time,
    #[serde(default)]
    pub fluid: Option<Fluid>,
    #[serde(default)]
    pub structure: Option<Structure>,
    #[serde(default)]
    pub coupling: Option<Coupling>,
    #[serde(default)]
    pub output: Output,
    /// Path the scene was read from (not a key of the file).
    #[serde(skip)]
    pub path: PathBuf,
}

impl Scene {
    /// Reads, overrides, parses and validates a scene file.
    ///
    /// `overrides` are `key=value` strings with dotted keys (`fluid.density=998`,
    /// `time.end=0.1`, `fluid.blocks.0.max=[1.0, 1.0]`); values are TOML literals, and a
    /// value that does not parse as one is taken as a string.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Scene, SceneError> {
        let check = Check::new(path);
        let text = std::fs::read_to_string(path)
            .map_err(|e| check.error("", format!("cannot read scene file: {e}")))?;
        Self::parse(&text, path, overrides)
    }

    /// As [`Scene::load`], from text already in memory (`path` is used in messages; a
    /// `base` it names is read relative to it).
    pub fn parse(text: &str, path: &Path, overrides: &[String]) -> Result<Scene, SceneError> {
        let check = Check::new(path);
        let layers = Layers::read(text, path)?;
        let mut table = layers.merged()?;
        for item in overrides {
            apply_override(&mut table, item)
                .map_err(|m| check.error(item.clone(), format!("bad --set: {m}")))?;
        }
        let located = |error: SceneError| layers.locate(error, overrides);
        let deserializer = toml::Value::Table(table);
        let mut scene: Scene = serde_path_to_error::deserialize(deserializer).map_err(|e| {
            // serde_path_to_error writes array elements as `a[0]`; keys here are `a.0`.
            let key = e.path().to_string().replace('[', ".").replace(']', "");
            located(
                check.error(
                    if key == "." { String::new() } else { key },
                    // The key names where; drop the deserializer's trailing "in `table`" lines.
                    e.into_inner()
                        .to_string()
                        .lines()
                        .next()
                        .unwrap_or_default()
                        .trim()
                        .to_string(),
                ),
            )
        })?;
        scene.path = path.to_path_buf();
        scene.validate(&check).map_err(located)?;
        Ok(scene)
    }

    fn validate(&self, check: &Check) -> Result<(), SceneError> {
        let s = &self.scene;
        check.within_int("scene.dimension", s.dimension as u64, 2, 3)?;
        check.positive("scene.spacing", s.spacing)?;
        check.vector("scene.gravity", &s.gravity, s.dimension)?;
        check.positive("time.step", self.time.step)?;
        check.positive("time.end", self.time.end)?;
        check.within("time.courant", self.time.courant, 1e-3, 1.0)?;
        if self.time.steps() == 0 {
            return Err(check.error("time.end", "must be at least one time step (time.step)"));
        }
        check.positive("output.progress_seconds", self.output.progress_seconds)?;
        if let Some(fluid) = &self.fluid {
            fluid.validate(check, s)?;
        }
        if let Some(structure) = &self.structure {
            structure.validate(check, s)?;
        }
        if let Some(coupling) = &self.coupling {
            coupling.validate(check)?;
        }
        if let Some(fluid) = &self.fluid {
            self.check_fluid_time_step(check, fluid)?;
            if let Some(structure) = &self.structure {
                self.check_beams_in_fluid(check, fluid, structure)?;
                self.check_not_enclosed(check, fluid)?;
            }
        }
        Ok(())
    }

    /// A fixed Δt within the fluid's viscous and body-force limits (the advective limit
    /// depends on the flow and is checked by the fluid at every step).
    fn check_fluid_time_step(&self, check: &Check, fluid: &Fluid) -> Result<(), SceneError> {
        if self.time.adaptive {
            return Ok(());
        }
        let h = fluid.smoothing_ratio * self.scene.spacing;
        let g = self.scene.gravity.iter().map(|v| v * v).sum::<f64>().sqrt();
        let nu = fluid.viscosity / fluid.density;
        let mut limits = Vec::new();
        if fluid.has(fluid::Effect::Viscosity) && nu > 0.0 {
            limits.push((
                fluid::VISCOUS_LIMIT * h * h / nu,
                format!("viscous limit 0.125 h²/ν (h = {h:.4e} m, ν = {nu:.3e} m²/s)"),
            ));
        }
        if fluid.has(fluid::Effect::Gravity) && g > 0.0 {
            limits.push((
                fluid::BODY_FORCE_LIMIT * (h / g).sqrt(),
                format!("body-force limit 0.25 √(h/|g|) (h = {h:.4e} m, |g| = {g} m/s²)"),
            ));
        }
        for (bound, name) in limits {
            if self.time.step > bound * (1.0 + 1e-9) {
                return Err(check.error(
                    "time.step",
                    format!(
                        "Δt = {} s exceeds the fluid's {name} = {bound:.4e} s; choose time.step ≤ {bound:.4e} (or, fluid only, time.adaptive = true)",
                        self.time.step
                    ),
                ));
            }
        }
        Ok(())
    }

    /// A coupled scene's water must have a free surface. Enclosed incompressible fluid cannot
    /// take the volume change of a structure's iterate, so a Dirichlet–Neumann partition
    /// (velocities to the fluid, forces to the structure) cannot converge whatever the
    /// relaxation: the incompressibility dilemma (physics notes §6; Küttler et al. 2006).
    /// Caught here, before any process starts: no `free-surface` effect, or a wall lid over
    /// the whole top of a water block.
    fn check_not_enclosed(&self, check: &Check, fluid: &Fluid) -> Result<(), SceneError> {
        const DILEMMA: &str = "an enclosed incompressible fluid cannot be coupled to a \
            structure by this Dirichlet–Neumann scheme: the structure's iterate changes the \
            enclosed volume, which the fluid cannot accept, so the iterations cannot converge \
            whatever the relaxation (the incompressibility dilemma)";
        if !fluid.has(fluid::Effect::FreeSurface) {
            return Err(check.error(
                "fluid.effects",
                format!(
                    "a coupled scene needs the \"free-surface\" effect: without it the water \
                     is enclosed, and {DILEMMA}; give the water an open surface"
                ),
            ));
        }
        let dim = self.scene.dimension;
        let d = self.scene.spacing;
        // "Up" is against gravity's largest component (y in 2D, z in 3D without gravity).
        let up = (0..dim)
            .max_by(|&a, &b| {
                self.scene.gravity[a]
                    .abs()
                    .total_cmp(&self.scene.gravity[b].abs())
            })
            .filter(|&a| self.scene.gravity[a] != 0.0)
            .unwrap_or(dim - 1);
        let sign = if self.scene.gravity[up] > 0.0 {
            -1.0
        } else {
            1.0
        };
        for (b, block) in fluid.blocks.iter().enumerate() {
            let top = if sign > 0.0 {
                block.max[up]
            } else {
                block.min[up]
            };
            for (w, wall) in fluid.walls.iter().enumerate() {
                let (near, far) = if sign > 0.0 {
                    (wall.min[up], wall.max[up])
                } else {
                    (-wall.max[up], -wall.min[up])
                };
                let surface = sign * top;
                let lid = near >= surface - 0.5 * d && near <= surface + d && far > surface;
                let covers = (0..dim).filter(|&a| a != up).all(|a| {
                    wall.min[a] <= block.min[a] + 0.5 * d && wall.max[a] >= block.max[a] - 0.5 * d
                });
                if lid && covers {
                    return Err(check.error(
                        format!("fluid.walls.{w}"),
                        format!(
                            "this wall closes the top of water block {b} (its surface at \
                             {top} m): the water is enclosed, and {DILEMMA}; leave a gap above \
                             the water or remove the lid"
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Every beam of a coupled scene lies within the fluid domain and no water block fills
    /// its section (axis-aligned beams; the section of an oblique beam is not checked).
    fn check_beams_in_fluid(
        &self,
        check: &Check,
        fluid: &Fluid,
        structure: &Structure,
    ) -> Result<(), SceneError> {
        let dim = self.scene.dimension;
        let d = self.scene.spacing;
        let (dmin, dmax) = fluid.domain(dim);
        for (i, beam) in structure.beams.iter().enumerate() {
            let key = format!("structure.beams.{i}");
            let axis: Vec<f64> = (0..dim).map(|a| beam.end[a] - beam.start[a]).collect();
            let along = (0..dim).filter(|&a| axis[a].abs() > 1e-12).count();
            let half = if dim == 2 {
                0.5 * beam.height
            } else {
                0.5 * beam.height.max(beam.width.unwrap_or(0.0))
            };
            let (mut lo, mut hi) = (vec![0.0; dim], vec![0.0; dim]);
            for a in 0..dim {
                let (s, e) = (beam.start[a], beam.end[a]);
                let widen = if axis[a].abs() > 1e-12 { 0.0 } else { half };
                lo[a] = s.min(e) - widen;
                hi[a] = s.max(e) + widen;
            }
            if !fluid::inside(&lo, &hi, &dmin, &dmax, d) {
                return Err(check.error(
                    format!("{key}.start"),
                    format!("the beam ({lo:?} to {hi:?}) lies outside the fluid domain (the box of the water blocks and walls, {dmin:?} to {dmax:?}): no fluid can load it"),
                ));
            }
            if along != 1 {
                continue;
            }
            if dim == 2 {
                // The in-plane section is exactly [lo, hi] for an axis-aligned 2D beam.
                for (b, block) in fluid.blocks.iter().enumerate() {
                    let shared = (0..dim)
                        .all(|a| hi[a].min(block.max[a]) - lo[a].max(block.min[a]) > 0.5 * d);
                    if shared {
                        return Err(check.error(
                            format!("fluid.blocks.{b}"),
                            format!("overlaps beam `{key}` ({lo:?} to {hi:?}) by more than half a spacing: the structure's fictitious particles fill that space"),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// Which processes the scene needs, decided from its sections: `[fluid]` and
    /// `[structure]` make a coupled run (with the `[coupling]` defaults if the section is
    /// absent), one of them alone a single-solver run.
    pub fn kind(&self) -> Result<RunKind, SceneError> {
        let check = Check::new(&self.path);
        match (&self.fluid, &self.structure) {
            (Some(_), Some(_)) => Ok(RunKind::Coupled),
            (Some(_), None) | (None, Some(_)) if self.coupling.is_some() => Err(check.error(
                "coupling",
                "a [coupling] section needs both a [fluid] and a [structure] section",
            )),
            (Some(_), None) => Ok(RunKind::FluidOnly),
            (None, Some(_)) => Ok(RunKind::StructureOnly),
            (None, None) => Err(check.error(
                "",
                "the scene has neither a [fluid] nor a [structure] section: nothing to simulate",
            )),
        }
    }

    /// The scene as a complete TOML file: every key with its value after the overrides,
    /// defaults filled in. It parses back to the same scene; participants and reports read
    /// it instead of applying `--set` themselves.
    pub fn resolved_toml(&self, overrides: &[String]) -> String {
        let mut text = format!(
            "# Resolved scene: {} with every default filled in",
            self.path.display()
        );
        if overrides.is_empty() {
            text.push_str(
                ".
",
            );
        } else {
            text.push_str(
                " and the overrides
",
            );
            for o in overrides {
                text.push_str(&format!(
                    "#   --set {o}
"
                ));
            }
        }
        text.push_str(
            "# Written by `fsi-scene check`; the scene-file reference is SCENES.md.

",
        );
        text.push_str(&toml::to_string(self).expect("a scene always serialises to TOML"));
        text
    }

    /// The `[fluid]` section, or an error naming the file if the scene has none.
    pub fn fluid(&self) -> Result<&Fluid, SceneError> {
        self.fluid
            .as_ref()
            .ok_or_else(|| Check::new(&self.path).error("fluid", "section missing"))
    }

    /// The `[structure]` section, or an error naming the file if the scene has none.
    pub fn structure(&self) -> Result<&Structure, SceneError> {
        self.structure
            .as_ref()
            .ok_or_else(|| Check::new(&self.path).error("structure", "section missing"))
    }

    /// The `[coupling]` section, or an error naming the file if the scene has none.
    pub fn coupling(&self) -> Result<&Coupling, SceneError> {
        self.coupling
            .as_ref()
            .ok_or_else(|| Check::new(&self.path).error("coupling", "section missing"))
    }

    /// Output directory: the scene's, or `out/<name>`.
    pub fn output_directory(&self) -> PathBuf {
        self.output
            .directory
            .clone()
            .unwrap_or_else(|| PathBuf::from("out").join(&self.scene.name))
    }
}

/// Deepest chain of `base` files a scene may have.
const MAX_BASE_DEPTH: usize = 8;

/// One file of a scene: the scene itself or a `base` it builds on.
#[derive(Debug)]
struct Layer {
    path: PathBuf,
    text: String,
    /// The file's own keys, without `base` and `set`.
    table: toml::Table,
    /// Its `set = ["key=value", …]` list.
    sets: Vec<String>,
}

/// A scene file and the chain of `base` files under it, the base first.
///
/// A scene may start from another: `base = "FILE"` (relative to the scene's own file) takes
/// every key of FILE; the scene's tables are merged into the base's key by key, and any other
/// value it gives, arrays of tables included, replaces the base's. `set = ["key=value", …]`
/// then changes single keys as `--set` does, array elements too (`fluid.blocks.0.max`).
#[derive(Debug)]
struct Layers(Vec<Layer>);

impl Layers {
    fn read(text: &str, path: &Path) -> Result<Layers, SceneError> {
        let mut layers = Vec::new();
        let (mut text, mut path) = (text.to_string(), path.to_path_buf());
        loop {
            let check = Check::new(&path);
            // TOML syntax errors carry their own line and column in the message.
            let mut table: toml::Table = text
                .parse()
                .map_err(|e: toml::de::Error| check.error("", format!("not valid TOML: {e}")))?;
            let located = |key: &str, message: String| SceneError {
                line: line_of(&text, key),
                ..check.error(key, message)
            };
            let sets = match table.remove("set") {
                None => Vec::new(),
                Some(toml::Value::Array(items)) => items
                    .into_iter()
                    .map(|v| match v {
                        toml::Value::String(s) => Ok(s),
                        other => Err(located(
                            "set",
                            format!("must be a list of \"key=value\" strings (found {other})"),
                        )),
                    })
                    .collect::<Result<_, _>>()?,
                Some(other) => {
                    return Err(located(
                        "set",
                        format!("must be a list of \"key=value\" strings (found {other})"),
                    ));
                }
            };
            let base = match table.remove("base") {
                None => None,
                Some(toml::Value::String(file)) => Some(file),
                Some(other) => {
                    return Err(located(
                        "base",
                        format!("must be the path of a scene file (found {other})"),
                    ));
                }
            };
            let next = base
                .map(|file| {
                    let base_path = path.parent().unwrap_or(Path::new(".")).join(&file);
                    if layers.len() + 1 >= MAX_BASE_DEPTH {
                        return Err(located(
                            "base",
                            format!(
                                "more than {MAX_BASE_DEPTH} scene files build on each other (a cycle?)"
                            ),
                        ));
                    }
                    std::fs::read_to_string(&base_path)
                        .map(|t| (t, base_path.clone()))
                        .map_err(|e| {
                            located(
                                "base",
                                format!("cannot read the base scene {}: {e}", base_path.display()),
                            )
                        })
                })
                .transpose()?;
            layers.push(Layer {
                path: path.clone(),
                text: text.clone(),
                table,
                sets,
            });
            match next {
                Some((t, p)) => (text, path) = (t, p),
                None => break,
            }
        }
        layers.reverse();
        Ok(Layers(layers))
    }

    /// The keys of every layer, each merged over the ones below it, with their `set`s.
    fn merged(&self) -> Result<toml::Table, SceneError> {
        let mut table = toml::Table::new();
        for layer in &self.0 {
            merge(&mut table, layer.table.clone());
            for item in &layer.sets {
                apply_override(&mut table, item).map_err(|m| SceneError {
                    line: line_of(&layer.text, "set"),
                    ..Check::new(&layer.path).error(item.clone(), format!("bad set: {m}"))
                })?;
            }
        }
        Ok(table)
    }

    /// `error` pointed at the file (and line) that gave its key: a `--set` override, else the
    /// uppermost file that sets it (by `set` or by the key itself), else the file that has
    /// most of its path (a missing key is reported at its table).
    fn locate(&self, mut error: SceneError, overrides: &[String]) -> SceneError {
        let sets_key = |item: &String| {
            item.split_once('=').is_some_and(|(k, _)| {
                let k = k.trim();
                error.key == k || error.key.starts_with(&format!("{k}."))
            })
        };
        let scene = self.0.last().expect("a scene has at least its own file");
        error.file = scene.path.clone();
        error.line = None;
        if error.key.is_empty() || overrides.iter().any(sets_key) {
            return error;
        }
        let parts: Vec<&str> = error.key.split('.').collect();
        let mut best: Option<(&Layer, usize)> = None;
        for layer in self.0.iter().rev() {
            if layer.sets.iter().any(sets_key) {
                error.file = layer.path.clone();
                error.line = line_of(&layer.text, "set");
                return error;
            }
            let depth = depth_of(&layer.table, &parts);
            if best.is_none_or(|(_, d)| depth > d) {
                best = Some((layer, depth));
            }
        }
        if let Some((layer, _)) = best {
            error.file = layer.path.clone();
            error.line = line_of(&layer.text, &error.key);
        }
        error
    }
}

/// Merges `upper` into `lower`: tables key by key, any other value replaced.
fn merge(lower: &mut toml::Table, upper: toml::Table) {
    for (key, value) in upper {
        match (lower.get_mut(&key), value) {
            (Some(toml::Value::Table(l)), toml::Value::Table(u)) => merge(l, u),
            (_, value) => {
                lower.insert(key, value);
            }
        }
    }
}

/// How many leading parts of a dotted key `table` has.
fn depth_of(table: &toml::Table, parts: &[&str]) -> usize {
    let mut value: Option<&toml::Value> = None;
    for (n, part) in parts.iter().enumerate() {
        let next = match value {
            None => table.get(*part),
            Some(toml::Value::Table(t)) => t.get(*part),
            Some(toml::Value::Array(a)) => part.parse::<usize>().ok().and_then(|i| a.get(i)),
            Some(_) => None,
        };
        match next {
            Some(v) => value = Some(v),
            None => return n,
        }
    }
    parts.len()
}

/// The line (1-based) of the dotted `key` in the TOML `text`: of the key itself, or of its
/// nearest enclosing table or array element that the file has (a missing key is reported at
/// its table). `None` if the text has no part of the path.
fn line_of(text: &str, key: &str) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let root = DeTable::parse(text).ok()?;
    let mut span: Option<std::ops::Range<usize>> = None;
    let mut table = Some(root.get_ref());
    let mut array: Option<&[toml::Spanned<DeValue>]> = None;
    for part in key.split('.').filter(|p| !p.is_empty()) {
        let next = if let Some(t) = table.take() {
            t.iter()
                .find(|(k, _)| k.get_ref().as_ref() == part)
                .map(|(k, v)| (k.span(), v))
        } else if let Some(a) = array.take() {
            part.parse::<usize>()
                .ok()
                .and_then(|i| a.get(i))
                .map(|v| (v.span(), v))
        } else {
            None
        };
        let Some((at, value)) = next else { break };
        span = Some(at);
        match value.get_ref() {
            DeValue::Table(t) => table = Some(t),
            DeValue::Array(a) => array = Some(&a[..]),
            _ => {}
        }
    }
    let start = span?.start;
    Some(text[..start.min(text.len())].matches('\n').count() + 1)
}

/// Applies one `key=value` override to a TOML table.
fn apply_override(table: &mut toml::Table, item: &str) -> Result<(), String> {
    let (key, value) = item
        .split_once('=')
        .ok_or_else(|| "an override must have the form key=value".to_string())?;
    let (key, value) = (key.trim(), value.trim());
    let parsed: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").expect("the key just written"),
        Err(_) => toml::Value::String(value.to_string()),
    };
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err("empty key segment".into());
    }
    let (last, init) = parts.split_last().expect("split gives at least one part");
    let mut root = toml::Value::Table(std::mem::take(table));
    let result = (|| {
        let mut current = &mut root;
        for part in init {
            current = child(current, part)?;
        }
        *child(current, last)? = parsed;
        Ok(())
    })();
    if let toml::Value::Table(t) = root {
        *table = t;
    }
    result
}

/// The child `part` of a table (created when missing) or the element of an array.
fn child<'v>(value: &'v mut toml::Value, part: &str) -> Result<&'v mut toml::Value, String> {
    match value {
        toml::Value::Table(t) => Ok(t
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()))),
        toml::Value::Array(a) => {
            let i: usize = part
                .parse()
                .map_err(|_| format!("`{part}` is not an array index"))?;
            let len = a.len();
            a.get_mut(i)
                .ok_or_else(|| format!("index {i} out of range (the array has {len})"))
        }
        _ => Err(format!(
            "cannot set `{part}`: its parent is not a table or an array"
        )),
    }
}

/// Helpers shared by the sections' unit tests.
#[cfg(test)]
pub(crate) mod test_support {
    use super::{Scene, SceneError};
    use std::path::Path;

    /// `text` parsed as the file `file` with `--set` overrides.
    pub fn parse(text: &str, file: &str, overrides: &[&str]) -> Result<Scene, SceneError> {
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        Scene::parse(text, Path::new(file), &overrides)
    }

    /// Each override of `cases` alone makes `text` fail with an error naming its key.
    pub fn assert_each_names_its_key(text: &str, file: &str, cases: &[(&str, &str)]) {
        for &(set, key) in cases {
            let error = parse(text, file, &[set]).expect_err(set);
            assert_eq!(error.key, key, "{set}: {error}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::parse;
    use super::{RunKind, Scene};
    use std::path::{Path, PathBuf};

    fn scene_files() -> Vec<PathBuf> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes");
        let toml_files = |dir: &Path| {
            std::fs::read_dir(dir)
                .expect("a scenes directory")
                .map(|e| e.expect("a directory entry").path())
                .filter(|p| p.extension().is_some_and(|e| e == "toml"))
                .collect::<Vec<_>>()
        };
        let mut files = toml_files(&dir);
        // scenes/hard/enclosed.toml is refused on purpose (tests/tests/scenes.rs).
        files.extend(
            toml_files(&dir.join("hard"))
                .into_iter()
                .filter(|p| !p.ends_with("enclosed.toml")),
        );
        files.sort();
        assert!(files.len() >= 6, "scenes: {files:?}");
        files
    }

    #[test]
    fn every_scene_resolves_to_a_file_that_parses_back_to_the_same_scene() {
        for file in scene_files() {
            let overrides = vec!["time.end=0.25".to_string()];
            let scene = Scene::load(&file, &overrides)
                .unwrap_or_else(|e| panic!("a committed scene is valid: {e}"));
            let resolved = scene.resolved_toml(&overrides);
            assert!(resolved.contains("#   --set time.end=0.25"), "{resolved}");
            let again = Scene::parse(&resolved, Path::new("resolved.toml"), &[])
                .unwrap_or_else(|e| panic!("{}: {e}\n{resolved}", file.display()));
            assert_eq!(again.time.end, 0.25);
            assert_eq!(
                toml::to_string(&again).unwrap(),
                toml::to_string(&scene).unwrap(),
                "{}",
                file.display()
            );
        }
    }

    #[test]
    fn the_kind_of_run_follows_from_the_sections() {
        for file in scene_files() {
            let scene = Scene::load(&file, &[]).unwrap();
            let expected = match (scene.fluid.is_some(), scene.structure.is_some()) {
                (true, true) => RunKind::Coupled,
                (true, false) => RunKind::FluidOnly,
                _ => RunKind::StructureOnly,
            };
            assert_eq!(scene.kind().unwrap(), expected, "{}", file.display());
        }
        let plate = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/hydrostatic-plate.toml"),
        )
        .unwrap();
        // Without [structure], a [coupling] section has nothing to couple.
        let start = plate.find("[structure]").unwrap();
        let end = plate.find("[coupling]").unwrap();
        let fluid_only = format!("{}{}", &plate[..start], &plate[end..]);
        let error = parse(&fluid_only, "f.toml", &[])
            .unwrap()
            .kind()
            .unwrap_err();
        assert_eq!(error.key, "coupling", "{error}");
        let none = "[scene]\nname = \"x\"\ndimension = 2\nspacing = 0.1\ngravity = [0.0, -9.81]\n[time]\nstep = 0.1\nend = 1.0\n";
        let error = parse(none, "n.toml", &[]).unwrap().kind().unwrap_err();
        assert!(error.message.contains("nothing to simulate"), "{error}");
    }

    #[test]
    fn errors_name_the_line_of_the_key_in_the_file() {
        let text = "[scene]\nname = \"x\"\ndimension = 2\nspacing = 0.1\ngravity = [0.0, -9.81]\n\n[time]\nstep = 0.1\nend = 1.0\ncourant = 3.0\n";
        let error = parse(text, "t.toml", &[]).expect_err("courant 3");
        assert_eq!((error.key.as_str(), error.line), ("time.courant", Some(10)));
        assert!(
            error
                .to_string()
                .starts_with("t.toml:10: key `time.courant`"),
            "{error}"
        );
        let unknown = text.replace("courant = 3.0", "step_size = 0.1");
        let error = parse(&unknown, "t.toml", &[]).expect_err("unknown key");
        assert_eq!(error.line, Some(10), "{error}");
        assert!(error.message.contains("step_size"), "{error}");
        // A value from --set has no line in the file; the error names the override.
        let error = parse(text, "t.toml", &["time.courant=0.5", "time.step=-1"]).expect_err("step");
        assert_eq!(
            (error.key.as_str(), error.line),
            ("time.step", None),
            "{error}"
        );
        let error = parse(text, "t.toml", &["time.step.x=1"]).expect_err("bad --set");
        assert!(error.message.starts_with("bad --set"), "{error}");
    }

    /// A scene file in a fresh directory of its own, for the `base` tests.
    fn files(tag: &str, files: &[(&str, &str)]) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fsi-scene-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        for (name, text) in files {
            std::fs::write(dir.join(name), text).unwrap();
        }
        dir
    }

    const BASE: &str = "[scene]\nname = \"base\"\ndimension = 2\nspacing = 0.1\ngravity = [0.0, -9.81]\n\n[time]\nstep = 0.1\nend = 1.0\n\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n\n[[fluid.blocks]]\nmin = [0.0, 0.0]\nmax = [1.0, 1.0]\n";

    #[test]
    fn a_scene_builds_on_its_base_table_by_table_and_by_set() {
        let dir = files(
            "base",
            &[
                ("base.toml", BASE),
                (
                    "sub/child.toml",
                    "base = \"../base.toml\"\nset = [\"fluid.blocks.0.max=[1.0, 2.0]\"]\n[scene]\nname = \"child\"\n[fluid]\ndensity = 500.0\n",
                ),
                (
                    "sub/grandchild.toml",
                    "base = \"child.toml\"\n[time]\nend = 3.0\n",
                ),
            ],
        );
        let scene = Scene::load(&dir.join("sub/grandchild.toml"), &["time.step=0.02".into()])
            .expect("a valid chain");
        let fluid = scene.fluid.as_ref().unwrap();
        assert_eq!(
            (
                scene.scene.name.as_str(),
                scene.scene.spacing,
                fluid.density
            ),
            ("child", 0.1, 500.0)
        );
        assert_eq!(fluid.viscosity, 1.0e-3, "merged key by key, not replaced");
        assert_eq!((scene.time.end, scene.time.step), (3.0, 0.02));
        assert_eq!(fluid.blocks[0].max, vec![1.0, 2.0]);
        // The resolved file is complete: it parses without its bases.
        let again = Scene::parse(&scene.resolved_toml(&[]), Path::new("r.toml"), &[]).unwrap();
        assert_eq!(
            toml::to_string(&again).unwrap(),
            toml::to_string(&scene).unwrap()
        );
    }

    #[test]
    fn errors_in_a_layered_scene_name_the_file_that_gave_the_key() {
        let dir = files(
            "base-errors",
            &[
                (
                    "base.toml",
                    &BASE.replace("end = 1.0", "end = 1.0\ncourant = 3.0"),
                ),
                (
                    "fixed.toml",
                    "base = \"base.toml\"\n[time]\ncourant = 0.5\n[fluid]\ndensity = -1.0\n",
                ),
                (
                    "bad-set.toml",
                    "base = \"base.toml\"\n\n\n\nset = [\"fluid.blocks.0.max=[0.05, 1.0]\"]\n[time]\ncourant = 0.5\n",
                ),
                ("loop.toml", "base = \"loop.toml\"\n"),
                ("missing.toml", "base = \"nowhere.toml\"\n"),
            ],
        );
        let load = |name: &str| Scene::load(&dir.join(name), &[]).expect_err(name);
        // The base's own bad key is reported in the base, at its line ...
        let e = Scene::load(&dir.join("base.toml"), &[]).expect_err("courant 3");
        assert_eq!((e.key.as_str(), e.line), ("time.courant", Some(10)), "{e}");
        // ... a key the scene overrides is the scene's.
        let e = load("fixed.toml");
        assert_eq!(e.file, dir.join("fixed.toml"), "{e}");
        assert_eq!((e.key.as_str(), e.line), ("fluid.density", Some(5)), "{e}");
        let e = load("bad-set.toml");
        assert!(e.key.starts_with("fluid.blocks.0"), "{e}");
        assert_eq!(
            (e.file.clone(), e.line),
            (dir.join("bad-set.toml"), Some(5)),
            "{e}"
        );
        let e = load("loop.toml");
        assert!(e.message.contains("build on each other"), "{e}");
        let e = load("missing.toml");
        assert_eq!((e.key.as_str(), e.line), ("base", Some(1)), "{e}");
        assert!(e.message.contains("nowhere.toml"), "{e}");
        std::fs::remove_dir_all(dir).ok();
    }
}
