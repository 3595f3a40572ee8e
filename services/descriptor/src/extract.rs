//! Patch-level kernel descriptors and the segment's global geometric values.

use crate::basis::{Table, accumulate};
use crate::kernels::{
    GRAD_CONTRAST, Kernels, LBP_CONTRAST, SIZE_BIN_M, SPIN_BIN_M, SPIN_SUPPORT_M, normal_bin,
    spin_bins,
};
use crate::prep::{Integral, Prepared};
use crate::{DescriptorConfig, DescriptorError, FamilyPatches, PatchFeatures};

/// A dense patch is used when at least this fraction of its pixels are object pixels.
const MIN_PATCH_FILL: usize = 8;

/// Patch origins along one axis: KDES 2.0 centres the grid (`offset = rem / 2`); a side shorter
/// than the patch gets one patch at 0 (its outside pixels simply do not contribute).
pub(crate) fn grid(n: usize, ps: usize, stride: usize) -> Vec<usize> {
    if n <= ps {
        return vec![0];
    }
    let off = ((n - ps) % stride) / 2;
    (off..=n - ps).step_by(stride.max(1)).collect()
}

/// Runs `f` compiled for the best instruction set pulp dispatches to on this CPU (AVX2 on
/// x86-64, chosen at run time), so the element-wise loops inside vectorise 8 wide instead of
/// SSE2's 4. Element-wise loops and sequential sums round exactly as the baseline build
/// does (no FMA contraction), so the output does not depend on the CPU.
#[inline(always)]
pub(crate) fn simd<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

/// Patch centre as a position in the segment's box, in `[0, 1)`.
fn rel(x: f32, n: usize) -> f32 {
    (x / n as f32).clamp(0.0, 0.999_999)
}

/// Width of the register-resident accumulator block of [`dense_family`].
const BLOCK: usize = 40;

/// `F = Σ_z w̃_z A[idx_z] ⊙ P[z]` of one patch. The sum runs in blocks of [`BLOCK`] output
/// values whose accumulator stays in vector registers across the patch's pixels, so each
/// pixel only streams its two table rows; a whole-row accumulator went through memory
/// for every pixel and was bandwidth-bound.
#[inline(always)]
fn patch_sum(f: &mut [f32], pixels: &[(usize, usize, f32)], a: &Table, pos: &Table) {
    let dim = f.len();
    let mut start = 0;
    while start + BLOCK <= dim {
        let mut acc = [0f32; BLOCK];
        for &(ai, pi, w) in pixels {
            let (ar, pr) = (
                &a.row(ai)[start..start + BLOCK],
                &pos.row(pi)[start..start + BLOCK],
            );
            for ((o, x), y) in acc.iter_mut().zip(ar).zip(pr) {
                *o += w * x * y;
            }
        }
        f[start..start + BLOCK].copy_from_slice(&acc);
        start += BLOCK;
    }
    for &(ai, pi, w) in pixels {
        accumulate(
            &mut f[start..],
            &a.row(ai)[start..],
            &pos.row(pi)[start..],
            w,
        );
    }
}

