//! The 2-node linear Timoshenko beam element (paper §4 b).
//!
//! All fields (displacement u, rotation θ) are interpolated with the linear Lagrange
//! functions N₁ = (1 − ξ)/2, N₂ = (1 + ξ)/2, ξ ∈ [−1, 1]. The generalised strains are
//!
//! * the translational strain vector Γ = u′ + t × θ, whose component along the tangent t is
//!   the axial strain and whose normal components are the shear strains;
//! * the curvature vector κ = θ′: twist along t, bending curvatures normal to it.
//!
//! With the section stiffnesses in the local frame (t, e₂, e₃),
//! C_Γ = Λᵀ diag(EA, κGA₂, κGA₃) Λ and C_κ = Λᵀ diag(GJ, EI₂, EI₃) Λ, the element stiffness
//! is K = ∫ (B_Γᵀ C_Γ B_Γ + B_κᵀ C_κ B_κ) ds. Both B matrices are evaluated at the element
//! centre only (one-point rule): exact for the axial, torsion and bending terms, and the
//! reduced shear integration that avoids shear locking.

use crate::dimension::active_components;
use nalgebra::{Matrix3, SMatrix, Vector3};
use serde::{Deserialize, Serialize};

/// 12 × 12 matrix of a 3D element, node-major (u₁, θ₁, u₂, θ₂).
pub(crate) type Matrix12 = SMatrix<f64, 12, 12>;

/// A linear elastic isotropic material.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Mass density ρ (kg/m³).
    pub density: f64,
    /// Young's modulus E (Pa).
    pub young: f64,
    /// Poisson's ratio ν.
    pub poisson: f64,
}

impl Material {
    /// Shear modulus G = E / (2 (1 + ν)) (Pa).
    pub fn shear_modulus(&self) -> f64 {
        self.young / (2.0 * (1.0 + self.poisson))
    }
}

/// Cross-section properties in the local frame (t, e₂, e₃).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SectionProperties {
    /// Area A (m²).
    pub area: f64,
    /// Second moment about e₂ (m⁴), used for bending in the e₃ direction.
    pub second_moment_e2: f64,
    /// Second moment about e₃ (m⁴), used for bending in the e₂ (height) direction.
    pub second_moment_e3: f64,
    /// Torsion constant J (m⁴).
    pub torsion_constant: f64,
    /// Shear correction factor κ (5/6 for a rectangle).
    pub shear_coefficient: f64,
    /// Bending stiffness factor of the weak axis: 1/(1 − ν²) with the plate option, else 1.
    /// Multiplies the weak-axis second moment in the stiffness (not in the rotary inertia).
    pub plate_factor_e2: f64,
    /// As [`Self::plate_factor_e2`], for the e₃ axis.
    pub plate_factor_e3: f64,
}

impl SectionProperties {
    /// A solid rectangle of `height` h along e₂ and `width` b along e₃ (m).
    ///
    /// I₃ = b h³/12, I₂ = h b³/12, J from the series solution of Saint-Venant torsion,
    /// J = a c³ (1/3 − 0.21 (c/a)(1 − c⁴/(12 a⁴))) with a ≥ c the long and short sides
    /// (within 0.2 % of the exact value for every aspect ratio). With `plate`, the
    /// smaller second moment is multiplied by 1/(1 − ν²) in the stiffness.
    pub fn rectangle(
        height: f64,
        width: f64,
        shear_coefficient: f64,
        plate: bool,
        poisson: f64,
    ) -> Self {
        let (long, short) = if height >= width {
            (height, width)
        } else {
            (width, height)
        };
        let ratio = short / long;
        let torsion_constant =
            long * short.powi(3) * (1.0 / 3.0 - 0.21 * ratio * (1.0 - ratio.powi(4) / 12.0));
        let second_moment_e3 = width * height.powi(3) / 12.0;
        let second_moment_e2 = height * width.powi(3) / 12.0;
        let factor = if plate {
            1.0 / (1.0 - poisson * poisson)
        } else {
            1.0
        };
        let (plate_factor_e2, plate_factor_e3) = if second_moment_e3 <= second_moment_e2 {
            (1.0, factor)
        } else {
            (factor, 1.0)
        };
        Self {
            area: height * width,
            second_moment_e2,
            second_moment_e3,
            torsion_constant,
            shear_coefficient,
            plate_factor_e2,
            plate_factor_e3,
        }
    }

    /// Bending stiffness E I₂ (with the plate factor) (N·m²).
    pub fn bending_stiffness_e2(&self, material: &Material) -> f64 {
        material.young * self.second_moment_e2 * self.plate_factor_e2
    }

    /// Bending stiffness E I₃ (with the plate factor) (N·m²).
    pub fn bending_stiffness_e3(&self, material: &Material) -> f64 {
        material.young * self.second_moment_e3 * self.plate_factor_e3
    }

