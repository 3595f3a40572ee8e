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

/// Largest fill radius (px): squared distances are kept in i16.
pub(crate) const MAX_FILL_RADIUS: usize = 127;

/// Pixel state after filling.
pub(crate) const HOLE: u8 = 0;
pub(crate) const VALID: u8 = 1;
pub(crate) const FILLED: u8 = 2;

/// Reusable buffers for one frame size (no allocation per frame once warm).
#[derive(Default)]
pub(crate) struct FillScratch {
    /// Column of the nearest valid pixel in the same row (`u32::MAX` = none).
    col_near: Vec<u32>,
    /// Index of the nearest valid pixel (`u32::MAX` = none, i.e. no valid pixel at all).
    pub(crate) near: Vec<u32>,
    /// Squared distance to `near`.
    pub(crate) d2: Vec<u64>,
    gx: Vec<u32>,
    g2: Vec<i16>,
    best: Vec<i16>,
    best_row: Vec<u16>,
    runs: Vec<(usize, usize)>,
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
    nearest_valid(w, h, input, max_iter, s);
    let r2 = u64::from(max_iter) * u64::from(max_iter);
    // Placeholder for every hole first; fillable ones are overwritten below. (Push-pull
    // writes every hole itself.)
    if method != HoleFill::PushPull {
        for i in 0..n {
            if state[i] == HOLE {
                vals[i] = f64::from(input[s.near[i] as usize]);
            }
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

/// Nearest valid pixel of every pixel within Euclidean distance `r` (exact: `d2` and `near`),
/// separably: per row the horizontal distance to the nearest valid pixel (capped at `r + 1`),
/// then per pixel the minimum of `gx(y + dy)^2 + dy^2` over the `2r + 1` rows around it.
/// The row-major loops vectorise and keep the rows they touch in cache; a full distance
/// transform was most of the stage's time on VGA frames. Pixels farther than `r`
/// (unfillable) get `d2 = u64::MAX` and, in `near`, a valid pixel of their row (the nearer
/// of left and right) or, in a row with none, the `near` of the closest row above or below:
/// only a placeholder for the FFT, so it need not be the Euclidean nearest. Requires at least
/// one valid pixel.
fn nearest_valid(w: usize, h: usize, input: &[u16], r: u32, s: &mut FillScratch) {
    const NONE: u32 = u32::MAX;
    let n = w * h;
    // Distances beyond `cap` are all "too far"; u32 arithmetic cannot overflow below it.
    // i16 squared distances (8 SIMD lanes): the radius is capped at MAX_FILL_RADIUS.
    let r = (r as usize).min(w.max(h)).min(MAX_FILL_RADIUS);
    let cap = r as u32 + 1;
    s.col_near.resize(n, NONE); // column of the nearest valid pixel in the row
    s.gx.resize(n, cap); // its horizontal distance, capped
    s.g2.resize(n, 0);
    s.best.resize(n, 0);
    s.best_row.resize(n, 0);
    s.near.resize(n, NONE);
    s.d2.resize(n, u64::MAX);
    for ((row, col), gx) in input
        .chunks_exact(w)
        .zip(s.col_near.chunks_exact_mut(w))
        .zip(s.gx.chunks_exact_mut(w))
    {
        let mut l = NONE;
        for (x, ((&d, c), g)) in row
            .iter()
            .zip(col.iter_mut())
            .zip(gx.iter_mut())
            .enumerate()
        {
            if d != 0 {
                l = x as u32;
            }
            *c = l;
            *g = if l == NONE {
                cap
            } else {
                (x as u32 - l).min(cap)
            };
        }
        let mut rt = NONE;
        for (x, ((&d, c), g)) in row
            .iter()
            .zip(col.iter_mut())
            .zip(gx.iter_mut())
            .enumerate()
            .rev()
        {
            if d != 0 {
                rt = x as u32;
            }
            if rt != NONE && (*c == NONE || rt - (x as u32) < x as u32 - *c) {
                *g = (rt - x as u32).min(cap);
                *c = rt;
            }
        }
    }
    // Squared horizontal distances; "too far" stays too far after adding any dy^2 <= r^2.
    let far = (cap * cap) as i16;
    for (o, &g) in s.g2.iter_mut().zip(&s.gx) {
        *o = if g >= cap { far } else { (g * g) as i16 };
    }
    for y in 0..h {
        let (best, best_row) = (
            &mut s.best[y * w..(y + 1) * w],
            &mut s.best_row[y * w..(y + 1) * w],
        );
        best.copy_from_slice(&s.g2[y * w..(y + 1) * w]);
        best_row.fill(y as u16);
        // Only holes can improve: work on the row's runs of invalid pixels.
        s.runs.clear();
        let row = &input[y * w..(y + 1) * w];
        let mut x = 0;
        while x < w {
            if row[x] != 0 {
                x += 1;
                continue;
            }
            let start = x;
            while x < w && row[x] == 0 {
                x += 1;
            }
            s.runs.push((start, x));
        }
        for dy in 1..=r {
            let dy2 = (dy * dy) as i16;
            // Runs none of whose pixels can improve any more are done.
            s.runs.retain(|&(a, b)| best[a..b].iter().any(|&v| v > dy2));
            if s.runs.is_empty() {
                break;
            }
            for yy in [y.checked_sub(dy), Some(y + dy).filter(|&v| v < h)]
                .into_iter()
                .flatten()
            {
                let g2 = &s.g2[yy * w..(yy + 1) * w];
                let yy = yy as u16;
                for &(a, b) in &s.runs {
                    // Branch-free so that it vectorises.
                    for ((b, br), &g) in best[a..b]
                        .iter_mut()
                        .zip(best_row[a..b].iter_mut())
                        .zip(&g2[a..b])
                    {
                        let c = g + dy2;
                        let less = c < *b;
                        *b = (*b).min(c);
                        *br = if less { yy } else { *br };
                    }
                }
            }
        }
    }
    let r2 = (r * r) as i16;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if s.best[i] <= r2 {
                let yy = s.best_row[i] as usize;
                s.d2[i] = s.best[i] as u64;
                s.near[i] = (yy * w) as u32 + s.col_near[yy * w + x];
            } else {
                s.d2[i] = u64::MAX;
                let c = s.col_near[i];
                s.near[i] = if c == NONE { NONE } else { (y * w) as u32 + c };
            }
        }
    }
    // Rows without any valid pixel: placeholders from the nearest row that has one (down,
    // then up for the rows above the first such row).
    for y in 1..h {
        for x in 0..w {
            if s.near[y * w + x] == NONE {
                s.near[y * w + x] = s.near[(y - 1) * w + x];
            }
        }
    }
    for y in (0..h.saturating_sub(1)).rev() {
        for x in 0..w {
            if s.near[y * w + x] == NONE {
                s.near[y * w + x] = s.near[(y + 1) * w + x];
            }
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
    // (Rows and columns of an odd-sized level's last coarse pixel have one child.)
    for l in 1..s.levels.len() {
        let (lo, hi) = s.levels.split_at_mut(l);
        let (f, c) = (&lo[l - 1], &mut hi[0]);
        for cy in 0..c.h {
            let r0 = 2 * cy * f.w;
            let r1 = if 2 * cy + 1 < f.h { r0 + f.w } else { r0 };
            let two_rows = r1 != r0;
            for cx in 0..c.w {
                let x0 = 2 * cx;
                let x1 = if x0 + 1 < f.w { x0 + 1 } else { x0 };
                let mut idx = [r0 + x0, r0 + x1, r1 + x0, r1 + x1];
                let k = match (x1 != x0, two_rows) {
                    (true, true) => 4,
                    (true, false) => 2,
                    (false, true) => {
                        idx[1] = r1 + x0;
                        2
                    }
                    (false, false) => 1,
                };
                let (mut sw, mut sv) = (0.0, 0.0);
                for &j in &idx[..k] {
                    sw += f.wt[j];
                    sv += f.wt[j] * f.val[j];
                }
                let i = cy * c.w + cx;
                c.val[i] = if sw > 0.0 { sv / sw } else { 0.0 };
                c.wt[i] = sw.min(1.0);
            }
        }
    }
    // Push: blend each partly known pixel with the bilinear upsample of the coarser level.
    // Fine coordinate f maps to coarse (f - 0.5) / 2: the same two taps and weight for every
    // row (column) of a level, so they are tabulated once per level.
    let taps = |n_fine: usize, n_coarse: usize, out: &mut Vec<(usize, usize, f64)>| {
        out.clear();
        for f in 0..n_fine {
            let cf = ((f as f64 - 0.5) / 2.0).clamp(0.0, (n_coarse - 1) as f64);
            let c0 = cf.floor() as usize;
            out.push((c0, (c0 + 1).min(n_coarse - 1), cf - c0 as f64));
        }
    };
    let (mut tx_tab, mut ty_tab) = (Vec::new(), Vec::new());
    for l in (0..s.levels.len() - 1).rev() {
        let (lo, hi) = s.levels.split_at_mut(l + 1);
        let (f, c) = (&mut lo[l], &hi[0]);
        taps(f.w, c.w, &mut tx_tab);
        taps(f.h, c.h, &mut ty_tab);
        for (fy, &(cy0, cy1, ty)) in ty_tab.iter().enumerate() {
            let (c0, c1) = (&c.val[cy0 * c.w..][..c.w], &c.val[cy1 * c.w..][..c.w]);
            let frow = fy * f.w;
            for (fx, &(cx0, cx1, tx)) in tx_tab.iter().enumerate() {
                let i = frow + fx;
                let wt = f.wt[i];
                if wt >= 1.0 {
                    continue;
                }
                let a = c0[cx0] * (1.0 - tx) + c0[cx1] * tx;
                let b = c1[cx0] * (1.0 - tx) + c1[cx1] * tx;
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
