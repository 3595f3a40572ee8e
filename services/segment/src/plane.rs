//! Robust plane fitting: MMLESAC (the paper's Algorithm 1), MLESAC and RANSAC.
//!
//! All three share one frame: minimal 3-point hypotheses are scored on a random subset of
//! `score_points` points (preemptive scoring: plane fitting is bandwidth-bound, and a few
//! thousand points rank hypotheses as well as a VGA cloud does), the winner is classified
//! on every point and refit by least squares (PCA of the consensus set).
//!
//! Residuals are measured in units of the point's own threshold (`r = (n.p + d) w / T`,
//! see [`Cloud::w`]), so an inlier is `r^2 < 1` and a range-dependent noise model costs one
//! multiply per point.

// Index loops over parallel SoA arrays and 3x3 matrices read clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

use crate::{Cloud, PlaneMethod, SegmentError};
use rand::Rng;
use rand::seq::index;

/// Parameters of one plane fit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitParams {
    /// Inlier threshold `T` (m) for points with `w = 1`.
    pub threshold_m: f64,
    /// Upper bound of hypotheses.
    pub max_iterations: usize,
    /// Lower bound of hypotheses (guards the adaptive bound against a lucky early sample).
    pub min_iterations: usize,
    /// Probability that at least one all-inlier sample is drawn (adaptive bound).
    pub confidence: f64,
    /// Hypotheses are scored on this many random points (all if the cloud is smaller).
    pub score_points: usize,
    /// Least-squares refits of the consensus set on all points.
    pub refit_rounds: usize,
    /// EM iterations for the MLESAC mixing weight.
    pub em_iterations: usize,
    /// Run exactly `max_iterations` hypotheses (benchmarks, comparisons).
    pub fixed_iterations: bool,
    /// MMLESAC only: stop by `guided_bound` below (the inlier fraction under the guided
    /// sampler) rather than by the plain fraction... It keeps every segmentation check
    /// (Washington 0.877-0.883 at the default seed and seeds 1-6, synthetic 0.906, desk_1 87
    /// of 92 found) and cuts the stage by 1-1.5 ms on TUM and 2-3 ms on desk_1. Models trained
    /// without scene data named desk_1's objects as well as with the plain bound over eight
    /// synthetic seeds (mean 0.904 against 0.921; the spread between seeds is 0.80-0.98).
    pub guided_bound: bool,
    /// ...but not before this many hypotheses (instead of `min_iterations`).
    pub guided_min_iterations: usize,
}

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            threshold_m: 0.005,
            max_iterations: 500,
            min_iterations: 20,
            confidence: 0.99,
            score_points: 2048,
            refit_rounds: 2,
            em_iterations: 3,
            fixed_iterations: false,
            guided_bound: true,
            guided_min_iterations: 100,
        }
    }
}

/// A fitted plane.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    /// `n.p + d = 0`, unit `n`, oriented so the camera (origin) is on the positive side.
    pub coeffs: [f64; 4],
    /// Indices (into the cloud) of the final consensus set.
    pub inliers: Vec<u32>,
    /// Hypotheses drawn.
    pub iterations: usize,
    /// The adaptive bound when the search stopped.
    pub bound: usize,
    /// RMS point-to-plane distance of the inliers (m).
    pub rms_m: f64,
}

impl PlaneFit {
    pub fn inlier_count(&self) -> usize {
        self.inliers.len()
    }
}

/// Standard adaptive bound `log(1-p) / log(1-(1-f)^3)` with `f` the outlier fraction.
///
/// The paper's eq. 11 calls `f` a fraction of the consensus; eq. 12 as printed,
/// `log(1-p)/log(1-(1-f)^k)`, is the standard RANSAC bound only if `f` is the OUTLIER
/// fraction (`(1-f)^k` is then the chance that all `k = 3` sampled points are inliers). With
/// `f` the inlier fraction the bound would grow as the consensus improves, which defeats
/// its purpose, so we read `f` as the outlier fraction `1 - |inliers| / n`.
pub fn iteration_bound(outlier_fraction: f64, confidence: f64, k: i32) -> f64 {
    let good = (1.0 - outlier_fraction).clamp(0.0, 1.0).powi(k);
    if good >= 1.0 {
        return 0.0;
    }
    if good <= 0.0 {
        return f64::INFINITY;
    }
    let p = confidence.clamp(0.0, 1.0 - 1e-12);
    ((1.0 - p).ln() / (1.0 - good).ln()).max(0.0)
}

