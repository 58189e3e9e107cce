//! Supernodal sparse LU on the structure of A + Aᵀ, without row interchanges.
//!
//! The PPE's pattern is nearly symmetric (SPH neighbours are mutual), and its rows are
//! diagonally dominant Laplacian rows or algebraic rows with a dominant diagonal. Ordered on
//! A + Aᵀ (nested dissection by METIS, or AMD), L has the pattern of that matrix's Cholesky
//! factor and U its transpose, so the factors need not be bounded by the Cholesky
//! structure of AᵀA, as an LU with partial pivoting must be (faer's). At the benchmark's 22 300 unknowns that is about 0.6
//! of the partial-pivoting LU's memory, and a triangular solve is memory-bound.
//!
//! Without pivoting a pivot may come out tiny. Such a pivot is replaced by ±√ε · max|a_ij|
//! (static pivoting, as in SuperLU_DIST, Li & Demmel 2003), which only makes the factors a
//! slightly worse preconditioner; [`SymmetricLu::perturbed`] counts them. GMRES solves to
//! its own tolerance either way.
//!
//! The symbolic analysis (ordering, elimination tree, supernodes) is faer's supernodal
//! Cholesky analysis of the pattern of A + Aᵀ. The numeric factorisation is left-looking:
//! every supernode gathers the updates of the supernodes below it in the elimination tree,
//! then factors its columns by panels with faer's dense kernels. It runs in f64 and stores
//! the factors in f32 or f64 ([`Stored`]); a solve works in the stored precision. The
//! supernodes are numbered in postorder, so that two disjoint sets of subtrees can be
//! factorised and solved on two threads ([`Schedule`]).

use super::SparseMatrix;
use faer::linalg::matmul::matmul;
use faer::linalg::triangular_solve::solve_unit_lower_triangular_in_place;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::sparse::SymbolicSparseColMat;
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholeskyRaw, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::{Accum, MatMut, MatRef, Par, Side};
use protocol::scene::fluid::LuOrdering;
use rayon::prelude::*;
use std::ops::Range;
use std::sync::Mutex;

/// The precision of the stored factors and of a solve.
pub trait Stored:
    Copy
    + Default
    + std::fmt::Debug
    + Send
    + Sync
    + PartialEq
    + std::ops::Mul<Output = Self>
    + std::ops::Add<Output = Self>
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::ops::DivAssign
    + std::iter::Sum
    + 'static
{
    /// Rounds an f64.
    fn from_f64(v: f64) -> Self;
    /// Widens to f64.
    fn to_f64(self) -> f64;
}

impl Stored for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
}

impl Stored for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
    fn to_f64(self) -> f64 {
        self
    }
}

/// LU factors of P A Pᵀ on the structure of the Cholesky factor of P (A + Aᵀ) Pᵀ.
#[derive(Debug)]
pub struct SymmetricLu<T: Stored> {
    /// `order[i]`: the unknown of A at position i of the factors.
    order: Vec<u32>,
    /// First column of every supernode, then n.
    begin: Vec<u32>,
    /// Rows below the diagonal block of supernode s: `rows[rows_start[s]..rows_start[s + 1]]`.
    rows_start: Vec<usize>,
    rows: Vec<u32>,
    /// Supernode s of width w with o rows below its block: `lower[lower_start[s]..]` holds
    /// the (w + o) × w column-major block of its columns — the dense LU of the diagonal
    /// block (unit L below, U on and above the diagonal) on top of L's rows below it.
    lower_start: Vec<usize>,
    lower: Vec<T>,
    /// ... and `upper[upper_start[s]..]` the o × w column-major block of Uᵀ: U's entries
    /// in the supernode's rows and the columns `rows` of the supernode.
    upper_start: Vec<usize>,
    upper: Vec<T>,
    /// Longest row list of a supernode (scratch length of a solve).
    widest: usize,
    /// Pivots replaced by the static-pivoting threshold.
    pub perturbed: usize,
    /// The supernodes shared between two threads.
    schedule: Schedule,
    /// The nested-dissection ordering the factors were built on, for the next
    /// factorisation over the same unknowns ([`SymmetricLu::take_ordering`]).
    ordering: Option<KeptOrdering>,
}

/// A nested-dissection ordering kept from one factorisation to the next: particles move a
/// fraction of a spacing per step, so the ordering of an earlier step's graph still
/// dissects the graph of a later one. Computing it (METIS) costs about what the numeric
/// factorisation does; it is recomputed once the factors it gives have grown by
/// [`REORDER_GROWTH`] over their size when it was fresh.
#[derive(Debug, Clone)]
pub struct KeptOrdering {
    /// `forward[i]`: the unknown at position i; `inverse` the position of every unknown.
    forward: Vec<usize>,
    inverse: Vec<usize>,
    /// Stored entries of the factors the ordering gave when it was computed.
    fresh: usize,
}

/// Growth of the factors on a kept ordering beyond which it is recomputed.
const REORDER_GROWTH: f64 = 1.1;

impl<T: Stored> SymmetricLu<T> {
    /// Factorises `matrix` (CSR, square; a diagonal entry may be missing), ordered by AMD.
    pub fn new(matrix: &SparseMatrix) -> Result<Self, String> {
        Self::ordered(matrix, LuOrdering::Amd, None)
    }

    /// Factorises `matrix` on the fill-reducing `ordering` (`Auto` is taken as nested
    /// dissection: the caller decides). With nested dissection, `kept`
    /// (the ordering of an earlier factorisation, [`SymmetricLu::take_ordering`]) is reused
    /// if it orders as many unknowns and its factors have not grown by [`REORDER_GROWTH`].
    pub fn ordered(
        matrix: &SparseMatrix,
        ordering: LuOrdering,
        kept: Option<KeptOrdering>,
    ) -> Result<Self, String> {
        let n = matrix.size();
        let transpose = matrix.transpose();
        let mut lu = match ordering {
            LuOrdering::Amd => Self::analyse(matrix, &transpose, None)?,
            LuOrdering::NestedDissection | LuOrdering::Auto => {
                Self::analyse_dissected(matrix, &transpose, kept.filter(|k| k.forward.len() == n))?
            }
        };
        lu.factorise(matrix, &transpose)?;
        Ok(lu)
    }

