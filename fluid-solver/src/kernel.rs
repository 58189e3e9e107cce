//! Smoothing kernels W(r, h) with support 2h, normalised in 2D and 3D.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Kernel shape (mirrors the scene's `fluid.kernel`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum KernelShape {
    /// Wendland C2: W = σ (1 − q/2)⁴ (1 + 2q), q = r/h < 2.
    WendlandC2,
    /// Cubic B-spline: W = σ (1 − 1.5q² + 0.75q³) for q < 1, σ ¼ (2 − q)³ for q < 2.
    CubicSpline,
}

impl From<protocol::scene::fluid::KernelKind> for KernelShape {
    fn from(kind: protocol::scene::fluid::KernelKind) -> Self {
        match kind {
            protocol::scene::fluid::KernelKind::WendlandC2 => Self::WendlandC2,
            protocol::scene::fluid::KernelKind::CubicSpline => Self::CubicSpline,
        }
    }
}

/// A kernel of a given shape, smoothing length and dimension.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Kernel {
    /// Kernel shape.
    pub shape: KernelShape,
    /// Smoothing length h (m); the support radius is 2h.
    pub smoothing_length: f64,
    /// Normalisation σ (1/m^D) so that ∫ W dV = 1.
    normalisation: f64,
}

impl Kernel {
    /// A kernel for dimension 2 or 3.
    pub fn new(shape: KernelShape, smoothing_length: f64, dimension: usize) -> Self {
        let h = smoothing_length;
        let hd = h.powi(dimension as i32);
        let normalisation = match (shape, dimension) {
            (KernelShape::WendlandC2, 2) => 7.0 / (4.0 * PI * hd),
            (KernelShape::WendlandC2, _) => 21.0 / (16.0 * PI * hd),
            (KernelShape::CubicSpline, 2) => 10.0 / (7.0 * PI * hd),
            (KernelShape::CubicSpline, _) => 1.0 / (PI * hd),
        };
        Self {
            shape,
            smoothing_length,
            normalisation,
        }
    }

    /// Support radius 2h (m).
    pub fn support_radius(&self) -> f64 {
        2.0 * self.smoothing_length
    }

    /// W(r) (1/m^D).
    pub fn value(&self, r: f64) -> f64 {
        let (h, sigma) = (self.smoothing_length, self.normalisation);
        match self.shape {
            KernelShape::WendlandC2 => wendland_value(r / h, sigma),
            KernelShape::CubicSpline => cubic_value(r / h, sigma),
        }
    }

    /// Replaces every squared length r² in `values` by [`Kernel::value`]`(r)` with r = √r²
    /// (the same operations as the square root and `value` on each, so the same bits; the
    /// shape is chosen once for all of them, and the loop runs on the vector units).
    pub fn values_at_squared(&self, values: &mut [f64]) {
        let (h, sigma) = (self.smoothing_length, self.normalisation);
        match self.shape {
            KernelShape::WendlandC2 => values
                .iter_mut()
                .for_each(|v| *v = wendland_value(v.sqrt() / h, sigma)),
            KernelShape::CubicSpline => values
                .iter_mut()
                .for_each(|v| *v = cubic_value(v.sqrt() / h, sigma)),
        }
    }

    /// The number density Σ_j V_j W(|x_i − x_j|) (self included) of a particle inside a full
    /// square or cubic lattice of `spacing` d with V = d^D: the rest value of the kernel
    /// summation for particles seeded on the lattice (close to 1, not exactly).
    pub fn lattice_sum(&self, spacing: f64, dimension: usize) -> f64 {
        let reach = (self.support_radius() / spacing).ceil() as i64;
        let volume = spacing.powi(dimension as i32);
        let range = -reach..=reach;
        let mut sum = 0.0;
        for i in range.clone() {
            for j in range.clone() {
                let layers = if dimension == 3 { range.clone() } else { 0..=0 };
                for k in layers {
                    let r = spacing * ((i * i + j * j + k * k) as f64).sqrt();
                    sum += volume * self.value(r);
                }
            }
        }
        sum
    }

    /// F(r) = W′(r) / r (1/m^(D+2)), so that ∇ᵢWᵢⱼ = F (xᵢ − xⱼ). F ≤ 0 and finite at r = 0.
    pub fn gradient_factor(&self, r: f64) -> f64 {
        let h = self.smoothing_length;
        let s = self.normalisation / (h * h);
        match self.shape {
            KernelShape::WendlandC2 => wendland_factor(r / h, s),
            KernelShape::CubicSpline => cubic_factor(r / h, s),
        }
    }

