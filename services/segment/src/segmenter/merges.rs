//! Steps 4b-4c: components that are one object are joined (near in 3-D across a dropout;
//! parts of one object cut apart by self-occlusion), and sizeable objects optionally take
//! back the plane-band pixels of their bottom rim.

use super::components::{neighbours4, pixel_at};
use super::records::{Acc, support_of};
use super::{CANDIDATE, Segmenter, find, in_plane_axes, row_runs};
use crate::simd::kernel;
use crate::{SegmentConfig, kinect_sigma};
use depthflow_contract::FrameHeader;

/// Pixel radius of the 3-D proximity test between components ([`merge_near`]).
const MERGE_RADIUS: isize = 3;

/// Half baseline (pixels) of the local surface normal [`Segmenter::reclaim`] tests.
const NORMAL_STEP: usize = 2;

/// [`Segmenter::reclaim`] takes a pixel only where the surface is steeper than 30 degrees to
/// the plane (`|cos| < cos 30`): table next to an object is parallel to it, an object's
/// bottom rim is not.
const RECLAIM_MAX_COS: f32 = 0.866;

/// Unites components whose pixels, within [`MERGE_RADIUS`] pixels of each other, are closer
/// in 3-D than the depth-continuity tolerance, and folds their accumulators into the lowest
/// id (so the result does not depend on scan order). Merged-away components keep count 0.
/// Returns, per component id (0: none), the id it was folded into (its own if none); `comp`
/// is not relabelled.
///
/// Not a kernel (`crate::simd`): compiled for AVX2 it ran an eighth more instructions
/// (callgrind, desk_1 frame 11); it stays on the baseline build, as before the split.
pub(super) fn merge_near(
    objs: &mut [Acc],
    comp: &[u32],
    zbuf: &[f32],
    ax: &[f32],
    frame: &FrameHeader,
    continuity_m: f64,
) -> Vec<u32> {
    let n = objs.len();
    let mut parent: Vec<u32> = (0..=n as u32).collect();
    if n < 2 {
        return parent;
    }
    let (w, h) = (frame.width as usize, frame.height as usize);
    let ay: Vec<f32> = (0..h)
        .map(|v| ((v as f64 - frame.cy) / frame.fy) as f32)
        .collect();
    let mut any = false;
    let comp = &comp[..w * h];
    // Per pixel of a row: whether it is a component's boundary pixel (only those can be near
    // another component), found for the whole row in vector lanes first; a test per pixel
    // with a branch each was a third of this function's time.
    let mut edge = vec![0u8; w];
    // The pair of components last found near each other: once joined they stay joined,
    // so their further pixel pairs (along the rest of their common boundary) are skipped.
    let mut joined = (0u32, 0u32);
    for v in 0..h {
        let row = &comp[v * w..(v + 1) * w];
        if v == 0 || v + 1 == h || w < 3 {
            for (e, &a) in edge.iter_mut().zip(row) {
                *e = u8::from(a != 0);
            }
        } else {
            let (up, dn) = (&comp[(v - 1) * w..v * w], &comp[(v + 1) * w..(v + 2) * w]);
            edge[0] = u8::from(row[0] != 0);
            edge[w - 1] = u8::from(row[w - 1] != 0);
            for (k, e) in edge[1..w - 1].iter_mut().enumerate() {
                let a = row[k + 1];
                let inner = (row[k] == a) & (row[k + 2] == a) & (up[k + 1] == a) & (dn[k + 1] == a);
                *e = u8::from(a != 0) & u8::from(!inner);
            }
        }
        for (u, &e) in edge.iter().enumerate() {
            if e == 0 {
                continue;
            }
            let i = v * w + u;
            let a = comp[i];
            // Most boundary pixels have no other component in their window: one
            // branch-free test per window row (8 columns and `MERGE_RADIUS` rows, a
            // superset) rules that out before the radius is worked out.
            let last = (v + MERGE_RADIUS as usize).min(h - 1);
            if u >= 3 && u + 5 <= w && MERGE_RADIUS <= 3 {
                let other = (v..=last).any(|vv| {
                    let s = vv * w + u - 3;
                    comp[s..s + 8]
                        .iter()
                        .fold(false, |o, &b| o | ((b != 0) & (b != a)))
                });
                if !other {
                    continue;
                }
            }
            let z = zbuf[i];
            let p = [ax[u] * z, ay[v] * z, z];
            let zz = (z as f64).max(0.5);
            let tol = (continuity_m * zz * zz) as f32;
            let tol2 = tol * tol;
            // Pixels closer than `tol` in 3-D are at most `tol f / z` pixels apart.
            // `ceil(x)` clamped to `1..=MERGE_RADIUS` by comparisons (`ceil` is a libm call
            // on baseline x86-64).
            let x = tol as f64 * frame.fx.max(frame.fy) / z as f64;
            let r = if x > 1.0 {
                (2..MERGE_RADIUS)
                    .find(|&k| x <= k as f64)
                    .unwrap_or(MERGE_RADIUS)
            } else {
                1
            };
            // The window rows in vector lanes where all eight columns `u-3..u+5` exist (the
            // pairs' order does not matter: the roots are the lowest ids either way).
            if u >= 3 && u + 5 <= w && MERGE_RADIUS <= 3 {
                for dv in 0..=r as usize {
                    let vv = v + dv;
                    if vv >= h {
                        break;
                    }
                    let s = vv * w + u - 3;
                    let (cb, zb, ab) = (&comp[s..s + 8], &zbuf[s..s + 8], &ax[u - 3..u + 5]);
                    let ayv = ay[vv];
                    let mut hit = [false; 8];
                    let mut any_hit = false;
                    for l in 0..8 {
                        let du = l as isize - 3;
                        let inside = (-r..=r).contains(&du) & ((dv > 0) | (du > 0));
                        let (b, zj) = (cb[l], zb[l]);
                        let d = [ab[l] * zj - p[0], ayv * zj - p[1], zj - p[2]];
                        let near = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < tol2;
                        hit[l] = inside & (b != 0) & (b != a) & near;
                        any_hit |= hit[l];
                    }
                    if !any_hit {
                        continue;
                    }
                    for l in 0..8 {
                        let b = cb[l];
                        if !hit[l] || joined == (a, b) {
                            continue;
                        }
                        joined = (a, b);
                        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                        if ra != rb {
                            parent[ra.max(rb) as usize] = ra.min(rb);
                            any = true;
                        }
                    }
                }
                continue;
            }
            for dv in 0..=r {
                let vv = v as isize + dv;
                if vv >= h as isize {
                    break;
                }
                let vv = vv as usize;
                for du in -r..=r {
                    if dv == 0 && du <= 0 {
                        continue;
                    }
                    let uu = u as isize + du;
                    if uu < 0 || uu >= w as isize {
                        continue;
                    }
                    let uu = uu as usize;
                    let j = vv * w + uu;
                    let b = comp[j];
                    if b == 0 || b == a || joined == (a, b) {
                        continue;
                    }
                    let zj = zbuf[j];
                    let d = [ax[uu] * zj - p[0], ay[vv] * zj - p[1], zj - p[2]];
                    if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < tol2 {
                        joined = (a, b);
                        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                        if ra != rb {
                            parent[ra.max(rb) as usize] = ra.min(rb);
                            any = true;
                        }
                    }
                }
            }
        }
    }
    if !any {
        return parent;
    }
    let root: Vec<u32> = (0..=n as u32).map(|c| find(&mut parent, c)).collect();
    for c in 1..=n {
        let r = root[c] as usize;
        if r != c {
            let o = objs[c - 1].clone();
            objs[r - 1].merge(&o);
            objs[c - 1].count = 0;
            objs[c - 1].holes = 0;
        }
    }
    root
}

