//! Support reasoning: which object segments rest on something, as objects do.
//!
//! A deviation from the paper, whose segmentation names every cluster left after the planes
//! are peeled off. On real cluttered scenes that names window blinds, what lies behind a
//! window, the edge of the desk and things under it (Scenes v1 desk_1: 8.3 false named
//! detections per frame, nearly all at score 1.00). An object rests on a near-horizontal
//! surface: its lowest points touch a fitted plane whose normal is close to gravity, its
//! footprint lies on that plane's extent (not on the plane's infinite band), it rises above
//! the plane by an object's height, and it lies in the working volume. Segments that fail
//! are kept in the table as structure ([`SEGMENT_STRUCTURE`] with a reason) and are never
//! described or classified.

use crate::{Cloud, PlaneFit, SegmentConfig};
use depthflow_contract::{
    REASON_FLAT, REASON_NO_SUPPORT, REASON_NONE, REASON_OFF_SURFACE, REASON_OUT_OF_RANGE,
    REASON_TOO_LARGE, REASON_UNDER_SURFACE,
};

/// Whether the segment stage applies the support test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SupportMode {
    /// Object segments that fail the test become structure.
    #[default]
    Required,
    /// Every segment left after the planes is an object (the paper's segmentation).
    Off,
}

/// Width (m) of the strips along a plane's first in-plane axis in which its extent is
/// sampled: each strip adds its inliers' two extremes along the second axis to the hull.
const HULL_STRIP_M: f64 = 0.01;

/// A connected piece of a plane's inliers is part of its extent when its hull covers at
/// least this area (m^2): a second table at the same height does, the thin strip of a
/// box's bottom rows that the plane's band catches past the table's edge (a few cm deep)
/// does not. A share of the largest piece is no rule: a laptop cuts the desk behind it into
/// pieces a twentieth of the front one's size, and the mugs there stand on them.
const PIECE_MIN_AREA_M2: f64 = 0.01;

/// Pieces of fewer inliers than this are not hulled (they cannot cover the area above at
/// the cloud's sampling).
const PIECE_MIN_POINTS: usize = 8;

/// The extent of a fitted plane: the convex hulls, in two in-plane axes, of its sizeable
/// connected pieces of inliers. Hulls rather than occupancy grids because the objects
/// standing on a table hide the table under and behind them, and a hull covers those holes.
#[derive(Debug, Clone, Default)]
pub(crate) struct PlaneExtent {
    axes: [[f64; 3]; 2],
    /// Each counter-clockwise; none: no extent known (every point is inside).
    hulls: Vec<Vec<[f64; 2]>>,
}

impl PlaneExtent {
    /// The hulls of `fit`'s inlier `pieces` (indices into `cloud`, largest first), in
    /// O(inliers).
    pub(crate) fn of(cloud: &Cloud, fit: &PlaneFit, pieces: &[Vec<u32>]) -> PlaneExtent {
        let n = [fit.coeffs[0], fit.coeffs[1], fit.coeffs[2]];
        let axes = crate::segmenter::in_plane_axes(n);
        let hulls = pieces
            .iter()
            .filter(|p| p.len() >= PIECE_MIN_POINTS)
            .map(|p| hull_of(cloud, p, axes))
            .filter(|h| h.len() >= 3 && polygon_area(h) >= PIECE_MIN_AREA_M2)
            .collect();
        PlaneExtent { axes, hulls }
    }

