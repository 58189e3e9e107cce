//! The PPE matrix in CSR form.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// A square sparse matrix in CSR form with sorted column indices.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct SparseMatrix {
    /// `rows + 1` offsets.
    pub row_offsets: Vec<usize>,
    /// Column of every entry, sorted within a row (u32: a product with the matrix is
    /// memory-bound, and the PPE never has 2³² unknowns).
    pub columns: Vec<u32>,
    /// Value of every entry.
    pub values: Vec<f64>,
}

impl SparseMatrix {
    /// Number of rows (= columns).
    pub fn size(&self) -> usize {
        self.row_offsets.len().saturating_sub(1)
    }

    /// Builds a matrix from per-row entry lists (columns need not be sorted; duplicates are
    /// summed).
    pub fn from_rows(rows: Vec<Vec<(usize, f64)>>) -> Self {
        Self::from_row_writer(rows.len(), |r, entries| entries.extend_from_slice(&rows[r]))
    }

    /// Builds an `n × n` matrix row by row: `write(row, entries)` appends the row's
    /// (column, value) entries to an empty list (columns need not be sorted; duplicates are
    /// summed). Rows are written in parallel chunks, each into one reused list, so no row
    /// allocates (the PPE is assembled this way every step).
    pub fn from_row_writer(n: usize, write: impl Fn(usize, &mut Vec<(usize, f64)>) + Sync) -> Self {
        const CHUNK: usize = 1024;
        let parts: Vec<(Vec<usize>, Vec<u32>, Vec<f64>)> = (0..n.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                let rows = c * CHUNK..((c + 1) * CHUNK).min(n);
                let mut lengths = Vec::with_capacity(rows.len());
                let (mut columns, mut values) = (Vec::new(), Vec::new());
                let mut entries = Vec::new();
                for row in rows {
                    entries.clear();
                    write(row, &mut entries);
                    merge_entries(&mut entries);
                    lengths.push(entries.len());
                    columns.extend(entries.iter().map(|e| e.0 as u32));
                    values.extend(entries.iter().map(|e| e.1));
                }
                (lengths, columns, values)
            })
            .collect();
        let mut row_offsets = Vec::with_capacity(n + 1);
        row_offsets.push(0);
        for (lengths, _, _) in &parts {
            for length in lengths {
                row_offsets.push(row_offsets[row_offsets.len() - 1] + length);
            }
        }
        let total = row_offsets[n];
        let (mut columns, mut values) = (
            crate::allocator::zeroed(total),
            crate::allocator::zeroed(total),
        );
        let mut targets = Vec::with_capacity(parts.len());
        let (mut c_rest, mut v_rest) = (columns.as_mut_slice(), values.as_mut_slice());
        for (_, c, _) in &parts {
            let (c_head, c_tail) = std::mem::take(&mut c_rest).split_at_mut(c.len());
            let (v_head, v_tail) = std::mem::take(&mut v_rest).split_at_mut(c.len());
            targets.push((c_head, v_head));
            (c_rest, v_rest) = (c_tail, v_tail);
        }
        parts
            .par_iter()
            .zip(targets)
            .for_each(|((_, c, v), (c_out, v_out))| {
                c_out.copy_from_slice(c);
                v_out.copy_from_slice(v);
            });
        Self {
            row_offsets,
            columns,
            values,
        }
    }

    /// y = A x (rows in parallel).
    pub fn multiply(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut()
            .enumerate()
            .with_min_len(1024)
            .for_each(|(r, out)| {
                let range = self.row_offsets[r]..self.row_offsets[r + 1];
                *out = self.columns[range.clone()]
                    .iter()
                    .zip(&self.values[range])
                    .map(|(&c, &v)| v * x[c as usize])
                    .sum();
            });
    }

    /// y_k = A x_k for every vector of `xs` (all of length n) in one pass over the matrix:
    /// every entry is read once for all of them, and each y_k comes out bit for bit as
    /// [`SparseMatrix::multiply`] gives it (the same sum in the same order).
    pub fn multiply_many(&self, xs: &[&[f64]]) -> Vec<Vec<f64>> {
        let (n, m) = (self.size(), xs.len());
        if m == 0 {
            return Vec::new();
        }
        // Blocks of rows in parallel, each writing its stretch of every y_k directly.
        let mut ys: Vec<Vec<f64>> = (0..m).map(|_| crate::allocator::zeroed(n)).collect();
        let mut blocks: Vec<Vec<&mut [f64]>> = (0..n.div_ceil(MANY_ROWS))
            .map(|_| Vec::with_capacity(m))
            .collect();
        for y in &mut ys {
            for (block, stretch) in blocks.iter_mut().zip(y.chunks_mut(MANY_ROWS)) {
                block.push(stretch);
            }
        }
        blocks
            .into_par_iter()
            .enumerate()
            .for_each(|(b, mut outputs)| {
                let first = b * MANY_ROWS;
                for k in 0..outputs[0].len() {
                    let r = first + k;
                    let range = self.row_offsets[r]..self.row_offsets[r + 1];
                    let (columns, values) = (&self.columns[range.clone()], &self.values[range]);
                    for (out, x) in outputs.iter_mut().zip(xs) {
                        out[k] = columns
                            .iter()
                            .zip(values)
                            .map(|(&c, &v)| v * x[c as usize])
                            .sum();
                    }
                }
            });
        ys
    }
}

