//! The assembled beam model: nodes, elements, supports, matrices and scene loads.

use crate::corotational;
use crate::dimension::{Dimension, add_node_values, embed, embed_rotation, node_dofs};
use crate::element::{Element, ElementOptions, Material, SectionProperties, element_dof_map};
use crate::error::StructureError;
use crate::linear::Pattern;
use nalgebra::{Matrix3, Vector3};
use protocol::scene::SceneInfo;
use protocol::scene::structure::{BeamGeometry, FreeSide, MassMatrix, Structure, Support};

/// One straight beam of the model.
#[derive(Debug, Clone, PartialEq)]
pub struct BeamLayout {
    /// Global index of the start node; the beam's nodes are `first_node ..= first_node + elements`.
    pub first_node: usize,
    /// Number of elements.
    pub elements: usize,
    /// Start point of the neutral axis (m), embedded in 3D.
    pub start: Vector3<f64>,
    /// Length L (m).
    pub length: f64,
    /// Local frame: rows t, e₂ (height direction), e₃.
    pub frame: Matrix3<f64>,
    /// Section height h (m), along e₂.
    pub height: f64,
    /// Section width b (m), along e₃ (1 m in 2D).
    pub width: f64,
    /// Section properties.
    pub section: SectionProperties,
    /// Face no fluid touches.
    pub free_side: FreeSide,
}

/// A named nodal value written to `probes.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbePoint {
    /// Column name.
    pub name: String,
    /// Global degree of freedom.
    pub dof: usize,
}

/// The finite-element model of all beams, for dimension `D` (2 or 3).
#[derive(Debug, Clone)]
pub struct BeamModel<const D: usize> {
    /// Material of every beam.
    pub material: Material,
    /// Element options.
    pub options: ElementOptions,
    /// The beams.
    pub beams: Vec<BeamLayout>,
    /// All elements, beam after beam.
    pub elements: Vec<Element>,
    /// Reference node positions (m), embedded in 3D.
    pub nodes: Vec<Vector3<f64>>,
    /// Per global degree of freedom: fixed by a support.
    pub constrained: Vec<bool>,
    /// Probes in scene order.
    pub probes: Vec<ProbePoint>,
    pub(crate) pattern: Pattern,
    pub(crate) stiffness: Vec<f64>,
    pub(crate) mass: Vec<f64>,
    /// Per pattern entry: its row or column is constrained.
    pub(crate) constrained_entry: Vec<bool>,
    /// Pattern positions of the diagonal entries.
    pub(crate) diagonal: Vec<usize>,
    /// Loads applied in every step: self weight, distributed and nodal loads (N, N·m).
    pub applied_load: Vec<f64>,
    /// Linear or co-rotational (large rotations, 2D) kinematics.
    pub geometry: BeamGeometry,
    /// Co-rotational: each element's natural stiffness K̄ (extension, end rotations).
    pub(crate) natural: Vec<Matrix3<f64>>,
    /// The scene's analytic loads (only for the static reference answer) (N, N·m).
    pub analytic_load: Vec<f64>,
}

impl<const D: usize> BeamModel<D> {
    /// Builds the model of a validated `[structure]` section of a `D`-dimensional scene.
    pub fn from_scene(structure: &Structure, scene: &SceneInfo) -> Result<Self, StructureError> {
        if scene.dimension != D {
            return Err(StructureError::Input {
                key: "scene.dimension".into(),
                message: format!(
                    "the scene is {}D but the model was built for {D}D",
                    scene.dimension
                ),
            });
        }
        Self::new(structure, &scene.gravity)
    }

