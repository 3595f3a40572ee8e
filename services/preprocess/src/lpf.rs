//! Ideal low-pass filter in the frequency domain (paper equations 1-2): a real FFT over rows,
//! a complex FFT over the columns that have any pass-band bin, the mask, and the inverses.
//! Plans and buffers are kept for one padded frame size.

use std::sync::Arc;

use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::CutoffMode;

/// Smallest `m >= n` whose prime factors are all in {2, 3, 5, 7} (fast rustfft sizes).
pub(crate) fn next_fast_len(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut r = m;
        for p in [2, 3, 5, 7] {
            while r.is_multiple_of(p) {
                r /= p;
            }
        }
        if r == 1 {
            return m;
        }
        m += 1;
    }
}

/// Symmetric (half-sample) reflection of `i` into `0..n`, period `2n`.
pub(crate) fn mirror(i: isize, n: usize) -> usize {
    let p = 2 * n as isize;
    let m = i.rem_euclid(p) as usize;
    if m < n { m } else { 2 * n - 1 - m }
}

/// Source index along one axis for padded coordinate `j` (`0..np`) of an axis of length `n`:
/// the image sits at `0..n`; the pad region after it mirrors the far edge for its first half
/// and (through the periodic wrap) the near edge for its second half, so the periodic signal
/// the DFT sees has no jump at the image border. With `np = 2n` this is the classic
/// whole-signal symmetric extension.
pub(crate) fn pad_source(j: usize, n: usize, np: usize) -> usize {
    if j < n {
        return j;
    }
    let l = np - n;
    if j - n < l.div_ceil(2) {
        mirror(j as isize, n)
    } else {
        mirror(j as isize - np as isize, n)
    }
}

/// Distance `D(u, v)` of a bin, in the unit of `cutoff` for `mode`. `fx`, `fy` are signed
/// frequencies in cycles per pixel (bin index / padded length); padding keeps the pixel pitch,
/// so the cut-off means the same with or without padding.
pub(crate) fn bin_distance(mode: CutoffMode, fx: f64, fy: f64, w: usize, h: usize) -> f64 {
    match mode {
        CutoffMode::CyclesPerPixel => (fx * fx + fy * fy).sqrt(),
        CutoffMode::PaperSamples => {
            let (u, v) = (fx * w as f64, fy * h as f64);
            (u * u + v * v).sqrt()
        }
        CutoffMode::HalfDiagonalFraction => {
            let (u, v) = (fx * w as f64, fy * h as f64);
            let half_diag = ((w * w + h * h) as f64).sqrt() / 2.0;
            (u * u + v * v).sqrt() / half_diag
        }
    }
}

pub(crate) struct LowPass {
    pub w: usize,
    pub h: usize,
    pub wp: usize,
    pub hp: usize,
    wc: usize,
    /// Per column `kx` of the half spectrum: largest |ky| that passes, or `None`.
    keep: Vec<Option<usize>>,
    /// Columns `0..active` have at least one passing bin (D grows with |fx|).
    active: usize,
    /// Every bin passes: the filter is the identity and the FFT is skipped.
    pub all_pass: bool,
    r2c: Arc<dyn RealToComplex<f32>>,
    c2r: Arc<dyn ComplexToReal<f32>>,
    fwd: Arc<dyn Fft<f32>>,
    inv: Arc<dyn Fft<f32>>,
    /// Padded real image minus `offset`, `hp` rows of `wp`. f32: half the memory traffic
    /// and twice the SIMD lanes of f64; with the mean taken out first, the round-off stays
    /// far below one depth count (`matches_naive_dft_reference`).
    pub real: Vec<f32>,
    /// Mean of the loaded image (the DC term passes the filter unchanged).
    pub offset: f64,
    spec: Vec<Complex<f32>>,
    cols: Vec<Complex<f32>>,
    rscratch: Vec<Complex<f32>>,
    cscratch: Vec<Complex<f32>>,
    pub key: (usize, usize, u64, CutoffMode, u32),
}