    /// How far inside the extent the point `p` (camera frame) projects onto the plane: for
    /// the hull it lies deepest in, the least distance to an edge's line, negative outside;
    /// infinite when the extent is unknown.
    pub(crate) fn inside_by(&self, p: [f32; 3]) -> f64 {
        if self.hulls.is_empty() {
            return f64::INFINITY;
        }
        let p = p.map(f64::from);
        let d = |e: [f64; 3]| e[0] * p[0] + e[1] * p[1] + e[2] * p[2];
        let q = [d(self.axes[0]), d(self.axes[1])];
        self.hulls
            .iter()
            .map(|hull| {
                let mut least = f64::INFINITY;
                for (k, a) in hull.iter().enumerate() {
                    let b = hull[(k + 1) % hull.len()];
                    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                    let len = (ex * ex + ey * ey).sqrt();
                    if len > 0.0 {
                        least = least.min((ex * (q[1] - a[1]) - ey * (q[0] - a[0])) / len);
                    }
                }
                least
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// The convex hull of some of a cloud's points in the plane axes `axes`: the extremes along
/// the second axis in each strip of [`HULL_STRIP_M`] along the first, then their hull.
fn hull_of(cloud: &Cloud, points: &[u32], axes: [[f64; 3]; 2]) -> Vec<[f64; 2]> {
    let uv = |i: u32| {
        let p = cloud.point(i as usize).map(f64::from);
        let d = |e: [f64; 3]| e[0] * p[0] + e[1] * p[1] + e[2] * p[2];
        [d(axes[0]), d(axes[1])]
    };
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &i in points {
        let u = uv(i)[0];
        lo = lo.min(u);
        hi = hi.max(u);
    }
    if !(hi - lo).is_finite() {
        return Vec::new();
    }
    let strips = (((hi - lo) / HULL_STRIP_M) as usize + 1).min(1 << 16);
    let mut ends = vec![[f64::INFINITY, f64::NEG_INFINITY]; strips];
    for &i in points {
        let [u, v] = uv(i);
        let s = (((u - lo) / HULL_STRIP_M) as usize).min(strips - 1);
        ends[s][0] = ends[s][0].min(v);
        ends[s][1] = ends[s][1].max(v);
    }
    let mut pts: Vec<[f64; 2]> = Vec::with_capacity(2 * strips);
    for (s, e) in ends.iter().enumerate() {
        if e[0] <= e[1] {
            let u = lo + (s as f64 + 0.5) * HULL_STRIP_M;
            pts.push([u, e[0]]);
            if e[1] > e[0] {
                pts.push([u, e[1]]);
            }
        }
    }
    convex_hull(pts)
}

/// Area of a simple polygon (shoelace).
fn polygon_area(p: &[[f64; 2]]) -> f64 {
    let mut a = 0.0;
    for (k, q) in p.iter().enumerate() {
        let r = p[(k + 1) % p.len()];
        a += q[0] * r[1] - r[0] * q[1];
    }
    0.5 * a.abs()
}

/// Andrew's monotone chain; counter-clockwise, without collinear points.
fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(pts.len() + 1);
    for &p in &pts {
        while hull.len() >= 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    let lower = hull.len() + 1;
    for &p in pts.iter().rev().skip(1) {
        while hull.len() >= lower && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    hull.pop();
    hull
}

/// The gravity estimate and which planes are supports.
#[derive(Debug, Clone, Default)]
pub(crate) struct Supports {
    /// Per plane: near-horizontal (a possible support).
    pub(crate) horizontal: Vec<bool>,
    pub(crate) extents: Vec<PlaneExtent>,
}

impl Supports {
    /// `planes` largest first (unit normals towards the camera). Gravity's "up" is the
    /// normal of the largest plane within `support_up_prior_deg` of the configured camera-
    /// frame up direction; planes within `support_max_tilt_deg` of it are supports. With no
    /// such plane nothing is a support.
    pub(crate) fn new(planes: &[[f32; 4]], extents: Vec<PlaneExtent>, cfg: &SegmentConfig) -> Self {
        let up = normalise(cfg.support_up);
        let angle = |a: [f64; 3], b: [f64; 3]| {
            (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        };
        let normal = |p: &[f32; 4]| [p[0] as f64, p[1] as f64, p[2] as f64];
        let gravity = planes
            .iter()
            .map(normal)
            .find(|&n| angle(n, up) <= cfg.support_up_prior_deg);
        let horizontal = planes
            .iter()
            .map(|p| gravity.is_some_and(|g| angle(normal(p), g) <= cfg.support_max_tilt_deg))
            .collect();
        Supports {
            horizontal,
            extents,
        }
    }
}

fn normalise(v: [f64; 3]) -> [f64; 3] {
    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if l > 0.0 && l.is_finite() {
        v.map(|x| x / l)
    } else {
        [0.0, -1.0, 0.0]
    }
}

/// What the support test knows of one object segment.
pub(crate) struct Candidate<'a> {
    /// Mean of its points (camera frame, m).
    pub(crate) centroid: [f32; 3],
    /// Size of its points' axis-aligned box (m).
    pub(crate) extent: [f32; 3],
    /// Per plane: its highest signed height above the plane.
    pub(crate) max_h: &'a [f32],
    /// Its supporting plane (1-based; 0 none), chosen among the horizontal planes.
    pub(crate) support: u32,
}

/// Whether a segment's box is longer than an object's on some side (applied with support
/// reasoning off too: such a segment was never described).
pub(crate) fn too_large(extent: [f32; 3], cfg: &SegmentConfig) -> bool {
    extent.iter().any(|&e| e as f64 > cfg.max_object_extent_m)
}

/// The structure reason of a segment (`REASON_NONE`: an object).
pub(crate) fn judge(c: &Candidate, planes: &[[f32; 4]], s: &Supports, cfg: &SegmentConfig) -> u8 {
    let range = c.centroid.iter().map(|v| v * v).sum::<f32>().sqrt() as f64;
    if range < cfg.volume_min_range_m || range > cfg.volume_max_range_m {
        return REASON_OUT_OF_RANGE;
    }
    if too_large(c.extent, cfg) {
        return REASON_TOO_LARGE;
    }
    let Some(k) = (c.support as usize).checked_sub(1) else {
        return REASON_NO_SUPPORT;
    };
    let top = c.max_h.get(k).copied().unwrap_or(0.0) as f64;
    if top > cfg.support_max_height_m {
        return REASON_TOO_LARGE;
    }
    if top < cfg.support_min_height_m {
        return REASON_FLAT;
    }
    if s.extents
        .get(k)
        .is_some_and(|e| e.inside_by(c.centroid) < -cfg.support_extent_margin_m)
    {
        return REASON_OFF_SURFACE;
    }
    // Under another support surface: a near-horizontal plane at least
    // `support_under_gap_m` above the support at the object's centroid (another table, a
    // shelf; a plane tilted a few degrees across the support is none), the object wholly
    // below it and over its extent.
    let at =
        |p: &[f32; 4]| p[0] * c.centroid[0] + p[1] * c.centroid[1] + p[2] * c.centroid[2] + p[3];
    let above_support = planes.get(k).map_or(0.0, at) as f64;
    let under = planes.iter().enumerate().any(|(j, p)| {
        j != k
            && s.horizontal.get(j) == Some(&true)
            && c.max_h.get(j).is_some_and(|&h| h < 0.0)
            && above_support - at(p) as f64 >= cfg.support_under_gap_m
            && s.extents
                .get(j)
                .is_some_and(|e| e.inside_by(c.centroid) >= 0.0)
    });
    if under && cfg.support_reject_under {
        return REASON_UNDER_SURFACE;
    }
    REASON_NONE
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_a_square_and_inside_distances() {
        let mut pts = Vec::new();
        for i in 0..=10 {
            for j in 0..=10 {
                pts.push([i as f64 * 0.1, j as f64 * 0.1]);
            }
        }
        let h = convex_hull(pts);
        assert_eq!(h.len(), 4, "{h:?}");
        assert!((polygon_area(&h) - 1.0).abs() < 1e-9);
        let two = PlaneExtent {
            axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            hulls: vec![h.clone(), h.iter().map(|p| [p[0] + 3.0, p[1]]).collect()],
        };
        // Inside the second square, 0.5 from its edges; between the two, outside both.
        assert!((two.inside_by([3.5, 0.5, 0.0]) - 0.5).abs() < 1e-6);
        assert!(two.inside_by([2.0, 0.5, 0.0]) < -0.9);
        let e = PlaneExtent {
            axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            hulls: vec![h],
        };
        assert!((e.inside_by([0.5, 0.5, 7.0]) - 0.5).abs() < 1e-9);
        // (the point comes in as f32)
        assert!((e.inside_by([0.1, 0.5, 0.0]) - 0.1).abs() < 1e-6);
        assert!((e.inside_by([-0.2, 0.5, 0.0]) + 0.2).abs() < 1e-6);
        assert!(e.inside_by([1.3, 1.3, 0.0]) < -0.29);
        let none = PlaneExtent::default();
        assert_eq!(none.inside_by([9.0, 9.0, 9.0]), f64::INFINITY);
    }

    /// A floor 1.2 m below the camera and a table 0.5 m below it (camera frame, y down),
    /// both horizontal, the table's extent x in [-1, 1], z in [0, 3].
    fn room() -> (Vec<[f32; 4]>, Supports, SegmentConfig) {
        let cfg = SegmentConfig::default();
        let planes = vec![[0.0, -1.0, 0.0, 0.5], [0.0, -1.0, 0.0, 1.2]];
        let square = |x: f64, z: [f64; 2]| PlaneExtent {
            axes: crate::segmenter::in_plane_axes([0.0, -1.0, 0.0]),
            hulls: vec![convex_hull(vec![
                [-x, z[0]],
                [x, z[0]],
                [x, z[1]],
                [-x, z[1]],
            ])],
        };
        let s = Supports::new(
            &planes,
            vec![square(1.0, [0.0, 3.0]), square(4.0, [0.0, 4.0])],
            &cfg,
        );
        (planes, s, cfg)
    }

    fn judged(centroid: [f32; 3], extent: [f32; 3], max_h: [f32; 2], support: u32) -> u8 {
        let (planes, s, cfg) = room();
        let c = Candidate {
            centroid,
            extent,
            max_h: &max_h,
            support,
        };
        judge(&c, &planes, &s, &cfg)
    }

    #[test]
    fn each_reason() {
        let (_, s, _) = room();
        assert_eq!(s.horizontal, vec![true, true]);
        // A mug on the table (heights above table, floor).
        assert_eq!(
            judged([0.0, 0.45, 1.5], [0.08, 0.1, 0.08], [0.1, 0.8], 1),
            REASON_NONE
        );
        // Nothing under it.
        assert_eq!(
            judged([0.0, 0.3, 1.5], [0.08, 0.1, 0.08], [0.3, 1.0], 0),
            REASON_NO_SUPPORT
        );
        // Paper: 3 mm high.
        assert_eq!(
            judged([0.0, 0.498, 1.5], [0.2, 0.003, 0.3], [0.003, 0.703], 1),
            REASON_FLAT
        );
        // A monitor 0.7 m tall, and a 0.9 m long board.
        assert_eq!(
            judged([0.0, 0.15, 1.5], [0.5, 0.7, 0.1], [0.7, 1.4], 1),
            REASON_TOO_LARGE
        );
        assert_eq!(
            judged([0.0, 0.45, 1.5], [0.9, 0.1, 0.1], [0.1, 0.8], 1),
            REASON_TOO_LARGE
        );
        // Past the table's edge at its height (x = 1.3 is 0.3 m outside).
        assert_eq!(
            judged([1.3, 0.45, 1.5], [0.08, 0.1, 0.08], [0.1, 0.8], 1),
            REASON_OFF_SURFACE
        );
        // ...and just inside the margin.
        assert_eq!(
            judged([1.04, 0.45, 1.5], [0.08, 0.1, 0.08], [0.1, 0.8], 1),
            REASON_NONE
        );
        // A box on the floor under the table.
        assert_eq!(
            judged([0.0, 1.1, 1.5], [0.2, 0.2, 0.2], [-0.5, 0.2], 2),
            REASON_UNDER_SURFACE
        );
        // ...and beside it (outside the table's extent).
        assert_eq!(
            judged([2.0, 1.1, 1.5], [0.2, 0.2, 0.2], [-0.5, 0.2], 2),
            REASON_NONE
        );
        // Beyond the working volume.
        assert_eq!(
            judged([0.0, 0.45, 3.6], [0.08, 0.1, 0.08], [0.1, 0.8], 1),
            REASON_OUT_OF_RANGE
        );
    }

    #[test]
    fn gravity_comes_from_the_largest_plane_near_the_camera_up() {
        let cfg = SegmentConfig::default();
        // A wall facing the camera (largest), a table seen from 40 degrees, a tilted ramp.
        let t = 40f32.to_radians();
        let r = 60f32.to_radians();
        let planes = vec![
            [0.0, 0.0, -1.0, 2.0],
            [0.0, -t.cos(), -t.sin(), 0.8],
            [0.0, -r.cos(), -r.sin(), 0.8],
        ];
        let s = Supports::new(&planes, vec![PlaneExtent::default(); 3], &cfg);
        assert_eq!(s.horizontal, vec![false, true, false]);
        // Only a wall: no support at all.
        let s = Supports::new(&planes[..1], vec![PlaneExtent::default()], &cfg);
        assert_eq!(s.horizontal, vec![false]);
    }
}
