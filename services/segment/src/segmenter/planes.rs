//! Step 2: the planes (floor, table, walls), largest first, fitted to the downsampled
//! cloud; narrow fits (an object's face) are set aside.

use super::Segmenter;
use crate::support::PlaneExtent;
use crate::{Cloud, PlaneFit, SegmentConfig, SegmentError, fit_plane};
use depthflow_contract::{FrameHeader, MAX_SEGMENTS};
use rand_chacha::ChaCha8Rng;

impl Segmenter {
    /// Step 2: up to `max_planes` planes fitted to the downsampled cloud (`self.cloud`, of
    /// `total` points), largest first, with their extents when `support_on` (else default
    /// extents); their fits' iterations and areas go to the stats in the same order.
    pub(super) fn find_planes(
        &mut self,
        frame: &FrameHeader,
        cfg: &SegmentConfig,
        support_on: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<(Vec<[f64; 4]>, Vec<PlaneExtent>), SegmentError> {
        let total = self.cloud.len();
        let params = cfg.fit_params();
        let s2 = (cfg.downsample * cfg.downsample) as f64;
        let pix_area = s2 / (frame.fx * frame.fy);
        let mut planes: Vec<[f64; 4]> = Vec::new();
        // Inliers of each plane in `planes`.
        let mut sizes: Vec<usize> = Vec::new();
        // Extent of each plane in `planes` (for the support test).
        let mut extents: Vec<PlaneExtent> = Vec::new();
        std::mem::swap(&mut self.rest, &mut self.cloud);
        // Up to `max_planes` fits, until one is too small. A narrow fit (an object's face) is
        // set aside (its inliers leave the fitting cloud) and the search goes on. Going on
        // past a small fit too cost the desk_1 scenes 5 of 34 soda cans (the extra planes'
        // objects merged into neighbours). The Washington frames' IoU does not depend on the
        // RNG seed (0.877-0.883 at seeds 1-6; 0.876-0.878 at seeds 1-8 with the plain MMLESAC
        // bound) since the planes are ordered by size below and merged parts keep their whole
        // footprints (`merge_overlapping`).
        let max_planes = cfg.max_planes.min(MAX_SEGMENTS);
        for _ in 0..max_planes {
            if self.rest.len() < 3 {
                break;
            }
            let fit: PlaneFit = match fit_plane(&self.rest, cfg.method, &params, rng) {
                Ok(f) => f,
                Err(SegmentError::Degenerate { .. }) | Err(SegmentError::TooFewPoints(_)) => {
                    break;
                }
                Err(e) => return Err(e),
            };
            let n_in = fit.inliers.len();
            let area = plane_area(&self.rest, &fit, pix_area);
            let big = n_in >= cfg.min_plane_points
                && n_in as f64 >= cfg.min_plane_fraction * total as f64
                && area >= cfg.min_plane_area_m2;
            if !big {
                break;
            }
            // A narrow plane parallel to the largest so far (normally the table or floor) is
            // a support (a turntable, a shelf) that objects stand on and stays a plane.
            let n = fit.coeffs;
            let support = largest(&sizes).is_some_and(|k| {
                let p = planes[k];
                (p[0] * n[0] + p[1] * n[1] + p[2] * n[2]).abs() >= SUPPORT_MIN_COS
            });
            let mut pieces = None;
            let mut pieces_of = |fit: &PlaneFit| -> Vec<Vec<u32>> {
                pieces
                    .get_or_insert_with(|| {
                        inlier_pieces(&self.rest, fit, frame.width as usize, cfg.downsample)
                    })
                    .clone()
            };
            let wide =
                support || plane_span(&self.rest, &fit, &pieces_of(&fit)) >= cfg.min_plane_span_m;
            if wide {
                self.stats.plane_iterations.push(fit.iterations);
                self.stats.plane_areas_m2.push(area);
                planes.push(fit.coeffs);
                sizes.push(n_in);
                extents.push(if support_on {
                    PlaneExtent::of(&self.rest, &fit, &pieces_of(&fit))
                } else {
                    PlaneExtent::default()
                });
            } else {
                self.stats.narrow_planes += 1;
            }
            self.keep.clear();
            self.keep.resize(self.rest.len(), true);
            for &i in &fit.inliers {
                self.keep[i as usize] = false;
            }
            self.rest.retain_into(&self.keep, &mut self.cloud);
            std::mem::swap(&mut self.rest, &mut self.cloud);
        }
        // Largest first (stable): the first plane is the dominant one (the table objects
        // stand on) for the steps below. The search usually finds the largest plane first,
        // but not always: once its validities settle on a smaller plane, MMLESAC's priors
        // hold it there (seen at other RNG seeds on the Washington frames: a 41k-pixel plane
        // came before the 79k-pixel table, and a bowl merged with its neighbour).
        let mut order: Vec<usize> = (0..planes.len()).collect();
        order.sort_by_key(|&k| std::cmp::Reverse(sizes[k]));
        let planes: Vec<[f64; 4]> = order.iter().map(|&k| planes[k]).collect();
        let extents: Vec<PlaneExtent> = order.iter().map(|&k| extents[k].clone()).collect();
        let st = &mut self.stats;
        st.plane_iterations = order.iter().map(|&k| st.plane_iterations[k]).collect();
        st.plane_areas_m2 = order.iter().map(|&k| st.plane_areas_m2[k]).collect();
        Ok((planes, extents))
    }
}

/// A plane within 30 degrees of parallel to the first plane counts as a support surface.
const SUPPORT_MIN_COS: f64 = 0.866;

/// Area (m^2) of a plane's inliers: each point stands for `s^2` pixels of `z^2/(fx fy)` m^2
/// seen at the angle between its ray and the normal.
fn plane_area(cloud: &Cloud, fit: &PlaneFit, pix_area: f64) -> f64 {
    let n = fit.coeffs;
    fit.inliers
        .iter()
        .map(|&i| {
            let p = cloud.point(i as usize);
            let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
            let r = (x * x + y * y + z * z).sqrt();
            let cos = ((n[0] * x + n[1] * y + n[2] * z) / r).abs().max(0.1);
            z * z * pix_area / cos
        })
        .sum()
}

/// The connected pieces of a plane's inliers (4-connected on the `s`-pixel block grid the
/// cloud was sampled on), as inlier indices, largest first (the first found on ties). The
/// band of a plane also catches coplanar strips of other surfaces (a shelf's edge, a line
/// across a wall, the bottom rows of a box standing past a table's edge); those touch
/// neither the plane's surface nor each other.
fn inlier_pieces(cloud: &Cloud, fit: &PlaneFit, width: usize, s: usize) -> Vec<Vec<u32>> {
    let s = s.max(1);
    let gw = width.div_ceil(s);
    // Each inlier's grid cell, computed once (two 32-bit integer divisions each: the
    // pixel indices and sizes fit, and a 64-bit division takes up to twice as long).
    let (w32, s32) = (
        width.min(u32::MAX as usize) as u32,
        s.min(u32::MAX as usize) as u32,
    );
    let cells: Vec<usize> = fit
        .inliers
        .iter()
        .map(|&i| {
            let p = cloud.pixel[i as usize];
            let (row, col) = (p / w32.max(1), p % w32.max(1));
            (row / s32) as usize * gw + (col / s32) as usize
        })
        .collect();
    // Inlier index per grid cell (`u32::MAX`: none).
    let gh = cells.iter().map(|&c| c / gw + 1).max().unwrap_or(0);
    let mut grid = vec![u32::MAX; gw * gh];
    for (&i, &c) in fit.inliers.iter().zip(&cells) {
        grid[c] = i;
    }
    let mut take = |c: usize| match grid.get_mut(c) {
        Some(g) if *g != u32::MAX => Some(std::mem::replace(g, u32::MAX)),
        _ => None,
    };
    let mut pieces: Vec<Vec<u32>> = Vec::new();
    // Cells with the inlier taken from them (the cell of inlier `grid[c]` is `c`).
    let mut stack: Vec<(usize, u32)> = Vec::new();
    for &c0 in &cells {
        let Some(first) = take(c0) else {
            continue;
        };
        let mut piece = Vec::new();
        stack.push((c0, first));
        while let Some((c, j)) = stack.pop() {
            piece.push(j);
            let (cx, cy) = (c % gw, c / gw);
            let mut visit = |n: usize| {
                if let Some(k) = take(n) {
                    stack.push((n, k));
                }
            };
            if cx > 0 {
                visit(c - 1);
            }
            if cx + 1 < gw {
                visit(c + 1);
            }
            if cy > 0 {
                visit(c - gw);
            }
            visit(c + gw);
        }
        pieces.push(piece);
    }
    // Stable: the first found of equal pieces stays first.
    pieces.sort_by_key(|p| std::cmp::Reverse(p.len()));
    pieces
}

/// How far a plane reaches along the longer of two in-plane axes (m): the larger 5th-to-
/// 95th percentile range of the coordinates of its largest connected piece of inliers
/// ([`inlier_pieces`]).
fn plane_span(cloud: &Cloud, fit: &PlaneFit, pieces: &[Vec<u32>]) -> f64 {
    let empty = Vec::new();
    let best = pieces.first().unwrap_or(&empty);
    let [e1, e2] = in_plane_axes([fit.coeffs[0], fit.coeffs[1], fit.coeffs[2]]);
    let range = |e: [f64; 3]| {
        let mut c: Vec<f64> = best
            .iter()
            .map(|&i| {
                let p = cloud.point(i as usize);
                e[0] * p[0] as f64 + e[1] * p[1] as f64 + e[2] * p[2] as f64
            })
            .collect();
        if c.len() < 2 {
            return 0.0;
        }
        let (lo, hi) = (c.len() / 20, c.len() - 1 - c.len() / 20);
        let a = *c.select_nth_unstable_by(lo, f64::total_cmp).1;
        let b = *c.select_nth_unstable_by(hi, f64::total_cmp).1;
        b - a
    };
    range(e1).max(range(e2))
}

/// Two orthonormal axes in the plane with unit normal `n`: the camera x axis with its normal
/// part removed (the y axis when `n` is nearly x), and `n x e1`.
pub(crate) fn in_plane_axes(n: [f64; 3]) -> [[f64; 3]; 2] {
    let mut e1 = [1.0 - n[0] * n[0], -n[0] * n[1], -n[0] * n[2]];
    if (e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]).sqrt() < 1e-3 {
        e1 = [-n[1] * n[0], 1.0 - n[1] * n[1], -n[1] * n[2]];
    }
    let l1 = (e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
        .sqrt()
        .max(1e-12);
    let e1 = [e1[0] / l1, e1[1] / l1, e1[2] / l1];
    let e2 = [
        n[1] * e1[2] - n[2] * e1[1],
        n[2] * e1[0] - n[0] * e1[2],
        n[0] * e1[1] - n[1] * e1[0],
    ];
    [e1, e2]
}

/// Index of the largest of `sizes` (the first of equals), `None` if empty.
fn largest(sizes: &[usize]) -> Option<usize> {
    (0..sizes.len()).rev().max_by_key(|&k| sizes[k])
}
