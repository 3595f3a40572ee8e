//! Per-segment preparation: crop to the box, metres, 3-D points, gradients, LBP codes, normals.

use crate::kernels::angle_bin;
use crate::{DescriptorError, Mask, ObjectView};
use depthflow_contract::PixelBox;

/// Depth readings beyond this are treated as invalid (no indoor sensor measures them).
const MAX_DEPTH_M: f32 = 20.0;
/// Derivative-of-Gaussian σ (KDES 2.0 `sigma_edge`).
const GRAD_SIGMA: f64 = 0.8;
/// Passes of neighbour-average filling outside the object: covers the 3-pixel filter radius,
/// so the object's own surface, not its silhouette jump to the background, sets the gradients
/// of its border pixels.
const FILL_PASSES: usize = 4;
/// Half-width of the normal-estimation window (11x11).
const NORMAL_HALF: usize = 5;
/// Fewest valid points in a normal window.
const NORMAL_MIN_POINTS: f64 = 6.0;
/// Cap on Newton steps for the smallest covariance eigenvalue (a repeated root, where Newton
/// is only linear, is a blob with no defined normal anyway).
const NEWTON_STEPS: usize = 40;

pub(crate) struct Prepared {
    pub w: usize,
    pub h: usize,
    /// Object pixel with a valid depth.
    pub obj: Vec<bool>,
    /// Depth in metres, filled a few pixels beyond the object.
    pub z: Vec<f32>,
    /// Camera-frame points in metres (meaningful where `obj`).
    pub pts: Vec<[f32; 3]>,
    pub valid: Vec<u32>,
    pub fx: f32,
    pub fy: f32,
    /// Gradient magnitude, scaled to "depth metres per lateral metre at 1 m" (× fx), and bin.
    pub gmag: Vec<f32>,
    pub gbin: Vec<u16>,
    /// LBP code and 3x3 standard deviation (× fx).
    pub lbp: Vec<u8>,
    pub lstd: Vec<f32>,
}

/// Crops, converts and filters one segment, compiled for the dispatched instruction set as
/// [`crate::extract::simd`] says (the filters' loops vectorise 8 wide).
pub(crate) fn prepare(
    v: &ObjectView,
    min_valid: usize,
    border_px: u32,
    max_pixels: usize,
) -> Result<Prepared, DescriptorError> {
    crate::extract::simd(
        #[inline(always)]
        || prepare_body(v, min_valid, border_px, max_pixels),
    )
}

/// The lattice step that brings `count` object pixels to at most `max_pixels` (every
/// `step`-th pixel of every `step`-th row; 1 when `max_pixels` is 0 or not exceeded).
pub(crate) fn lattice_step(count: usize, max_pixels: usize) -> usize {
    if max_pixels == 0 {
        return 1;
    }
    let mut s = 1usize;
    while count > max_pixels.saturating_mul(s * s) {
        s += 1;
    }
    s
}

