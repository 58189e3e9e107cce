//! The co-rotational 2D beam element (`structure.geometry = "corotational"`): large
//! displacements and rotations with small strains.
//!
//! The element's own linear Timoshenko stiffness acts in a frame that follows its chord
//! (Crisfield 1991, *Non-linear finite element analysis of solids and structures*, vol. 1,
//! §7.4; Battini 2002). With the chord of current length ℓ at angle β (reference L, β₀) and
//! the rigid rotation α = β − β₀, the element's three deformations are
//!
//! * the extension u = ℓ − L,
//! * the end rotations relative to the chord θ̄ₐ = θₐ − α (a = 1, 2), α taken within π of
//!   θ₁ (nodal rotations are totals, not angles modulo 2π),
//!
//! and its natural forces q = (N, M₁, M₂) = K̄ (u, θ̄₁, θ̄₂), K̄ the linear element's
//! stiffness with node 1 fixed and node 2 on the axis (so that small motions give exactly
//! the linear element). With c = cos β, s = sin β, r = (−c, −s, 0, c, s, 0) and
//! z = (s, −c, 0, −s, c, 0), the variation of the deformations is B δp with rows r,
//! e₃ − z/ℓ and e₆ − z/ℓ, the internal force f = Bᵀ q and the consistent tangent
//!
//!   K_T = Bᵀ K̄ B + N z zᵀ / ℓ + (M₁ + M₂) (r zᵀ + z rᵀ) / ℓ²,
//!
//! symmetric for the conservative loads of a scene. In 2D the consistent mass of the
//! linear element is invariant under rotation, so M stays the linear one.

use crate::element::{Element, ElementOptions, Material, SectionProperties};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

pub(crate) type Matrix6 = SMatrix<f64, 6, 6>;
pub(crate) type Vector6 = SVector<f64, 6>;

/// K̄: the stiffness of the element's extension and end rotations (row and column order
/// u, θ̄₁, θ̄₂), from its linear stiffness in its own frame.
pub(crate) fn natural_stiffness(
    element: &Element,
    section: &SectionProperties,
    material: &Material,
    options: ElementOptions,
) -> Matrix3<f64> {
    let mut own = *element;
    own.frame = Matrix3::identity();
    let k = own.stiffness(section, material, options);
    // Node 2's axial displacement, node 1's and node 2's rotation about z.
    let index = [6, 5, 11];
    Matrix3::from_fn(|i, j| k[(index[i], index[j])])
}