/// [`iteration_bound`] for MMLESAC's guided sampler: the inlier fraction is the chance that
/// one point drawn with probability `P(c_i) / sum P` is an inlier of the best hypothesis
/// (`r2 < 1`), `sum_inliers P / sum P`. This is eq. 11's "fraction of the consensus" under
/// the sampler Algorithm 1 actually uses; with all `P` equal (before the first update) it is
/// the plain `|inliers| / n`, bit for bit. The plain fraction assumes uniform draws and ran
/// most small planes' fits to the 500-hypothesis cap (three of six on TUM fr1/desk frame 1,
/// and most of desk_1's), although the guided sampler draws their points far more often.
///
/// Once the validities favour the consensus this bound falls to a few hypotheses: it
/// measures how soon the current plane would be drawn again, not how thoroughly the rest
/// was searched. So the search runs at least [`FitParams::guided_min_iterations`] (100)
/// hypotheses. With the plain floor of 20 the dominant plane's fit stopped after 20-90,
/// a less exact table cost desk_1 2 of its 92 objects (mugs); stopping only the later fits
/// by this bound lost a Washington ball at one seed (IoU 0.21) and a phone in turntable
/// mode; with a floor of 50, desk_1 lost the same 2 mugs. With 100 the segmentation checks
/// hold (see `PLANES.md`, "Guided stopping bound").
fn guided_bound(r2: &[f32], validity: &[f32], cum: &[f64], confidence: f64) -> f64 {
    let total = cum.last().copied().unwrap_or(0.0);
    let inl: f64 = r2
        .iter()
        .zip(validity)
        .filter(|(r, _)| **r < 1.0)
        .map(|(_, &p)| p as f64)
        .sum();
    if total <= 0.0 {
        return f64::INFINITY;
    }
    iteration_bound(1.0 - inl / total, confidence, 3)
}

/// The plane through three points, `None` if they are (nearly) collinear.
fn plane_from(p: [[f64; 3]; 3]) -> Option<[f64; 4]> {
    let a = sub(p[1], p[0]);
    let b = sub(p[2], p[0]);
    let n = cross(a, b);
    let len = dot(n, n).sqrt();
    // Collinear when the triangle's area is tiny relative to its edges.
    let scale = dot(a, a).max(dot(b, b));
    if !len.is_finite() || len <= 1e-6 * scale {
        return None;
    }
    let n = [n[0] / len, n[1] / len, n[2] / len];
    Some([n[0], n[1], n[2], -dot(n, p[0])])
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Orients `n` towards the camera (`d > 0`: the origin is on the positive side).
pub fn orient(c: [f64; 4]) -> [f64; 4] {
    if c[3] < 0.0 {
        [-c[0], -c[1], -c[2], -c[3]]
    } else {
        c
    }
}

/// Angle between two planes' normals in degrees, ignoring orientation.
pub fn normal_angle_deg(a: [f64; 4], b: [f64; 4]) -> f64 {
    let na = dot([a[0], a[1], a[2]], [a[0], a[1], a[2]]).sqrt();
    let nb = dot([b[0], b[1], b[2]], [b[0], b[1], b[2]]).sqrt();
    let c = (dot([a[0], a[1], a[2]], [b[0], b[1], b[2]]) / (na * nb)).abs();
    c.min(1.0).acos().to_degrees()
}

/// Least-squares plane (PCA) of the points `idx` of `cloud`: the normal is the eigenvector
/// of the smallest eigenvalue of the scatter matrix. `None` for fewer than 3 points or a
/// degenerate (collinear) set.
pub fn fit_least_squares(cloud: &Cloud, idx: &[u32]) -> Option<[f64; 4]> {
    if idx.len() < 3 {
        return None;
    }
    let mut m = [0.0f64; 3];
    for &i in idx {
        let i = i as usize;
        m[0] += cloud.x[i] as f64;
        m[1] += cloud.y[i] as f64;
        m[2] += cloud.z[i] as f64;
    }
    let n = idx.len() as f64;
    let m = [m[0] / n, m[1] / n, m[2] / n];
    let mut c = [[0.0f64; 3]; 3];
    for &i in idx {
        let i = i as usize;
        let d = [
            cloud.x[i] as f64 - m[0],
            cloud.y[i] as f64 - m[1],
            cloud.z[i] as f64 - m[2],
        ];
        for r in 0..3 {
            for k in r..3 {
                c[r][k] += d[r] * d[k];
            }
        }
    }
    c[1][0] = c[0][1];
    c[2][0] = c[0][2];
    c[2][1] = c[1][2];
    let (vals, vecs) = jacobi_eigen(c);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
    // Degenerate (a line): the two smallest eigenvalues are both ~0.
    if vals[order[1]] <= 1e-12 * vals[order[2]].max(1e-300) {
        return None;
    }
    let k = order[0];
    let nrm = [vecs[0][k], vecs[1][k], vecs[2][k]];
    let len = dot(nrm, nrm).sqrt();
    if len.is_nan() || len <= 0.0 {
        return None;
    }
    let nrm = [nrm[0] / len, nrm[1] / len, nrm[2] / len];
    Some(orient([nrm[0], nrm[1], nrm[2], -dot(nrm, m)]))
}

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations; eigenvectors
/// are the columns of the second result. Deterministic and exact enough for a normal.
fn jacobi_eigen(mut a: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..32 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-30 {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for k in 0..3 {
                let akp = a[k][p];
                let akq = a[k][q];
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let apk = a[p][k];
                let aqk = a[q][k];
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let vkp = row[p];
                let vkq = row[q];
                row[p] = c * vkp - s * vkq;
                row[q] = s * vkp + c * vkq;
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2]], v)
}

/// Squared normalised residuals `r^2 = ((n.p + d) w / T)^2` of `h` on the SoA arrays.
#[inline(always)]
fn residuals2(
    h: [f64; 4],
    inv_t: f64,
    x: &[f32],
    y: &[f32],
    z: &[f32],
    w: &[f32],
    out: &mut [f32],
) {
    let a = (h[0] * inv_t) as f32;
    let b = (h[1] * inv_t) as f32;
    let c = (h[2] * inv_t) as f32;
    let d = (h[3] * inv_t) as f32;
    let n = out.len();
    let (x, y, z, w) = (&x[..n], &y[..n], &z[..n], &w[..n]);
    for i in 0..n {
        let r = (a * x[i] + b * y[i] + c * z[i] + d) * w[i];
        out[i] = r * r;
    }
}

