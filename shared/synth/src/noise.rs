//! Kinect v1 sensor model applied to the ideal ray-cast depth.

use rand::RngCore;
use rand_chacha::ChaCha8Rng;

/// Parameters of the Kinect v1 model (defaults calibrated against the real frames, see the
/// crate docs).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseParams {
    /// Focal length of the IR camera used for disparity, pixels (at 640 wide; scaled with width).
    pub disparity_focal_px: f64,
    /// Projector-camera baseline, metres. The projector sits at +x (image right) of the camera,
    /// so shadows fall to the left of foreground objects, as in the real frames.
    pub baseline_m: f64,
    /// Disparity quantisation step, pixels (Kinect v1: 1/8).
    pub disparity_step_px: f64,
    /// Gaussian noise added to the disparity, pixels. Constant in disparity means
    /// `sigma_z = sigma_d * z^2 / (f b)`: 0.045 px gives 1.03e-3 * z^2 m.
    pub disparity_sigma_px: f64,
    /// Probability that a pixel next to a depth jump larger than `edge_jump_m` is lost.
    pub edge_dropout: f64,
    /// Depth jump that counts as an edge, metres.
    pub edge_jump_m: f64,
    /// Probability that any pixel is lost.
    pub dropout: f64,
}

impl Default for NoiseParams {
    fn default() -> Self {
        NoiseParams {
            disparity_focal_px: 580.0,
            baseline_m: 0.075,
            disparity_step_px: 0.125,
            disparity_sigma_px: 0.045,
            edge_dropout: 0.1,
            edge_jump_m: 0.02,
            dropout: 0.0005,
        }
    }
}

/// Uniform in (0, 1) with 32 bits, never 0.
fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u32() as f64 + 0.5) * (1.0 / 4_294_967_296.0)
}

/// Applies the sensor model to an ideal depth map (metres, 0 = no surface) with a noise
/// stream of its own, `ChaCha8Rng::seed_from_u64(seed)`; [`crate::render`] calls the same model.
pub fn apply_sensor(z: &mut [f64], width: usize, height: usize, p: &NoiseParams, seed: u64) {
    use rand::SeedableRng;
    let n = width * height;
    if z.len() != n {
        return;
    }
    apply(z, width, height, p, &mut ChaCha8Rng::seed_from_u64(seed));
}

/// Applies the model in place. `z` is the ideal depth in metres (0 = no surface), row-major
/// `width x height`; the result is quantised depth in metres, 0 where the sensor gives nothing.
pub fn apply(z: &mut [f64], width: usize, height: usize, p: &NoiseParams, rng: &mut ChaCha8Rng) {
    let f = p.disparity_focal_px * width as f64 / 640.0;
    let fb = f * p.baseline_m;
    let n = width * height;
    let mut lost = vec![false; n];
    // Projector shadow: with a pure x baseline the projector's epipolar lines are image rows.
    // Scanning a row from the projector's side (right), a point is lit only if its projector
    // column u - f b / z is left of every projector column already seen.
    for v in 0..height {
        let row = &z[v * width..(v + 1) * width];
        let mut seen = f64::INFINITY;
        for u in (0..width).rev() {
            let d = row[u];
            if d <= 0.0 {
                continue;
            }
            let up = u as f64 - fb / d;
            if up > seen {
                lost[v * width + u] = true;
            } else {
                seen = seen.min(up);
            }
        }
    }
    // Edge dropouts: the correlation window straddling a jump often fails on both sides.
    for v in 0..height {
        for u in 0..width {
            let i = v * width + u;
            let d = z[i];
            if d <= 0.0 {
                continue;
            }
            let mut edge = false;
            let mut check = |j: usize| {
                let e = z[j];
                if e <= 0.0 || (e - d).abs() > p.edge_jump_m {
                    edge = true;
                }
            };
            if u > 0 {
                check(i - 1);
            }
            if u + 1 < width {
                check(i + 1);
            }
            if v > 0 {
                check(i - width);
            }
            if v + 1 < height {
                check(i + width);
            }
            if edge && unit(rng) < p.edge_dropout {
                lost[i] = true;
            }
        }
    }
    // Disparity noise and 1/8 px quantisation. The noise is the Irwin-Hall sum of four 16-bit
    // uniforms scaled to unit variance: near-Gaussian (bounded at +-3.46 sigma), one draw per
    // pixel and only integer-to-float arithmetic, so no libm function enters the bytes and it
    // is several times faster than Box-Muller.
    for i in 0..n {
        let d = z[i];
        let x = rng.next_u64();
        let sum = (x & 0xffff) + (x >> 16 & 0xffff) + (x >> 32 & 0xffff) + (x >> 48);
        let g = (sum as f64 + 2.0) * (1.0 / 65536.0) - 2.0;
        let g = g * 3f64.sqrt();
        let drop = unit(rng) < p.dropout;
        if d <= 0.0 || lost[i] || drop {
            z[i] = 0.0;
            continue;
        }
        let disp = fb / d + p.disparity_sigma_px * g;
        let q = (disp / p.disparity_step_px).round() * p.disparity_step_px;
        z[i] = if q > 0.0 { fb / q } else { 0.0 };
    }
}
