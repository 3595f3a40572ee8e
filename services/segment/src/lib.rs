//! depthflow segment stage library (paper section 3.2: Rafique, Jalal, Kim 2020).
//!
//! Planes (floor, table, walls) are peeled off a downsampled point cloud with a modified
//! MLESAC ([`PlaneMethod::Mmlesac`], the paper's Algorithm 1; MLESAC and RANSAC are there
//! for comparison, see `PLANES.md`), then the remaining full-resolution pixels are cut into
//! objects by image-grid connected components with a depth-continuity test. Components are
//! then joined where one object was cut in pieces: pieces closer in 3-D than the continuity
//! tolerance (within a few pixels; Kinect edge dropouts), and pieces that rest on no plane
//! and overlap in height above the dominant plane with nearly touching footprints
//! (self-occlusion: a bowl's front wall hides the rim from its inside while the bowl stands
//! on a turntable too small to be a plane), and small pieces that touch a larger one in the
//! image and float above its foot within its height (a mug's handle, the inside of its far
//! wall seen over the front rim). Dropouts enclosed by one object are given to it.
//! Each object is given the plane it rests on.
//!
//! [`Segmenter::segment`] is the one entry point of both the live stage and the offline
//! tool: it is deterministic (the RNG is reseeded from [`SegmentConfig::seed`] every frame,
//! no threads).

mod cloud;
mod mask;
mod plane;
mod segmenter;
mod simd;
mod stage;
mod support;

pub use cloud::{Cloud, CloudParams, kinect_sigma, threshold_at};
pub use plane::{
    FitParams, PlaneFit, fit_least_squares, fit_plane, iteration_bound, normal_angle_deg, orient,
};
pub use segmenter::{SegmentStats, Segmenter};
pub use stage::{SegmentStage, segment_into};
pub use support::SupportMode;

use depthflow_contract::ContractError;

/// Errors of the segment stage.
#[derive(Debug, thiserror::Error)]
pub enum SegmentError {
    #[error("frame `{stem}` (sequence {sequence}): {source}")]
    Frame {
        stem: String,
        sequence: u64,
        source: ContractError,
    },
    #[error("label buffer has {found} elements, the frame has {expected} pixels")]
    LabelLength { found: usize, expected: usize },
    #[error("too few points to fit a plane: {0} (need 3)")]
    TooFewPoints(usize),
    #[error("no plane hypothesis among {points} points: {samples} samples were degenerate")]
    Degenerate { points: usize, samples: usize },
    #[error("invalid segment config: {0}")]
    Config(String),
}

/// Which robust estimator fits the planes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlaneMethod {
    /// The paper's modified MLESAC (Algorithm 1).
    #[default]
    Mmlesac,
    /// Torr & Zisserman's MLESAC.
    Mlesac,
    /// Fischler & Bolles' RANSAC (inlier count).
    Ransac,
}

impl std::str::FromStr for PlaneMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "mmlesac" => Ok(PlaneMethod::Mmlesac),
            "mlesac" => Ok(PlaneMethod::Mlesac),
            "ransac" => Ok(PlaneMethod::Ransac),
            o => Err(format!(
                "unknown plane method `{o}` (mmlesac|mlesac|ransac)"
            )),
        }
    }
}

impl std::fmt::Display for PlaneMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PlaneMethod::Mmlesac => "mmlesac",
            PlaneMethod::Mlesac => "mlesac",
            PlaneMethod::Ransac => "ransac",
        })
    }
}

/// Downsampling kernel of the paper's eq. 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kernel {
    /// Mean of the block's valid depths.
    #[default]
    Box,
    /// The block's centre pixel.
    Nearest,
}

