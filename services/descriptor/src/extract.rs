//! Patch-level kernel descriptors and the segment's global geometric values.

use crate::basis::{Table, accumulate};
use crate::kernels::{
    GRAD_CONTRAST, Kernels, LBP_CONTRAST, SIZE_BIN_M, SPIN_BIN_M, SPIN_SUPPORT_M, normal_bin,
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
/// SSE2's 4. The compiler never fuses `a * b + c` on its own; the table sums ask for it
/// (`mul_add`, one rounding instead of two and a third fewer instructions), which is correctly
/// rounded on every CPU (the instruction where the CPU has it, libm's `fmaf` where not), so
/// these loops give the same bits on any machine.
#[inline(always)]
pub(crate) fn simd<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

/// Patch centre as a position in the segment's box, in `[0, 1)`.
fn rel(x: f32, n: usize) -> f32 {
    (x / n as f32).clamp(0.0, 0.999_999)
}

/// Width of the register-resident accumulator blocks of [`dense_family`].
const BLOCK: usize = 40;

/// `out = Σ_z w_z A[i_z] ⊙ B[j_z]` over items `(i, j, w)` (a patch row's object pixels). The
/// sum runs in blocks of [`BLOCK`] output values whose accumulator stays in vector registers
/// across the items, so each item only streams its two table rows.
#[inline(always)]
fn pair_sum(out: &mut [f32], pixels: &[(usize, usize, f32)], a: &Table, cols: &Table) {
    let dim = out.len();
    let mut start = 0;
    while start + BLOCK <= dim {
        let mut acc = [0f32; BLOCK];
        for &(ai, ci, w) in pixels {
            let (ar, cr) = (
                &a.row(ai)[start..start + BLOCK],
                &cols.row(ci)[start..start + BLOCK],
            );
            for ((o, x), y) in acc.iter_mut().zip(ar).zip(cr) {
                *o = (w * x).mul_add(*y, *o);
            }
        }
        out[start..start + BLOCK].copy_from_slice(&acc);
        start += BLOCK;
    }
    out[start..].fill(0.0);
    for &(ai, ci, w) in pixels {
        accumulate(
            &mut out[start..],
            &a.row(ai)[start..],
            &cols.row(ci)[start..],
            w,
        );
    }
}

/// `out = w Σ_z N[a_z] ⊙ S_α[i_z] ⊙ S_β[j_z]` over a spin patch's points `(a, i, j)`, blocked
/// as [`pair_sum`].
#[inline(always)]
fn spin_sum(out: &mut [f32], items: &[(usize, usize, usize)], w: f32, k: &Kernels) {
    let (tn, ta, tb) = (&k.spin_normal, &k.spin_alpha, &k.spin_beta);
    let dim = out.len();
    let mut start = 0;
    while start + BLOCK <= dim {
        let mut acc = [0f32; BLOCK];
        let end = start + BLOCK;
        for &(a, i, j) in items {
            let (nr, ar, br) = (
                &tn.row(a)[start..end],
                &ta.row(i)[start..end],
                &tb.row(j)[start..end],
            );
            for (((o, x), y), z) in acc.iter_mut().zip(nr).zip(ar).zip(br) {
                *o = (x * y).mul_add(*z, *o);
            }
        }
        out[start..end].copy_from_slice(&acc);
        start = end;
    }
    out[start..].fill(0.0);
    for &(a, i, j) in items {
        let (nr, ar, br) = (
            &tn.row(a)[start..],
            &ta.row(i)[start..],
            &tb.row(j)[start..],
        );
        for (((o, x), y), z) in out[start..].iter_mut().zip(nr).zip(ar).zip(br) {
            *o = (x * y).mul_add(*z, *o);
        }
    }
    out.iter_mut().for_each(|v| *v *= w);
}

/// Adds one row tile's `Σ_z w_z A[i_z] ⊙ X[c_z]` to the row sum of the patch it is the left
/// half of (`X` rows `c`) and of the one it is the right half of (`X` rows `stride + c`), each
/// pixel's table row loaded once for both. Blocked as [`pair_sum`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile_sum(
    row: &mut [f32],
    dim: usize,
    left: Option<usize>,
    right: Option<usize>,
    pixels: &[(usize, usize, f32)],
    a: &Table,
    cols: &Table,
    stride: usize,
) {
    // The left half writes the patch's row sum, the right half adds to it.
    let mut put = |j: Option<usize>, start: usize, vals: &[f32], first: bool| {
        if let Some(j) = j {
            let g = &mut row[j * dim + start..j * dim + start + vals.len()];
            if first {
                g.copy_from_slice(vals);
            } else {
                g.iter_mut().zip(vals).for_each(|(o, v)| *o += v);
            }
        }
    };
    let mut start = 0;
    while start + BLOCK <= dim {
        let end = start + BLOCK;
        let (mut acc0, mut acc1) = ([0f32; BLOCK], [0f32; BLOCK]);
        for &(ai, ci, w) in pixels {
            let (ar, x0, x1) = (
                &a.row(ai)[start..end],
                &cols.row(ci)[start..end],
                &cols.row(ci + stride)[start..end],
            );
            for e in 0..BLOCK {
                let v = w * ar[e];
                acc0[e] = v.mul_add(x0[e], acc0[e]);
                acc1[e] = v.mul_add(x1[e], acc1[e]);
            }
        }
        put(left, start, &acc0, true);
        put(right, start, &acc1, false);
        start = end;
    }
    if start < dim {
        let (mut acc0, mut acc1) = (vec![0f32; dim - start], vec![0f32; dim - start]);
        for &(ai, ci, w) in pixels {
            let (ar, x0, x1) = (
                &a.row(ai)[start..],
                &cols.row(ci)[start..],
                &cols.row(ci + stride)[start..],
            );
            for e in 0..dim - start {
                let v = w * ar[e];
                acc0[e] = v.mul_add(x0[e], acc0[e]);
                acc1[e] = v.mul_add(x1[e], acc1[e]);
            }
        }
        put(left, start, &acc0, true);
        put(right, start, &acc1, false);
    }
}