impl LowPass {
    pub fn new(w: usize, h: usize, pad: u32, cutoff: f64, mode: CutoffMode) -> Self {
        let pad = pad as usize;
        let wp = next_fast_len(w + 2 * pad);
        let hp = next_fast_len(h + 2 * pad);
        let wc = wp / 2 + 1;
        let mut keep = Vec::with_capacity(wc);
        for kx in 0..wc {
            let fx = kx as f64 / wp as f64;
            let mut k = None;
            for ky in 0..=hp / 2 {
                if bin_distance(mode, fx, ky as f64 / hp as f64, w, h) <= cutoff {
                    k = Some(ky);
                } else {
                    break;
                }
            }
            keep.push(k);
        }
        let active = keep.iter().take_while(|k| k.is_some()).count();
        let all_pass = active == wc && keep.iter().all(|k| *k == Some(hp / 2));
        let mut rp = RealFftPlanner::<f32>::new();
        let r2c = rp.plan_fft_forward(wp);
        let c2r = rp.plan_fft_inverse(wp);
        let mut cp = FftPlanner::<f32>::new();
        let fwd = cp.plan_fft_forward(hp);
        let inv = cp.plan_fft_inverse(hp);
        let rs = r2c.get_scratch_len().max(c2r.get_scratch_len());
        let cs = fwd
            .get_inplace_scratch_len()
            .max(inv.get_inplace_scratch_len());
        Self {
            w,
            h,
            wp,
            hp,
            wc,
            keep,
            active,
            all_pass,
            r2c,
            c2r,
            fwd,
            inv,
            real: vec![0.0; wp * hp],
            offset: 0.0,
            spec: vec![Complex::default(); wc * hp],
            cols: vec![Complex::default(); active * hp],
            rscratch: vec![Complex::default(); rs],
            cscratch: vec![Complex::default(); cs],
            key: (w, h, cutoff.to_bits(), mode, pad as u32),
        }
    }

    /// Fill `real` from the `w*h` image `src` with mirror padding.
    pub fn load(&mut self, src: &[f64]) {
        let (w, h, wp, hp) = (self.w, self.h, self.wp, self.hp);
        let mean = src.iter().sum::<f64>() / src.len().max(1) as f64;
        self.offset = mean;
        for y in 0..hp {
            let sy = pad_source(y, h, hp);
            let srow = &src[sy * w..sy * w + w];
            let drow = &mut self.real[y * wp..y * wp + wp];
            for (d, &v) in drow[..w].iter_mut().zip(srow) {
                *d = (v - mean) as f32;
            }
            for (x, d) in drow.iter_mut().enumerate().skip(w) {
                *d = (srow[pad_source(x, w, wp)] - mean) as f32;
            }
        }
    }

    /// Filter `real` in place. Errors only if realfft rejects a buffer length (a bug).
    pub fn run(&mut self) -> Result<(), realfft::FftError> {
        if self.all_pass {
            return Ok(());
        }
        let (wp, hp, wc, active) = (self.wp, self.hp, self.wc, self.active);
        for (r, s) in self
            .real
            .chunks_exact_mut(wp)
            .zip(self.spec.chunks_exact_mut(wc))
        {
            self.r2c.process_with_scratch(r, s, &mut self.rscratch)?;
        }
        // Transpose the active columns so each is contiguous for the column FFT.
        for y in 0..hp {
            let srow = &self.spec[y * wc..y * wc + active];
            for (kx, v) in srow.iter().enumerate() {
                self.cols[kx * hp + y] = *v;
            }
        }
        if active > 0 {
            self.fwd
                .process_with_scratch(&mut self.cols, &mut self.cscratch);
            let scale = 1.0 / (wp * hp) as f32;
            for (col, k) in self.cols.chunks_exact_mut(hp).zip(&self.keep) {
                // `k` is Some for every active column.
                let k = k.unwrap_or(0);
                for (ky, c) in col.iter_mut().enumerate() {
                    let sky = if ky <= hp / 2 { ky } else { hp - ky };
                    *c = if sky <= k {
                        *c * scale
                    } else {
                        Complex::default()
                    };
                }
            }
            self.inv
                .process_with_scratch(&mut self.cols, &mut self.cscratch);
        }
        for y in 0..hp {
            let srow = &mut self.spec[y * wc..(y + 1) * wc];
            for (kx, v) in srow[..active].iter_mut().enumerate() {
                *v = self.cols[kx * hp + y];
            }
            srow[active..].fill(Complex::default());
            // Hermitian symmetry makes these real up to rounding; realfft wants exact zeros.
            srow[0].im = 0.0;
            if wp.is_multiple_of(2) {
                srow[wc - 1].im = 0.0;
            }
        }
        for (s, r) in self
            .spec
            .chunks_exact_mut(wc)
            .zip(self.real.chunks_exact_mut(wp))
        {
            self.c2r.process_with_scratch(s, r, &mut self.rscratch)?;
        }
        Ok(())
    }
}
