//! Hole filling (paper section 3.1, first step).
//!
//! Every method fills the same set of pixels: an invalid pixel is *fillable* when a valid
//! pixel lies within Euclidean distance `max_fill_iterations` (px). That is exactly the set
//! that `max_fill_iterations` passes of 8-neighbour dilation reach (a chessboard path towards
//! the nearest valid pixel only visits pixels that are nearer still), so the methods differ
//! only in the values they put there, and the RMSE table in the crate docs compares like with
//! like. Invalid pixels that are not fillable get the nearest valid depth as a *placeholder*
//! for the FFT (so zeros do not bleed into the filtered neighbourhood) but stay 0 in the output.

// Several parallel per-pixel arrays are indexed together; index loops read best here.
#![allow(clippy::needless_range_loop)]

use serde::{Deserialize, Serialize};

/// Hole-filling method. See the crate docs for the measured RMSE of each on real frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HoleFill {
    /// No filling: invalid pixels stay invalid (they still get a placeholder for the FFT).
    None,
    /// Copy the depth of the exactly nearest (Euclidean) valid pixel.
    Nearest,
    /// Iterative 8-neighbour dilation, each pass setting a hole pixel to the (lower) median of
    /// its valid neighbours. The median picks one side of a depth edge instead of averaging
    /// across it (a mean would invent "flying pixels" between foreground and background) and
    /// ignores a single outlier neighbour.
    Dilation,
    /// Iterative dilation taking the *maximum* (farthest) valid neighbour. Kinect-style
    /// occlusion shadows lie on the background side of an edge, so the farther depth is the
    /// physically likely one there; on smooth surfaces it biases the fill outwards.
    DilationMax,
    /// Push-pull (pyramid normalized convolution, Gortler et al. 1996): smooth interpolation
    /// from a 2x2-averaged pyramid with bilinear push. Best on smooth surfaces, but it mixes
    /// depths across an edge inside the hole. Default: lowest RMSE measured (crate docs).
    #[default]
    PushPull,
}

/// Pixel state after filling.
pub(crate) const HOLE: u8 = 0;
pub(crate) const VALID: u8 = 1;
pub(crate) const FILLED: u8 = 2;

/// Reusable buffers for one frame size (no allocation per frame once warm).
#[derive(Default)]
pub(crate) struct FillScratch {
    /// Nearest valid row in the same column, per pixel (`u32::MAX` = none).
    col_near: Vec<u32>,
    /// Index of the nearest valid pixel (`u32::MAX` = none, i.e. no valid pixel at all).
    pub(crate) near: Vec<u32>,
    /// Squared distance to `near`.
    pub(crate) d2: Vec<u64>,
    last: Vec<u32>,
    f: Vec<u64>,
    frow: Vec<u32>,
    v: Vec<usize>,
    z: Vec<f64>,
    frontier: Vec<u32>,
    next: Vec<u32>,
    stamp: Vec<u32>,
    pending: Vec<f64>,
    levels: Vec<Level>,
}

#[derive(Default)]
struct Level {
    w: usize,
    h: usize,
    val: Vec<f64>,
    wt: Vec<f64>,
}

/// Counts from one fill.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct FillCounts {
    pub valid: usize,
    pub filled: usize,
    pub unfilled: usize,
}

/// Fill holes of `input` (0 = invalid) into `vals` (every pixel gets a finite value, except
/// when the frame has no valid pixel at all: then all are 0) and `state` (VALID / FILLED / HOLE).
/// Lengths are checked by the caller.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fill(
    method: HoleFill,
    max_iter: u32,
    w: usize,
    h: usize,
    input: &[u16],
    vals: &mut [f64],
    state: &mut [u8],
    s: &mut FillScratch,
) -> FillCounts {
    let n = w * h;
    let mut valid = 0usize;
    for ((v, st), &d) in vals.iter_mut().zip(state.iter_mut()).zip(input) {
        *v = f64::from(d);
        *st = if d != 0 { VALID } else { HOLE };
        valid += usize::from(d != 0);
    }
    if valid == n || valid == 0 {
        return FillCounts {
            valid,
            filled: 0,
            unfilled: n - valid,
        };
    }
    nearest_valid(w, h, input, s);
    let r2 = u64::from(max_iter) * u64::from(max_iter);
    // Placeholder for every hole first; fillable ones are overwritten below.
    for i in 0..n {
        if state[i] == HOLE {
            vals[i] = f64::from(input[s.near[i] as usize]);
        }
    }
    let fillable = |s: &FillScratch, i: usize| s.d2[i] <= r2;
    match method {
        HoleFill::None => {}
        HoleFill::Nearest => {
            for i in 0..n {
                if state[i] == HOLE && fillable(s, i) {
                    state[i] = FILLED;
                }
            }
        }
        HoleFill::Dilation | HoleFill::DilationMax => {
            dilate(
                method == HoleFill::DilationMax,
                max_iter,
                w,
                h,
                vals,
                state,
                s,
                r2,
            );
        }
        HoleFill::PushPull => {
            push_pull(w, h, vals, state, s);
            for i in 0..n {
                if state[i] == HOLE && fillable(s, i) {
                    state[i] = FILLED;
                }
            }
            // Unfillable pixels keep the push-pull value as their FFT placeholder: it is
            // smoother than the nearest depth, and they are output as 0 anyway.
        }
    }
    let filled = state.iter().filter(|&&st| st == FILLED).count();
    FillCounts {
        valid,
        filled,
        unfilled: n - valid - filled,
    }
}