    /// [`SymmetricLu::analyse`] on `kept` while its factors have not grown by
    /// [`REORDER_GROWTH`], else on a fresh nested dissection; the ordering is kept in the
    /// result.
    fn analyse_dissected(
        matrix: &SparseMatrix,
        transpose: &SparseMatrix,
        kept: Option<KeptOrdering>,
    ) -> Result<Self, String> {
        if let Some(kept) = kept {
            let lu = Self::analyse(matrix, transpose, Some(&kept))?;
            if lu.structure() as f64 <= REORDER_GROWTH * kept.fresh as f64 {
                return Ok(Self {
                    ordering: Some(kept),
                    ..lu
                });
            }
        }
        let (forward, inverse) = nested_dissection(matrix, transpose)?;
        let mut fresh = KeptOrdering {
            forward,
            inverse,
            fresh: 0,
        };
        let lu = Self::analyse(matrix, transpose, Some(&fresh))?;
        fresh.fresh = lu.structure();
        Ok(Self {
            ordering: Some(fresh),
            ..lu
        })
    }

    /// The nested-dissection ordering these factors were built on (none with AMD).
    pub fn take_ordering(&mut self) -> Option<KeptOrdering> {
        self.ordering.take()
    }

    /// Entries the factors will store (known after the analysis).
    fn structure(&self) -> usize {
        self.lower_start[self.supernodes()] + self.upper_start[self.supernodes()]
    }

    /// Shares of the stored entries in the larger of the two threads' parts and in the
    /// serial rest (1 and 0: nothing runs in parallel).
    pub fn split(&self) -> (f64, f64) {
        if self.schedule.bins.is_empty() {
            (1.0, 0.0)
        } else {
            (self.schedule.largest, self.schedule.serial)
        }
    }

    /// Nonzeros stored in L and U (explicit zeros of the supernodes included).
    pub fn stored(&self) -> usize {
        self.lower.len() + self.upper.len()
    }

