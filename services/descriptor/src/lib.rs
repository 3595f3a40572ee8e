//! depthflow descriptor stage library: depth kernel descriptors (paper section 3.3).
//!
//! For every object segment: five families of kernel descriptors (Bo, Ren, Fox, NIPS 2010 and
//! IROS 2011, constants of their KDES 2.0 release), pooled into one vector.
//!
//! * **gradient** (eq. 13-14): depth gradients from a σ = 0.8 derivative-of-Gaussian filter,
//!   16x16 patches on a stride-8 grid, orientation basis 10x10 on [-1,1]² (γ_o = 5), position
//!   basis 5x5 on [0,1]² (γ_s = 3), 2,500 → 200 dims by kernel PCA;
//! * **lbp** (eq. 15): 3x3 binary patterns of depth weighted by the local standard deviation,
//!   all 256 patterns x 25 positions (γ_b = 3, γ_s = 3), 6,400 → 200 dims;
//! * **shape**: spin/normal kernel descriptor on 40-pixel patches (normals by PCA in an 11x11
//!   window, spin coordinates basis 5 radii x 10 heights over 0-5 cm and ±5 cm with γ = 300,
//!   normal-angle basis of 8 angles with γ = 3, 400 → 200 dims) plus the compactness ratio of
//!   eq. 17-18;
//! * **size**: distances from each large patch's centre point to up to 1,600 object points,
//!   basis of 100 distances over 0-1 m, γ = 30, → 50 dims; plus the segment's principal extents
//!   and metric area;
//! * **kpca** (eq. 16): the 25 largest eigenvalues of a Gaussian kernel matrix over the
//!   segment's subsampled point cloud.
//!
//! Patch descriptors of the first four families are pooled by EMK over k-means codebooks on a
//! 1x1, 2x2, 3x3 spatial pyramid over the segment's box; each pooled block is L2-normalised.
//!
//! All joint basis kernels are Kronecker products, so the kernel PCA of each is computed from
//! the eigendecompositions of its small factors ([`basis`] explains why that is exact).
//!
//! Deviations from the paper, each chosen for metric, viewpoint-robust features:
//! * Gradients and LBP standard deviations are in "depth metres per lateral metre at 1 m"
//!   (metres per pixel times fx): a fixed scale, so adding a constant depth leaves them
//!   unchanged, and a KDES contrast constant means the same on any sensor resolution.
//! * Depth outside the object mask is filled from the object's border before filtering, so
//!   gradients describe the object's surface, not the jump to whatever lies behind it (which
//!   differs between real and synthetic scenes).
//! * The size and kpca families carry absolute metric information (distances, extents,
//!   spectrum of a 3 cm Gaussian kernel); the paper's scale-pyramid patches are not used: the
//!   size family is metric already.

mod basis;
mod emk;
mod extract;
mod kernels;
mod prep;
mod stage;