    /// Replaces every length r in `values` by [`Kernel::gradient_factor`]`(r)` (the same
    /// operations on each, so the same bits; the shape is chosen once for all of them, and
    /// the loop runs on the vector units).
    pub fn gradient_factors(&self, values: &mut [f64]) {
        let h = self.smoothing_length;
        let s = self.normalisation / (h * h);
        match self.shape {
            KernelShape::WendlandC2 => values
                .iter_mut()
                .for_each(|v| *v = wendland_factor(*v / h, s)),
            KernelShape::CubicSpline => {
                values.iter_mut().for_each(|v| *v = cubic_factor(*v / h, s))
            }
        }
    }
}

/// W of the Wendland C2 kernel at q = r/h.
#[inline(always)]
fn wendland_value(q: f64, sigma: f64) -> f64 {
    if q >= 2.0 {
        0.0
    } else {
        sigma * ((1.0 - 0.5 * q).powi(4) * (1.0 + 2.0 * q))
    }
}

/// W of the cubic spline at q = r/h.
#[inline(always)]
fn cubic_value(q: f64, sigma: f64) -> f64 {
    if q >= 2.0 {
        0.0
    } else if q < 1.0 {
        sigma * (1.0 - 1.5 * q * q + 0.75 * q * q * q)
    } else {
        sigma * (0.25 * (2.0 - q).powi(3))
    }
}

/// F of the Wendland C2 kernel at q = r/h, with s = σ/h².
#[inline(always)]
fn wendland_factor(q: f64, s: f64) -> f64 {
    if q >= 2.0 {
        0.0
    } else {
        -5.0 * s * (1.0 - 0.5 * q).powi(3)
    }
}

/// F of the cubic spline at q = r/h, with s = σ/h².
#[inline(always)]
fn cubic_factor(q: f64, s: f64) -> f64 {
    if q >= 2.0 {
        0.0
    } else if q < 1.0 {
        s * (-3.0 + 2.25 * q)
    } else {
        -0.75 * s * (2.0 - q).powi(2) / q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector loop gives each factor bit for bit as the scalar one does, on both sides
    /// of q = 1 and beyond the support, for both shapes.
    #[test]
    fn factors_in_one_loop_equal_single_factors_bit_for_bit() {
        for shape in [KernelShape::WendlandC2, KernelShape::CubicSpline] {
            let kernel = Kernel::new(shape, 0.013, 2);
            let lengths: Vec<f64> = (0..1000).map(|k| 3e-5 * k as f64 + 1e-7).collect();
            let mut factors = lengths.clone();
            kernel.gradient_factors(&mut factors);
            for (r, f) in lengths.iter().zip(&factors) {
                assert_eq!(
                    f.to_bits(),
                    kernel.gradient_factor(*r).to_bits(),
                    "{shape:?} r = {r}"
                );
            }
        }
    }

    /// The same for the values at squared lengths.
    #[test]
    fn values_in_one_loop_equal_single_values_bit_for_bit() {
        for shape in [KernelShape::WendlandC2, KernelShape::CubicSpline] {
            let kernel = Kernel::new(shape, 0.013, 3);
            let lengths: Vec<f64> = (0..1000).map(|k| 3e-5 * k as f64 + 1e-7).collect();
            let mut values: Vec<f64> = lengths.iter().map(|r| r * r).collect();
            kernel.values_at_squared(&mut values);
            for (r, w) in lengths.iter().zip(&values) {
                let expected = kernel.value((r * r).sqrt());
                assert_eq!(w.to_bits(), expected.to_bits(), "{shape:?} r = {r}");
            }
        }
    }

    /// ∫ W dV = 1 and the derivative matches a finite difference, for both shapes in 2D and 3D.
    #[test]
    fn kernels_are_normalised_and_consistent() {
        for shape in [KernelShape::WendlandC2, KernelShape::CubicSpline] {
            for dimension in [2usize, 3] {
                let kernel = Kernel::new(shape, 0.7, dimension);
                let n = 20_000;
                let dr = kernel.support_radius() / n as f64;
                let mut integral = 0.0;
                for k in 0..n {
                    let r = (k as f64 + 0.5) * dr;
                    let shell = if dimension == 2 {
                        2.0 * PI * r
                    } else {
                        4.0 * PI * r * r
                    };
                    integral += kernel.value(r) * shell * dr;
                }
                assert!(
                    (integral - 1.0).abs() < 1e-6,
                    "{shape:?} {dimension}D: ∫W = {integral}"
                );
                for r in [0.1, 0.5, 0.9, 1.1, 1.3] {
                    let e = 1e-6;
                    let derivative = (kernel.value(r + e) - kernel.value(r - e)) / (2.0 * e);
                    let f = kernel.gradient_factor(r) * r;
                    assert!(
                        (derivative - f).abs() < 1e-6 * kernel.value(0.0),
                        "{shape:?} r = {r}"
                    );
                }
            }
        }
    }
}
