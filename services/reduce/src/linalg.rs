//! Small dense linear algebra: symmetric eigendecomposition and the PCA search basis.

use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::evd::{self, ComputeEigenvectors};
use faer::{Accum, Mat, MatRef, Par};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::ReduceError;
use crate::knn::Centred;

/// Eigenpairs of a symmetric matrix, largest eigenvalue first. Runs sequentially so the
/// result does not depend on the thread count; each eigenvector's sign is fixed so its
/// largest-magnitude entry is positive (the decomposition leaves the sign free).
pub(crate) fn sym_eig_desc(a: &Mat<f64>) -> Result<(Vec<f64>, Mat<f64>), ReduceError> {
    let n = a.nrows();
    let mut s = Diag::<f64>::zeros(n);
    let mut u = Mat::<f64>::zeros(n, n);
    let par = Par::Seq;
    let req =
        evd::self_adjoint_evd_scratch::<f64>(n, ComputeEigenvectors::Yes, par, Default::default());
    let mut mem = MemBuffer::new(req);
    evd::self_adjoint_evd(
        a.as_ref(),
        s.as_mut(),
        Some(u.as_mut()),
        par,
        MemStack::new(&mut mem),
        Default::default(),
    )
    .map_err(|e| ReduceError::Numerical(format!("eigendecomposition failed: {e:?}")))?;
    // faer sorts ascending; reverse.
    let vals: Vec<f64> = (0..n).rev().map(|i| s[i]).collect();
    let mut vecs = Mat::<f64>::zeros(n, n);
    for (c, src) in (0..n).rev().enumerate() {
        let mut big = (0usize, 0.0f64);
        for r in 0..n {
            if u[(r, src)].abs() > big.1 {
                big = (r, u[(r, src)].abs());
            }
        }
        let sign = if u[(big.0, src)] < 0.0 { -1.0 } else { 1.0 };
        for r in 0..n {
            vecs[(r, c)] = sign * u[(r, src)];
        }
    }
    Ok((vals, vecs))
}

/// Rows sampled for the PCA of the search basis.
const PCA_SAMPLE: usize = 256;

/// A `p x dim` orthonormal basis (row-major) of the leading principal directions of the
/// centred data, estimated from a seeded sample of rows via the sample's Gram matrix.
///
/// The basis only pre-filters neighbour candidates for out-of-sample embedding (exact
/// distances re-rank them), so a sample PCA is enough and costs ~s²·dim instead of n·dim².
/// Returns fewer than `p` rows if the sample spans fewer directions.
pub(crate) fn pca_basis(c: &Centred, p: usize, seed: u64) -> Result<Vec<f32>, ReduceError> {
    let (n, dim) = (c.n, c.dim);
    let s = n.min(PCA_SAMPLE.max(4 * p));
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9E37_79B9_7F4A_7C15);
    let mut idx = rand::seq::index::sample(&mut rng, n, s).into_vec();
    idx.sort_unstable();
    let mut xs = Vec::with_capacity(s * dim);
    for &i in &idx {
        xs.extend_from_slice(&c.data[i * dim..(i + 1) * dim]);
    }
    let xs = MatRef::from_row_major_slice(&xs, s, dim);
    let mut g = Mat::<f32>::zeros(s, s);
    faer::linalg::matmul::matmul(
        g.as_mut(),
        Accum::Replace,
        xs,
        xs.transpose(),
        1.0f32,
        Par::Seq,
    );
    let g64 = Mat::<f64>::from_fn(s, s, |i, j| 0.5 * f64::from(g[(i, j)] + g[(j, i)]));
    let (vals, vecs) = sym_eig_desc(&g64)?;
    let top = vals.first().copied().unwrap_or(0.0);
    let keep = vals
        .iter()
        .take(p)
        .take_while(|&&v| v > 1e-9 * top && v > 0.0)
        .count();
    let mut basis = vec![0f32; keep * dim];
    for (c_i, row) in basis.chunks_mut(dim).enumerate() {
        let inv = 1.0 / vals[c_i].sqrt();
        for (r, &i_w) in (0..s).zip(vecs.col(c_i).iter()) {
            let w = (i_w * inv) as f32;
            for (b, x) in row.iter_mut().zip(xs.row(r).iter()) {
                *b += w * x;
            }
        }
    }
    Ok(basis)
}
