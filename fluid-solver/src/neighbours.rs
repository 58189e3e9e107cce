//! Neighbour search on a uniform cell grid (cell size = kernel support), in parallel.
//!
//! The result is a CSR list: the neighbours of particle `i` (itself excluded) are
//! `indices[offsets[i]..offsets[i + 1]]`, in a deterministic order. Every per-pair array
//! of the solver (operator weights) uses the same offsets.

use crate::kernel::Kernel;
use crate::particles::Particles;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Neighbour lists in CSR form.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Neighbours {
    /// `len + 1` offsets into `indices`.
    pub offsets: Vec<usize>,
    /// Neighbour particle indices.
    pub indices: Vec<u32>,
    /// The kernel's F(|x_j − x_i|) = W′/r of every pair, from [`Neighbours::measure`]
    /// (empty before): the step's operators read it instead of evaluating the kernel again.
    /// It holds for the positions of that call only.
    #[serde(skip)]
    factors: Vec<f64>,
}

impl Neighbours {
    /// Neighbours of particle `i`.
    #[inline]
    pub fn of(&self, i: usize) -> &[u32] {
        &self.indices[self.offsets[i]..self.offsets[i + 1]]
    }

    /// The pair range of particle `i` (indices into per-pair arrays).
    #[inline]
    pub fn range(&self, i: usize) -> std::ops::Range<usize> {
        self.offsets[i]..self.offsets[i + 1]
    }

    /// (pair index, neighbour index) of every neighbour of particle `i`: the pair index
    /// addresses the per-pair arrays (operator weights).
    #[inline]
    pub fn pairs(&self, i: usize) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.range(i).zip(self.of(i)).map(|(k, &j)| (k, j as usize))
    }

    /// Total number of pairs.
    pub fn pair_count(&self) -> usize {
        self.indices.len()
    }

    /// All particles within `radius` of every particle.
    pub fn build<const D: usize>(particles: &Particles<D>, radius: f64) -> Self {
        let n = particles.len();
        if n == 0 {
            return Self {
                offsets: vec![0],
                ..Self::default()
            };
        }
        let grid = CellGrid::build(particles, radius);
        let radius_squared = radius * radius;
        const CHUNK: usize = 2048;
        let chunks: Vec<(Vec<u32>, Vec<u32>)> = (0..n.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                let range = c * CHUNK..((c + 1) * CHUNK).min(n);
                let mut counts = Vec::with_capacity(range.len());
                let mut list = Vec::with_capacity(range.len() * 32);
                for i in range {
                    let before = list.len();
                    let xi = particles.x(i);
                    grid.for_each_candidate(&xi, |j| {
                        if j as usize != i {
                            let xj = particles.x(j as usize);
                            let mut r2 = 0.0;
                            for a in 0..D {
                                r2 += (xj[a] - xi[a]) * (xj[a] - xi[a]);
                            }
                            if r2 < radius_squared {
                                list.push(j);
                            }
                        }
                    });
                    counts.push((list.len() - before) as u32);
                }
                (counts, list)
            })
            .collect();
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        let total: usize = chunks.iter().map(|c| c.1.len()).sum();
        let mut indices = Vec::with_capacity(total);
        for (counts, list) in chunks {
            for c in counts {
                let last = *offsets.last().expect("starts with 0");
                offsets.push(last + c as usize);
            }
            indices.extend_from_slice(&list);
        }
        Self {
            offsets,
            indices,
            ..Self::default()
        }
    }

    /// Evaluates the kernel once for every pair at the particles' present positions:
    /// F(|x_j − x_i|), with the length as [`crate::operators::distance`] gives it and F as
    /// [`Kernel::gradient_factor`] does (the same operations, so the same bits), for
    /// [`Neighbours::factors`]. The free-surface detection and the operator weights of a
    /// step each evaluated F of every pair before.
    pub fn measure<const D: usize>(&mut self, particles: &Particles<D>, kernel: &Kernel) {
        const CHUNK: usize = 2048;
        let n = self.offsets.len().saturating_sub(1);
        let mut factors = crate::allocator::zeroed(self.pair_count());
        let mut parts = Vec::with_capacity(n.div_ceil(CHUNK));
        let mut rest = &mut factors[..];
        for start in (0..n).step_by(CHUNK) {
            let rows = start..(start + CHUNK).min(n);
            let count = self.offsets[rows.end] - self.offsets[rows.start];
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(count);
            rest = tail;
            parts.push((rows, head));
        }
        parts.into_par_iter().for_each(|(rows, out)| {
            let base = self.offsets[rows.start];
            // The lengths first (into `out`), then F of all of them in one vector loop.
            for i in rows {
                let xi = particles.x(i);
                let range = self.offsets[i] - base..self.offsets[i + 1] - base;
                for (length, &j) in out[range].iter_mut().zip(self.of(i)) {
                    *length = crate::operators::distance(&xi, &particles.x(j as usize));
                }
            }
            kernel.gradient_factors(out);
        });
        self.factors = factors;
    }

    /// F of the pairs of particle `i`, from [`Neighbours::measure`] (`None` without it).
    #[inline]
    pub fn factors(&self, i: usize) -> Option<&[f64]> {
        (self.factors.len() == self.indices.len()).then(|| &self.factors[self.range(i)])
    }
}