/// Rows per parallel block of [`SparseMatrix::multiply_many`].
const MANY_ROWS: usize = 1024;

impl SparseMatrix {
    /// Aᵀ (its rows are the columns of A, in the CSR form of A; columns stay sorted).
    pub fn transpose(&self) -> Self {
        let n = self.size();
        let mut row_offsets = vec![0usize; n + 1];
        for &c in &self.columns {
            row_offsets[c as usize + 1] += 1;
        }
        for c in 0..n {
            row_offsets[c + 1] += row_offsets[c];
        }
        let mut next = row_offsets[..n].to_vec();
        let (mut columns, mut values) = (vec![0; self.columns.len()], vec![0.0; self.values.len()]);
        for r in 0..n {
            for k in self.row_offsets[r]..self.row_offsets[r + 1] {
                let c = self.columns[k] as usize;
                columns[next[c]] = r as u32;
                values[next[c]] = self.values[k];
                next[c] += 1;
            }
        }
        Self {
            row_offsets,
            columns,
            values,
        }
    }
}

/// Sorts a row's (column, value) entries by column and sums those of the same column.
pub(super) fn merge_entries<C: Ord + Copy>(row: &mut Vec<(C, f64)>) {
    row.sort_unstable_by_key(|e| e.0);
    row.dedup_by(|later, kept| {
        let same = later.0 == kept.0;
        if same {
            kept.1 += later.1;
        }
        same
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One pass for several vectors gives each product bit for bit as a single product
    /// does (the recycled first guesses are imaged this way).
    #[test]
    fn many_products_in_one_pass_equal_single_products_bit_for_bit() {
        let n = 3000;
        let rows: Vec<Vec<(usize, f64)>> = (0..n)
            .map(|r| {
                (0..7)
                    .map(|k| ((r * 31 + k * 977) % n, ((r + 3 * k) as f64).sin()))
                    .collect()
            })
            .collect();
        let a = SparseMatrix::from_rows(rows);
        let xs: Vec<Vec<f64>> = (0..5)
            .map(|k| {
                (0..n)
                    .map(|i| ((i * (k + 2)) as f64 * 0.37).cos())
                    .collect()
            })
            .collect();
        let refs: Vec<&[f64]> = xs.iter().map(|x| x.as_slice()).collect();
        let many = a.multiply_many(&refs);
        assert_eq!(many.len(), xs.len());
        for (x, y) in xs.iter().zip(&many) {
            let mut single = vec![0.0; n];
            a.multiply(x, &mut single);
            assert!(
                single
                    .iter()
                    .zip(y)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
            );
        }
        assert!(a.multiply_many(&[]).is_empty());
    }
}