impl Segmenter {
    /// Grows sizeable object components into adjacent plane-band pixels that are depth
    /// continuous with them and more than one noise sigma ([`kinect_sigma`]) above their
    /// plane, at most [`SegmentConfig::reclaim_steps`] pixels deep. The plane's band is
    /// symmetric, but next to an object a pixel above the plane is far more likely the
    /// object's bottom rim (or a thin object such as a phone) than table noise.
    pub(super) fn reclaim(
        &mut self,
        objs: &mut [Acc],
        labels: &mut [u16],
        pf: &[[f32; 4]],
        ax: &[f32],
        frame: &FrameHeader,
        cfg: &SegmentConfig,
    ) {
        let np = pf.len();
        if np == 0 || cfg.reclaim_steps == 0 {
            return;
        }
        let (w, h) = (frame.width as usize, frame.height as usize);
        let is_plane = |l: u16| l >= 1 && (l as usize) <= np;
        let mut queue: Vec<([u32; 2], u16)> = Vec::new();
        for i in 0..w * h {
            let c = self.comp[i] as usize;
            if c == 0 || (objs[c - 1].count as usize) < cfg.min_cluster_pixels {
                continue;
            }
            let (u, v) = (i % w, i / w);
            if (u > 0 && is_plane(labels[i - 1]))
                || (u + 1 < w && is_plane(labels[i + 1]))
                || (v > 0 && is_plane(labels[i - w]))
                || (v + 1 < h && is_plane(labels[i + w]))
            {
                queue.push((pixel_at(i, w), 0));
            }
        }
        let mut head = 0;
        while head < queue.len() {
            let ([u, v], lvl) = queue[head];
            head += 1;
            if lvl as usize >= cfg.reclaim_steps {
                continue;
            }
            let (u, v) = (u as usize, v as usize);
            let i = v * w + u;
            let c = self.comp[i];
            let z = self.zbuf[i];
            let zz = (z as f64).max(0.5);
            let tol = (cfg.depth_continuity_m * zz * zz) as f32;
            for [uj, vj] in neighbours4(u, v, w, h).into_iter().flatten() {
                let (uj, vj) = (uj as usize, vj as usize);
                let j = vj * w + uj;
                if !is_plane(labels[j]) {
                    continue;
                }
                let zj = self.zbuf[j];
                if zj <= 0.0 || (zj - z).abs() > tol {
                    continue;
                }
                let p = [
                    ax[uj] * zj,
                    ((vj as f64 - frame.cy) / frame.fy) as f32 * zj,
                    zj,
                ];
                let k = labels[j] as usize - 1;
                let c4 = pf[k];
                let hgt = c4[0] * p[0] + c4[1] * p[1] + c4[2] * p[2] + c4[3];
                if hgt <= kinect_sigma(zj as f64) as f32 {
                    continue;
                }
                // Table next to an object is parallel to the plane; the object's rim is not.
                let kk = NORMAL_STEP;
                if uj < kk || uj + kk >= w || vj < kk || vj + kk >= h {
                    continue;
                }
                let pt = |uu: usize, vv: usize| {
                    let zq = self.zbuf[vv * w + uu];
                    [
                        ax[uu] * zq,
                        ((vv as f64 - frame.cy) / frame.fy) as f32 * zq,
                        zq,
                    ]
                };
                let (pl, pr, pu, pd) = (
                    pt(uj - kk, vj),
                    pt(uj + kk, vj),
                    pt(uj, vj - kk),
                    pt(uj, vj + kk),
                );
                if pl[2] <= 0.0 || pr[2] <= 0.0 || pu[2] <= 0.0 || pd[2] <= 0.0 {
                    continue;
                }
                let a = [pr[0] - pl[0], pr[1] - pl[1], pr[2] - pl[2]];
                let b = [pd[0] - pu[0], pd[1] - pu[1], pd[2] - pu[2]];
                let nn = [
                    a[1] * b[2] - a[2] * b[1],
                    a[2] * b[0] - a[0] * b[2],
                    a[0] * b[1] - a[1] * b[0],
                ];
                let ln = (nn[0] * nn[0] + nn[1] * nn[1] + nn[2] * nn[2]).sqrt();
                let cosang = (nn[0] * c4[0] + nn[1] * c4[1] + nn[2] * c4[2]).abs() / ln.max(1e-12);
                if cosang > RECLAIM_MAX_COS {
                    continue;
                }
                labels[j] = CANDIDATE;
                self.comp[j] = c;
                let acc = &mut objs[c as usize - 1];
                acc.add(uj as u32, vj as u32, p);
                for (m, q) in pf.iter().enumerate() {
                    let hq = q[0] * p[0] + q[1] * p[1] + q[2] * p[2] + q[3];
                    acc.min_h[m] = acc.min_h[m].min(hq);
                    acc.max_h[m] = acc.max_h[m].max(hq);
                }
                queue.push(([uj as u32, vj as u32], lvl + 1));
            }
        }
    }
}