/// Inliers (`r^2 < 1`) among `r2`.
#[inline(always)]
fn count_inliers(r2: &[f32]) -> usize {
    r2.iter().map(|&r| (r < 1.0) as usize).sum()
}

/// Beyond this `r^2` (3 thresholds = 6 sigma) a point's inlier density is negligible
/// (`exp(-18)`), so mixture scores only pay `exp`/`ln` for the near points.
const NEAR_R2: f32 = 9.0;

/// The subset the hypotheses are scored on.
struct Subset {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    w: Vec<f32>,
}

impl Subset {
    fn draw<R: Rng + ?Sized>(cloud: &Cloud, m: usize, rng: &mut R) -> Subset {
        let n = cloud.len();
        // Memory order (the gather below then streams through the cloud), by marking the
        // drawn indices rather than sorting them.
        let idx: Vec<usize> = if m >= n {
            (0..n).collect()
        } else {
            let mut drawn = vec![false; n];
            for i in index::sample(rng, n, m) {
                drawn[i] = true;
            }
            (0..n).filter(|&i| drawn[i]).collect()
        };
        Subset {
            x: idx.iter().map(|&i| cloud.x[i]).collect(),
            y: idx.iter().map(|&i| cloud.y[i]).collect(),
            z: idx.iter().map(|&i| cloud.z[i]).collect(),
            w: idx.iter().map(|&i| cloud.w[i]).collect(),
        }
    }
    fn len(&self) -> usize {
        self.x.len()
    }
    fn point(&self, i: usize) -> [f64; 3] {
        [self.x[i] as f64, self.y[i] as f64, self.z[i] as f64]
    }
    #[inline(always)]
    fn r2(&self, h: [f64; 4], inv_t: f64, out: &mut [f32]) {
        residuals2(h, inv_t, &self.x, &self.y, &self.z, &self.w, out);
    }
}

/// Fits one plane to `cloud` with `method`.
///
/// * [`PlaneMethod::Ransac`]: maximise the inlier count (`r^2 < 1`), adaptive bound.
/// * [`PlaneMethod::Mlesac`] (Torr & Zisserman 2000, as PCL's `SampleConsensusMLESAC`):
///   inliers Gaussian with `sigma = T/2`, outliers uniform over the cloud's bounding-box
///   diagonal `v`; the mixing weight `gamma` from `em_iterations` EM steps starting at 0.5;
///   minimise `-sum log(gamma p_in(e_i) + (1-gamma) / v)`.
/// * [`PlaneMethod::Mmlesac`], the paper's Algorithm 1: every point carries a validity
///   `P(c_i)`, initially 0.5. Samples are drawn with probability proportional to `P(c_i)`;
///   the score is eq. 6 with the point's validity as its inlier prior,
///   `-sum log(P_i p_in(e_i) + (1-P_i) / v)`. Each new best hypothesis classifies the points
///   at `T` (eq. 7-8) and accumulates `S_i += [inlier]` (eq. 9); once `j >= 0.15 upp_max`
///   the validities become `P_i = S_i / n_best` (eq. 10, `n_best` = number of
///   accumulations) and the best score is re-evaluated under them. `upp_max` follows eq.
///   11-12 (see [`iteration_bound`]) with eq. 11's fraction read under the guided sampler
///   (`guided_bound`). Deviation: `P_i` is clamped to `[0.02, 0.98]` so
///   that no point becomes unsampleable or a certain inlier (the paper leaves `S_i = 0`
///   undefined for the log and the sampler).
///
/// All methods finish with `refit_rounds` least-squares refits on all points.
pub fn fit_plane<R: Rng + ?Sized>(
    cloud: &Cloud,
    method: PlaneMethod,
    params: &FitParams,
    rng: &mut R,
) -> Result<PlaneFit, SegmentError> {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2() {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { fit_plane_avx2(cloud, method, params, rng) };
    }
    fit_plane_body(cloud, method, params, rng)
}

/// [`fit_plane_body`] compiled for AVX2 (chosen at run time): the per-hypothesis residual and
/// score loops run 8 lanes wide; they round exactly as the baseline build does.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fit_plane_avx2<R: Rng + ?Sized>(
    cloud: &Cloud,
    method: PlaneMethod,
    params: &FitParams,
    rng: &mut R,
) -> Result<PlaneFit, SegmentError> {
    fit_plane_body(cloud, method, params, rng)
}