    /// Shear stiffness κ G A (N).
    pub fn shear_stiffness(&self, material: &Material) -> f64 {
        self.shear_coefficient * material.shear_modulus() * self.area
    }
}

/// Options of the element formulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ElementOptions {
    /// MacNeal's residual-bending-flexibility correction of the shear stiffness.
    pub macneal: bool,
    /// No shear flexibility (Euler–Bernoulli limit); implies the MacNeal term.
    #[serde(default)]
    pub shear_rigid: bool,
    /// Lumped (row-sum) instead of consistent mass.
    pub lumped_mass: bool,
}

/// A straight element between two nodes, with its local frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Element {
    /// Global node indices (start, end).
    pub nodes: [usize; 2],
    /// Length ℓ (m).
    pub length: f64,
    /// Local frame: rows t (unit tangent), e₂ (height direction), e₃ = t × e₂.
    pub frame: Matrix3<f64>,
    /// Index of the beam the element belongs to.
    pub beam: usize,
}

impl Element {
    /// Unit tangent t.
    pub fn tangent(&self) -> Vector3<f64> {
        self.frame.row(0).transpose()
    }

    /// Element stiffness in 3D, 12 × 12 (see the module documentation).
    pub(crate) fn stiffness(
        &self,
        section: &SectionProperties,
        material: &Material,
        options: ElementOptions,
    ) -> Matrix12 {
        let length = self.length;
        let ei2 = section.bending_stiffness_e2(material);
        let ei3 = section.bending_stiffness_e3(material);
        let shear = section.shear_stiffness(material);
        // Shear along e₂ pairs with bending about e₃, shear along e₃ with bending about e₂.
        let (shear_e2, shear_e3) = if options.macneal || options.shear_rigid {
            let flexibility = if options.shear_rigid {
                0.0
            } else {
                1.0 / shear
            };
            let correct = |ei: f64| 1.0 / (flexibility + length * length / (12.0 * ei));
            (correct(ei3), correct(ei2))
        } else {
            (shear, shear)
        };
        let lambda = self.frame;
        let c_strain = lambda.transpose()
            * Matrix3::from_diagonal(&Vector3::new(
                material.young * section.area,
                shear_e2,
                shear_e3,
            ))
            * lambda;
        let c_curvature = lambda.transpose()
            * Matrix3::from_diagonal(&Vector3::new(
                material.shear_modulus() * section.torsion_constant,
                ei2,
                ei3,
            ))
            * lambda;
        let skew = self.tangent().cross_matrix();
        let identity = Matrix3::identity() / length;
        // B_Γ = [−I/ℓ, S/2, I/ℓ, S/2] (S θ = t × θ), B_κ = [0, −I/ℓ, 0, I/ℓ], at ξ = 0.
        let mut b_strain = SMatrix::<f64, 3, 12>::zeros();
        b_strain
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-identity));
        b_strain
            .fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(skew * 0.5));
        b_strain.fixed_view_mut::<3, 3>(0, 6).copy_from(&identity);
        b_strain
            .fixed_view_mut::<3, 3>(0, 9)
            .copy_from(&(skew * 0.5));
        let mut b_curvature = SMatrix::<f64, 3, 12>::zeros();
        b_curvature
            .fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-identity));
        b_curvature
            .fixed_view_mut::<3, 3>(0, 9)
            .copy_from(&identity);
        (b_strain.transpose() * c_strain * b_strain
            + b_curvature.transpose() * c_curvature * b_curvature)
            * length
    }

    /// Element mass in 3D, 12 × 12: translational ρA and rotary ρ diag(I₂ + I₃, I₂, I₃)
    /// (geometric second moments), consistent (ℓ/6 [2 1; 1 2]) or lumped (ℓ/2 I).
    pub(crate) fn mass(
        &self,
        section: &SectionProperties,
        material: &Material,
        options: ElementOptions,
    ) -> Matrix12 {
        let density = material.density;
        let translational = Matrix3::identity() * (density * section.area);
        let (i2, i3) = (section.second_moment_e2, section.second_moment_e3);
        let rotary = self.frame.transpose()
            * Matrix3::from_diagonal(&Vector3::new(i2 + i3, i2, i3))
            * self.frame
            * density;
        let (same, other) = if options.lumped_mass {
            (self.length / 2.0, 0.0)
        } else {
            (self.length / 3.0, self.length / 6.0)
        };
        let mut mass = Matrix12::zeros();
        for a in 0..2 {
            for b in 0..2 {
                let weight = if a == b { same } else { other };
                mass.fixed_view_mut::<3, 3>(6 * a, 6 * b)
                    .copy_from(&(translational * weight));
                mass.fixed_view_mut::<3, 3>(6 * a + 3, 6 * b + 3)
                    .copy_from(&(rotary * weight));
            }
        }
        mass
    }
}

