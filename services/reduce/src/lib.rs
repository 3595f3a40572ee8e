//! depthflow reduce stage library: landmark Isomap (paper section 3.4).
//!
//! The paper reduces the depth kernel descriptors with Isomap. Plain Isomap needs all-pairs
//! geodesics and an n x n eigendecomposition and cannot embed a new segment, so this crate
//! implements its landmark form (de Silva & Tenenbaum 2003, "Global versus local methods in
//! nonlinear dimensionality reduction" / "Sparse multidimensional scaling using landmark
//! points"):
//!
//! 1. symmetrised kNN graph over the training vectors (brute force via gemm; disconnected
//!    components are joined by their closest pairs, with a warning),
//! 2. Dijkstra (petgraph) from the `m` landmarks only (random or MaxMin selection),
//! 3. classical MDS of the m x m squared landmark geodesics (faer eigendecomposition),
//! 4. every point, training or new, is placed by distance-based triangulation
//!    `y = ½ L# (δ_mean − δ_x)`, with `L#` the pseudo-inverse transpose of the landmark
//!    embedding and `δ_x` the squared geodesic distances from x to the landmarks.
//!
//! # Pass-through features (a deviation from the paper)
//! [`LandmarkIsomap::with_passthrough`] names input values that are copied unchanged after the
//! embedding (output = `components` Isomap coordinates, then the pass-through values). The
//! descriptor's global, already low-dimensional metric values (principal extents, area,
//! compactness, principal curvatures, kernel-PCA spectrum: 32 of 11,232 values) are passed this way: in the kNN
//! graph of the full vector they weigh ~0.3 % of the distance, so Isomap all but discards
//! the metric size that separates, e.g., a food can from a soda can. Measured on
//! `synthetic:3` (3,118 objects, 10 classes, scikit-learn RBF SVM, 5-fold): Isomap alone
//! 93.0 %, Isomap + pass-through 98.6 %.
//!
//! # Out-of-sample geodesics
//! A new x is linked to its k nearest *training* points t, and its geodesic distance to
//! landmark j is `min_t ‖x − t‖ + D(t, j)`. The model therefore keeps the training vectors
//! and their n x m landmark geodesics (for n = 4000, dim = 1000, m = 256: ~16 MB + 4 MB).
//! Approximating through the landmarks' neighbourhoods only would be smaller but breaks the
//! property that a training point is embedded where `fit` put it.
//!
//! The neighbour search is the hot path (brute force is n·dim ≈ 4 M flops ≈ 1 ms per
//! vector). It is done in a PCA subspace of `search_dims` dimensions (fitted in `fit` on a
//! row sample): the `search_candidates` nearest there are re-ranked with exact full-dim
//! distances and the best k kept. This is approximate: a true neighbour can be missed when
//! it is far in the subspace's complement; the candidate pool (default 64 for k = 10) keeps
//! the recall high on manifold data (see the tests). `search_dims = 0` (or dim ≤
//! search_dims) searches exactly.

//! # Novelty
//! A classifier scores every input against the classes it knows, so a table leg, a cable or
//! a laptop's screen is named whichever class it is least unlike, often with a high score.
//! [`LandmarkIsomap::transform_into`] therefore also returns the vector's *novelty*: its
//! distance to the nearest training vector (the neighbour search finds it anyway) divided by
//! a radius learnt from the training data, the [`IsomapConfig::novelty_quantile`] quantile
//! of the training vectors' own nearest-neighbour distances. `depthflow train` measures those
//! to the nearest vector of another recording ([`LandmarkIsomap::calibrate_novelty`]), because
//! a new view is never as close to the training set as the next frame of the same video. The
//! classify stage calls a segment of novelty above 1 unknown. This is not in the paper.

mod geodesic;
mod knn;
mod linalg;
mod stage;
pub mod synthetic;

pub use stage::{ReduceStage, embed_into};

use faer::{Accum, Mat, MatRef, Par};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use knn::{Centred, SelectK, TopK, dot, sq_dist};

/// Largest neighbour count (bounds the stack buffers of [`LandmarkIsomap::transform_into`]).
pub const MAX_K: usize = 256;
/// Largest candidate pool of the approximate out-of-sample search.
pub const MAX_CANDIDATES: usize = 1024;
/// Largest PCA search subspace.
pub const MAX_SEARCH_DIMS: usize = 128;
/// Largest output dimension.
pub const MAX_COMPONENTS: usize = 256;

