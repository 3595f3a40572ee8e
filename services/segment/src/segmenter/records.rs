//! Steps 5-7: which components become segments (the plane each rests on, structure or
//! object), their final labels, and the segment table, summed per segment ([`Acc`]).

use super::{CANDIDATE, Kept, Rays, Segmenter, row_runs};
use crate::simd::kernel;
use crate::support::{Candidate, Supports, judge, too_large};
use crate::{SegmentConfig, kinect_sigma, threshold_at};
use depthflow_contract::{
    FrameHeader, MAX_SEGMENTS, PixelBox, REASON_NO_SUPPORT, REASON_NONE, REASON_TOO_LARGE,
    SEGMENT_OBJECT, SEGMENT_PLANE, SEGMENT_STRUCTURE, SegmentRecord,
};

/// Per-segment accumulator.
#[derive(Clone)]
pub(super) struct Acc {
    pub(super) count: u32,
    pub(super) bbox: PixelBox,
    pub(super) sum: [f64; 3],
    pub(super) lo: [f32; 3],
    pub(super) hi: [f32; 3],
    /// Per plane: lowest and highest signed height above it.
    pub(super) min_h: Vec<f32>,
    pub(super) max_h: Vec<f32>,
    /// Pixels without depth given to the segment.
    pub(super) holes: u32,
}

impl Acc {
    pub(super) fn new(planes: usize) -> Acc {
        Acc {
            count: 0,
            bbox: PixelBox {
                x0: u32::MAX,
                y0: u32::MAX,
                x1: 0,
                y1: 0,
            },
            sum: [0.0; 3],
            lo: [f32::MAX; 3],
            hi: [f32::MIN; 3],
            min_h: vec![f32::MAX; planes],
            max_h: vec![f32::MIN; planes],
            holes: 0,
        }
    }
    pub(super) fn add(&mut self, u: u32, v: u32, p: [f32; 3]) {
        self.count += 1;
        self.bbox.x0 = self.bbox.x0.min(u);
        self.bbox.y0 = self.bbox.y0.min(v);
        self.bbox.x1 = self.bbox.x1.max(u + 1);
        self.bbox.y1 = self.bbox.y1.max(v + 1);
        for k in 0..3 {
            self.sum[k] += p[k] as f64;
            self.lo[k] = self.lo[k].min(p[k]);
            self.hi[k] = self.hi[k].max(p[k]);
        }
    }
    /// [`Acc::add`] for the pixels `u0..=u1` of row `v` (depths `zrow`), in that order, with
    /// the sums in registers across the run (per pixel, each add waited on the last one's
    /// store). With `HOLES`, a pixel without depth only counts as a hole, as in the table.
    #[inline(always)]
    pub(super) fn add_run<const HOLES: bool>(
        &mut self,
        v: usize,
        (u0, u1): (usize, usize),
        zrow: &[f32],
        ax: &[f32],
        ay: f32,
    ) {
        self.bbox.x0 = self.bbox.x0.min(u0 as u32);
        self.bbox.y0 = self.bbox.y0.min(v as u32);
        self.bbox.x1 = self.bbox.x1.max(u1 as u32 + 1);
        self.bbox.y1 = self.bbox.y1.max(v as u32 + 1);
        let (mut sum, mut lo, mut hi) = (self.sum, self.lo, self.hi);
        let (mut count, mut holes) = (self.count, self.holes);
        for (&z, &a) in zrow[u0..=u1].iter().zip(&ax[u0..=u1]) {
            let valid = z > 0.0;
            if HOLES && !valid {
                holes += 1;
                continue;
            }
            let p = [a * z, ay * z, z];
            count += 1;
            // Compare-and-select rather than `f32::min`/`max`, whose NaN and signed-zero
            // rules cost three instructions each: `p` has no NaN and no -0 (`z > 0`, and
            // `ax`, `ay` are +0 or non-zero), so the results are the same.
            for k in 0..3 {
                sum[k] += p[k] as f64;
                lo[k] = if p[k] < lo[k] { p[k] } else { lo[k] };
                hi[k] = if p[k] > hi[k] { p[k] } else { hi[k] };
            }
        }
        (self.sum, self.lo, self.hi) = (sum, lo, hi);
        (self.count, self.holes) = (count, holes);
    }
    /// Absorbs `o` (both over the same planes).
    pub(super) fn merge(&mut self, o: &Acc) {
        self.count += o.count;
        self.bbox.x0 = self.bbox.x0.min(o.bbox.x0);
        self.bbox.y0 = self.bbox.y0.min(o.bbox.y0);
        self.bbox.x1 = self.bbox.x1.max(o.bbox.x1);
        self.bbox.y1 = self.bbox.y1.max(o.bbox.y1);
        for k in 0..3 {
            self.sum[k] += o.sum[k];
            self.lo[k] = self.lo[k].min(o.lo[k]);
            self.hi[k] = self.hi[k].max(o.hi[k]);
        }
        for (a, b) in self.min_h.iter_mut().zip(&o.min_h) {
            *a = a.min(*b);
        }
        for (a, b) in self.max_h.iter_mut().zip(&o.max_h) {
            *a = a.max(*b);
        }
        self.holes += o.holes;
    }
    /// Mean of the points (the origin when empty).
    pub(super) fn centroid(&self) -> [f32; 3] {
        let n = f64::from(self.count.max(1));
        [0, 1, 2].map(|k| (self.sum[k] / n) as f32)
    }
    /// Size of the points' axis-aligned box (0 when empty).
    pub(super) fn extent(&self) -> [f32; 3] {
        [0, 1, 2].map(|k| (self.hi[k] - self.lo[k]).max(0.0))
    }
    pub(super) fn record(&self, kind: u8, support: u32, plane: [f32; 4]) -> SegmentRecord {
        let n = self.count.max(1) as f64;
        let empty = self.count == 0;
        SegmentRecord {
            kind,
            reason: REASON_NONE,
            reserved: [0; 2],
            height_m: 0.0,
            support,
            pixel_count: self.count + self.holes,
            bbox: if empty {
                PixelBox::default()
            } else {
                self.bbox
            },
            centroid: if empty {
                [0.0; 3]
            } else {
                [
                    (self.sum[0] / n) as f32,
                    (self.sum[1] / n) as f32,
                    (self.sum[2] / n) as f32,
                ]
            },
            extent: if empty {
                [0.0; 3]
            } else {
                [
                    self.hi[0] - self.lo[0],
                    self.hi[1] - self.lo[1],
                    self.hi[2] - self.lo[2],
                ]
            },
            plane,
        }
    }
}