#[inline(always)]
fn fit_plane_body<R: Rng + ?Sized>(
    cloud: &Cloud,
    method: PlaneMethod,
    params: &FitParams,
    rng: &mut R,
) -> Result<PlaneFit, SegmentError> {
    let n = cloud.len();
    if n < 3 {
        return Err(SegmentError::TooFewPoints(n));
    }
    if !(params.threshold_m.is_finite() && params.threshold_m > 0.0) {
        return Err(SegmentError::Config(format!(
            "threshold_m must be > 0, got {}",
            params.threshold_m
        )));
    }
    let inv_t = 1.0 / params.threshold_m;
    let sub = Subset::draw(cloud, params.score_points.max(3), rng);
    let m = sub.len();
    let mut r2 = vec![0.0f32; m];

    // Outlier density: uniform over the bounding-box diagonal (as PCL's MLESAC).
    let diag = {
        let ext = |v: &[f32]| {
            let (lo, hi) = v
                .iter()
                .fold((f32::MAX, f32::MIN), |(l, h), &a| (l.min(a), h.max(a)));
            (hi - lo) as f64
        };
        let d = (ext(&sub.x).powi(2) + ext(&sub.y).powi(2) + ext(&sub.z).powi(2)).sqrt();
        d.max(params.threshold_m)
    };
    // rho_i = p_in / p_out = exp(-(e/sigma)^2/2) / (sqrt(2 pi) sigma_i) * v with
    // sigma_i = T / (2 w_i), e/sigma = 2 r: rho_i = exp(-2 r^2) * rho0 * w_i.
    let rho0 = (2.0 * diag / (params.threshold_m * (2.0 * std::f64::consts::PI).sqrt())) as f32;

    // MMLESAC state: validities, the log-odds offsets `c_i = ln(q_i rho0 w_i)` with
    // `q = P/(1-P)` (see [`mmlesac_score`]), accumulation S, sampling weights.
    let mut validity = vec![0.5f32; m];
    let log_odds = |p: f32, w: f32| ((p / (1.0 - p)) as f64 * rho0 as f64 * w as f64).ln() as f32;
    let mut lc: Vec<f32> = sub.w.iter().map(|&w| log_odds(0.5, w)).collect();
    let mut ceiling = Ceiling::default();
    let mut acc = vec![0u32; m];
    let mut n_best = 0u32;
    let mut cum: Vec<f64> = Vec::new();
    let guided = method == PlaneMethod::Mmlesac;
    let rebuild_cum = |validity: &[f32], cum: &mut Vec<f64>| {
        cum.clear();
        let mut s = 0.0f64;
        for &p in validity {
            s += p as f64;
            cum.push(s);
        }
    };
    if guided {
        rebuild_cum(&validity, &mut cum);
        score_ceiling(&lc, &mut ceiling);
    }

    let mut best: Option<[f64; 4]> = None;
    let mut best_score = f64::NEG_INFINITY;
    let mut bound = params.max_iterations as f64;
    let mut j = 0usize;
    let mut degenerate = 0usize;
    let max_iter = params.max_iterations.max(1);
    let guided_stop = guided && params.guided_bound;
    let min_iter = if guided_stop {
        params.guided_min_iterations
    } else {
        params.min_iterations
    };
    while j < max_iter {
        if !params.fixed_iterations && j >= min_iter && (j as f64) >= bound {
            break;
        }
        // Draw 3 distinct points.
        let mut s = [0usize; 3];
        let mut k = 0;
        let mut tries = 0;
        while k < 3 && tries < 64 {
            tries += 1;
            let i = if guided {
                let total = cum.last().copied().unwrap_or(0.0);
                let u = rng.random::<f64>() * total;
                cum.partition_point(|&c| c <= u).min(m - 1)
            } else {
                rng.random_range(0..m)
            };
            if !s[..k].contains(&i) {
                s[k] = i;
                k += 1;
            }
        }
        j += 1;
        let h = if k == 3 {
            plane_from([sub.point(s[0]), sub.point(s[1]), sub.point(s[2])])
        } else {
            None
        };
        let Some(h) = h else {
            degenerate += 1;
            continue;
        };
        let score = match method {
            PlaneMethod::Ransac => {
                sub.r2(h, inv_t, &mut r2);
                count_inliers(&r2) as f64
            }
            PlaneMethod::Mlesac => {
                sub.r2(h, inv_t, &mut r2);
                mlesac_score(&r2, &sub.w, rho0, params.em_iterations)
            }
            PlaneMethod::Mmlesac => mmlesac_score(h, inv_t, &sub, &lc, &ceiling, best_score),
        };
        if score > best_score {
            best_score = score;
            best = Some(h);
            if guided {
                // The fused score keeps no residuals; the (rare) new best needs them.
                sub.r2(h, inv_t, &mut r2);
            }
            let inl = count_inliers(&r2);
            bound = if guided_stop {
                guided_bound(&r2, &validity, &cum, params.confidence)
            } else {
                iteration_bound(1.0 - inl as f64 / m as f64, params.confidence, 3)
            };
            if guided {
                n_best += 1;
                for (a, &r) in acc.iter_mut().zip(&r2) {
                    *a += (r < 1.0) as u32;
                }
                if j as f64 >= 0.15 * bound.min(max_iter as f64) {
                    for i in 0..m {
                        let p = (acc[i] as f32 / n_best as f32).clamp(0.02, 0.98);
                        // Most points sit at a clamp from one update to the next; their
                        // offset (a libm `ln`) is unchanged.
                        if p.to_bits() != validity[i].to_bits() {
                            validity[i] = p;
                            lc[i] = log_odds(p, sub.w[i]);
                        }
                    }
                    rebuild_cum(&validity, &mut cum);
                    score_ceiling(&lc, &mut ceiling);
                    best_score = mmlesac_score(h, inv_t, &sub, &lc, &ceiling, f64::NEG_INFINITY);
                    if guided_stop {
                        bound = guided_bound(&r2, &validity, &cum, params.confidence);
                    }
                }
            }
        }
    }
    let Some(mut h) = best else {
        return Err(SegmentError::Degenerate {
            points: n,
            samples: degenerate,
        });
    };

    // Consensus on all points, least-squares refits.
    let mut all_r2 = vec![0.0f32; n];
    let mut inliers: Vec<u32> = Vec::new();
    let collect = |h: [f64; 4], all_r2: &mut [f32], inliers: &mut Vec<u32>| {
        residuals2(h, inv_t, &cloud.x, &cloud.y, &cloud.z, &cloud.w, all_r2);
        inliers.clear();
        inliers.extend(
            all_r2
                .iter()
                .enumerate()
                .filter(|(_, r)| **r < 1.0)
                .map(|(i, _)| i as u32),
        );
    };
    collect(h, &mut all_r2, &mut inliers);
    for _ in 0..params.refit_rounds {
        match fit_least_squares(cloud, &inliers) {
            Some(refit) => {
                h = refit;
                collect(h, &mut all_r2, &mut inliers);
            }
            None => break,
        }
    }
    let h = orient(h);
    let rms_m = if inliers.is_empty() {
        0.0
    } else {
        let s: f64 = inliers
            .iter()
            .map(|&i| {
                let i = i as usize;
                let e = h[0] * cloud.x[i] as f64
                    + h[1] * cloud.y[i] as f64
                    + h[2] * cloud.z[i] as f64
                    + h[3];
                e * e
            })
            .sum();
        (s / inliers.len() as f64).sqrt()
    };
    Ok(PlaneFit {
        coeffs: h,
        inliers,
        iterations: j,
        bound: if bound.is_finite() {
            bound.ceil() as usize
        } else {
            usize::MAX
        },
        rms_m,
    })
}