/// Errors of fitting, embedding and model validation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReduceError {
    #[error("empty data: no training vectors")]
    EmptyData,
    #[error("vector dimension must be at least 1")]
    ZeroDim,
    #[error("data length {len} is not a multiple of dim {dim}")]
    RaggedData { len: usize, dim: usize },
    #[error("input vector has length {got}, model expects {expected}")]
    DimMismatch { expected: usize, got: usize },
    #[error("output buffer has length {got}, model gives {expected} components")]
    OutputLength { expected: usize, got: usize },
    #[error("non-finite value at row {row}, column {col}")]
    NonFinite { row: usize, col: usize },
    #[error("k = {k} neighbours needs more than k training vectors, got {n}")]
    KTooLarge { k: usize, n: usize },
    #[error("invalid config: {0}")]
    Config(String),
    #[error(
        "{landmarks} distinct landmarks cannot give {components} components (need components + 1)"
    )]
    TooFewLandmarks { landmarks: usize, components: usize },
    #[error(
        "landmark MDS has only {positive} positive eigenvalues, {components} components requested \
         (the data has lower dimension than asked)"
    )]
    Degenerate { positive: usize, components: usize },
    #[error("numerical failure: {0}")]
    Numerical(String),
    #[error("invalid model: {0}")]
    InvalidModel(String),
}

/// Default [`IsomapConfig::novelty_quantile`]. Chosen with a model trained on
/// `washington-object` + `synthetic:1` and evaluated on Scenes `desk_1` (quantiles 0.99,
/// 0.995, 0.999 and 1 of plain nearest-neighbour distances looked at), so desk_1 is not
/// evidence for it. With the per-recording radius ([`LandmarkIsomap::calibrate_novelty`], as
/// `depthflow train` fits it): desk_1, 0 of the 84 found objects called unknown and 258 of
/// the 1,083 detections matching no labelled box; `synthetic:5` (100 frames, model from
/// `synthetic:1`), 0 of 298 and 79 of 115; `washington-object` apple/ball/bowl/banana
/// leaving videos out, 99.78 % as without novelty, no sample called unknown.
pub const NOVELTY_QUANTILE: f64 = 0.999;

/// How landmarks are chosen.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum LandmarkSelection {
    /// m distinct points drawn with the seed; Dijkstra runs in parallel.
    Random,
    /// Greedy farthest-point (geodesic) selection from a seeded start; better spread for a
    /// given m, sequential Dijkstra.
    #[default]
    MaxMin,
}

/// Landmark Isomap settings.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct IsomapConfig {
    /// Neighbours per point in the kNN graph (also used for out-of-sample points).
    pub k: usize,
    /// Output dimension.
    pub components: usize,
    /// Number of landmarks m (clamped to the number of training points; m = n is classical
    /// Isomap).
    pub landmarks: usize,
    /// Seed of landmark selection and the PCA row sample.
    pub seed: u64,
    pub landmark_selection: LandmarkSelection,
    /// PCA dimensions of the out-of-sample neighbour search; 0 = exact full-dim search.
    pub search_dims: usize,
    /// Candidates kept from the PCA search before exact re-ranking (at least k).
    pub search_candidates: usize,
    /// Quantile of the training points' nearest-neighbour distances that becomes the novelty
    /// radius (see the crate docs); 0 turns novelty off (every vector scores 0).
    pub novelty_quantile: f64,
}

impl Default for IsomapConfig {
    fn default() -> Self {
        Self {
            k: 10,
            components: 32,
            landmarks: 256,
            seed: 0,
            landmark_selection: LandmarkSelection::MaxMin,
            search_dims: 32,
            search_candidates: 64,
            novelty_quantile: NOVELTY_QUANTILE,
        }
    }
}