/// Widest band along the image's border without depth that an object's box is carried
/// across, pixels.
const BLIND_BORDER_PX: usize = 24;
/// Most depth readings such a band may hold beside the object (share of its pixels).
const BLIND_BORDER_MAX_VALID: f64 = 0.1;

/// Carries an object's box across a band without depth between it and the image's edge,
/// to that edge. A Kinect-class sensor's depth, registered to its colour camera, has no
/// readings in a band along the border (Scenes v1: the right 10-16 columns, the top 2-3
/// rows, often 10-20 columns on the left), so an object that the image's edge cuts ends at
/// the band in the label image while it goes on to the edge in the picture. In desk_1's
/// odd frames a mug and a can cut by the right edge (frames 53 and 59) matched their
/// labelled boxes at IoU 0.37 and 0.38 and were lost; carried across, 0.71 and 0.66, and the
/// six other objects so cut match closer too, none farther. Only the box moves: the label
/// image, pixel count, centroid and extent stay the pixels' own (the descriptor stage crops
/// to the pixels).
fn reach_blind_border(b: &mut PixelBox, depth: &[u16], w: usize, h: usize) {
    let (x0, y0, x1, y1) = (b.x0 as usize, b.y0 as usize, b.x1 as usize, b.y1 as usize);
    if x0 >= x1 || y0 >= y1 || x1 > w || y1 > h || depth.len() < w * h {
        return;
    }
    // Share of readings in the band [c0, c1) x [r0, r1), if it is a band by its width `gap`.
    let blind = |gap: usize, (c0, c1): (usize, usize), (r0, r1): (usize, usize)| {
        if gap == 0 || gap > BLIND_BORDER_PX {
            return false;
        }
        let valid: usize = (r0..r1)
            .map(|r| {
                depth[r * w + c0..r * w + c1]
                    .iter()
                    .filter(|&&d| d > 0)
                    .count()
            })
            .sum();
        (valid as f64) <= BLIND_BORDER_MAX_VALID * ((c1 - c0) * (r1 - r0)) as f64
    };
    let (left, right) = (
        blind(x0, (0, x0), (y0, y1)),
        blind(w - x1, (x1, w), (y0, y1)),
    );
    let (top, bottom) = (
        blind(y0, (x0, x1), (0, y0)),
        blind(h - y1, (x0, x1), (y1, h)),
    );
    if left {
        b.x0 = 0;
    }
    if right {
        b.x1 = w as u32;
    }
    if top {
        b.y0 = 0;
    }
    if bottom {
        b.y1 = h as u32;
    }
}