use depthflow_contract::{
    FAMILY_GRADIENT, FAMILY_KPCA, FAMILY_LBP, FAMILY_SHAPE, FAMILY_SIZE, FamilyRange, FrameHeader,
    Intrinsics, PixelBox, SEGMENT_OBJECT, SegmentRecord, SegmentRef,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use emk::Codebook;
pub use kernels::{KDES_DIM, SIZE_DIM};
pub use stage::{DescriptorStage, describe_frame};

/// Number of kernel-PCA eigenvalues in the kpca family.
pub const KPCA_COUNT: usize = 25;
/// Global values appended to the shape block: compactness, then (with
/// [`DescriptorConfig::curvature`]) the two principal curvatures.
pub const SHAPE_EXTRA: usize = 1;
/// The principal curvatures appended to the shape block with [`DescriptorConfig::curvature`].
pub const CURVATURE_COUNT: usize = 2;
/// Global values appended to the size block: three principal extents and sqrt(area), scaled.
pub const SIZE_EXTRA: usize = 4;
/// Extents and sqrt(area) are multiplied by this (decimetres) so they sit near the unit range of
/// the normalised blocks.
pub const METRIC_SCALE: f32 = 10.0;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum DescriptorError {
    #[error("invalid object view: {0}")]
    View(String),
    #[error("segment has {found} pixels with valid depth, at least {min} are needed")]
    TooFewPixels { found: usize, min: usize },
    #[error("invalid descriptor config: {0}")]
    Config(String),
    #[error("descriptor model: {0}")]
    Model(String),
    #[error("codebook learning: {0}")]
    Learn(String),
    #[error("numerical failure: {0}")]
    Numeric(String),
}

/// Which families are computed (the paper's "number of kernels" experiments).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(default, deny_unknown_fields)]
pub struct Families {
    pub gradient: bool,
    pub lbp: bool,
    pub shape: bool,
    pub size: bool,
    pub kpca: bool,
}

impl Default for Families {
    fn default() -> Self {
        Self {
            gradient: true,
            lbp: true,
            shape: true,
            size: true,
            kpca: true,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct DescriptorConfig {
    pub families: Families,
    /// Words per family codebook (KDES 2.0 uses 1,000; 200 is the default here, see the report
    /// of `tests/washington.rs`).
    pub codebook_size: usize,
    /// Gradient/LBP patch side and grid stride, pixels (KDES 2.0: 16, 8).
    pub patch_size: u32,
    pub stride: u32,
    /// Spin/size patch side and stride, pixels.
    pub shape_patch_size: u32,
    pub shape_stride: u32,
    /// Spin patches use every n-th pixel in each direction.
    pub shape_sample_step: u32,
    /// Points sampled from the object for the size family and global geometry.
    pub max_size_points: usize,
    /// Spatial pyramid levels (cells per side).
    pub pyramid: Vec<u32>,
    /// Points and kernel width (metres) of the kpca family.
    pub kpca_points: usize,
    pub kpca_sigma_m: f64,
    /// Segments with fewer valid depth pixels are rejected.
    pub min_valid_pixels: usize,
    pub kmeans_iterations: usize,
    /// Patches per family used for k-means (a seeded random subset).
    pub kmeans_max_samples: usize,
    /// Factor on the global values (compactness, extents, area, kpca spectrum). The pooled
    /// blocks span thousands of dimensions, so a linear or nearest-neighbour method can fit
    /// the training views on them alone and ignore 30 metric values — the ones that carry
    /// over to a new viewpoint (a new video's camera elevation changes the pooled
    /// appearance, not the object's size). Weighting them makes them count. Leave-video-out
    /// linear SVM (scikit-learn `LinearSVC`, Washington apple/ball/bowl): weight 1: 91.3 %
    /// (apple video 4: 21 %), 3: 95.3 %, 4: 98.9 %, 5 and above: 100 %.
    ///
    /// Too much weight and size is all that counts: a real cap seen nearer and more from
    /// above has a rounder footprint, close to a bowl's extents, and was called `bowl`.
    /// Default 4 (8 until 2026-12-17), chosen on new views of a real scene: trained as the
    /// scenes must-show trains (`washington-object` + Scenes desk_1 + `synthetic:1`) on one
    /// half of desk_1 (frames 1-49 or 51-97 of the camera's sweep) and evaluated on the
    /// other, `named` (mean of both directions) is 0.964, 0.977, 0.979, 0.956, 0.922 for
    /// weights 2, 3, 4, 6, 8. With 4, the `ksp` leave-video-out accuracy on the four
    /// Washington classes is 99.83 % (99.78 % with 8) and synthetic 10-fold 98.0 % (98.3 %).
    pub global_weight: f32,
    /// Rings of the object's outline dropped before anything is computed (4-neighbour
    /// erosion of the pixels with a valid depth; fewer rings when `min_valid_pixels` would
    /// not remain). A Kinect depth pixel at an object's edge mixes the object with what lies
    /// behind it (the sensor matches a window of its pattern that straddles the edge), so a
    /// real object's outer ring reads too deep, and the renderer's exact silhouettes do not.
    /// A quadratic fitted to the depth of each mask (its curvature along the mean ray, per
    /// unit radius²) made every real Washington crop look more convex than its synthetic
    /// class: bowl_1 -0.1 / -0.8 / -3.5 (videos 1, 2, 4) against synthetic bowls -9.4 /
    /// -8.2 / -7.1, apple_1 7.6 / 8.1 / 3.9 against 2.7. Without two rings: bowl_1 -11.1 /
    /// -9.1 / -6.5 against -9.8 / -7.9 / -6.3, apple_1 2.5 / 2.5 / 1.6 against 2.1.
    ///
    /// Default 0 (off). With 2, a model from `washington-object` + `synthetic:S` named Scenes
    /// desk_1's objects better for S = 1-4 (0.943, 0.943, 0.989, 0.931 against 0.851, 0.977,
    /// 0.897, 0.966) but 0.724 at S = 5 (0.816), 22 of 32 soda cans called `food_can`; with 1,
    /// 0.667 at S = 5. Trained as the scenes must-show trains on desk_1's first half, it named
    /// the second half 0.896 (0.979; 4 soda cans `food_can`). The soda cans' width is
    /// calibrated by the renderer's grazing-angle loss (`depthflow-synth`), which the erosion
    /// upsets (2026-12-18).
    pub border_px: u32,
    /// Appends the segment's two principal curvatures along the viewing ray to the shape
    /// block's global values (see `extract::curvatures`): the sign tells a convex surface
    /// (cap crown, apple, can side) from a concave one (a bowl's inside seen from above),
    /// which neither size nor the pooled patches pin down. Added for the errors left on
    /// Scenes desk_1: a real cap seen nearer and from above has a bowl's extents and was
    /// called `bowl`. Measured on the real data with numpy first (two outer rings left out,
    /// larger value, before the compression): bowl_1's crops -0.43 (10-90 %: -0.45 to
    /// -0.41), bowl_2 -0.13, synthetic bowls -0.45; caps 0.27 and 0.36 (cap_1, cap_2),
    /// 0.23-0.48 for 18 of desk_1's 19 caps through the segment stage, synthetic 0.50.
    ///
    /// With renderer version 4, trained on `washington-object` + `synthetic:S` without scene
    /// data, desk_1 named 0.954 on average over S = 1-8 (0.900 without), caps called `bowl`
    /// 1 of 152 found (16); desk_1 halves 0.979 / 0.949 (0.979 / 0.923); synthetic 10-fold
    /// 98.52 % (98.64 %), Washington leave-video-out 99.78 % (99.83 %) (AMD EPYC,
    /// 2026-12-18, `docs/measurements.md`). Not in the paper (its shape family is the spin images and
    /// the compactness); false gives the paper's layout.
    pub curvature: bool,
    /// Object pixels above which a segment is described on a coarser pixel lattice: every
    /// `s`-th pixel of every `s`-th row, `s` the least integer that leaves at most this many
    /// (the points keep their exact frame positions; slopes and areas are measured per
    /// lattice pixel). 0: every pixel, whatever the size. KDES 2.0 likewise resizes images
    /// larger than `maxsize` (300 px) before describing them; the paper says nothing.
    ///
    /// Why: the dense families' cost is proportional to the pixels described, and on a real
    /// desk the largest segments are the nearest things: on Scenes desk_1 the 101 of 611
    /// object segments longer than 30 cm held half of all object pixels. 12,000 took 30 %
    /// of the descriptor's instructions on desk_1 away.
    ///
    /// Default 0 (off): models trained with 12,000 or 20,000 kept the crops' accuracy (a
    /// little higher) but named more clutter on one desk_1 half (`tests/tests/scene_halves.rs`,
    /// precision 0.912 -> 0.756 and 0.702). Figures in `docs/real-time.md`.
    pub max_pixels: usize,
}

impl Default for DescriptorConfig {
    fn default() -> Self {
        Self {
            families: Families::default(),
            codebook_size: 200,
            patch_size: 16,
            stride: 8,
            shape_patch_size: 40,
            shape_stride: 20,
            shape_sample_step: 2,
            max_size_points: 1600,
            pyramid: vec![1, 2, 3],
            kpca_points: 120,
            kpca_sigma_m: 0.03,
            min_valid_pixels: 32,
            kmeans_iterations: 20,
            kmeans_max_samples: 40_000,
            global_weight: 4.0,
            border_px: 0,
            curvature: true,
            max_pixels: 0,
        }
    }
}

impl DescriptorConfig {
    pub fn validate(&self) -> Result<(), DescriptorError> {
        let bad = |s: String| Err(DescriptorError::Config(s));
        let f = self.families;
        if !(f.gradient || f.lbp || f.shape || f.size || f.kpca) {
            return bad("no family enabled".into());
        }
        if !(2..=4096).contains(&self.codebook_size) {
            return bad(format!(
                "codebook_size {} not in 2..=4096",
                self.codebook_size
            ));
        }
        if !(4..=64).contains(&self.patch_size) || self.stride == 0 || self.stride > 64 {
            return bad(format!(
                "patch_size {} / stride {}",
                self.patch_size, self.stride
            ));
        }
        if !(8..=128).contains(&self.shape_patch_size)
            || self.shape_stride == 0
            || !(1..=8).contains(&self.shape_sample_step)
        {
            return bad(format!(
                "shape_patch_size {} / shape_stride {} / shape_sample_step {}",
                self.shape_patch_size, self.shape_stride, self.shape_sample_step
            ));
        }
        if !(16..=20_000).contains(&self.max_size_points) {
            return bad(format!("max_size_points {}", self.max_size_points));
        }
        if self.pyramid.is_empty() || self.pyramid.iter().any(|&l| !(1..=8).contains(&l)) {
            return bad(format!("pyramid {:?}", self.pyramid));
        }
        if !(KPCA_COUNT + 1..=1000).contains(&self.kpca_points)
            || !self.kpca_sigma_m.is_finite()
            || self.kpca_sigma_m <= 0.0
        {
            return bad(format!(
                "kpca_points {} / kpca_sigma_m {}",
                self.kpca_points, self.kpca_sigma_m
            ));
        }
        if self.min_valid_pixels < 3 {
            return bad(format!("min_valid_pixels {} < 3", self.min_valid_pixels));
        }
        if !(self.global_weight.is_finite() && self.global_weight > 0.0) {
            return bad(format!("global_weight {} must be > 0", self.global_weight));
        }
        if self.max_pixels != 0 && self.max_pixels < 1_000 {
            return bad(format!(
                "max_pixels {} (0 for off, or at least 1000)",
                self.max_pixels
            ));
        }
        if self.border_px > 16 {
            return bad(format!("border_px {} > 16", self.border_px));
        }
        if self.kmeans_max_samples < self.codebook_size {
            return bad("kmeans_max_samples < codebook_size".into());
        }
        Ok(())
    }

    /// Global values at the end of the shape block.
    pub fn shape_extra(&self) -> usize {
        SHAPE_EXTRA + if self.curvature { CURVATURE_COUNT } else { 0 }
    }

    /// Enabled patch families (pooled by a codebook), in vector order, with their patch dims.
    pub fn patch_families(&self) -> Vec<(u32, usize)> {
        let f = self.families;
        let mut v = Vec::new();
        if f.gradient {
            v.push((FAMILY_GRADIENT, KDES_DIM));
        }
        if f.lbp {
            v.push((FAMILY_LBP, KDES_DIM));
        }
        if f.shape {
            v.push((FAMILY_SHAPE, KDES_DIM));
        }
        if f.size {
            v.push((FAMILY_SIZE, SIZE_DIM));
        }
        v
    }
}

/// Patch-level descriptors of one family: `len()` rows of `dim` values, each with the patch
/// centre's position in the segment's box (`[0,1)²`, x then y).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct FamilyPatches {
    pub dim: usize,
    pub values: Vec<f32>,
    pub positions: Vec<[f32; 2]>,
}

impl FamilyPatches {
    pub fn len(&self) -> usize {
        self.positions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
    pub fn row(&self, i: usize) -> Option<&[f32]> {
        self.values.get(i * self.dim..(i + 1) * self.dim)
    }
}

/// Everything computed from one segment before pooling (also the codebook training sample).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct PatchFeatures {
    pub gradient: FamilyPatches,
    pub lbp: FamilyPatches,
    pub shape: FamilyPatches,
    pub size: FamilyPatches,
    /// Eq. 17-18 (shape family).
    pub compactness: f32,
    /// Principal curvatures, larger first (shape family, with `curvature`).
    pub curvatures: [f32; 2],
    /// Principal extents, metres, decreasing (size family).
    pub extents: [f32; 3],
    /// Metric area of the visible surface's projection, m² (size family).
    pub area_m2: f32,
    /// Kernel-PCA spectrum (kpca family).
    pub kpca: Vec<f32>,
}

impl PatchFeatures {
    fn family(&self, id: u32) -> &FamilyPatches {
        match id {
            FAMILY_GRADIENT => &self.gradient,
            FAMILY_LBP => &self.lbp,
            FAMILY_SHAPE => &self.shape,
            _ => &self.size,
        }
    }
}

/// Everything learned that the descriptor needs at run time.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DescriptorModel {
    pub config: DescriptorConfig,
    /// One per enabled patch family, in [`DescriptorConfig::patch_families`] order; empty in
    /// an untrained model (which can still compute [`PatchFeatures`]).
    pub codebooks: Vec<Codebook>,
}

impl DescriptorModel {
    /// A model without codebooks: enough for [`Extractor::patch_features`] (to learn them).
    pub fn untrained(config: DescriptorConfig) -> Self {
        Self {
            config,
            codebooks: Vec::new(),
        }
    }

    pub fn is_trained(&self) -> bool {
        self.config.patch_families().is_empty() || !self.codebooks.is_empty()
    }

    pub fn validate(&self) -> Result<(), DescriptorError> {
        self.config.validate()?;
        if self.codebooks.is_empty() {
            return Ok(());
        }
        let fams = self.config.patch_families();
        if fams.len() != self.codebooks.len() {
            return Err(DescriptorError::Model(format!(
                "{} codebooks for {} patch families",
                self.codebooks.len(),
                fams.len()
            )));
        }
        for ((id, dim), cb) in fams.iter().zip(&self.codebooks) {
            if cb.family != *id || cb.dim != *dim {
                return Err(DescriptorError::Model(format!(
                    "codebook for family {} dim {} where family {id} dim {dim} was expected",
                    cb.family, cb.dim
                )));
            }
            if cb.words.len() != self.config.codebook_size * dim {
                return Err(DescriptorError::Model(format!(
                    "family {id}: {} word values, expected {} x {dim}",
                    cb.words.len(),
                    self.config.codebook_size
                )));
            }
            if !(cb.gamma.is_finite() && cb.gamma > 0.0) || cb.words.iter().any(|v| !v.is_finite())
            {
                return Err(DescriptorError::Model(format!(
                    "family {id}: non-finite codebook"
                )));
            }
        }
        Ok(())
    }

    /// Which family occupies which range of the vector.
    /// Indices of the global (not pooled) values: the shape block's compactness, the size
    /// block's extents and area, and the whole kpca block. Low-dimensional and metric, they
    /// are passed around the Isomap reduction (see depthflow-reduce's crate docs).
    pub fn global_indices(&self) -> Vec<u32> {
        let mut out = Vec::new();
        for f in self.layout() {
            let global = match f.family {
                FAMILY_SHAPE => self.config.shape_extra() as u32,
                FAMILY_SIZE => SIZE_EXTRA as u32,
                FAMILY_KPCA => f.len,
                _ => 0,
            };
            out.extend(f.start + f.len - global..f.start + f.len);
        }
        out
    }

    pub fn layout(&self) -> Vec<FamilyRange> {
        let c = &self.config;
        let pooled = c.codebook_size * emk::cells(&c.pyramid);
        let mut out = Vec::new();
        let mut start = 0u32;
        let mut push = |family: u32, len: usize| {
            out.push(FamilyRange {
                family,
                start,
                len: len as u32,
            });
            start += len as u32;
        };
        let f = c.families;
        if f.gradient {
            push(FAMILY_GRADIENT, pooled);
        }
        if f.lbp {
            push(FAMILY_LBP, pooled);
        }
        if f.shape {
            push(FAMILY_SHAPE, pooled + c.shape_extra());
        }
        if f.size {
            push(FAMILY_SIZE, pooled + SIZE_EXTRA);
        }
        if f.kpca {
            push(FAMILY_KPCA, KPCA_COUNT);
        }
        out
    }

    pub fn dim(&self) -> usize {
        self.layout().iter().map(|r| r.len as usize).sum()
    }
}

/// A segment to describe: a view into a full frame (no copy).
#[derive(Debug, Clone, Copy)]
pub struct ObjectView<'a> {
    pub width: u32,
    pub height: u32,
    pub depth: &'a [u16],
    pub depth_unit_m: f64,
    pub intrinsics: Intrinsics,
    pub mask: Mask<'a>,
    /// The segment's box in frame pixels; only pixels inside it are considered.
    pub bbox: PixelBox,
}

#[derive(Debug, Clone, Copy)]
pub enum Mask<'a> {
    /// Pixels whose label equals `label`.
    Labels { labels: &'a [u16], label: u16 },
    /// Nonzero = object, `width * height` bytes.
    Bytes(&'a [u8]),
}

/// Describes segments with a fixed model (bases, projections and EMK matrices precomputed).
pub struct Extractor {
    model: DescriptorModel,
    kernels: kernels::Kernels,
    emk: Vec<emk::Emk>,
}

impl Extractor {
    pub fn new(model: DescriptorModel) -> Result<Self, DescriptorError> {
        model.validate()?;
        let kernels = kernels::Kernels::new(model.config.patch_size as usize)?;
        let emk = model
            .codebooks
            .iter()
            .map(emk::Emk::new)
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            model,
            kernels,
            emk,
        })
    }

    pub fn model(&self) -> &DescriptorModel {
        &self.model
    }

    /// Patch-level descriptors and global values (for codebook learning).
    pub fn patch_features(&self, obj: &ObjectView) -> Result<PatchFeatures, DescriptorError> {
        let cfg = &self.model.config;
        let p = prep::prepare(obj, cfg.min_valid_pixels, cfg.border_px, cfg.max_pixels)?;
        extract::patch_features(&p, &self.kernels, cfg)
    }

    /// The final pooled vector, `model.dim()` values in [`DescriptorModel::layout`] order.
    pub fn describe(&self, obj: &ObjectView) -> Result<Vec<f32>, DescriptorError> {
        if !self.model.is_trained() {
            return Err(DescriptorError::Model(
                "the model has no codebooks (run learn first)".into(),
            ));
        }
        let pf = self.patch_features(obj)?;
        self.pool(&pf)
    }

    /// Pools precomputed patch features into the final vector.
    pub fn pool(&self, pf: &PatchFeatures) -> Result<Vec<f32>, DescriptorError> {
        let cfg = &self.model.config;
        let mut out = Vec::with_capacity(self.model.dim());
        for ((id, _), emk) in cfg.patch_families().iter().zip(&self.emk) {
            out.extend(emk.pool(pf.family(*id), &cfg.pyramid)?);
            let gw = cfg.global_weight;
            match *id {
                FAMILY_SHAPE => {
                    out.push(pf.compactness * gw);
                    if cfg.curvature {
                        out.extend(pf.curvatures.iter().map(|k| k * gw));
                    }
                }
                FAMILY_SIZE => {
                    out.extend(pf.extents.iter().map(|e| e * METRIC_SCALE * gw));
                    out.push(pf.area_m2.max(0.0).sqrt() * METRIC_SCALE * gw);
                }
                _ => {}
            }
        }
        if cfg.families.kpca {
            if pf.kpca.len() != KPCA_COUNT {
                return Err(DescriptorError::Model(format!(
                    "kpca has {} values",
                    pf.kpca.len()
                )));
            }
            out.extend(pf.kpca.iter().map(|v| v * cfg.global_weight));
        }
        if out.len() != self.model.dim() {
            return Err(DescriptorError::Model(format!(
                "vector has {} values, layout says {}",
                out.len(),
                self.model.dim()
            )));
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Err(DescriptorError::Numeric(
                "descriptor has non-finite values".into(),
            ));
        }
        Ok(out)
    }
}