    /// faer's supernodal Cholesky structure of A + Aᵀ under `ordering` (AMD if none).
    fn analyse(
        matrix: &SparseMatrix,
        transpose: &SparseMatrix,
        ordering: Option<&KeptOrdering>,
    ) -> Result<Self, String> {
        let n = matrix.size();
        if u32::try_from(n).is_err() {
            return Err(format!("{n} unknowns do not fit u32 indices"));
        }
        let pattern = symmetric_pattern(matrix, transpose);
        let params = CholeskySymbolicParams {
            supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
            ..Default::default()
        };
        let ordering = match ordering {
            Some(kept) => SymmetricOrdering::Custom(faer::perm::PermRef::new_checked(
                &kept.forward,
                &kept.inverse,
                n,
            )),
            None => SymmetricOrdering::Amd,
        };
        let symbolic = factorize_symbolic_cholesky(pattern.as_ref(), Side::Upper, ordering, params)
            .map_err(|e| format!("symbolic analysis: {e:?}"))?;
        let order: Vec<u32> = match symbolic.perm() {
            Some(perm) => perm.arrays().0.iter().map(|&i| i as u32).collect(),
            None => (0..n as u32).collect(),
        };
        let SymbolicCholeskyRaw::Supernodal(supernodal) = symbolic.raw() else {
            return Err("faer chose a simplicial structure".into());
        };
        let count = supernodal.n_supernodes();
        let old_begin = supernodal.supernode_begin();
        let old_end = |s: usize| if s + 1 < count { old_begin[s + 1] } else { n };
        let pointers = supernodal.col_ptr_for_row_idx();
        let old_rows = |s: usize| &supernodal.row_idx()[pointers[s]..pointers[s + 1]];
        // Renumbered in a postorder of the supernodal elimination tree, so that every subtree
        // is a contiguous range of supernodes and of columns (the threads' parts, [`Schedule`]);
        // a postorder of the elimination tree leaves the factors' structure as it is.
        let mut old_of_column = vec![0usize; n];
        for s in 0..count {
            old_of_column[old_begin[s]..old_end(s)].fill(s);
        }
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); count];
        let mut roots = Vec::new();
        for s in 0..count {
            match old_rows(s).iter().min() {
                Some(&r) => children[old_of_column[r]].push(s),
                None => roots.push(s),
            }
        }
        let mut postorder = Vec::with_capacity(count);
        let mut stack: Vec<(usize, usize)> = roots.iter().rev().map(|&r| (r, 0)).collect();
        while let Some((s, next)) = stack.pop() {
            if let Some(&child) = children[s].get(next) {
                stack.push((s, next + 1));
                stack.push((child, 0));
            } else {
                postorder.push(s);
            }
        }
        if postorder.len() != count {
            return Err("the supernodal elimination tree is not a forest".into());
        }
        let mut begin = Vec::with_capacity(count + 1);
        let mut column = vec![0u32; n];
        let mut renumbered = Vec::with_capacity(n);
        for &old in &postorder {
            begin.push(renumbered.len() as u32);
            for c in old_begin[old]..old_end(old) {
                column[c] = renumbered.len() as u32;
                renumbered.push(order[c]);
            }
        }
        begin.push(n as u32);
        let order = renumbered;
        let mut rows_start = Vec::with_capacity(count + 1);
        let mut rows = Vec::with_capacity(pointers[count]);
        let (mut lower_start, mut upper_start) = (vec![0usize], vec![0usize]);
        let mut widest = 0;
        for (s, &old) in postorder.iter().enumerate() {
            rows_start.push(rows.len());
            let mut below: Vec<u32> = old_rows(old).iter().map(|&r| column[r]).collect();
            below.sort_unstable();
            let w = (begin[s + 1] - begin[s]) as usize;
            let o = below.len();
            widest = widest.max(o);
            rows.extend_from_slice(&below);
            lower_start.push(lower_start[s] + (w + o) * w);
            upper_start.push(upper_start[s] + o * w);
        }
        rows_start.push(rows.len());
        let work: Vec<usize> = (0..count)
            .map(|s| lower_start[s + 1] - lower_start[s] + upper_start[s + 1] - upper_start[s])
            .collect();
        let schedule = Schedule::new(&begin, &rows_start, &rows, &work, 2);
        Ok(Self {
            schedule,
            order,
            begin,
            rows_start,
            rows,
            lower: Vec::new(),
            upper: Vec::new(),
            lower_start,
            upper_start,
            widest,
            perturbed: 0,
            ordering: None,
        })
    }

    fn supernodes(&self) -> usize {
        self.begin.len() - 1
    }

    /// First and past-the-last column of supernode `s`, and its rows below the block.
    fn supernode(&self, s: usize) -> (usize, usize, &[u32]) {
        (
            self.begin[s] as usize,
            self.begin[s + 1] as usize,
            &self.rows[self.rows_start[s]..self.rows_start[s + 1]],
        )
    }

    /// Left-looking numeric factorisation in f64; `transpose` (Aᵀ) gives the columns of A.
    /// The subtrees of [`Schedule`] are factorised first, on two threads where the pool has
    /// them (in the same order and so to the same bits on one), then the rest.
    fn factorise(&mut self, matrix: &SparseMatrix, transpose: &SparseMatrix) -> Result<(), String> {
        let n = matrix.size();
        let count = self.supernodes();
        let mut position = vec![0u32; n];
        for (i, &o) in self.order.iter().enumerate() {
            position[o as usize] = i as u32;
        }
        let scale = matrix.values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut supernode_of = vec![0u32; n];
        for s in 0..count {
            supernode_of[self.begin[s] as usize..self.begin[s + 1] as usize].fill(s as u32);
        }
        let context = Context {
            matrix,
            transpose,
            position: &position,
            supernode_of: &supernode_of,
            tiny: f64::EPSILON.sqrt() * scale.max(f64::MIN_POSITIVE),
        };
        let (mut lower, mut upper) = WORK
            .lock()
            .map(|mut w| w.take())
            .ok()
            .flatten()
            .unwrap_or_default();
        zeroed(&mut lower, self.lower_start[count]);
        zeroed(&mut upper, self.upper_start[count]);
        let mut pending: Vec<Vec<(u32, u32)>> = vec![Vec::new(); count];
        let mut perturbed = 0;
        let schedule = &self.schedule;
        let rest: Vec<usize> = if schedule.bins.is_empty() {
            (0..count).collect()
        } else {
            // Every subtree's blocks are one stretch of `lower` and of `upper`.
            let mut ranges: Vec<(usize, Range<usize>)> = schedule
                .bins
                .iter()
                .enumerate()
                .flat_map(|(b, bin)| bin.iter().map(move |r| (b, r.clone())))
                .collect();
            ranges.sort_unstable_by_key(|(_, r)| r.start);
            let mut parts: Vec<Vec<Stretch>> =
                (0..schedule.bins.len()).map(|_| Vec::new()).collect();
            let (mut lower_left, mut upper_left) = (&mut lower[..], &mut upper[..]);
            let (mut lower_at, mut upper_at) = (0, 0);
            for (b, r) in ranges {
                let (lower_from, lower_to) = (self.lower_start[r.start], self.lower_start[r.end]);
                let (upper_from, upper_to) = (self.upper_start[r.start], self.upper_start[r.end]);
                let (_, tail) = lower_left.split_at_mut(lower_from - lower_at);
                let (lower_part, tail) = tail.split_at_mut(lower_to - lower_from);
                lower_left = tail;
                lower_at = lower_to;
                let (_, tail) = upper_left.split_at_mut(upper_from - upper_at);
                let (upper_part, tail) = tail.split_at_mut(upper_to - upper_from);
                upper_left = tail;
                upper_at = upper_to;
                parts[b].push(Stretch {
                    supernodes: r,
                    lower: lower_part,
                    upper: upper_part,
                });
            }
            let results: Vec<Result<(usize, Vec<Vec<(u32, u32)>>), String>> = parts
                .into_par_iter()
                .map(|stretches| {
                    let mut workspace = Workspace::new(n);
                    let mut pending: Vec<Vec<(u32, u32)>> = vec![Vec::new(); count];
                    let mut perturbed = 0;
                    for stretch in stretches {
                        let (lower_from, upper_from) = (
                            self.lower_start[stretch.supernodes.start],
                            self.upper_start[stretch.supernodes.start],
                        );
                        for s in stretch.supernodes {
                            perturbed += self.factor_supernode(
                                s,
                                &context,
                                (&mut *stretch.lower, lower_from),
                                (&mut *stretch.upper, upper_from),
                                &mut pending,
                                &mut workspace,
                            )?;
                        }
                    }
                    Ok((perturbed, pending))
                })
                .collect();
            // The updates the parts owe the rest, in the parts' order.
            for result in results {
                let (part_perturbed, part_pending) = result?;
                perturbed += part_perturbed;
                for &s in &schedule.rest {
                    pending[s as usize].extend_from_slice(&part_pending[s as usize]);
                }
            }
            schedule.rest.iter().map(|&s| s as usize).collect()
        };
        let mut workspace = Workspace::new(n);
        for s in rest {
            perturbed += self.factor_supernode(
                s,
                &context,
                (&mut lower, 0),
                (&mut upper, 0),
                &mut pending,
                &mut workspace,
            )?;
        }
        self.lower = lower.iter().map(|&v| T::from_f64(v)).collect();
        self.upper = upper.iter().map(|&v| T::from_f64(v)).collect();
        self.perturbed = perturbed;
        if let Ok(mut w) = WORK.lock() {
            *w = Some((lower, upper));
        }
        Ok(())
    }

    /// Factorises supernode `s` in `lower` and `upper` (stretches of the f64 factors that
    /// start at the given offsets and hold `s` and every supernode that updates it):
    /// gathers its entries of P A Pᵀ, applies the updates `pending[s]` of the finished
    /// supernodes below it, factors its columns and queues its own update of its parent.
    /// Returns how many pivots it replaced.
    fn factor_supernode(
        &self,
        s: usize,
        context: &Context,
        (lower, lower_from): (&mut [f64], usize),
        (upper, upper_from): (&mut [f64], usize),
        pending: &mut [Vec<(u32, u32)>],
        workspace: &mut Workspace,
    ) -> Result<usize, String> {
        let Context {
            matrix,
            transpose,
            position,
            supernode_of,
            tiny,
        } = *context;
        let Workspace {
            map,
            mapped,
            product,
            relative,
        } = workspace;
        let (f, l, below) = self.supernode(s);
        let (w, o) = (l - f, below.len());
        let m = w + o;
        for k in 0..w {
            map[f + k] = k as u32;
            mapped[f + k] = s as u32;
        }
        for (i, &r) in below.iter().enumerate() {
            map[r as usize] = (w + i) as u32;
            mapped[r as usize] = s as u32;
        }
        let outside =
            |r: usize| format!("entry ({r}, {f}..{l}) of P A Pᵀ outside the symbolic structure");
        let (done_lower, rest) = lower.split_at_mut(self.lower_start[s] - lower_from);
        let block = &mut rest[..m * w];
        let (done_upper, rest) = upper.split_at_mut(self.upper_start[s] - upper_from);
        let block_upper = &mut rest[..o * w];
        // Gather the supernode's columns (rows ≥ f) and rows (columns ≥ l) of P A Pᵀ.
        for k in 0..w {
            let original = self.order[f + k] as usize;
            for e in transpose.row_offsets[original]..transpose.row_offsets[original + 1] {
                let r = position[transpose.columns[e] as usize] as usize;
                if r >= f {
                    if mapped[r] != s as u32 {
                        return Err(outside(r));
                    }
                    block[map[r] as usize + k * m] += transpose.values[e];
                }
            }
            for e in matrix.row_offsets[original]..matrix.row_offsets[original + 1] {
                let c = position[matrix.columns[e] as usize] as usize;
                if c >= l {
                    if mapped[c] != s as u32 {
                        return Err(outside(c));
                    }
                    block_upper[map[c] as usize - w + k * o] += matrix.values[e];
                }
            }
        }
        // Updates from the finished supernodes d whose rows reach into s.
        for (d, p) in std::mem::take(&mut pending[s]) {
            let d = d as usize;
            let p = p as usize;
            let w_d = (self.begin[d + 1] - self.begin[d]) as usize;
            let rows_d = &self.rows[self.rows_start[d]..self.rows_start[d + 1]];
            let o_d = rows_d.len();
            let m_d = w_d + o_d;
            let lower_d = &done_lower[self.lower_start[d] - lower_from..][..m_d * w_d];
            let upper_d = &done_upper[self.upper_start[d] - upper_from..][..o_d * w_d];
            let q = p + rows_d[p..]
                .iter()
                .take_while(|&&r| (r as usize) < l)
                .count();
            let l_d = MatRef::from_column_major_slice_with_stride(lower_d, m_d, w_d, m_d);
            let u_d = MatRef::from_column_major_slice_with_stride(upper_d, o_d, w_d, o_d);
            // L and the diagonal block: L(rows p.. of d, d) U(d, rows p..q of d).
            let size = (o_d - p) * (q - p);
            if product.len() < size {
                product.resize(size, 0.0);
            }
            matmul(
                MatMut::from_column_major_slice_mut(&mut product[..size], o_d - p, q - p),
                Accum::Replace,
                l_d.subrows(w_d + p, o_d - p),
                u_d.subrows(p, q - p).transpose(),
                1.0,
                Par::Seq,
            );
            // Where d's rows p.. sit in s's block, found once for both scatters.
            relative.clear();
            relative.extend(rows_d[p..].iter().map(|&r| map[r as usize] as usize));
            let height = o_d - p;
            for j in 0..q - p {
                let column = (rows_d[p + j] as usize - f) * m;
                let products = &product[j * height..(j + 1) * height];
                for (&r, &v) in relative.iter().zip(products) {
                    block[r + column] -= v;
                }
            }
            // Uᵀ: U(d, rows q.. of d)ᵀ L(rows p..q of d, d)ᵀ.
            if q < o_d {
                let size = (o_d - q) * (q - p);
                matmul(
                    MatMut::from_column_major_slice_mut(&mut product[..size], o_d - q, q - p),
                    Accum::Replace,
                    u_d.subrows(q, o_d - q),
                    l_d.subrows(w_d + p, q - p).transpose(),
                    1.0,
                    Par::Seq,
                );
                let height = o_d - q;
                for j in 0..q - p {
                    let column = (rows_d[p + j] as usize - f) * o;
                    let products = &product[j * height..(j + 1) * height];
                    for (&r, &v) in relative[q - p..].iter().zip(products) {
                        block_upper[r + column - w] -= v;
                    }
                }
            }
            if q < o_d {
                pending[supernode_of[rows_d[q] as usize] as usize].push((d as u32, q as u32));
            }
        }
        // The supernode's columns: unit L below the diagonal, U on and above it.
        let perturbed = factor_columns(MatMut::from_column_major_slice_mut(block, m, w), tiny);
        // Uᵀ beside the block: (L_D⁻¹ U_off)ᵀ.
        if o > 0 {
            let columns = MatRef::from_column_major_slice(block, m, w);
            solve_unit_lower_triangular_in_place(
                columns.subrows(0, w),
                MatMut::from_column_major_slice_mut(block_upper, o, w).transpose_mut(),
                Par::Seq,
            );
        }
        if o > 0 {
            pending[supernode_of[below[0] as usize] as usize].push((s as u32, 0));
        }
        Ok(perturbed)
    }

    /// z = A⁻¹ z in the stored precision. The subtrees of [`Schedule`] are solved on
    /// two threads where the pool has them (to the same bits on one).
    pub fn apply(&self, z: &mut [f64]) {
        let mut y: Vec<T> = self
            .order
            .iter()
            .map(|&o| T::from_f64(z[o as usize]))
            .collect();
        let mut scratch = vec![T::default(); self.widest];
        let schedule = &self.schedule;
        if schedule.bins.is_empty() {
            (0..self.supernodes()).for_each(|s| self.forward(s, &mut y, &mut scratch));
            (0..self.supernodes())
                .rev()
                .for_each(|s| self.backward(s, &mut y, &mut scratch));
        } else {
            // Forward: each part on its own copy, in which the rest's columns start at zero
            // and so collect exactly the part's updates to them.
            let mut start = y.clone();
            schedule
                .rest_columns
                .iter()
                .for_each(|&c| start[c as usize] = T::default());
            let parts = self.on_parts(&start, false);
            self.gather(&parts, &mut y);
            for &c in &schedule.rest_columns {
                for part in &parts {
                    y[c as usize] += part[c as usize];
                }
            }
            for &s in &schedule.rest {
                self.forward(s as usize, &mut y, &mut scratch);
            }
            // Backward: the rest first, then the parts, which only read the rest's columns.
            for &s in schedule.rest.iter().rev() {
                self.backward(s as usize, &mut y, &mut scratch);
            }
            let parts = self.on_parts(&y, true);
            self.gather(&parts, &mut y);
        }
        for (&o, &v) in self.order.iter().zip(&y) {
            z[o as usize] = v.to_f64();
        }
    }

    /// Each part's forward substitution (or, `backward`, its backward substitution in
    /// reverse order) on its own copy of `y`, the parts in parallel; returns the copies.
    fn on_parts(&self, y: &[T], backward: bool) -> Vec<Vec<T>> {
        self.schedule
            .bins
            .par_iter()
            .map(|bin| {
                let (mut own, mut scratch) = (y.to_vec(), vec![T::default(); self.widest]);
                if backward {
                    bin.iter()
                        .rev()
                        .flat_map(|r| r.clone().rev())
                        .for_each(|s| self.backward(s, &mut own, &mut scratch));
                } else {
                    bin.iter()
                        .flat_map(|r| r.clone())
                        .for_each(|s| self.forward(s, &mut own, &mut scratch));
                }
                own
            })
            .collect()
    }

    /// Copies every part's own columns from its copy into `y`.
    fn gather(&self, parts: &[Vec<T>], y: &mut [T]) {
        for (bin, part) in self.schedule.bins.iter().zip(parts) {
            for r in bin {
                let columns = self.begin[r.start] as usize..self.begin[r.end] as usize;
                y[columns.clone()].copy_from_slice(&part[columns]);
            }
        }
    }

    /// Forward substitution of supernode `s`: its columns of L applied to `y`.
    fn forward(&self, s: usize, y: &mut [T], scratch: &mut [T]) {
        let (f, l, below) = self.supernode(s);
        let (w, o) = (l - f, below.len());
        let m = w + o;
        let block = &self.lower[self.lower_start[s]..self.lower_start[s + 1]];
        for k in 0..w {
            let v = y[f + k];
            for i in k + 1..w {
                let x = block[i + k * m];
                y[f + i] -= x * v;
            }
        }
        if o > 0 {
            let t = &mut scratch[..o];
            t.fill(T::default());
            for k in 0..w {
                let v = y[f + k];
                let column = &block[w + k * m..m + k * m];
                t.iter_mut().zip(column).for_each(|(t, &x)| *t += x * v);
            }
            for (&r, &t) in below.iter().zip(t.iter()) {
                y[r as usize] -= t;
            }
        }
    }

    /// Backward substitution of supernode `s`: its rows of U solved for in `y`.
    fn backward(&self, s: usize, y: &mut [T], scratch: &mut [T]) {
        let (f, l, below) = self.supernode(s);
        let (w, o) = (l - f, below.len());
        let m = w + o;
        let block = &self.lower[self.lower_start[s]..self.lower_start[s + 1]];
        if o > 0 {
            let t = &mut scratch[..o];
            for (t, &r) in t.iter_mut().zip(below) {
                *t = y[r as usize];
            }
            let upper = &self.upper[self.upper_start[s]..self.upper_start[s + 1]];
            for k in 0..w {
                let column = &upper[k * o..(k + 1) * o];
                y[f + k] -= dot(column, t);
            }
        }
        for k in (0..w).rev() {
            y[f + k] /= block[k + k * m];
            let v = y[f + k];
            for i in 0..k {
                let x = block[i + k * m];
                y[f + i] -= x * v;
            }
        }
    }
}

