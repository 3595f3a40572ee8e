//! The segment stage: planes, then objects, written as a full-resolution label image.

// Index loops over parallel per-pixel buffers read clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

use crate::SupportMode;
use crate::mask::BitMask;
use crate::support::{Candidate, PlaneExtent, Supports, judge, too_large};
use crate::{
    Cloud, CloudParams, PlaneFit, SegmentConfig, SegmentError, fit_plane, kinect_sigma,
    threshold_at,
};
use depthflow_contract::{
    FrameHeader, MAX_SEGMENTS, PixelBox, REASON_MAX, REASON_NO_SUPPORT, REASON_NONE,
    REASON_TOO_LARGE, SEGMENT_OBJECT, SEGMENT_PLANE, SEGMENT_STRUCTURE, SegmentRecord,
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
    /// Planes big enough but spanning less than `min_plane_span_m` (object faces); their
    /// points stay with the objects.
    pub narrow_planes: usize,
    /// Components below `min_cluster_pixels`.
    pub small_clusters: usize,
    /// Components that are a plane's own surface outside its band ([`plane_skin`]).
    pub plane_skins: usize,
    /// Segments that did not fit in the table (`MAX_SEGMENTS`; objects first, then the
    /// largest are kept).
    pub dropped_segments: usize,
    /// Segments marked structure by the support test, per reason code (index = `REASON_*`).
    pub structure: [usize; REASON_MAX as usize + 1],
}