/// Particles sorted into cubic cells of edge `cell` over their bounding box.
struct CellGrid<const D: usize> {
    origin: [f64; D],
    cell: f64,
    counts: [usize; D],
    /// `cells + 1` offsets into `sorted`.
    starts: Vec<u32>,
    sorted: Vec<u32>,
}

impl<const D: usize> CellGrid<D> {
    fn build(particles: &Particles<D>, cell: f64) -> Self {
        let n = particles.len();
        let mut lo = [f64::INFINITY; D];
        let mut hi = [f64::NEG_INFINITY; D];
        for i in 0..n {
            let x = particles.x(i);
            for a in 0..D {
                lo[a] = lo[a].min(x[a]);
                hi[a] = hi[a].max(x[a]);
            }
        }
        let counts: [usize; D] =
            std::array::from_fn(|a| (((hi[a] - lo[a]) / cell).floor() as usize + 1).max(1));
        let total: usize = counts.iter().product();
        let mut grid = Self {
            origin: lo,
            cell,
            counts,
            starts: vec![0; total + 1],
            sorted: vec![0; n],
        };
        let cell_of: Vec<u32> = (0..n)
            .into_par_iter()
            .map(|i| grid.cell_index(&particles.x(i)) as u32)
            .collect();
        for &c in &cell_of {
            grid.starts[c as usize + 1] += 1;
        }
        for c in 0..total {
            grid.starts[c + 1] += grid.starts[c];
        }
        let mut fill = grid.starts.clone();
        for (i, &c) in cell_of.iter().enumerate() {
            grid.sorted[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
        grid
    }

    fn coordinates(&self, x: &[f64; D]) -> [usize; D] {
        std::array::from_fn(|a| {
            (((x[a] - self.origin[a]) / self.cell).floor().max(0.0) as usize)
                .min(self.counts[a] - 1)
        })
    }

    fn cell_index(&self, x: &[f64; D]) -> usize {
        let c = self.coordinates(x);
        let mut index = 0;
        for a in (0..D).rev() {
            index = index * self.counts[a] + c[a];
        }
        index
    }

    /// Calls `visit` with every particle in the 3^D cells around `x`.
    fn for_each_candidate(&self, x: &[f64; D], mut visit: impl FnMut(u32)) {
        let c = self.coordinates(x);
        let combinations = 3usize.pow(D as u32);
        'offsets: for code in 0..combinations {
            let mut rest = code;
            let mut index = 0;
            let mut cell = [0usize; D];
            for a in 0..D {
                let k = c[a] as isize + (rest % 3) as isize - 1;
                rest /= 3;
                if k < 0 || k >= self.counts[a] as isize {
                    continue 'offsets;
                }
                cell[a] = k as usize;
            }
            for a in (0..D).rev() {
                index = index * self.counts[a] + cell[a];
            }
            for &j in &self.sorted[self.starts[index] as usize..self.starts[index + 1] as usize] {
                visit(j);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The measured factors are those of the kernel at the distance, bit for bit, and a list
    /// that was not measured has none.
    #[test]
    fn measured_factors_equal_the_kernel_at_the_distance() {
        let points: Vec<([f64; 2], f64)> = (0..400)
            .map(|k| {
                let (x, y) = ((k % 20) as f64, (k / 20) as f64);
                ([0.01 * x + 1e-4 * (y * 0.7).sin(), 0.01 * y], 1e-4)
            })
            .collect();
        let particles = Particles::<2>::from_parts(&points, &[], &[]);
        let kernel = Kernel::new(crate::kernel::KernelShape::WendlandC2, 0.013, 2);
        let mut list = Neighbours::build(&particles, kernel.support_radius());
        assert!(list.factors(0).is_none());
        list.measure(&particles, &kernel);
        for i in 0..points.len() {
            let factors = list.factors(i).expect("measured");
            for (&j, f) in list.of(i).iter().zip(factors) {
                let r = crate::operators::distance(&particles.x(i), &particles.x(j as usize));
                assert_eq!(f.to_bits(), kernel.gradient_factor(r).to_bits());
            }
        }
    }

    /// The grid search finds exactly the pairs a brute-force search finds.
    #[test]
    fn grid_search_matches_brute_force() {
        let mut seed = 7u64;
        let mut random = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let points: Vec<([f64; 3], f64)> = (0..600)
            .map(|_| ([random(), random() * 0.5, random()], 1.0))
            .collect();
        let particles = Particles::<3>::from_parts(&points, &[], &[]);
        let radius = 0.13;
        let list = Neighbours::build(&particles, radius);
        for i in 0..points.len() {
            let mut found: Vec<u32> = list.of(i).to_vec();
            found.sort();
            let expected: Vec<u32> = (0..points.len() as u32)
                .filter(|&j| {
                    let (a, b) = (points[i].0, points[j as usize].0);
                    j as usize != i
                        && (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>() < radius * radius
                })
                .collect();
            assert_eq!(found, expected, "particle {i}");
        }
    }
}