/// MLESAC log-likelihood (up to a constant; larger is better) with EM for `gamma`:
/// `n log(1-gamma) + sum_near ln(1 + gamma/(1-gamma) rho_i)`.
fn mlesac_score(r2: &[f32], w: &[f32], rho0: f32, em_iterations: usize) -> f64 {
    let mut rho: Vec<f32> = Vec::with_capacity(64);
    for (&r, &wi) in r2.iter().zip(w) {
        if r < NEAR_R2 {
            rho.push((-2.0 * r).exp() * rho0 * wi);
        }
    }
    let n = r2.len() as f64;
    let mut gamma = 0.5f64;
    for _ in 0..em_iterations {
        // Far points have zero inlier posterior.
        let s: f64 = rho
            .iter()
            .map(|&p| {
                let a = gamma * p as f64;
                a / (a + (1.0 - gamma))
            })
            .sum();
        gamma = (s / n).clamp(1e-4, 1.0 - 1e-4);
    }
    let g = (gamma / (1.0 - gamma)) as f32;
    let near: f64 = rho.iter().map(|&p| (g * p).ln_1p() as f64).sum();
    n * (1.0 - gamma).ln() + near
}

/// MMLESAC log-likelihood with per-point priors, up to the hypothesis-independent
/// `sum log((1-P_i) p_out)`: `sum_near ln(1 + q_i rho_i)` with `q_i = P_i / (1-P_i)`, for
/// hypothesis `h` over the scored subset. With `rho_i = exp(-2 r_i^2) rho0 w_i` each term
/// is `softplus(c_i - 2 r_i^2)`, `c_i = ln(q_i rho0 w_i)` (`lc`, recomputed only when the
/// validities change), which costs one `exp` and a polynomial per point instead of an
/// `exp`, a `ln` and two divisions.
///
/// Every hypothesis pays this, so the residuals and the terms are computed together per
/// block of [`SCORE_BLOCK`] points and never stored: eight points at a time, branch-free
/// within the block (far points masked to 0), summed in eight f64 lanes in a fixed order
/// (point `i` into lane `i mod 8`, the last `n mod 8` points apart). The subset is in image
/// order, so the near points of a hypothesis come in runs: a block without one adds
/// exactly 0 and is skipped.
///
/// Early exit (exact): a term is at most its value at zero residual, `softplus(c_i)`. Every
/// [`CEILING_STRIDE`] blocks, when the partial sum plus that ceiling over the points left
/// (`ceiling[b]`, from [`score_ceiling`]) cannot exceed `to_beat`, the hypothesis cannot
/// become the best: the result is `-inf`, and the search goes on exactly as if it had
/// been scored.
///
/// Pre-test (exact): before any term, one pass of residuals alone sums the ceilings of the
/// near points ([`near_ceiling`]); far points add exactly 0, so when that sum cannot exceed
/// `to_beat` neither can the score. Most hypotheses of a small plane's fit end there, at a
/// fraction of a scoring pass's cost (the `exp` and the polynomial are most of it).
#[inline(always)]
fn mmlesac_score(
    h: [f64; 4],
    inv_t: f64,
    sub: &Subset,
    lc: &[f32],
    ceiling: &Ceiling,
    to_beat: f64,
) -> f64 {
    use depthflow_runtime::fastmath::softplus;
    let a = (h[0] * inv_t) as f32;
    let b = (h[1] * inv_t) as f32;
    let c = (h[2] * inv_t) as f32;
    let d = (h[3] * inv_t) as f32;
    if to_beat.is_finite() && near_ceiling([a, b, c, d], sub, &ceiling.point) <= to_beat {
        return f64::NEG_INFINITY;
    }
    let ceiling = &ceiling.rest;
    let n = sub.len().min(lc.len());
    let (x, y, z, w, lc) = (&sub.x[..n], &sub.y[..n], &sub.z[..n], &sub.w[..n], &lc[..n]);
    let full = n - n % 8;
    let mut acc = [0f64; 8];
    let mut tail = [0f32; 8];
    // Residuals and terms of one block; false (terms untouched) if no point is near.
    #[inline(always)]
    fn block(h: [f32; 4], (x, y, z, w, lc): Points<'_>, r2: &mut [f32], t: &mut [f32]) -> bool {
        let len = r2.len().min(t.len()).min(x.len());
        let (x, y, z, w, lc) = (&x[..len], &y[..len], &z[..len], &w[..len], &lc[..len]);
        // Near points counted in integer lanes: `f32::min`'s NaN rule keeps a min fold
        // scalar.
        let mut near = 0u32;
        for k in 0..len {
            let r = (h[0] * x[k] + h[1] * y[k] + h[2] * z[k] + h[3]) * w[k];
            r2[k] = r * r;
            near += (r2[k] < NEAR_R2) as u32;
        }
        if near == 0 {
            return false;
        }
        for k in 0..len {
            let v = softplus(lc[k] - 2.0 * r2[k]);
            t[k] = if r2[k] < NEAR_R2 { v } else { 0.0 };
        }
        true
    }
    let hf = [a, b, c, d];
    let whole = n / SCORE_BLOCK * SCORE_BLOCK;
    let mut r2 = [0f32; SCORE_BLOCK];
    let mut t = [0f32; SCORE_BLOCK];
    // Whole blocks as fixed-size arrays: each loop above unrolls into four independent
    // 8-lane chains. (`whole <= full`: the block length is a multiple of 8.)
    for (blk, ((((xb, yb), zb), wb), cb)) in x[..whole]
        .as_chunks::<SCORE_BLOCK>()
        .0
        .iter()
        .zip(y[..whole].as_chunks::<SCORE_BLOCK>().0)
        .zip(z[..whole].as_chunks::<SCORE_BLOCK>().0)
        .zip(w[..whole].as_chunks::<SCORE_BLOCK>().0)
        .zip(lc[..whole].as_chunks::<SCORE_BLOCK>().0)
        .enumerate()
    {
        if blk % CEILING_STRIDE == 0
            && blk > 0
            && let Some(&rest) = ceiling.get(blk)
            && acc.iter().sum::<f64>() + rest <= to_beat
        {
            return f64::NEG_INFINITY;
        }
        if block(hf, (xb, yb, zb, wb, cb), &mut r2, &mut t) {
            for ch in t.as_chunks::<8>().0 {
                for l in 0..8 {
                    acc[l] += ch[l] as f64;
                }
            }
        }
    }
    let b0 = whole;
    let rest = (&x[b0..], &y[b0..], &z[b0..], &w[b0..], &lc[b0..]);
    if b0 < n && block(hf, rest, &mut r2[..n - b0], &mut t[..n - b0]) {
        for (k, &v) in t[..n - b0].iter().enumerate() {
            let e = b0 + k;
            if e < full {
                acc[e % 8] += v as f64;
            } else {
                tail[e - full] = v;
            }
        }
    }
    let tail: f64 = tail[..n - full].iter().map(|&t| t as f64).sum();
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7])) + tail
}