/// Exact Euclidean nearest valid pixel (Felzenszwalb & Huttenlocher 2012 lower envelope,
/// tracking the argmin): column pass (as two row-order sweeps for cache friendliness), then a
/// 1-D parabola envelope per row. Requires at least one valid pixel.
fn nearest_valid(w: usize, h: usize, input: &[u16], s: &mut FillScratch) {
    let n = w * h;
    s.col_near.resize(n, u32::MAX);
    s.near.resize(n, u32::MAX);
    s.d2.resize(n, u64::MAX);
    s.last.clear();
    s.last.resize(w, u32::MAX);
    // Downward sweep: nearest valid row at or above.
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if input[i] != 0 {
                s.last[x] = y as u32;
            }
            s.col_near[i] = s.last[x];
        }
    }
    // Upward sweep: keep the nearer of above / below.
    s.last.fill(u32::MAX);
    for y in (0..h).rev() {
        for x in 0..w {
            let i = y * w + x;
            if input[i] != 0 {
                s.last[x] = y as u32;
            }
            let below = s.last[x];
            if below != u32::MAX {
                let above = s.col_near[i];
                if above == u32::MAX || (below as usize - y) < (y - above as usize) {
                    s.col_near[i] = below;
                }
            }
        }
    }
    s.f.resize(w, 0);
    s.frow.resize(w, 0);
    s.v.resize(w, 0);
    s.z.resize(w + 1, 0.0);
    for y in 0..h {
        let row = y * w;
        let mut k: isize = -1;
        for q in 0..w {
            let r = s.col_near[row + q];
            if r == u32::MAX {
                continue;
            }
            let dy = (r as i64 - y as i64).unsigned_abs();
            s.f[q] = dy * dy;
            s.frow[q] = r;
            let fq = (s.f[q] + (q * q) as u64) as f64;
            loop {
                if k < 0 {
                    k = 0;
                    s.v[0] = q;
                    s.z[0] = f64::NEG_INFINITY;
                    s.z[1] = f64::INFINITY;
                    break;
                }
                let vk = s.v[k as usize];
                let fv = (s.f[vk] + (vk * vk) as u64) as f64;
                let sx = (fq - fv) / (2.0 * (q as f64 - vk as f64));
                if sx <= s.z[k as usize] {
                    k -= 1;
                    continue;
                }
                k += 1;
                s.v[k as usize] = q;
                s.z[k as usize] = sx;
                s.z[k as usize + 1] = f64::INFINITY;
                break;
            }
        }
        // Every row has a finite parabola: some column holds a valid pixel.
        let mut k = 0usize;
        for q in 0..w {
            while s.z[k + 1] < q as f64 {
                k += 1;
            }
            let vk = s.v[k];
            let dx = (q as i64 - vk as i64).unsigned_abs();
            s.d2[row + q] = dx * dx + s.f[vk];
            s.near[row + q] = s.frow[vk] * w as u32 + vk as u32;
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn dilate(
    use_max: bool,
    max_iter: u32,
    w: usize,
    h: usize,
    vals: &mut [f64],
    state: &mut [u8],
    s: &mut FillScratch,
    r2: u64,
) {
    let n = w * h;
    s.stamp.clear();
    s.stamp.resize(n, 0);
    s.frontier.clear();
    // Initial frontier: fillable holes with a valid neighbour (d2 <= 2 means an 8-neighbour
    // is valid).
    for i in 0..n {
        if state[i] == HOLE && s.d2[i] <= 2 && s.d2[i] <= r2 {
            s.frontier.push(i as u32);
            s.stamp[i] = 1;
        }
    }
    let mut iter = 1u32;
    while !s.frontier.is_empty() && iter <= max_iter {
        s.pending.clear();
        for &p in &s.frontier {
            let p = p as usize;
            let (x, y) = (p % w, p / w);
            let mut buf = [0f64; 8];
            let mut m = 0usize;
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if (dx == 0 && dy == 0) || nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64
                    {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if state[j] != HOLE {
                        buf[m] = vals[j];
                        m += 1;
                    }
                }
            }
            let v = if use_max {
                buf[..m].iter().copied().fold(f64::NEG_INFINITY, f64::max)
            } else {
                let b = &mut buf[..m];
                b.sort_unstable_by(f64::total_cmp);
                b[(m - 1) / 2]
            };
            s.pending.push(v);
        }
        for (&p, &v) in s.frontier.iter().zip(&s.pending) {
            vals[p as usize] = v;
            state[p as usize] = FILLED;
        }
        iter += 1;
        s.next.clear();
        for &p in &s.frontier {
            let p = p as usize;
            let (x, y) = (p % w, p / w);
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if state[j] == HOLE && s.d2[j] <= r2 && s.stamp[j] != iter {
                        s.stamp[j] = iter;
                        s.next.push(j as u32);
                    }
                }
            }
        }
        std::mem::swap(&mut s.frontier, &mut s.next);
    }
}