/// Smallest component [`merge_overlapping`] considers (pixels).
const OVERLAP_MIN_PIXELS: u32 = 20;

/// Largest object [`merge_overlapping`] builds: footprint diagonal (m).
pub(super) const MAX_OBJECT_M: f32 = 0.6;

kernel! {
    /// Unites the parts of one object that self-occlusion cut apart (a bowl's front rim hides
    /// part of its inside, the two come out as separate components). In the frame of the first
    /// (dominant) plane, or of the plane most object pixels stand on if nothing stands on the
    /// first (a wall) — two in-plane axes and the height above it — two components merge
    /// when their height ranges overlap by half the lower one (1 cm at least), the union stays
    /// object-sized ([`MAX_OBJECT_M`], [`MIXED_MAX_M`] if only one of them stands on a plane),
    /// and their footprints are close: if at least one rests on no plane ([`support_of`]),
    /// footprint boxes within the continuity tolerance of each other; if both stand on a
    /// plane, at least half of the smaller footprint next to or under the larger
    /// ([`nested_footprints`]), or the smaller a fragment of the larger (under half its pixels,
    /// its lowest point [`FRAGMENT_LIFT_M`] above the larger's, its top not above it, touching
    /// it in the image; union within [`MIXED_MAX_M`]), or the two are a bowl's inside and near
    /// wall, tops level, touching in the image ([`rim_split`]; union within [`MIXED_MAX_M`]).
    /// Greedy to a fixed point, lower ids absorbing higher ones (deterministic).
    ///
    /// Why the stricter test when both are supported: two objects side by side on one table
    /// overlap in height and have touching boxes, so the box test would join them, but their
    /// footprints only meet along one edge. A part resting on nothing hangs in the air, so it
    /// belongs to a neighbour: a bowl's rim cut off by self-occlusion, whose inside stands on a
    /// turntable top found as a plane. Stacked parts (a bowl on the turntable) touch but do not
    /// overlap in height.
    // Its AVX2 copy runs the run loops in AVX2 lanes.
    pub(super) fn merge_overlapping(
        objs: &mut [Acc],
        parts: (&[u32], &mut [u32]),
        zbuf: &[f32],
        ax: &[f32],
        frame: &FrameHeader,
        planes: &[[f32; 4]],
        cfg: &SegmentConfig,
    ) => merge_overlapping_body;
}

