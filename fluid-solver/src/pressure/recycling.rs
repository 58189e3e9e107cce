//! First guesses of a PPE solve from earlier solutions.

use super::SparseMatrix;
use super::krylov::norm;
use rayon::prelude::*;

/// First guesses from earlier solutions: an orthonormal basis q_k of images A y_k of
/// earlier solutions y_k, so that x₀ = Σ_k (q_k · b) y_k minimises ‖b − A x‖ over their
/// span. Built at the start of a step from the last steps' solutions re-imaged with the
/// new matrix (the PPE solutions of consecutive steps and coupling iterations live close
/// to a low-dimensional space: hydrostatic part plus the added-mass responses to the
/// plate's few modes), then grown by every solve of the step (A p = b exactly).
#[derive(Debug, Default)]
pub struct Recycler {
    /// (q_k, y_k) with A y_k = q_k and q orthonormal.
    pairs: Vec<(Vec<f64>, Vec<f64>)>,
}

impl Recycler {
    /// A basis from earlier `solutions` (any step), imaged with `matrix`.
    pub fn new(matrix: &SparseMatrix, solutions: &[Vec<f64>]) -> Self {
        let mut recycler = Self::default();
        let n = matrix.size();
        let solutions: Vec<&[f64]> = solutions
            .iter()
            .filter(|y| y.len() == n)
            .map(|y| y.as_slice())
            .collect();
        for (q, y) in matrix.multiply_many(&solutions).into_iter().zip(solutions) {
            recycler.add(q, y.to_vec());
        }
        recycler
    }

    /// Adds a pair with A y = q, orthogonalised against the basis by classical Gram–Schmidt
    /// applied twice (one fused pass over the basis each); dropped if dependent.
    pub fn add(&mut self, mut q: Vec<f64>, mut y: Vec<f64>) {
        let original = norm(&q);
        if original == 0.0 || !original.is_finite() {
            return;
        }
        for _ in 0..2 {
            let c = self.coefficients(&q);
            self.subtract(&c, &mut q, Some(&mut y));
        }
        let length = norm(&q);
        if length <= 1e-10 * original {
            return;
        }
        q.par_iter_mut()
            .zip(y.par_iter_mut())
            .with_min_len(RECYCLER_CHUNK)
            .for_each(|(q, y)| {
                *q /= length;
                *y /= length;
            });
        self.pairs.push((q, y));
    }

    /// c_k = q_k · b for every basis vector, in one pass over the rows.
    fn coefficients(&self, b: &[f64]) -> Vec<f64> {
        let m = self.pairs.len();
        let pairs = &self.pairs;
        b.par_chunks(RECYCLER_CHUNK)
            .enumerate()
            .map(|(chunk, b)| {
                let offset = chunk * RECYCLER_CHUNK;
                pairs
                    .iter()
                    .map(|(q, _)| {
                        q[offset..offset + b.len()]
                            .iter()
                            .zip(b)
                            .map(|(q, b)| q * b)
                            .sum::<f64>()
                    })
                    .collect::<Vec<f64>>()
            })
            .reduce(
                || vec![0.0; m],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                    a
                },
            )
    }

    /// q −= Σ c_k q_k and y −= Σ c_k y_k (or, with `y = None`, only q), one pass.
    fn subtract(&self, c: &[f64], q: &mut [f64], y: Option<&mut [f64]>) {
        let pairs = &self.pairs;
        q.par_chunks_mut(RECYCLER_CHUNK)
            .enumerate()
            .for_each(|(chunk, q)| {
                let offset = chunk * RECYCLER_CHUNK;
                for ((qk, _), c) in pairs.iter().zip(c) {
                    for (q, qk) in q.iter_mut().zip(&qk[offset..]) {
                        *q -= c * qk;
                    }
                }
            });
        if let Some(y) = y {
            y.par_chunks_mut(RECYCLER_CHUNK)
                .enumerate()
                .for_each(|(chunk, y)| {
                    let offset = chunk * RECYCLER_CHUNK;
                    for ((_, yk), c) in pairs.iter().zip(c) {
                        for (y, yk) in y.iter_mut().zip(&yk[offset..]) {
                            *y -= c * yk;
                        }
                    }
                });
        }
    }

    /// The minimal-residual guess for `b` over the basis (`None` if empty).
    pub fn guess(&self, b: &[f64]) -> Option<Vec<f64>> {
        if self.pairs.is_empty() {
            return None;
        }
        let coefficients = self.coefficients(b);
        let pairs = &self.pairs;
        let mut x = vec![0.0; b.len()];
        x.par_chunks_mut(RECYCLER_CHUNK)
            .enumerate()
            .for_each(|(chunk, x)| {
                let offset = chunk * RECYCLER_CHUNK;
                for ((_, yk), c) in pairs.iter().zip(&coefficients) {
                    for (x, yk) in x.iter_mut().zip(&yk[offset..]) {
                        *x += c * yk;
                    }
                }
            });
        Some(x)
    }

    /// Size of the basis.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// Whether the basis is empty.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }
}

/// Rows per parallel chunk of the recycler's fused passes.
const RECYCLER_CHUNK: usize = 4096;