/// The entries of a 3D element matrix kept by a `dimension`-D model: pairs of (row of the
/// 12 × 12 matrix, position in the element's 2 × node_dofs vector).
pub(crate) fn element_dof_map(dimension: usize) -> Vec<(usize, usize)> {
    let active = active_components(dimension);
    (0..2)
        .flat_map(|node| {
            active
                .iter()
                .enumerate()
                .map(move |(local, &global)| (6 * node + global, node * active.len() + local))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn element_along(direction: Vector3<f64>, length: f64) -> Element {
        let t = direction.normalize();
        let helper = if t.y.abs() < 0.9 {
            Vector3::y()
        } else {
            Vector3::x()
        };
        let e2 = (helper - t * t.dot(&helper)).normalize();
        let e3 = t.cross(&e2);
        Element {
            nodes: [0, 1],
            length,
            frame: Matrix3::from_rows(&[t.transpose(), e2.transpose(), e3.transpose()]),
            beam: 0,
        }
    }

    #[test]
    fn stiffness_has_exactly_the_six_rigid_body_modes_in_3d() {
        let material = Material {
            density: 7800.0,
            young: 2.1e11,
            poisson: 0.3,
        };
        let section = SectionProperties::rectangle(0.1, 0.05, 5.0 / 6.0, false, 0.3);
        let element = element_along(Vector3::new(1.0, 0.4, -0.3), 0.7);
        let options = ElementOptions {
            macneal: true,
            shear_rigid: false,
            lumped_mass: false,
        };
        let k = element.stiffness(&section, &material, options);
        let x = [Vector3::zeros(), element.tangent() * element.length];
        // Rigid translations and (infinitesimal) rotations about the origin give no force.
        for axis in 0..3 {
            let mut translation = SMatrix::<f64, 12, 1>::zeros();
            let mut rotation = SMatrix::<f64, 12, 1>::zeros();
            let mut w = Vector3::zeros();
            w[axis] = 1.0;
            for node in 0..2 {
                translation[6 * node + axis] = 1.0;
                let u = w.cross(&x[node]);
                for c in 0..3 {
                    rotation[6 * node + c] = u[c];
                    rotation[6 * node + 3 + c] = w[c];
                }
            }
            let scale = k.norm();
            assert!((k * translation).norm() < 1e-12 * scale);
            assert!((k * rotation).norm() < 1e-12 * scale);
        }
        let eigen = k.symmetric_eigen();
        let zero = eigen
            .eigenvalues
            .iter()
            .filter(|v| v.abs() < 1e-9 * k.norm())
            .count();
        assert_eq!(zero, 6, "eigenvalues {:?}", eigen.eigenvalues);
        assert!(eigen.eigenvalues.iter().all(|v| *v > -1e-9 * k.norm()));
    }

    #[test]
    fn consistent_mass_carries_the_element_mass_in_every_direction() {
        let material = Material {
            density: 2700.0,
            young: 6.75e10,
            poisson: 0.34,
        };
        let section = SectionProperties::rectangle(0.05, 0.3, 5.0 / 6.0, true, 0.34);
        let element = element_along(Vector3::new(0.0, 0.0, 1.0), 0.25);
        for lumped_mass in [false, true] {
            let m = element.mass(
                &section,
                &material,
                ElementOptions {
                    macneal: false,
                    shear_rigid: false,
                    lumped_mass,
                },
            );
            let mut translation = SMatrix::<f64, 12, 1>::zeros();
            translation[1] = 1.0;
            translation[7] = 1.0;
            let total = (translation.transpose() * m * translation)[0];
            let expected = material.density * section.area * element.length;
            assert!((total - expected).abs() < 1e-12 * expected);
        }
    }

    #[test]
    fn torsion_constant_matches_the_thin_strip_and_square_limits() {
        // Thin strip: J → a c³/3; square: J = 0.1406 a⁴ (Saint-Venant, Timoshenko & Goodier).
        let strip = SectionProperties::rectangle(1.0, 0.001, 5.0 / 6.0, false, 0.3);
        assert!((strip.torsion_constant / (1e-9 / 3.0) - 1.0).abs() < 1e-3);
        let square = SectionProperties::rectangle(1.0, 1.0, 5.0 / 6.0, false, 0.3);
        assert!((square.torsion_constant / 0.1406 - 1.0).abs() < 2e-3);
    }

    #[test]
    fn plate_option_scales_only_the_weak_axis() {
        let plain = SectionProperties::rectangle(0.05, 1.0, 5.0 / 6.0, false, 0.34);
        let plate = SectionProperties::rectangle(0.05, 1.0, 5.0 / 6.0, true, 0.34);
        assert_eq!(plate.plate_factor_e2, 1.0);
        assert!((plate.plate_factor_e3 * (1.0 - 0.34 * 0.34) - 1.0).abs() < 1e-15);
        assert_eq!(plain.plate_factor_e3, 1.0);
    }
}
