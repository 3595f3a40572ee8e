//! Step 3: each pixel at full resolution is a plane's (within its band), an object
//! candidate's, or nobody's (no depth); small plane patches that are slices of objects
//! (3b) and the thin objects inside a plane's band (3c) go to the candidates.

use super::components::{Field, fill_runs, next_seed, pixel_at};
use super::merges::MAX_OBJECT_M;
use super::{CANDIDATE, Rays};
use crate::mask::BitMask;
use crate::simd::kernel;
use crate::{SegmentConfig, threshold_at};
use depthflow_contract::FrameHeader;

/// A small plane patch (3b) whose pixels lie, on average, closer to the plane than this
/// fraction of their band's half-width is the plane itself seen through a hole in an object
/// (a scissors' ring handle, a mug's handle) and stays a plane. A slice of an object's
/// surface crosses the band and spreads over it: about 0.5 for a uniform spread, against
/// 0.13-0.17 for the table inside scissors rings (sensor noise alone). Synthetic scenes:
/// mean object IoU 0.900 -> 0.907 (scissors 0.69 -> 0.74); Washington frames unchanged.
/// On desk_1 (one fixed model) `found` rose from 77 to 84 of 92 objects: 10 gained, most
/// of them caps, cans and mugs that released table pieces had glued to their neighbours
/// (their best segment's box shrank to the object's), 3 caps lost (their flat brim, inside
/// the band and close to it, now stays with the table; [`RAISED_PATCH_M`] gives them back).
const COPLANAR_PATCH_REL: f64 = 0.4;

/// A small patch of any plane but the first (dominant) one whose mean height above the
/// first plane lies between this (m) and [`MAX_OBJECT_M`] goes to the candidates even when
/// it hugs its own plane: it is a flat part of an object standing on the dominant plane (a
/// cap's brim, found as a plane of its own or as a slice of a desk's second, slightly
/// tilted plane), not a plane seen through a hole. desk_1: the brims of 3 caps, 4 cm above
/// the table, were kept as planes and cut the caps in two.
const RAISED_PATCH_M: f64 = 0.015;

/// `Segmenter::raised` classes: a plane pixel above the thin-object threshold...
const RAISED: u8 = 1;
/// ...and a pixel outside every plane's band, less than [`THIN_MAX_M`] above its nearest.
const LOW: u8 = 2;
/// ...or higher.
const TALL: u8 = 3;
/// Thin objects (the synthetic combs, 8 mm, and scissors, 10 mm) stand lower than this above
/// their plane. Only their candidates are closed: closing taller objects' bridged the gap
/// between a can and a mug a few pixels apart on the desk_1 frames (3 of 92 objects lost).
const THIN_MAX_M: f32 = 0.025;

kernel! {
    /// Step 3, row by row: each pixel's depth in metres (`zbuf`, 0 without a valid reading),
    /// its label (0 without depth, the 1-based plane whose band holds it, else
    /// [`CANDIDATE`]) and, where `raised` is not empty (thin objects on), its class there
    /// ([`RAISED`], [`LOW`], [`TALL`] or 0).
    pub(super) fn classify_pixels(
        depth: &[u16],
        labels: &mut [u16],
        zbuf: &mut [f32],
        raised: &mut [u8],
        pf: &[[f32; 4]],
        rays: &Rays<'_>,
        cfg: &SegmentConfig,
    ) => classify_pixels_body;
}