/// A fitted landmark Isomap model (serialisable; call [`LandmarkIsomap::validate`] after
/// loading one).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LandmarkIsomap {
    config: IsomapConfig,
    dim: usize,
    components: usize,
    n_train: usize,
    /// Training-row index of each landmark (m).
    landmark_indices: Vec<u32>,
    /// Top eigenvalues of the landmark MDS (components).
    eigenvalues: Vec<f64>,
    /// `L#` transposed: m x components, row j = `v_·[j] / sqrt(λ_·)`.
    pinv_t: Vec<f64>,
    /// Mean over landmarks of the squared landmark-to-landmark geodesics (m).
    delta_mean: Vec<f64>,
    /// Training vectors, n x dim.
    train: Vec<f32>,
    /// Geodesic distances of the training points to the landmarks, n x m.
    train_geo: Vec<f32>,
    /// Mean of the training vectors (dim).
    mean: Vec<f32>,
    /// PCA search basis, p x dim (p = 0: exact search).
    basis: Vec<f32>,
    /// `basis · mean` (p), so a query is projected without a centred copy.
    basis_mean: Vec<f32>,
    /// Training vectors in the search subspace, n x p.
    train_proj: Vec<f32>,
    /// `train_proj` regrouped for the scan (derived, built on first use): blocks of
    /// [`LANES`] rows, transposed, so one vector register holds the same coordinate of
    /// [`LANES`] training points and the distances need no horizontal sums.
    #[serde(skip)]
    proj_lanes: std::sync::OnceLock<Vec<f32>>,
    /// Upper bound of `‖B v‖² / ‖v‖²` for the search basis `B` (derived, built on first use).
    #[serde(skip)]
    proj_gain: std::sync::OnceLock<f32>,
    /// Effective search subspace dimension p and candidate pool.
    search_dims: usize,
    candidates: usize,
    /// Edges added to join a disconnected kNN graph.
    bridges: usize,
    /// Nearest-training-point distance at which novelty is 1 (infinite: novelty off).
    novelty_radius: f32,
    /// Input indices copied after the embedding (see the crate docs).
    passthrough: Vec<u32>,
}

/// The `q` quantile (nearest rank) of the nearest-neighbour distances; infinite for `q = 0`
/// (novelty off) and never 0, so that a novelty is always finite for a finite distance.
fn novelty_radius(mut nearest: Vec<f32>, q: f64) -> f32 {
    if q <= 0.0 || nearest.is_empty() {
        return f32::INFINITY;
    }
    nearest.sort_by(f32::total_cmp);
    let rank = ((q * nearest.len() as f64).ceil() as usize).clamp(1, nearest.len());
    nearest[rank - 1].max(f32::MIN_POSITIVE)
}

/// Upper bound of the largest eigenvalue of `B Bᵀ` (the squared spectral norm of the `p x dim`
/// basis `B`) by Gershgorin's theorem: about 1 for the orthonormal PCA basis, exact enough to
/// make the subspace distance a safe lower bound of the full distance after rounding.
fn spectral_bound(basis: &[f32], dim: usize) -> f32 {
    let rows: Vec<&[f32]> = basis.chunks_exact(dim.max(1)).collect();
    rows.iter()
        .map(|a| rows.iter().map(|b| f64::from(dot(a, b)).abs()).sum::<f64>())
        .fold(1.0f64, f64::max) as f32
}

/// Training points per block of the subspace scan.
const LANES: usize = 8;

/// Rows of `proj` (n x p) in blocks of [`LANES`], each block p x [`LANES`]; the last block is
/// padded with zeros (its padding lanes are skipped by index).
fn to_lanes(proj: &[f32], p: usize) -> Vec<f32> {
    let n = proj.len().checked_div(p).unwrap_or(0);
    let mut out = vec![0f32; n.div_ceil(LANES) * LANES * p];
    for (i, row) in proj.chunks_exact(p.max(1)).enumerate() {
        let (b, l) = (i / LANES, i % LANES);
        for (q, v) in row.iter().enumerate() {
            out[(b * p + q) * LANES + l] = *v;
        }
    }
    out
}

fn check_finite(data: &[f32], dim: usize) -> Result<(), ReduceError> {
    // A branch-free pass first (it runs in vector lanes); the position only on failure.
    if data.iter().fold(true, |ok, v| ok & v.is_finite()) {
        return Ok(());
    }
    match data.iter().position(|v| !v.is_finite()) {
        Some(p) => Err(ReduceError::NonFinite {
            row: p / dim,
            col: p % dim,
        }),
        None => Ok(()),
    }
}