/// The body of [`merge_overlapping`], compiled into both of its copies.
#[inline(always)]
fn merge_overlapping_body(
    objs: &mut [Acc],
    parts: (&[u32], &mut [u32]),
    zbuf: &[f32],
    ax: &[f32],
    frame: &FrameHeader,
    planes: &[[f32; 4]],
    cfg: &SegmentConfig,
) {
    let (comp, root) = parts;
    let n = objs.len();
    if n < 2 || planes.is_empty() {
        return;
    }
    let every = vec![true; planes.len()];
    let support: Vec<u32> = objs
        .iter()
        .map(|o| support_of(o, planes, &every, cfg.support_gap_m, cfg))
        .collect();
    let supported: Vec<bool> = support.iter().map(|&s| s != 0).collect();
    // Heights and footprints are taken in the frame of the largest plane, unless nothing
    // stands on it: seen from low, the largest is the wall behind the table, and heights
    // above a wall join nothing that belongs together. Then the plane most object pixels
    // stand on.
    let mut on = vec![0u64; planes.len()];
    for (o, &s) in objs.iter().zip(&support) {
        if let Some(c) = (s as usize).checked_sub(1).and_then(|k| on.get_mut(k))
            && o.count >= OVERLAP_MIN_PIXELS
        {
            *c += u64::from(o.count);
        }
    }
    let k = if on[0] > 0 {
        0
    } else {
        on.iter()
            .enumerate()
            .fold(0, |best, (k, &c)| if c > on[best] { k } else { best })
    };
    let plane = planes[k];
    let (w, h) = (frame.width as usize, frame.height as usize);
    let nrm = [plane[0], plane[1], plane[2]];
    let axes = in_plane_axes(nrm.map(f64::from)).map(|e| e.map(|v| v as f32));
    let [e1, e2] = axes;
    let mut lo = vec![[f32::MAX; 3]; n];
    let mut hi = vec![[f32::MIN; 3]; n];
    // Footprint of the supported parts: occupied cells of the plane's in-plane grid
    // (sorted, distinct). Only pairs of supported parts compare footprints, but a part
    // resting on nothing that joins a supported one (a bowl's cut-off front rim) brings its
    // cells, taken then ([`part_cells`]; such joins are rare): the rest of the bowl's near
    // wall lies next to the rim, not next to the inside (Washington bowl_1_1_1 when the
    // turntable top is found as a plane: the wall stayed apart).
    let mut cells: Vec<Vec<[i32; 2]>> = vec![Vec::new(); n];
    // Per part: 0 too small to take part, 1 taking part, 2 also supported (footprint).
    let role: Vec<u8> = objs
        .iter()
        .zip(&supported)
        .map(|(o, &s)| match (o.count >= OVERLAP_MIN_PIXELS, s) {
            (false, _) => 0,
            (true, false) => 1,
            (true, true) => 2,
        })
        .collect();
    // Per column, the part and cell last seen there: a cell spans several pixels of a row
    // and several rows, and a cell already seen (to the left in the run, or above in the
    // same column, by the same part) is already in the part's list. Only such repeats are
    // skipped, so the sorted, distinct lists are the same.
    let (mut above_c, mut above_u, mut above_v) = (vec![0u32; w], vec![0i32; w], vec![0i32; w]);
    // One row's in-plane coordinates and heights, and one run's cells.
    let mut q = [vec![0f32; w], vec![0f32; w], vec![0f32; w]];
    let (mut cell_u, mut cell_v, mut seen) = (vec![0i32; w], vec![0i32; w], vec![0u8; w]);
    // Run by run of one part: the bounds in registers across the run, eight lanes wide
    // (per pixel, each bound waited on the last pixel's store).
    for v in 0..h {
        let ay = ((v as f64 - frame.cy) / frame.fy) as f32;
        let (crow, zrow) = (&comp[v * w..(v + 1) * w], &zbuf[v * w..(v + 1) * w]);
        for (c, run) in row_runs(crow) {
            let c = root.get(c as usize).copied().unwrap_or(0) as usize;
            let r = c
                .checked_sub(1)
                .and_then(|k| role.get(k))
                .copied()
                .unwrap_or(0);
            if r == 0 {
                continue;
            }
            let [q0, q1, q2] = &mut q;
            let (q0, q1, q2) = (
                &mut q0[run.clone()],
                &mut q1[run.clone()],
                &mut q2[run.clone()],
            );
            for ((((x, y), t), &z), &a) in q0
                .iter_mut()
                .zip(q1.iter_mut())
                .zip(q2.iter_mut())
                .zip(&zrow[run.clone()])
                .zip(&ax[run.clone()])
            {
                let p = [a * z, ay * z, z];
                (*x, *y, *t) = (dot3(e1, p), dot3(e2, p), dot3(nrm, p) + plane[3]);
            }
            let (l, hh) = (&mut lo[c - 1], &mut hi[c - 1]);
            for (k, qk) in [&*q0, &*q1, &*q2].into_iter().enumerate() {
                (l[k], hh[k]) = run_bounds(qk, l[k], hh[k]);
            }
            if r == 2 {
                // In vector lanes: the cells, whether each repeats its left or upper
                // neighbour's; then a push per new cell only.
                let n = run.len();
                let (cu, cv) = (&mut cell_u[..n], &mut cell_v[..n]);
                for (((a, b), &x), &y) in cu.iter_mut().zip(cv.iter_mut()).zip(&*q0).zip(&*q1) {
                    (*a, *b) = (footprint_cell(x), footprint_cell(y));
                }
                let c32 = c as u32;
                let (ac, au, av) = (
                    &mut above_c[run.clone()],
                    &mut above_u[run.clone()],
                    &mut above_v[run.clone()],
                );
                let sn = &mut seen[..n];
                for k in 0..n {
                    let up = (ac[k] == c32) & (au[k] == cu[k]) & (av[k] == cv[k]);
                    let left = k > 0 && (cu[k] == cu[k - 1]) & (cv[k] == cv[k - 1]);
                    sn[k] = u8::from(up | left);
                }
                for k in 0..n {
                    if sn[k] == 0 {
                        cells[c - 1].push([cu[k], cv[k]]);
                    }
                }
                ac.fill(c32);
                au.copy_from_slice(cu);
                av.copy_from_slice(cv);
            }
        }
    }
    for c in cells.iter_mut() {
        c.sort_unstable();
        c.dedup();
    }
    // The original parts each alive part holds (for the adjacency of merged parts).
    let mut members: Vec<Vec<usize>> = (0..n).map(|c| vec![c]).collect();
    let big: Vec<usize> = (0..n)
        .filter(|&c| objs[c].count >= OVERLAP_MIN_PIXELS && lo[c][2] > 0.0)
        .collect();
    let pads: Vec<f32> = objs
        .iter()
        .map(|o| {
            let zz = (o.sum[2] / o.count.max(1) as f64).max(0.5);
            (cfg.depth_continuity_m * zz * zz) as f32
        })
        .collect();
    let mut parent: Vec<u32> = (0..=n as u32).collect();
    let mut any = false;
    // Greedy to a fixed point: a merged box can reach parts its pieces did not.
    let mut alive: Vec<usize> = big;
    loop {
        let mut changed = false;
        let mut x = 0;
        while x < alive.len() {
            let a = alive[x];
            let mut y = x + 1;
            while y < alive.len() {
                let b = alive[y];
                let (pa, pb) = (pads[a], pads[b]);
                // Footprint boxes within the tolerance of each other (most pairs fail here)...
                let boxes_near = (0..2)
                    .all(|k| lo[a][k] - pa <= hi[b][k] + pb && lo[b][k] - pb <= hi[a][k] + pa);
                if !boxes_near {
                    y += 1;
                    continue;
                }
                // ...heights overlapping by half the lower range (1 cm at least)...
                let ov = hi[a][2].min(hi[b][2]) - lo[a][2].max(lo[b][2]);
                let ra = (hi[a][2] - lo[a][2]).max(0.01);
                let rb = (hi[b][2] - lo[b][2]).max(0.01);
                let ext = |k: usize| hi[a][k].max(hi[b][k]) - lo[a][k].min(lo[b][k]);
                // ...and, where both parts stand on a plane, one footprint mostly next to or
                // under the other, or the smaller a fragment of the larger (tested last: they
                // are the costly ones, and need near boxes).
                let mixed = supported[a] != supported[b];
                let diag = ext(0).hypot(ext(1));
                let fragment = || {
                    let (small, large) = if objs[a].count <= objs[b].count {
                        (a, b)
                    } else {
                        (b, a)
                    };
                    diag <= MIXED_MAX_M
                        && 2 * objs[small].count < objs[large].count
                        && lo[small][2] >= lo[large][2] + FRAGMENT_LIFT_M
                        && hi[small][2] <= hi[large][2] + pads[small].max(pads[large])
                        && parts_touch((comp, root), w, h, objs, &members[small], &members[large])
                };
                let rim = || {
                    diag <= MIXED_MAX_M
                        && (hi[a][2] - hi[b][2]).abs() <= RIM_LEVEL_M
                        && rim_split(&objs[a], &cells[a], &objs[b], &cells[b], axes)
                        && parts_touch((comp, root), w, h, objs, &members[a], &members[b])
                };
                let near = ov >= 0.5 * ra.min(rb)
                    && diag <= if mixed { MIXED_MAX_M } else { MAX_OBJECT_M }
                    && (!(supported[a] && supported[b])
                        || nested_footprints(&cells[a], &cells[b])
                        || fragment()
                        || rim());
                if near {
                    // `a < b`: the lower id absorbs the higher.
                    parent[b + 1] = a as u32 + 1;
                    for k in 0..3 {
                        lo[a][k] = lo[a][k].min(lo[b][k]);
                        hi[a][k] = hi[a][k].max(hi[b][k]);
                    }
                    let mb = std::mem::take(&mut members[b]);
                    let cb = std::mem::take(&mut cells[b]);
                    cells[a].extend(cb);
                    if supported[a] {
                        for &m in mb.iter().filter(|&&m| !supported[m]) {
                            let grid = ((comp, &*root), zbuf, ax, frame, axes);
                            part_cells(m, &objs[m], grid, &mut cells[a]);
                        }
                    }
                    members[a].extend(mb);
                    cells[a].sort_unstable();
                    cells[a].dedup();
                    alive.remove(y);
                    any = true;
                    changed = true;
                } else {
                    y += 1;
                }
            }
            x += 1;
        }
        if !changed {
            break;
        }
    }
    if !any {
        return;
    }
    let top: Vec<u32> = (0..=n as u32).map(|c| find(&mut parent, c)).collect();
    for c in 1..=n {
        let r = top[c] as usize;
        if r != c {
            let o = objs[c - 1].clone();
            objs[r - 1].merge(&o);
            objs[c - 1].count = 0;
            objs[c - 1].holes = 0;
        }
    }
    for r in root.iter_mut() {
        *r = top.get(*r as usize).copied().unwrap_or(0);
    }
}

