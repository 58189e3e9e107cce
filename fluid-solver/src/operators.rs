//! SPH(2) operators as per-pair weights, assembled once per step and reused by every stage.
//!
//! For particle i with neighbours j (r_ij = x_j − x_i, φ_ij = φ_j − φ_i, w_ij = V_j |W′(r)/r|)
//! the unknowns are the gradient and the upper triangle of the Hessian,
//! D_i = [∇φ, H_ab (a ≤ b)] (2D: 5, 3D: 9), with test vectors and monomials in s = r/h:
//!
//! ψ_ij = [s, (s ⊗ s)/|s|² (a ≤ b)],  P_ij = [s, ½ s_a² (a = b), s_a s_b (a < b)],
//! M_i = Σ_j w_ij ψ_ij P_ijᵀ,  M_i D̂_i = Σ_j w_ij ψ_ij φ_ij,
//!
//! where D̂ holds h ∇φ and h² H. The result is exact for every quadratic field on any
//! neighbourhood where M_i is invertible; the gradient is then second-order accurate and
//! the Laplacian (trace of H) exact for quadratics (physics notes §4). Written as weights:
//! ⟨∇φ⟩_i = Σ_j g_ij φ_ij and ⟨∇²φ⟩_i = Σ_j a_ij φ_ij.
//!
//! Where M_i is ill-conditioned (reciprocal condition number below a floor, e.g. few or
//! one-sided neighbours) the particle falls back to the first-order corrected gradient
//! g_ij = L_i⁻¹ w_ij r_ij, L_i = Σ_j w_ij r_ij ⊗ r_ij, and a normalised Morris Laplacian with
//! its first-order error removed, which is exact for linear fields and for |x|².

use crate::kernel::Kernel;
use crate::neighbours::Neighbours;
use crate::particles::Particles;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Largest number of SPH(2) unknowns (3D: 3 + 6).
const MAX_UNKNOWNS: usize = 9;

/// Number of SPH(2) unknowns in dimension `d`: gradient plus Hessian upper triangle.
pub const fn unknowns(d: usize) -> usize {
    d + d * (d + 1) / 2
}

/// Which operator a particle uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Order {
    /// SPH(2): exact for quadratics.
    Second,
    /// The first-order corrected fallback.
    First,
    /// No usable neighbourhood (isolated particle or row not requested): all weights zero.
    None,
}

/// Operator weights on the pairs of a [`Neighbours`] list.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Operators<const D: usize> {
    /// Gradient weights g_ij (1/m), `pairs × D`.
    pub gradient: Vec<f64>,
    /// Laplacian weights a_ij (1/m²), `pairs`.
    pub laplacian: Vec<f64>,
    /// Operator used by every particle.
    pub order: Vec<Order>,
    /// First particle with weights (0 unless built by [`Operators::build_range`]).
    #[serde(default)]
    pub first_row: usize,
    /// Pair index of `gradient[0]` and `laplacian[0]`.
    #[serde(default)]
    pub first_pair: usize,
}

/// Inputs shared by every operator build.
#[derive(Debug, Clone, Copy)]
pub struct Stencil<'a, const D: usize> {
    /// The particle set.
    pub particles: &'a Particles<D>,
    /// Its neighbour lists.
    pub neighbours: &'a Neighbours,
    /// The smoothing kernel.
    pub kernel: &'a Kernel,
}

impl<const D: usize> Operators<D> {
    /// Builds weights for every particle up to the order `row(i)` asks for
    /// ([`Order::Second`]: SPH(2), falling back to first order where ill-conditioned;
    /// [`Order::First`]: first order only; [`Order::None`]: no weights), using only the
    /// neighbours `j` with `pair(i, j)` (excluded pairs get zero weights).
    pub fn build(
        stencil: Stencil<'_, D>,
        conditioning_floor: f64,
        row: impl Fn(usize) -> Order + Sync,
        pair: impl Fn(usize, usize) -> bool + Sync,
    ) -> Self {
        let n = stencil.particles.len();
        Self::build_range(stencil, conditioning_floor, 0..n, row, pair)
    }

