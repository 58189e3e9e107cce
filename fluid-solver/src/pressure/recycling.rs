//! First guesses of a PPE solve from earlier solutions.

use super::SparseMatrix;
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
    /// applied twice; dropped if dependent. Four passes over the rows: the first
    /// coefficients with ‖q‖; the first subtraction with the second coefficients; the
    /// second subtraction with the remaining length; then q and y (by both coefficient
    /// sets at once) normalised.
    pub fn add(&mut self, mut q: Vec<f64>, mut y: Vec<f64>) {
        let (first, original) = self.orthogonalise(&mut q, None, true);
        let original = original.sqrt();
        if original == 0.0 || !original.is_finite() {
            return;
        }
        let (second, _) = self.orthogonalise(&mut q, Some(&first), true);
        let (_, length) = self.orthogonalise(&mut q, Some(&second), false);
        let length = length.sqrt();
        if length <= 1e-10 * original {
            return;
        }
        let c: Vec<f64> = first.iter().zip(&second).map(|(a, b)| a + b).collect();
        let pairs = &self.pairs;
        q.par_chunks_mut(RECYCLER_CHUNK)
            .zip(y.par_chunks_mut(RECYCLER_CHUNK))
            .enumerate()
            .for_each(|(chunk, (q, y))| {
                let offset = chunk * RECYCLER_CHUNK;
                for ((_, yk), c) in pairs.iter().zip(&c) {
                    for (y, yk) in y.iter_mut().zip(&yk[offset..]) {
                        *y -= c * yk;
                    }
                }
                q.iter_mut().for_each(|q| *q /= length);
                y.iter_mut().for_each(|y| *y /= length);
            });
        self.pairs.push((q, y));
    }

    /// One pass over the rows: q −= Σ_k c_k q_k when `subtract` is given, then the
    /// coefficients q_k · q (when `coefficients`) and q · q of the result. Chunks are
    /// summed in order, so the result does not depend on the threads' schedule.
    fn orthogonalise(
        &self,
        q: &mut [f64],
        subtract: Option<&[f64]>,
        coefficients: bool,
    ) -> (Vec<f64>, f64) {
        let pairs = &self.pairs;
        let m = if coefficients { pairs.len() } else { 0 };
        let partial: Vec<(Vec<f64>, f64)> = q
            .par_chunks_mut(RECYCLER_CHUNK)
            .enumerate()
            .map(|(chunk, q)| {
                let offset = chunk * RECYCLER_CHUNK;
                if let Some(c) = subtract {
                    for ((qk, _), c) in pairs.iter().zip(c) {
                        for (q, qk) in q.iter_mut().zip(&qk[offset..]) {
                            *q -= c * qk;
                        }
                    }
                }
                let dots = pairs[..m]
                    .iter()
                    .map(|(qk, _)| q.iter().zip(&qk[offset..]).map(|(q, qk)| q * qk).sum())
                    .collect();
                (dots, q.iter().map(|q| q * q).sum())
            })
            .collect();
        let mut dots = vec![0.0; m];
        let mut squares = 0.0;
        for (d, s) in partial {
            dots.iter_mut().zip(&d).for_each(|(a, b)| *a += b);
            squares += s;
        }
        (dots, squares)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A non-symmetric, diagonally dominant matrix over more rows than one chunk.
    fn matrix(n: usize) -> SparseMatrix {
        let rows = (0..n)
            .map(|r| {
                let mut row = vec![(r, 4.0 + (r as f64).sin())];
                row.push(((r + 1) % n, -1.0));
                row.push(((r + n - 1) % n, -1.5));
                row.push(((r * 7 + 3) % n, 0.3));
                row
            })
            .collect();
        SparseMatrix::from_rows(rows)
    }

    fn product(a: &SparseMatrix, x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; x.len()];
        a.multiply(x, &mut y);
        y
    }

    fn dot(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(a, b)| a * b).sum()
    }

    /// The basis is orthonormal, each pair keeps A y = q, a solution that depends on the
    /// others is dropped, and the guess solves a right-hand side in the span exactly and
    /// leaves any other with a residual orthogonal to the basis (the minimal residual).
    #[test]
    fn basis_is_orthonormal_and_the_guess_minimises_the_residual() {
        let n = 3 * RECYCLER_CHUNK + 123;
        let a = matrix(n);
        let field = |k: usize| -> Vec<f64> {
            (0..n)
                .map(|i| ((i * (k + 1)) as f64 * 1e-3).cos() + k as f64 * 1e-2)
                .collect()
        };
        let (y0, y1, y2) = (field(0), field(1), field(2));
        let dependent: Vec<f64> = (0..n).map(|i| 2.0 * y0[i] - 0.5 * y2[i]).collect();
        // Nearly dependent: one Gram–Schmidt round leaves it orthogonal only to about
        // 1e-16 / 1e-6 = 1e-10, so the checks below need the second round on q and on y.
        let near: Vec<f64> = (0..n)
            .map(|i| y1[i] + 1e-6 * ((i as f64) * 0.011).sin())
            .collect();
        let recycler = Recycler::new(&a, &[y0.clone(), y1.clone(), y2.clone(), dependent, near]);
        assert_eq!(recycler.len(), 4, "the dependent solution is dropped");
        for (k, (qk, yk)) in recycler.pairs.iter().enumerate() {
            for (l, (ql, _)) in recycler.pairs.iter().enumerate() {
                let expected = if k == l { 1.0 } else { 0.0 };
                assert!((dot(qk, ql) - expected).abs() < 1e-12, "q_{k} · q_{l}");
            }
            let image = product(&a, yk);
            let error = image
                .iter()
                .zip(qk)
                .map(|(a, q)| (a - q).powi(2))
                .sum::<f64>();
            // The nearly dependent pair is normalised by a length 1e-6 of its image's: the
            // products' rounding (1e-16) grows to about 1e-10 in it.
            let bound = if k == 3 { 1e-8 } else { 1e-12 };
            assert!(error.sqrt() < bound, "A y_{k} = q_{k}: {}", error.sqrt());
        }
        // In the span: b = A (y0 − 3 y1 + y2) is solved exactly.
        let x: Vec<f64> = (0..n).map(|i| y0[i] - 3.0 * y1[i] + y2[i]).collect();
        let b = product(&a, &x);
        let guess = recycler.guess(&b).expect("a basis");
        let error = guess
            .iter()
            .zip(&x)
            .map(|(g, x)| (g - x).powi(2))
            .sum::<f64>();
        assert!(
            error.sqrt() < 1e-10 * dot(&x, &x).sqrt(),
            "guess error {}",
            error.sqrt()
        );
        // Outside it: the residual b − A x₀ is orthogonal to every q_k.
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let guess = recycler.guess(&b).expect("a basis");
        let residual: Vec<f64> = b
            .iter()
            .zip(product(&a, &guess))
            .map(|(b, ax)| b - ax)
            .collect();
        for (qk, _) in &recycler.pairs {
            assert!(dot(qk, &residual).abs() < 1e-10 * dot(&b, &b).sqrt());
        }
    }

    /// An empty or zero solution adds nothing; no basis, no guess.
    #[test]
    fn zero_solutions_give_no_basis() {
        let a = matrix(100);
        let recycler = Recycler::new(&a, &[vec![0.0; 100], vec![1.0; 7]]);
        assert!(recycler.is_empty());
        assert!(recycler.guess(&[1.0; 100]).is_none());
    }
}