/// Configuration of the segment stage. Distances in metres; thresholds follow the Kinect v1
/// noise model ([`kinect_sigma`]) so they hold at any range, not just for one dataset.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentConfig {
    pub method: PlaneMethod,
    /// The RNG is reseeded from this at the start of every frame.
    pub seed: u64,
    /// Plane inlier threshold floor (m); the threshold at range `z` is
    /// `max(threshold_m, noise_sigmas * kinect_sigma(z))`.
    pub threshold_m: f64,
    /// Multiple of the depth noise sigma used as threshold (0: constant `threshold_m`).
    pub noise_sigmas: f64,
    /// Block size of the cloud the planes are fitted on (labels stay full resolution).
    pub downsample: usize,
    pub downsample_kernel: Kernel,
    /// Most planes extracted per frame.
    pub max_planes: usize,
    /// A plane needs at least this fraction of the in-range cloud...
    pub min_plane_fraction: f64,
    /// ...and at least this many (downsampled) points...
    pub min_plane_points: usize,
    /// ...and at least this area (m^2), so object faces are not taken for planes...
    pub min_plane_area_m2: f64,
    /// ...and, unless it is within 30 degrees of parallel to the first plane (a support
    /// such as a turntable top or a shelf, which must stay a plane so objects on it come
    /// apart from it), its largest connected piece of inliers must span at least this far
    /// (m) along one in-plane axis (5th to 95th percentile). A cereal box's front (0.19 x
    /// 0.27 m, 0.05 m^2) passes the area test; walls span more than any object in front of
    /// them. A plane failing only this test is not extracted, its points stay object
    /// candidates, and the search goes on for the next plane.
    pub min_plane_span_m: f64,
    /// Points beyond this range are background.
    pub max_range_m: f64,
    /// Smaller connected components are dropped.
    pub min_cluster_pixels: usize,
    /// Neighbouring pixels are connected if their depths differ by less than
    /// `depth_continuity_m * max(z, 0.5)^2` (quantisation of a Kinect grows with `z^2`).
    pub depth_continuity_m: f64,
    /// An object rests on a plane if its lowest point is within this height above it.
    pub support_gap_m: f64,
    /// Plane-band pixels next to an object, depth continuous with it, more than one noise
    /// sigma above the plane and on a surface steeper than 30 degrees to it are given to the
    /// object, up to this many pixels deep (0: off, the default). On the synthetic scenes
    /// (exact ground truth) 8 raises the mean object IoU from 0.86 to 0.89 (the objects'
    /// bottom rims); on the real Washington frames it only adds pixels outside the masks
    /// (0.878 -> 0.834 with 8): real Kinect depth silhouettes are already about a pixel
    /// wider than the objects, so the band next to them is sensor bleed, not object.
    pub reclaim_steps: usize,
    /// Thin objects (a comb, scissors: 8-10 mm) stand partly inside their plane's band: the
    /// noise puts some of their pixels above the band (object candidates) and the rest in
    /// it. Plane pixels higher above their plane than
    /// `max(thin_threshold_m, thin_sigmas * kinect_sigma(z))` ("raised") go to the
    /// candidates where they lie in the morphological closing, by a square of
    /// `2 thin_close_px + 1` pixels, of the low candidates (less than 2.5 cm above their
    /// nearest plane) and farther than `thin_close_px` from every taller candidate (0: off).
    /// A closing fills gaps between candidates and does not grow past an object's outline,
    /// so the pixel or two of depth that a Kinect's block matching blends between an object
    /// and the table behind it (raised too) stays with the plane.
    ///
    /// Measured on 100 synthetic scenes, mean object IoU 0.872 -> 0.900 (combs 0.585 ->
    /// 0.750, scissors 0.585 -> 0.689); Washington full frames 0.8778 -> 0.8776. Tried and
    /// left: a plain narrower band (plane pixels above 2 sigma become candidates) gave
    /// 0.924 on the synthetic scenes but 0.845 on the real frames, because it gives the
    /// blended rim to the objects (the phone frames lost 0.08). Closing all candidates, not
    /// only the low ones, bridged a soda can and a mug a few pixels apart in desk_1 (found
    /// 77 -> 74 of 92 objects).
    pub thin_close_px: usize,
    pub thin_threshold_m: f64,
    pub thin_sigmas: f64,
    /// A plane is an infinite band: where it cuts through an object (a shelf's plane through
    /// a mug) the slice falls inside the band too. Plane pixels are grouped into depth-
    /// continuous 4-connected patches, and patches smaller than this area (m^2) go back to
    /// the object candidates (0: off). The slices are small and not connected to the
    /// plane's own surface; the band under an object joins the table's patch and stays.
    /// A small patch that hugs the plane (the table seen through a ring handle) stays a
    /// plane too, see `COPLANAR_PATCH_REL` in the segmenter, unless it is a patch of a
    /// secondary plane standing above the first one (a cap's brim, `RAISED_PATCH_M`).
    pub min_plane_patch_m2: f64,
    /// Turntable mode: keep only the object cluster nearest the image centre (the larger on ties).
    pub single_object: bool,
    pub max_iterations: usize,
    pub confidence: f64,
    /// MMLESAC stops by the inlier fraction under its guided sampler
    /// ([`FitParams::guided_bound`]; false: the plain fraction, which ran the small planes'
    /// fits to `max_iterations`).
    pub guided_bound: bool,
    /// Hypotheses are scored on this many random points (see [`FitParams::score_points`]).
    pub score_points: usize,
    /// Support reasoning (see the `support` module): `required` keeps as objects only the
    /// segments that rest on a near-horizontal plane, on its extent, with an object's height,
    /// inside the working volume; the others become structure, never described. `off`: the
    /// paper's segmentation, every cluster an object. Not applied in `single_object` mode.
    pub support: SupportMode,
    /// Camera-frame direction taken for "up" before any plane is seen (default: the image's
    /// up, `-y`; a camera mounted sideways or upside down says so here).
    pub support_up: [f64; 3],
    /// Gravity's "up" is the normal of the largest plane within this angle (degrees) of
    /// `support_up`. A camera looking down at a table by `p` degrees sees its normal `p`
    /// degrees from the image's up and a wall's at `90 + p`, so up to 80 keeps tables seen
    /// from as steeply as 80 degrees and never a wall the camera looks down on.
    pub support_up_prior_deg: f64,
    /// Planes whose normal lies within this angle (degrees) of gravity are supports.
    pub support_max_tilt_deg: f64,
    /// An object rests on a support when its lowest point lies at most this far above it
    /// (m). Wider than `support_gap_m` (which decides merges): seen from steeply above, a
    /// can's side falls apart into pieces smaller than `min_cluster_pixels` and its lid
    /// floats up to its height above the table.
    pub support_contact_m: f64,
    /// An object's highest point lies at least this far above its support (m): below it,
    /// paper, a cable lying flat, a piece of the table. The thinnest known objects (a comb,
    /// scissors, a phone lying flat) stand 8-10 mm high.
    pub support_min_height_m: f64,
    /// ...and at most this far (m).
    pub support_max_height_m: f64,
    /// An object's box is at most this long on any side (m): a wall's piece, a chair, a
    /// table's edge is not an object. (The descriptor stage applied this before; structure
    /// decisions now all live here.)
    pub max_object_extent_m: f64,
    /// An object's centroid, dropped onto its support, lies inside the support's extent (the
    /// convex hull of its inliers) or at most this far outside it (m).
    pub support_extent_margin_m: f64,
    /// A segment wholly under another support's extent (under the table) is structure...
    pub support_reject_under: bool,
    /// ...when that support lies at least this far (m) above the segment's own support.
    pub support_under_gap_m: f64,
    /// The working volume: objects whose centroid lies nearer or farther from the camera
    /// than these (m) are structure.
    pub volume_min_range_m: f64,
    pub volume_max_range_m: f64,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        SegmentConfig {
            method: PlaneMethod::Mmlesac,
            seed: 0x5e6_2020,
            threshold_m: 0.005,
            noise_sigmas: 3.0,
            downsample: 4,
            downsample_kernel: Kernel::Box,
            max_planes: 6,
            min_plane_fraction: 0.02,
            min_plane_points: 100,
            min_plane_area_m2: 0.05,
            min_plane_span_m: 0.35,
            max_range_m: 4.0,
            min_cluster_pixels: 150,
            depth_continuity_m: 0.02,
            support_gap_m: 0.03,
            reclaim_steps: 0,
            thin_close_px: 5,
            thin_threshold_m: 0.0015,
            thin_sigmas: 1.5,
            min_plane_patch_m2: 0.01,
            single_object: false,
            max_iterations: 500,
            confidence: 0.99,
            guided_bound: true,
            score_points: 2048,
            support: SupportMode::Required,
            support_up: [0.0, -1.0, 0.0],
            support_up_prior_deg: 80.0,
            support_max_tilt_deg: 15.0,
            support_contact_m: 0.05,
            support_min_height_m: 0.006,
            support_max_height_m: 0.6,
            max_object_extent_m: 0.6,
            support_extent_margin_m: 0.05,
            support_reject_under: true,
            support_under_gap_m: 0.25,
            volume_min_range_m: 0.3,
            volume_max_range_m: 3.5,
        }
    }
}

