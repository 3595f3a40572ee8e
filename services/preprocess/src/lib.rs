//! depthflow preprocess stage library: hole filling, then the ideal low-pass filter of the
//! paper's section 3.1 (equations 1-2), `H(u,v) = 1 if D(u,v) <= D0 else 0`, `G = H F`,
//! `g = IFFT(G)`.
//!
//! The live stage and the offline commands both call [`Preprocessor::process`], so their
//! results are bit-identical.
//!
//! # Pipeline and design decisions
//!
//! 1. **Hole filling** ([`HoleFill`], default [`HoleFill::PushPull`], chosen by the RMSE
//!    table below; `max_fill_iterations = 8`). A hole pixel is filled only if a valid pixel
//!    lies within `max_fill_iterations` px (Euclidean); larger holes (and all-invalid frames)
//!    stay invalid. Filled pixels are output *as filled values* (the paper fills holes);
//!    only unfillable pixels stay 0.
//! 2. **Placeholders**: before the FFT, every pixel that is still invalid gets the depth of
//!    its nearest valid pixel (push-pull value for [`HoleFill::PushPull`]), so the zeros of
//!    an invalid region do not bleed into its filtered surroundings as a dark ring.
//! 3. **Padding**: the DFT treats the image as periodic, so the top and bottom rows (often a
//!    far wall and a near desk) meet as a large jump and the ideal filter rings along the
//!    whole border. The frame is therefore extended by `pad` px of symmetric mirror on each
//!    side (rounded up to a 2-3-5-7-smooth FFT size). The paper does not say; its textbook
//!    source (Gonzalez & Woods) zero-pads to 2M x 2N, which would *add* a jump to zero.
//!    `pad = 16` costs ~12 % time at VGA and puts the remaining wrap-around jump 16 px
//!    outside the image; see the table below. `pad >= max(w, h) / 2` gives the full
//!    symmetric extension (no jump at all, ~4x cost).
//! 4. **Ideal LPF** with `D0` expressed resolution-independently ([`CutoffMode`], default
//!    [`CutoffMode::CyclesPerPixel`]): `D(u,v) = sqrt(fx^2 + fy^2)` with `fx = u / P`,
//!    `fy = v / Q` the signed frequencies of the centred rectangle in cycles per pixel (0.5 is
//!    Nyquist along an axis). Signed frequencies are the paper's "centre of the frequency
//!    rectangle" without the `(-1)^(x+y)` trick, which only works for even sizes. The paper's
//!    own unit (distance in samples of the M x N rectangle) is [`CutoffMode::PaperSamples`];
//!    that unit is anisotropic for non-square frames and changes meaning with resolution.
//!    Default `D0 = 0.3` cycles/px: mild. The ideal filter's Gibbs overshoot (~9 % of a depth
//!    jump) is the same for every `D0`; a higher `D0` only makes the ringing narrower, and
//!    narrow ringing matters least to the segmentation downstream, which needs the edges.
//! 5. **Output** in input units (u16 counts), rounded to nearest, clamped to 1..=65535 for
//!    valid and filled pixels; 0 for unfillable ones.
//!
//! # Measured hole-filling error (real frames)
//!
//! `tests/fill_eval.rs` knocks known-valid pixels out of real frames in two realistic hole
//! shapes (random blobs, and Kinect occlusion-shadow bands 2-8 px wide on the far side of
//! depth edges), fills with `max_fill_iterations = 8` and reports RMSE over the knocked-out
//! pixels, in mm (TUM counts / 5):
//!
//! | frame | shape | knocked px | Nearest | Dilation (median) | DilationMax | PushPull |
//! |---|---|---:|---:|---:|---:|---:|
//! | tum-fr1-desk/1 | blobs | 9037 | 127.8 | 111.8 | 132.3 | 93.1 |
//! | tum-fr1-desk/1 | shadows | 1937 | 473.0 | 493.7 | 342.2 | 357.3 |
//! | tum-fr1-desk/2 | blobs | 9322 | 105.0 | 105.8 | 140.8 | 98.1 |
//! | tum-fr1-desk/2 | shadows | 1774 | 472.0 | 468.4 | 332.5 | 345.6 |
//! | kinect-room/1 | blobs | 8673 | 119.7 | 118.7 | 182.9 | 134.3 |
//! | kinect-room/1 | shadows | 3994 | 710.7 | 726.7 | 596.9 | 555.5 |
//! | washington-full/bowl_1_1_1 | blobs | 9287 | 233.7 | 297.0 | 235.9 | 267.7 |
//! | washington-full/bowl_1_1_1 | shadows | 1112 | 1188.3 | 1142.6 | 1112.7 | 902.3 |
//! | **all frames** | blobs | | 155.9 | 178.6 | 177.9 | **165.1** |
//! | **all frames** | shadows | | 707.7 | 708.2 | 604.6 | **542.7** |
//! | **all frames** | both | | 342.6 | 351.6 | 311.3 | **281.9** |
//!
//! The RMSE is dominated by the few holes that straddle a depth edge (a wrong side costs up
//! to metres); push-pull is lowest overall and on both shapes in total, so it is the
//! default. Max-dilation is close on shadows (the background side is usually right there).
//!
//! # Measured padding and cut-off effects (tum-fr1-desk/1, defaults otherwise)
//!
//! | pad (px/side) | RMS vs full mirror, 16-px border band | interior |
//! |---:|---:|---:|
//! | 0 | 63.3 mm | 5.7 mm |
//! | 8 | 17.8 mm | 4.6 mm |
//! | 16 (default) | 13.4 mm | 3.8 mm |
//! | 32 | 8.1 mm | 4.0 mm |
//!
//! | D0 (cycles/px) | RMS change of valid depth | pixels moved > 2 % |
//! |---:|---:|---:|
//! | 0.10 | 68.3 mm | 13.1 % |
//! | 0.20 | 42.1 mm | 5.0 % |
//! | 0.25 | 36.0 mm | 3.9 % |
//! | 0.30 (default) | 31.3 mm | 3.1 % |
//! | 0.40 | 22.7 mm | 2.5 % |
//! | 0.50 | 11.6 mm | 1.0 % |
//!
//! The pixels that move are almost all at depth edges (Gibbs ringing); 0.3 keeps that to
//! ~3 % of the frame while still removing frequencies above 0.3 cycles/px. (Nearest's ties
//! between equidistant pixels are broken by row scan order, hence its own column.)
//!
//! # Speed
//!
//! `benches/preprocess.rs` (criterion), the VGA TUM fr1/desk frame, defaults (push-pull,
//! pad 16, D0 0.3), one core of the 2-core AMD EPYC CI machine: 7.69 ms mean
//! (7.61-7.79). What made it fit in 8 ms: the nearest-valid search only within the fill
//! radius and only over hole runs (a full distance transform cost 5 ms), the FFT in f32 with
//! the mean removed first (the round-off stays < 0.01 counts), table-driven push-pull taps,
//! and rounding without a libm call.