/// The plane an object rests on: its lowest point lies within `[-T, gap_m]` of the
/// plane and its bulk on the camera side; the closest such plane wins (1-based label, 0 if
/// none).
pub(super) fn support_of(
    o: &Acc,
    planes: &[[f32; 4]],
    allowed: &[bool],
    gap_m: f64,
    cfg: &SegmentConfig,
) -> u32 {
    let n = o.count.max(1) as f64;
    let c = [
        (o.sum[0] / n) as f32,
        (o.sum[1] / n) as f32,
        (o.sum[2] / n) as f32,
    ];
    let t =
        threshold_at(c[2] as f64, cfg.threshold_m, cfg.noise_sigmas).max(kinect_sigma(0.0)) as f32;
    let mut best: Option<(f32, usize)> = None;
    for (k, p) in planes.iter().enumerate() {
        if !allowed.get(k).copied().unwrap_or(false) {
            continue;
        }
        let hc = p[0] * c[0] + p[1] * c[1] + p[2] * c[2] + p[3];
        let lo = o.min_h[k];
        if hc > 0.0 && lo >= -2.0 * t && lo <= gap_m as f32 {
            let better = best.is_none_or(|(b, _)| lo.abs() < b);
            if better {
                best = Some((lo.abs(), k));
            }
        }
    }
    best.map_or(0, |(_, k)| k as u32 + 1)
}

/// How much nearer (m) than the plane a reading must be to hide the plane's spot.
const HIDDEN_BY_M: f64 = 0.02;

/// Whether the spot of `plane` under `c` (along its normal) is out of view: outside the
/// image, without a reading, or behind something nearer. A segment floating over a
/// visible table (a blind, a lamp's shade) leaves that spot in view.
fn contact_hidden(c: [f32; 3], plane: &[f32; 4], frame: &FrameHeader, depth: &[u16]) -> bool {
    let h = (plane[0] * c[0] + plane[1] * c[1] + plane[2] * c[2] + plane[3]) as f64;
    let q = [0, 1, 2].map(|i| c[i] as f64 - h * plane[i] as f64);
    if q[2] <= 1e-3 {
        return true;
    }
    let u = (frame.fx * q[0] / q[2] + frame.cx).round();
    let v = (frame.fy * q[1] / q[2] + frame.cy).round();
    let (w, hh) = (frame.width as f64, frame.height as f64);
    if !(u >= 0.0 && v >= 0.0 && u < w && v < hh) {
        return true;
    }
    let d = depth
        .get(v as usize * frame.width as usize + u as usize)
        .copied()
        .unwrap_or(0);
    // Depth is along the optical axis, as q[2].
    d == 0 || (d as f64 * frame.depth_unit_m) < q[2] - HIDDEN_BY_M
}

/// Levels of objects stacked on objects that [`Segmenter::stack`] follows.
const STACK_LEVELS: usize = 3;

/// Deepest (m) a component may reach below a plane and still be taken for that plane's
/// own surface ([`plane_skin`]).
const SKIN_DEPTH_M: f32 = 0.03;

/// Whether a component is the surface of a plane that the plane's band missed, not an
/// object: its centroid is on or below the plane and none of it lies more than
/// [`SKIN_DEPTH_M`] below. Such patches are floor far from where the plane was fitted (a
/// small tilt of the fit leaves it 1-2 cm out of the band) and a table's rounded edge; an
/// object stands on a plane, so its centroid is above it (a phone lying flat by 5 mm).
/// RGB-D Scenes v2 frame 00620: a floor patch under the table's edge came out as a
/// `cereal_box`, the table's edge as a `cell_phone`.
pub(super) fn plane_skin(o: &Acc, planes: &[[f32; 4]]) -> bool {
    let n = f64::from(o.count.max(1));
    let c = [0, 1, 2].map(|k| (o.sum[k] / n) as f32);
    planes.iter().zip(&o.min_h).any(|(p, &lo)| {
        let hc = p[0] * c[0] + p[1] * c[1] + p[2] * c[2] + p[3];
        hc <= 0.0 && lo >= -SKIN_DEPTH_M
    })
}

