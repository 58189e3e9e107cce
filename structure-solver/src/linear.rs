//! Sparse symmetric matrices on one pattern and their Cholesky factorisation (faer).
//!
//! The stiffness and mass matrices share one compressed pattern with both triangles
//! stored; for a symmetric matrix the compressed-row arrays are also the compressed-column
//! arrays, so the same storage feeds faer's sparse Cholesky. The symbolic analysis (AMD
//! ordering, elimination tree) is done once per pattern; a new numeric factorisation costs
//! no allocation, and a solve none either.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use std::fmt;

/// The shared compressed pattern (both triangles, sorted indices).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Pattern {
    pub size: usize,
    pub offsets: Vec<usize>,
    pub indices: Vec<usize>,
}

impl Pattern {
    /// The pattern of the given (row, column) pairs, duplicates merged.
    pub fn from_pairs(size: usize, pairs: &[(usize, usize)]) -> Self {
        let mut rows: Vec<Vec<usize>> = vec![Vec::new(); size];
        for &(row, column) in pairs {
            rows[row].push(column);
        }
        let mut offsets = Vec::with_capacity(size + 1);
        let mut indices = Vec::new();
        offsets.push(0);
        for mut row in rows {
            row.sort_unstable();
            row.dedup();
            indices.extend_from_slice(&row);
            offsets.push(indices.len());
        }
        Self {
            size,
            offsets,
            indices,
        }
    }

    /// Position of entry (row, column) in the value array.
    pub fn position(&self, row: usize, column: usize) -> Option<usize> {
        let range = self.offsets[row]..self.offsets[row + 1];
        self.indices[range.clone()]
            .binary_search(&column)
            .ok()
            .map(|k| range.start + k)
    }

    /// y = A x and z = B w for two matrices on this pattern, in one pass over it.
    pub fn multiply_pair(
        &self,
        a: &[f64],
        x: &[f64],
        y: &mut [f64],
        b: &[f64],
        w: &[f64],
        z: &mut [f64],
    ) {
        for (row, (y_row, z_row)) in y.iter_mut().zip(z.iter_mut()).enumerate() {
            let range = self.offsets[row]..self.offsets[row + 1];
            let (mut ay, mut bz) = (0.0, 0.0);
            for ((&c, va), vb) in self.indices[range.clone()]
                .iter()
                .zip(&a[range.clone()])
                .zip(&b[range])
            {
                ay += va * x[c];
                bz += vb * w[c];
            }
            *y_row = ay;
            *z_row = bz;
        }
    }

    /// y = A x for the values of a matrix on this pattern.
    pub fn multiply(&self, values: &[f64], x: &[f64], y: &mut [f64]) {
        for (row, out) in y.iter_mut().enumerate() {
            let range = self.offsets[row]..self.offsets[row + 1];
            *out = self.indices[range.clone()]
                .iter()
                .zip(&values[range])
                .map(|(&c, v)| v * x[c])
                .sum();
        }
    }
}

/// Why a factorisation failed.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum FactorError {
    /// The matrix is not positive definite (pivot index in the permuted order).
    NotPositiveDefinite { pivot: usize },
    /// faer failed for a non-numerical reason (memory).
    Backend(String),
}

/// A sparse LLᵀ factorisation, reusable for any matrix on its pattern.
pub(crate) struct Cholesky {
    symbolic: SymbolicCholesky<usize>,
    factor_values: Vec<f64>,
    factor_buffer: MemBuffer,
    solve_buffer: MemBuffer,
    /// Whether `factor_values` hold a valid factorisation.
    valid: bool,
}

impl fmt::Debug for Cholesky {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Cholesky")
            .field("size", &self.symbolic.nrows())
            .field("factor_entries", &self.factor_values.len())
            .field("valid", &self.valid)
            .finish()
    }
}

impl Cholesky {
    /// Symbolic analysis of `pattern` (AMD fill-reducing ordering).
    pub fn analyse(pattern: &Pattern) -> Result<Self, FactorError> {
        let symbolic_matrix = symbolic_ref(pattern);
        let symbolic = factorize_symbolic_cholesky(
            symbolic_matrix,
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| FactorError::Backend(format!("{e:?}")))?;
        let factor_buffer = MemBuffer::try_new(
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
        )
        .map_err(|e| FactorError::Backend(format!("{e:?}")))?;
        let solve_buffer = MemBuffer::try_new(symbolic.solve_in_place_scratch::<f64>(1, Par::Seq))
            .map_err(|e| FactorError::Backend(format!("{e:?}")))?;
        let factor_values = vec![0.0; symbolic.len_val()];
        Ok(Self {
            symbolic,
            factor_values,
            factor_buffer,
            solve_buffer,
            valid: false,
        })
    }

    /// Numeric factorisation of the matrix with `values` on `pattern` (the analysed one).
    pub fn factorise(&mut self, pattern: &Pattern, values: &[f64]) -> Result<(), FactorError> {
        self.valid = false;
        if values.iter().any(|v| !v.is_finite()) {
            return Err(FactorError::NotPositiveDefinite { pivot: 0 });
        }
        let matrix = SparseColMatRef::new(symbolic_ref(pattern), values);
        self.symbolic
            .factorize_numeric_llt(
                &mut self.factor_values,
                matrix,
                Side::Lower,
                Default::default(),
                Par::Seq,
                MemStack::new(&mut self.factor_buffer),
                Default::default(),
            )
            .map_err(|e| match e {
                faer::linalg::solvers::LltError::NonPositivePivot { index } => {
                    FactorError::NotPositiveDefinite { pivot: index }
                }
            })?;
        self.valid = true;
        Ok(())
    }

    /// Overwrites `rhs` with A⁻¹ rhs.
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) {
        assert!(self.valid, "solve before a successful factorisation");
        let size = rhs.len();
        let factor = LltRef::new(&self.symbolic, &self.factor_values);
        factor.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, size, 1),
            Par::Seq,
            MemStack::new(&mut self.solve_buffer),
        );
    }
}

fn symbolic_ref(pattern: &Pattern) -> SymbolicSparseColMatRef<'_, usize> {
    SymbolicSparseColMatRef::new_checked(
        pattern.size,
        pattern.size,
        &pattern.offsets,
        None,
        &pattern.indices,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_tridiagonal_system_and_rejects_an_indefinite_one() {
        let n = 5;
        let mut pairs = Vec::new();
        for i in 0..n {
            pairs.push((i, i));
            if i + 1 < n {
                pairs.push((i, i + 1));
                pairs.push((i + 1, i));
            }
        }
        let pattern = Pattern::from_pairs(n, &pairs);
        let mut values = vec![0.0; pattern.indices.len()];
        for i in 0..n {
            values[pattern.position(i, i).unwrap()] = 2.0;
            if i + 1 < n {
                values[pattern.position(i, i + 1).unwrap()] = -1.0;
                values[pattern.position(i + 1, i).unwrap()] = -1.0;
            }
        }
        let mut cholesky = Cholesky::analyse(&pattern).unwrap();
        cholesky.factorise(&pattern, &values).unwrap();
        let x: Vec<f64> = (0..n).map(|i| (i as f64 + 1.0).sin()).collect();
        let mut b = vec![0.0; n];
        pattern.multiply(&values, &x, &mut b);
        cholesky.solve_in_place(&mut b);
        for (a, e) in b.iter().zip(&x) {
            assert!((a - e).abs() < 1e-14);
        }
        values[pattern.position(2, 2).unwrap()] = -3.0;
        assert!(matches!(
            cholesky.factorise(&pattern, &values),
            Err(FactorError::NotPositiveDefinite { .. })
        ));
    }
}