mod fill;
mod lpf;
mod stage;

pub use fill::HoleFill;
pub use stage::PreprocessStage;

use depthflow_contract::MAX_DIMENSION;
use serde::{Deserialize, Serialize};

/// Unit of [`PreprocessConfig::cutoff`] (`D0`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CutoffMode {
    /// `D0` in cycles per pixel, radial: `sqrt(fx^2 + fy^2) <= D0`. 0.5 = axis Nyquist,
    /// `>= 0.5 * sqrt(2)` passes everything. Resolution independent.
    #[default]
    CyclesPerPixel,
    /// `D0` as a fraction of the half-diagonal of the paper's frequency rectangle:
    /// `sqrt(u^2 + v^2) / sqrt((M/2)^2 + (N/2)^2) <= D0`, `u, v` in samples of the M x N frame.
    HalfDiagonalFraction,
    /// The paper literally: `sqrt(u^2 + v^2) <= D0`, `u, v` in samples of the M x N frame.
    PaperSamples,
}

/// Preprocess settings. Missing fields take the defaults below.
///
/// Deviation from the paper: by default nothing is filled or filtered (`hole_fill = "none"`,
/// `cutoff = 1.0`, above every frequency), because measured on the 11 Washington full frames
/// (best object mask IoU after segmentation) the paper's steps cost segmentation quality: no
/// filtering 0.878, push-pull fill only 0.791, fill + ideal LPF at 0.3 cycles/px 0.487 (the
/// LPF's ringing moves depth edges). The paper's preprocessing is [`PreprocessConfig::paper`]
/// (`hole_fill = "push_pull"`, `cutoff = 0.3` in a manifest). The defaults are the default
/// graph's settings, so every manifest that says nothing runs what the default graph runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreprocessConfig {
    /// Hole-filling method (default: none; push-pull has the lowest RMSE of the methods).
    pub hole_fill: HoleFill,
    /// Largest distance (px) from a valid pixel at which a hole pixel is filled; also the
    /// number of dilation passes. 0 disables filling. Default 8.
    pub max_fill_iterations: u32,
    /// `D0`, in the unit of `cutoff_mode`. Must be > 0; `inf` disables the filter, and so
    /// does the default 1.0 in cycles per pixel (above `0.5 * sqrt(2)`).
    pub cutoff: f64,
    /// Unit of `cutoff`. Default cycles per pixel.
    pub cutoff_mode: CutoffMode,
    /// Mirror padding (px per side) before the FFT, against wrap-around ringing. Default 16.
    pub pad: u32,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self {
            hole_fill: HoleFill::None,
            max_fill_iterations: 8,
            cutoff: 1.0,
            cutoff_mode: CutoffMode::CyclesPerPixel,
            pad: 16,
        }
    }
}

