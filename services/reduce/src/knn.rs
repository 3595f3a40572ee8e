//! Brute-force neighbour search over the training vectors.
//!
//! Descriptors are ~1000-dimensional, where k-d trees prune nothing, so the n x n squared
//! distances are formed block by block from one matrix product (faer's SIMD gemm,
//! `‖a‖² + ‖b‖² − 2a·b`) and never stored whole. The data is centred first so the
//! cancellation in that formula stays small; distances of the selected neighbours are then
//! recomputed exactly ([`sq_dist`]) so edge weights carry no cancellation error.

use faer::{Accum, Mat, MatRef, Par};
use rayon::prelude::*;

/// Rows per gemm block: a 4000 x 128 f32 block is 2 MB, small enough to stay in cache-ish
/// memory per thread while keeping the product large enough for gemm to be efficient.
const BLOCK: usize = 128;

/// Exact squared Euclidean distance. Eight independent lanes let the compiler vectorise;
/// the final sum is in a fixed order so results are deterministic.
#[inline(always)]
pub(crate) fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    lanes8(a, b, |x, y| (x - y) * (x - y))
}

/// Dot product with the same lane structure as [`sq_dist`].
#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    lanes8(a, b, |x, y| x * y)
}

/// `Σ f(a_i, b_i)` over the common length: lane `l` sums the elements `i ≡ l (mod 8)`, the
/// lanes are added as a fixed tree, then the tail. Fixed-size chunks keep each lane in one
/// register slot (no shuffles).
#[inline(always)]
fn lanes8(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f32 {
    let n = a.len().min(b.len());
    let (ca, ta) = a[..n].as_chunks::<8>();
    let (cb, tb) = b[..n].as_chunks::<8>();
    let mut acc = [0f32; 8];
    for (x, y) in ca.iter().zip(cb) {
        for (a, (&x, &y)) in acc.iter_mut().zip(x.iter().zip(y)) {
            *a += f(x, y);
        }
    }
    // Seen through `black_box`, LLVM no longer lays the lanes out for the pairwise tree
    // below, which made it shuffle 128-bit halves in every step of the loop (half the time
    // of `transform` went there); now one 256-bit add per chunk under AVX2. Same sums.
    let acc = std::hint::black_box(acc);
    let tail: f32 = ta.iter().zip(tb).map(|(x, y)| f(*x, *y)).sum();
    let s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    s + tail
}

/// A bounded, sorted list of the `cap` smallest `(distance, index)` pairs seen so far.
/// Ties are broken by index so the result does not depend on visiting order.
pub(crate) struct TopK<'a> {
    buf: &'a mut [(f32, u32)],
    len: usize,
}

impl<'a> TopK<'a> {
    pub(crate) fn new(buf: &'a mut [(f32, u32)]) -> Self {
        Self { buf, len: 0 }
    }

    #[inline]
    fn less(a: (f32, u32), b: (f32, u32)) -> bool {
        a.0 < b.0 || (a.0 == b.0 && a.1 < b.1)
    }

    /// The current worst accepted distance (infinite while not full).
    #[inline]
    pub(crate) fn bound(&self) -> f32 {
        if self.len < self.buf.len() {
            f32::INFINITY
        } else {
            self.buf.last().map_or(f32::INFINITY, |w| w.0)
        }
    }

    #[inline]
    pub(crate) fn push(&mut self, d: f32, i: u32) {
        let cap = self.buf.len();
        if cap == 0 {
            return;
        }
        let item = (d, i);
        let mut pos = if self.len < cap {
            self.len += 1;
            self.len - 1
        } else if Self::less(item, self.buf[cap - 1]) {
            cap - 1
        } else {
            return;
        };
        while pos > 0 && Self::less(item, self.buf[pos - 1]) {
            self.buf[pos] = self.buf[pos - 1];
            pos -= 1;
        }
        self.buf[pos] = item;
    }