/// Gradient and LBP: `F = Σ_z w̃_z A[idx_z] ⊙ P[z]` with `w̃ = w / max(‖w‖, contrast)` over the
/// patch's object pixels (KDES 2.0 normalisation).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn dense_family(
    p: &Prepared,
    ps: usize,
    stride: usize,
    weight: &[f32],
    index: impl Fn(usize) -> usize,
    a: &Table,
    pos: &Table,
    contrast: f32,
) -> FamilyPatches {
    let dim = a.dim;
    let mut out = FamilyPatches {
        dim,
        ..Default::default()
    };
    let min_fill = (ps * ps / MIN_PATCH_FILL).max(1);
    // (attribute row, position row, weight) of the patch's object pixels, row-major.
    let mut pixels: Vec<(usize, usize, f32)> = Vec::with_capacity(ps * ps);
    let mut f = vec![0f32; dim];
    for &py in &grid(p.h, ps, stride) {
        for &px in &grid(p.w, ps, stride) {
            let (rh, cw) = ((p.h - py).min(ps), (p.w - px).min(ps));
            pixels.clear();
            let mut s2 = 0f32;
            for r in 0..rh {
                for c in 0..cw {
                    let i = (py + r) * p.w + px + c;
                    if p.obj[i] {
                        s2 += weight[i] * weight[i];
                        pixels.push((index(i), r * ps + c, weight[i]));
                    }
                }
            }
            if pixels.len() < min_fill {
                continue;
            }
            let scale = 1.0 / s2.sqrt().max(contrast);
            pixels.iter_mut().for_each(|q| q.2 *= scale);
            patch_sum(&mut f, &pixels, a, pos);
            out.values.extend_from_slice(&f);
            out.positions.push([
                rel(px as f32 + ps as f32 / 2.0, p.w),
                rel(py as f32 + ps as f32 / 2.0, p.h),
            ]);
        }
    }
    out
}