impl Segmenter {
    /// Objects stacked on objects (a bowl on a turntable, a mug on a book): a segment that
    /// rests on no plane, whose lowest point lies on the top of an object that rests on a
    /// support (within `support_contact_m`) and whose centroid stands over that object
    /// (within half its largest extent, along the support's normal), rests on that support
    /// through it, and is judged again as such. Up to [`STACK_LEVELS`] levels (a turntable's
    /// base and top, then the bowl on it).
    fn stack(
        &mut self,
        objs: &[Acc],
        kept: &mut [(usize, u32, u8)],
        pf: &[[f32; 4]],
        s: &Supports,
        cfg: &SegmentConfig,
    ) {
        for _ in 0..STACK_LEVELS {
            if !self.stack_once(objs, kept, pf, s, cfg) {
                break;
            }
        }
    }

    /// One level of [`Self::stack`]; whether any segment came to rest on another.
    fn stack_once(
        &mut self,
        objs: &[Acc],
        kept: &mut [(usize, u32, u8)],
        pf: &[[f32; 4]],
        s: &Supports,
        cfg: &SegmentConfig,
    ) -> bool {
        let bases: Vec<(usize, u32)> = kept
            .iter()
            .filter(|k| k.2 == REASON_NONE && k.1 > 0)
            .map(|k| (k.0, k.1))
            .collect();
        let mut moved = false;
        if bases.is_empty() {
            return false;
        }
        let on_plane = |p: &[f32; 4], c: [f32; 3]| {
            let h = p[0] * c[0] + p[1] * c[1] + p[2] * c[2] + p[3];
            [c[0] - h * p[0], c[1] - h * p[1], c[2] - h * p[2]]
        };
        for entry in kept.iter_mut().filter(|k| k.2 == REASON_NO_SUPPORT) {
            let o = &objs[entry.0];
            let c = o.centroid();
            let base = bases.iter().find(|&&(bi, support)| {
                let k = support as usize - 1;
                let (b, p) = (&objs[bi], &pf[k]);
                let gap = o.min_h[k] - b.max_h[k];
                let reach = 0.5 * b.extent().into_iter().fold(0.0f32, f32::max);
                let (u, v) = (on_plane(p, c), on_plane(p, b.centroid()));
                let d =
                    ((u[0] - v[0]).powi(2) + (u[1] - v[1]).powi(2) + (u[2] - v[2]).powi(2)).sqrt();
                o.min_h[k] > b.min_h[k] && gap.abs() <= cfg.support_contact_m as f32 && d <= reach
            });
            let Some(&(_, support)) = base else { continue };
            let reason = judge(
                &Candidate {
                    centroid: c,
                    extent: o.extent(),
                    max_h: &o.max_h,
                    support,
                },
                pf,
                s,
                cfg,
            );
            self.stats.structure[REASON_NO_SUPPORT as usize] -= 1;
            self.stats.structure[reason as usize] += (reason != REASON_NONE) as usize;
            entry.1 = support;
            entry.2 = reason;
            moved = true;
        }
        moved
    }
}