/// The f64 factors of the last factorisation, kept for the next one. Fresh pages cost more
/// than the factorisation's arithmetic where the two threads fault them in together
/// (measured at 89 200 unknowns: the threads' parts took 690–850 ms on fresh memory and
/// 250–290 ms on memory touched before); a kept array is only cleared.
static WORK: Mutex<Option<(Vec<f64>, Vec<f64>)>> = Mutex::new(None);

/// `v` as `len` zeros, its memory reused.
fn zeroed(v: &mut Vec<f64>, len: usize) {
    v.clear();
    v.resize(len, 0.0);
}

/// What every supernode of a factorisation reads.
#[derive(Clone, Copy)]
struct Context<'a> {
    matrix: &'a SparseMatrix,
    transpose: &'a SparseMatrix,
    /// Position in the factors of every unknown of A.
    position: &'a [u32],
    supernode_of: &'a [u32],
    /// Smallest pivot kept.
    tiny: f64,
}

/// Scratch of one thread of a factorisation.
struct Workspace {
    /// Row of an index within the supernode being factorised ...
    map: Vec<u32>,
    /// ... valid where `mapped` holds that supernode (checks the structure).
    mapped: Vec<u32>,
    product: Vec<f64>,
    relative: Vec<usize>,
}

impl Workspace {
    fn new(n: usize) -> Self {
        Self {
            map: vec![0; n],
            mapped: vec![u32::MAX; n],
            product: Vec::new(),
            relative: Vec::new(),
        }
    }
}