#[inline(always)]
fn prepare_body(
    v: &ObjectView,
    min_valid: usize,
    border_px: u32,
    max_pixels: usize,
) -> Result<Prepared, DescriptorError> {
    let (fw, fh) = (v.width as usize, v.height as usize);
    let n = fw
        .checked_mul(fh)
        .ok_or_else(|| DescriptorError::View("frame size overflows".into()))?;
    if n == 0 {
        return Err(DescriptorError::View(format!("frame is {fw}x{fh}")));
    }
    if v.depth.len() != n {
        return Err(DescriptorError::View(format!(
            "depth has {} values, frame {fw}x{fh} needs {n}",
            v.depth.len()
        )));
    }
    let mask_len = match v.mask {
        Mask::Labels { labels, .. } => labels.len(),
        Mask::Bytes(b) => b.len(),
    };
    if mask_len != n {
        return Err(DescriptorError::View(format!(
            "mask has {mask_len} values, frame needs {n}"
        )));
    }
    if !(v.depth_unit_m.is_finite() && v.depth_unit_m > 0.0) {
        return Err(DescriptorError::View(format!(
            "depth unit {} m",
            v.depth_unit_m
        )));
    }
    let k = v.intrinsics;
    if ![k.fx, k.fy, k.cx, k.cy].iter().all(|x| x.is_finite()) || k.fx <= 0.0 || k.fy <= 0.0 {
        return Err(DescriptorError::View(format!(
            "intrinsics {k:?} are not usable"
        )));
    }
    let b = v.bbox;
    if b.x0 >= b.x1 || b.y0 >= b.y1 || b.x1 as usize > fw || b.y1 as usize > fh {
        return Err(DescriptorError::View(format!(
            "box {b:?} is empty or outside {fw}x{fh}"
        )));
    }
    let b = match v.mask {
        Mask::Labels { labels, label } => trim_border_sides(b, labels, label, fw, fh),
        Mask::Bytes(_) => b,
    };
    let unit = v.depth_unit_m as f32;
    let inside = |fi: usize| match v.mask {
        Mask::Labels { labels, label } => labels[fi] == label,
        Mask::Bytes(m) => m[fi] != 0,
    };
    let usable = |fi: usize| {
        let d = v.depth[fi] as f32 * unit;
        inside(fi) && d > 0.0 && d <= MAX_DEPTH_M
    };
    // A large segment is described on a coarser lattice (see `DescriptorConfig::max_pixels`).
    let step = if max_pixels == 0 {
        1
    } else {
        let count = (b.y0 as usize..b.y1 as usize)
            .map(|r| {
                (b.x0 as usize..b.x1 as usize)
                    .filter(|&c| usable(r * fw + c))
                    .count()
            })
            .sum();
        lattice_step(count, max_pixels)
    };
    let (w, h) = (
        (b.width() as usize).div_ceil(step),
        (b.height() as usize).div_ceil(step),
    );
    let mut obj = vec![false; w * h];
    let mut z = vec![0f32; w * h];
    let mut pts = vec![[0f32; 3]; w * h];
    let mut valid = Vec::new();
    let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
    for r in 0..h {
        let fr = b.y0 as usize + r * step;
        for c in 0..w {
            let fc = b.x0 as usize + c * step;
            let fi = fr * fw + fc;
            let d = v.depth[fi] as f32 * unit;
            if usable(fi) {
                let i = r * w + c;
                obj[i] = true;
                z[i] = d;
                pts[i] = [(fc as f32 - cx) * d / fx, (fr as f32 - cy) * d / fy, d];
                valid.push(i as u32);
            }
        }
    }
    if valid.len() < min_valid {
        return Err(DescriptorError::TooFewPixels {
            found: valid.len(),
            min: min_valid,
        });
    }
    if border_px > 0 && erode(&mut obj, w, h, border_px, min_valid) {
        valid.clear();
        valid.extend((0..w * h).filter(|&i| obj[i]).map(|i| i as u32));
    }
    // Focal lengths in lattice pixels: what the per-pixel slopes and areas below are
    // measured in (the points above keep the frame's own).
    let (fx, fy) = (fx / step as f32, fy / step as f32);
    fill_outside(&mut z, &obj, w, h, &valid);
    let (gx, gy) = gradients(&z, w, h);
    let mut gmag = vec![0f32; w * h];
    let mut gbin = vec![0u16; w * h];
    for i in 0..w * h {
        let (a, b) = (gx[i] * fx, gy[i] * fx);
        gmag[i] = (a * a + b * b).sqrt();
        gbin[i] = angle_bin(crate::kernels::atan2(b, a));
    }
    let (lbp, mut lstd) = lbp_codes(&z, w, h);
    lstd.iter_mut().for_each(|s| *s *= fx);
    Ok(Prepared {
        w,
        h,
        obj,
        z,
        pts,
        valid,
        fx,
        fy,
        gmag,
        gbin,
        lbp,
        lstd,
    })
}