impl Segmenter {
    /// Step 5: the sizeable components of `objs` that become segments, each with the plane
    /// it rests on (1-based, 0: none) and its structure reason (`REASON_NONE` for an
    /// object), objects first, then structure, largest first; at most the table's room.
    /// With `supports` (support reasoning on), what rests on no support or fails its tests
    /// is structure.
    pub(super) fn keep_components(
        &mut self,
        objs: &[Acc],
        pf: &[[f32; 4]],
        supports: Option<&Supports>,
        frame: &FrameHeader,
        depth: &[u16],
        cfg: &SegmentConfig,
    ) -> Vec<Kept> {
        let np = pf.len();
        let (cu, cv) = (frame.width as f64 * 0.5, frame.height as f64 * 0.5);
        let all_planes = vec![true; np];
        let allowed = supports.map_or(&all_planes, |s| &s.horizontal);
        // (component index, support label, structure reason)
        let mut kept: Vec<Kept> = Vec::new();
        for (ci, o) in objs.iter().enumerate() {
            if o.count == 0 {
                continue; // merged into another component
            }
            if (o.count as usize) < cfg.min_cluster_pixels {
                self.stats.small_clusters += 1;
                continue;
            }
            let support = match supports {
                // Where two horizontal planes meet under an object (a desk fitted as two
                // planes a few mm apart), the one whose extent it stands on is its support.
                Some(s) => {
                    let c = o.centroid();
                    let here: Vec<bool> = (0..np)
                        .map(|k| {
                            s.horizontal[k]
                                && s.extents
                                    .get(k)
                                    .is_none_or(|e| e.inside_by(c) >= -cfg.support_extent_margin_m)
                        })
                        .collect();
                    match support_of(o, pf, &here, cfg.support_contact_m, cfg) {
                        // Its contact out of view (a box seen from above shows its top
                        // only; the image's edge or an object in front hides its foot): the
                        // horizontal plane below it, on whose extent it stands, within an
                        // object's height, where the spot under its centroid is hidden.
                        0 => match support_of(o, pf, &here, cfg.support_max_height_m, cfg) {
                            k if k > 0 && contact_hidden(c, &pf[k as usize - 1], frame, depth) => k,
                            _ => support_of(o, pf, allowed, cfg.support_contact_m, cfg),
                        },
                        k => k,
                    }
                }
                None => support_of(o, pf, allowed, cfg.support_gap_m, cfg),
            };
            if support_of(o, pf, &all_planes, cfg.support_gap_m, cfg) == 0 && plane_skin(o, pf) {
                self.stats.plane_skins += 1;
                continue;
            }
            let reason = match supports {
                Some(s) => judge(
                    &Candidate {
                        centroid: o.centroid(),
                        extent: o.extent(),
                        max_h: &o.max_h,
                        support,
                    },
                    pf,
                    s,
                    cfg,
                ),
                None if too_large(o.extent(), cfg) => REASON_TOO_LARGE,
                None => REASON_NONE,
            };
            self.stats.structure[reason as usize] += (reason != REASON_NONE) as usize;
            kept.push((ci, support, reason));
        }
        if let Some(s) = supports {
            self.stack(objs, &mut kept, pf, s, cfg);
        }
        if cfg.single_object {
            // The cluster whose box centre is nearest the image centre (turntable data is
            // framed on the object); ties go to the larger one. The box centre, not the
            // nearest pixel: large turntable or table-edge clusters reach into the centre
            // without being centred there. Support is not required: when the turntable top is
            // too small to pass as a plane, the object has no support yet is still the one.
            let pick = kept
                .iter()
                .min_by(|a, b| {
                    let (oa, ob) = (&objs[a.0], &objs[b.0]);
                    let d = |o: &Acc| {
                        let du = (o.bbox.x0 + o.bbox.x1) as f64 * 0.5 - cu;
                        let dv = (o.bbox.y0 + o.bbox.y1) as f64 * 0.5 - cv;
                        du * du + dv * dv
                    };
                    d(oa)
                        .total_cmp(&d(ob))
                        .then(ob.count.cmp(&oa.count))
                        .then(a.0.cmp(&b.0))
                })
                .copied();
            kept = pick.into_iter().collect();
        }
        // Objects first, then structure (so a full table drops structure first); largest
        // first within each; the component index breaks ties deterministically.
        kept.sort_by(|a, b| {
            (a.2 != REASON_NONE)
                .cmp(&(b.2 != REASON_NONE))
                .then(objs[b.0].count.cmp(&objs[a.0].count))
                .then(a.0.cmp(&b.0))
        });
        let room = MAX_SEGMENTS - np;
        if kept.len() > room {
            self.stats.dropped_segments = kept.len() - room;
            kept.truncate(room);
        }
        kept
    }
}

kernel! {
    /// Step 6: each candidate pixel's final label, from its component (`comp`), the
    /// component it was folded into (`root`) and the kept components' rows (`kept`, after
    /// the `np` planes); candidates not kept get 0. `n`: the number of components.
    pub(super) fn final_labels(
        labels: &mut [u16],
        comp: &[u32],
        root: &[u32],
        kept: &[Kept],
        np: usize,
        n: usize,
    ) => final_labels_body;
}

/// The body of [`final_labels`], compiled into both of its copies.
#[inline(always)]
fn final_labels_body(
    labels: &mut [u16],
    comp: &[u32],
    root: &[u32],
    kept: &[Kept],
    np: usize,
    n: usize,
) {
    let mut comp_label = vec![0u16; n + 1];
    for (r, &(ci, _, _)) in kept.iter().enumerate() {
        comp_label[ci + 1] = (np + r + 1) as u16;
    }
    // Per component (before the merges): its final label.
    let label_of: Vec<u16> = root
        .iter()
        .map(|&r| comp_label.get(r as usize).copied().unwrap_or(0))
        .collect();
    for (l, &c) in labels.iter_mut().zip(comp) {
        if *l == CANDIDATE {
            *l = label_of.get(c as usize).copied().unwrap_or(0);
        }
    }
}