    pub(crate) fn as_slice(&self) -> &[(f32, u32)] {
        &self.buf[..self.len]
    }
}

/// The `k` smallest pairs (as [`TopK`] orders them) of many, for large `k`: pairs are
/// appended unsorted, and whenever the buffer (at least `2k`; `4k` did best for the
/// embedding's search) fills, a selection keeps the `k` smallest and tightens
/// [`SelectK::bound`]; [`SelectK::finish`] sorts them. The same pairs in the same order as
/// [`TopK`], without its insertion shifts (up to `k` per pair, most of the out-of-sample
/// embedding's neighbour search at `k` = 64).
pub(crate) struct SelectK<'a> {
    buf: &'a mut [(f32, u32)],
    k: usize,
    len: usize,
    bound: f32,
}

impl<'a> SelectK<'a> {
    /// `buf.len()` must be at least `2k` (it is clamped to that use otherwise).
    pub(crate) fn new(buf: &'a mut [(f32, u32)], k: usize) -> Self {
        let k = k.min(buf.len() / 2);
        Self {
            buf,
            k,
            len: 0,
            bound: f32::INFINITY,
        }
    }

    fn order(a: &(f32, u32), b: &(f32, u32)) -> std::cmp::Ordering {
        use std::cmp::Ordering;
        if TopK::less(*a, *b) {
            Ordering::Less
        } else if TopK::less(*b, *a) {
            Ordering::Greater
        } else {
            Ordering::Equal
        }
    }

    /// No pair farther than this can be among the `k` smallest.
    #[inline]
    pub(crate) fn bound(&self) -> f32 {
        self.bound
    }

    fn compact(&mut self) {
        if self.k == 0 {
            self.len = 0;
            return;
        }
        if self.len > self.k {
            self.buf[..self.len].select_nth_unstable_by(self.k - 1, Self::order);
            self.len = self.k;
        }
        if self.len == self.k {
            self.bound = self.buf[self.k - 1].0;
        }
    }

    #[inline(always)]
    pub(crate) fn push(&mut self, d: f32, i: u32) {
        if self.len == self.buf.len() {
            self.compact();
        }
        if let Some(slot) = self.buf.get_mut(self.len) {
            *slot = (d, i);
            self.len += 1;
        }
    }

    /// The `k` smallest, sorted.
    pub(crate) fn finish(&mut self) -> &[(f32, u32)] {
        self.compact();
        self.buf[..self.len].sort_unstable_by(Self::order);
        &self.buf[..self.len]
    }
}

/// Centred copy of the training data with squared row norms, for the gemm distance blocks.
pub(crate) struct Centred {
    pub data: Vec<f32>,
    pub norms: Vec<f32>,
    pub n: usize,
    pub dim: usize,
}

impl Centred {
    pub(crate) fn new(data: &[f32], dim: usize, mean: &[f32]) -> Self {
        let n = data.len() / dim;
        let mut c = data.to_vec();
        c.par_chunks_mut(dim).for_each(|row| {
            for (x, m) in row.iter_mut().zip(mean) {
                *x -= m;
            }
        });
        let norms = c.par_chunks(dim).map(|r| dot(r, r)).collect();
        Self {
            data: c,
            norms,
            n,
            dim,
        }
    }