/// Learns the k-means codebooks of every enabled patch family from training patches.
pub fn learn(
    config: DescriptorConfig,
    samples: &[PatchFeatures],
    seed: u64,
) -> Result<DescriptorModel, DescriptorError> {
    config.validate()?;
    let mut codebooks = Vec::new();
    for (fi, (id, dim)) in config.patch_families().into_iter().enumerate() {
        let mut rows: Vec<&[f32]> = Vec::new();
        for s in samples {
            let fp = s.family(id);
            if fp.is_empty() {
                continue;
            }
            if fp.dim != dim || fp.values.len() != fp.len() * dim {
                return Err(DescriptorError::Learn(format!(
                    "family {id}: patch dim {} with {} values for {} patches, expected dim {dim}",
                    fp.dim,
                    fp.values.len(),
                    fp.len()
                )));
            }
            rows.extend(fp.values.chunks_exact(dim));
        }
        // A seeded subset when there are too many patches (partial Fisher-Yates).
        let family_seed = seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(fi as u64 + 1));
        if rows.len() > config.kmeans_max_samples {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(family_seed);
            for i in 0..config.kmeans_max_samples {
                let j = rng.random_range(i..rows.len());
                rows.swap(i, j);
            }
            rows.truncate(config.kmeans_max_samples);
        }
        let data: Vec<f32> = rows.concat();
        let (words, gamma) = emk::kmeans(
            &data,
            dim,
            config.codebook_size,
            config.kmeans_iterations,
            family_seed,
        )
        .map_err(|e| match e {
            DescriptorError::Learn(m) => DescriptorError::Learn(format!("family {id}: {m}")),
            other => other,
        })?;
        codebooks.push(Codebook {
            family: id,
            dim,
            words,
            gamma,
        });
    }
    let model = DescriptorModel { config, codebooks };
    model.validate()?;
    Ok(model)
}