/// The internal force, consistent tangent and strain energy of one element whose nodes
/// start at `x1`, `x2` and have moved by `p` = (u₁, v₁, θ₁, u₂, v₂, θ₂).
pub(crate) fn force_and_tangent(
    x1: &Vector3<f64>,
    x2: &Vector3<f64>,
    p: &Vector6,
    natural: &Matrix3<f64>,
) -> (Vector6, Matrix6, f64) {
    let (dx0, dy0) = (x2.x - x1.x, x2.y - x1.y);
    let reference = dx0.hypot(dy0);
    let (c0, s0) = (dx0 / reference, dy0 / reference);
    let (dx, dy) = (dx0 + p[3] - p[0], dy0 + p[4] - p[1]);
    let length = dx.hypot(dy);
    let (c, s) = (dx / length, dy / length);
    // The rigid rotation α, taken within π of node 1's rotation: rotations add up over the
    // elements from a support, so each element's α continues its neighbour's and the end
    // rotations relative to the chord stay small (a 2π jump is not free of energy).
    let chord = (s * c0 - c * s0).atan2(c * c0 + s * s0);
    let turns = ((p[2] - chord) / std::f64::consts::TAU).round();
    let rigid = chord + std::f64::consts::TAU * turns;
    // ℓ − L without cancellation.
    let extension = (length * length - reference * reference) / (length + reference);
    let deformation = Vector3::new(extension, p[2] - rigid, p[5] - rigid);
    let q = natural * deformation;
    let r = Vector6::from_column_slice(&[-c, -s, 0.0, c, s, 0.0]);
    let z = Vector6::from_column_slice(&[s, -c, 0.0, -s, c, 0.0]);
    let mut b = SMatrix::<f64, 3, 6>::zeros();
    b.set_row(0, &r.transpose());
    for (row, dof) in [(1, 2), (2, 5)] {
        b.set_row(row, &(-z / length).transpose());
        b[(row, dof)] += 1.0;
    }
    let force = b.transpose() * q;
    let tangent = b.transpose() * natural * b
        + z * z.transpose() * (q[0] / length)
        + (r * z.transpose() + z * r.transpose()) * ((q[1] + q[2]) / (length * length));
    let energy = 0.5 * deformation.dot(&q);
    (force, tangent, energy)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup(angle: f64) -> (Element, Matrix3<f64>, Matrix6, Vector3<f64>, Vector3<f64>) {
        let material = Material {
            density: 7850.0,
            young: 2.1e11,
            poisson: 0.3,
        };
        let section = SectionProperties::rectangle(0.05, 1.0, 5.0 / 6.0, false, 0.3);
        let options = ElementOptions {
            macneal: false,
            shear_rigid: false,
            lumped_mass: false,
        };
        let t = Vector3::new(angle.cos(), angle.sin(), 0.0);
        let e2 = Vector3::z().cross(&t);
        let element = Element {
            nodes: [0, 1],
            length: 0.1,
            frame: Matrix3::from_rows(&[t.transpose(), e2.transpose(), Vector3::z().transpose()]),
            beam: 0,
        };
        let natural = natural_stiffness(&element, &section, &material, options);
        let k12 = element.stiffness(&section, &material, options);
        let index = [0, 1, 5, 6, 7, 11];
        let linear = Matrix6::from_fn(|i, j| k12[(index[i], index[j])]);
        let x1 = Vector3::new(0.3, -0.2, 0.0);
        (element, natural, linear, x1, x1 + t * 0.1)
    }

    #[test]
    fn small_motions_give_the_linear_element() {
        let (_, natural, linear, x1, x2) = setup(0.7);
        let p = Vector6::from_column_slice(&[1.0, -2.0, 0.5, -0.3, 1.5, -1.0]) * 1e-9;
        let (force, _, _) = force_and_tangent(&x1, &x2, &p, &natural);
        let expected = linear * p;
        assert!((force - expected).norm() < 1e-6 * expected.norm());
        let (_, at_rest, _) = force_and_tangent(&x1, &x2, &Vector6::zeros(), &natural);
        assert!((at_rest - linear).norm() < 1e-9 * linear.norm());
    }

    #[test]
    fn a_rigid_rotation_of_any_size_is_free_of_force() {
        let (_, natural, linear, x1, x2) = setup(-0.4);
        for angle in [0.3, 1.5, 3.0, -2.5] {
            // Rotate the element about node 1 by `angle`, ends rotating with it.
            let (c, s) = (f64::cos(angle), f64::sin(angle));
            let d = x2 - x1;
            let moved = Vector3::new(c * d.x - s * d.y, s * d.x + c * d.y, 0.0);
            let p =
                Vector6::from_column_slice(&[0.0, 0.0, angle, moved.x - d.x, moved.y - d.y, angle]);
            let (force, _, energy) = force_and_tangent(&x1, &x2, &p, &natural);
            assert!(force.norm() < 1e-12 * linear.norm(), "{angle}: {force}");
            assert!(energy.abs() < 1e-12, "{angle}: {energy}");
        }
    }

    #[test]
    fn the_tangent_is_the_derivative_of_the_force() {
        let (_, natural, _, x1, x2) = setup(0.2);
        let p = Vector6::from_column_slice(&[0.01, -0.02, 0.4, -0.03, 0.05, 1.1]);
        let (_, tangent, _) = force_and_tangent(&x1, &x2, &p, &natural);
        let h = 1e-7;
        for j in 0..6 {
            let mut plus = p;
            let mut minus = p;
            plus[j] += h;
            minus[j] -= h;
            let difference = (force_and_tangent(&x1, &x2, &plus, &natural).0
                - force_and_tangent(&x1, &x2, &minus, &natural).0)
                / (2.0 * h);
            let column = tangent.column(j);
            assert!(
                (difference - column).norm() < 1e-5 * tangent.norm(),
                "column {j}: {difference} against {column}"
            );
        }
        assert!((tangent - tangent.transpose()).norm() < 1e-9 * tangent.norm());
    }
}