    /// Builds the model of a validated `[structure]` section; `gravity` (m/s²) has `D`
    /// components.
    pub fn new(structure: &Structure, gravity: &[f64]) -> Result<Self, StructureError> {
        let () = Dimension::<D>::CHECK;
        let m = structure.material;
        let material = Material {
            density: m.density,
            young: m.young,
            poisson: m.poisson,
        };
        let options = ElementOptions {
            macneal: structure.macneal,
            shear_rigid: structure.shear_rigid,
            lumped_mass: structure.mass == MassMatrix::Lumped,
        };
        let per_node = node_dofs(D);
        let mut beams = Vec::new();
        let mut elements = Vec::new();
        let mut nodes = Vec::new();
        for (index, beam) in structure.beams.iter().enumerate() {
            let key = format!("structure.beams.{index}");
            let start = embed::<D>(&beam.start);
            let end = embed::<D>(&beam.end);
            let length = (end - start).norm();
            let tangent = (end - start) / length;
            let e2 = height_direction::<D>(&tangent, beam.height_direction.as_deref()).ok_or_else(
                || StructureError::Input {
                    key: format!("{key}.height_direction"),
                    message: "must not be zero or parallel to the beam axis".into(),
                },
            )?;
            let e3 = tangent.cross(&e2);
            let frame = Matrix3::from_rows(&[tangent.transpose(), e2.transpose(), e3.transpose()]);
            let width = beam.width.unwrap_or(1.0);
            let section = SectionProperties::rectangle(
                beam.height,
                width,
                structure.shear_coefficient,
                structure.plate,
                m.poisson,
            );
            let count = beam.elements as usize;
            let first_node = nodes.len();
            for k in 0..=count {
                nodes.push(start + tangent * (length * k as f64 / count as f64));
            }
            for k in 0..count {
                elements.push(Element {
                    nodes: [first_node + k, first_node + k + 1],
                    length: length / count as f64,
                    frame,
                    beam: index,
                });
            }
            beams.push(BeamLayout {
                first_node,
                elements: count,
                start,
                length,
                frame,
                height: beam.height,
                width,
                section,
                free_side: beam.free_side,
            });
        }
        let dofs = nodes.len() * per_node;
        let mut constrained = vec![false; dofs];
        for (layout, beam) in beams.iter().zip(&structure.beams) {
            for (node, support) in [
                (layout.first_node, beam.start_support),
                (layout.first_node + layout.elements, beam.end_support),
            ] {
                let fixed = match support {
                    Support::Clamped => per_node,
                    Support::Pinned => D,
                    Support::Free => 0,
                };
                constrained[node * per_node..node * per_node + fixed].fill(true);
            }
        }

        // Assembly on one pattern (both triangles) for K and M.
        let map = element_dof_map(D);
        let global = |element: &Element, local: usize| {
            element.nodes[local / per_node] * per_node + local % per_node
        };
        let mut pairs = Vec::with_capacity(elements.len() * map.len() * map.len());
        for element in &elements {
            for &(_, a) in &map {
                for &(_, b) in &map {
                    pairs.push((global(element, a), global(element, b)));
                }
            }
        }
        let pattern = Pattern::from_pairs(dofs, &pairs);
        let mut stiffness = vec![0.0; pattern.indices.len()];
        let mut mass = vec![0.0; pattern.indices.len()];
        for element in &elements {
            let section = &beams[element.beam].section;
            let k = element.stiffness(section, &material, options);
            let me = element.mass(section, &material, options);
            for &(row12, a) in &map {
                for &(column12, b) in &map {
                    let position = pattern
                        .position(global(element, a), global(element, b))
                        .expect("assembled pair");
                    stiffness[position] += k[(row12, column12)];
                    mass[position] += me[(row12, column12)];
                }
            }
        }
        let mut constrained_entry = vec![false; pattern.indices.len()];
        let mut diagonal = vec![0; dofs];
        for row in 0..dofs {
            let range = pattern.offsets[row]..pattern.offsets[row + 1];
            for (position, &column) in range.clone().zip(&pattern.indices[range]) {
                constrained_entry[position] = constrained[row] || constrained[column];
                if column == row {
                    diagonal[row] = position;
                }
            }
        }

        let mut model = Self {
            material,
            options,
            beams,
            elements,
            nodes,
            constrained,
            probes: Vec::new(),
            pattern,
            stiffness,
            mass,
            constrained_entry,
            diagonal,
            applied_load: vec![0.0; dofs],
            analytic_load: vec![0.0; dofs],
            geometry: structure.geometry,
            natural: Vec::new(),
        };
        if structure.geometry == BeamGeometry::Corotational {
            if D != 2 {
                return Err(StructureError::Input {
                    key: "structure.geometry".into(),
                    message: "\"corotational\" is implemented in 2D only".into(),
                });
            }
            model.natural = model
                .elements
                .iter()
                .map(|e| {
                    corotational::natural_stiffness(
                        e,
                        &model.beams[e.beam].section,
                        &material,
                        options,
                    )
                })
                .collect();
        }
        model.probes = structure
            .probes
            .iter()
            .map(|probe| {
                let layout = &model.beams[probe.beam];
                let node =
                    layout.first_node + (probe.position * layout.elements as f64).round() as usize;
                let component =
                    probe
                        .component
                        .node_dof(D)
                        .ok_or_else(|| StructureError::Input {
                            key: format!("structure.probes.{}", probe.name),
                            message: format!("{:?} does not exist in {D}D", probe.component),
                        })?;
                Ok(ProbePoint {
                    name: probe.name.clone(),
                    dof: node * per_node + component,
                })
            })
            .collect::<Result<_, StructureError>>()?;

        // Loads.
        let gravity = embed::<D>(gravity);
        let mut applied = vec![0.0; dofs];
        let mut analytic = vec![0.0; dofs];
        for (index, beam) in structure.beams.iter().enumerate() {
            let layout = &model.beams[index];
            let mut per_length = Vector3::zeros();
            if structure.self_weight {
                per_length += gravity * (material.density * layout.section.area);
            }
            if let Some(load) = &beam.distributed_load {
                per_length += embed::<D>(load);
            }
            model.add_uniform_load(index, &per_length, &mut applied);
            if let Some(load) = &beam.analytic_load {
                model.add_uniform_load(index, &embed::<D>(load), &mut analytic);
            }
            for load in &beam.nodal_loads {
                let node =
                    layout.first_node + (load.position * layout.elements as f64).round() as usize;
                let force = load.force.as_deref().map(embed::<D>).unwrap_or_default();
                let moment = load
                    .moment
                    .as_deref()
                    .map(embed_rotation::<D>)
                    .unwrap_or_default();
                add_node_values::<D>(
                    &mut applied[node * per_node..(node + 1) * per_node],
                    &force,
                    &moment,
                );
            }
        }
        model.zero_constrained(&mut applied);
        model.zero_constrained(&mut analytic);
        model.applied_load = applied;
        model.analytic_load = analytic;
        Ok(model)
    }