impl LandmarkIsomap {
    /// Fits the model on `data` (n x dim, row-major) and returns it with the n x components
    /// embedding of the training vectors (row-major).
    pub fn fit(
        data: &[f32],
        dim: usize,
        cfg: &IsomapConfig,
    ) -> Result<(Self, Vec<f32>), ReduceError> {
        if dim == 0 {
            return Err(ReduceError::ZeroDim);
        }
        if data.is_empty() {
            return Err(ReduceError::EmptyData);
        }
        if !data.len().is_multiple_of(dim) {
            return Err(ReduceError::RaggedData {
                len: data.len(),
                dim,
            });
        }
        let n = data.len() / dim;
        if n > u32::MAX as usize {
            return Err(ReduceError::Config(format!(
                "{n} training vectors exceed u32"
            )));
        }
        if cfg.k == 0 || cfg.k > MAX_K {
            return Err(ReduceError::Config(format!(
                "k = {} must be in 1..={MAX_K}",
                cfg.k
            )));
        }
        if cfg.k >= n {
            return Err(ReduceError::KTooLarge { k: cfg.k, n });
        }
        if cfg.components == 0 || cfg.components > MAX_COMPONENTS {
            return Err(ReduceError::Config(format!(
                "components = {} must be in 1..={MAX_COMPONENTS}",
                cfg.components
            )));
        }
        if cfg.search_dims > MAX_SEARCH_DIMS {
            return Err(ReduceError::Config(format!(
                "search_dims = {} exceeds {MAX_SEARCH_DIMS}",
                cfg.search_dims
            )));
        }
        let m = cfg.landmarks.min(n);
        if m < cfg.components + 1 {
            return Err(ReduceError::TooFewLandmarks {
                landmarks: m,
                components: cfg.components,
            });
        }
        if !(0.0..=1.0).contains(&cfg.novelty_quantile) {
            return Err(ReduceError::Config(format!(
                "novelty_quantile = {} must be in 0..=1",
                cfg.novelty_quantile
            )));
        }
        check_finite(data, dim)?;

        let mut mean64 = vec![0f64; dim];
        for row in data.chunks_exact(dim) {
            for (a, &x) in mean64.iter_mut().zip(row) {
                *a += f64::from(x);
            }
        }
        let mean: Vec<f32> = mean64.iter().map(|s| (s / n as f64) as f32).collect();
        let centred = Centred::new(data, dim, &mean);

        let ng = geodesic::build_graph(&centred, cfg.k);
        let (landmark_indices, rows) =
            geodesic::landmarks(&ng.graph, m, cfg.landmark_selection, cfg.seed)?;
        let m = landmark_indices.len();
        if m < cfg.components + 1 {
            return Err(ReduceError::TooFewLandmarks {
                landmarks: m,
                components: cfg.components,
            });
        }

        // Squared landmark geodesics, symmetrised (Dijkstra sums edges in path order, so
        // D(a, b) and D(b, a) may differ in the last bits).
        let delta = Mat::<f64>::from_fn(m, m, |a, b| {
            let dab = rows[a][landmark_indices[b] as usize];
            let dba = rows[b][landmark_indices[a] as usize];
            let d = 0.5 * (dab + dba);
            d * d
        });
        let delta_mean: Vec<f64> = (0..m)
            .map(|b| (0..m).map(|a| delta[(a, b)]).sum::<f64>() / m as f64)
            .collect();
        let grand = delta_mean.iter().sum::<f64>() / m as f64;
        // B = -½ J Δ J (double centring); Δ is symmetric so row and column means agree.
        let bmat = Mat::<f64>::from_fn(m, m, |a, b| {
            -0.5 * (delta[(a, b)] - delta_mean[a] - delta_mean[b] + grand)
        });
        let (vals, vecs) = linalg::sym_eig_desc(&bmat)?;
        let c = cfg.components;
        let top = vals.first().copied().unwrap_or(0.0);
        let positive = vals
            .iter()
            .take(c)
            .take_while(|&&v| v > 0.0 && v > 1e-9 * top)
            .count();
        if positive < c {
            return Err(ReduceError::Degenerate {
                positive,
                components: c,
            });
        }
        let eigenvalues: Vec<f64> = vals[..c].to_vec();
        let mut pinv_t = vec![0f64; m * c];
        for j in 0..m {
            for i in 0..c {
                pinv_t[j * c + i] = vecs[(j, i)] / eigenvalues[i].sqrt();
            }
        }

        let mut train_geo = vec![0f32; n * m];
        for (j, row) in rows.iter().enumerate() {
            for (i, &d) in row.iter().enumerate() {
                train_geo[i * m + j] = d as f32;
            }
        }

        // Out-of-sample search subspace.
        let want_p = if cfg.search_dims == 0 || dim <= cfg.search_dims {
            0
        } else {
            cfg.search_dims
        };
        let basis = if want_p > 0 {
            linalg::pca_basis(&centred, want_p, cfg.seed)?
        } else {
            Vec::new()
        };
        let p = basis.len() / dim;
        let basis_mean: Vec<f32> = basis.chunks_exact(dim).map(|b| dot(b, &mean)).collect();
        let mut train_proj = vec![0f32; n * p];
        if p > 0 {
            let mut proj = Mat::<f32>::zeros(n, p);
            faer::linalg::matmul::matmul(
                proj.as_mut(),
                Accum::Replace,
                MatRef::from_row_major_slice(&centred.data, n, dim),
                MatRef::from_row_major_slice(&basis, p, dim).transpose(),
                1.0f32,
                Par::Seq,
            );
            for i in 0..n {
                for q in 0..p {
                    train_proj[i * p + q] = proj[(i, q)];
                }
            }
        }
        let candidates = if p > 0 {
            cfg.search_candidates.max(cfg.k).min(n).min(MAX_CANDIDATES)
        } else {
            0
        };
        drop(centred);

        let model = Self {
            config: cfg.clone(),
            dim,
            components: c,
            n_train: n,
            landmark_indices,
            eigenvalues,
            pinv_t,
            delta_mean,
            train: data.to_vec(),
            train_geo,
            mean,
            basis,
            basis_mean,
            train_proj,
            proj_lanes: Default::default(),
            proj_gain: Default::default(),
            search_dims: p,
            candidates,
            bridges: ng.bridges,
            novelty_radius: novelty_radius(ng.nearest, cfg.novelty_quantile),
            passthrough: Vec::new(),
        };
        let mut emb = vec![0f32; n * c];
        emb.par_chunks_mut(c).enumerate().for_each(|(i, out)| {
            let g = &model.train_geo[i * m..(i + 1) * m];
            model.triangulate(|j0, buf| buf.copy_from_slice(&g[j0..j0 + buf.len()]), out);
        });
        Ok((model, emb))
    }