/// A block of the scored subset: `x`, `y`, `z`, `w` and the log-odds offsets `c`.
type Points<'a> = (&'a [f32], &'a [f32], &'a [f32], &'a [f32], &'a [f32]);

/// Blocks between the early-exit tests of [`mmlesac_score`].
const CEILING_STRIDE: usize = 4;

/// Upper bounds of the MMLESAC terms ([`mmlesac_score`]): per point, the term at zero
/// residual, `softplus(c_i)`, plus a 1e-5 relative and absolute allowance for the rounding
/// of the polynomial and of the sums, so the early exits never change a result.
#[derive(Default)]
struct Ceiling {
    /// Per point: the bound for `r^2 < 1`, for `1 <= r^2 < 4` (the term at `r^2 = 1`) and for
    /// `4 <= r^2 <` [`NEAR_R2`] (at `r^2 = 4`). The term falls with `r^2`, so the outer part
    /// of the near band, which most points of a wrong hypothesis fall in, counts for little.
    point: [Vec<f32>; 3],
    /// `rest[b]`: the sum over the points from block `b` on.
    rest: Vec<f64>,
}

#[inline(always)]
fn score_ceiling(lc: &[f32], ceiling: &mut Ceiling) {
    use depthflow_runtime::fastmath::softplus;
    let blocks = lc.len().div_ceil(SCORE_BLOCK);
    // `c - 2 r^2` is computed as the score computes it, and rounding is monotonic, so the
    // offsets are exact bounds of the arguments. In f32 (so it runs eight lanes wide): the
    // allowance's own rounding is 6e-8 of it.
    // A plain loop, not `extend(map(..))`: the iterator's fold is a function of its own,
    // compiled without the caller's AVX2, and ran four lanes wide.
    for (pt, off) in ceiling.point.iter_mut().zip([0.0f32, 2.0, 8.0]) {
        pt.clear();
        pt.resize(lc.len(), 0.0);
        for (p, &c) in pt.iter_mut().zip(lc) {
            let u = softplus(c - off);
            *p = u + 1e-5 * u.abs().max(1.0);
        }
    }
    ceiling.rest.clear();
    ceiling.rest.resize(blocks + 1, 0.0);
    // A bound only steers the early exit, never a score, so its sums may run in any order:
    // eight f64 lanes (a serial f64 sum made this a tenth of the fit's time).
    for b in (0..blocks).rev() {
        let end = ((b + 1) * SCORE_BLOCK).min(lc.len());
        let mut acc = [0f64; 8];
        for ch in ceiling.point[0][b * SCORE_BLOCK..end].chunks(8) {
            for (a, &u) in acc.iter_mut().zip(ch) {
                *a += u as f64;
            }
        }
        ceiling.rest[b] = ceiling.rest[b + 1] + acc.iter().sum::<f64>();
    }
}