/// `out = scale Σ_r Y[r] ⊙ G_r` over a patch's row sums `G_r` (blocked as [`pair_sum`]).
#[inline(always)]
fn column_sum<'a>(
    out: &mut [f32],
    sums: impl Iterator<Item = &'a [f32]> + Clone,
    rows: &Table,
    scale: f32,
) {
    let dim = out.len();
    let mut start = 0;
    while start + BLOCK <= dim {
        let mut acc = [0f32; BLOCK];
        for (r, g) in sums.clone().enumerate() {
            let (yr, gr) = (&rows.row(r)[start..start + BLOCK], &g[start..start + BLOCK]);
            for ((o, y), x) in acc.iter_mut().zip(yr).zip(gr) {
                *o = y.mul_add(*x, *o);
            }
        }
        out[start..start + BLOCK].copy_from_slice(&acc);
        start += BLOCK;
    }
    out[start..].fill(0.0);
    for (r, g) in sums.enumerate() {
        for ((o, y), x) in out[start..]
            .iter_mut()
            .zip(&rows.row(r)[start..])
            .zip(&g[start..])
        {
            *o += y * x;
        }
    }
    out.iter_mut().for_each(|v| *v *= scale);
}

/// Gradient and LBP: `F = Σ_z w̃_z A[idx_z] ⊙ P[z]` with `w̃ = w / max(‖w‖, contrast)` over the
/// patch's object pixels (KDES 2.0 normalisation).
///
/// The position factor is separable, `P[(r, c)] = Y[r] ⊙ X[c]` (see
/// [`crate::basis::GridBasis2`]), so `F = scale Σ_r Y[r] ⊙ G_r` with the row sums
/// `G_r = Σ_c w A[idx] ⊙ X[c]`. A patch row's sum is shared by the `ps / stride` patches that
/// overlap vertically, so each pixel costs `ps / stride` table products (one per patch column
/// that holds it) instead of `(ps / stride)²`. Row sums live in a ring of the last `ps` image
/// rows.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn dense_family(
    p: &Prepared,
    ps: usize,
    stride: usize,
    weight: &[f32],
    index: impl Fn(usize) -> usize,
    a: &Table,
    rows: &Table,
    cols: &Table,
    contrast: f32,
) -> FamilyPatches {
    let dim = a.dim;
    let mut out = FamilyPatches {
        dim,
        ..Default::default()
    };
    let min_fill = (ps * ps / MIN_PATCH_FILL).max(1);
    let (gy, gx) = (grid(p.h, ps, stride), grid(p.w, ps, stride));
    let (Some(&y0), Some(&y_last)) = (gy.first(), gy.last()) else {
        return out;
    };
    let nx = gx.len();
    // Per ring slot and patch column: the row sum, its Σ w² and its object pixel count.
    let mut ring = vec![0f32; ps * nx * dim];
    let mut ring_s2 = vec![0f32; ps * nx];
    let mut ring_n = vec![0usize; ps * nx];
    let mut pixels: Vec<(usize, usize, f32)> = Vec::with_capacity(ps);
    let mut f = vec![0f32; dim];
    let mut ks: Vec<usize> = Vec::with_capacity(ps);
    let mut next = 0usize;
    // Patches two strides wide (the default 16 / 8): each `stride`-wide tile of a row is the
    // left half of one patch and the right half of the next, so its pixels are read once for
    // both ([`tile_sum`]).
    let tiled = ps == 2 * stride;
    for r in y0..(y_last + ps).min(p.h) {
        let slot = (r - y0) % ps;
        if tiled {
            let base = slot * nx;
            for t in 0..=nx {
                let c0 = gx[0] + t * stride;
                if c0 >= p.w {
                    break;
                }
                pixels.clear();
                let mut s2 = 0f32;
                for c in 0..stride.min(p.w - c0) {
                    let i = r * p.w + c0 + c;
                    if p.obj[i] {
                        s2 += weight[i] * weight[i];
                        pixels.push((index(i), c, weight[i]));
                    }
                }
                // Tile t is the first contribution to patch t's row sum (it is written) and
                // the second to patch t - 1's (it is added), so no sum needs zeroing first.
                let (left, right) = ((t < nx).then_some(t), t.checked_sub(1));
                let row = &mut ring[base * dim..(base + nx) * dim];
                if pixels.is_empty() {
                    if let Some(j) = left {
                        row[j * dim..(j + 1) * dim].fill(0.0);
                    }
                } else {
                    tile_sum(row, dim, left, right, &pixels, a, cols, stride);
                }
                if let Some(j) = left {
                    ring_s2[base + j] = s2;
                    ring_n[base + j] = pixels.len();
                }
                if let Some(j) = right {
                    ring_s2[base + j] += s2;
                    ring_n[base + j] += pixels.len();
                }
            }
        }
        for (j, &px) in gx.iter().enumerate() {
            if tiled {
                break;
            }
            pixels.clear();
            let mut s2 = 0f32;
            for c in 0..(p.w - px).min(ps) {
                let i = r * p.w + px + c;
                if p.obj[i] {
                    s2 += weight[i] * weight[i];
                    pixels.push((index(i), c, weight[i]));
                }
            }
            let k = slot * nx + j;
            pair_sum(&mut ring[k * dim..(k + 1) * dim], &pixels, a, cols);
            ring_s2[k] = s2;
            ring_n[k] = pixels.len();
        }
        // Patch rows whose last image row this was (at most one: only a single patch
        // that covers a short side is clipped).
        while let Some(&py) = gy.get(next) {
            let rh = (p.h - py).min(ps);
            if py + rh - 1 != r {
                break;
            }
            next += 1;
            for (j, &px) in gx.iter().enumerate() {
                ks.clear();
                ks.extend((py..py + rh).map(|rr| ((rr - y0) % ps) * nx + j));
                let n: usize = ks.iter().map(|&k| ring_n[k]).sum();
                if n < min_fill {
                    continue;
                }
                let s2: f32 = ks.iter().map(|&k| ring_s2[k]).sum();
                let sums = ks.iter().map(|&k| &ring[k * dim..(k + 1) * dim]);
                column_sum(&mut f, sums, rows, 1.0 / s2.sqrt().max(contrast));
                out.values.extend_from_slice(&f);
                out.positions.push([
                    rel(px as f32 + ps as f32 / 2.0, p.w),
                    rel(py as f32 + ps as f32 / 2.0, p.h),
                ]);
            }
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
    // The lattice's points and normals as separate arrays, so the per-point spin
    // coordinates of a patch row are computed in one loop that vectorises.
    let soa = |f: &dyn Fn(usize) -> f32| -> Vec<f32> { (0..lw * lh).map(f).collect() };
    let lat = |li: usize| (li / lw) * step * p.w + (li % lw) * step;
    let nrm = |li: usize, t: usize| normals[li].map_or(0.0, |n| n[t]);
    let (qx, qy, qz) = if want_shape {
        (
            soa(&|li| p.pts[lat(li)][0]),
            soa(&|li| p.pts[lat(li)][1]),
            soa(&|li| p.pts[lat(li)][2]),
        )
    } else {
        Default::default()
    };
    let (nx, ny, nz) = if want_shape {
        (
            soa(&|li| nrm(li, 0)),
            soa(&|li| nrm(li, 1)),
            soa(&|li| nrm(li, 2)),
        )
    } else {
        Default::default()
    };
    let has: Vec<bool> = normals.iter().map(Option::is_some).collect();
    let mut row_items: Vec<(bool, usize, u32, u32)> = Vec::new();
    let mut items: Vec<(usize, usize, usize)> = Vec::new();
    let support = SPIN_SUPPORT_M as f32;
    let inv_bin = 1.0 / SPIN_BIN_M as f32;
    let last_dist = k.size_dist.rows().saturating_sub(1);
    let mut counts = vec![0u32; last_dist + 1];
    let last_bin = u32::try_from(last_dist).unwrap_or(u32::MAX);
    let mut bins: Vec<u32> = Vec::with_capacity(sample.len());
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
                items.clear();
                let (lc0, lc1) = (px.div_ceil(step), c1.div_ceil(step));
                for lr in py.div_ceil(step)..r1.div_ceil(step) {
                    let cells = lr * lw + lc0..lr * lw + lc1;
                    row_items.clear();
                    row_items.extend(cells.map(|li| {
                        let d = [qx[li] - centre[0], qy[li] - centre[1], qz[li] - centre[2]];
                        let beta = nc[0] * d[0] + nc[1] * d[1] + nc[2] * d[2];
                        let alpha = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - beta * beta)
                            .max(0.0)
                            .sqrt();
                        let keep = has[li] && alpha <= support && beta.abs() <= support;
                        let ia = (alpha * inv_bin).round() as u32;
                        let ib = ((beta + support) * inv_bin).round() as u32;
                        let cosn = nc[0] * nx[li] + nc[1] * ny[li] + nc[2] * nz[li];
                        (keep, normal_bin(cosn), ia, ib)
                    }));
                    items.extend(
                        row_items
                            .iter()
                            .filter(|q| q.0)
                            .map(|&(_, n, ia, ib)| (n, ia as usize, ib as usize)),
                    );
                }
                if !items.is_empty() {
                    let w = 1.0 / items.len() as f32;
                    let mut f = vec![0f32; shape.dim];
                    spin_sum(&mut f, &items, w, k);
                    shape.values.extend_from_slice(&f);
                    shape.positions.push(position);
                }
            }
            if want_size && !sample.is_empty() {
                // Histogram of the distance bins first: the samples of one patch fall in a
                // few hundred of the 1 mm bins, so each bin's row is added once, weighted by
                // its count, instead of once per sample.
                let inv = 1.0 / SIZE_BIN_M as f32;
                // Bins first in a loop of their own, which vectorises (square roots and
                // rounding 8 wide); the histogram's scattered increments cannot.
                bins.clear();
                bins.extend(sample.iter().map(|s| {
                    let d = ((s[0] - centre[0]).powi(2)
                        + (s[1] - centre[1]).powi(2)
                        + (s[2] - centre[2]).powi(2))
                    .sqrt();
                    ((d * inv).round() as u32).min(last_bin)
                }));
                let (mut lo, mut hi) = (usize::MAX, 0usize);
                for &b in &bins {
                    let bin = b as usize;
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
                            *o = wc.mul_add(*a, *o);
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
    // The hull of a pixel set is the hull of each row's first and last pixel.
    let mut pts: Vec<(i64, i64)> = Vec::with_capacity(2 * p.h);
    for (r, row) in p.obj.chunks_exact(p.w).enumerate() {
        if let (Some(a), Some(b)) = (row.iter().position(|&o| o), row.iter().rposition(|&o| o)) {
            pts.push((a as i64, r as i64));
            pts.push((b as i64, r as i64));
        }
    }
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

/// Rings of the outline left out of the curvature fit: a Kinect pixel at an object's edge
/// mixes the object with what lies behind it, and with them real crops fitted more convex
/// than their synthetic class (see [`crate::DescriptorConfig::border_px`]).
const CURVATURE_RINGS: u32 = 2;
/// Fewest pixels the fit keeps when leaving rings out (else it keeps more rings).
const CURVATURE_MIN_PIXELS: usize = 24;

/// Principal curvatures of the segment's surface along its mean viewing ray, larger first,
/// dimensionless and in (-1, 1): depth `d` along the ray is fitted by least squares as a
/// quadratic `[a b] H [a b]^T + linear + constant` of the lateral coordinates `(a, b)`,
/// which are divided by their RMS radius `s`; each eigenvalue `k` of `H / s` is reported as
/// `k / (1 + |k|)`. The same shape at any size or range gives the same pair. Positive: convex
/// towards the camera (depth grows away from the centre); negative: concave. A hemisphere
/// seen from above gives 0.31 each, the inside of a hemispherical bowl -0.33 each, a
/// cylinder seen from the side 0.34 and 0, a flat face two zeros
/// (`tests::curvatures_tell_convex_from_concave_at_any_scale`).
///
/// The compression bounds thin objects: across a banana's 4 cm the fitted `k` reached 8.5
/// (normalised by the RMS radius of its 18 cm length), and such tails raised the novelty
/// radius that model training learns (from 3.5 to 5.4 on the scenes must-show recipe), so
/// more clutter passed as known. Zeros when the fit is degenerate (fewer than 6 points, or
/// points on a line).
pub(crate) fn curvatures(p: &Prepared) -> Result<[f32; 2], DescriptorError> {
    let mut inner = p.obj.clone();
    crate::prep::erode(&mut inner, p.w, p.h, CURVATURE_RINGS, CURVATURE_MIN_PIXELS);
    let pts: Vec<[f64; 3]> = p
        .valid
        .iter()
        .filter(|&&i| inner[i as usize])
        .map(|&i| p.pts[i as usize].map(f64::from))
        .collect();
    let n = pts.len();
    if n < 6 {
        return Ok([0.0; 2]);
    }
    let mut m = [0f64; 3];
    for q in &pts {
        (0..3).for_each(|k| m[k] += q[k] / n as f64);
    }
    use crate::basis::dot;
    let norm = |v: [f64; 3]| dot(&v, &v).sqrt();
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let rn = norm(m);
    if rn <= 0.0 {
        return Ok([0.0; 2]);
    }
    let ray = m.map(|v| v / rn);
    // Lateral axes: image right and down as seen along the ray (a camera's rays never run
    // along its y axis, and the x axis is the fallback for rays near it).
    let mut u = cross(ray, [0.0, 1.0, 0.0]);
    if norm(u) < 1e-6 {
        u = cross(ray, [1.0, 0.0, 0.0]);
    }
    let un = norm(u);
    let u = u.map(|v| v / un);
    let v = cross(ray, u);
    let local: Vec<[f64; 3]> = pts
        .iter()
        .map(|q| {
            let d = [q[0] - m[0], q[1] - m[1], q[2] - m[2]];
            [dot(&d, &u), dot(&d, &v), dot(&d, &ray)]
        })
        .collect();
    let s = (local.iter().map(|l| l[0] * l[0] + l[1] * l[1]).sum::<f64>() / n as f64).sqrt();
    if s.is_nan() || s <= 1e-9 {
        return Ok([0.0; 2]);
    }
    // Normal equations of the six-term fit, solved through their eigendecomposition so a
    // rank-deficient set (a one-pixel-wide strip) gives the least-norm solution.
    let mut ata = [[0f64; 6]; 6];
    let mut atd = [0f64; 6];
    for l in &local {
        let (a, b) = (l[0] / s, l[1] / s);
        let row = [a * a, b * b, a * b, a, b, 1.0];
        for i in 0..6 {
            atd[i] += row[i] * l[2];
            for j in 0..6 {
                ata[i][j] += row[i] * row[j];
            }
        }
    }
    let e = crate::basis::sym_eig(6, |i, j| ata[i][j])?;
    let top = e.vals.first().copied().unwrap_or(0.0);
    let mut c = [0f64; 6];
    for (val, vec) in e.vals.iter().zip(&e.vecs) {
        if *val > top * 1e-10 && *val > 0.0 {
            let w = vec.iter().zip(&atd).map(|(x, y)| x * y).sum::<f64>() / val;
            for (ci, x) in c.iter_mut().zip(vec) {
                *ci += w * x;
            }
        }
    }
    // Eigenvalues of [[c0, c2/2], [c2/2, c1]].
    let (mean, diff) = ((c[0] + c[1]) / 2.0, (c[0] - c[1]) / 2.0);
    let r = (diff * diff + c[2] * c[2] / 4.0).sqrt();
    let out = [(mean + r) / s, (mean - r) / s].map(|k| (k / (1.0 + k.abs())) as f32);
    if out.iter().all(|k| k.is_finite()) {
        Ok(out)
    } else {
        Err(DescriptorError::Numeric("non-finite curvature".into()))
    }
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
        let (ilo, ihi) = ((n - 1) * 5 / 100, (n - 1) * 95 / 100);
        let lo = *proj.select_nth_unstable_by(ilo, f64::total_cmp).1;
        let hi = *proj.select_nth_unstable_by(ihi, f64::total_cmp).1;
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
///
/// In f32, like the descriptor it goes into: against f64 the leading 25 eigenvalues of a
/// 120-point kernel matrix differ by at most a few 1e-6 relative (`tests::kpca_spectrum_matches_f64`),
/// and the eigendecomposition takes a quarter less time.
#[inline(always)]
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
    let pick: Vec<[f32; 3]> = (0..n).map(|j| sample[j * n0 / n]).collect();
    let g = (1.0 / (2.0 * sigma * sigma)) as f32;
    // Column-major (the matrix is symmetric); rows of exponentials vectorise.
    let mut data = vec![0f32; n * n];
    for (col, pj) in data.chunks_exact_mut(n).zip(&pick) {
        for (v, pi) in col.iter_mut().zip(&pick) {
            let d2 = (pi[0] - pj[0]).powi(2) + (pi[1] - pj[1]).powi(2) + (pi[2] - pj[2]).powi(2);
            *v = depthflow_runtime::fastmath::exp_neg(-g * d2);
        }
    }
    let m = faer::MatRef::from_column_major_slice(&data, n, n);
    // Sequential, as the reduce stage's decompositions: the segments are already described
    // in parallel, and faer's default (its global thread pool) would make the result depend
    // on the thread count. Same values on desk_1's 49 frames.
    let par = faer::Par::Seq;
    let mut vals = faer::diag::Diag::<f32>::zeros(n);
    let mut mem =
        faer::dyn_stack::MemBuffer::new(faer::linalg::evd::self_adjoint_evd_scratch::<f32>(
            n,
            faer::linalg::evd::ComputeEigenvectors::No,
            par,
            Default::default(),
        ));
    faer::linalg::evd::self_adjoint_evd(
        m,
        vals.as_mut(),
        None,
        par,
        faer::dyn_stack::MemStack::new(&mut mem),
        Default::default(),
    )
    .map_err(|e| DescriptorError::Numeric(format!("kernel PCA: {e:?}")))?;
    let mut out: Vec<f32> = vals
        .column_vector()
        .iter()
        .rev()
        .take(count)
        .map(|v| v.max(0.0) / n as f32)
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
            &k.grad_rows,
            &k.grad_cols,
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
            &k.lbp_rows,
            &k.lbp_cols,
            LBP_CONTRAST,
        );
    }
    let sample = sample_points(p, cfg.max_size_points);
    if cfg.families.shape || cfg.families.size {
        let (shape, size) = shape_and_size(p, k, cfg, &sample);
        if cfg.families.shape {
            out.shape = shape;
            out.compactness = compactness(p);
            if cfg.curvature {
                out.curvatures = curvatures(p)?;
            }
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