/// Drops up to `rings` outer rings of `obj` (a pixel goes when one of its 4-neighbours is not
/// an object pixel or lies outside the box), stopping before fewer than `min_keep` remain
/// (see [`crate::DescriptorConfig::border_px`]). Whether anything was dropped.
pub(crate) fn erode(obj: &mut [bool], w: usize, h: usize, rings: u32, min_keep: usize) -> bool {
    let mut next = vec![false; w * h];
    let mut changed = false;
    for _ in 0..rings {
        let mut kept = 0usize;
        for r in 0..h {
            for c in 0..w {
                let i = r * w + c;
                let keep = obj[i]
                    && c > 0
                    && c + 1 < w
                    && r > 0
                    && r + 1 < h
                    && obj[i - 1]
                    && obj[i + 1]
                    && obj[i - w]
                    && obj[i + w];
                next[i] = keep;
                kept += keep as usize;
            }
        }
        if kept < min_keep {
            break;
        }
        obj.copy_from_slice(&next);
        changed = true;
    }
    changed
}

/// Extends the object's depth outwards by neighbour averaging; far pixels get the mean depth.
/// Each pass fills the unknown pixels with a known 4-neighbour (known before the pass) by the
/// mean of those neighbours; only the still-unknown pixels are visited.
#[inline(always)]
fn fill_outside(z: &mut [f32], obj: &[bool], w: usize, h: usize, valid: &[u32]) {
    let mean = valid.iter().map(|&i| z[i as usize] as f64).sum::<f64>() / valid.len().max(1) as f64;
    let mut known = obj.to_vec();
    let mut unknown: Vec<usize> = (0..w * h).filter(|&i| !obj[i]).collect();
    let mut filled: Vec<(usize, f32)> = Vec::with_capacity(unknown.len());
    for _ in 0..FILL_PASSES {
        filled.clear();
        unknown.retain(|&i| {
            let (r, c) = (i / w, i % w);
            let (mut s, mut n) = (0f32, 0u32);
            let mut add = |j: usize| {
                if known[j] {
                    s += z[j];
                    n += 1;
                }
            };
            if c > 0 {
                add(i - 1);
            }
            if c + 1 < w {
                add(i + 1);
            }
            if r > 0 {
                add(i - w);
            }
            if r + 1 < h {
                add(i + w);
            }
            if n > 0 {
                filled.push((i, s / n as f32));
            }
            n == 0
        });
        for &(i, v) in &filled {
            z[i] = v;
            known[i] = true;
        }
    }
    for &i in &unknown {
        z[i] = mean as f32;
    }
}

/// Derivative-of-Gaussian kernels of σ = 0.8, radius 3: smoothing `g` sums to 1, derivative
/// `d` is scaled so a unit ramp gives exactly 1 (depth metres per pixel). KDES 2.0 normalises
/// its 2-D filter by `2 / Σ|G|` instead; the unit-ramp scaling keeps gradients metric.
pub(crate) fn dog_kernels() -> ([f32; 7], [f32; 7]) {
    let mut g = [0f64; 7];
    for (i, v) in g.iter_mut().enumerate() {
        let x = i as f64 - 3.0;
        *v = (-x * x / (2.0 * GRAD_SIGMA * GRAD_SIGMA)).exp();
    }
    let gs: f64 = g.iter().sum();
    let ds: f64 = g
        .iter()
        .enumerate()
        .map(|(i, v)| (i as f64 - 3.0).powi(2) * v)
        .sum();
    let mut gf = [0f32; 7];
    let mut df = [0f32; 7];
    for i in 0..7 {
        gf[i] = (g[i] / gs) as f32;
        df[i] = ((i as f64 - 3.0) * g[i] / ds) as f32;
    }
    (gf, df)
}