/// The [`SegmentRef`] of segment `index` (label `index + 1`).
pub fn segment_ref(index: usize, s: &SegmentRecord) -> SegmentRef {
    SegmentRef {
        label: index as u32 + 1,
        pixel_count: s.pixel_count,
        bbox: s.bbox,
        centroid: s.centroid,
        extent: s.extent,
        novelty: 0.0,
    }
}

/// All object segments of one frame (planes are skipped), rayon across segments, output order =
/// input order.
pub fn describe_segments(
    ex: &Extractor,
    frame: &FrameHeader,
    depth: &[u16],
    labels: &[u16],
    segments: &[SegmentRecord],
) -> Vec<(SegmentRef, Result<Vec<f32>, DescriptorError>)> {
    let objects: Vec<(usize, &SegmentRecord)> = segments
        .iter()
        .enumerate()
        .filter(|(_, s)| s.kind == SEGMENT_OBJECT)
        .collect();
    objects
        .par_iter()
        .map(|&(i, s)| {
            let r = segment_ref(i, s);
            let label = u16::try_from(i + 1)
                .map_err(|_| DescriptorError::View(format!("segment index {i} has no u16 label")));
            let out = label.and_then(|label| {
                ex.describe(&ObjectView {
                    width: frame.width,
                    height: frame.height,
                    depth,
                    depth_unit_m: frame.depth_unit_m,
                    intrinsics: Intrinsics {
                        fx: frame.fx,
                        fy: frame.fy,
                        cx: frame.cx,
                        cy: frame.cy,
                    },
                    mask: Mask::Labels { labels, label },
                    bbox: s.bbox,
                })
            });
            (r, out)
        })
        .collect()
}

/// Patch features of many views, rayon across views, output order = input order.
pub fn patch_features_many(
    ex: &Extractor,
    views: &[ObjectView],
) -> Vec<Result<PatchFeatures, DescriptorError>> {
    views.par_iter().map(|v| ex.patch_features(v)).collect()
}

#[cfg(test)]
mod tests;