/// A subtree's supernodes and their stretches of the f64 factors.
struct Stretch<'a> {
    supernodes: Range<usize>,
    lower: &'a mut [f64],
    upper: &'a mut [f64],
}

/// How the supernodes are shared between threads: disjoint subtrees of the elimination tree
/// (each a contiguous range of supernodes: the analysis numbers them in postorder), grouped
/// into bins of about equal work, and the rest — the supernodes above them, which their
/// updates reach — done after them, one by one. Found greedily: from the roots, up to 256
/// times, the largest subtree's root moves into the rest and its children into the bins
/// (longest first into the lightest bin); the split kept is the one whose longest bin plus
/// rest is shortest.
#[derive(Debug, Default)]
struct Schedule {
    /// Every bin's subtrees, ascending.
    bins: Vec<Vec<Range<usize>>>,
    /// The other supernodes, ascending.
    rest: Vec<u32>,
    /// Their columns, ascending.
    rest_columns: Vec<u32>,
    /// Work (stored entries) of the largest bin, and of the rest, over the whole.
    largest: f64,
    serial: f64,
}

impl Schedule {
    /// Splits the supernodes `begin`, with rows below their blocks `rows[rows_start[s]..]`
    /// and `work[s]` stored entries each, for `parts` threads; empty (all serial) where no
    /// split saves a tenth of the serial work or the numbering is not a postorder.
    fn new(
        begin: &[u32],
        rows_start: &[usize],
        rows: &[u32],
        work: &[usize],
        parts: usize,
    ) -> Self {
        let count = begin.len() - 1;
        if parts < 2 || count < 2 {
            return Self::default();
        }
        let mut supernode_of = vec![0u32; begin[count] as usize];
        for s in 0..count {
            supernode_of[begin[s] as usize..begin[s + 1] as usize].fill(s as u32);
        }
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); count];
        let mut roots = Vec::new();
        let (mut below, mut first, mut size) = (
            work.to_vec(),
            (0..count).collect::<Vec<_>>(),
            vec![1usize; count],
        );
        for s in 0..count {
            if rows_start[s] == rows_start[s + 1] {
                roots.push(s);
                continue;
            }
            let parent = supernode_of[rows[rows_start[s]] as usize] as usize;
            if parent <= s {
                return Self::default();
            }
            children[parent].push(s);
            below[parent] += below[s];
            size[parent] += size[s];
            first[parent] = first[parent].min(first[s]);
        }
        if (0..count).any(|s| s + 1 - first[s] != size[s]) {
            return Self::default();
        }
        let total: usize = work.iter().sum();
        let mut candidates = roots;
        let mut rest: Vec<usize> = Vec::new();
        let mut rest_work = 0;
        let mut best: Option<(usize, Vec<Vec<usize>>, Vec<usize>)> = None;
        for _ in 0..256 {
            // Longest subtree first into the lightest bin.
            let mut sorted = candidates.clone();
            sorted.sort_unstable_by_key(|&c| std::cmp::Reverse(below[c]));
            let mut bins: Vec<(usize, Vec<usize>)> = vec![(0, Vec::new()); parts];
            for c in sorted {
                let lightest = bins.iter_mut().min_by_key(|b| b.0).expect("parts ≥ 2");
                lightest.0 += below[c];
                lightest.1.push(c);
            }
            let cost = bins.iter().map(|b| b.0).max().unwrap_or(0) + rest_work;
            if best.as_ref().is_none_or(|b| cost < b.0) {
                best = Some((cost, bins.into_iter().map(|b| b.1).collect(), rest.clone()));
            }
            let Some(i) = (0..candidates.len()).max_by_key(|&i| below[candidates[i]]) else {
                break;
            };
            let heaviest = candidates.swap_remove(i);
            rest.push(heaviest);
            rest_work += work[heaviest];
            candidates.extend_from_slice(&children[heaviest]);
        }
        let Some((cost, bins, mut rest)) = best else {
            return Self::default();
        };
        if cost as f64 > 0.9 * total as f64 {
            return Self::default();
        }
        rest.sort_unstable();
        let rest_columns = rest.iter().flat_map(|&s| begin[s]..begin[s + 1]).collect();
        let largest = bins
            .iter()
            .map(|b| b.iter().map(|&c| below[c]).sum::<usize>())
            .max()
            .unwrap_or(0);
        let mut bins: Vec<Vec<Range<usize>>> = bins
            .into_iter()
            .map(|b| b.into_iter().map(|c| first[c]..c + 1).collect())
            .collect();
        bins.iter_mut()
            .for_each(|b| b.sort_unstable_by_key(|r| r.start));
        Self {
            bins,
            rest: rest.iter().map(|&s| s as u32).collect(),
            rest_columns,
            largest: largest as f64 / total as f64,
            serial: (cost - largest) as f64 / total as f64,
        }
    }
}