/// Separable correlation with clamped borders: `(∂z/∂x, ∂z/∂y)` per pixel.
#[inline(always)]
pub(crate) fn gradients(z: &[f32], w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
    let (g, d) = dog_kernels();
    let corr_x = |k: &[f32; 7], src: &[f32]| {
        let mut out = vec![0f32; w * h];
        let clamped = |row: &[f32], c: usize| {
            let mut s = 0f32;
            for (t, kv) in k.iter().enumerate() {
                let cc = (c as isize + t as isize - 3).clamp(0, w as isize - 1) as usize;
                s += kv * row[cc];
            }
            s
        };
        for r in 0..h {
            let row = &src[r * w..(r + 1) * w];
            let o = &mut out[r * w..(r + 1) * w];
            if w < 7 {
                for (c, v) in o.iter_mut().enumerate() {
                    *v = clamped(row, c);
                }
                continue;
            }
            // Interior columns index directly (the loop vectorises); same sum order.
            for (c, v) in o.iter_mut().enumerate().take(w - 3).skip(3) {
                let win = &row[c - 3..c + 4];
                let mut s = 0f32;
                for (kv, x) in k.iter().zip(win) {
                    s += kv * x;
                }
                *v = s;
            }
            for c in (0..3).chain(w - 3..w) {
                o[c] = clamped(row, c);
            }
        }
        out
    };
    let corr_y = |k: &[f32; 7], src: &[f32]| {
        let mut out = vec![0f32; w * h];
        for r in 0..h {
            for (t, kv) in k.iter().enumerate() {
                let rr = (r as isize + t as isize - 3).clamp(0, h as isize - 1) as usize;
                let (o, s) = (&mut out[r * w..(r + 1) * w], &src[rr * w..(rr + 1) * w]);
                for (ov, sv) in o.iter_mut().zip(s) {
                    *ov += kv * sv;
                }
            }
        }
        out
    };
    let gx = corr_y(&g, &corr_x(&d, z));
    let gy = corr_y(&d, &corr_x(&g, z));
    (gx, gy)
}

/// 3x3 local binary patterns (bit `i` set when neighbour `i` is deeper than the centre,
/// neighbours clockwise from the top-left) and the 3x3 standard deviation, clamped borders.
#[inline(always)]
pub(crate) fn lbp_codes(z: &[f32], w: usize, h: usize) -> (Vec<u8>, Vec<f32>) {
    const OFF: [(isize, isize); 8] = [
        (-1, -1),
        (-1, 0),
        (-1, 1),
        (0, 1),
        (1, 1),
        (1, 0),
        (1, -1),
        (0, -1),
    ];
    let mut codes = vec![0u8; w * h];
    let mut stds = vec![0f32; w * h];
    // Interior pixels first with direct offsets (no clamping, so the loop vectorises), then
    // the border with clamped ones.
    if w >= 3 && h >= 3 {
        let offs: [usize; 8] = OFF.map(|(dr, dc)| ((1 + dr) as usize) * w + (1 + dc) as usize);
        for r in 1..h - 1 {
            for c in 1..w - 1 {
                let i = r * w + c;
                let base = i - w - 1;
                (codes[i], stds[i]) = lbp_pixel(z[i], |bit| z[base + offs[bit]]);
            }
        }
    }
    for r in 0..h {
        for c in 0..w {
            if r > 0 && r + 1 < h && c > 0 && c + 1 < w {
                continue;
            }
            (codes[r * w + c], stds[r * w + c]) = lbp_pixel(z[r * w + c], |bit| {
                let (dr, dc) = OFF[bit];
                let rr = (r as isize + dr).clamp(0, h as isize - 1) as usize;
                let cc = (c as isize + dc).clamp(0, w as isize - 1) as usize;
                z[rr * w + cc]
            });
        }
    }
    (codes, stds)
}