/// Spin/normal and size descriptors of the large patches, which share centres.
#[inline(always)]
pub(crate) fn shape_and_size(
    p: &Prepared,
    k: &Kernels,
    cfg: &DescriptorConfig,
    sample: &[[f32; 3]],
) -> (FamilyPatches, FamilyPatches) {
    let (ps, stride, step) = (
        cfg.shape_patch_size as usize,
        cfg.shape_stride as usize,
        cfg.shape_sample_step.max(1) as usize,
    );
    let want_shape = cfg.families.shape;
    let want_size = cfg.families.size;
    let mut shape = FamilyPatches {
        dim: k.spin.dim(),
        ..Default::default()
    };
    let mut size = FamilyPatches {
        dim: k.size.dim(),
        ..Default::default()
    };
    let integral = Integral::new(p);
    // Normals on the sampling lattice (absolute step grid, shared by overlapping patches).
    let (lw, lh) = (p.w.div_ceil(step), p.h.div_ceil(step));
    let mut normals: Vec<Option<[f32; 3]>> = vec![None; lw * lh];
    if want_shape {
        for lr in 0..lh {
            for lc in 0..lw {
                let (r, c) = (lr * step, lc * step);
                if p.obj[r * p.w + c] {
                    normals[lr * lw + lc] = integral.normal(p, r, c);
                }
            }
        }
    }
    let (_, nb) = spin_bins();
    let support = SPIN_SUPPORT_M as f32;
    let inv_bin = 1.0 / SPIN_BIN_M as f32;
    let last_dist = k.size_dist.rows().saturating_sub(1);
    let mut counts = vec![0u32; last_dist + 1];
    for &py in &grid(p.h, ps, stride) {
        for &px in &grid(p.w, ps, stride) {
            let (r1, c1) = ((py + ps).min(p.h), (px + ps).min(p.w));
            // Centre: the lattice pixel with a normal (or just valid, for size) nearest the
            // patch centre; ties keep the first in scan order.
            let (cr, cc) = (py as f32 + ps as f32 / 2.0, px as f32 + ps as f32 / 2.0);
            let mut best: Option<(f32, usize, usize)> = None;
            let mut lattice = 0usize;
            for lr in py.div_ceil(step)..r1.div_ceil(step) {
                for lc in px.div_ceil(step)..c1.div_ceil(step) {
                    let (r, c) = (lr * step, lc * step);
                    let i = r * p.w + c;
                    let ok = if want_shape {
                        normals[lr * lw + lc].is_some()
                    } else {
                        p.obj[i]
                    };
                    if !ok {
                        continue;
                    }
                    lattice += 1;
                    let d = (r as f32 - cr).powi(2) + (c as f32 - cc).powi(2);
                    if best.is_none_or(|b| d < b.0) {
                        best = Some((d, r, c));
                    }
                }
            }
            let cells = (r1 - py).div_ceil(step) * (c1 - px).div_ceil(step);
            let Some((_, br, bc)) = best else { continue };
            if lattice * MIN_PATCH_FILL < cells || lattice < 4 {
                continue;
            }
            let centre = p.pts[br * p.w + bc];
            let position = [rel(cc, p.w), rel(cr, p.h)];
            if want_shape {
                let nc = normals[(br / step) * lw + bc / step].unwrap_or([0.0, 0.0, -1.0]);
                let mut items: Vec<(usize, usize)> = Vec::new();
                for lr in py.div_ceil(step)..r1.div_ceil(step) {
                    for lc in px.div_ceil(step)..c1.div_ceil(step) {
                        let Some(nq) = normals[lr * lw + lc] else {
                            continue;
                        };
                        let q = p.pts[lr * step * p.w + lc * step];
                        let d = [q[0] - centre[0], q[1] - centre[1], q[2] - centre[2]];
                        let beta = nc[0] * d[0] + nc[1] * d[1] + nc[2] * d[2];
                        let alpha = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - beta * beta)
                            .max(0.0)
                            .sqrt();
                        if alpha > support || beta.abs() > support {
                            continue;
                        }
                        let ia = (alpha * inv_bin).round() as usize;
                        let ib = ((beta + support) * inv_bin).round() as usize;
                        let cosn = nc[0] * nq[0] + nc[1] * nq[1] + nc[2] * nq[2];
                        items.push((normal_bin(cosn), ia * nb + ib));
                    }
                }
                if !items.is_empty() {
                    let w = 1.0 / items.len() as f32;
                    let mut f = vec![0f32; shape.dim];
                    for (a, b) in items {
                        accumulate(&mut f, k.spin_normal.row(a), k.spin_coord.row(b), w);
                    }
                    shape.values.extend_from_slice(&f);
                    shape.positions.push(position);
                }
            }
            if want_size && !sample.is_empty() {
                // Histogram of the distance bins first: the samples of one patch fall in a
                // few hundred of the 1 mm bins, so each bin's row is added once, weighted by
                // its count, instead of once per sample.
                let inv = 1.0 / SIZE_BIN_M as f32;
                let (mut lo, mut hi) = (usize::MAX, 0usize);
                for s in sample {
                    let d = ((s[0] - centre[0]).powi(2)
                        + (s[1] - centre[1]).powi(2)
                        + (s[2] - centre[2]).powi(2))
                    .sqrt();
                    let bin = ((d * inv).round() as usize).min(last_dist);
                    counts[bin] += 1;
                    lo = lo.min(bin);
                    hi = hi.max(bin);
                }
                let w = 1.0 / sample.len() as f32;
                let mut f = vec![0f32; size.dim];
                for (bin, cnt) in counts.iter_mut().enumerate().take(hi + 1).skip(lo) {
                    if *cnt > 0 {
                        let wc = w * *cnt as f32;
                        for (o, a) in f.iter_mut().zip(k.size_dist.row(bin)) {
                            *o += wc * a;
                        }
                        *cnt = 0;
                    }
                }
                size.values.extend_from_slice(&f);
                size.positions.push(position);
            }
        }
    }
    (shape, size)
}

/// Up to `max` of the segment's points, evenly spaced in scan order (deterministic).
pub(crate) fn sample_points(p: &Prepared, max: usize) -> Vec<[f32; 3]> {
    let n = p.valid.len();
    let take = n.min(max.max(1));
    (0..take)
        .map(|j| p.pts[p.valid[j * n / take] as usize])
        .collect()
}

