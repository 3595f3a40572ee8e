//! Step 4: object candidates into components, by a scanline flood fill with a
//! depth-continuity test; the helpers are shared with the other flood fills (3b, 4c).

use super::records::Acc;
use super::{CANDIDATE, Rays};
use crate::simd::kernel;

kernel! {
    /// Step 4: the 4-connected components of the candidates, joined where depth is
    /// continuous ([`fill_runs`]), numbered from 1 in `comp` in scan order, with their
    /// accumulators (index `id - 1`; heights above each plane of `pf`). `comp` must be all
    /// 0; `field`: depths and continuity tolerances per pixel.
    pub(super) fn components(
        labels: &[u16],
        comp: &mut [u32],
        stack: &mut Vec<[u32; 2]>,
        field: (&[f32], &[f32]),
        pf: &[[f32; 4]],
        rays: &Rays<'_>,
    ) -> Vec<Acc> => components_body;
}

/// The body of [`components`], compiled into both of its copies.
#[inline(always)]
fn components_body(
    labels: &[u16],
    comp: &mut [u32],
    stack: &mut Vec<[u32; 2]>,
    field: (&[f32], &[f32]),
    pf: &[[f32; 4]],
    rays: &Rays<'_>,
) -> Vec<Acc> {
    let (zbuf, tol) = field;
    let (ax, ay) = (rays.ax, rays.ay);
    let (w, h, np) = (ax.len(), ay.len(), pf.len());
    let mut objs: Vec<Acc> = Vec::new();
    // Runs `[v, l, r]` of the component being filled.
    let mut runs: Vec<[u32; 3]> = Vec::new();
    let mut from = 0;
    while let Some(seed) = next_seed(labels, comp, from, |l| l == CANDIDATE) {
        from = seed + 1;
        let id = objs.len() as u32 + 1;
        // The fill only records its runs; they are summed here, in the fill's order. Work
        // in the callback ran in a function of its own, outside the kernel's AVX2 copy.
        runs.clear();
        fill_runs(
            pixel_at(seed, w),
            (w, h),
            id,
            comp,
            stack,
            &Field {
                labels,
                want: CANDIDATE,
                z: zbuf,
                tol,
            },
            |v, (l, r)| runs.push([v as u32, l as u32, r as u32]),
        );
        let mut acc = Acc::new(np);
        for &[v, l, r] in &runs {
            let (v, l, r) = (v as usize, l as usize, r as usize);
            let zrow = &zbuf[v * w..(v + 1) * w];
            acc.add_run::<false>(v, (l, r), zrow, ax, ay[v]);
            for ((lo, hi), c) in acc.min_h.iter_mut().zip(acc.max_h.iter_mut()).zip(pf) {
                (*lo, *hi) = run_height_range(c, &zrow[l..=r], &ax[l..=r], ay[v], (*lo, *hi));
            }
        }
        objs.push(acc);
    }
    objs
}

kernel! {
    /// Per pixel of `zbuf`, the depth-continuity tolerance of a step from it
    /// ([`continuity_tol`]), into `tol` (cleared first).
    pub(super) fn continuity_tols(
        zbuf: &[f32],
        continuity_m: f64,
        tol: &mut Vec<f32>,
    ) => continuity_tols_body;
}

/// The body of [`continuity_tols`], compiled into both of its copies.
#[inline(always)]
fn continuity_tols_body(zbuf: &[f32], continuity_m: f64, tol: &mut Vec<f32>) {
    tol.clear();
    tol.extend(zbuf.iter().map(|&z| continuity_tol(z, continuity_m)));
}

/// 4-neighbours of pixel `(u, v)` in a `w x h` image, left, right, up, down, as `[u, v]`;
/// `None` where the image ends. The flood fills carry coordinates: recovering them from a
/// pixel index costs a division per pixel, which dominated their time.
#[inline(always)]
pub(super) fn neighbours4(u: usize, v: usize, w: usize, h: usize) -> [Option<[u32; 2]>; 4] {
    let (uu, vv) = (u as u32, v as u32);
    [
        (u > 0).then(|| [uu - 1, vv]),
        (u + 1 < w).then(|| [uu + 1, vv]),
        (v > 0).then(|| [uu, vv - 1]),
        (v + 1 < h).then(|| [uu, vv + 1]),
    ]
}

/// Coordinates `[u, v]` of pixel index `i` (once per flood fill, at its seed).
#[inline(always)]
pub(super) fn pixel_at(i: usize, w: usize) -> [u32; 2] {
    [(i % w) as u32, (i / w) as u32]
}