/// Pattern and standard deviation of one pixel from its 8 neighbours (`neighbour(bit)`).
/// Offsets relative to the centre keep the variance exact for large depths; the variance is
/// over the 9 offsets (the centre's own is 0).
#[inline(always)]
fn lbp_pixel(centre: f32, neighbour: impl Fn(usize) -> f32) -> (u8, f32) {
    let (mut code, mut s, mut s2) = (0u8, centre as f64, (centre as f64).powi(2));
    for bit in 0..8 {
        let v = neighbour(bit);
        if v > centre {
            code |= 1 << bit;
        }
        let d = (v - centre) as f64;
        s += d;
        s2 += d * d;
    }
    let mean = (s - centre as f64) / 9.0;
    let var = ((s2 - (centre as f64).powi(2)) / 9.0 - mean * mean).max(0.0);
    (code, var.sqrt() as f32)
}

/// Summed-area tables of the object's points, for O(1) window covariances.
pub(crate) struct Integral {
    w1: usize,
    /// count, x, y, z, xx, xy, xz, yy, yz, zz per (w+1)(h+1) corner.
    s: Vec<[f64; 10]>,
}

impl Integral {
    #[inline(always)]
    pub fn new(p: &Prepared) -> Self {
        let (w, h) = (p.w, p.h);
        let w1 = w + 1;
        let mut s = vec![[0f64; 10]; w1 * (h + 1)];
        for r in 0..h {
            let mut row = [0f64; 10];
            for c in 0..w {
                let i = r * w + c;
                if p.obj[i] {
                    let [x, y, z] = p.pts[i].map(|v| v as f64);
                    let v = [1.0, x, y, z, x * x, x * y, x * z, y * y, y * z, z * z];
                    for k in 0..10 {
                        row[k] += v[k];
                    }
                }
                let above = s[r * w1 + c + 1];
                let cell = &mut s[(r + 1) * w1 + c + 1];
                for k in 0..10 {
                    cell[k] = above[k] + row[k];
                }
            }
        }
        Self { w1, s }
    }

    /// Unit normal (towards the camera) of the points in the 11x11 window around `(r, c)`.
    #[inline(always)]
    pub fn normal(&self, p: &Prepared, r: usize, c: usize) -> Option<[f32; 3]> {
        let r0 = r.saturating_sub(NORMAL_HALF);
        let c0 = c.saturating_sub(NORMAL_HALF);
        let r1 = (r + NORMAL_HALF + 1).min(p.h);
        let c1 = (c + NORMAL_HALF + 1).min(p.w);
        let at = |rr: usize, cc: usize| &self.s[rr * self.w1 + cc];
        let mut t = [0f64; 10];
        for (k, tk) in t.iter_mut().enumerate() {
            *tk = at(r1, c1)[k] - at(r0, c1)[k] - at(r1, c0)[k] + at(r0, c0)[k];
        }
        let n = t[0];
        if n < NORMAL_MIN_POINTS {
            return None;
        }
        let inv = 1.0 / n;
        let m = [t[1] * inv, t[2] * inv, t[3] * inv];
        let cov = [
            [
                t[4] * inv - m[0] * m[0],
                t[5] * inv - m[0] * m[1],
                t[6] * inv - m[0] * m[2],
            ],
            [
                t[5] * inv - m[0] * m[1],
                t[7] * inv - m[1] * m[1],
                t[8] * inv - m[1] * m[2],
            ],
            [
                t[6] * inv - m[0] * m[2],
                t[8] * inv - m[1] * m[2],
                t[9] * inv - m[2] * m[2],
            ],
        ];
        let mut nv = smallest_eigvec(&cov)?;
        let pt = p.pts[r * p.w + c];
        let dot = nv[0] * pt[0] as f64 + nv[1] * pt[1] as f64 + nv[2] * pt[2] as f64;
        if dot > 0.0 {
            nv = nv.map(|v| -v);
        }
        Some(nv.map(|v| v as f32))
    }
}

