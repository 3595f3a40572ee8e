//! Pixels without depth given to the object around them: short runs between two pixels
//! of one object (step 6) and larger dropouts one object alone encloses (step 7).

use super::find;
use super::records::Acc;
use crate::simd::kernel;

/// Widest run of invalid pixels [`fill_holes`] closes.
const MAX_HOLE: usize = 8;

kernel! {
    /// Gives runs (rows, then columns) of up to [`MAX_HOLE`] pixels without depth to the object
    /// on both ends when both ends are the same object (Kinect shadows and specular dropouts
    /// inside an object's silhouette).
    // Its AVX2 copy runs the row loops 8-16 lanes wide (0.53 -> 0.36 ms on desk_1).
    pub(super) fn fill_holes(
        labels: &mut [u16],
        depth: &[u16],
        w: usize,
        h: usize,
        np: usize,
    ) => fill_holes_body;
}

/// The body of [`fill_holes`], compiled into both of its copies.
#[inline(always)]
fn fill_holes_body(labels: &mut [u16], depth: &[u16], w: usize, h: usize, np: usize) {
    let n = w * h;
    let (labels, depth) = (&mut labels[..n], &depth[..n]);
    let is_obj = |l: u16| l as usize > np;
    for (lrow, drow) in labels.chunks_exact_mut(w).zip(depth.chunks_exact(w)) {
        let mut b = 1;
        while b < w {
            // Sixteen pixels with a depth or a label at a time.
            if b + 16 <= w {
                let (l16, d16) = (&lrow[b..b + 16], &drow[b..b + 16]);
                let holes = l16
                    .iter()
                    .zip(d16)
                    .fold(false, |o, (&l, &d)| o | ((l == 0) & (d == 0)));
                if !holes {
                    b += 16;
                    continue;
                }
            }
            if drow[b] != 0 || lrow[b] != 0 {
                b += 1;
                continue;
            }
            let start = b;
            while b < w && drow[b] == 0 && lrow[b] == 0 {
                b += 1;
            }
            if b < w && b - start <= MAX_HOLE {
                let (l0, l1) = (lrow[start - 1], lrow[b]);
                if l0 == l1 && is_obj(l0) {
                    lrow[start..b].fill(l0);
                }
            }
        }
    }
    // Columns, walked row by row in vector lanes (a walk down each column missed the cache):
    // per column, the length of the run of holes ending in the row above (up to
    // `MAX_HOLE + 1`) and the label above that run. A run from the top row has label 0
    // above it, so it is never filled, as in the row pass.
    let cap = MAX_HOLE as u16 + 1;
    let mut len = vec![0u16; w];
    let mut above = vec![0u16; w];
    let mut fire = vec![0u8; w];
    for v in 0..h {
        let row = v * w;
        let (lrow, drow) = (&labels[row..row + w], &depth[row..row + w]);
        let mut any = 0u8;
        let cols = fire.iter_mut().zip(&len).zip(&above).zip(lrow).zip(drow);
        for ((((f, &k), &a), &l), &d) in cols {
            let hole = (l == 0) & (d == 0);
            *f = u8::from(!hole & (k >= 1) & (k <= MAX_HOLE as u16) & (a == l) & is_obj(l));
            any |= *f;
        }
        if any != 0 {
            for u in 0..w {
                if fire[u] != 0 {
                    let l = labels[row + u];
                    for r in v - len[u] as usize..v {
                        labels[r * w + u] = l;
                    }
                }
            }
        }
        let (lrow, drow) = (&labels[row..row + w], &depth[row..row + w]);
        for (((k, a), &l), &d) in len.iter_mut().zip(above.iter_mut()).zip(lrow).zip(drow) {
            let hole = (l == 0) & (d == 0);
            *k = if hole { (*k + 1).min(cap) } else { 0 };
            *a = if hole { *a } else { l };
        }
    }
}

/// Largest enclosed dropout [`fill_enclosed`] gives to an object, as a fraction of the
/// object's own pixels.
const MAX_ENCLOSED_FRACTION: f64 = 0.5;

kernel! {
    /// Gives each 4-connected region of pixels without depth (and without label) to the object
    /// that alone surrounds it: every labelled or measured 4-neighbour of the region is that
    /// object, the region does not touch the image border, and it is smaller than
    /// [`MAX_ENCLOSED_FRACTION`] of the object. Nothing was measured there, so an enclosed
    /// dropout can only be the object's own surface (or a hole through it, which a depth
    /// sensor cannot tell apart). `acc`: the table's rows (planes, then objects) as summed from
    /// `labels`; the pixels given to an object are added to its row as holes.
    ///
    /// By runs: the regions are the components of the rows' runs of such pixels (runs in
    /// neighbouring rows that share a column are joined). A pixel-by-pixel flood fill of the
    /// regions inside the objects' boxes (an enclosed region lies inside its object's box)
    /// gave the same labels (test `enclosed_runs_equal_the_flood_fill`) in twice the time on
    /// the desk_1 frames, a fifth of whose pixels have no depth.
    // Its AVX2 copy runs the row scans in AVX2 lanes.
    pub(super) fn fill_enclosed(
        labels: &mut [u16],
        depth: &[u16],
        wh: (usize, usize),
        np: usize,
        acc: &mut [Acc],
    ) => fill_enclosed_body;
}