impl SegmentConfig {
    /// The per-plane fit parameters this config implies.
    pub fn fit_params(&self) -> FitParams {
        FitParams {
            threshold_m: self.threshold_m,
            max_iterations: self.max_iterations,
            confidence: self.confidence,
            score_points: self.score_points,
            guided_bound: self.guided_bound,
            ..FitParams::default()
        }
    }

    pub fn validate(&self) -> Result<(), SegmentError> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let bad = |m: String| Err(SegmentError::Config(m));
        if !pos(self.threshold_m) {
            return bad(format!("threshold_m {} must be > 0", self.threshold_m));
        }
        if !(self.noise_sigmas.is_finite() && self.noise_sigmas >= 0.0) {
            return bad(format!("noise_sigmas {} must be >= 0", self.noise_sigmas));
        }
        if self.downsample == 0 || self.downsample > 64 {
            return bad(format!("downsample {} must be 1..=64", self.downsample));
        }
        if !pos(self.max_range_m) {
            return bad(format!("max_range_m {} must be > 0", self.max_range_m));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return bad(format!("confidence {} must be in (0, 1)", self.confidence));
        }
        if self.max_iterations == 0 {
            return bad("max_iterations must be >= 1".into());
        }
        if self.reclaim_steps > 64 {
            return bad(format!(
                "reclaim_steps {} must be <= 64",
                self.reclaim_steps
            ));
        }
        if !(self.min_plane_patch_m2.is_finite() && self.min_plane_patch_m2 >= 0.0) {
            return bad(format!(
                "min_plane_patch_m2 {} must be >= 0",
                self.min_plane_patch_m2
            ));
        }
        if self.thin_close_px > 64 {
            return bad(format!(
                "thin_close_px {} must be <= 64",
                self.thin_close_px
            ));
        }
        let up = self.support_up;
        if !up.iter().all(|v| v.is_finite()) || up.iter().map(|v| v * v).sum::<f64>() < 1e-12 {
            return bad(format!("support_up {up:?} must be a non-zero direction"));
        }
        for (name, v) in [
            ("support_up_prior_deg", self.support_up_prior_deg),
            ("support_max_tilt_deg", self.support_max_tilt_deg),
        ] {
            if !(v.is_finite() && (0.0..=90.0).contains(&v)) {
                return bad(format!("{name} {v} must be in 0..=90 degrees"));
            }
        }
        if !(self.support_min_height_m <= self.support_max_height_m
            && self.volume_min_range_m < self.volume_max_range_m)
        {
            return bad(format!(
                "support_min_height_m {} must be <= support_max_height_m {}, volume_min_range_m {} < volume_max_range_m {}",
                self.support_min_height_m,
                self.support_max_height_m,
                self.volume_min_range_m,
                self.volume_max_range_m
            ));
        }
        for (name, v) in [
            ("support_min_height_m", self.support_min_height_m),
            ("support_max_height_m", self.support_max_height_m),
            ("max_object_extent_m", self.max_object_extent_m),
            ("support_under_gap_m", self.support_under_gap_m),
            ("support_contact_m", self.support_contact_m),
            ("support_extent_margin_m", self.support_extent_margin_m),
            ("volume_min_range_m", self.volume_min_range_m),
            ("volume_max_range_m", self.volume_max_range_m),
            ("thin_threshold_m", self.thin_threshold_m),
            ("thin_sigmas", self.thin_sigmas),
            ("min_plane_fraction", self.min_plane_fraction),
            ("min_plane_area_m2", self.min_plane_area_m2),
            ("min_plane_span_m", self.min_plane_span_m),
            ("depth_continuity_m", self.depth_continuity_m),
            ("support_gap_m", self.support_gap_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} {v} must be >= 0"));
            }
        }
        Ok(())
    }
}