/// Compactness (eq. 17-18): object area over the area of the minimum-area rectangle enclosing
/// the mask (rotating calipers over the convex hull of pixel centres; each pixel's own extent is
/// added to the rectangle's sides so a filled rectangle scores 1).
pub(crate) fn compactness(p: &Prepared) -> f32 {
    let mut pts: Vec<(i64, i64)> = p
        .valid
        .iter()
        .map(|&i| ((i as usize % p.w) as i64, (i as usize / p.w) as i64))
        .collect();
    pts.sort_unstable();
    pts.dedup();
    let hull = convex_hull(&pts);
    let mut best = f64::INFINITY;
    let nh = hull.len();
    if nh < 3 {
        // Collinear pixels: a one-pixel-wide strip.
        let (xs, ys): (Vec<i64>, Vec<i64>) = pts.iter().copied().unzip();
        let span = |v: &[i64]| (v.iter().max().unwrap_or(&0) - v.iter().min().unwrap_or(&0)) as f64;
        best = (span(&xs).max(span(&ys)) + 1.0) * 1.0;
    } else {
        for i in 0..nh {
            let (a, b) = (hull[i], hull[(i + 1) % nh]);
            let (ex, ey) = ((b.0 - a.0) as f64, (b.1 - a.1) as f64);
            let len = (ex * ex + ey * ey).sqrt();
            if len == 0.0 {
                continue;
            }
            let (ux, uy) = (ex / len, ey / len);
            let (mut lo_u, mut hi_u, mut lo_v, mut hi_v) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for q in &hull {
                let (dx, dy) = ((q.0 - a.0) as f64, (q.1 - a.1) as f64);
                let u = dx * ux + dy * uy;
                let v = -dx * uy + dy * ux;
                lo_u = lo_u.min(u);
                hi_u = hi_u.max(u);
                lo_v = lo_v.min(v);
                hi_v = hi_v.max(v);
            }
            best = best.min((hi_u - lo_u + 1.0) * (hi_v - lo_v + 1.0));
        }
    }
    ((p.valid.len() as f64 / best.max(1.0)).min(1.0)) as f32
}