impl PreprocessConfig {
    /// The paper's preprocessing: push-pull hole filling, then the ideal low-pass filter at
    /// 0.3 cycles per pixel.
    pub fn paper() -> Self {
        Self {
            hole_fill: HoleFill::PushPull,
            cutoff: 0.3,
            ..Self::default()
        }
    }

    /// Check the values; [`Preprocessor::process`] calls this too.
    pub fn validate(&self) -> Result<(), PreprocessError> {
        if self.cutoff.is_nan() || self.cutoff <= 0.0 {
            return Err(PreprocessError::InvalidConfig(format!(
                "cutoff (D0) must be > 0, got {}",
                self.cutoff
            )));
        }
        if self.pad > MAX_DIMENSION {
            return Err(PreprocessError::InvalidConfig(format!(
                "pad {} exceeds {MAX_DIMENSION}",
                self.pad
            )));
        }
        Ok(())
    }
}

/// Per-frame counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ProcessStats {
    /// Pixels valid (non-zero) in the input.
    pub valid_in: usize,
    /// Invalid input pixels that were filled (output non-zero).
    pub filled: usize,
    /// Invalid input pixels left invalid (output 0).
    pub unfilled: usize,
    /// FFT size used (padded width, height); equals the frame when the filter is off.
    pub fft_size: (usize, usize),
}

#[derive(Debug, thiserror::Error)]
pub enum PreprocessError {
    #[error("frame size {width}x{height} is empty")]
    ZeroSize { width: u32, height: u32 },
    #[error("frame size {width}x{height} exceeds the {MAX_DIMENSION} px limit")]
    TooLarge { width: u32, height: u32 },
    #[error("{what} has {got} samples, expected {expected} ({width}x{height})")]
    LengthMismatch {
        what: &'static str,
        got: usize,
        expected: usize,
        width: u32,
        height: u32,
    },
    #[error("invalid preprocess config: {0}")]
    InvalidConfig(String),
    #[error("FFT failed: {0}")]
    Fft(String),
}

/// Hole filling + ideal low-pass with cached FFT plans and buffers for the last frame size.
/// Allocation-free per frame once the size is stable.
pub struct Preprocessor {
    cfg: PreprocessConfig,
    vals: Vec<f64>,
    state: Vec<u8>,
    scratch: fill::FillScratch,
    lpf: Option<lpf::LowPass>,
}

impl Preprocessor {
    pub fn new(cfg: PreprocessConfig) -> Self {
        Self {
            cfg,
            vals: Vec::new(),
            state: Vec::new(),
            scratch: fill::FillScratch::default(),
            lpf: None,
        }
    }

    pub fn config(&self) -> &PreprocessConfig {
        &self.cfg
    }

