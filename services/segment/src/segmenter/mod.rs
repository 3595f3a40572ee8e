//! The segment stage: planes, then objects, written as a full-resolution label image.
//!
//! [`Segmenter::segment`] runs the steps in order, one module each: [`planes`] (the planes,
//! largest first, from the downsampled cloud), [`classify`] (each pixel a plane's, a
//! candidate's or nobody's), [`components`] (the candidates' depth-continuous 4-connected
//! components), [`merges`] (components that are one object), [`records`] (which become
//! segments, resting on which plane, and the table) and [`fills`] (pixels without depth
//! given to the object around them). The per-pixel passes are kernels compiled for the
//! baseline target and for AVX2, chosen at run time (`crate::simd`, `SIMD.md`).

// Index loops over parallel per-pixel buffers read clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

mod classify;
mod components;
mod fills;
mod merges;
mod planes;
mod records;

pub(crate) use planes::in_plane_axes;

use crate::SupportMode;
use crate::support::Supports;
use crate::{Cloud, CloudParams, SegmentConfig, SegmentError};
use depthflow_contract::{FrameHeader, REASON_MAX, REASON_NONE, SegmentRecord};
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
    /// Components that are a plane's own surface outside its band (`records::plane_skin`).
    pub plane_skins: usize,
    /// Segments that did not fit in the table (`MAX_SEGMENTS`; objects first, then the
    /// largest are kept).
    pub dropped_segments: usize,
    /// Segments marked structure by the support test, per reason code (index = `REASON_*`).
    pub structure: [usize; REASON_MAX as usize + 1],
}

/// Segments depth frames; holds the scratch buffers between frames.
pub struct Segmenter {
    cfg: SegmentConfig,
    cloud: Cloud,
    rest: Cloud,
    keep: Vec<bool>,
    comp: Vec<u32>,
    zbuf: Vec<f32>,
    /// Per pixel: the depth-continuity tolerance of a step from it
    /// ([`components::continuity_tol`]).
    tol: Vec<f32>,
    /// Per pixel, for [`SegmentConfig::thin_close_px`]: `classify::RAISED`, `LOW`, `TALL` or 0.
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
        self.stats.cloud_points = self.cloud.len();

        // 2. Planes, largest first ([`planes`]).
        let support_on = cfg.support == SupportMode::Required && !cfg.single_object;
        let (planes, extents) = self.find_planes(frame, &cfg, support_on, &mut rng)?;
        let np = planes.len();