    /// [`Operators::build`] for the particles in `rows` only (their pairs are contiguous):
    /// [`Operators::g`], [`Operators::a`] and [`Operators::order_of`] take global indices.
    pub fn build_range(
        stencil: Stencil<'_, D>,
        conditioning_floor: f64,
        rows: std::ops::Range<usize>,
        row: impl Fn(usize) -> Order + Sync,
        pair: impl Fn(usize, usize) -> bool + Sync,
    ) -> Self {
        const CHUNK: usize = 1024;
        let (first, end) = (rows.start, rows.end);
        let offsets = &stencil.neighbours.offsets;
        let pairs = offsets[end] - offsets[first];
        let mut all = Self {
            gradient: crate::allocator::zeroed(pairs * D),
            laplacian: crate::allocator::zeroed(pairs),
            order: vec![Order::None; end - first],
            first_row: first,
            first_pair: offsets[first],
        };
        // Chunks of rows with their stretches of the output, filled in parallel in place.
        let mut chunks = Vec::with_capacity((end - first).div_ceil(CHUNK));
        let (mut gradient, mut laplacian, mut order) = (
            &mut all.gradient[..],
            &mut all.laplacian[..],
            &mut all.order[..],
        );
        for start in (first..end).step_by(CHUNK) {
            let range = start..(start + CHUNK).min(end);
            let count = offsets[range.end] - offsets[range.start];
            let (g, g_rest) = std::mem::take(&mut gradient).split_at_mut(count * D);
            let (l, l_rest) = std::mem::take(&mut laplacian).split_at_mut(count);
            let (o, o_rest) = std::mem::take(&mut order).split_at_mut(range.len());
            (gradient, laplacian, order) = (g_rest, l_rest, o_rest);
            chunks.push((range, g, l, o));
        }
        chunks.into_par_iter().for_each(|(range, g, l, o)| {
            let base = offsets[range.start];
            let mut scratch = Vec::new();
            for (i, order) in range.zip(o) {
                let wanted = row(i);
                if wanted == Order::None {
                    continue; // its weights stay zero
                }
                let floor = if wanted == Order::Second {
                    conditioning_floor
                } else {
                    f64::INFINITY // no conditioning passes: first order
                };
                let pairs = offsets[i] - base..offsets[i + 1] - base;
                let out = Weights {
                    gradient: &mut g[pairs.start * D..pairs.end * D],
                    laplacian: &mut l[pairs],
                };
                *order = particle_weights(stencil, i, floor, &pair, out, &mut scratch);
            }
        });
        all
    }

    /// Gradient weight vector of pair `k`.
    #[inline]
    pub fn g(&self, k: usize) -> [f64; D] {
        let k = k - self.first_pair;
        std::array::from_fn(|a| self.gradient[k * D + a])
    }

    /// Laplacian weight of pair `k`.
    #[inline]
    pub fn a(&self, k: usize) -> f64 {
        self.laplacian[k - self.first_pair]
    }

    /// Operator used by particle `i`.
    #[inline]
    pub fn order_of(&self, i: usize) -> Order {
        self.order[i - self.first_row]
    }

    /// ⟨∇φ⟩_i = Σ_j g_ij φ_ij, with the difference φ_ij = φ_j − φ_i given by `difference(j)`
    /// for every neighbour j (the boundary conditions live in that closure).
    #[inline]
    pub fn gradient(
        &self,
        neighbours: &Neighbours,
        i: usize,
        difference: impl Fn(usize) -> f64,
    ) -> [f64; D] {
        let mut out = [0.0; D];
        for (k, j) in neighbours.pairs(i) {
            let phi = difference(j);
            let g = self.g(k);
            for a in 0..D {
                out[a] += g[a] * phi;
            }
        }
        out
    }

    /// ⟨∇·u⟩_i = Σ_j g_ij · u_ij, with u_ij = u_j − u_i given by `difference(j)`.
    #[inline]
    pub fn divergence(
        &self,
        neighbours: &Neighbours,
        i: usize,
        difference: impl Fn(usize) -> [f64; D],
    ) -> f64 {
        let mut out = 0.0;
        for (k, j) in neighbours.pairs(i) {
            let u = difference(j);
            let g = self.g(k);
            for a in 0..D {
                out += g[a] * u[a];
            }
        }
        out
    }