fn convex_hull(pts: &[(i64, i64)]) -> Vec<(i64, i64)> {
    if pts.len() < 3 {
        return pts.to_vec();
    }
    let cross = |o: (i64, i64), a: (i64, i64), b: (i64, i64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut lower: Vec<(i64, i64)> = Vec::new();
    for &q in pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], q) <= 0 {
            lower.pop();
        }
        lower.push(q);
    }
    let mut upper: Vec<(i64, i64)> = Vec::new();
    for &q in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], q) <= 0 {
            upper.pop();
        }
        upper.push(q);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Lengths of the segment along its three principal axes (5th-95th percentile of the
/// projections, so flying pixels at depth edges do not inflate them), decreasing, metres.
pub(crate) fn extents(sample: &[[f32; 3]]) -> Result<[f32; 3], DescriptorError> {
    let n = sample.len();
    if n < 3 {
        return Err(DescriptorError::TooFewPixels { found: n, min: 3 });
    }
    let mut m = [0f64; 3];
    for s in sample {
        for k in 0..3 {
            m[k] += s[k] as f64 / n as f64;
        }
    }
    let cov = |i: usize, j: usize| {
        sample
            .iter()
            .map(|s| (s[i] as f64 - m[i]) * (s[j] as f64 - m[j]))
            .sum::<f64>()
            / n as f64
    };
    let e = crate::basis::sym_eig(3, cov)?;
    let mut out = [0f32; 3];
    for (k, axis) in e.vecs.iter().enumerate().take(3) {
        let mut proj: Vec<f64> = sample
            .iter()
            .map(|s| (0..3).map(|t| (s[t] as f64 - m[t]) * axis[t]).sum())
            .collect();
        proj.sort_by(f64::total_cmp);
        let lo = proj[(n - 1) * 5 / 100];
        let hi = proj[(n - 1) * 95 / 100];
        out[k] = (hi - lo) as f32;
    }
    out.sort_by(|a, b| b.total_cmp(a));
    Ok(out)
}

/// Kernel-PCA spectrum (eq. 16): the `count` largest eigenvalues of the Gaussian kernel matrix
/// `exp(-|p_i - p_j|² / (2σ²))` over up to `points` evenly sampled points, divided by the
/// number of points (the eigenvalues of the kernel covariance operator, independent of how many
/// points were sampled; they sum to 1 over the full spectrum). The paper's figure 8 plots the
/// leading eigenvalues; it does not say how they are scaled, so this normalisation is ours.
pub(crate) fn kpca_spectrum(
    sample: &[[f32; 3]],
    points: usize,
    sigma: f64,
    count: usize,
) -> Result<Vec<f32>, DescriptorError> {
    let n0 = sample.len();
    let n = n0.min(points);
    if n < 2 {
        return Err(DescriptorError::TooFewPixels { found: n, min: 2 });
    }
    let pick: Vec<[f64; 3]> = (0..n)
        .map(|j| sample[j * n0 / n].map(|v| v as f64))
        .collect();
    let g = 1.0 / (2.0 * sigma * sigma);
    let m = faer::Mat::<f64>::from_fn(n, n, |i, j| {
        let d2: f64 = (0..3).map(|t| (pick[i][t] - pick[j][t]).powi(2)).sum();
        (-g * d2).exp()
    });
    let vals = m
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .map_err(|e| DescriptorError::Numeric(format!("kernel PCA: {e:?}")))?;
    let mut out: Vec<f32> = vals
        .iter()
        .rev()
        .take(count)
        .map(|v| (v.max(0.0) / n as f64) as f32)
        .collect();
    out.resize(count, 0.0);
    Ok(out)
}

/// All patch-level descriptors and global values of one prepared segment.
///
/// The whole extraction runs under [`simd`], so the families' loops (all `inline(always)`)
/// are compiled for the dispatched instruction set.
pub(crate) fn patch_features(
    p: &Prepared,
    k: &Kernels,
    cfg: &DescriptorConfig,
) -> Result<PatchFeatures, DescriptorError> {
    simd(
        #[inline(always)]
        || patch_features_body(p, k, cfg),
    )
}

#[inline(always)]
fn patch_features_body(
    p: &Prepared,
    k: &Kernels,
    cfg: &DescriptorConfig,
) -> Result<PatchFeatures, DescriptorError> {
    let ps = cfg.patch_size as usize;
    let stride = cfg.stride as usize;
    let mut out = PatchFeatures::default();
    if cfg.families.gradient {
        out.gradient = dense_family(
            p,
            ps,
            stride,
            &p.gmag,
            |i| p.gbin[i] as usize,
            &k.grad_angle,
            &k.grad_pos,
            GRAD_CONTRAST,
        );
    }
    if cfg.families.lbp {
        out.lbp = dense_family(
            p,
            ps,
            stride,
            &p.lstd,
            |i| p.lbp[i] as usize,
            &k.lbp_pattern,
            &k.lbp_pos,
            LBP_CONTRAST,
        );
    }
    let sample = sample_points(p, cfg.max_size_points);
    if cfg.families.shape || cfg.families.size {
        let (shape, size) = shape_and_size(p, k, cfg, &sample);
        if cfg.families.shape {
            out.shape = shape;
            out.compactness = compactness(p);
        }
        if cfg.families.size {
            out.size = size;
            out.extents = extents(&sample)?;
            let area: f64 = p
                .valid
                .iter()
                .map(|&i| {
                    let z = p.z[i as usize] as f64;
                    z * z / (p.fx as f64 * p.fy as f64)
                })
                .sum();
            out.area_m2 = area as f32;
        }
    }
    if cfg.families.kpca {
        out.kpca = kpca_spectrum(
            &sample,
            cfg.kpca_points,
            cfg.kpca_sigma_m,
            crate::KPCA_COUNT,
        )?;
    }
    Ok(out)
}