/// The body of [`classify_pixels`], compiled into both of its copies.
#[inline(always)]
fn classify_pixels_body(
    depth: &[u16],
    labels: &mut [u16],
    zbuf: &mut [f32],
    raised: &mut [u8],
    pf: &[[f32; 4]],
    rays: &Rays<'_>,
    cfg: &SegmentConfig,
) {
    let (ax, ay, unit) = (rays.ax, rays.ay, rays.unit);
    let w = ax.len();
    let thin_on = !raised.is_empty();
    // Row by row, plane by plane, so each loop runs across the row in vector lanes: the
    // nearest plane (the first on ties) takes the pixel if it lies within the pixel's
    // threshold (one threshold for all planes, so this is the nearest within it).
    let mut band = vec![0f32; w];
    let mut best = vec![0f32; w];
    let mut nearest = vec![0u32; w];
    let mut height = vec![0f32; w];
    let mut thin = vec![0f32; w];
    for ((v, drow), (zrow, lrow)) in depth
        .chunks_exact(w)
        .enumerate()
        .zip(zbuf.chunks_exact_mut(w).zip(labels.chunks_exact_mut(w)))
    {
        let ay = ay[v];
        for ((((&d, zf), (b, k)), t), e) in drow
            .iter()
            .zip(zrow.iter_mut())
            .zip(band.iter_mut().zip(nearest.iter_mut()))
            .zip(thin.iter_mut())
            .zip(best.iter_mut())
        {
            let z = d as f64 * unit;
            let ok = d != 0 && z <= cfg.max_range_m;
            // A valid depth is > 0 in f32 too, so `zbuf == 0` marks the invalid pixels.
            *zf = if ok { z as f32 } else { 0.0 };
            *b = threshold_at(z, cfg.threshold_m, cfg.noise_sigmas) as f32;
            *t = threshold_at(z, cfg.thin_threshold_m, cfg.thin_sigmas) as f32;
            *k = 0;
            *e = f32::INFINITY;
        }
        nearest_plane(
            pf,
            ax,
            ay,
            zrow,
            &band,
            &mut best,
            &mut nearest,
            &mut height,
        );
        if thin_on {
            let rrow = &mut raised[v * w..(v + 1) * w];
            for ((((r, &hg), &t), &k), &zf) in rrow
                .iter_mut()
                .zip(&height)
                .zip(&thin)
                .zip(&nearest)
                .zip(zrow.iter())
            {
                let above = k == 0 && zf > 0.0 && hg > 0.0;
                *r = if k != 0 && hg > t {
                    RAISED
                } else if above && hg < THIN_MAX_M {
                    LOW
                } else if above {
                    TALL
                } else {
                    0
                };
            }
        }
        for ((lab, &zf), &k) in lrow.iter_mut().zip(zrow.iter()).zip(nearest.iter()) {
            *lab = if zf <= 0.0 {
                0
            } else if k == 0 {
                CANDIDATE
            } else {
                k as u16
            };
        }
    }
}

/// Per pixel of a row (`ax`, `zrow`; the row's `ay`), the plane of `pf` nearest to its point,
/// the first on ties, unless none is nearer than `best` on entry: its 1-based label (else
/// `nearest` unchanged), distance (`best`) and signed height (`height`); then `nearest` is
/// 0 where that distance is not within `band`. Eight pixels at a time in registers, planes
/// innermost, stored once: the plane-outer loops it replaces kept the three in memory, and
/// the compiler made their selects masked stores, slow on AMD cores (a third of the pixel
/// pass). Same arithmetic per pixel and plane.
#[inline(always)]
#[allow(clippy::too_many_arguments)] // a row's inputs and outputs; one caller
fn nearest_plane(
    pf: &[[f32; 4]],
    ax: &[f32],
    ay: f32,
    zrow: &[f32],
    band: &[f32],
    best: &mut [f32],
    nearest: &mut [u32],
    height: &mut [f32],
) {
    #[inline(always)]
    fn one(pf: &[[f32; 4]], a: f32, ay: f32, zf: f32, b: &mut f32, k: &mut u32, hg: &mut f32) {
        let p = [a * zf, ay * zf, zf];
        for (pk, c) in pf.iter().enumerate() {
            let se = c[0] * p[0] + c[1] * p[1] + c[2] * p[2] + c[3];
            let e = se.abs();
            let closer = e < *b;
            *b = if closer { e } else { *b };
            *k = if closer { pk as u32 + 1 } else { *k };
            *hg = if closer { se } else { *hg };
        }
    }
    let n = ax
        .len()
        .min(zrow.len())
        .min(band.len())
        .min(best.len())
        .min(nearest.len())
        .min(height.len());
    let whole = n - n % 8;
    for (((((a8, z8), t8), b8), k8), h8) in ax[..whole]
        .as_chunks::<8>()
        .0
        .iter()
        .zip(zrow[..whole].as_chunks::<8>().0)
        .zip(band[..whole].as_chunks::<8>().0)
        .zip(best[..whole].as_chunks_mut::<8>().0)
        .zip(nearest[..whole].as_chunks_mut::<8>().0)
        .zip(height[..whole].as_chunks_mut::<8>().0)
    {
        let (mut b, mut k, mut hg) = (*b8, *k8, *h8);
        for (pk, c) in pf.iter().enumerate() {
            for l in 0..8 {
                let p = [a8[l] * z8[l], ay * z8[l], z8[l]];
                let se = c[0] * p[0] + c[1] * p[1] + c[2] * p[2] + c[3];
                let e = se.abs();
                let closer = e < b[l];
                b[l] = if closer { e } else { b[l] };
                k[l] = if closer { pk as u32 + 1 } else { k[l] };
                hg[l] = if closer { se } else { hg[l] };
            }
        }
        for l in 0..8 {
            k[l] = if b[l] < t8[l] { k[l] } else { 0 };
        }
        (*b8, *k8, *h8) = (b, k, hg);
    }
    for i in whole..n {
        one(
            pf,
            ax[i],
            ay,
            zrow[i],
            &mut best[i],
            &mut nearest[i],
            &mut height[i],
        );
        nearest[i] = if best[i] < band[i] { nearest[i] } else { 0 };
    }
}