/// The lowest and highest of `lo`, `hi` and the values `q`, compared and selected (in eight
/// lanes for long runs): the values have no NaN, so the results are those of a pass in
/// order (up to the sign of a zero, which only meets comparisons and differences).
#[inline(always)]
fn run_bounds(q: &[f32], lo: f32, hi: f32) -> (f32, f32) {
    let (mut l, mut h) = (lo, hi);
    // Most runs are short: lanes only pay off from a few blocks on.
    if q.len() < 32 {
        for &x in q {
            l = if x < l { x } else { l };
            h = if x > h { x } else { h };
        }
        return (l, h);
    }
    let (chunks, tail) = q.as_chunks::<8>();
    let (mut l8, mut h8) = ([lo; 8], [hi; 8]);
    for b in chunks {
        for k in 0..8 {
            l8[k] = if b[k] < l8[k] { b[k] } else { l8[k] };
            h8[k] = if b[k] > h8[k] { b[k] } else { h8[k] };
        }
    }
    for &x in l8.iter().chain(tail) {
        l = if x < l { x } else { l };
    }
    for &x in h8.iter().chain(tail) {
        h = if x > h { x } else { h };
    }
    (l, h)
}

/// The components (`comp`, per pixel) and the ids they were folded into (`root`).
type Parts<'a> = (&'a [u32], &'a [u32]);