/// Sum of the ceilings `up` ([`Ceiling::point`]) of the points near (`r^2 <` [`NEAR_R2`])
/// the plane `h` (already divided by `T`), rounded up: the residuals as [`mmlesac_score`]
/// computes them, so the same points are near; eight f32 lanes of at most `n / 8` positive
/// terms each are off by less than `n / 8` half-ulps of their sum (3e-5 relative for the
/// default 2,048 points), and the result is raised by 1e-4 or, for larger subsets, by
/// `n / 8 + 1` ulps.
#[inline(always)]
fn near_ceiling(h: [f32; 4], sub: &Subset, up: &[Vec<f32>; 3]) -> f64 {
    let n = sub.len().min(up.iter().map(Vec::len).min().unwrap_or(0));
    let (x, y, z, w) = (&sub.x[..n], &sub.y[..n], &sub.z[..n], &sub.w[..n]);
    let (u0, u1, u2) = (&up[0][..n], &up[1][..n], &up[2][..n]);
    let whole = n / SCORE_BLOCK * SCORE_BLOCK;
    let mut acc = [0f32; 8];
    let mut t = [0f32; SCORE_BLOCK];
    // The bound of one point, by bit masks: selects became branches.
    #[inline(always)]
    fn bound(r: f32, u: [f32; 3]) -> f32 {
        let r2 = r * r;
        let m = |c: bool| (c as u32).wrapping_neg();
        let (a, b, c) = (m(r2 < 1.0), m(r2 < 4.0), m(r2 < NEAR_R2));
        f32::from_bits((u[0].to_bits() & a) | (u[1].to_bits() & b & !a) | (u[2].to_bits() & c & !b))
    }
    for ((((((xb, yb), zb), wb), ub0), ub1), ub2) in x[..whole]
        .as_chunks::<SCORE_BLOCK>()
        .0
        .iter()
        .zip(y[..whole].as_chunks::<SCORE_BLOCK>().0)
        .zip(z[..whole].as_chunks::<SCORE_BLOCK>().0)
        .zip(w[..whole].as_chunks::<SCORE_BLOCK>().0)
        .zip(u0[..whole].as_chunks::<SCORE_BLOCK>().0)
        .zip(u1[..whole].as_chunks::<SCORE_BLOCK>().0)
        .zip(u2[..whole].as_chunks::<SCORE_BLOCK>().0)
    {
        for k in 0..SCORE_BLOCK {
            let r = (h[0] * xb[k] + h[1] * yb[k] + h[2] * zb[k] + h[3]) * wb[k];
            t[k] = bound(r, [ub0[k], ub1[k], ub2[k]]);
        }
        for ch in t.as_chunks::<8>().0 {
            for l in 0..8 {
                acc[l] += ch[l];
            }
        }
    }
    let mut s: f64 = acc.iter().map(|&a| a as f64).sum();
    for i in whole..n {
        let r = (h[0] * x[i] + h[1] * y[i] + h[2] * z[i] + h[3]) * w[i];
        s += bound(r, [u0[i], u1[i], u2[i]]) as f64;
    }
    s * (1.0 + 1e-4f64.max((n / 8 + 1) as f64 * f64::from(f32::EPSILON)))
}