kernel! {
    /// See [`SegmentConfig::min_plane_patch_m2`]. Uses `scratch` (the components and the
    /// flood-fill stack) as scratch; `field`: depths and continuity tolerances per pixel.
    pub(super) fn release_small_plane_patches(
        labels: &mut [u16],
        scratch: (&mut Vec<u32>, &mut Vec<[u32; 2]>),
        field: (&[f32], &[f32]),
        frame: &FrameHeader,
        pf: &[[f32; 4]],
        rays: &Rays<'_>,
        cfg: &SegmentConfig,
    ) => release_small_plane_patches_body;
}

/// The body of [`release_small_plane_patches`], compiled into both of its copies.
#[inline(always)]
fn release_small_plane_patches_body(
    labels: &mut [u16],
    scratch: (&mut Vec<u32>, &mut Vec<[u32; 2]>),
    field: (&[f32], &[f32]),
    frame: &FrameHeader,
    pf: &[[f32; 4]],
    rays: &Rays<'_>,
    cfg: &SegmentConfig,
) {
    let ((comp, stack), (zbuf, tol)) = (scratch, field);
    let (ax, ay) = (rays.ax, rays.ay);
    let (w, h) = (frame.width as usize, frame.height as usize);
    let npix = w * h;
    let px = 1.0 / (frame.fx * frame.fy);
    comp.clear();
    comp.resize(npix, 0);
    // Area of each patch (index: patch id), capped at `min_plane_patch_m2` (below), and
    // its runs `[v, l, r]`: patch `c`'s are `runs[first[c]..first[c + 1]]`.
    let mut area: Vec<f64> = vec![0.0];
    let mut runs: Vec<[u32; 3]> = Vec::new();
    let mut first: Vec<usize> = vec![0, 0];
    let mut from = 0;
    let plane = |l: u16| l != 0 && l != CANDIDATE;
    while let Some(seed) = next_seed(labels, comp, from, plane) {
        from = seed + 1;
        let l = labels[seed];
        // Only `area < min_plane_patch_m2` is used, and the terms are >= 0, so the sum
        // stops growing once it reaches that: the big planes then carry no serial
        // dependency through `a`.
        let cap = cfg.min_plane_patch_m2;
        let mut a = 0.0f64;
        fill_runs(
            pixel_at(seed, w),
            (w, h),
            area.len() as u32,
            comp,
            stack,
            &Field {
                labels,
                want: l,
                z: zbuf,
                tol,
            },
            |v, (u0, u1)| {
                runs.push([v as u32, u0 as u32, u1 as u32]);
                // Per run: past `cap` within a run, `a` still only grows.
                if a < cap {
                    for &z in &zbuf[v * w + u0..=v * w + u1] {
                        let z = f64::from(z);
                        a += z * z * px;
                    }
                }
            },
        );
        area.push(a);
        first.push(runs.len());
    }
    // A small patch goes to the candidates unless it is coplanar (the mean of |height| /
    // band half-width over its pixels) or lifted. Each small patch's runs are sorted
    // into row-major order, the order of a row-major pass over the image, so the sums
    // are bit for bit those of such a pass (which cost a scan of every pixel, and
    // visiting each patch's box would cost patches x box area at worst).
    let mut release: Vec<usize> = Vec::new();
    for c in 1..area.len() {
        if area[c] >= cfg.min_plane_patch_m2 {
            continue;
        }
        let Some(pr) = runs.get_mut(first[c]..first[c + 1]) else {
            continue;
        };
        pr.sort_unstable();
        // A patch is one plane's pixels (the fill took one label).
        let Some(&[v0, l0, _]) = pr.first() else {
            continue;
        };
        let l = labels[v0 as usize * w + l0 as usize];
        let Some(&p) = (l as usize).checked_sub(1).and_then(|k| pf.get(k)) else {
            continue;
        };
        let (d, secondary) = (pf[0], l > 1);
        let (mut sum, mut count, mut above) = (0.0f64, 0u32, 0.0f64);
        for &[v, u0, u1] in pr.iter() {
            let (v, u0, u1) = (v as usize, u0 as usize, u1 as usize);
            let ayv = ay[v];
            for (&z, &a) in zbuf[v * w + u0..=v * w + u1].iter().zip(&ax[u0..=u1]) {
                let hg = p[0] * a * z + p[1] * ayv * z + p[2] * z + p[3];
                let t = threshold_at(f64::from(z), cfg.threshold_m, cfg.noise_sigmas);
                sum += f64::from(hg.abs()) / t;
                count += 1;
                if secondary {
                    above += f64::from(d[0] * a * z + d[1] * ayv * z + d[2] * z + d[3]);
                }
            }
        }
        let n = f64::from(count.max(1));
        let lifted = secondary && (RAISED_PATCH_M..=MAX_OBJECT_M as f64).contains(&(above / n));
        if lifted || sum >= COPLANAR_PATCH_REL * n {
            release.push(c);
        }
    }
    for c in release {
        for &[v, u0, u1] in &runs[first[c]..first[c + 1]] {
            let row = v as usize * w;
            labels[row + u0 as usize..=row + u1 as usize].fill(CANDIDATE);
        }
    }
}

kernel! {
    /// Step 3c: the raised plane pixels (`raised`, [`RAISED`]) in the closing by `r` pixels
    /// of the low candidates ([`LOW`]) and away from the taller ones ([`TALL`]) become
    /// candidates.
    pub(super) fn close_thin(
        labels: &mut [u16],
        raised: &[u8],
        wh: (usize, usize),
        r: usize,
    ) => close_thin_body;
}

/// The body of [`close_thin`], compiled into both of its copies.
#[inline(always)]
fn close_thin_body(labels: &mut [u16], raised: &[u8], wh: (usize, usize), r: usize) {
    let (w, h) = wh;
    // LOW and TALL pixels are candidates (3b only adds candidates).
    let cand = BitMask::from_fn(labels, w, h, |l| l == CANDIDATE);
    let mut closed = BitMask::from_fn(raised, w, h, |c| c == LOW);
    closed.close(r);
    closed.and(&BitMask::from_fn(raised, w, h, |c| c == RAISED));
    let mut tall = BitMask::from_fn(raised, w, h, |c| c == TALL);
    tall.dilate(r);
    closed.and_not(&tall);
    closed.added_over(&cand, |i| labels[i] = CANDIDATE);
}