    /// ⟨∇²φ⟩_i = Σ_j a_ij φ_ij, with φ_ij given by `difference(j)`.
    #[inline]
    pub fn laplacian(
        &self,
        neighbours: &Neighbours,
        i: usize,
        difference: impl Fn(usize) -> f64,
    ) -> f64 {
        neighbours
            .pairs(i)
            .map(|(k, j)| self.a(k) * difference(j))
            .sum()
    }

    /// ⟨∇²u⟩_i for a vector field, component by component, with u_ij from `difference(j)`.
    #[inline]
    pub fn vector_laplacian(
        &self,
        neighbours: &Neighbours,
        i: usize,
        difference: impl Fn(usize) -> [f64; D],
    ) -> [f64; D] {
        let mut out = [0.0; D];
        for (k, j) in neighbours.pairs(i) {
            let u = difference(j);
            let a = self.a(k);
            for c in 0..D {
                out[c] += a * u[c];
            }
        }
        out
    }

    /// ⟨∇φ⟩_i for a scalar field given on every particle.
    pub fn gradient_of(&self, neighbours: &Neighbours, i: usize, field: &[f64]) -> [f64; D] {
        self.gradient(neighbours, i, |j| field[j] - field[i])
    }

    /// ⟨∇²φ⟩_i for a scalar field given on every particle.
    pub fn laplacian_of(&self, neighbours: &Neighbours, i: usize, field: &[f64]) -> f64 {
        self.laplacian(neighbours, i, |j| field[j] - field[i])
    }
}

/// The naive (Morris et al. 1997) Laplacian ⟨∇²φ⟩_i = Σ_j 2 V_j |W′/r| φ_ij, kept for
/// comparison only: it is inconsistent on disordered particles (its error grows as d → 0).
pub fn naive_laplacian<const D: usize>(stencil: Stencil<'_, D>, i: usize, field: &[f64]) -> f64 {
    let xi = stencil.particles.x(i);
    stencil
        .neighbours
        .of(i)
        .iter()
        .map(|&j| {
            let j = j as usize;
            let r = distance(&xi, &stencil.particles.x(j));
            -2.0 * stencil.particles.volume[j]
                * stencil.kernel.gradient_factor(r)
                * (field[j] - field[i])
        })
        .sum()
}

/// Euclidean distance.
#[inline]
pub fn distance<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
    (0..D)
        .map(|k| (b[k] - a[k]) * (b[k] - a[k]))
        .sum::<f64>()
        .sqrt()
}

/// Test vector ψ and monomials P of one pair in scaled coordinates `s`.
#[inline]
fn basis<const D: usize>(s: &[f64; D]) -> ([f64; MAX_UNKNOWNS], [f64; MAX_UNKNOWNS]) {
    let mut psi = [0.0; MAX_UNKNOWNS];
    let mut p = [0.0; MAX_UNKNOWNS];
    let s2: f64 = s.iter().map(|v| v * v).sum();
    let mut k = 0;
    for a in 0..D {
        psi[k] = s[a];
        p[k] = s[a];
        k += 1;
    }
    for a in 0..D {
        for b in a..D {
            psi[k] = s[a] * s[b] / s2;
            p[k] = if a == b {
                0.5 * s[a] * s[a]
            } else {
                s[a] * s[b]
            };
            k += 1;
        }
    }
    (psi, p)
}

/// Whether unknown `k` (after the gradient) is a diagonal Hessian entry.
fn diagonal_entries<const D: usize>() -> [bool; MAX_UNKNOWNS] {
    let mut diagonal = [false; MAX_UNKNOWNS];
    let mut k = D;
    for a in 0..D {
        for b in a..D {
            diagonal[k] = a == b;
            k += 1;
        }
    }
    diagonal
}

/// Inverts the leading `n × n` block by Gauss–Jordan elimination with partial pivoting;
/// returns the inverse and the reciprocal 1-norm condition number, or `None` if singular.
/// `n` is one of the operators' sizes (D or D + D(D+1)/2 for D = 2, 3); each gets its own
/// fixed-size copy of the elimination, with the same operations in the same order.
fn invert(
    m: &[[f64; MAX_UNKNOWNS]; MAX_UNKNOWNS],
    n: usize,
) -> Option<([[f64; MAX_UNKNOWNS]; MAX_UNKNOWNS], f64)> {
    match n {
        2 => invert_fixed::<2>(m),
        3 => invert_fixed::<3>(m),
        5 => invert_fixed::<5>(m),
        9 => invert_fixed::<9>(m),
        _ => unreachable!("no operator has {n} unknowns"),
    }
}