    /// Calls `f(i, d2)` for every row `i`, where `d2[j]` is the (gemm-approximate) squared
    /// distance from row `i` to row `j`. Blocks run in parallel; each block's product is
    /// sequential, so every value is computed the same way whatever the thread count.
    pub(crate) fn for_each_row<R, F>(&self, f: F) -> Vec<R>
    where
        R: Send,
        F: Fn(usize, &[f32]) -> R + Sync,
    {
        let (n, dim) = (self.n, self.dim);
        let all = MatRef::from_row_major_slice(&self.data, n, dim);
        let starts: Vec<usize> = (0..n).step_by(BLOCK).collect();
        let blocks: Vec<Vec<R>> = starts
            .par_iter()
            .map(|&i0| {
                let i1 = (i0 + BLOCK).min(n);
                let b = i1 - i0;
                let blk = MatRef::from_row_major_slice(&self.data[i0 * dim..i1 * dim], b, dim);
                // n x b, column-major: column r holds the dot products of row i0 + r.
                let mut g = Mat::<f32>::zeros(n, b);
                faer::linalg::matmul::matmul(
                    g.as_mut(),
                    Accum::Replace,
                    all,
                    blk.transpose(),
                    1.0f32,
                    Par::Seq,
                );
                let mut out = Vec::with_capacity(b);
                for r in 0..b {
                    let i = i0 + r;
                    let ni = self.norms[i];
                    let col = g.col_as_slice_mut(r);
                    for (v, nj) in col.iter_mut().zip(&self.norms) {
                        *v = (ni + nj - 2.0 * *v).max(0.0);
                    }
                    col[i] = 0.0;
                    out.push(f(i, col));
                }
                out
            })
            .collect();
        blocks.into_iter().flatten().collect()
    }
}

/// The `k` nearest neighbours of every training row (itself excluded), sorted by distance,
/// with exact Euclidean (not squared) distances.
pub(crate) fn knn(c: &Centred, k: usize) -> Vec<Vec<(f32, u32)>> {
    let dim = c.dim;
    c.for_each_row(|i, d2| {
        let mut buf = vec![(0f32, 0u32); k];
        let mut top = TopK::new(&mut buf);
        for (j, &d) in d2.iter().enumerate() {
            if j != i && d <= top.bound() {
                top.push(d, j as u32);
            }
        }
        let a = &c.data[i * dim..(i + 1) * dim];
        let mut nb: Vec<(f32, u32)> = top
            .as_slice()
            .iter()
            .map(|&(_, j)| {
                let j_us = j as usize;
                (sq_dist(a, &c.data[j_us * dim..(j_us + 1) * dim]).sqrt(), j)
            })
            .collect();
        nb.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        nb
    })
}

/// For every row, the nearest row lying in a different component (`None` if there is none),
/// with its exact distance. One Borůvka round of the component-joining step.
pub(crate) fn nearest_foreign(c: &Centred, comp: &[usize]) -> Vec<Option<(f32, u32)>> {
    let dim = c.dim;
    c.for_each_row(|i, d2| {
        let mut best: Option<(f32, u32)> = None;
        for (j, &d) in d2.iter().enumerate() {
            if comp[j] != comp[i] && best.is_none_or(|b| d < b.0) {
                best = Some((d, j as u32));
            }
        }
        best.map(|(_, j)| {
            let j_us = j as usize;
            let a = &c.data[i * dim..(i + 1) * dim];
            (sq_dist(a, &c.data[j_us * dim..(j_us + 1) * dim]).sqrt(), j)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The buffered selection keeps the same pairs in the same order as the sorted list,
    /// ties (equal distances, broken by index) included, whatever the buffer's size.
    #[test]
    fn select_k_equals_top_k() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (n, k, spare) in [
            (4000, 64, 4),
            (500, 64, 2),
            (50, 64, 4),
            (1000, 1, 2),
            (300, 7, 3),
        ] {
            // Few distinct distances, so many ties.
            let items: Vec<(f32, u32)> = (0..n)
                .map(|i| (rng.random_range(0..40) as f32 * 0.25, i as u32))
                .collect();
            let mut tb = vec![(0f32, 0u32); k];
            let mut top = TopK::new(&mut tb);
            let mut sb = vec![(0f32, 0u32); spare * k];
            let mut sel = SelectK::new(&mut sb, k);
            for &(d, i) in &items {
                if d <= top.bound() {
                    top.push(d, i);
                }
                if d <= sel.bound() {
                    sel.push(d, i);
                }
            }
            assert_eq!(sel.finish(), top.as_slice(), "n {n}, k {k}");
            assert_eq!(top.as_slice().len(), k.min(n));
        }
    }
}
