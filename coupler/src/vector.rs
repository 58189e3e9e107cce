//! The coupler's vector kernels on interface vectors (a few thousand values): sums in
//! [`LANES`] interleaved partial sums, added pairwise at the end in a fixed order, so that
//! the result depends only on the values. One running sum would wait about four cycles
//! for each addition before the next, and could not use the vector registers.

/// Independent partial sums of a reduction.
const LANES: usize = 8;

/// The partial sums added pairwise: (0 + 4, 1 + 5, …), then (0 + 2, …), then 0 + 1.
fn total(mut sums: [f64; LANES]) -> f64 {
    let mut width = LANES;
    while width > 1 {
        width /= 2;
        for lane in 0..width {
            sums[lane] += sums[lane + width];
        }
    }
    sums[0]
}

/// Σ a_i b_i over the shorter of the two; value i goes to partial sum i mod [`LANES`].
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut sums = [0.0; LANES];
    let (a_body, a_tail) = a.split_at(n - n % LANES);
    let (b_body, b_tail) = b.split_at(n - n % LANES);
    for (x, y) in a_body.chunks_exact(LANES).zip(b_body.chunks_exact(LANES)) {
        for lane in 0..LANES {
            sums[lane] += x[lane] * y[lane];
        }
    }
    for (lane, (x, y)) in a_tail.iter().zip(b_tail).enumerate() {
        sums[lane] += x * y;
    }
    total(sums)
}

/// w ← w − c q, then Σ w_i z_i of the new w: one pass where a subtraction followed by
/// [`dot`] takes two, with the same sums as [`dot`] would give on the new w. All slices
/// have the length of `w`.
pub fn subtract_then_dot(w: &mut [f64], c: f64, q: &[f64], z: &[f64]) -> f64 {
    let n = w.len();
    assert!(q.len() == n && z.len() == n);
    let body = n - n % LANES;
    let mut sums = [0.0; LANES];
    let (w_body, w_tail) = w.split_at_mut(body);
    let (q_body, q_tail) = q.split_at(body);
    let (z_body, z_tail) = z.split_at(body);
    let chunks = w_body
        .chunks_exact_mut(LANES)
        .zip(q_body.chunks_exact(LANES));
    for ((x, y), v) in chunks.zip(z_body.chunks_exact(LANES)) {
        for lane in 0..LANES {
            x[lane] -= c * y[lane];
            sums[lane] += x[lane] * v[lane];
        }
    }
    for (lane, ((x, y), v)) in w_tail.iter_mut().zip(q_tail).zip(z_tail).enumerate() {
        *x -= c * y;
        sums[lane] += *x * v;
    }
    total(sums)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, seed: u64) -> Vec<f64> {
        let mut state = seed;
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect()
    }

    /// The lane sums agree with a plain sum to round-off, on lengths with and without a
    /// tail, and the fused pass gives exactly what a subtraction followed by `dot` gives.
    #[test]
    fn lane_sums_match_plain_sums_and_the_fused_pass_matches_two_passes() {
        for n in [0, 1, 7, 8, 9, 1000, 1003] {
            let (a, b, z) = (values(n, 1), values(n, 2), values(n, 3));
            let plain: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            let scale: f64 = a.iter().zip(&b).map(|(x, y)| (x * y).abs()).sum();
            assert!(
                (dot(&a, &b) - plain).abs() <= 1e-14 * scale.max(1e-300),
                "n = {n}"
            );
            let c = 0.37;
            let mut two = a.clone();
            two.iter_mut().zip(&b).for_each(|(x, y)| *x -= c * y);
            let mut one = a.clone();
            assert_eq!(subtract_then_dot(&mut one, c, &b, &z), dot(&two, &z));
            assert_eq!(one, two);
        }
    }
}