/// Points per block of the far-block skip in [`mmlesac_score`].
const SCORE_BLOCK: usize = 32;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn bound_reads_f_as_outlier_fraction() {
        // 50% outliers, 99%: the textbook 35 iterations.
        let b = iteration_bound(0.5, 0.99, 3);
        assert!((b - 34.5).abs() < 0.5, "{b}");
        assert_eq!(iteration_bound(0.0, 0.99, 3), 0.0);
        assert!(iteration_bound(1.0, 0.99, 3).is_infinite());
    }

    #[test]
    fn guided_bound_is_the_plain_bound_under_equal_validities() {
        // 300 of 1,000 points are inliers.
        let r2: Vec<f32> = (0..1000)
            .map(|i| if i % 10 < 3 { 0.5 } else { 4.0 })
            .collect();
        let cum_of = |v: &[f32]| -> Vec<f64> {
            v.iter()
                .scan(0.0f64, |s, &p| {
                    *s += p as f64;
                    Some(*s)
                })
                .collect()
        };
        let even = vec![0.5f32; 1000];
        let plain = iteration_bound(0.7, 0.99, 3);
        let b = guided_bound(&r2, &even, &cum_of(&even), 0.99);
        assert_eq!(b.to_bits(), plain.to_bits());
        // Validities that favour the consensus: a drawn point is an inlier with chance
        // 300 * 0.98 / (300 * 0.98 + 700 * 0.02) = 0.9545.
        let fav: Vec<f32> = r2
            .iter()
            .map(|&r| if r < 1.0 { 0.98 } else { 0.02 })
            .collect();
        let b = guided_bound(&r2, &fav, &cum_of(&fav), 0.99);
        let expect = iteration_bound(1.0 - 294.0 / 308.0, 0.99, 3);
        assert!((b - expect).abs() < 1e-6 * expect, "{b} vs {expect}");
        assert!(b < 5.0 && plain > 160.0, "{b} {plain}");
        // No validity mass: no bound.
        assert!(guided_bound(&r2, &even, &[], 0.99).is_infinite());
    }

    #[test]
    fn pca_recovers_tilted_plane() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = [0.2f64, -0.9, -0.3];
        let l = dot(n, n).sqrt();
        let n = [n[0] / l, n[1] / l, n[2] / l];
        let d = 1.3;
        let mut pts = Vec::new();
        for _ in 0..500 {
            let x: f64 = rng.random_range(-1.0..1.0);
            let z: f64 = rng.random_range(1.0..3.0);
            let y = -(n[0] * x + n[2] * z + d) / n[1];
            pts.push([x as f32, y as f32, z as f32]);
        }
        let c = Cloud::from_points(&pts);
        let idx: Vec<u32> = (0..c.len() as u32).collect();
        let h = fit_least_squares(&c, &idx).unwrap();
        assert!(normal_angle_deg(h, [n[0], n[1], n[2], d]) < 0.01);
        assert!(h[3] > 0.0);
    }

    /// The early exits (the residual pre-test and the running ceiling) only ever skip
    /// hypotheses that cannot beat the score to beat: every other score is bit for bit the
    /// one computed without a score to beat.
    #[test]
    fn early_exits_never_change_a_score() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        // A table (z = 1.2 + noise), a box's side and uniform clutter, 3,000 points.
        let mut pts = Vec::new();
        for i in 0..3000 {
            let (x, y): (f32, f32) = (rng.random_range(-0.6..0.6), rng.random_range(-0.4..0.4));
            pts.push(match i % 3 {
                0 => [x, y, 1.2 + rng.random_range(-0.004..0.004)],
                1 => [
                    0.1 + rng.random_range(-0.003..0.003),
                    y,
                    1.0 + x.abs() * 0.2,
                ],
                _ => [x, y, rng.random_range(0.8..1.6)],
            });
        }
        let c = Cloud::from_points(&pts);
        let sub = Subset::draw(&c, 2048, &mut rng);
        let m = sub.len();
        let rho0 = 480.0f64;
        // Validities as after a few updates: clamps and values between.
        let lc: Vec<f32> = (0..m)
            .map(|i| {
                let p = [0.02f64, 0.98, 0.5, 0.75][i % 4];
                (p / (1.0 - p) * rho0).ln() as f32
            })
            .collect();
        let mut ceiling = Ceiling::default();
        score_ceiling(&lc, &mut ceiling);
        let inv_t = 1.0 / 0.005;
        // The table's own score: what a search that has found it must beat.
        let table = mmlesac_score(
            [0.0, 0.0, -1.0, 1.2],
            inv_t,
            &sub,
            &lc,
            &ceiling,
            f64::NEG_INFINITY,
        );
        let (mut skipped, mut kept) = (0, 0);
        for _ in 0..400 {
            let s = index::sample(&mut rng, m, 3).into_vec();
            let Some(h) = plane_from([sub.point(s[0]), sub.point(s[1]), sub.point(s[2])]) else {
                continue;
            };
            let full = mmlesac_score(h, inv_t, &sub, &lc, &ceiling, f64::NEG_INFINITY);
            let hf = [h[0], h[1], h[2], h[3]].map(|v| (v * inv_t) as f32);
            assert!(near_ceiling(hf, &sub, &ceiling.point) >= full);
            for to_beat in [full * 0.999, full * (1.0 - 1e-9), full, full * 1.5, table] {
                let got = mmlesac_score(h, inv_t, &sub, &lc, &ceiling, to_beat);
                if got == f64::NEG_INFINITY {
                    assert!(full <= to_beat, "skipped {full} against {to_beat}");
                    skipped += 1;
                } else {
                    assert_eq!(got.to_bits(), full.to_bits());
                    kept += 1;
                }
            }
        }
        // Both paths ran.
        assert!(
            skipped > 100 && kept > 100,
            "skipped {skipped}, kept {kept}"
        );
    }

    #[test]
    fn collinear_points_are_degenerate() {
        assert!(plane_from([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.0, 0.0, 1.0]]).is_none());
        let c = Cloud::from_points(&[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.0, 0.0, 1.0]]);
        assert!(fit_least_squares(&c, &[0, 1, 2]).is_none());
    }
}