        // 3. Full-resolution classification: plane, background, or object candidate
        // ([`classify`]).
        let (w, h) = (frame.width as usize, frame.height as usize);
        let (fx, fy, cx, cy) = (frame.fx, frame.fy, frame.cx, frame.cy);
        let pf: Vec<[f32; 4]> = planes
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32, p[3] as f32])
            .collect();
        self.zbuf.clear();
        self.zbuf.resize(npix, 0.0);
        let ax: Vec<f32> = (0..w).map(|u| ((u as f64 - cx) / fx) as f32).collect();
        let ay: Vec<f32> = (0..h).map(|v| ((v as f64 - cy) / fy) as f32).collect();
        let thin_on = cfg.thin_close_px > 0 && np > 0;
        self.raised.clear();
        self.raised.resize(if thin_on { npix } else { 0 }, 0);
        let rays = Rays {
            ax: &ax,
            ay: &ay,
            unit: frame.depth_unit_m,
        };
        classify::classify_pixels(
            depth,
            labels,
            &mut self.zbuf,
            &mut self.raised,
            &pf,
            &rays,
            &cfg,
        );

        // Once per pixel here rather than per step of the flood fills below.
        components::continuity_tols(&self.zbuf, cfg.depth_continuity_m, &mut self.tol);

        // 3b. Small plane patches (slices of objects in a plane's band) are candidates, unless
        // they hug the plane (the plane seen through a hole in an object).
        if cfg.min_plane_patch_m2 > 0.0 && np > 0 {
            let scratch = (&mut self.comp, &mut self.stack);
            let field = (&self.zbuf[..], &self.tol[..]);
            classify::release_small_plane_patches(labels, scratch, field, frame, &pf, &rays, &cfg);
        }

        // 3c. Thin objects: raised plane pixels in the closing of the low candidates, away
        // from the taller ones.
        if thin_on {
            classify::close_thin(labels, &self.raised, (w, h), cfg.thin_close_px);
        }

        // 4. Objects: 4-connected components of candidates with a depth-continuity test
        // ([`components`]).
        self.comp.clear();
        self.comp.resize(npix, 0);
        let field = (&self.zbuf[..], &self.tol[..]);
        let mut objs =
            components::components(labels, &mut self.comp, &mut self.stack, field, &pf, &rays);

        // 4b. Components that come within the continuity tolerance of each other in 3-D
        // (within a few pixels in the image) are one object: Kinect edge dropouts and
        // self-occlusion (a bowl's rim in front of its inside) break 4-connectivity
        // ([`merges`]). `root[c]`: the component that component `c` (in `comp`) joined;
        // `comp` itself is relabelled only if `reclaim` runs (two passes over the image
        // saved).
        let mut root = merges::merge_near(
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
        merges::merge_overlapping(&mut objs, parts, &self.zbuf, &ax, frame, &pf, &cfg);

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
        // volume) is structure ([`records`]).
        let supports = support_on.then(|| Supports::new(&pf, extents, &cfg));
        let kept = self.keep_components(&objs, &pf, supports.as_ref(), frame, depth, &cfg);

        // 6. Final labels. (Points within the threshold of a plane stay with the plane, as
        // in the paper; taking them back for adjacent objects gained less than it leaked
        // into the table on the Washington frames.)
        records::final_labels(labels, &self.comp, &root, &kept, np, objs.len());
        // Holes (no depth reading) inside an object, up to `MAX_HOLE` pixels across
        // ([`fills`]).
        fills::fill_holes(labels, depth, w, h, np);

        // 7. The table, from the final labels. Summed before `fill_enclosed`, which only
        // adds pixels without depth inside an object's box: it counts them as holes, and
        // reads each object's pixel count and box from here instead of a pass of its own.
        let mut acc = records::sum_rows(labels, &self.zbuf, &rays, np + kept.len());
        // Larger dropouts (specular or dark patches) enclosed by one object alone.
        fills::fill_enclosed(labels, depth, (w, h), np, &mut acc);
        let records = records::records(&acc, &kept, &objs, &pf, depth, (w, h));
        self.stats.planes = np;
        self.stats.objects = kept.iter().filter(|k| k.2 == REASON_NONE).count();
        tracing::debug!(stats = ?self.stats, "segmented");
        Ok(records)
    }
}

/// Ray slopes per column (`ax`, `(u - cx) / fx`) and row (`ay`), and the depth unit (m):
/// pixel `(u, v)` at depth `z` is the point `(ax[u] z, ay[v] z, z)`.
struct Rays<'a> {
    ax: &'a [f32],
    ay: &'a [f32],
    unit: f64,
}

/// A component kept for the table: (component index, support label, structure reason).
type Kept = (usize, u32, u8);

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

fn find(parent: &mut [u32], mut a: u32) -> u32 {
    while parent[a as usize] != a {
        let g = parent[parent[a as usize] as usize];
        parent[a as usize] = g;
        a = g;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use depthflow_synth::{SceneConfig, render};

    /// Every kernel's AVX2 copy gives the baseline copy's labels and table, bit for bit
    /// (synthetic scenes with thin objects, so every step runs; on a CPU without AVX2 both
    /// runs take the baseline copies).
    #[test]
    fn avx2_kernels_equal_the_baseline() {
        let cfg = SegmentConfig::default();
        let mut objects = 0;
        for i in 0..6 {
            let s = render(43, i, &SceneConfig::default());
            let mut f = FrameHeader {
                width: s.width,
                height: s.height,
                depth_unit_m: s.depth_unit_m,
                ..Default::default()
            };
            f.set_intrinsics(s.intrinsics);
            let run = || {
                let mut seg = Segmenter::new(cfg.clone());
                let mut labels = vec![0u16; s.depth.len()];
                let table = seg.segment(&f, &s.depth, &mut labels).unwrap();
                let bits: Vec<Vec<u32>> = table
                    .iter()
                    .map(|r| {
                        let floats = r.centroid.iter().chain(&r.extent).chain(&r.plane);
                        floats.map(|x| x.to_bits()).collect()
                    })
                    .collect();
                (labels, table, bits, seg.stats().clone())
            };
            let fast = run();
            let base = crate::simd::baseline_only(run);
            assert_eq!(fast.0, base.0, "frame {i}: labels");
            assert_eq!(fast.1, base.1, "frame {i}: table");
            assert_eq!(fast.2, base.2, "frame {i}: table bits");
            assert_eq!(fast.3, base.3, "frame {i}: stats");
            objects += fast.3.objects;
        }
        assert!(objects >= 6, "only {objects} objects in 6 frames");
    }
}