/// Per-segment accumulator.
#[derive(Clone)]
struct Acc {
    count: u32,
    bbox: PixelBox,
    sum: [f64; 3],
    lo: [f32; 3],
    hi: [f32; 3],
    /// Per plane: lowest and highest signed height above it.
    min_h: Vec<f32>,
    max_h: Vec<f32>,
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
            min_h: vec![f32::MAX; planes],
            max_h: vec![f32::MIN; planes],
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
    /// [`Acc::add`] for the pixels `u0..=u1` of row `v` (depths `zrow`), in that order, with
    /// the sums in registers across the run (per pixel, each add waited on the last one's
    /// store). With `HOLES`, a pixel without depth only counts as a hole, as in the table.
    #[inline(always)]
    fn add_run<const HOLES: bool>(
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
    fn merge(&mut self, o: &Acc) {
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
    fn centroid(&self) -> [f32; 3] {
        let n = f64::from(self.count.max(1));
        [0, 1, 2].map(|k| (self.sum[k] / n) as f32)
    }
    /// Size of the points' axis-aligned box (0 when empty).
    fn extent(&self) -> [f32; 3] {
        [0, 1, 2].map(|k| (self.hi[k] - self.lo[k]).max(0.0))
    }
    fn record(&self, kind: u8, support: u32, plane: [f32; 4]) -> SegmentRecord {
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

/// Segments depth frames; holds the scratch buffers between frames.
pub struct Segmenter {
    cfg: SegmentConfig,
    cloud: Cloud,
    rest: Cloud,
    keep: Vec<bool>,
    comp: Vec<u32>,
    zbuf: Vec<f32>,
    /// Per pixel: the depth-continuity tolerance of a step from it ([`continuity_tol`]).
    tol: Vec<f32>,
    /// Per pixel, for [`SegmentConfig::thin_close_px`]: [`RAISED`], [`LOW`], [`TALL`] or 0.
    raised: Vec<u8>,
    /// Flood-fill stack of pixel coordinates `[u, v]`.
    stack: Vec<[u32; 2]>,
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
            tol: Vec::new(),
            raised: Vec::new(),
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
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { self.segment_avx2(frame, depth, labels) };
        }
        self.segment_body(frame, depth, labels)
    }

    /// [`Segmenter::segment_body`] compiled for AVX2 (chosen at run time): the per-pixel
    /// loops run 8 lanes wide and round exactly as the baseline build does (no FMA).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn segment_avx2(
        &mut self,
        frame: &FrameHeader,
        depth: &[u16],
        labels: &mut [u16],
    ) -> Result<Vec<SegmentRecord>, SegmentError> {
        self.segment_body(frame, depth, labels)
    }

    #[inline(always)]
    fn segment_body(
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

        // 2. Planes, largest first.
        let params = cfg.fit_params();
        let s2 = (cfg.downsample * cfg.downsample) as f64;
        let pix_area = s2 / (frame.fx * frame.fy);
        let mut planes: Vec<[f64; 4]> = Vec::new();
        // Inliers of each plane in `planes`.
        let mut sizes: Vec<usize> = Vec::new();
        // Extent of each plane in `planes` (for the support test).
        let mut extents: Vec<PlaneExtent> = Vec::new();
        let support_on = cfg.support == SupportMode::Required && !cfg.single_object;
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
        let ay: Vec<f32> = (0..h).map(|v| ((v as f64 - cy) / fy) as f32).collect();
        // Row by row, plane by plane, so each loop runs across the row in vector lanes: the
        // nearest plane (the first on ties) takes the pixel if it lies within the pixel's
        // threshold (one threshold for all planes, so this is the nearest within it).
        let mut band = vec![0f32; w];
        let mut best = vec![0f32; w];
        let mut nearest = vec![0u32; w];
        let mut height = vec![0f32; w];
        let thin_on = cfg.thin_close_px > 0 && np > 0;
        let mut thin = vec![0f32; w];
        self.raised.clear();
        self.raised.resize(if thin_on { npix } else { 0 }, 0);
        for ((v, drow), (zrow, lrow)) in depth.chunks_exact(w).enumerate().zip(
            self.zbuf
                .chunks_exact_mut(w)
                .zip(labels.chunks_exact_mut(w)),
        ) {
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
                &pf,
                &ax,
                ay,
                zrow,
                &band,
                &mut best,
                &mut nearest,
                &mut height,
            );
            if thin_on {
                let rrow = &mut self.raised[v * w..(v + 1) * w];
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

        // Once per pixel here rather than per step of the flood fills below.
        self.tol.clear();
        let cm = cfg.depth_continuity_m;
        self.tol
            .extend(self.zbuf.iter().map(|&z| continuity_tol(z, cm)));

        // 3b. Small plane patches (slices of objects in a plane's band) are candidates, unless
        // they hug the plane (the plane seen through a hole in an object).
        if cfg.min_plane_patch_m2 > 0.0 && np > 0 {
            self.release_small_plane_patches(labels, frame, &pf, &ax, &ay, &cfg);
        }

        // 3c. Thin objects: raised plane pixels in the closing of the low candidates, away
        // from the taller ones.
        if thin_on {
            let r = cfg.thin_close_px;
            // LOW and TALL pixels are candidates (3b only adds candidates).
            let raised = &self.raised;
            let cand = BitMask::from_fn(labels, w, h, |l| l == CANDIDATE);
            let mut closed = BitMask::from_fn(raised, w, h, |c| c == LOW);
            closed.close(r);
            closed.and(&BitMask::from_fn(raised, w, h, |c| c == RAISED));
            let mut tall = BitMask::from_fn(raised, w, h, |c| c == TALL);
            tall.dilate(r);
            closed.and_not(&tall);
            closed.added_over(&cand, |i| labels[i] = CANDIDATE);
        }

        // 4. Objects: 4-connected components of candidates with a depth-continuity test.
        self.comp.clear();
        self.comp.resize(npix, 0);
        let mut objs: Vec<Acc> = Vec::new();
        // Runs `[v, l, r]` of the component being filled.
        let mut runs: Vec<[u32; 3]> = Vec::new();
        let (cu, cv) = (w as f64 * 0.5, h as f64 * 0.5);
        let mut from = 0;
        while let Some(seed) = next_seed(labels, &self.comp, from, |l| l == CANDIDATE) {
            from = seed + 1;
            let id = objs.len() as u32 + 1;
            let (zbuf, tol) = (&self.zbuf, &self.tol);
            // The fill only records its runs; they are summed here, in the fill's order. Work
            // in the callback ran in a function of its own, outside the AVX2 body.
            runs.clear();
            fill_runs(
                pixel_at(seed, w),
                (w, h),
                id,
                &mut self.comp,
                &mut self.stack,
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
                acc.add_run::<false>(v, (l, r), zrow, &ax, ay[v]);
                for ((lo, hi), c) in acc.min_h.iter_mut().zip(acc.max_h.iter_mut()).zip(&pf) {
                    (*lo, *hi) = run_height_range(c, &zrow[l..=r], &ax[l..=r], ay[v], (*lo, *hi));
                }
            }
            objs.push(acc);
        }

        // 4b. Components that come within the continuity tolerance of each other in 3-D
        // (within a few pixels in the image) are one object: Kinect edge dropouts and
        // self-occlusion (a bowl's rim in front of its inside) break 4-connectivity.
        // `root[c]`: the component that component `c` (in `comp`) joined; `comp` itself is
        // relabelled only if `reclaim` runs (two passes over the image saved).
        let mut root = merge_near(
            &mut objs,
            &self.comp,
            &self.zbuf,
            &ax,
            frame,
            cfg.depth_continuity_m,
        );

        // 4b'. Parts of one object split by self-occlusion (a bowl's front wall hides the
        // rim from its inside) overlap in height above the dominant plane with nearly
        // touching footprints; stacked parts (a bowl on a turntable) do not overlap in height.
        let parts = (&self.comp[..], &mut root[..]);
        merge_overlapping(&mut objs, parts, &self.zbuf, &ax, frame, &pf, &cfg);

        // 4c. Optionally (`reclaim_steps`, off by default) plane-band pixels attached to a
        // sizeable object, above the plane and on a steep surface go to the object.
        // It reads and extends the merged components: `comp` is relabelled first (the root
        // of a root is itself, so `root` still applies after).
        if cfg.reclaim_steps > 0 && np > 0 {
            for c in self.comp.iter_mut() {
                *c = root.get(*c as usize).copied().unwrap_or(0);
            }
        }
        self.reclaim(&mut objs, labels, &pf, &ax, frame, &cfg);

        // 5. Keep sizeable components, find the plane each rests on; with support reasoning
        // only near-horizontal planes are supports, and what rests on none (or is too flat,
        // too tall, off its support's extent, under another support, outside the working
        // volume) is structure.
        let supports = support_on.then(|| Supports::new(&pf, extents, &cfg));
        let all_planes = vec![true; np];
        let allowed = supports.as_ref().map_or(&all_planes, |s| &s.horizontal);
        // (component index, support label, structure reason)
        let mut kept: Vec<(usize, u32, u8)> = Vec::new();
        for (ci, o) in objs.iter().enumerate() {
            if o.count == 0 {
                continue; // merged into another component
            }
            if (o.count as usize) < cfg.min_cluster_pixels {
                self.stats.small_clusters += 1;
                continue;
            }
            let support = match &supports {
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
                    match support_of(o, &pf, &here, cfg.support_contact_m, &cfg) {
                        // Its contact out of view (a box seen from above shows its top
                        // only; the image's edge or an object in front hides its foot): the
                        // horizontal plane below it, on whose extent it stands, within an
                        // object's height, where the spot under its centroid is hidden.
                        0 => match support_of(o, &pf, &here, cfg.support_max_height_m, &cfg) {
                            k if k > 0 && contact_hidden(c, &pf[k as usize - 1], frame, depth) => k,
                            _ => support_of(o, &pf, allowed, cfg.support_contact_m, &cfg),
                        },
                        k => k,
                    }
                }
                None => support_of(o, &pf, allowed, cfg.support_gap_m, &cfg),
            };
            if support_of(o, &pf, &all_planes, cfg.support_gap_m, &cfg) == 0 && plane_skin(o, &pf) {
                self.stats.plane_skins += 1;
                continue;
            }
            let reason = match &supports {
                Some(s) => judge(
                    &Candidate {
                        centroid: o.centroid(),
                        extent: o.extent(),
                        max_h: &o.max_h,
                        support,
                    },
                    &pf,
                    s,
                    &cfg,
                ),
                None if too_large(o.extent(), &cfg) => REASON_TOO_LARGE,
                None => REASON_NONE,
            };
            self.stats.structure[reason as usize] += (reason != REASON_NONE) as usize;
            kept.push((ci, support, reason));
        }
        if let Some(s) = &supports {
            self.stack(&objs, &mut kept, &pf, s, &cfg);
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

        // 6. Final labels. (Points within the threshold of a plane stay with the plane, as
        // in the paper; taking them back for adjacent objects gained less than it leaked
        // into the table on the Washington frames.)
        let mut comp_label = vec![0u16; objs.len() + 1];
        for (r, &(ci, _, _)) in kept.iter().enumerate() {
            comp_label[ci + 1] = (np + r + 1) as u16;
        }
        // Per component (before the merges): its final label.
        let label_of: Vec<u16> = root
            .iter()
            .map(|&r| comp_label.get(r as usize).copied().unwrap_or(0))
            .collect();
        for (l, &c) in labels.iter_mut().zip(&self.comp) {
            if *l == CANDIDATE {
                *l = label_of.get(c as usize).copied().unwrap_or(0);
            }
        }
        // Holes (no depth reading) inside an object, up to `MAX_HOLE` pixels across.
        fill_holes(labels, depth, w, h, np);

        // 7. The table, from the final labels. Run by run of one label (a filled hole has no
        // point; it counts as a pixel). Summed before `fill_enclosed`, which only adds
        // pixels without depth inside an object's box: it counts them as holes, and reads
        // each object's pixel count and box from here instead of a pass of its own.
        let mut acc: Vec<Acc> = (0..np + kept.len()).map(|_| Acc::new(0)).collect();
        for (v, (lrow, zrow)) in labels
            .chunks_exact(w)
            .zip(self.zbuf.chunks_exact(w))
            .enumerate()
        {
            for (l, run) in row_runs(lrow) {
                if let Some(a) = (l as usize).checked_sub(1).and_then(|k| acc.get_mut(k)) {
                    a.add_run::<true>(v, (run.start, run.end - 1), zrow, &ax, ay[v]);
                }
            }
        }
        // Larger dropouts (specular or dark patches) enclosed by one object alone.
        fill_enclosed(labels, depth, (w, h), np, &mut acc);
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
            reach_blind_border(&mut r.bbox, depth, w, h);
        }
        self.stats.planes = np;
        self.stats.objects = kept.iter().filter(|k| k.2 == REASON_NONE).count();
        tracing::debug!(stats = ?self.stats, "segmented");
        Ok(records)
    }
}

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

/// [`Segmenter::raised`] classes: a plane pixel above the thin-object threshold...
const RAISED: u8 = 1;
/// ...and a pixel outside every plane's band, less than [`THIN_MAX_M`] above its nearest.
const LOW: u8 = 2;
/// ...or higher.
const TALL: u8 = 3;
/// Thin objects (the synthetic combs, 8 mm, and scissors, 10 mm) stand lower than this above
/// their plane. Only their candidates are closed: closing taller objects' bridged the gap
/// between a can and a mug a few pixels apart on the desk_1 frames (3 of 92 objects lost).
const THIN_MAX_M: f32 = 0.025;

/// A plane within 30 degrees of parallel to the first plane counts as a support surface.
const SUPPORT_MIN_COS: f64 = 0.866;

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

/// The runs of equal values of `row`, left to right, as `(value, start..end)`: passes that
/// act per segment test each run once rather than each pixel.
fn row_runs<T: PartialEq + Copy>(row: &[T]) -> impl Iterator<Item = (T, std::ops::Range<usize>)> {
    let mut u0 = 0;
    std::iter::from_fn(move || {
        let &x = row.get(u0)?;
        let u1 = row[u0..]
            .iter()
            .position(|&y| y != x)
            .map_or(row.len(), |n| u0 + n);
        let r = u0..u1;
        u0 = u1;
        Some((x, r))
    })
}

/// Widest run of invalid pixels [`fill_holes`] closes.
const MAX_HOLE: usize = 8;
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

/// Gives runs (rows, then columns) of up to [`MAX_HOLE`] pixels without depth to the object
/// on both ends when both ends are the same object (Kinect shadows and specular dropouts
/// inside an object's silhouette).
// Inlined into the AVX2 body: its row loops then run in AVX2 lanes (0.53 -> 0.36 ms on desk_1).
#[inline(always)]
fn fill_holes(labels: &mut [u16], depth: &[u16], w: usize, h: usize, np: usize) {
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
        for ((((f, &k), &a), &l), &d) in fire.iter_mut().zip(&len).zip(&above).zip(lrow).zip(drow) {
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

/// The plane an object rests on: its lowest point lies within `[-T, gap_m]` of the
/// plane and its bulk on the camera side; the closest such plane wins (1-based label, 0 if
/// none).
fn support_of(
    o: &crate::segmenter::Acc,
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
fn plane_skin(o: &Acc, planes: &[[f32; 4]]) -> bool {
    let n = f64::from(o.count.max(1));
    let c = [0, 1, 2].map(|k| (o.sum[k] / n) as f32);
    planes.iter().zip(&o.min_h).any(|(p, &lo)| {
        let hc = p[0] * c[0] + p[1] * c[1] + p[2] * c[2] + p[3];
        hc <= 0.0 && lo >= -SKIN_DEPTH_M
    })
}

/// Pixel radius of the 3-D proximity test between components ([`merge_near`]).
const MERGE_RADIUS: isize = 3;

/// Half baseline (pixels) of the local surface normal [`Segmenter::reclaim`] tests.
const NORMAL_STEP: usize = 2;

/// [`Segmenter::reclaim`] takes a pixel only where the surface is steeper than 30 degrees to
/// the plane (`|cos| < cos 30`): table next to an object is parallel to it, an object's
/// bottom rim is not.
const RECLAIM_MAX_COS: f32 = 0.866;

/// 4-neighbours of pixel `(u, v)` in a `w x h` image, left, right, up, down, as `[u, v]`;
/// `None` where the image ends. The flood fills carry coordinates: recovering them from a
/// pixel index costs a division per pixel, which dominated their time.
#[inline(always)]
fn neighbours4(u: usize, v: usize, w: usize, h: usize) -> [Option<[u32; 2]>; 4] {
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
fn pixel_at(i: usize, w: usize) -> [u32; 2] {
    [(i % w) as u32, (i / w) as u32]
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

/// Depth-continuity tolerance of a step from a pixel at depth `z` (m) to a neighbour:
/// `continuity_m max(z, 0.5)^2` (a Kinect's depth quantisation grows with `z^2`).
#[inline(always)]
fn continuity_tol(z: f32, continuity_m: f64) -> f32 {
    let zz = (z as f64).max(0.5);
    (continuity_m * zz * zz) as f32
}

/// What [`fill_runs`] floods: the pixels labelled `want`, stepping from a filled pixel `i`
/// to a 4-neighbour `j` when `|z[j] - z[i]| <= tol[i]` (the depth-continuity test).
struct Field<'a> {
    labels: &'a [u16],
    want: u16,
    z: &'a [f32],
    tol: &'a [f32],
}

/// The first pixel from `from` on whose label `seed` accepts and that no component has
/// taken yet (`comp == 0`), in index order. Sixteen pixels at a time without a branch: the
/// scan with a branch per pixel, in the large segment function, kept its counter on the
/// stack and took 0.6 ms of a desk_1 frame.
#[inline(always)]
fn next_seed(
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
fn fill_runs(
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

/// Index of the largest of `sizes` (the first of equals), `None` if empty.
fn largest(sizes: &[usize]) -> Option<usize> {
    (0..sizes.len()).rev().max_by_key(|&k| sizes[k])
}

fn find(parent: &mut [u32], mut a: u32) -> u32 {
    while parent[a as usize] != a {
        let g = parent[parent[a as usize] as usize];
        parent[a as usize] = g;
        a = g;
    }
    a
}

/// Unites components whose pixels, within [`MERGE_RADIUS`] pixels of each other, are closer
/// in 3-D than the depth-continuity tolerance, and folds their accumulators into the lowest
/// id (so the result does not depend on scan order). Merged-away components keep count 0.
/// Returns, per component id (0: none), the id it was folded into (its own if none); `comp`
/// is not relabelled.
fn merge_near(
    objs: &mut [Acc],
    comp: &[u32],
    zbuf: &[f32],
    ax: &[f32],
    frame: &FrameHeader,
    continuity_m: f64,
) -> Vec<u32> {
    let n = objs.len();
    let mut parent: Vec<u32> = (0..=n as u32).collect();
    if n < 2 {
        return parent;
    }
    let (w, h) = (frame.width as usize, frame.height as usize);
    let ay: Vec<f32> = (0..h)
        .map(|v| ((v as f64 - frame.cy) / frame.fy) as f32)
        .collect();
    let mut any = false;
    let comp = &comp[..w * h];
    // Per pixel of a row: whether it is a component's boundary pixel (only those can be near
    // another component), found for the whole row in vector lanes first; a test per pixel
    // with a branch each was a third of this function's time.
    let mut edge = vec![0u8; w];
    // The pair of components last found near each other: once joined they stay joined,
    // so their further pixel pairs (along the rest of their common boundary) are skipped.
    let mut joined = (0u32, 0u32);
    for v in 0..h {
        let row = &comp[v * w..(v + 1) * w];
        if v == 0 || v + 1 == h || w < 3 {
            for (e, &a) in edge.iter_mut().zip(row) {
                *e = u8::from(a != 0);
            }
        } else {
            let (up, dn) = (&comp[(v - 1) * w..v * w], &comp[(v + 1) * w..(v + 2) * w]);
            edge[0] = u8::from(row[0] != 0);
            edge[w - 1] = u8::from(row[w - 1] != 0);
            for (k, e) in edge[1..w - 1].iter_mut().enumerate() {
                let a = row[k + 1];
                let inner = (row[k] == a) & (row[k + 2] == a) & (up[k + 1] == a) & (dn[k + 1] == a);
                *e = u8::from(a != 0) & u8::from(!inner);
            }
        }
        for (u, &e) in edge.iter().enumerate() {
            if e == 0 {
                continue;
            }
            let i = v * w + u;
            let a = comp[i];
            // Most boundary pixels have no other component in their window: one
            // branch-free test per window row (8 columns and `MERGE_RADIUS` rows, a
            // superset) rules that out before the radius is worked out.
            let last = (v + MERGE_RADIUS as usize).min(h - 1);
            if u >= 3 && u + 5 <= w && MERGE_RADIUS <= 3 {
                let other = (v..=last).any(|vv| {
                    let s = vv * w + u - 3;
                    comp[s..s + 8]
                        .iter()
                        .fold(false, |o, &b| o | ((b != 0) & (b != a)))
                });
                if !other {
                    continue;
                }
            }
            let z = zbuf[i];
            let p = [ax[u] * z, ay[v] * z, z];
            let zz = (z as f64).max(0.5);
            let tol = (continuity_m * zz * zz) as f32;
            let tol2 = tol * tol;
            // Pixels closer than `tol` in 3-D are at most `tol f / z` pixels apart.
            // `ceil(x)` clamped to `1..=MERGE_RADIUS` by comparisons (`ceil` is a libm call
            // on baseline x86-64).
            let x = tol as f64 * frame.fx.max(frame.fy) / z as f64;
            let r = if x > 1.0 {
                (2..MERGE_RADIUS)
                    .find(|&k| x <= k as f64)
                    .unwrap_or(MERGE_RADIUS)
            } else {
                1
            };
            // The window rows in vector lanes where all eight columns `u-3..u+5` exist (the
            // pairs' order does not matter: the roots are the lowest ids either way).
            if u >= 3 && u + 5 <= w && MERGE_RADIUS <= 3 {
                for dv in 0..=r as usize {
                    let vv = v + dv;
                    if vv >= h {
                        break;
                    }
                    let s = vv * w + u - 3;
                    let (cb, zb, ab) = (&comp[s..s + 8], &zbuf[s..s + 8], &ax[u - 3..u + 5]);
                    let ayv = ay[vv];
                    let mut hit = [false; 8];
                    let mut any_hit = false;
                    for l in 0..8 {
                        let du = l as isize - 3;
                        let inside = (-r..=r).contains(&du) & ((dv > 0) | (du > 0));
                        let (b, zj) = (cb[l], zb[l]);
                        let d = [ab[l] * zj - p[0], ayv * zj - p[1], zj - p[2]];
                        let near = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < tol2;
                        hit[l] = inside & (b != 0) & (b != a) & near;
                        any_hit |= hit[l];
                    }
                    if !any_hit {
                        continue;
                    }
                    for l in 0..8 {
                        let b = cb[l];
                        if !hit[l] || joined == (a, b) {
                            continue;
                        }
                        joined = (a, b);
                        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                        if ra != rb {
                            parent[ra.max(rb) as usize] = ra.min(rb);
                            any = true;
                        }
                    }
                }
                continue;
            }
            for dv in 0..=r {
                let vv = v as isize + dv;
                if vv >= h as isize {
                    break;
                }
                let vv = vv as usize;
                for du in -r..=r {
                    if dv == 0 && du <= 0 {
                        continue;
                    }
                    let uu = u as isize + du;
                    if uu < 0 || uu >= w as isize {
                        continue;
                    }
                    let uu = uu as usize;
                    let j = vv * w + uu;
                    let b = comp[j];
                    if b == 0 || b == a || joined == (a, b) {
                        continue;
                    }
                    let zj = zbuf[j];
                    let d = [ax[uu] * zj - p[0], ay[vv] * zj - p[1], zj - p[2]];
                    if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < tol2 {
                        joined = (a, b);
                        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                        if ra != rb {
                            parent[ra.max(rb) as usize] = ra.min(rb);
                            any = true;
                        }
                    }
                }
            }
        }
    }
    if !any {
        return parent;
    }
    let root: Vec<u32> = (0..=n as u32).map(|c| find(&mut parent, c)).collect();
    for c in 1..=n {
        let r = root[c] as usize;
        if r != c {
            let o = objs[c - 1].clone();
            objs[r - 1].merge(&o);
            objs[c - 1].count = 0;
            objs[c - 1].holes = 0;
        }
    }
    root
}

impl Segmenter {
    /// See [`SegmentConfig::min_plane_patch_m2`]. Uses `comp` and `stack` as scratch.
    // Inlined into the AVX2 body: its flood fill's block tests then run eight lanes wide.
    #[inline(always)]
    fn release_small_plane_patches(
        &mut self,
        labels: &mut [u16],
        frame: &FrameHeader,
        pf: &[[f32; 4]],
        ax: &[f32],
        ay: &[f32],
        cfg: &SegmentConfig,
    ) {
        let (w, h) = (frame.width as usize, frame.height as usize);
        let npix = w * h;
        let px = 1.0 / (frame.fx * frame.fy);
        self.comp.clear();
        self.comp.resize(npix, 0);
        // Area of each patch (index: patch id), capped at `min_plane_patch_m2` (below), and
        // its runs `[v, l, r]`: patch `c`'s are `runs[first[c]..first[c + 1]]`.
        let mut area: Vec<f64> = vec![0.0];
        let mut runs: Vec<[u32; 3]> = Vec::new();
        let mut first: Vec<usize> = vec![0, 0];
        let mut from = 0;
        let plane = |l: u16| l != 0 && l != CANDIDATE;
        while let Some(seed) = next_seed(labels, &self.comp, from, plane) {
            from = seed + 1;
            let l = labels[seed];
            let (zbuf, tol) = (&self.zbuf, &self.tol);
            // Only `area < min_plane_patch_m2` is used, and the terms are >= 0, so the sum
            // stops growing once it reaches that: the big planes then carry no serial
            // dependency through `a`.
            let cap = cfg.min_plane_patch_m2;
            let mut a = 0.0f64;
            fill_runs(
                pixel_at(seed, w),
                (w, h),
                area.len() as u32,
                &mut self.comp,
                &mut self.stack,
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
                for (&z, &a) in self.zbuf[v * w + u0..=v * w + u1].iter().zip(&ax[u0..=u1]) {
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

    /// Grows sizeable object components into adjacent plane-band pixels that are depth
    /// continuous with them and more than one noise sigma ([`kinect_sigma`]) above their
    /// plane, at most [`RECLAIM_STEPS`] pixels deep. The plane's band is symmetric, but
    /// next to an object a pixel above the plane is far more likely the object's bottom rim
    /// (or a thin object such as a phone) than table noise.
    fn reclaim(
        &mut self,
        objs: &mut [Acc],
        labels: &mut [u16],
        pf: &[[f32; 4]],
        ax: &[f32],
        frame: &FrameHeader,
        cfg: &SegmentConfig,
    ) {
        let np = pf.len();
        if np == 0 || cfg.reclaim_steps == 0 {
            return;
        }
        let (w, h) = (frame.width as usize, frame.height as usize);
        let is_plane = |l: u16| l >= 1 && (l as usize) <= np;
        let mut queue: Vec<([u32; 2], u16)> = Vec::new();
        for i in 0..w * h {
            let c = self.comp[i] as usize;
            if c == 0 || (objs[c - 1].count as usize) < cfg.min_cluster_pixels {
                continue;
            }
            let (u, v) = (i % w, i / w);
            if (u > 0 && is_plane(labels[i - 1]))
                || (u + 1 < w && is_plane(labels[i + 1]))
                || (v > 0 && is_plane(labels[i - w]))
                || (v + 1 < h && is_plane(labels[i + w]))
            {
                queue.push((pixel_at(i, w), 0));
            }
        }
        let mut head = 0;
        while head < queue.len() {
            let ([u, v], lvl) = queue[head];
            head += 1;
            if lvl as usize >= cfg.reclaim_steps {
                continue;
            }
            let (u, v) = (u as usize, v as usize);
            let i = v * w + u;
            let c = self.comp[i];
            let z = self.zbuf[i];
            let zz = (z as f64).max(0.5);
            let tol = (cfg.depth_continuity_m * zz * zz) as f32;
            for [uj, vj] in neighbours4(u, v, w, h).into_iter().flatten() {
                let (uj, vj) = (uj as usize, vj as usize);
                let j = vj * w + uj;
                if !is_plane(labels[j]) {
                    continue;
                }
                let zj = self.zbuf[j];
                if zj <= 0.0 || (zj - z).abs() > tol {
                    continue;
                }
                let p = [
                    ax[uj] * zj,
                    ((vj as f64 - frame.cy) / frame.fy) as f32 * zj,
                    zj,
                ];
                let k = labels[j] as usize - 1;
                let c4 = pf[k];
                let hgt = c4[0] * p[0] + c4[1] * p[1] + c4[2] * p[2] + c4[3];
                if hgt <= kinect_sigma(zj as f64) as f32 {
                    continue;
                }
                // Table next to an object is parallel to the plane; the object's rim is not.
                let kk = NORMAL_STEP;
                if uj < kk || uj + kk >= w || vj < kk || vj + kk >= h {
                    continue;
                }
                let pt = |uu: usize, vv: usize| {
                    let zq = self.zbuf[vv * w + uu];
                    [
                        ax[uu] * zq,
                        ((vv as f64 - frame.cy) / frame.fy) as f32 * zq,
                        zq,
                    ]
                };
                let (pl, pr, pu, pd) = (
                    pt(uj - kk, vj),
                    pt(uj + kk, vj),
                    pt(uj, vj - kk),
                    pt(uj, vj + kk),
                );
                if pl[2] <= 0.0 || pr[2] <= 0.0 || pu[2] <= 0.0 || pd[2] <= 0.0 {
                    continue;
                }
                let a = [pr[0] - pl[0], pr[1] - pl[1], pr[2] - pl[2]];
                let b = [pd[0] - pu[0], pd[1] - pu[1], pd[2] - pu[2]];
                let nn = [
                    a[1] * b[2] - a[2] * b[1],
                    a[2] * b[0] - a[0] * b[2],
                    a[0] * b[1] - a[1] * b[0],
                ];
                let ln = (nn[0] * nn[0] + nn[1] * nn[1] + nn[2] * nn[2]).sqrt();
                let cosang = (nn[0] * c4[0] + nn[1] * c4[1] + nn[2] * c4[2]).abs() / ln.max(1e-12);
                if cosang > RECLAIM_MAX_COS {
                    continue;
                }
                labels[j] = CANDIDATE;
                self.comp[j] = c;
                let acc = &mut objs[c as usize - 1];
                acc.add(uj as u32, vj as u32, p);
                for (m, q) in pf.iter().enumerate() {
                    let hq = q[0] * p[0] + q[1] * p[1] + q[2] * p[2] + q[3];
                    acc.min_h[m] = acc.min_h[m].min(hq);
                    acc.max_h[m] = acc.max_h[m].max(hq);
                }
                queue.push(([uj as u32, vj as u32], lvl + 1));
            }
        }
    }
}

/// Smallest component [`merge_overlapping`] considers (pixels).
const OVERLAP_MIN_PIXELS: u32 = 20;

/// Largest object [`merge_overlapping`] builds: footprint diagonal (m).
const MAX_OBJECT_M: f32 = 0.6;

/// Unites the parts of one object that self-occlusion cut apart (a bowl's front rim hides
/// part of its inside, the two come out as separate components). In the frame of the first
/// (dominant) plane, or of the plane most object pixels stand on if nothing stands on the
/// first (a wall) — two in-plane axes and the height above it — two components merge
/// when their height ranges overlap by half the lower one (1 cm at least), the union stays
/// object-sized ([`MAX_OBJECT_M`], [`MIXED_MAX_M`] if only one of them stands on a plane),
/// and their footprints are close: if at least one rests on no plane ([`support_of`]),
/// footprint boxes within the continuity tolerance of each other; if both stand on a
/// plane, at least half of the smaller footprint next to or under the larger
/// ([`nested_footprints`]), or the smaller a fragment of the larger (under half its pixels,
/// its lowest point [`FRAGMENT_LIFT_M`] above the larger's, its top not above it, touching
/// it in the image; union within [`MIXED_MAX_M`]), or the two are a bowl's inside and near
/// wall, tops level, touching in the image ([`rim_split`]; union within [`MIXED_MAX_M`]).
/// Greedy to a fixed point, lower ids absorbing higher ones (deterministic).
///
/// Why the stricter test when both are supported: two objects side by side on one table
/// overlap in height and have touching boxes, so the box test would join them, but their
/// footprints only meet along one edge. A part resting on nothing hangs in the air, so it
/// belongs to a neighbour: a bowl's rim cut off by self-occlusion, whose inside stands on a
/// turntable top found as a plane. Stacked parts (a bowl on the turntable) touch but do not
/// overlap in height.
// Inlined into the AVX2 body: its run loops then run in AVX2 lanes.
#[inline(always)]
fn merge_overlapping(
    objs: &mut [Acc],
    (comp, root): (&[u32], &mut [u32]),
    zbuf: &[f32],
    ax: &[f32],
    frame: &FrameHeader,
    planes: &[[f32; 4]],
    cfg: &SegmentConfig,
) {
    let n = objs.len();
    if n < 2 || planes.is_empty() {
        return;
    }
    let every = vec![true; planes.len()];
    let support: Vec<u32> = objs
        .iter()
        .map(|o| support_of(o, planes, &every, cfg.support_gap_m, cfg))
        .collect();
    let supported: Vec<bool> = support.iter().map(|&s| s != 0).collect();
    // Heights and footprints are taken in the frame of the largest plane, unless nothing
    // stands on it: seen from low, the largest is the wall behind the table, and heights
    // above a wall join nothing that belongs together. Then the plane most object pixels
    // stand on.
    let mut on = vec![0u64; planes.len()];
    for (o, &s) in objs.iter().zip(&support) {
        if let Some(c) = (s as usize).checked_sub(1).and_then(|k| on.get_mut(k))
            && o.count >= OVERLAP_MIN_PIXELS
        {
            *c += u64::from(o.count);
        }
    }
    let k = if on[0] > 0 {
        0
    } else {
        on.iter()
            .enumerate()
            .fold(0, |best, (k, &c)| if c > on[best] { k } else { best })
    };
    let plane = planes[k];
    let (w, h) = (frame.width as usize, frame.height as usize);
    let nrm = [plane[0], plane[1], plane[2]];
    let axes = in_plane_axes(nrm.map(f64::from)).map(|e| e.map(|v| v as f32));
    let [e1, e2] = axes;
    let mut lo = vec![[f32::MAX; 3]; n];
    let mut hi = vec![[f32::MIN; 3]; n];
    // Footprint of the supported parts: occupied cells of the plane's in-plane grid
    // (sorted, distinct). Only pairs of supported parts compare footprints, but a part
    // resting on nothing that joins a supported one (a bowl's cut-off front rim) brings its
    // cells, taken then ([`part_cells`]; such joins are rare): the rest of the bowl's near
    // wall lies next to the rim, not next to the inside (Washington bowl_1_1_1 when the
    // turntable top is found as a plane: the wall stayed apart).
    let mut cells: Vec<Vec<[i32; 2]>> = vec![Vec::new(); n];
    // Per part: 0 too small to take part, 1 taking part, 2 also supported (footprint).
    let role: Vec<u8> = objs
        .iter()
        .zip(&supported)
        .map(|(o, &s)| match (o.count >= OVERLAP_MIN_PIXELS, s) {
            (false, _) => 0,
            (true, false) => 1,
            (true, true) => 2,
        })
        .collect();
    // Per column, the part and cell last seen there: a cell spans several pixels of a row
    // and several rows, and a cell already seen (to the left in the run, or above in the
    // same column, by the same part) is already in the part's list. Only such repeats are
    // skipped, so the sorted, distinct lists are the same.
    let (mut above_c, mut above_u, mut above_v) = (vec![0u32; w], vec![0i32; w], vec![0i32; w]);
    // One row's in-plane coordinates and heights, and one run's cells.
    let mut q = [vec![0f32; w], vec![0f32; w], vec![0f32; w]];
    let (mut cell_u, mut cell_v, mut seen) = (vec![0i32; w], vec![0i32; w], vec![0u8; w]);
    // Run by run of one part: the bounds in registers across the run, eight lanes wide
    // (per pixel, each bound waited on the last pixel's store).
    for v in 0..h {
        let ay = ((v as f64 - frame.cy) / frame.fy) as f32;
        let (crow, zrow) = (&comp[v * w..(v + 1) * w], &zbuf[v * w..(v + 1) * w]);
        for (c, run) in row_runs(crow) {
            let c = root.get(c as usize).copied().unwrap_or(0) as usize;
            let r = c
                .checked_sub(1)
                .and_then(|k| role.get(k))
                .copied()
                .unwrap_or(0);
            if r == 0 {
                continue;
            }
            let [q0, q1, q2] = &mut q;
            let (q0, q1, q2) = (
                &mut q0[run.clone()],
                &mut q1[run.clone()],
                &mut q2[run.clone()],
            );
            for ((((x, y), t), &z), &a) in q0
                .iter_mut()
                .zip(q1.iter_mut())
                .zip(q2.iter_mut())
                .zip(&zrow[run.clone()])
                .zip(&ax[run.clone()])
            {
                let p = [a * z, ay * z, z];
                (*x, *y, *t) = (dot3(e1, p), dot3(e2, p), dot3(nrm, p) + plane[3]);
            }
            let (l, hh) = (&mut lo[c - 1], &mut hi[c - 1]);
            for (k, qk) in [&*q0, &*q1, &*q2].into_iter().enumerate() {
                (l[k], hh[k]) = run_bounds(qk, l[k], hh[k]);
            }
            if r == 2 {
                // In vector lanes: the cells, whether each repeats its left or upper
                // neighbour's; then a push per new cell only.
                let n = run.len();
                let (cu, cv) = (&mut cell_u[..n], &mut cell_v[..n]);
                for (((a, b), &x), &y) in cu.iter_mut().zip(cv.iter_mut()).zip(&*q0).zip(&*q1) {
                    (*a, *b) = (footprint_cell(x), footprint_cell(y));
                }
                let c32 = c as u32;
                let (ac, au, av) = (
                    &mut above_c[run.clone()],
                    &mut above_u[run.clone()],
                    &mut above_v[run.clone()],
                );
                let sn = &mut seen[..n];
                for k in 0..n {
                    let up = (ac[k] == c32) & (au[k] == cu[k]) & (av[k] == cv[k]);
                    let left = k > 0 && (cu[k] == cu[k - 1]) & (cv[k] == cv[k - 1]);
                    sn[k] = u8::from(up | left);
                }
                for k in 0..n {
                    if sn[k] == 0 {
                        cells[c - 1].push([cu[k], cv[k]]);
                    }
                }
                ac.fill(c32);
                au.copy_from_slice(cu);
                av.copy_from_slice(cv);
            }
        }
    }
    for c in cells.iter_mut() {
        c.sort_unstable();
        c.dedup();
    }
    // The original parts each alive part holds (for the adjacency of merged parts).
    let mut members: Vec<Vec<usize>> = (0..n).map(|c| vec![c]).collect();
    let big: Vec<usize> = (0..n)
        .filter(|&c| objs[c].count >= OVERLAP_MIN_PIXELS && lo[c][2] > 0.0)
        .collect();
    let pads: Vec<f32> = objs
        .iter()
        .map(|o| {
            let zz = (o.sum[2] / o.count.max(1) as f64).max(0.5);
            (cfg.depth_continuity_m * zz * zz) as f32
        })
        .collect();
    let mut parent: Vec<u32> = (0..=n as u32).collect();
    let mut any = false;
    // Greedy to a fixed point: a merged box can reach parts its pieces did not.
    let mut alive: Vec<usize> = big;
    loop {
        let mut changed = false;
        let mut x = 0;
        while x < alive.len() {
            let a = alive[x];
            let mut y = x + 1;
            while y < alive.len() {
                let b = alive[y];
                let (pa, pb) = (pads[a], pads[b]);
                // Footprint boxes within the tolerance of each other (most pairs fail here)...
                let boxes_near = (0..2)
                    .all(|k| lo[a][k] - pa <= hi[b][k] + pb && lo[b][k] - pb <= hi[a][k] + pa);
                if !boxes_near {
                    y += 1;
                    continue;
                }
                // ...heights overlapping by half the lower range (1 cm at least)...
                let ov = hi[a][2].min(hi[b][2]) - lo[a][2].max(lo[b][2]);
                let ra = (hi[a][2] - lo[a][2]).max(0.01);
                let rb = (hi[b][2] - lo[b][2]).max(0.01);
                let ext = |k: usize| hi[a][k].max(hi[b][k]) - lo[a][k].min(lo[b][k]);
                // ...and, where both parts stand on a plane, one footprint mostly next to or
                // under the other, or the smaller a fragment of the larger (tested last: they
                // are the costly ones, and need near boxes).
                let mixed = supported[a] != supported[b];
                let diag = ext(0).hypot(ext(1));
                let fragment = || {
                    let (small, large) = if objs[a].count <= objs[b].count {
                        (a, b)
                    } else {
                        (b, a)
                    };
                    diag <= MIXED_MAX_M
                        && 2 * objs[small].count < objs[large].count
                        && lo[small][2] >= lo[large][2] + FRAGMENT_LIFT_M
                        && hi[small][2] <= hi[large][2] + pads[small].max(pads[large])
                        && parts_touch((comp, root), w, h, objs, &members[small], &members[large])
                };
                let rim = || {
                    diag <= MIXED_MAX_M
                        && (hi[a][2] - hi[b][2]).abs() <= RIM_LEVEL_M
                        && rim_split(&objs[a], &cells[a], &objs[b], &cells[b], axes)
                        && parts_touch((comp, root), w, h, objs, &members[a], &members[b])
                };
                let near = ov >= 0.5 * ra.min(rb)
                    && diag <= if mixed { MIXED_MAX_M } else { MAX_OBJECT_M }
                    && (!(supported[a] && supported[b])
                        || nested_footprints(&cells[a], &cells[b])
                        || fragment()
                        || rim());
                if near {
                    // `a < b`: the lower id absorbs the higher.
                    parent[b + 1] = a as u32 + 1;
                    for k in 0..3 {
                        lo[a][k] = lo[a][k].min(lo[b][k]);
                        hi[a][k] = hi[a][k].max(hi[b][k]);
                    }
                    let mb = std::mem::take(&mut members[b]);
                    let cb = std::mem::take(&mut cells[b]);
                    cells[a].extend(cb);
                    if supported[a] {
                        for &m in mb.iter().filter(|&&m| !supported[m]) {
                            let grid = ((comp, &*root), zbuf, ax, frame, axes);
                            part_cells(m, &objs[m], grid, &mut cells[a]);
                        }
                    }
                    members[a].extend(mb);
                    cells[a].sort_unstable();
                    cells[a].dedup();
                    alive.remove(y);
                    any = true;
                    changed = true;
                } else {
                    y += 1;
                }
            }
            x += 1;
        }
        if !changed {
            break;
        }
    }
    if !any {
        return;
    }
    let top: Vec<u32> = (0..=n as u32).map(|c| find(&mut parent, c)).collect();
    for c in 1..=n {
        let r = top[c] as usize;
        if r != c {
            let o = objs[c - 1].clone();
            objs[r - 1].merge(&o);
            objs[c - 1].count = 0;
            objs[c - 1].holes = 0;
        }
    }
    for r in root.iter_mut() {
        *r = top.get(*r as usize).copied().unwrap_or(0);
    }
}

/// The lowest and highest of `lo`, `hi` and the values `q`, compared and selected (in eight
/// lanes for long runs): the values have no NaN, so the results are those of a pass in
/// order (up to the sign of a zero, which only meets comparisons and differences).
#[inline(always)]
fn run_bounds(q: &[f32], lo: f32, hi: f32) -> (f32, f32) {
    let (mut l, mut h) = (lo, hi);
    // Most runs are short: lanes only pay off from a few blocks on.
    if q.len() < 32 {
        for &x in q {
            l = if x < l { x } else { l };
            h = if x > h { x } else { h };
        }
        return (l, h);
    }
    let (chunks, tail) = q.as_chunks::<8>();
    let (mut l8, mut h8) = ([lo; 8], [hi; 8]);
    for b in chunks {
        for k in 0..8 {
            l8[k] = if b[k] < l8[k] { b[k] } else { l8[k] };
            h8[k] = if b[k] > h8[k] { b[k] } else { h8[k] };
        }
    }
    for &x in l8.iter().chain(tail) {
        l = if x < l { x } else { l };
    }
    for &x in h8.iter().chain(tail) {
        h = if x > h { x } else { h };
    }
    (l, h)
}

/// The components (`comp`, per pixel) and the ids they were folded into (`root`).
type Parts<'a> = (&'a [u32], &'a [u32]);

/// Part id (0: none) of pixel `i`.
fn part_at(comp: &[u32], root: &[u32], i: usize) -> usize {
    let c = comp.get(i).copied().unwrap_or(0);
    root.get(c as usize).copied().unwrap_or(0) as usize
}

/// What [`part_cells`] reads: components, depths, ray slopes per column, the frame, and the
/// plane's in-plane axes.
type FootprintGrid<'a> = (
    Parts<'a>,
    &'a [f32],
    &'a [f32],
    &'a FrameHeader,
    [[f32; 3]; 2],
);

/// `a . b` in the order [`merge_overlapping`] and [`part_cells`] both use, so that a part's
/// cells come out the same from either.
#[inline(always)]
fn dot3(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Appends to `out` the footprint cells of part `m` (0-based; its pixels are
/// `comp == m + 1`, within `o`'s box), as [`merge_overlapping`]'s pass over the image takes
/// them (unsorted, with repeats).
fn part_cells(
    m: usize,
    o: &Acc,
    ((comp, root), zbuf, ax, frame, [e1, e2]): FootprintGrid<'_>,
    out: &mut Vec<[i32; 2]>,
) {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let b = o.bbox;
    let (u1, v1) = ((b.x1 as usize).min(w), (b.y1 as usize).min(h));
    for v in (b.y0 as usize)..v1 {
        let ay = ((v as f64 - frame.cy) / frame.fy) as f32;
        for u in (b.x0 as usize)..u1 {
            let i = v * w + u;
            if part_at(comp, root, i) != m + 1 {
                continue;
            }
            let p = [ax[u] * zbuf[i], ay * zbuf[i], zbuf[i]];
            out.push([footprint_cell(dot3(e1, p)), footprint_cell(dot3(e2, p))]);
        }
    }
}

/// Largest object [`merge_overlapping`] builds from a part resting on no plane and one
/// standing on a plane: footprint diagonal (m). A cut-off rim joins its bowl; a strip along
/// a desk's edge does not chain the objects next to it into one.
const MIXED_MAX_M: f32 = 0.35;

/// How far (m) the lowest point of a part must float above the lowest point of a larger
/// neighbour for [`merge_overlapping`] to take it as a fragment of that neighbour, even
/// though both seem to rest on planes: a mug's handle (its foot 2 cm above the table) and
/// the inside of its far wall (seen over the front rim, 7-9 cm up) come out as components
/// of their own, and with several planes in view (a desk has five or six) some plane's
/// extension passes under them within the support gap. An object standing beside another
/// reaches down to the table as its neighbour does. Scenes `desk_1`: such parts split 6 of
/// the 7 misnamed mugs.
const FRAGMENT_LIFT_M: f32 = 0.015;

/// A fragment must also touch its larger neighbour in the image: pixels at most this far
/// apart along a row or column. A small thing lying on the table beyond a cap overlaps the cap's
/// height range and footprint box too, but table lies between them.
const FRAGMENT_GAP_PX: usize = 2;

/// Whether a pixel of one of the parts `xs` (0-based ids) lies within [`FRAGMENT_GAP_PX`]
/// along its row or column of a pixel of one of the parts `ys`. Visits only the boxes of
/// `xs`; called only for the rare pairs that pass every other fragment test.
fn parts_touch(
    (comp, root): Parts<'_>,
    w: usize,
    h: usize,
    objs: &[Acc],
    xs: &[usize],
    ys: &[usize],
) -> bool {
    let is_y = |j: usize| {
        let d = part_at(comp, root, j);
        d != 0 && ys.contains(&(d - 1))
    };
    for &x in xs {
        let b = objs[x].bbox;
        let (u1, v1) = ((b.x1 as usize).min(w), (b.y1 as usize).min(h));
        for v in (b.y0 as usize)..v1 {
            for u in (b.x0 as usize)..u1 {
                let i = v * w + u;
                if part_at(comp, root, i) != x + 1 {
                    continue;
                }
                let hit = (1..=FRAGMENT_GAP_PX).any(|k| {
                    (u + k < w && is_y(i + k))
                        || (u >= k && is_y(i - k))
                        || (v + k < h && is_y(i + k * w))
                        || (v >= k && is_y(i - k * w))
                });
                if hit {
                    return true;
                }
            }
        }
    }
    false
}

/// How much (m) the tops of a bowl's inside and its near outer wall may differ for
/// [`merge_overlapping`] to take them as one rim ([`rim_split`]): a bowl's rim is level.
const RIM_LEVEL_M: f32 = 0.02;

/// Whether two supported parts look like a bowl cut along its near rim: seen from close by
/// and from low, the near outer wall and the inside (seen over that rim) both reach down to
/// the table, and their footprints are the near and the far half of one ring, so neither
/// lies next to the other ([`nested_footprints`] fails: RGB-D Scenes v2 frame 00620, whose
/// bowl came out as two objects). In the plane's grid, along the camera's line of sight
/// (from the camera's foot to the pair's centroid) and across it: the farther part spans
/// across no more than the nearer one (one cell of slack) and at least
/// [`RIM_MIN_WIDTH`] of it, and the pair, front to back, fits in the nearer part's width
/// (a bowl is round). An object behind another, or beside it, fails one of these.
fn rim_split(oa: &Acc, ca: &[[i32; 2]], ob: &Acc, cb: &[[i32; 2]], axes: [[f32; 3]; 2]) -> bool {
    if ca.is_empty() || cb.is_empty() {
        return false;
    }
    let n = f64::from((oa.count + ob.count).max(1));
    let c = [0, 1, 2].map(|k| (oa.sum[k] + ob.sum[k]) / n);
    let [e1, e2] = axes.map(|e| e.map(f64::from));
    let r = [
        e1[0] * c[0] + e1[1] * c[1] + e1[2] * c[2],
        e2[0] * c[0] + e2[1] * c[1] + e2[2] * c[2],
    ];
    let len = r[0].hypot(r[1]);
    if len < 1e-6 {
        return false;
    }
    let r = [r[0] / len, r[1] / len];
    let cell = f64::from(FOOTPRINT_CELL_M);
    // [min, max] along the sight line and across it, and the mean along it, of cell centres.
    let span = |cells: &[[i32; 2]]| {
        let (mut s, mut l, mut mean) = ([f64::MAX, f64::MIN], [f64::MAX, f64::MIN], 0.0);
        for q in cells {
            let p = [
                (f64::from(q[0]) + 0.5) * cell,
                (f64::from(q[1]) + 0.5) * cell,
            ];
            let along = p[0] * r[0] + p[1] * r[1];
            let across = p[1] * r[0] - p[0] * r[1];
            s = [s[0].min(along), s[1].max(along)];
            l = [l[0].min(across), l[1].max(across)];
            mean += along;
        }
        (s, l, mean / cells.len() as f64)
    };
    let (sa, la, ma) = span(ca);
    let (sb, lb, mb) = span(cb);
    let ((_, ln), (_, lf)) = if ma <= mb {
        ((sa, la), (sb, lb))
    } else {
        ((sb, lb), (sa, la))
    };
    let width_n = ln[1] - ln[0] + cell;
    let width_f = lf[1] - lf[0] + cell;
    let depth = sa[1].max(sb[1]) - sa[0].min(sb[0]) + cell;
    lf[0] >= ln[0] - cell
        && lf[1] <= ln[1] + cell
        && width_f >= RIM_MIN_WIDTH * width_n
        && depth <= width_n + cell
}

/// Least width of a bowl's inside across the line of sight, as a fraction of its near outer
/// wall's ([`rim_split`]): the inside spans the rim.
const RIM_MIN_WIDTH: f64 = 0.6;

/// Footprint grid cell of [`merge_overlapping`] (m).
const FOOTPRINT_CELL_M: f32 = 0.02;
/// `1 / FOOTPRINT_CELL_M` in f64 (see [`footprint_cell`]).
const CELL_RECIPROCAL: f64 = 1.0 / FOOTPRINT_CELL_M as f64;

/// Cell index of in-plane coordinate `x` (m): `floor(x / FOOTPRINT_CELL_M)` by truncating
/// a shifted value (`floor` is a libm call on baseline x86-64; |x| < 100 m here). By a
/// product with the f64 reciprocal, not a division (two per footprint pixel were a tenth of
/// [`merge_overlapping`]): the cell's f32 value times that reciprocal is slightly above 1,
/// so an exact multiple of the cell still rounds to its integer, and any other f32 `x` lies
/// farther from a cell boundary than the product's rounding reaches (test
/// `reciprocal_cells_equal_division`, around every boundary within 100 m).
fn footprint_cell(x: f32) -> i32 {
    (x as f64 * CELL_RECIPROCAL + 10_000.0) as i32 - 10_000
}

/// Whether at least half of the smaller footprint's cells touch (8-neighbourhood) or lie
/// in the larger one. A bowl's front rim, cut off its inside by self-occlusion, lies along
/// the inside's footprint; two objects side by side touch along one edge only.
fn nested_footprints(a: &[[i32; 2]], b: &[[i32; 2]]) -> bool {
    let (small, large) = if a.len() <= b.len() { (a, b) } else { (b, a) };
    if small.is_empty() {
        return false;
    }
    let touching = small
        .iter()
        .filter(|c| {
            (-1..=1)
                .any(|dx| (-1..=1).any(|dy| large.binary_search(&[c[0] + dx, c[1] + dy]).is_ok()))
        })
        .count();
    2 * touching >= small.len()
}

/// Largest enclosed dropout [`fill_enclosed`] gives to an object, as a fraction of the
/// object's own pixels.
const MAX_ENCLOSED_FRACTION: f64 = 0.5;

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
// Inlined into the AVX2 body: its row scans then run in AVX2 lanes.
#[inline(always)]
fn fill_enclosed(
    labels: &mut [u16],
    depth: &[u16],
    (w, h): (usize, usize),
    np: usize,
    acc: &mut [Acc],
) {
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
    use super::*;
    use rand::Rng;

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

    /// The division [`footprint_cell`] replaced.
    fn cell_by_division(x: f32) -> i32 {
        (x as f64 / FOOTPRINT_CELL_M as f64 + 10_000.0) as i32 - 10_000
    }

    #[test]
    fn reciprocal_cells_equal_division() {
        let mut checked = 0u32;
        // Every cell boundary within +-100 m and the 16 f32 values around each, where a
        // rounding difference would show; then a spread of ordinary values.
        for k in -5_000i64..=5_000 {
            let x0 = (k as f64 * FOOTPRINT_CELL_M as f64) as f32;
            for d in -8i32..=8 {
                let x = f32::from_bits((x0.to_bits() as i32).wrapping_add(d) as u32);
                if !x.is_finite() || x.abs() >= 100.0 {
                    continue;
                }
                assert_eq!(footprint_cell(x), cell_by_division(x), "x = {x:e}");
                assert_eq!(
                    footprint_cell(x),
                    (x as f64 / FOOTPRINT_CELL_M as f64).floor() as i32
                );
                checked += 1;
            }
        }
        for i in 0..1_000_000u32 {
            let x = -100.0 + 200.0 * (i as f32 / 1_000_000.0);
            assert_eq!(footprint_cell(x), cell_by_division(x), "x = {x:e}");
            checked += 1;
        }
        assert_eq!(footprint_cell(0.0), 0);
        assert_eq!(footprint_cell(-1e-7), -1);
        assert!(checked > 1_100_000);
    }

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