    /// `out = ½ L# (δ_mean − δ)` with `δ_j = geo(j)²`.
    #[inline]
    ///
    /// `geo(j0, buf)` fills `buf` with the geodesic distances of landmarks `j0..`, a chunk
    /// at a time, so that a caller can compute them in vector lanes.
    fn triangulate(&self, mut geo: impl FnMut(usize, &mut [f32]), out: &mut [f32]) {
        const CHUNK: usize = 64;
        let c = self.components;
        let mut acc = [0f64; MAX_COMPONENTS];
        let acc = &mut acc[..c];
        let mut buf = [0f32; CHUNK];
        for (k, (ws, dms)) in self
            .pinv_t
            .chunks(c * CHUNK)
            .zip(self.delta_mean.chunks(CHUNK))
            .enumerate()
        {
            let buf = &mut buf[..dms.len()];
            geo(k * CHUNK, buf);
            for ((w, dm), &g) in ws.chunks_exact(c).zip(dms).zip(buf.iter()) {
                let g = f64::from(g);
                let diff = dm - g * g;
                for (a, wi) in acc.iter_mut().zip(w) {
                    *a += wi * diff;
                }
            }
        }
        for (o, a) in out.iter_mut().zip(acc.iter()) {
            *o = (0.5 * a) as f32;
        }
    }

    /// Copies the input values at `indices` after the embedding (see the crate docs); the
    /// output dimension becomes [`Self::out_dim`].
    pub fn with_passthrough(mut self, indices: Vec<u32>) -> Result<Self, ReduceError> {
        if let Some(i) = indices.iter().find(|&&i| i as usize >= self.dim) {
            return Err(ReduceError::Config(format!(
                "pass-through index {i} out of range {}",
                self.dim
            )));
        }
        self.passthrough = indices;
        Ok(self)
    }

    /// The training embedding `fit` returned (n x components) with the pass-through values
    /// of `data` appended: n x [`Self::out_dim`], what [`Self::transform`] gives per row.
    pub fn extend_embedding(&self, data: &[f32], emb: &[f32]) -> Vec<f32> {
        let (c, o) = (self.components, self.out_dim());
        let mut out = Vec::with_capacity(emb.len() / c.max(1) * o);
        for (e, x) in emb.chunks_exact(c).zip(data.chunks_exact(self.dim)) {
            out.extend_from_slice(e);
            out.extend(self.passthrough.iter().map(|&i| x[i as usize]));
        }
        out
    }

    /// Embeds one vector (length dim) into [`Self::out_dim`] dimensions.
    pub fn transform(&self, x: &[f32]) -> Result<Vec<f32>, ReduceError> {
        let mut out = vec![0f32; self.out_dim()];
        self.transform_into(x, &mut out)?;
        Ok(out)
    }

    /// Embeds many vectors (n x dim, row-major) in parallel; returns n x out_dim.
    pub fn transform_batch(&self, data: &[f32]) -> Result<Vec<f32>, ReduceError> {
        if !data.len().is_multiple_of(self.dim) {
            return Err(ReduceError::RaggedData {
                len: data.len(),
                dim: self.dim,
            });
        }
        let o = self.out_dim();
        let mut out = vec![0f32; data.len() / self.dim * o];
        out.par_chunks_mut(o)
            .zip(data.par_chunks(self.dim))
            .try_for_each(|(o, x)| self.transform_into(x, o).map(|_| ()))?;
        Ok(out)
    }