    /// Number of global degrees of freedom (node-major, [`node_dofs`] per node).
    pub fn dofs(&self) -> usize {
        self.constrained.len()
    }

    /// Adds the consistent nodal loads of a uniform load `per_length` (N/m) on beam `beam`:
    /// q ℓ / 2 on each node of each element (no moments for linear shape functions).
    pub fn add_uniform_load(&self, beam: usize, per_length: &Vector3<f64>, load: &mut [f64]) {
        let per_node = node_dofs(D);
        for element in self.elements.iter().filter(|e| e.beam == beam) {
            let share = per_length * (element.length / 2.0);
            for &node in &element.nodes {
                add_node_values::<D>(
                    &mut load[node * per_node..(node + 1) * per_node],
                    &share,
                    &Vector3::zeros(),
                );
            }
        }
        self.zero_constrained(load);
    }

    /// Sets the constrained entries of a global vector to zero.
    pub fn zero_constrained(&self, vector: &mut [f64]) {
        for (value, &fixed) in vector.iter_mut().zip(&self.constrained) {
            if fixed {
                *value = 0.0;
            }
        }
    }

    /// y = K x (unconstrained stiffness).
    pub fn stiffness_times(&self, x: &[f64], y: &mut [f64]) {
        self.pattern.multiply(&self.stiffness, x, y);
    }

    /// y = M x (unconstrained mass).
    pub fn mass_times(&self, x: &[f64], y: &mut [f64]) {
        self.pattern.multiply(&self.mass, x, y);
    }

    /// K x and M y in one pass (the residual of a time step).
    pub fn stiffness_and_mass_times(&self, x: &[f64], kx: &mut [f64], y: &[f64], my: &mut [f64]) {
        self.pattern
            .multiply_pair(&self.stiffness, x, kx, &self.mass, y, my);
    }

    /// Whether the internal force is nonlinear in the displacements (co-rotational).
    pub fn is_nonlinear(&self) -> bool {
        self.geometry == BeamGeometry::Corotational
    }