/// Unit eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix: the smallest root of
/// the characteristic polynomial by Newton's method, then the largest cross product of two
/// rows of `C - λI`.
///
/// Newton from `λ = 0` converges to the smallest root from the left, monotonically: below it
/// the polynomial `λ³ - c₂λ² + c₁λ - c₀` is negative, increasing and concave (its inflection is
/// at the mean eigenvalue `c₂/3`), and a covariance has no negative eigenvalue (rounding may
/// put one a hair below 0, from where the first step lands left of it). For a surface patch
/// the root is well separated and 2-4 steps reach full precision; this replaces the closed
/// form's `acos` and `cos`, which were a third of the normals' time.
#[inline(always)]
pub(crate) fn smallest_eigvec(a: &[[f64; 3]; 3]) -> Option<[f64; 3]> {
    let c2 = a[0][0] + a[1][1] + a[2][2];
    let c1 = a[0][0] * a[1][1] - a[0][1] * a[0][1] + a[0][0] * a[2][2] - a[0][2] * a[0][2]
        + a[1][1] * a[2][2]
        - a[1][2] * a[1][2];
    let c0 = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[1][2])
        - a[0][1] * (a[0][1] * a[2][2] - a[1][2] * a[0][2])
        + a[0][2] * (a[0][1] * a[1][2] - a[1][1] * a[0][2]);
    if !(c2.is_finite() && c1.is_finite() && c0.is_finite()) || c2 <= 0.0 {
        return None;
    }
    let mut lmin = 0f64;
    for _ in 0..NEWTON_STEPS {
        let f = ((lmin - c2) * lmin + c1) * lmin - c0;
        let df = (3.0 * lmin - 2.0 * c2) * lmin + c1;
        if df <= 0.0 {
            break;
        }
        let step = f / df;
        lmin -= step;
        if step.abs() <= 1e-15 * c2 {
            break;
        }
    }
    let mut rows = *a;
    for (i, r) in rows.iter_mut().enumerate() {
        r[i] -= lmin;
    }
    let cross = |u: &[f64; 3], v: &[f64; 3]| {
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    };
    let cands = [
        cross(&rows[0], &rows[1]),
        cross(&rows[0], &rows[2]),
        cross(&rows[1], &rows[2]),
    ];
    let norm2 = |v: &[f64; 3]| v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    let mut best = &cands[0];
    for c in &cands[1..] {
        if norm2(c) > norm2(best) {
            best = c;
        }
    }
    let nb = norm2(best).sqrt();
    if !(nb.is_finite()) || nb <= 0.0 {
        return None;
    }
    Some(best.map(|v| v / nb))
}

/// The box without the rows and columns along the frame's edge that hold no pixel of the
/// label: the segment stage carries the box of an object cut by the image's edge across the
/// sensor's blind border band, and the features are the pixels' own, whatever the box.
fn trim_border_sides(
    mut b: PixelBox,
    labels: &[u16],
    label: u16,
    fw: usize,
    fh: usize,
) -> PixelBox {
    let has = |c0: u32, c1: u32, r0: u32, r1: u32| {
        (r0..r1).any(|r| {
            let row = r as usize * fw;
            labels[row + c0 as usize..row + c1 as usize].contains(&label)
        })
    };
    if b.x0 == 0 {
        while b.x0 + 1 < b.x1 && !has(b.x0, b.x0 + 1, b.y0, b.y1) {
            b.x0 += 1;
        }
    }
    if b.x1 as usize == fw {
        while b.x1 > b.x0 + 1 && !has(b.x1 - 1, b.x1, b.y0, b.y1) {
            b.x1 -= 1;
        }
    }
    if b.y0 == 0 {
        while b.y0 + 1 < b.y1 && !has(b.x0, b.x1, b.y0, b.y0 + 1) {
            b.y0 += 1;
        }
    }
    if b.y1 as usize == fh {
        while b.y1 > b.y0 + 1 && !has(b.x0, b.x1, b.y1 - 1, b.y1) {
            b.y1 -= 1;
        }
    }
    b
}