/// Panel width of [`factor_columns`].
const PANEL: usize = 32;

/// LU without interchanges of the m × w block of a supernode's columns, in place: the
/// diagonal block becomes unit L below its diagonal and U on and above it, the rows below
/// it L. Right-looking by panels of [`PANEL`] columns, so that most of the work is faer's
/// triangular solves and matrix products. Pivots below `tiny` become ±`tiny`; returns how
/// many did.
fn factor_columns(mut block: MatMut<'_, f64>, tiny: f64) -> usize {
    let (m, w) = (block.nrows(), block.ncols());
    let mut perturbed = 0;
    for k0 in (0..w).step_by(PANEL) {
        let k1 = (k0 + PANEL).min(w);
        for k in k0..k1 {
            let mut pivot = block[(k, k)];
            if pivot.abs() < tiny {
                pivot = if pivot < 0.0 { -tiny } else { tiny };
                block[(k, k)] = pivot;
                perturbed += 1;
            }
            let inverse = pivot.recip();
            block
                .rb_mut()
                .col_mut(k)
                .subrows_mut(k + 1, m - k - 1)
                .iter_mut()
                .for_each(|x| *x *= inverse);
            for j in k + 1..k1 {
                let u = block[(k, j)];
                if u != 0.0 {
                    let (source, mut target) = block.rb_mut().split_at_col_mut(j);
                    let source = source.rb().col(k).subrows(k + 1, m - k - 1);
                    target
                        .rb_mut()
                        .col_mut(0)
                        .subrows_mut(k + 1, m - k - 1)
                        .iter_mut()
                        .zip(source.iter())
                        .for_each(|(t, &l)| *t -= l * u);
                }
            }
        }
        if k1 < w {
            let (left, right) = block.rb_mut().split_at_col_mut(k1);
            let panel = left.rb().subcols(k0, k1 - k0);
            let (mut top, mut rest) = right.split_at_row_mut(k1);
            let mut u12 = top.rb_mut().subrows_mut(k0, k1 - k0);
            solve_unit_lower_triangular_in_place(
                panel.subrows(k0, k1 - k0),
                u12.rb_mut(),
                Par::Seq,
            );
            matmul(
                rest.rb_mut(),
                Accum::Add,
                panel.subrows(k1, m - k1),
                u12.rb(),
                -1.0,
                Par::Seq,
            );
        }
    }
    perturbed
}

