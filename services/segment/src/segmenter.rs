//! The segment stage: planes, then objects, written as a full-resolution label image.

// Index loops over parallel per-pixel buffers read clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

use crate::{
    Cloud, CloudParams, PlaneFit, SegmentConfig, SegmentError, fit_plane, kinect_sigma,
    threshold_at,
};
use depthflow_contract::{
    FrameHeader, MAX_SEGMENTS, PixelBox, SEGMENT_OBJECT, SEGMENT_PLANE, SegmentRecord,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What the last [`Segmenter::segment`] call did, for logs and stats.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SegmentStats {
    /// Points of the downsampled in-range cloud.
    pub cloud_points: usize,
    pub planes: usize,
    pub objects: usize,
    /// Hypotheses drawn per plane.
    pub plane_iterations: Vec<usize>,
    /// Estimated area of each plane's (downsampled) inliers, m^2.
    pub plane_areas_m2: Vec<f64>,
    /// Components below `min_cluster_pixels`.
    pub small_clusters: usize,
    /// Segments that did not fit in the table (`MAX_SEGMENTS`; the largest are kept).
    pub dropped_segments: usize,
}

/// Per-segment accumulator.
#[derive(Clone)]
struct Acc {
    count: u32,
    bbox: PixelBox,
    sum: [f64; 3],
    lo: [f32; 3],
    hi: [f32; 3],
    /// Squared pixel distance of the nearest pixel to the image centre.
    centre_d2: f64,
    /// Per plane: lowest signed height above it.
    min_h: Vec<f32>,
    /// Pixels without depth given to the segment.
    holes: u32,
}

impl Acc {
    fn new(planes: usize) -> Acc {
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
            centre_d2: f64::MAX,
            min_h: vec![f32::MAX; planes],
            holes: 0,
        }
    }
    fn add(&mut self, u: u32, v: u32, p: [f32; 3]) {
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
    fn record(&self, kind: u8, support: u32, plane: [f32; 4]) -> SegmentRecord {
        let n = self.count.max(1) as f64;
        let empty = self.count == 0;
        SegmentRecord {
            kind,
            reserved: [0; 3],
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

/// Segments depth frames; holds the scratch buffers between frames.
pub struct Segmenter {
    cfg: SegmentConfig,
    cloud: Cloud,
    rest: Cloud,
    keep: Vec<bool>,
    comp: Vec<u32>,
    zbuf: Vec<f32>,
    stack: Vec<u32>,
    stats: SegmentStats,
}

/// Pixel classes in the label buffer before the final labels are written.
const CANDIDATE: u16 = u16::MAX;

impl Segmenter {
    pub fn new(cfg: SegmentConfig) -> Self {
        Segmenter {
            cfg,
            cloud: Cloud::default(),
            rest: Cloud::default(),
            keep: Vec::new(),
            comp: Vec::new(),
            zbuf: Vec::new(),
            stack: Vec::new(),
            stats: SegmentStats::default(),
        }
    }

    pub fn config(&self) -> &SegmentConfig {
        &self.cfg
    }

    /// Statistics of the last frame.
    pub fn stats(&self) -> &SegmentStats {
        &self.stats
    }

    /// Segments one frame. `depth`: `width*height` counts of `frame.depth_unit_m`
    /// (0 = invalid); intrinsics from `frame`. Writes labels (0 none, `k` = row `k-1` of the
    /// result) into `labels` at full resolution. Planes come first (in extraction order),
    /// then objects by decreasing size; at most `MAX_SEGMENTS` rows (the largest objects
    /// are kept, the rest counted in [`SegmentStats::dropped_segments`]). A frame without
    /// valid depth gives an empty table.
    pub fn segment(
        &mut self,
        frame: &FrameHeader,
        depth: &[u16],
        labels: &mut [u16],
    ) -> Result<Vec<SegmentRecord>, SegmentError> {
        self.cfg.validate()?;
        frame
            .validate_depth(depth.len())
            .map_err(|source| SegmentError::Frame {
                stem: frame.stem(),
                sequence: frame.sequence,
                source,
            })?;
        let npix = frame.pixel_count();
        if labels.len() != npix {
            return Err(SegmentError::LabelLength {
                found: labels.len(),
                expected: npix,
            });
        }
        labels.fill(0);
        self.stats = SegmentStats::default();
        let cfg = self.cfg.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);

        // 1. Downsampled cloud.
        let cp = CloudParams {
            downsample: cfg.downsample,
            kernel: cfg.downsample_kernel,
            max_range_m: cfg.max_range_m,
            threshold_m: cfg.threshold_m,
            noise_sigmas: cfg.noise_sigmas,
        };
        Cloud::from_depth(frame, depth, &cp, &mut self.cloud)?;
        let total = self.cloud.len();
        self.stats.cloud_points = total;

        // 2. Planes, largest first, until the largest remaining one is too small.
        let params = cfg.fit_params();
        let s2 = (cfg.downsample * cfg.downsample) as f64;
        let pix_area = s2 / (frame.fx * frame.fy);
        let mut planes: Vec<[f64; 4]> = Vec::new();
        std::mem::swap(&mut self.rest, &mut self.cloud);
        while planes.len() < cfg.max_planes.min(MAX_SEGMENTS) && self.rest.len() >= 3 {
            let fit: PlaneFit = match fit_plane(&self.rest, cfg.method, &params, &mut rng) {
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
            self.stats.plane_iterations.push(fit.iterations);
            self.stats.plane_areas_m2.push(area);
            planes.push(fit.coeffs);
            self.keep.clear();
            self.keep.resize(self.rest.len(), true);
            for &i in &fit.inliers {
                self.keep[i as usize] = false;
            }
            self.rest.retain_into(&self.keep, &mut self.cloud);
            std::mem::swap(&mut self.rest, &mut self.cloud);
        }
        let np = planes.len();

        // 3. Full-resolution classification: plane, background, or object candidate.
        let (w, h) = (frame.width as usize, frame.height as usize);
        let unit = frame.depth_unit_m;
        let (fx, fy, cx, cy) = (frame.fx, frame.fy, frame.cx, frame.cy);
        let pf: Vec<[f32; 4]> = planes
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32, p[3] as f32])
            .collect();
        self.zbuf.clear();
        self.zbuf.resize(npix, 0.0);
        let ax: Vec<f32> = (0..w).map(|u| ((u as f64 - cx) / fx) as f32).collect();
        for v in 0..h {
            let ay = ((v as f64 - cy) / fy) as f32;
            for u in 0..w {
                let i = v * w + u;
                let z = depth[i] as f64 * unit;
                if depth[i] == 0 || z > cfg.max_range_m {
                    continue;
                }
                let zf = z as f32;
                self.zbuf[i] = zf;
                let p = [ax[u] * zf, ay * zf, zf];
                let t = threshold_at(z, cfg.threshold_m, cfg.noise_sigmas) as f32;
                let mut best = (t, usize::MAX);
                for (k, c) in pf.iter().enumerate() {
                    let e = (c[0] * p[0] + c[1] * p[1] + c[2] * p[2] + c[3]).abs();
                    if e < best.0 {
                        best = (e, k);
                    }
                }
                if best.1 < np {
                    labels[i] = best.1 as u16 + 1;
                } else {
                    labels[i] = CANDIDATE;
                }
            }
        }

        // 4. Objects: 4-connected components of candidates with a depth-continuity test.
        self.comp.clear();
        self.comp.resize(npix, 0);
        let mut objs: Vec<Acc> = Vec::new();
        let (cu, cv) = (w as f64 * 0.5, h as f64 * 0.5);
        for seed in 0..npix {
            if labels[seed] != CANDIDATE || self.comp[seed] != 0 {
                continue;
            }
            let id = objs.len() as u32 + 1;
            let mut acc = Acc::new(np);
            self.comp[seed] = id;
            self.stack.clear();
            self.stack.push(seed as u32);
            while let Some(i) = self.stack.pop() {
                let i = i as usize;
                let (u, v) = (i % w, i / w);
                let z = self.zbuf[i];
                let p = [ax[u] * z, ((v as f64 - cy) / fy) as f32 * z, z];
                acc.add(u as u32, v as u32, p);
                let du = u as f64 + 0.5 - cu;
                let dv = v as f64 + 0.5 - cv;
                acc.centre_d2 = acc.centre_d2.min(du * du + dv * dv);
                for (k, c) in pf.iter().enumerate() {
                    let hgt = c[0] * p[0] + c[1] * p[1] + c[2] * p[2] + c[3];
                    acc.min_h[k] = acc.min_h[k].min(hgt);
                }
                let zz = (z as f64).max(0.5);
                let tol = (cfg.depth_continuity_m * zz * zz) as f32;
                let visit = |j: usize, stack: &mut Vec<u32>, comp: &mut [u32]| {
                    if labels[j] == CANDIDATE && comp[j] == 0 && (self.zbuf[j] - z).abs() <= tol {
                        comp[j] = id;
                        stack.push(j as u32);
                    }
                };
                if u > 0 {
                    visit(i - 1, &mut self.stack, &mut self.comp);
                }
                if u + 1 < w {
                    visit(i + 1, &mut self.stack, &mut self.comp);
                }
                if v > 0 {
                    visit(i - w, &mut self.stack, &mut self.comp);
                }
                if v + 1 < h {
                    visit(i + w, &mut self.stack, &mut self.comp);
                }
            }
            objs.push(acc);
        }

        // 5. Keep sizeable components, find the plane each rests on.
        let mut kept: Vec<(usize, u32)> = Vec::new(); // (component index, support label)
        for (ci, o) in objs.iter().enumerate() {
            if (o.count as usize) < cfg.min_cluster_pixels {
                self.stats.small_clusters += 1;
                continue;
            }
            kept.push((ci, support_of(o, &pf, &cfg)));
        }
        if cfg.single_object {
            // The cluster nearest the image centre (turntable data is framed on the object);
            // ties go to the larger one. Support is not required: when the turntable top is
            // too small to pass as a plane, the object has no support yet is still the one.
            let pick = kept
                .iter()
                .min_by(|a, b| {
                    let (oa, ob) = (&objs[a.0], &objs[b.0]);
                    oa.centre_d2
                        .total_cmp(&ob.centre_d2)
                        .then(ob.count.cmp(&oa.count))
                        .then(a.0.cmp(&b.0))
                })
                .copied();
            kept = pick.into_iter().collect();
        }
        // Largest first; the component index breaks ties deterministically.
        kept.sort_by(|a, b| objs[b.0].count.cmp(&objs[a.0].count).then(a.0.cmp(&b.0)));
        let room = MAX_SEGMENTS - np;
        if kept.len() > room {
            self.stats.dropped_segments = kept.len() - room;
            kept.truncate(room);
        }

        // 6. Final labels. (Points within the threshold of a plane stay with the plane, as
        // in the paper; taking them back for adjacent objects gained less than it leaked
        // into the table on the Washington frames.)
        let mut comp_label = vec![0u16; objs.len() + 1];
        for (r, &(ci, _)) in kept.iter().enumerate() {
            comp_label[ci + 1] = (np + r + 1) as u16;
        }
        self.stack.clear();
        for (i, l) in labels.iter_mut().enumerate() {
            if *l == CANDIDATE {
                *l = comp_label.get(self.comp[i] as usize).copied().unwrap_or(0);
            }
        }
        // Holes (no depth reading) inside an object, up to `MAX_HOLE` pixels across.
        fill_holes(labels, depth, w, h, np);

        // 7. The table, from the final labels.
        let mut acc: Vec<Acc> = (0..np + kept.len()).map(|_| Acc::new(0)).collect();
        for v in 0..h {
            let ay = ((v as f64 - cy) / fy) as f32;
            for u in 0..w {
                let i = v * w + u;
                let l = labels[i] as usize;
                let z = self.zbuf[i];
                if l == 0 || z <= 0.0 {
                    continue;
                }
                if let Some(a) = acc.get_mut(l - 1) {
                    a.add(u as u32, v as u32, [ax[u] * z, ay * z, z]);
                }
            }
        }
        // Filled holes have no point; count them as pixels of the segment.
        for (i, &l) in labels.iter().enumerate() {
            if l != 0
                && self.zbuf[i] <= 0.0
                && let Some(a) = acc.get_mut(l as usize - 1)
            {
                let (u, v) = ((i % w) as u32, (i / w) as u32);
                a.bbox.x0 = a.bbox.x0.min(u);
                a.bbox.y0 = a.bbox.y0.min(v);
                a.bbox.x1 = a.bbox.x1.max(u + 1);
                a.bbox.y1 = a.bbox.y1.max(v + 1);
                a.holes += 1;
            }
        }
        let mut records: Vec<SegmentRecord> = Vec::with_capacity(acc.len());
        for (k, a) in acc.iter().enumerate() {
            records.push(if k < np {
                a.record(SEGMENT_PLANE, 0, pf[k])
            } else {
                a.record(SEGMENT_OBJECT, kept[k - np].1, [0.0; 4])
            });
        }
        self.stats.planes = np;
        self.stats.objects = kept.len();
        tracing::debug!(stats = ?self.stats, "segmented");
        Ok(records)
    }
}

/// Widest run of invalid pixels [`fill_holes`] closes.
const MAX_HOLE: usize = 8;

/// Gives runs (rows, then columns) of up to [`MAX_HOLE`] pixels without depth to the object
/// on both ends when both ends are the same object (Kinect shadows and specular dropouts
/// inside an object's silhouette).
fn fill_holes(labels: &mut [u16], depth: &[u16], w: usize, h: usize, np: usize) {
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

/// The plane an object rests on: its lowest point lies within `[-T, support_gap_m]` of the
/// plane and its bulk on the camera side; the closest such plane wins (1-based label, 0 if
/// none).
fn support_of(o: &crate::segmenter::Acc, planes: &[[f32; 4]], cfg: &SegmentConfig) -> u32 {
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
        let hc = p[0] * c[0] + p[1] * c[1] + p[2] * c[2] + p[3];
        let lo = o.min_h[k];
        if hc > 0.0 && lo >= -2.0 * t && lo <= cfg.support_gap_m as f32 {
            let better = best.is_none_or(|(b, _)| lo.abs() < b);
            if better {
                best = Some((lo.abs(), k));
            }
        }
    }
    best.map_or(0, |(_, k)| k as u32 + 1)
}