/// Depth-continuity tolerance of a step from a pixel at depth `z` (m) to a neighbour:
/// `continuity_m max(z, 0.5)^2` (a Kinect's depth quantisation grows with `z^2`).
#[inline(always)]
pub(super) fn continuity_tol(z: f32, continuity_m: f64) -> f32 {
    let zz = (z as f64).max(0.5);
    (continuity_m * zz * zz) as f32
}

/// What [`fill_runs`] floods: the pixels labelled `want`, stepping from a filled pixel `i`
/// to a 4-neighbour `j` when `|z[j] - z[i]| <= tol[i]` (the depth-continuity test).
pub(super) struct Field<'a> {
    pub(super) labels: &'a [u16],
    pub(super) want: u16,
    pub(super) z: &'a [f32],
    pub(super) tol: &'a [f32],
}

/// The first pixel from `from` on whose label `seed` accepts and that no component has
/// taken yet (`comp == 0`), in index order. Sixteen pixels at a time without a branch: a
/// scan with a branch per pixel kept its counter on the stack and took 0.6 ms of a desk_1
/// frame.
#[inline(always)]
pub(super) fn next_seed(
    labels: &[u16],
    comp: &[u32],
    from: usize,
    seed: impl Fn(u16) -> bool,
) -> Option<usize> {
    let n = labels.len().min(comp.len());
    let mut i = from;
    while i + 16 <= n {
        let (l, c) = (&labels[i..i + 16], &comp[i..i + 16]);
        let mut any = false;
        for k in 0..16 {
            any |= seed(l[k]) & (c[k] == 0);
        }
        if any {
            break;
        }
        i += 16;
    }
    (i..n).find(|&j| seed(labels[j]) && comp[j] == 0)
}

/// Pixels per block of [`fill_runs`]'s neighbour-row tests.
const FILL_BLOCK: usize = 64;