/// Part id (0: none) of pixel `i`.
fn part_at(comp: &[u32], root: &[u32], i: usize) -> usize {
    let c = comp.get(i).copied().unwrap_or(0);
    root.get(c as usize).copied().unwrap_or(0) as usize
}

/// What [`part_cells`] reads: components, depths, ray slopes per column, the frame, and the
/// plane's in-plane axes.
type FootprintGrid<'a> = (
    Parts<'a>,
    &'a [f32],
    &'a [f32],
    &'a FrameHeader,
    [[f32; 3]; 2],
);

/// `a . b` in the order [`merge_overlapping`] and [`part_cells`] both use, so that a part's
/// cells come out the same from either.
#[inline(always)]
fn dot3(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Appends to `out` the footprint cells of part `m` (0-based; its pixels are
/// `comp == m + 1`, within `o`'s box), as [`merge_overlapping`]'s pass over the image takes
/// them (unsorted, with repeats).
fn part_cells(
    m: usize,
    o: &Acc,
    ((comp, root), zbuf, ax, frame, [e1, e2]): FootprintGrid<'_>,
    out: &mut Vec<[i32; 2]>,
) {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let b = o.bbox;
    let (u1, v1) = ((b.x1 as usize).min(w), (b.y1 as usize).min(h));
    for v in (b.y0 as usize)..v1 {
        let ay = ((v as f64 - frame.cy) / frame.fy) as f32;
        for u in (b.x0 as usize)..u1 {
            let i = v * w + u;
            if part_at(comp, root, i) != m + 1 {
                continue;
            }
            let p = [ax[u] * zbuf[i], ay * zbuf[i], zbuf[i]];
            out.push([footprint_cell(dot3(e1, p)), footprint_cell(dot3(e2, p))]);
        }
    }
}

/// Largest object [`merge_overlapping`] builds from a part resting on no plane and one
/// standing on a plane: footprint diagonal (m). A cut-off rim joins its bowl; a strip along
/// a desk's edge does not chain the objects next to it into one.
const MIXED_MAX_M: f32 = 0.35;

/// How far (m) the lowest point of a part must float above the lowest point of a larger
/// neighbour for [`merge_overlapping`] to take it as a fragment of that neighbour, even
/// though both seem to rest on planes: a mug's handle (its foot 2 cm above the table) and
/// the inside of its far wall (seen over the front rim, 7-9 cm up) come out as components
/// of their own, and with several planes in view (a desk has five or six) some plane's
/// extension passes under them within the support gap. An object standing beside another
/// reaches down to the table as its neighbour does. Scenes `desk_1`: such parts split 6 of
/// the 7 misnamed mugs.
const FRAGMENT_LIFT_M: f32 = 0.015;

/// A fragment must also touch its larger neighbour in the image: pixels at most this far
/// apart along a row or column. A small thing lying on the table beyond a cap overlaps the cap's
/// height range and footprint box too, but table lies between them.
const FRAGMENT_GAP_PX: usize = 2;

/// Whether a pixel of one of the parts `xs` (0-based ids) lies within [`FRAGMENT_GAP_PX`]
/// along its row or column of a pixel of one of the parts `ys`. Visits only the boxes of
/// `xs`; called only for the rare pairs that pass every other fragment test.
fn parts_touch(
    (comp, root): Parts<'_>,
    w: usize,
    h: usize,
    objs: &[Acc],
    xs: &[usize],
    ys: &[usize],
) -> bool {
    let is_y = |j: usize| {
        let d = part_at(comp, root, j);
        d != 0 && ys.contains(&(d - 1))
    };
    for &x in xs {
        let b = objs[x].bbox;
        let (u1, v1) = ((b.x1 as usize).min(w), (b.y1 as usize).min(h));
        for v in (b.y0 as usize)..v1 {
            for u in (b.x0 as usize)..u1 {
                let i = v * w + u;
                if part_at(comp, root, i) != x + 1 {
                    continue;
                }
                let hit = (1..=FRAGMENT_GAP_PX).any(|k| {
                    (u + k < w && is_y(i + k))
                        || (u >= k && is_y(i - k))
                        || (v + k < h && is_y(i + k * w))
                        || (v >= k && is_y(i - k * w))
                });
                if hit {
                    return true;
                }
            }
        }
    }
    false
}

/// How much (m) the tops of a bowl's inside and its near outer wall may differ for
/// [`merge_overlapping`] to take them as one rim ([`rim_split`]): a bowl's rim is level.
const RIM_LEVEL_M: f32 = 0.02;

/// Whether two supported parts look like a bowl cut along its near rim: seen from close by
/// and from low, the near outer wall and the inside (seen over that rim) both reach down to
/// the table, and their footprints are the near and the far half of one ring, so neither
/// lies next to the other ([`nested_footprints`] fails: RGB-D Scenes v2 frame 00620, whose
/// bowl came out as two objects). In the plane's grid, along the camera's line of sight
/// (from the camera's foot to the pair's centroid) and across it: the farther part spans
/// across no more than the nearer one (one cell of slack) and at least
/// [`RIM_MIN_WIDTH`] of it, and the pair, front to back, fits in the nearer part's width
/// (a bowl is round). An object behind another, or beside it, fails one of these.
fn rim_split(oa: &Acc, ca: &[[i32; 2]], ob: &Acc, cb: &[[i32; 2]], axes: [[f32; 3]; 2]) -> bool {
    if ca.is_empty() || cb.is_empty() {
        return false;
    }
    let n = f64::from((oa.count + ob.count).max(1));
    let c = [0, 1, 2].map(|k| (oa.sum[k] + ob.sum[k]) / n);
    let [e1, e2] = axes.map(|e| e.map(f64::from));
    let r = [
        e1[0] * c[0] + e1[1] * c[1] + e1[2] * c[2],
        e2[0] * c[0] + e2[1] * c[1] + e2[2] * c[2],
    ];
    let len = r[0].hypot(r[1]);
    if len < 1e-6 {
        return false;
    }
    let r = [r[0] / len, r[1] / len];
    let cell = f64::from(FOOTPRINT_CELL_M);
    // [min, max] along the sight line and across it, and the mean along it, of cell centres.
    let span = |cells: &[[i32; 2]]| {
        let (mut s, mut l, mut mean) = ([f64::MAX, f64::MIN], [f64::MAX, f64::MIN], 0.0);
        for q in cells {
            let p = [
                (f64::from(q[0]) + 0.5) * cell,
                (f64::from(q[1]) + 0.5) * cell,
            ];
            let along = p[0] * r[0] + p[1] * r[1];
            let across = p[1] * r[0] - p[0] * r[1];
            s = [s[0].min(along), s[1].max(along)];
            l = [l[0].min(across), l[1].max(across)];
            mean += along;
        }
        (s, l, mean / cells.len() as f64)
    };
    let (sa, la, ma) = span(ca);
    let (sb, lb, mb) = span(cb);
    let ((_, ln), (_, lf)) = if ma <= mb {
        ((sa, la), (sb, lb))
    } else {
        ((sb, lb), (sa, la))
    };
    let width_n = ln[1] - ln[0] + cell;
    let width_f = lf[1] - lf[0] + cell;
    let depth = sa[1].max(sb[1]) - sa[0].min(sb[0]) + cell;
    lf[0] >= ln[0] - cell
        && lf[1] <= ln[1] + cell
        && width_f >= RIM_MIN_WIDTH * width_n
        && depth <= width_n + cell
}

/// Least width of a bowl's inside across the line of sight, as a fraction of its near outer
/// wall's ([`rim_split`]): the inside spans the rim.
const RIM_MIN_WIDTH: f64 = 0.6;

/// Footprint grid cell of [`merge_overlapping`] (m).
const FOOTPRINT_CELL_M: f32 = 0.02;
/// `1 / FOOTPRINT_CELL_M` in f64 (see [`footprint_cell`]).
const CELL_RECIPROCAL: f64 = 1.0 / FOOTPRINT_CELL_M as f64;

/// Cell index of in-plane coordinate `x` (m): `floor(x / FOOTPRINT_CELL_M)` by truncating
/// a shifted value (`floor` is a libm call on baseline x86-64; |x| < 100 m here). By a
/// product with the f64 reciprocal, not a division (two per footprint pixel were a tenth of
/// [`merge_overlapping`]): the cell's f32 value times that reciprocal is slightly above 1,
/// so an exact multiple of the cell still rounds to its integer, and any other f32 `x` lies
/// farther from a cell boundary than the product's rounding reaches (test
/// `reciprocal_cells_equal_division`, around every boundary within 100 m).
fn footprint_cell(x: f32) -> i32 {
    (x as f64 * CELL_RECIPROCAL + 10_000.0) as i32 - 10_000
}

/// Whether at least half of the smaller footprint's cells touch (8-neighbourhood) or lie
/// in the larger one. A bowl's front rim, cut off its inside by self-occlusion, lies along
/// the inside's footprint; two objects side by side touch along one edge only.
fn nested_footprints(a: &[[i32; 2]], b: &[[i32; 2]]) -> bool {
    let (small, large) = if a.len() <= b.len() { (a, b) } else { (b, a) };
    if small.is_empty() {
        return false;
    }
    let touching = small
        .iter()
        .filter(|c| {
            (-1..=1)
                .any(|dx| (-1..=1).any(|dy| large.binary_search(&[c[0] + dx, c[1] + dy]).is_ok()))
        })
        .count();
    2 * touching >= small.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The division [`footprint_cell`] replaced.
    fn cell_by_division(x: f32) -> i32 {
        (x as f64 / FOOTPRINT_CELL_M as f64 + 10_000.0) as i32 - 10_000
    }

    #[test]
    fn reciprocal_cells_equal_division() {
        let mut checked = 0u32;
        // Every cell boundary within +-100 m and the 16 f32 values around each, where a
        // rounding difference would show; then a spread of ordinary values.
        for k in -5_000i64..=5_000 {
            let x0 = (k as f64 * FOOTPRINT_CELL_M as f64) as f32;
            for d in -8i32..=8 {
                let x = f32::from_bits((x0.to_bits() as i32).wrapping_add(d) as u32);
                if !x.is_finite() || x.abs() >= 100.0 {
                    continue;
                }
                assert_eq!(footprint_cell(x), cell_by_division(x), "x = {x:e}");
                assert_eq!(
                    footprint_cell(x),
                    (x as f64 / FOOTPRINT_CELL_M as f64).floor() as i32
                );
                checked += 1;
            }
        }
        for i in 0..1_000_000u32 {
            let x = -100.0 + 200.0 * (i as f32 / 1_000_000.0);
            assert_eq!(footprint_cell(x), cell_by_division(x), "x = {x:e}");
            checked += 1;
        }
        assert_eq!(footprint_cell(0.0), 0);
        assert_eq!(footprint_cell(-1e-7), -1);
        assert!(checked > 1_100_000);
    }
}
