//! Point clouds from depth images (structure of arrays, `f32`).

use crate::{Kernel, SegmentError};
use depthflow_contract::FrameHeader;

/// Depth noise of a Kinect v1 class sensor, standard deviation in metres at range `z` (m),
/// for a surface facing the camera (Nguyen, Izadi, Lovell 2012: `0.0012 + 0.0019 (z-0.4)^2`).
pub fn kinect_sigma(z: f64) -> f64 {
    0.0012 + 0.0019 * (z - 0.4) * (z - 0.4)
}

/// Inlier threshold at range `z`: `max(threshold_m, sigmas * kinect_sigma(z))`; `sigmas = 0`
/// gives a constant threshold.
pub fn threshold_at(z: f64, threshold_m: f64, sigmas: f64) -> f64 {
    threshold_m.max(sigmas * kinect_sigma(z))
}

/// Points in structure-of-arrays layout so the scoring loops auto-vectorise.
///
/// `w[i]` is the relative precision of point `i`: its inlier threshold is `threshold_m / w[i]`
/// (1 everywhere for a constant threshold). `pixel[i]` is the full-resolution pixel index the
/// point stands for (the block's top-left pixel when downsampled), or the point's index for
/// clouds not made from images.
#[derive(Debug, Clone, Default)]
pub struct Cloud {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub z: Vec<f32>,
    pub w: Vec<f32>,
    pub pixel: Vec<u32>,
}

/// How [`Cloud::from_depth`] samples the image.
#[derive(Debug, Clone, Copy)]
pub struct CloudParams {
    /// Block size `s` (1 = every pixel).
    pub downsample: usize,
    pub kernel: Kernel,
    /// Points farther than this are background and left out.
    pub max_range_m: f64,
    /// See [`threshold_at`].
    pub threshold_m: f64,
    pub noise_sigmas: f64,
}

impl Cloud {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.w.clear();
        self.pixel.clear();
    }

    #[inline]
    pub fn push(&mut self, p: [f32; 3], w: f32, pixel: u32) {
        self.x.push(p[0]);
        self.y.push(p[1]);
        self.z.push(p[2]);
        self.w.push(w);
        self.pixel.push(pixel);
    }

    pub fn point(&self, i: usize) -> [f32; 3] {
        [self.x[i], self.y[i], self.z[i]]
    }

    /// A cloud with a constant threshold (`w = 1`); non-finite points are skipped.
    pub fn from_points(points: &[[f32; 3]]) -> Cloud {
        let mut c = Cloud::default();
        for (i, p) in points.iter().enumerate() {
            if p.iter().all(|v| v.is_finite()) {
                c.push(*p, 1.0, i as u32);
            }
        }
        c
    }

    /// Keeps the points where `keep[i]`.
    pub fn retain_into(&self, keep: &[bool], out: &mut Cloud) {
        out.clear();
        for (i, &k) in keep.iter().enumerate().take(self.len()) {
            if k {
                out.push(self.point(i), self.w[i], self.pixel[i]);
            }
        }
    }

    /// Back-projects `depth` (`width*height` counts of `frame.depth_unit_m`, 0 = invalid)
    /// with the frame's pinhole intrinsics: `x = (u-cx) z / fx`, `y = (v-cy) z / fy`.
    ///
    /// Downsampling follows the paper's eq. 3 over `s x s` blocks: [`Kernel::Box`] averages the
    /// valid depths of the block (invalid pixels do not count, so holes do not pull the mean
    /// towards the camera) at the block centre; [`Kernel::Nearest`] takes the block's centre
    /// pixel. Points beyond `max_range_m` are dropped (far background).
    pub fn from_depth(
        frame: &FrameHeader,
        depth: &[u16],
        p: &CloudParams,
        out: &mut Cloud,
    ) -> Result<(), SegmentError> {
        frame
            .validate_depth(depth.len())
            .map_err(|source| SegmentError::Frame {
                stem: frame.stem(),
                sequence: frame.sequence,
                source,
            })?;
        if p.downsample == 0 {
            return Err(SegmentError::Config("downsample must be >= 1".into()));
        }
        out.clear();
        let (w, h) = (frame.width as usize, frame.height as usize);
        let s = p.downsample;
        let unit = frame.depth_unit_m;
        let (fx, fy, cx, cy) = (frame.fx, frame.fy, frame.cx, frame.cy);
        let max_z = p.max_range_m;
        for by in 0..h.div_ceil(s) {
            for bx in 0..w.div_ceil(s) {
                let (x0, y0) = (bx * s, by * s);
                let (x1, y1) = ((x0 + s).min(w), (y0 + s).min(h));
                let (z, u, v) = match p.kernel {
                    Kernel::Nearest => {
                        let (u, v) = ((x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2);
                        let d = depth.get(v * w + u).copied().unwrap_or(0);
                        (d as f64 * unit, u as f64, v as f64)
                    }
                    Kernel::Box => {
                        // Invalid pixels are 0: they add nothing to the sum, and are not
                        // counted (no branch per pixel).
                        let (mut sum, mut n) = (0u64, 0u32);
                        for row in depth[y0 * w..y1 * w].chunks_exact(w) {
                            for &d in &row[x0..x1] {
                                sum += d as u64;
                                n += u32::from(d != 0);
                            }
                        }
                        let z = if n == 0 {
                            0.0
                        } else {
                            sum as f64 / n as f64 * unit
                        };
                        (z, (x0 + x1 - 1) as f64 * 0.5, (y0 + y1 - 1) as f64 * 0.5)
                    }
                };
                if z <= 0.0 || z > max_z || !z.is_finite() {
                    continue;
                }
                let x = (u - cx) * z / fx;
                let y = (v - cy) * z / fy;
                let t = threshold_at(z, p.threshold_m, p.noise_sigmas);
                out.push(
                    [x as f32, y as f32, z as f32],
                    (p.threshold_m / t) as f32,
                    (y0 * w + x0) as u32,
                );
            }
        }
        Ok(())
    }
}