/// Scanline flood fill: gives `id` (in `comp`) to every pixel with `comp == 0` that the
/// field accepts and that is 4-connected to `seed` (`[u, v]`, a member) by its steps, and
/// calls `visit(v, (l, r))` once for each run `l..=r` of them it fills in row `v`. It extends
/// horizontal runs in a tight loop and seeds the rows above and below once per run of
/// reachable pixels: a pixel-by-pixel fill mispredicts a branch or two per pixel on which
/// neighbours are still free, which cost twice the time. The neighbour rows are tested a
/// block at a time in vector lanes (a test per pixel with a branch each was most of the
/// fill's time); the seeds and their order are those of the pixel-by-pixel scan.
#[inline(always)]
pub(super) fn fill_runs(
    seed: [u32; 2],
    (w, h): (usize, usize),
    id: u32,
    comp: &mut [u32],
    stack: &mut Vec<[u32; 2]>,
    f: &Field<'_>,
    mut visit: impl FnMut(usize, (usize, usize)),
) {
    let n = w * h;
    // Exactly the image: the row loops below then carry no bounds checks.
    let (labels, z, tol, comp) = (&f.labels[..n], &f.z[..n], &f.tol[..n], &mut comp[..n]);
    let want = f.want;
    let member = |j: usize| labels[j] == want;
    let joined = |i: usize, j: usize| (z[j] - z[i]).abs() <= tol[i];
    let mut ok = [0u8; FILL_BLOCK];
    let mut start = [0u8; FILL_BLOCK];
    stack.clear();
    stack.push(seed);
    while let Some([su, sv]) = stack.pop() {
        let (su, v) = (su as usize, sv as usize);
        let row = v * w;
        if comp[row + su] != 0 {
            continue;
        }
        comp[row + su] = id;
        let (mut l, mut r) = (su, su);
        // Sixteen pixels at a time while a whole block joins (most of a large surface's
        // row), then pixel by pixel.
        const B: usize = 16;
        while l >= B {
            let j0 = row + l - B;
            let (c, lb) = (&comp[j0..j0 + B], &labels[j0..j0 + B]);
            let (zb, tb) = (&z[j0..j0 + B + 1], &tol[j0 + 1..j0 + B + 1]);
            let mut all = true;
            for k in 0..B {
                all &= (c[k] == 0) & (lb[k] == want) & ((zb[k] - zb[k + 1]).abs() <= tb[k]);
            }
            if !all {
                break;
            }
            comp[j0..j0 + B].fill(id);
            l -= B;
        }
        while r + B < w {
            let j0 = row + r + 1;
            let (c, lb) = (&comp[j0..j0 + B], &labels[j0..j0 + B]);
            let (zb, tb) = (&z[j0 - 1..j0 + B], &tol[j0 - 1..j0 + B - 1]);
            let mut all = true;
            for k in 0..B {
                all &= (c[k] == 0) & (lb[k] == want) & ((zb[k + 1] - zb[k]).abs() <= tb[k]);
            }
            if !all {
                break;
            }
            comp[j0..j0 + B].fill(id);
            r += B;
        }
        while l > 0 {
            let j = row + l - 1;
            if comp[j] != 0 || !member(j) || !joined(j + 1, j) {
                break;
            }
            comp[j] = id;
            l -= 1;
        }
        while r + 1 < w {
            let j = row + r + 1;
            if comp[j] != 0 || !member(j) || !joined(j - 1, j) {
                break;
            }
            comp[j] = id;
            r += 1;
        }
        visit(v, (l, r));
        for nv in [v.wrapping_sub(1), v + 1] {
            if nv >= h {
                continue;
            }
            let nrow = nv * w;
            // A reachable pixel starts a seed unless its left neighbour is reachable and
            // joined to it (it is then filled from there).
            let mut prev = false;
            let mut u0 = l;
            while u0 <= r {
                let len = (r + 1 - u0).min(FILL_BLOCK);
                let (c, lb) = (&comp[nrow + u0..][..len], &labels[nrow + u0..][..len]);
                let (zn, zc, tc) = (
                    &z[nrow + u0..][..len],
                    &z[row + u0..][..len],
                    &tol[row + u0..][..len],
                );
                let mut any = 0u8;
                for k in 0..len {
                    let reach = (zn[k] - zc[k]).abs() <= tc[k];
                    ok[k] = u8::from(c[k] == 0) & u8::from(lb[k] == want) & u8::from(reach);
                    any |= ok[k];
                }
                // Nothing reachable (often the row the fill came from, already filled).
                if any == 0 {
                    prev = false;
                    u0 += len;
                    continue;
                }
                start[0] = u8::from(ok[0] != 0 && !(prev && joined(nrow + u0 - 1, nrow + u0)));
                if len > 1 {
                    // `zl`, `tl`: the left neighbours of `zn[1..]`.
                    let (zl, tl) = (&z[nrow + u0..][..len - 1], &tol[nrow + u0..][..len - 1]);
                    let (zr, okl) = (&zn[1..], &ok[..len - 1]);
                    for k in 0..len - 1 {
                        let hj = u8::from((zr[k] - zl[k]).abs() <= tl[k]);
                        start[k + 1] = ok[k + 1] & !(okl[k] & hj);
                    }
                }
                for (k, &st) in start[..len].iter().enumerate() {
                    if st != 0 {
                        stack.push([(u0 + k) as u32, nv as u32]);
                    }
                }
                prev = ok[len - 1] != 0;
                u0 += len;
            }
        }
    }
}

/// The lowest and highest of `m` and the heights above plane `c` of the pixels of one run
/// (depths `z`, `ax` of their columns, the row's `ay`), computed as `c . p + c[3]` with
/// `p = (a z, ay z, z)`. In eight lanes: the heights have no NaN and no -0 (`z > 0`, and
/// `c[3] > 0` for an oriented plane), so a compare-and-select in any order is the
/// `f32::min`/`max` fold's result.
#[inline(always)]
fn run_height_range(
    c: &[f32; 4],
    z: &[f32],
    ax: &[f32],
    ay: f32,
    (lo, hi): (f32, f32),
) -> (f32, f32) {
    let n = z.len().min(ax.len());
    let (zc, zt) = z[..n].as_chunks::<8>();
    let (ac, at) = ax[..n].as_chunks::<8>();
    let height = |a: f32, z: f32| {
        let p = [a * z, ay * z, z];
        c[0] * p[0] + c[1] * p[1] + c[2] * p[2] + c[3]
    };
    let (mut los, mut his) = ([lo; 8], [hi; 8]);
    for (zb, ab) in zc.iter().zip(ac) {
        for l in 0..8 {
            let hg = height(ab[l], zb[l]);
            los[l] = if hg < los[l] { hg } else { los[l] };
            his[l] = if hg > his[l] { hg } else { his[l] };
        }
    }
    let mut lo = los.iter().fold(lo, |a, &b| if b < a { b } else { a });
    let mut hi = his.iter().fold(hi, |a, &b| if b > a { b } else { a });
    for (&zv, &a) in zt.iter().zip(at) {
        let hg = height(a, zv);
        lo = if hg < lo { hg } else { lo };
        hi = if hg > hi { hg } else { hi };
    }
    (lo, hi)
}