/// The body of [`fill_enclosed`], compiled into both of its copies.
#[inline(always)]
fn fill_enclosed_body(
    labels: &mut [u16],
    depth: &[u16],
    wh: (usize, usize),
    np: usize,
    acc: &mut [Acc],
) {
    let (w, h) = wh;
    let n = w * h;
    let (labels, depth) = (&mut labels[..n], &depth[..n]);
    let hole = |j: usize| depth[j] == 0 && labels[j] == 0;
    // Runs `[v, l, r]` (pixels `l..=r` of row `v`), row by row; `first[v]` is row `v`'s first.
    let mut runs: Vec<[u32; 3]> = Vec::new();
    let mut first: Vec<usize> = Vec::with_capacity(h + 1);
    // Per run, then per region (at its root): whether it can still be enclosed, the lowest
    // and highest label of its labelled or measured neighbours, its pixels.
    let mut ok: Vec<bool> = Vec::new();
    let mut lab: Vec<[u16; 2]> = Vec::new();
    let mut size: Vec<u32> = Vec::new();
    for v in 0..h {
        first.push(runs.len());
        let row = v * w;
        let mut u = 0;
        while u < w {
            if !hole(row + u) {
                u += 1;
                continue;
            }
            let l = u;
            while u < w && hole(row + u) {
                u += 1;
            }
            let r = u - 1;
            let fine = l > 0 && r + 1 < w && v > 0 && v + 1 < h;
            // Left and right of a run lie pixels with a label or a depth (or the border).
            let (mut lo, mut hi) = (u16::MAX, 0u16);
            for j in [l.checked_sub(1), (r + 1 < w).then_some(r + 1)]
                .into_iter()
                .flatten()
            {
                lo = lo.min(labels[row + j]);
                hi = hi.max(labels[row + j]);
            }
            // Above and below: the other regions' pixels are theirs; joined runs share one.
            for nv in [v.wrapping_sub(1), v + 1] {
                if fine && nv < h {
                    let (nl, nd) = (
                        &labels[nv * w + l..=nv * w + r],
                        &depth[nv * w + l..=nv * w + r],
                    );
                    for (&x, &d) in nl.iter().zip(nd) {
                        let other = d != 0 || x != 0;
                        lo = if other && x < lo { x } else { lo };
                        hi = if other && x > hi { x } else { hi };
                    }
                }
            }
            runs.push([v as u32, l as u32, r as u32]);
            ok.push(fine);
            lab.push([lo, hi]);
            size.push((r + 1 - l) as u32);
        }
    }
    first.push(runs.len());
    // Join runs of neighbouring rows that share a column (lower index as the root).
    let mut parent: Vec<u32> = (0..runs.len() as u32).collect();
    for v in 1..h {
        let (mut a, a1) = (first[v - 1], first[v]);
        let (mut b, b1) = (first[v], first[v + 1]);
        while a < a1 && b < b1 {
            let ([_, al, ar], [_, bl, br]) = (runs[a], runs[b]);
            if al <= br && bl <= ar {
                let (ra, rb) = (find(&mut parent, a as u32), find(&mut parent, b as u32));
                if ra != rb {
                    parent[ra.max(rb) as usize] = ra.min(rb);
                }
            }
            // The run ending first overlaps nothing further on in the other row.
            if ar <= br {
                a += 1;
            } else {
                b += 1;
            }
        }
    }
    let root: Vec<u32> = (0..runs.len() as u32)
        .map(|k| find(&mut parent, k))
        .collect();
    for k in 0..runs.len() {
        let r = root[k] as usize;
        if r != k {
            ok[r] &= ok[k];
            lab[r] = [lab[r][0].min(lab[k][0]), lab[r][1].max(lab[k][1])];
            size[r] += size[k];
        }
    }
    // Objects' pixels before any region is given to them.
    let pixels: Vec<u32> = acc.iter().map(|a| a.count + a.holes).collect();
    for (k, &[v, l, r]) in runs.iter().enumerate() {
        let g = root[k] as usize;
        let [o, o2] = lab[g];
        // One owner, an object (label > np >= 0): row `o - 1` of `acc`.
        if !ok[g] || o != o2 || (o as usize) <= np {
            continue;
        }
        let Some(&own) = pixels.get(o as usize - 1) else {
            continue;
        };
        if size[g] as f64 <= MAX_ENCLOSED_FRACTION * own as f64 {
            let row = v as usize * w;
            labels[row + l as usize..=row + r as usize].fill(o);
            if let Some(a) = acc.get_mut(o as usize - 1) {
                a.holes += r + 1 - l;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::components::{neighbours4, pixel_at};
    use super::super::row_runs;
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// [`fill_enclosed`] as it was: sizes and boxes from a scan of the labels, then a
    /// pixel-by-pixel flood fill of the regions inside the boxes.
    fn fill_enclosed_by_flood(labels: &mut [u16], depth: &[u16], w: usize, h: usize, np: usize) {
        let npix = w * h;
        let mut sizes = vec![0u32; u16::MAX as usize + 1];
        let mut boxes = vec![[usize::MAX, usize::MAX, 0, 0]; u16::MAX as usize + 1];
        for (i, &l) in labels.iter().enumerate() {
            let (u, v, l) = (i % w, i / w, l as usize);
            if l > np {
                sizes[l] += 1;
                let b = &mut boxes[l];
                *b = [b[0].min(u), b[1].min(v), b[2].max(u + 1), b[3].max(v + 1)];
            }
        }
        let mut seen = vec![0u8; npix];
        for b in boxes.iter().filter(|b| b[0] < b[2]) {
            for v in b[1]..b[3] {
                seen[v * w + b[0]..v * w + b[2]].fill(1);
            }
        }
        for s0 in 0..npix {
            if depth[s0] != 0 || labels[s0] != 0 || seen[s0] != 1 {
                continue;
            }
            let (mut region, mut stack) = (Vec::new(), vec![pixel_at(s0, w)]);
            seen[s0] = 2;
            let (mut owner, mut ok) = (None, true);
            while let Some([u, v]) = stack.pop() {
                let (u, v) = (u as usize, v as usize);
                region.push(v * w + u);
                ok &= !(u == 0 || v == 0 || u + 1 == w || v + 1 == h);
                for [uj, vj] in neighbours4(u, v, w, h).into_iter().flatten() {
                    let j = vj as usize * w + uj as usize;
                    if depth[j] == 0 && labels[j] == 0 {
                        match seen[j] {
                            0 => ok = false,
                            1 => {
                                seen[j] = 2;
                                stack.push([uj, vj]);
                            }
                            _ => {}
                        }
                        continue;
                    }
                    let l = labels[j];
                    if (l as usize) <= np || owner.is_some_and(|o| o != l) {
                        ok = false;
                    } else {
                        owner = Some(l);
                    }
                }
            }
            if let (true, Some(o)) = (ok, owner)
                && region.len() as f64 <= MAX_ENCLOSED_FRACTION * sizes[o as usize] as f64
            {
                for &i in &region {
                    labels[i] = o;
                }
            }
        }
    }

    /// [`fill_holes`] as it was: the column pass walked down each column.
    fn fill_holes_by_columns(labels: &mut [u16], depth: &[u16], w: usize, h: usize, np: usize) {
        let is_obj = |l: u16| l as usize > np;
        for pass in 0..2 {
            let (outer, inner) = if pass == 0 { (h, w) } else { (w, h) };
            for a in 0..outer {
                let idx = |b: usize| if pass == 0 { a * w + b } else { b * w + a };
                let mut b = 0;
                while b < inner {
                    if depth[idx(b)] != 0 || labels[idx(b)] != 0 || b == 0 {
                        b += 1;
                        continue;
                    }
                    let start = b;
                    while b < inner && depth[idx(b)] == 0 && labels[idx(b)] == 0 {
                        b += 1;
                    }
                    if b < inner && b - start <= MAX_HOLE {
                        let (l0, l1) = (labels[idx(start - 1)], labels[idx(b)]);
                        if l0 == l1 && is_obj(l0) {
                            for c in start..b {
                                labels[idx(c)] = l0;
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn hole_rows_and_columns_equal_the_column_walk() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut filled = 0usize;
        for frame in 0..300 {
            let (w, h) = (rng.random_range(1..70usize), rng.random_range(1..50usize));
            let np = rng.random_range(0..3usize);
            let mut labels = vec![0u16; w * h];
            let mut depth = vec![1000u16; w * h];
            // Objects as blocks, then holes of every length up to past `MAX_HOLE` across
            // rows and columns, and some unlabelled measured pixels.
            for k in 0..rng.random_range(0..5usize) {
                let (u0, v0) = (rng.random_range(0..w), rng.random_range(0..h));
                let (u1, v1) = (rng.random_range(u0..=w), rng.random_range(v0..=h));
                for v in v0..v1 {
                    labels[v * w + u0..v * w + u1].fill((np + 1 + k) as u16);
                }
            }
            for l in labels.iter_mut() {
                if *l == 0 && np > 0 && rng.random_bool(0.2) {
                    *l = rng.random_range(1..=np as u16);
                }
            }
            for _ in 0..rng.random_range(0..20) {
                let (u0, v0) = (rng.random_range(0..w), rng.random_range(0..h));
                let (bw, bh) = (rng.random_range(1..12), rng.random_range(1..12));
                for v in v0..(v0 + bh).min(h) {
                    for u in u0..(u0 + bw).min(w) {
                        labels[v * w + u] = 0;
                        depth[v * w + u] = 0;
                    }
                }
            }
            for i in 0..w * h {
                if rng.random_bool(0.02) {
                    labels[i] = 0;
                }
            }
            let mut expected = labels.clone();
            fill_holes_by_columns(&mut expected, &depth, w, h, np);
            let mut got = labels.clone();
            fill_holes(&mut got, &depth, w, h, np);
            assert_eq!(got, expected, "frame {frame} ({w}x{h})");
            filled += got.iter().zip(&labels).filter(|(a, b)| a != b).count();
        }
        assert!(filled > 1_000, "only {filled} pixels filled");
    }

    /// Random frames of object boxes (with dropouts inside, some reaching out of them or to
    /// the border), plane pixels, measured unlabelled pixels and noise.
    #[test]
    fn enclosed_runs_equal_the_flood_fill() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut filled = 0usize;
        for frame in 0..400 {
            let (w, h) = (rng.random_range(5..70usize), rng.random_range(5..50usize));
            let np = rng.random_range(0..3usize);
            let objects = rng.random_range(1..6usize);
            let mut labels = vec![0u16; w * h];
            let mut depth = vec![1000u16; w * h];
            for l in labels.iter_mut() {
                *l = if np > 0 && rng.random_bool(0.3) {
                    rng.random_range(1..=np as u16)
                } else {
                    0
                };
            }
            for k in 0..objects {
                let (u0, v0) = (rng.random_range(0..w - 4), rng.random_range(0..h - 4));
                let (u1, v1) = (
                    rng.random_range(u0 + 3..=(u0 + 30).min(w)),
                    rng.random_range(v0 + 3..=(v0 + 30).min(h)),
                );
                let o = (np + 1 + k) as u16;
                for v in v0..v1 {
                    labels[v * w + u0..v * w + u1].fill(o);
                }
            }
            // Dropouts: blobs of pixels without depth and label, and single pixels.
            for _ in 0..rng.random_range(1..12) {
                let (u0, v0) = (rng.random_range(0..w), rng.random_range(0..h));
                let (bw, bh) = (rng.random_range(1..9), rng.random_range(1..9));
                for v in v0..(v0 + bh).min(h) {
                    for u in u0..(u0 + bw).min(w) {
                        if rng.random_bool(0.9) {
                            labels[v * w + u] = 0;
                            depth[v * w + u] = 0;
                        }
                    }
                }
            }
            for i in 0..w * h {
                if rng.random_bool(0.03) {
                    labels[i] = 0;
                    depth[i] = if rng.random_bool(0.5) { 0 } else { 900 };
                }
            }
            let mut expected = labels.clone();
            fill_enclosed_by_flood(&mut expected, &depth, w, h, np);
            // The table's rows as the stage sums them: planes, then objects.
            let z: Vec<f32> = depth.iter().map(|&d| d as f32 * 1e-3).collect();
            let ax = vec![0.0f32; w];
            let mut acc: Vec<Acc> = (0..np + objects).map(|_| Acc::new(0)).collect();
            for (v, (lrow, zrow)) in labels.chunks_exact(w).zip(z.chunks_exact(w)).enumerate() {
                for (l, run) in row_runs(lrow) {
                    if let Some(a) = (l as usize).checked_sub(1).and_then(|k| acc.get_mut(k)) {
                        a.add_run::<true>(v, (run.start, run.end - 1), zrow, &ax, 0.0);
                    }
                }
            }
            let before: Vec<u32> = acc.iter().map(|a| a.count + a.holes).collect();
            let mut got = labels.clone();
            fill_enclosed(&mut got, &depth, (w, h), np, &mut acc);
            assert_eq!(got, expected, "frame {frame}");
            // The given pixels are counted as the objects' holes.
            for (k, a) in acc.iter().enumerate() {
                let now = got.iter().filter(|&&l| l as usize == k + 1).count() as u32;
                assert_eq!(a.count + a.holes, now, "frame {frame}, label {}", k + 1);
                filled += (now - before[k]) as usize;
            }
        }
        // The frames exercise the fill, not only the rejections.
        assert!(filled > 1_000, "only {filled} pixels filled");
    }
}