    /// `input` and `output` are `width*height` depth counts, row-major (0 = invalid).
    /// Writes every sample of `output`.
    pub fn process(
        &mut self,
        width: u32,
        height: u32,
        input: &[u16],
        output: &mut [u16],
    ) -> Result<ProcessStats, PreprocessError> {
        self.cfg.validate()?;
        let n = check_size(width, height, input, output)?;
        let (w, h) = (width as usize, height as usize);
        let key = (
            w,
            h,
            self.cfg.cutoff.to_bits(),
            self.cfg.cutoff_mode,
            self.cfg.pad,
        );
        if self.lpf.as_ref().is_none_or(|l| l.key != key) {
            self.lpf = Some(lpf::LowPass::new(
                w,
                h,
                self.cfg.pad,
                self.cfg.cutoff,
                self.cfg.cutoff_mode,
            ));
        }
        let all_pass = self.lpf.as_ref().is_some_and(|l| l.all_pass);
        if self.cfg.hole_fill == HoleFill::None && all_pass {
            // Nothing filled, nothing filtered: the output is the input, what the passes
            // below compute too, at a copy's cost instead of three passes and a distance map.
            output.copy_from_slice(input);
            let valid = input.iter().filter(|&&d| d != 0).count();
            return Ok(ProcessStats {
                valid_in: valid,
                filled: 0,
                unfilled: n - valid,
                fft_size: (w, h),
            });
        }
        self.vals.resize(n, 0.0);
        self.state.resize(n, 0);
        let counts = fill::fill(
            self.cfg.hole_fill,
            self.cfg.max_fill_iterations,
            w,
            h,
            input,
            &mut self.vals,
            &mut self.state,
            &mut self.scratch,
        );
        let mut stats = ProcessStats {
            valid_in: counts.valid,
            filled: counts.filled,
            unfilled: counts.unfilled,
            fft_size: (w, h),
        };
        let Some(lp) = self.lpf.as_mut() else {
            return Err(PreprocessError::Fft("no plan".into()));
        };
        if counts.valid == 0 {
            output.fill(0);
            return Ok(stats);
        }
        if lp.all_pass {
            write_out(&self.vals, 0.0, w, &self.state, w, output);
            return Ok(stats);
        }
        stats.fft_size = (lp.wp, lp.hp);
        lp.load(&self.vals);
        lp.run().map_err(|e| PreprocessError::Fft(e.to_string()))?;
        write_out(&lp.real, lp.offset, lp.wp, &self.state, w, output);
        Ok(stats)
    }
}

/// Fill holes only (no filter), rounding filled values to counts; unfillable pixels stay 0.
/// For evaluating the fill methods and for offline use.
pub fn fill_holes(
    method: HoleFill,
    max_fill_iterations: u32,
    width: u32,
    height: u32,
    input: &[u16],
    output: &mut [u16],
) -> Result<ProcessStats, PreprocessError> {
    let n = check_size(width, height, input, output)?;
    let (w, h) = (width as usize, height as usize);
    let mut vals = vec![0.0; n];
    let mut state = vec![0u8; n];
    let mut s = fill::FillScratch::default();
    let c = fill::fill(
        method,
        max_fill_iterations,
        w,
        h,
        input,
        &mut vals,
        &mut state,
        &mut s,
    );
    write_out(&vals, 0.0, w, &state, w, output);
    Ok(ProcessStats {
        valid_in: c.valid,
        filled: c.filled,
        unfilled: c.unfilled,
        fft_size: (w, h),
    })
}

fn check_size(
    width: u32,
    height: u32,
    input: &[u16],
    output: &[u16],
) -> Result<usize, PreprocessError> {
    if width == 0 || height == 0 {
        return Err(PreprocessError::ZeroSize { width, height });
    }
    if width > MAX_DIMENSION || height > MAX_DIMENSION {
        return Err(PreprocessError::TooLarge { width, height });
    }
    let n = width as usize * height as usize;
    for (what, got) in [("input", input.len()), ("output", output.len())] {
        if got != n {
            return Err(PreprocessError::LengthMismatch {
                what,
                got,
                expected: n,
                width,
                height,
            });
        }
    }
    Ok(n)
}

/// Crop rows of `src` (stride `stride`) to the frame, add `offset` and round; HOLE pixels
/// become 0.
fn write_out<T: Copy + Into<f64>>(
    src: &[T],
    offset: f64,
    stride: usize,
    state: &[u8],
    w: usize,
    output: &mut [u16],
) {
    for ((orow, srow), strow) in output
        .chunks_exact_mut(w)
        .zip(src.chunks_exact(stride))
        .zip(state.chunks_exact(w))
    {
        for ((o, &v), &st) in orow.iter_mut().zip(srow).zip(strow) {
            // Round half away from zero on a value clamped to >= 1 (what `f64::round` does
            // there), without the libm call: `as` truncates and saturates.
            let c = ((v.into() + offset).clamp(1.0, 65535.0) + 0.5) as u16;
            *o = if st == fill::HOLE { 0 } else { c };
        }
    }
}

#[cfg(test)]
mod tests;
