//! The spatial dimension as a const generic `D ∈ {2, 3}`.
//!
//! Every kernel of the crate is written once, in 3D: a 2D model is the 3D model restricted
//! to the plane z = 0, whose node keeps the three components (u_x, u_y, θ_z) of the six
//! (u_x, u_y, u_z, θ_x, θ_y, θ_z). For a beam in the xy plane with the principal axes n
//! (in-plane) and z, the planar and out-of-plane responses decouple, so dropping the
//! out-of-plane rows and columns of the 3D element gives exactly the 2D element.

use nalgebra::Vector3;

/// Degrees of freedom of a node: 3 in 2D (u_x, u_y, θ_z), 6 in 3D.
pub const fn node_dofs(dimension: usize) -> usize {
    if dimension == 2 { 3 } else { 6 }
}

/// Components of a moment or rotation: 1 in 2D (about z), 3 in 3D.
pub const fn rotation_components(dimension: usize) -> usize {
    if dimension == 2 { 1 } else { 3 }
}

/// Which of the six 3D node components (u_x, u_y, u_z, θ_x, θ_y, θ_z) a node of a
/// `dimension`-D model keeps, in its own order.
pub const fn active_components(dimension: usize) -> &'static [usize] {
    if dimension == 2 {
        &[0, 1, 5]
    } else {
        &[0, 1, 2, 3, 4, 5]
    }
}

/// Compile-time guard: instantiate with `let () = Dimension::<D>::CHECK;`.
#[derive(Debug)]
pub(crate) struct Dimension<const D: usize>;

impl<const D: usize> Dimension<D> {
    pub(crate) const CHECK: () = assert!(D == 2 || D == 3, "the dimension must be 2 or 3");
}

/// A point or vector of `D` components embedded in 3D (z = 0 in 2D).
pub(crate) fn embed<const D: usize>(components: &[f64]) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    for (target, value) in v.iter_mut().zip(components.iter().take(D)) {
        *target = *value;
    }
    v
}

/// A rotation or moment of [`rotation_components`] components embedded in 3D (about z in 2D).
pub(crate) fn embed_rotation<const D: usize>(components: &[f64]) -> Vector3<f64> {
    if D == 2 {
        Vector3::new(0.0, 0.0, components[0])
    } else {
        Vector3::new(components[0], components[1], components[2])
    }
}

/// Translation and rotation of one node, read from its `node_dofs(D)` entries.
#[inline]
pub(crate) fn node_values<const D: usize>(dofs: &[f64]) -> (Vector3<f64>, Vector3<f64>) {
    let mut six = [0.0; 6];
    for (local, &global) in active_components(D).iter().enumerate() {
        six[global] = dofs[local];
    }
    (
        Vector3::new(six[0], six[1], six[2]),
        Vector3::new(six[3], six[4], six[5]),
    )
}

/// Adds a force and a moment (3D vectors) to one node's `node_dofs(D)` entries; the
/// out-of-plane parts are dropped in 2D.
#[inline]
pub(crate) fn add_node_values<const D: usize>(
    dofs: &mut [f64],
    force: &Vector3<f64>,
    moment: &Vector3<f64>,
) {
    let six = [force.x, force.y, force.z, moment.x, moment.y, moment.z];
    for (local, &global) in active_components(D).iter().enumerate() {
        dofs[local] += six[global];
    }
}

/// Writes the first `D` components of `v` into `out`.
#[inline]
pub(crate) fn write_vector<const D: usize>(v: &Vector3<f64>, out: &mut [f64]) {
    out[..D].copy_from_slice(&v.as_slice()[..D]);
}

/// The rotation matrix of the rotation vector θ (Rodrigues); in 2D θ = θ_z ẑ gives the
/// planar rotation by θ_z.
#[inline]
pub(crate) fn rotate(theta: &Vector3<f64>, r: &Vector3<f64>) -> Vector3<f64> {
    let angle = theta.norm();
    if angle < 1e-8 {
        // Second-order series; the remainder O(|θ|³ |r|) is below round-off here.
        let c = theta.cross(r);
        return r + c + 0.5 * theta.cross(&c);
    }
    let axis = theta / angle;
    let (sin, cos) = angle.sin_cos();
    r * cos + axis.cross(r) * sin + axis * (axis.dot(r) * (1.0 - cos))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_of_a_quarter_turn_about_z_maps_x_to_y() {
        let r = rotate(
            &Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2),
            &Vector3::x(),
        );
        assert!((r - Vector3::y()).norm() < 1e-15);
        let back = rotate(&Vector3::new(0.0, 0.0, -std::f64::consts::FRAC_PI_2), &r);
        assert!((back - Vector3::x()).norm() < 1e-15);
    }

    #[test]
    fn small_angle_series_agrees_with_rodrigues() {
        let r = Vector3::new(0.3, -0.7, 0.2);
        let axis = Vector3::new(1.0, 2.0, -0.5).normalize();
        let angle: f64 = 0.9e-8;
        let (sin, cos) = angle.sin_cos();
        let exact = r * cos + axis.cross(&r) * sin + axis * (axis.dot(&r) * (1.0 - cos));
        assert!((rotate(&(axis * angle), &r) - exact).norm() < 4.0 * f64::EPSILON * r.norm());
    }

    #[test]
    fn node_values_round_trip_in_2d_and_3d() {
        let (u, t) = node_values::<2>(&[1.0, 2.0, 3.0]);
        assert_eq!(
            (u, t),
            (Vector3::new(1.0, 2.0, 0.0), Vector3::new(0.0, 0.0, 3.0))
        );
        let mut dofs = [0.0; 6];
        add_node_values::<3>(
            &mut dofs,
            &Vector3::new(1.0, 2.0, 3.0),
            &Vector3::new(4.0, 5.0, 6.0),
        );
        assert_eq!(dofs, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }
}