    /// The internal force f(δ) (= K δ for linear kinematics) and, with `tangent`, its
    /// derivative ∂f/∂δ as values on the pattern; returns the strain energy (J).
    pub fn internal_force(
        &self,
        displacement: &[f64],
        force: &mut [f64],
        tangent: Option<&mut Vec<f64>>,
    ) -> f64 {
        if !self.is_nonlinear() {
            self.stiffness_times(displacement, force);
            if let Some(t) = tangent {
                t.clear();
                t.extend_from_slice(&self.stiffness);
            }
            return 0.5 * dot(displacement, force);
        }
        let per_node = node_dofs(D);
        force.fill(0.0);
        let mut tangent = tangent;
        if let Some(t) = tangent.as_deref_mut() {
            t.clear();
            t.resize(self.stiffness.len(), 0.0);
        }
        let mut energy = 0.0;
        for (element, natural) in self.elements.iter().zip(&self.natural) {
            let [a, b] = element.nodes;
            let dof = |k: usize| [a, b][k / per_node] * per_node + k % per_node;
            let p = corotational::Vector6::from_fn(|k, _| displacement[dof(k)]);
            let (f, k, e) =
                corotational::force_and_tangent(&self.nodes[a], &self.nodes[b], &p, natural);
            energy += e;
            for i in 0..6 {
                force[dof(i)] += f[i];
            }
            if let Some(t) = tangent.as_deref_mut() {
                for i in 0..6 {
                    for j in 0..6 {
                        let position = self
                            .pattern
                            .position(dof(i), dof(j))
                            .expect("assembled pair");
                        t[position] += k[(i, j)];
                    }
                }
            }
        }
        energy
    }

    /// Values of c_k K + c_m M with the constrained rows and columns replaced by identity.
    pub(crate) fn combination(
        &self,
        stiffness_factor: f64,
        mass_factor: f64,
        values: &mut Vec<f64>,
    ) {
        self.combination_with(&self.stiffness, stiffness_factor, mass_factor, values);
    }

    /// As [`BeamModel::combination`] with the stiffness values `stiffness` (a tangent).
    pub(crate) fn combination_with(
        &self,
        stiffness: &[f64],
        stiffness_factor: f64,
        mass_factor: f64,
        values: &mut Vec<f64>,
    ) {
        values.clear();
        values.extend(
            stiffness
                .iter()
                .zip(&self.mass)
                .zip(&self.constrained_entry)
                .map(|((k, m), &fixed)| {
                    if fixed {
                        0.0
                    } else {
                        stiffness_factor * k + mass_factor * m
                    }
                }),
        );
        for (row, &position) in self.diagonal.iter().enumerate() {
            if self.constrained[row] {
                values[position] = 1.0;
            }
        }
    }

    /// Strain energy (J; J per unit depth in 2D): ½ δᵀ K δ, or the co-rotational elements'.
    pub fn strain_energy(&self, displacement: &[f64]) -> f64 {
        let mut work = vec![0.0; displacement.len()];
        self.internal_force(displacement, &mut work, None)
    }

    /// Kinetic energy ½ vᵀ M v (J; J per unit depth in 2D).
    pub fn kinetic_energy(&self, velocity: &[f64]) -> f64 {
        let mut work = vec![0.0; velocity.len()];
        self.mass_times(velocity, &mut work);
        0.5 * dot(velocity, &work)
    }

    /// The value of every probe for a global displacement vector.
    pub fn probe_values(&self, displacement: &[f64]) -> Vec<(String, f64)> {
        self.probes
            .iter()
            .map(|p| (p.name.clone(), displacement[p.dof]))
            .collect()
    }

    /// The global degree of freedom `component` (0 .. node_dofs) of the node at `fraction`
    /// (0..1, rounded to the nearest node) of beam `beam`.
    pub fn node_dof(&self, beam: usize, fraction: f64, component: usize) -> usize {
        let layout = &self.beams[beam];
        let node = layout.first_node + (fraction * layout.elements as f64).round() as usize;
        node * node_dofs(D) + component
    }
}

/// Unit height direction e₂ ⟂ t: in 2D the in-plane normal ẑ × t; in 3D the given
/// direction (default global y, or x for a beam along y) made orthogonal to t.
fn height_direction<const D: usize>(
    tangent: &Vector3<f64>,
    given: Option<&[f64]>,
) -> Option<Vector3<f64>> {
    if D == 2 {
        return Some(Vector3::z().cross(tangent));
    }
    let direction = match given {
        Some(v) => embed::<3>(v),
        None if tangent.y.abs() < 0.9 => Vector3::y(),
        None => Vector3::x(),
    };
    let normal = direction - tangent * tangent.dot(&direction);
    let norm = normal.norm();
    (norm > 1e-9 * direction.norm().max(f64::MIN_POSITIVE)).then(|| normal / norm)
}

pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

pub(crate) fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}
