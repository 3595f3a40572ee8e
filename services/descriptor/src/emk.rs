//! Codebooks (k-means) and efficient match kernel pooling (Bo & Sminchisescu 2009).
//!
//! EMK maps a set of patch descriptors `X` to `Φ(X) = G · mean_{x ∈ X} k_C(x)`, where
//! `k_C(x) = [exp(-γ |x - c_j|²)]_j` over the codebook and `GᵀG = K_CC⁻¹`, so `Φ(X)·Φ(Y)` is the
//! Nyström approximation of the mean match kernel. `G` is linear, so it is applied once per
//! pyramid cell after averaging (not per patch).

use faer::{Accum, Mat, MatMut, MatRef, Par};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::{DescriptorError, FamilyPatches};

/// A learned codebook of one patch family.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Codebook {
    /// `FAMILY_*` id.
    pub family: u32,
    pub dim: usize,
    /// `k * dim`, row-major.
    pub words: Vec<f32>,
    /// EMK kernel width: the inverse of the mean squared distance of training patches to their
    /// nearest word, so the typical best match scores `e⁻¹`.
    pub gamma: f32,
}

impl Codebook {
    pub fn len(&self) -> usize {
        self.words.len().checked_div(self.dim).unwrap_or(0)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Eigenvalues of `K_CC` below this fraction of the largest get no EMK dimension (their
/// inverse square roots would amplify noise); those output entries stay 0.
const EMK_MIN_REL_EIG: f64 = 1e-6;

/// `A Bᵀ` for row-major `a` (`n x d`) and `b` (`k x d`), single-threaded (deterministic, and the
/// stage parallelises across segments instead).
fn gram(a: &[f32], n: usize, b: &Mat<f32>) -> Mat<f32> {
    let d = b.ncols();
    let am = MatRef::from_row_major_slice(a, n, d);
    let mut out = Mat::<f32>::zeros(n, b.nrows());
    faer::linalg::matmul::matmul(
        out.as_mut(),
        Accum::Replace,
        am,
        b.transpose(),
        1.0f32,
        Par::Seq,
    );
    out
}

fn to_mat(words: &[f32], k: usize, d: usize) -> Mat<f32> {
    Mat::from_fn(k, d, |i, j| words[i * d + j])
}

fn sq_norms(x: &[f32], d: usize) -> Vec<f32> {
    x.chunks_exact(d)
        .map(|r| r.iter().map(|v| v * v).sum())
        .collect()
}

/// Lloyd's k-means from `k` distinct random samples; returns the words and the EMK γ.
pub(crate) fn kmeans(
    data: &[f32],
    dim: usize,
    k: usize,
    iterations: usize,
    seed: u64,
) -> Result<(Vec<f32>, f32), DescriptorError> {
    let n = data.len() / dim.max(1);
    if n < k || k == 0 {
        return Err(DescriptorError::Learn(format!(
            "{n} training patches cannot make a codebook of {k} words"
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Partial Fisher-Yates: k distinct starting samples.
    let mut idx: Vec<usize> = (0..n).collect();
    for i in 0..k {
        let j = rng.random_range(i..n);
        idx.swap(i, j);
    }
    let mut words: Vec<f32> = idx[..k]
        .iter()
        .flat_map(|&i| data[i * dim..(i + 1) * dim].iter().copied())
        .collect();
    let xn = sq_norms(data, dim);
    let mut assign = vec![0usize; n];
    let mut mean_d2 = 0f64;
    for it in 0..=iterations {
        let wm = to_mat(&words, k, dim);
        let wn = sq_norms(&words, dim);
        let mut changed = 0usize;
        let mut total = 0f64;
        const CHUNK: usize = 4096;
        for start in (0..n).step_by(CHUNK) {
            let m = CHUNK.min(n - start);
            let g = gram(&data[start * dim..(start + m) * dim], m, &wm);
            for r in 0..m {
                let (mut best, mut bd) = (0usize, f32::INFINITY);
                for j in 0..k {
                    let d = wn[j] - 2.0 * g[(r, j)];
                    if d < bd {
                        bd = d;
                        best = j;
                    }
                }
                total += (bd + xn[start + r]).max(0.0) as f64;
                if assign[start + r] != best || it == 0 {
                    changed += 1;
                }
                assign[start + r] = best;
            }
        }
        mean_d2 = total / n as f64;
        if it == iterations || changed == 0 {
            break;
        }
        let mut sums = vec![0f64; k * dim];
        let mut counts = vec![0usize; k];
        for (i, &a) in assign.iter().enumerate() {
            counts[a] += 1;
            for (s, v) in sums[a * dim..(a + 1) * dim]
                .iter_mut()
                .zip(&data[i * dim..(i + 1) * dim])
            {
                *s += *v as f64;
            }
        }
        for j in 0..k {
            // An empty cluster keeps its word.
            if counts[j] > 0 {
                for t in 0..dim {
                    words[j * dim + t] = (sums[j * dim + t] / counts[j] as f64) as f32;
                }
            }
        }
    }
    if words.iter().any(|v| !v.is_finite()) {
        return Err(DescriptorError::Learn(
            "k-means produced non-finite words".into(),
        ));
    }
    let gamma = if mean_d2 > 1e-12 {
        (1.0 / mean_d2) as f32
    } else {
        1.0
    };
    Ok((words, gamma))
}

/// Run-time form of a codebook: words as a matrix and the EMK projection `G`.
pub(crate) struct Emk {
    k: usize,
    dim: usize,
    words: Mat<f32>,
    wn: Vec<f32>,
    gamma: f32,
    /// `k x k`, row `i` = `λ_i^(-1/2) u_iᵀ`.
    g: Mat<f32>,
}

impl Emk {
    pub fn new(cb: &Codebook) -> Result<Self, DescriptorError> {
        let (k, dim) = (cb.len(), cb.dim);
        let wn = sq_norms(&cb.words, dim);
        let g64 = cb.gamma as f64;
        let kcc = |i: usize, j: usize| {
            let d2: f64 = (0..dim)
                .map(|t| (cb.words[i * dim + t] as f64 - cb.words[j * dim + t] as f64).powi(2))
                .sum();
            (-g64 * d2).exp()
        };
        let e = crate::basis::sym_eig(k, kcc)?;
        let top = e.vals.first().copied().unwrap_or(0.0);
        let mut g = Mat::<f32>::zeros(k, k);
        for (i, (l, u)) in e.vals.iter().zip(&e.vecs).enumerate() {
            if *l > top * EMK_MIN_REL_EIG && *l > 0.0 {
                let s = 1.0 / l.sqrt();
                for j in 0..k {
                    g[(i, j)] = (s * u[j]) as f32;
                }
            }
        }
        Ok(Self {
            k,
            dim,
            words: to_mat(&cb.words, k, dim),
            wn,
            gamma: cb.gamma,
            g,
        })
    }

    /// Pyramid-pooled EMK features of one family, L2-normalised as a block (zeros when the
    /// segment has no patch of this family).
    pub fn pool(&self, fp: &FamilyPatches, pyramid: &[u32]) -> Result<Vec<f32>, DescriptorError> {
        crate::extract::simd(
            #[inline(always)]
            || self.pool_body(fp, pyramid),
        )
    }

    #[inline(always)]
    fn pool_body(&self, fp: &FamilyPatches, pyramid: &[u32]) -> Result<Vec<f32>, DescriptorError> {
        let nc = cells(pyramid);
        let k = self.k;
        let n = fp.len();
        if n == 0 {
            return Ok(vec![0.0; nc * k]);
        }
        if fp.dim != self.dim || fp.values.len() != n * self.dim || fp.positions.len() != n {
            return Err(DescriptorError::Model(format!(
                "patch dimension {} does not match codebook dimension {}",
                fp.dim, self.dim
            )));
        }
        let xn = sq_norms(&fp.values, self.dim);
        // Row-major `n x k` Gram matrix, turned in place into the kernel values.
        let mut kv = vec![0f32; n * k];
        faer::linalg::matmul::matmul(
            MatMut::from_row_major_slice_mut(&mut kv, n, k),
            Accum::Replace,
            MatRef::from_row_major_slice(&fp.values, n, self.dim),
            self.words.transpose(),
            1.0f32,
            Par::Seq,
        );
        let mut acc = vec![0f32; nc * k];
        let mut counts = vec![0u32; nc];
        for ((row, &x), &[u, v]) in kv.chunks_exact_mut(k).zip(&xn).zip(&fp.positions) {
            for (g, &w) in row.iter_mut().zip(&self.wn) {
                *g = -self.gamma * (x + w - 2.0 * *g).max(0.0);
            }
            exp_neg_in_place(row);
            let mut base = 0usize;
            for &l in pyramid {
                let l = l as usize;
                let cx = ((u * l as f32) as usize).min(l - 1);
                let cy = ((v * l as f32) as usize).min(l - 1);
                let cell = base + cy * l + cx;
                counts[cell] += 1;
                for (a, x) in acc[cell * k..(cell + 1) * k].iter_mut().zip(row.iter()) {
                    *a += x;
                }
                base += l * l;
            }
        }
        for (cell, &cnt) in acc.chunks_exact_mut(k).zip(&counts) {
            if cnt > 0 {
                let inv = 1.0 / cnt as f32;
                cell.iter_mut().for_each(|a| *a *= inv);
            }
        }
        let mut out = vec![0f32; nc * k];
        faer::linalg::matmul::matmul(
            MatMut::from_row_major_slice_mut(&mut out, nc, k),
            Accum::Replace,
            MatRef::from_row_major_slice(&acc, nc, k),
            self.g.transpose(),
            1.0f32,
            Par::Seq,
        );
        l2_normalise(&mut out);
        Ok(out)
    }
}

/// `x ↦ eˣ` for `x ≤ 0`, in place and vectorised: libm's `expf` is a call per value and
/// takes a slow path on underflow, which most far codebook words hit (it was 80 % of pooling).
#[inline(always)]
pub(crate) fn exp_neg_in_place(v: &mut [f32]) {
    for x in v.iter_mut() {
        *x = depthflow_runtime::fastmath::exp_neg(*x);
    }
}

pub(crate) fn cells(pyramid: &[u32]) -> usize {
    pyramid.iter().map(|&l| (l * l) as usize).sum()
}

pub(crate) fn l2_normalise(v: &mut [f32]) {
    let n = v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    if n > 1e-12 {
        v.iter_mut().for_each(|x| *x = (*x as f64 / n) as f32);
    }
}