/// Push-pull over all holes; valid pixels are untouched. Writes every hole's value in `vals`.
fn push_pull(w: usize, h: usize, vals: &mut [f64], state: &[u8], s: &mut FillScratch) {
    // Level 0 is the frame itself.
    let mut dims = vec![(w, h)];
    while let Some(&(lw, lh)) = dims.last() {
        if lw == 1 && lh == 1 {
            break;
        }
        dims.push((lw.div_ceil(2), lh.div_ceil(2)));
    }
    s.levels.resize_with(dims.len(), Level::default);
    for (l, &(lw, lh)) in s.levels.iter_mut().zip(&dims) {
        l.w = lw;
        l.h = lh;
        l.val.resize(lw * lh, 0.0);
        l.wt.resize(lw * lh, 0.0);
    }
    {
        let l0 = &mut s.levels[0];
        for i in 0..w * h {
            let ok = state[i] != HOLE;
            l0.wt[i] = if ok { 1.0 } else { 0.0 };
            l0.val[i] = if ok { vals[i] } else { 0.0 };
        }
    }
    // Pull: weighted 2x2 average; a coarse pixel with any fully known child counts as known.
    for l in 1..s.levels.len() {
        let (lo, hi) = s.levels.split_at_mut(l);
        let (f, c) = (&lo[l - 1], &mut hi[0]);
        for cy in 0..c.h {
            for cx in 0..c.w {
                let (mut sw, mut sv) = (0.0, 0.0);
                for fy in (2 * cy)..(2 * cy + 2).min(f.h) {
                    for fx in (2 * cx)..(2 * cx + 2).min(f.w) {
                        let j = fy * f.w + fx;
                        sw += f.wt[j];
                        sv += f.wt[j] * f.val[j];
                    }
                }
                let i = cy * c.w + cx;
                c.val[i] = if sw > 0.0 { sv / sw } else { 0.0 };
                c.wt[i] = sw.min(1.0);
            }
        }
    }
    // Push: blend each partly known pixel with the bilinear upsample of the coarser level.
    for l in (0..s.levels.len() - 1).rev() {
        let (lo, hi) = s.levels.split_at_mut(l + 1);
        let (f, c) = (&mut lo[l], &hi[0]);
        for fy in 0..f.h {
            let cyf = ((fy as f64 - 0.5) / 2.0).clamp(0.0, (c.h - 1) as f64);
            let cy0 = cyf.floor() as usize;
            let cy1 = (cy0 + 1).min(c.h - 1);
            let ty = cyf - cy0 as f64;
            for fx in 0..f.w {
                let i = fy * f.w + fx;
                let wt = f.wt[i];
                if wt >= 1.0 {
                    continue;
                }
                let cxf = ((fx as f64 - 0.5) / 2.0).clamp(0.0, (c.w - 1) as f64);
                let cx0 = cxf.floor() as usize;
                let cx1 = (cx0 + 1).min(c.w - 1);
                let tx = cxf - cx0 as f64;
                let a = c.val[cy0 * c.w + cx0] * (1.0 - tx) + c.val[cy0 * c.w + cx1] * tx;
                let b = c.val[cy1 * c.w + cx0] * (1.0 - tx) + c.val[cy1 * c.w + cx1] * tx;
                let up = a * (1.0 - ty) + b * ty;
                f.val[i] = wt * f.val[i] + (1.0 - wt) * up;
            }
        }
    }
    let l0 = &s.levels[0];
    for i in 0..w * h {
        if state[i] == HOLE {
            vals[i] = l0.val[i];
        }
    }
}