kernel! {
    /// Step 7: the table's `rows` accumulators (planes, then kept components) summed from
    /// the final labels, run by run of one label (a filled hole has no point; it counts as
    /// a pixel).
    pub(super) fn sum_rows(
        labels: &[u16],
        zbuf: &[f32],
        rays: &Rays<'_>,
        rows: usize,
    ) -> Vec<Acc> => sum_rows_body;
}

/// The body of [`sum_rows`], compiled into both of its copies.
#[inline(always)]
fn sum_rows_body(labels: &[u16], zbuf: &[f32], rays: &Rays<'_>, rows: usize) -> Vec<Acc> {
    let (ax, ay) = (rays.ax, rays.ay);
    let w = ax.len();
    let mut acc: Vec<Acc> = (0..rows).map(|_| Acc::new(0)).collect();
    for (v, (lrow, zrow)) in labels.chunks_exact(w).zip(zbuf.chunks_exact(w)).enumerate() {
        for (l, run) in row_runs(lrow) {
            if let Some(a) = (l as usize).checked_sub(1).and_then(|k| acc.get_mut(k)) {
                a.add_run::<true>(v, (run.start, run.end - 1), zrow, ax, ay[v]);
            }
        }
    }
    acc
}

/// The table's rows from their accumulators (`acc`: the `pf.len()` planes, then the
/// `kept` components of `objs`); objects' boxes carried across a blind border.
pub(super) fn records(
    acc: &[Acc],
    kept: &[Kept],
    objs: &[Acc],
    pf: &[[f32; 4]],
    depth: &[u16],
    wh: (usize, usize),
) -> Vec<SegmentRecord> {
    let np = pf.len();
    let mut records: Vec<SegmentRecord> = Vec::with_capacity(acc.len());
    for (k, a) in acc.iter().enumerate() {
        records.push(if k < np {
            a.record(SEGMENT_PLANE, 0, pf[k])
        } else {
            let (ci, support, reason) = kept[k - np];
            let kind = if reason == REASON_NONE {
                SEGMENT_OBJECT
            } else {
                SEGMENT_STRUCTURE
            };
            let mut r = a.record(kind, support, [0.0; 4]);
            r.reason = reason;
            if let Some(s) = (support as usize).checked_sub(1) {
                r.height_m = objs[ci].max_h[s].max(0.0);
            }
            r
        });
    }
    for r in records
        .iter_mut()
        .skip(np)
        .filter(|r| r.pixel_count > 0 && r.kind == SEGMENT_OBJECT)
    {
        reach_blind_border(&mut r.bbox, depth, wh.0, wh.1);
    }
    records
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box runs on to the image's edge across a band without depth beside it, not across
    /// a band with readings, a wider one, or open image.
    #[test]
    fn boxes_cross_the_blind_border_only() {
        let (w, h) = (64usize, 48usize);
        // Readings everywhere but the right 10 columns and the top 2 rows.
        let mut depth = vec![900u16; w * h];
        for (i, d) in depth.iter_mut().enumerate() {
            if i % w >= w - 10 || i / w < 2 {
                *d = 0;
            }
        }
        let bx = |x0, y0, x1, y1| PixelBox { x0, y0, x1, y1 };
        let run = |b: PixelBox, depth: &[u16]| {
            let mut b2 = b;
            reach_blind_border(&mut b2, depth, w, h);
            b2
        };
        // Against the right band and the top band: both carried to the edge.
        assert_eq!(run(bx(40, 2, 54, 20), &depth), bx(40, 0, 64, 20));
        // Inside the image with readings all round: unchanged.
        assert_eq!(run(bx(20, 10, 30, 20), &depth), bx(20, 10, 30, 20));
        // 4 px of readings between the box and the band: the gap holds readings (4 of 14
        // columns), so it stays.
        assert_eq!(run(bx(40, 10, 50, 20), &depth), bx(40, 10, 50, 20));
        // A band wider than BLIND_BORDER_PX is not a sensor's border.
        let mut wide = vec![900u16; w * h];
        for (i, d) in wide.iter_mut().enumerate() {
            if i % w < 30 {
                *d = 0;
            }
        }
        assert_eq!(run(bx(30, 10, 40, 20), &wide), bx(30, 10, 40, 20));
        assert_eq!(run(bx(10, 10, 40, 20), &wide), bx(0, 10, 40, 20));
        // Empty or out-of-frame boxes are left alone.
        assert_eq!(run(bx(5, 5, 5, 9), &depth), bx(5, 5, 5, 9));
        assert_eq!(run(bx(60, 5, 70, 9), &depth), bx(60, 5, 70, 9));
    }
}