/// [`invert`] of the leading `N × N` block.
#[inline]
fn invert_fixed<const N: usize>(
    m: &[[f64; MAX_UNKNOWNS]; MAX_UNKNOWNS],
) -> Option<([[f64; MAX_UNKNOWNS]; MAX_UNKNOWNS], f64)> {
    let norm = |a: &[[f64; N]; N]| {
        (0..N)
            .map(|c| (0..N).map(|r| a[r][c].abs()).sum::<f64>())
            .fold(0.0, f64::max)
    };
    let mut a: [[f64; N]; N] = std::array::from_fn(|r| std::array::from_fn(|c| m[r][c]));
    let scale = norm(&a);
    if scale <= 0.0 || !scale.is_finite() {
        return None;
    }
    let mut inv: [[f64; N]; N] =
        std::array::from_fn(|r| std::array::from_fn(|c| if r == c { 1.0 } else { 0.0 }));
    for c in 0..N {
        let pivot = (c..N).max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs()))?;
        if a[pivot][c].abs() <= 1e-14 * scale {
            return None;
        }
        a.swap(c, pivot);
        inv.swap(c, pivot);
        let d = 1.0 / a[c][c];
        for k in 0..N {
            a[c][k] *= d;
            inv[c][k] *= d;
        }
        let (pivot_a, pivot_inv) = (a[c], inv[c]);
        for r in 0..N {
            if r != c && a[r][c] != 0.0 {
                let f = a[r][c];
                for k in 0..N {
                    a[r][k] -= f * pivot_a[k];
                    inv[r][k] -= f * pivot_inv[k];
                }
            }
        }
    }
    let reciprocal_condition = 1.0 / (scale * norm(&inv));
    let mut out = [[0.0; MAX_UNKNOWNS]; MAX_UNKNOWNS];
    for (row, inverse) in out.iter_mut().zip(&inv) {
        row[..N].copy_from_slice(inverse);
    }
    Some((out, reciprocal_condition))
}

/// One neighbour of the particle whose weights are being built: offset r_ij, weight w_ij
/// (0 if the pair is excluded) and, for SPH(2), the test vector ψ_ij.
#[derive(Clone, Copy)]
struct Neighbour<const D: usize> {
    r: [f64; D],
    w: f64,
    psi: [f64; MAX_UNKNOWNS],
}

/// The weights of one particle's pairs, zero on entry.
struct Weights<'a> {
    /// g_ij, `pairs × D`.
    gradient: &'a mut [f64],
    /// a_ij, `pairs`.
    laplacian: &'a mut [f64],
}