/// A nested-dissection ordering of the graph of A + Aᵀ (METIS_NodeND, Karypis & Kumar
/// 1998, with METIS's default options and fixed seed: the same graph gives the same
/// ordering): the position-to-unknown and unknown-to-position arrays.
fn nested_dissection(
    matrix: &SparseMatrix,
    transpose: &SparseMatrix,
) -> Result<(Vec<usize>, Vec<usize>), String> {
    let n = matrix.size();
    let mut xadj: Vec<metis_sys::idx_t> = Vec::with_capacity(n + 1);
    let mut adjncy: Vec<metis_sys::idx_t> = Vec::with_capacity(2 * matrix.columns.len());
    xadj.push(0);
    let mut row = Vec::new();
    for r in 0..n {
        symmetric_row(matrix, transpose, r, |c| c != r, &mut row);
        adjncy.extend(row.iter().map(|&c| c as metis_sys::idx_t));
        xadj.push(adjncy.len() as metis_sys::idx_t);
    }
    let mut vertices = n as metis_sys::idx_t;
    let (mut forward, mut inverse) = (
        vec![0 as metis_sys::idx_t; n],
        vec![0 as metis_sys::idx_t; n],
    );
    // SAFETY: xadj has n + 1 entries and adjncy xadj[n]; perm and iperm have n; null
    // weights and options ask for METIS's defaults.
    let status = unsafe {
        metis_sys::METIS_NodeND(
            &mut vertices,
            xadj.as_mut_ptr(),
            adjncy.as_mut_ptr(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            forward.as_mut_ptr(),
            inverse.as_mut_ptr(),
        )
    };
    if status != metis_sys::rstatus_et_METIS_OK {
        return Err(format!("METIS_NodeND failed with status {status}"));
    }
    Ok((
        forward.iter().map(|&v| v as usize).collect(),
        inverse.iter().map(|&v| v as usize).collect(),
    ))
}

/// The upper triangle (diagonal included) of the pattern of A + Aᵀ, CSC, from A and Aᵀ:
/// column c holds the rows r ≤ c with a_rc or a_cr stored.
pub fn symmetric_pattern(
    matrix: &SparseMatrix,
    transpose: &SparseMatrix,
) -> SymbolicSparseColMat<usize> {
    let n = matrix.size();
    let (mut col_ptr, mut row_idx) = (vec![0usize], Vec::new());
    let mut column = Vec::new();
    for c in 0..n {
        // The rows above the diagonal, then the diagonal: sorted.
        symmetric_row(matrix, transpose, c, |r| r < c, &mut column);
        row_idx.extend_from_slice(&column);
        row_idx.push(c);
        col_ptr.push(row_idx.len());
    }
    SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx)
}

/// Row `r` of the pattern of A + Aᵀ (from A and Aᵀ in CSR), the columns that `keep`
/// accepts, sorted and each once, into `out`.
fn symmetric_row(
    matrix: &SparseMatrix,
    transpose: &SparseMatrix,
    r: usize,
    keep: impl Fn(usize) -> bool,
    out: &mut Vec<usize>,
) {
    out.clear();
    for a in [matrix, transpose] {
        let entries = &a.columns[a.row_offsets[r]..a.row_offsets[r + 1]];
        out.extend(entries.iter().map(|&c| c as usize).filter(|&c| keep(c)));
    }
    out.sort_unstable();
    out.dedup();
}