    /// Embeds one vector into `out` (length out_dim) without heap allocation: the
    /// search buffers live on the stack (bounded by [`MAX_K`], [`MAX_CANDIDATES`],
    /// [`MAX_SEARCH_DIMS`], [`MAX_COMPONENTS`]). Returns the vector's novelty: the distance
    /// to its nearest training vector (as found by the neighbour search) over the model's
    /// novelty radius.
    pub fn transform_into(&self, x: &[f32], out: &mut [f32]) -> Result<f32, ReduceError> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { self.transform_avx2(x, out) };
        }
        self.transform_body(x, out)
    }

    /// [`Self::transform_body`] compiled for AVX2 (chosen at run time): the distance kernels'
    /// fixed 8-lane sums then fill one register, and round exactly as the baseline build does.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn transform_avx2(&self, x: &[f32], out: &mut [f32]) -> Result<f32, ReduceError> {
        self.transform_body(x, out)
    }

    #[inline(always)]
    fn transform_body(&self, x: &[f32], out: &mut [f32]) -> Result<f32, ReduceError> {
        if x.len() != self.dim {
            return Err(ReduceError::DimMismatch {
                expected: self.dim,
                got: x.len(),
            });
        }
        if out.len() != self.out_dim() {
            return Err(ReduceError::OutputLength {
                expected: self.out_dim(),
                got: out.len(),
            });
        }
        check_finite(x, self.dim)?;
        let (out, pass) = out.split_at_mut(self.components);
        for (o, &i) in pass.iter_mut().zip(&self.passthrough) {
            *o = x[i as usize];
        }
        let (dim, k, m) = (self.dim, self.config.k, self.landmark_indices.len());
        let mut nb_buf = [(0f32, 0u32); MAX_K];
        let mut nb = TopK::new(&mut nb_buf[..k]);
        let p = self.search_dims;
        if p > 0 {
            let mut z = [0f32; MAX_SEARCH_DIMS];
            let z = &mut z[..p];
            for ((zq, b), bm) in z
                .iter_mut()
                .zip(self.basis.chunks_exact(dim))
                .zip(&self.basis_mean)
            {
                *zq = dot(b, x) - bm;
            }
            let mut cand_buf = [(0f32, 0u32); 4 * MAX_CANDIDATES];
            let mut cand = SelectK::new(&mut cand_buf[..4 * self.candidates], self.candidates);
            let lanes = self
                .proj_lanes
                .get_or_init(|| to_lanes(&self.train_proj, p));
            // Four blocks of eight training vectors at a time: four independent chains of
            // adds (one chain per block waited on each add's latency). Each distance is
            // summed in the same order as one block at a time.
            const GROUP: usize = 4;
            let stride = p * LANES;
            let whole = lanes.len() / (GROUP * stride) * GROUP * stride;
            #[inline(always)]
            fn push(cand: &mut SelectK<'_>, n: usize, b: usize, acc: &[f32; LANES]) {
                for (l, &d) in acc.iter().enumerate() {
                    let i = b * LANES + l;
                    if i < n && d <= cand.bound() {
                        cand.push(d, i as u32);
                    }
                }
            }
            for (g, grp) in lanes[..whole].chunks_exact(GROUP * stride).enumerate() {
                let mut acc = [[0f32; LANES]; GROUP];
                for (q, &zq) in z.iter().enumerate() {
                    for (a, blk) in acc.iter_mut().zip(grp.chunks_exact(stride)) {
                        let t = &blk[q * LANES..(q + 1) * LANES];
                        for (a, tv) in a.iter_mut().zip(t) {
                            let d = zq - tv;
                            *a += d * d;
                        }
                    }
                }
                for (k, a) in acc.iter().enumerate() {
                    push(&mut cand, self.n_train, g * GROUP + k, a);
                }
            }
            for (b, blk) in lanes[whole..].chunks_exact(stride).enumerate() {
                let mut acc = [0f32; LANES];
                for (zq, t) in z.iter().zip(blk.chunks_exact(LANES)) {
                    for (a, tv) in acc.iter_mut().zip(t) {
                        let d = zq - tv;
                        *a += d * d;
                    }
                }
                push(&mut cand, self.n_train, whole / stride + b, &acc);
            }
            // Candidates come in increasing subspace distance, and `gain · ‖x − t‖²` bounds
            // the subspace distance from above, so once a candidate's subspace distance
            // exceeds `gain` times the k-th best full distance (with a rounding margin) none
            // of the rest can enter the k nearest: the re-ranking stops there.
            let gain = *self
                .proj_gain
                .get_or_init(|| spectral_bound(&self.basis, dim));
            for &(cd, i) in cand.finish() {
                if cd > nb.bound() * gain * (1.0 + 1e-4) {
                    break;
                }
                let i = i as usize;
                nb.push(sq_dist(x, &self.train[i * dim..(i + 1) * dim]), i as u32);
            }
        } else {
            for (i, t) in self.train.chunks_exact(dim).enumerate() {
                let d = sq_dist(x, t);
                if d <= nb.bound() {
                    nb.push(d, i as u32);
                }
            }
        }
        let mut links = [(0f32, 0usize); MAX_K];
        let links = &mut links[..nb.as_slice().len()];
        for (l, &(d2, i)) in links.iter_mut().zip(nb.as_slice()) {
            *l = (d2.sqrt(), i as usize * m);
        }
        let geo = &self.train_geo;
        // The shortest way to each landmark through one of the neighbours; by compare and
        // select (no NaN here), which runs in vector lanes where `f32::min` does not.
        self.triangulate(
            |j0, buf| {
                buf.fill(f32::INFINITY);
                for &(d, off) in links.iter() {
                    let g = &geo[off + j0..off + j0 + buf.len()];
                    for (b, &gv) in buf.iter_mut().zip(g) {
                        let v = d + gv;
                        *b = if v < *b { v } else { *b };
                    }
                }
            },
            out,
        );
        let nearest = links.first().map_or(f32::INFINITY, |l| l.0);
        Ok((nearest / self.novelty_radius).min(f32::MAX))
    }

    /// Re-derives the novelty radius from each training vector's distance to the nearest
    /// training vector of *another* group (`groups[i]` of row i: e.g. one per video). `fit`
    /// uses the plain nearest neighbour, which for data recorded as videos is the next frame
    /// of the same video: far closer than anything a new view or a new instance has in the
    /// training set, so nearly every new view would be novel (leaving one bowl video out of
    /// `washington-object` marked all of its crops unknown). A group whose rows have no
    /// other group (a single group) keeps the radius `fit` gave.
    pub fn calibrate_novelty(&mut self, groups: &[u32]) -> Result<(), ReduceError> {
        if groups.len() != self.n_train {
            return Err(ReduceError::Config(format!(
                "{} novelty groups for {} training vectors",
                groups.len(),
                self.n_train
            )));
        }
        if self.config.novelty_quantile <= 0.0 {
            return Ok(());
        }
        let comp: Vec<usize> = groups.iter().map(|&g| g as usize).collect();
        let c = Centred::new(&self.train, self.dim, &self.mean);
        let foreign: Vec<f32> = knn::nearest_foreign(&c, &comp)
            .into_iter()
            .flatten()
            .map(|(d, _)| d)
            .collect();
        if !foreign.is_empty() {
            self.novelty_radius = novelty_radius(foreign, self.config.novelty_quantile);
        }
        Ok(())
    }

    /// Each training vector's novelty as a vector of a new recording would have it: its
    /// distance to the nearest training vector of another group (`groups`, one per training
    /// vector) over the novelty radius. Its distance to itself or to the next frame of its own
    /// video says nothing of how a new view lies; a vector without another group gets the
    /// largest novelty of the others (0 when none has one).
    pub fn foreign_novelty(&self, groups: &[u32]) -> Result<Vec<f32>, ReduceError> {
        if groups.len() != self.n_train {
            return Err(ReduceError::Config(format!(
                "{} novelty groups for {} training vectors",
                groups.len(),
                self.n_train
            )));
        }
        let comp: Vec<usize> = groups.iter().map(|&g| g as usize).collect();
        let c = Centred::new(&self.train, self.dim, &self.mean);
        let radius = self.novelty_radius;
        let d: Vec<Option<f32>> = knn::nearest_foreign(&c, &comp)
            .into_iter()
            .map(|n| n.map(|(d, _)| if radius.is_finite() { d / radius } else { 0.0 }))
            .collect();
        let worst = d.iter().flatten().fold(0f32, |a, &b| a.max(b));
        Ok(d.into_iter().map(|v| v.unwrap_or(worst)).collect())
    }

    /// Distance to the nearest training vector at which [`Self::transform_into`]'s novelty is
    /// 1 (infinite when novelty is off).
    pub fn novelty_radius(&self) -> f32 {
        self.novelty_radius
    }

    /// Input vector dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Isomap coordinates per vector.
    pub fn components(&self) -> usize {
        self.components
    }

    /// Output dimension: Isomap coordinates plus pass-through values.
    pub fn out_dim(&self) -> usize {
        self.components + self.passthrough.len()
    }

    /// Input indices copied after the embedding.
    pub fn passthrough(&self) -> &[u32] {
        &self.passthrough
    }

    /// The configuration the model was fitted with.
    pub fn config(&self) -> &IsomapConfig {
        &self.config
    }

    /// Number of training vectors.
    pub fn n_train(&self) -> usize {
        self.n_train
    }

    /// Training-row indices of the landmarks.
    pub fn landmark_indices(&self) -> &[u32] {
        &self.landmark_indices
    }

    /// Largest eigenvalues of the landmark MDS, one per component.
    pub fn eigenvalues(&self) -> &[f64] {
        &self.eigenvalues
    }

    /// Edges added to join a disconnected neighbourhood graph (0 if it was connected).
    pub fn bridges(&self) -> usize {
        self.bridges
    }

    /// Effective PCA search dimension (0 = exact search).
    pub fn search_dims(&self) -> usize {
        self.search_dims
    }

    /// Checks that all arrays have consistent sizes and finite values (for loaded models).
    pub fn validate(&self) -> Result<(), ReduceError> {
        let bad = |s: String| Err(ReduceError::InvalidModel(s));
        let (n, dim, c, p) = (self.n_train, self.dim, self.components, self.search_dims);
        let m = self.landmark_indices.len();
        if dim == 0 {
            return bad("dim is 0".into());
        }
        if c == 0 || c > MAX_COMPONENTS {
            return bad(format!("components {c} not in 1..={MAX_COMPONENTS}"));
        }
        let k = self.config.k;
        if k == 0 || k > MAX_K || k > n {
            return bad(format!("k {k} invalid for {n} training vectors"));
        }
        if m < c + 1 || m > n {
            return bad(format!(
                "{m} landmarks invalid for {c} components, {n} vectors"
            ));
        }
        if p > MAX_SEARCH_DIMS
            || (p > 0 && (self.candidates < k || self.candidates > n))
            || self.candidates > MAX_CANDIDATES
        {
            return bad(format!(
                "search dims {p} / candidates {} invalid",
                self.candidates
            ));
        }
        let sizes: [(&str, usize, usize); 8] = [
            ("eigenvalues", self.eigenvalues.len(), c),
            ("pinv_t", self.pinv_t.len(), m * c),
            ("delta_mean", self.delta_mean.len(), m),
            ("train", self.train.len(), n * dim),
            ("train_geo", self.train_geo.len(), n * m),
            ("mean", self.mean.len(), dim),
            ("basis", self.basis.len(), p * dim),
            ("train_proj", self.train_proj.len(), n * p),
        ];
        for (name, got, want) in sizes {
            if got != want {
                return bad(format!("{name} has {got} values, expected {want}"));
            }
        }
        if self.basis_mean.len() != p {
            return bad(format!(
                "basis_mean has {} values, expected {p}",
                self.basis_mean.len()
            ));
        }
        if let Some(i) = self.passthrough.iter().find(|&&i| i as usize >= dim) {
            return bad(format!("pass-through index {i} out of range {dim}"));
        }
        if self.passthrough.len() > dim {
            return bad(format!("{} pass-through indices", self.passthrough.len()));
        }
        if let Some(i) = self.landmark_indices.iter().find(|&&i| i as usize >= n) {
            return bad(format!("landmark index {i} out of range {n}"));
        }
        if self.novelty_radius.is_nan() || self.novelty_radius <= 0.0 {
            return bad(format!("novelty radius {} is not > 0", self.novelty_radius));
        }
        let f64s = [
            ("eigenvalues", &self.eigenvalues),
            ("pinv_t", &self.pinv_t),
            ("delta_mean", &self.delta_mean),
        ];
        for (name, v) in f64s {
            if v.iter().any(|x| !x.is_finite()) {
                return bad(format!("{name} has non-finite values"));
            }
        }
        let f32s = [
            ("train", &self.train),
            ("train_geo", &self.train_geo),
            ("mean", &self.mean),
            ("basis", &self.basis),
            ("basis_mean", &self.basis_mean),
            ("train_proj", &self.train_proj),
        ];
        for (name, v) in f32s {
            if v.iter().any(|x| !x.is_finite()) {
                return bad(format!("{name} has non-finite values"));
            }
        }
        if self.eigenvalues.iter().any(|&v| v <= 0.0) {
            return bad("non-positive eigenvalue".into());
        }
        Ok(())
    }
}

impl depthflow_model::EmbeddingPart for LandmarkIsomap {
    fn input_dim(&self) -> usize {
        self.dim()
    }
    fn output_dim(&self) -> usize {
        self.out_dim()
    }
    fn check(&self) -> Result<(), String> {
        self.validate().map_err(|e| e.to_string())
    }
}