/// Writes the weights of particle `i` to `out` (zero on entry) and returns the operator
/// order used.
fn particle_weights<const D: usize>(
    stencil: Stencil<'_, D>,
    i: usize,
    conditioning_floor: f64,
    pair: &impl Fn(usize, usize) -> bool,
    out: Weights<'_>,
    scratch: &mut Vec<Neighbour<D>>,
) -> Order {
    let n = unknowns(D);
    let particles = stencil.particles;
    let h = stencil.kernel.smoothing_length;
    let xi = particles.x(i);
    let neighbours = stencil.neighbours.of(i);
    // F of each pair, measured once for the step's positions where the list has it.
    let measured = stencil.neighbours.factors(i);
    let second = conditioning_floor.is_finite();
    // One pass over the neighbours: offset, weight, and for SPH(2) the pair's column of
    // the moment matrix M_i = Σ_j w_ij ψ_ij P_ijᵀ.
    let mut m = [[0.0; MAX_UNKNOWNS]; MAX_UNKNOWNS];
    let mut used = 0;
    scratch.clear();
    for (k, &j) in neighbours.iter().enumerate() {
        let j = j as usize;
        let xj = particles.x(j);
        let r: [f64; D] = std::array::from_fn(|a| xj[a] - xi[a]);
        let mut entry = Neighbour {
            r,
            w: 0.0,
            psi: [0.0; MAX_UNKNOWNS],
        };
        if pair(i, j) {
            let factor = match measured {
                Some(factors) => factors[k],
                None => {
                    let length = r.iter().map(|v| v * v).sum::<f64>().sqrt();
                    stencil.kernel.gradient_factor(length)
                }
            };
            entry.w = -particles.volume[j] * factor;
        }
        if entry.w > 0.0 {
            used += 1;
            if second {
                let s: [f64; D] = std::array::from_fn(|a| r[a] / h);
                let (psi, p) = basis(&s);
                for (row, &psi_k) in m.iter_mut().zip(&psi).take(n) {
                    let wp = entry.w * psi_k;
                    for (value, &p_l) in row.iter_mut().zip(&p).take(n) {
                        *value += wp * p_l;
                    }
                }
                entry.psi = psi;
            }
        }
        scratch.push(entry);
    }
    let geometry = &*scratch;
    if second
        && used >= n
        && let Some((inverse, rcond)) = invert(&m, n)
        && rcond >= conditioning_floor
    {
        // D̂ = M⁻¹ Σ_j w_ij ψ_ij φ_ij holds h ∇φ and h² H: the gradient weights are the
        // first D rows of M⁻¹ applied to w ψ, over h; the Laplacian's the sum of the
        // diagonal Hessian rows, over h² (mixed derivatives enter no operator).
        let diagonal = diagonal_entries::<D>();
        let gradient_rows: [[f64; MAX_UNKNOWNS]; D] =
            std::array::from_fn(|a| std::array::from_fn(|l| inverse[a][l] / h));
        let mut laplacian_row = [0.0; MAX_UNKNOWNS];
        for (k, row) in inverse.iter().enumerate().take(n).skip(D) {
            if diagonal[k] {
                for (sum, value) in laplacian_row.iter_mut().zip(row).take(n) {
                    *sum += value / (h * h);
                }
            }
        }
        let apply = |row: &[f64; MAX_UNKNOWNS], psi: &[f64; MAX_UNKNOWNS]| -> f64 {
            (0..n).map(|l| row[l] * psi[l]).sum()
        };
        let rows = out
            .gradient
            .chunks_exact_mut(D)
            .zip(out.laplacian.iter_mut());
        for (entry, (g, a)) in geometry.iter().zip(rows) {
            if entry.w <= 0.0 {
                continue; // zero weights
            }
            for (value, row) in g.iter_mut().zip(&gradient_rows) {
                *value = entry.w * apply(row, &entry.psi);
            }
            *a = entry.w * apply(&laplacian_row, &entry.psi);
        }
        return Order::Second;
    }
    // First-order corrected fallback.
    let mut l = [[0.0; MAX_UNKNOWNS]; MAX_UNKNOWNS];
    let mut second_moment = 0.0;
    for &Neighbour { r, w, .. } in geometry {
        for a in 0..D {
            for b in 0..D {
                l[a][b] += w * r[a] * r[b];
            }
        }
        second_moment += w * r.iter().map(|v| v * v).sum::<f64>();
    }
    let Some((inverse, _)) = invert(&l, D).filter(|_| used >= D) else {
        return Order::None; // the weights stay zero
    };
    let mut drift = [0.0; D];
    let rows = out
        .gradient
        .chunks_exact_mut(D)
        .zip(out.laplacian.iter_mut());
    for (&Neighbour { r, w, .. }, (g, a)) in geometry.iter().zip(rows) {
        for (value, row) in g.iter_mut().zip(&inverse) {
            *value = (0..D).map(|b| row[b] * w * r[b]).sum();
        }
        let a0 = 2.0 * D as f64 * w / second_moment;
        *a = a0;
        for c in 0..D {
            drift[c] += a0 * r[c];
        }
    }
    // a_ij = a0_ij − (Σ_k a0_ik r_ik) · g_ij removes the first-order error.
    let rows = out.gradient.chunks_exact(D).zip(out.laplacian.iter_mut());
    for (g, a) in rows {
        let correction: f64 = (0..D).map(|c| drift[c] * g[c]).sum();
        *a -= correction;
    }
    Order::First
}