/// Σ aᵢ bᵢ in eight independent sums, so that the compiler may vectorise it (one running
/// sum is a chain of dependent additions, four cycles each).
fn dot<T: Stored>(a: &[T], b: &[T]) -> T {
    let mut sums = [T::default(); 8];
    let (chunks_a, chunks_b) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: T = chunks_a
        .remainder()
        .iter()
        .zip(chunks_b.remainder())
        .map(|(&x, &y)| x * y)
        .sum();
    for (x, y) in chunks_a.zip(chunks_b) {
        for l in 0..8 {
            sums[l] += x[l] * y[l];
        }
    }
    sums.iter().copied().sum::<T>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A non-symmetric 2D convection–diffusion matrix on a k × k grid (a negative diagonal),
    /// with its first row replaced by an algebraic one with a positive diagonal (a wall
    /// row).
    fn convection_diffusion(k: usize) -> SparseMatrix {
        let n = k * k;
        let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        for y in 0..k {
            for x in 0..k {
                let i = y * k + x;
                rows[i].push((i, -4.0 - 0.01 * (i % 7) as f64));
                let mut neighbour = |j: usize, v: f64| rows[i].push((j, v));
                if x > 0 {
                    neighbour(i - 1, 1.3);
                }
                if x + 1 < k {
                    neighbour(i + 1, 0.7);
                }
                if y > 0 {
                    neighbour(i - k, 1.1);
                }
                if y + 1 < k {
                    neighbour(i + k, 0.9);
                }
            }
        }
        // An algebraic row referring to two unknowns (a wall row), with positive diagonal.
        rows[0] = vec![(0, 2.0), (1, -1.0), (k, -1.0)];
        SparseMatrix::from_rows(rows)
    }

    /// A smooth exact solution and its right-hand side b = A x.
    fn manufactured(a: &SparseMatrix) -> (Vec<f64>, Vec<f64>) {
        let exact: Vec<f64> = (0..a.size())
            .map(|i| (0.3 * i as f64).sin() + 2.0)
            .collect();
        let mut b = vec![0.0; a.size()];
        a.multiply(&exact, &mut b);
        (exact, b)
    }

    /// max |exact − x|.
    fn largest_error(exact: &[f64], x: &[f64]) -> f64 {
        exact
            .iter()
            .zip(x)
            .map(|(e, x)| (e - x).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn solves_a_non_symmetric_system_to_single_precision() {
        let a = convection_diffusion(37);
        let lu = SymmetricLu::<f32>::new(&a).expect("factorised");
        assert_eq!(lu.perturbed, 0);
        assert!(lu.supernodes() > 1);
        let (exact, b) = manufactured(&a);
        let mut x = b.clone();
        lu.apply(&mut x);
        let error = largest_error(&exact, &x);
        // f32 factors of a matrix with condition ~1e3: a few 1e-5.
        assert!(error < 1e-4, "largest error {error:e}");
        // And it is not the identity: without the solve the error is O(1).
        assert!(exact.iter().zip(&b).any(|(e, b)| (e - b).abs() > 0.1));
    }

    /// The two threads' parts: a real split, an f64 solve as exact as an LU can be, and the
    /// same bits on one thread as on two.
    #[test]
    fn shares_the_tree_between_two_threads_to_the_same_bits() {
        let a = convection_diffusion(60);
        let (exact, b) = manufactured(&a);
        let solve = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| {
                let lu = SymmetricLu::<f64>::new(&a).expect("factorised");
                let mut x = b.clone();
                lu.apply(&mut x);
                (lu.split(), lu.lower.clone(), x)
            })
        };
        let ((largest, serial), lower, x) = solve(2);
        // Two parts of at most 60 % of the entries each, a rest of at most a third.
        assert!(largest < 0.6 && serial < 0.34, "split {largest} / {serial}");
        let error = largest_error(&exact, &x);
        assert!(error < 1e-10, "largest error {error:e}");
        let (_, lower_one, x_one) = solve(1);
        assert!(
            lower == lower_one,
            "factors differ between one and two threads"
        );
        assert!(x == x_one, "solutions differ between one and two threads");
    }

    /// A zero pivot, which row interchanges would avoid, is replaced and counted, and the
    /// factors still solve the system a GMRES sweep would see: finite, and exact on the
    /// rows the perturbed pivot does not reach.
    #[test]
    fn replaces_a_zero_pivot_and_counts_it() {
        // [[0, 1, 0], [1, 0, 0], [0, 0, 2]]: no LU without interchanges exists.
        let a = SparseMatrix::from_rows(vec![vec![(1, 1.0)], vec![(0, 1.0)], vec![(2, 2.0)]]);
        let lu = SymmetricLu::<f64>::new(&a).expect("factorised");
        assert_eq!(lu.perturbed, 1);
        let mut x = vec![1.0, 2.0, 4.0];
        lu.apply(&mut x);
        assert!(x.iter().all(|v| v.is_finite()), "{x:?}");
        assert_eq!(x[2], 2.0);
        // The pivot-free matrix needs none.
        let b = convection_diffusion(30);
        assert_eq!(
            SymmetricLu::<f64>::new(&b).expect("factorised").perturbed,
            0
        );
    }

    /// Nested dissection on a 2D grid: fewer entries than minimum degree, the same solve to
    /// f64 round-off, and the ordering kept for the next factorisation of a matrix with the
    /// same pattern (the same structure, not recomputed), dropped for another size.
    #[test]
    fn nested_dissection_stores_less_than_minimum_degree_and_is_kept() {
        let a = convection_diffusion(80);
        let (exact, b) = manufactured(&a);
        let amd = SymmetricLu::<f64>::ordered(&a, LuOrdering::Amd, None).expect("factorised");
        assert!(amd.ordering.is_none());
        let mut nested = SymmetricLu::<f64>::ordered(&a, LuOrdering::NestedDissection, None)
            .expect("factorised");
        assert!(
            nested.stored() < amd.stored(),
            "nested dissection {} entries, minimum degree {}",
            nested.stored(),
            amd.stored()
        );
        for lu in [&amd, &nested] {
            let mut x = b.clone();
            lu.apply(&mut x);
            let error = largest_error(&exact, &x);
            assert!(error < 1e-10, "largest error {error:e}");
        }
        let kept = nested.take_ordering().expect("an ordering to keep");
        let fresh = kept.fresh;
        assert_eq!(fresh, nested.stored());
        let again =
            SymmetricLu::<f64>::ordered(&a, LuOrdering::NestedDissection, Some(kept.clone()))
                .expect("factorised");
        let reused = again.ordering.as_ref().expect("kept");
        assert_eq!((reused.fresh, &reused.forward), (fresh, &kept.forward));
        assert_eq!(again.order, nested.order);
        // Another size: the kept ordering cannot serve and a new one is computed.
        let c = convection_diffusion(40);
        let other = SymmetricLu::<f64>::ordered(&c, LuOrdering::NestedDissection, Some(kept))
            .expect("factorised");
        assert_eq!(
            other.ordering.as_ref().map(|k| k.forward.len()),
            Some(c.size())
        );
    }
}
