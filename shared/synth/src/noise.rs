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
    /// Spatial correlation of the disparity noise: the white noise is filtered, along rows
    /// and then along columns, by the two-sided kernel `w_k = noise_decay^|k|` (correlation
    /// length `-1 / ln(noise_decay)` px). 0 (the default) gives white noise; see
    /// [`NoiseParams::correlated`].
    pub noise_decay: f64,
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
            noise_decay: 0.0,
        }
    }
}

impl NoiseParams {
    /// White disparity noise (the default) leaves a per-pixel speckle that real Kinect
    /// frames do not have: the sensor computes disparity by matching a window of its
    /// speckle pattern, so neighbouring pixels share their error. On the real board behind
    /// the turntable the plane residual's lag-1 autocorrelation is 0.72 along rows and 0.61
    /// along columns; with white noise 0.00, with this model 0.69 and 0.61 at the same
    /// 1.39 mm residual (`calibration` test; the larger sigma because plane fits absorb
    /// part of a correlated error).
    ///
    /// Not the default, because on 2026-12-17 it lost more than it gained. The synthetic
    /// segmentation test fell from mean object IoU 0.907 to 0.892 (thin objects in the
    /// band; 3 of 100 floors instead of 1 not found). Desk_1 objects named right, trained
    /// on the Washington crops + `synthetic:S` (+ the other half of desk_1): halves
    /// 0.958/1.000 -> 0.938/0.974; without desk_1 data, S = 1-4, 0.931/0.954/0.954/0.943
    /// (mean 0.946) -> 0.874/0.989/0.897/0.989 (mean 0.937). What it does carry over is
    /// appearance: with bowl_1 left out of training, its 580 real crops were named `bowl`
    /// 66.2 -> 73.8 % (gradient and LBP families alone: 0 -> 37 %). Select it with
    /// `synthetic:SEED?noise=correlated`.
    pub fn correlated() -> Self {
        NoiseParams {
            disparity_sigma_px: 0.052,
            noise_decay: 0.72,
            ..NoiseParams::default()
        }
    }
}

/// Removes object pixels seen at grazing incidence: pixel `i` of instance `k = inst[i]`
/// (1-based) is lost when the angle between its viewing ray and the surface normal exceeds
/// the object's `theta_max`, given as `max_cos[k-1] = cos(theta_max)` (see
/// [`crate::objects::GRAZING_COS`]). The normal comes from central differences of the
/// ideal depth between pixels of the same instance (one-sided at the object's outline);
/// the ray of pixel `(u, v)` is `(ray_u[u], ray_v[v], 1)`, i.e. `((u - cx) / fx,
/// (v - cy) / fy, 1)`. Squared cosines are compared, so no libm function is involved.
pub fn grazing_loss(
    z: &mut [f64],
    inst: &[u16],
    width: usize,
    height: usize,
    ray_u: &[f64],
    ray_v: &[f64],
    max_cos: &[f64],
) {
    let n = width * height;
    if z.len() != n || inst.len() != n || ray_u.len() != width || ray_v.len() != height {
        return;
    }
    let src = z.to_vec();
    let point = |i: usize| {
        let (u, v) = (i % width, i / width);
        [ray_u[u] * src[i], ray_v[v] * src[i], src[i]]
    };
    let same = |i: usize, j: usize| inst[j] == inst[i] && src[j] > 0.0;
    // Tangent through pixel `i` from its neighbours `a` (before) and `b` (after).
    let tangent = |i: usize, a: Option<usize>, b: Option<usize>| {
        let a = a.filter(|&a| same(i, a));
        let b = b.filter(|&b| same(i, b));
        let (p, q) = match (a, b) {
            (Some(a), Some(b)) => (point(a), point(b)),
            (Some(a), None) => (point(a), point(i)),
            (None, Some(b)) => (point(i), point(b)),
            (None, None) => return None,
        };
        Some([q[0] - p[0], q[1] - p[1], q[2] - p[2]])
    };
    for v in 0..height {
        for u in 0..width {
            let i = v * width + u;
            let k = inst[i] as usize;
            let Some(&c) = max_cos.get(k.wrapping_sub(1)) else {
                continue;
            };
            if src[i] <= 0.0 {
                continue;
            }
            let tu = tangent(
                i,
                u.checked_sub(1).map(|_| i - 1),
                (u + 1 < width).then_some(i + 1),
            );
            let tv = tangent(
                i,
                v.checked_sub(1).map(|_| i - width),
                (v + 1 < height).then_some(i + width),
            );
            let (Some(a), Some(b)) = (tu, tv) else {
                continue;
            };
            let nrm = [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ];
            let ray = [ray_u[u], ray_v[v], 1.0];
            let dot = nrm[0] * ray[0] + nrm[1] * ray[1] + nrm[2] * ray[2];
            let nn = nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2];
            let rr = ray[0] * ray[0] + ray[1] * ray[1] + 1.0;
            if nn > 0.0 && dot * dot < c * c * nn * rr {
                z[i] = 0.0;
            }
        }
    }
}

/// Near-Gaussian with unit variance: the Irwin-Hall sum of the four 16-bit quarters of one
/// 64-bit draw, centred and scaled.
fn irwin_hall(rng: &mut ChaCha8Rng) -> f64 {
    let x = rng.next_u64();
    let sum = (x & 0xffff) + (x >> 16 & 0xffff) + (x >> 32 & 0xffff) + (x >> 48);
    ((sum as f64 + 2.0) * (1.0 / 65536.0) - 2.0) * 3f64.sqrt()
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
    // is several times faster than Box-Muller. It is then correlated (`noise_decay`) with
    // every pixel kept at unit variance.
    let mut g = vec![0.0f64; n];
    let mut drop = vec![false; n];
    for i in 0..n {
        g[i] = irwin_hall(rng);
        drop[i] = unit(rng) < p.dropout;
    }
    let g = if p.noise_decay > 0.0 {
        correlate(&g, width, height, p.noise_decay)
    } else {
        g
    };
    for i in 0..n {
        let d = z[i];
        if d <= 0.0 || lost[i] || drop[i] {
            z[i] = 0.0;
            continue;
        }
        let disp = fb / d + p.disparity_sigma_px * g[i];
        let q = (disp / p.disparity_step_px).round() * p.disparity_step_px;
        z[i] = if q > 0.0 { fb / q } else { 0.0 };
    }
}

/// Filters a row-major field of unit-variance white noise along rows and then along columns
/// with `w_k = decay^|k|`, `|k| <= r` (`decay^r` just under 1 %). Each output is divided by
/// the root of the sum of the squared weights it used, so every pixel keeps unit variance,
/// also at the border where the kernel is cut. Powers by repeated multiplication: no libm.
fn correlate(g: &[f64], width: usize, height: usize, decay: f64) -> Vec<f64> {
    if !(decay > 0.0 && decay < 1.0) || g.len() != width * height {
        return g.to_vec();
    }
    let mut w = vec![1.0f64];
    while *w.last().unwrap_or(&0.0) >= 0.01 && w.len() < 64 {
        w.push(w[w.len() - 1] * decay);
    }
    let r = w.len() - 1;
    // One pass along a line of `len` samples `stride` apart, starting at `start`.
    let pass = |src: &[f64], dst: &mut [f64], start: usize, stride: usize, len: usize| {
        for i in 0..len {
            let (lo, hi) = (i.saturating_sub(r), (i + r).min(len - 1));
            let (mut s, mut e) = (0.0, 0.0);
            for j in lo..=hi {
                let wk = w[i.abs_diff(j)];
                s += wk * src[start + j * stride];
                e += wk * wk;
            }
            dst[start + i * stride] = s / e.sqrt();
        }
    };
    let mut rows = vec![0.0f64; g.len()];
    for v in 0..height {
        pass(g, &mut rows, v * width, 1, width);
    }
    let mut out = vec![0.0f64; g.len()];
    for u in 0..width {
        pass(&rows, &mut out, u, width, height);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The correlated field keeps unit variance and has the kernel's lag-1 correlation
    /// along rows and columns; decay 0 leaves the field as it is.
    #[test]
    fn correlated_noise_statistics() {
        use rand::SeedableRng;
        let (w, h) = (300usize, 300usize);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let g: Vec<f64> = (0..w * h).map(|_| irwin_hall(&mut rng)).collect();
        assert_eq!(correlate(&g, w, h, 0.0), g);
        let a = 0.72f64;
        let c = correlate(&g, w, h, a);
        let var = c.iter().map(|x| x * x).sum::<f64>() / c.len() as f64;
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
        // Kernel autocorrelation at lag 1: sum_k w_k w_(k+1) / sum_k w_k^2 over |k| <= 15 (the kernel stops at the first weight under 1 %).
        let wk = |k: i32| a.powi(k.abs());
        let num: f64 = (-15..15).map(|k| wk(k) * wk(k + 1)).sum();
        let den: f64 = (-15..=15).map(|k| wk(k) * wk(k)).sum();
        let want = num / den;
        let lag = |step: usize, ok: &dyn Fn(usize) -> bool| {
            let (mut s, mut n) = (0.0, 0usize);
            for i in (0..w * h - step).filter(|&i| ok(i)) {
                s += c[i] * c[i + step];
                n += 1;
            }
            s / n as f64
        };
        let rows = lag(1, &|i| i % w + 1 < w);
        let cols = lag(w, &|_| true);
        for got in [rows, cols] {
            assert!((got - want).abs() < 0.05, "lag-1 {got}, kernel {want}");
        }
    }

    /// A vertical cylinder (axis along image y) in front of the camera: exactly the pixels
    /// whose analytic incidence angle exceeds `theta_max` are lost (up to the one-pixel
    /// baseline of the finite-difference normal at the outline).
    #[test]
    fn grazing_loss_follows_incidence_angle() {
        let (w, h, f) = (200usize, 40usize, 500.0);
        let (c, r) = (1.0f64, 0.05f64); // axis at z = 1 m, radius 5 cm
        let ray_u: Vec<f64> = (0..w).map(|u| (u as f64 - 100.0) / f).collect();
        let ray_v: Vec<f64> = (0..h).map(|v| (v as f64 - 20.0) / f).collect();
        let mut z = vec![0.0; w * h];
        let mut inst = vec![0u16; w * h];
        let mut incidence = vec![0.0f64; w];
        for u in 0..w {
            // Ray (a, 1) in the x-z plane against x^2 + (z - c)^2 = r^2.
            let a = ray_u[u];
            let (qa, qb, qc) = (a * a + 1.0, -2.0 * c, c * c - r * r);
            let disc = qb * qb - 4.0 * qa * qc;
            if disc < 0.0 {
                continue;
            }
            let t = (-qb - disc.sqrt()) / (2.0 * qa);
            let n = [a * t / r, (t - c) / r];
            let cos = (-(n[0] * a + n[1]) / (a * a + 1.0).sqrt()).clamp(-1.0, 1.0);
            incidence[u] = cos.acos().to_degrees();
            for v in 0..h {
                z[v * w + u] = t;
                inst[v * w + u] = 1;
            }
        }
        let before = z.clone();
        grazing_loss(&mut z, &inst, w, h, &ray_u, &ray_v, &[0.5]); // 60 degrees
        let (mut kept, mut lost) = (0, 0);
        for u in 0..w {
            let i = 20 * w + u;
            if before[i] <= 0.0 {
                continue;
            }
            if z[i] > 0.0 {
                kept += 1;
                assert!(
                    incidence[u] < 63.0,
                    "kept at {:.1} deg (u {u})",
                    incidence[u]
                );
            } else {
                lost += 1;
                assert!(
                    incidence[u] > 57.0,
                    "lost at {:.1} deg (u {u})",
                    incidence[u]
                );
            }
        }
        // Half-width kept: r sin 60 of r, so about 13 % of the silhouette is lost.
        assert!(kept > 0 && lost > 0);
        let frac = lost as f64 / (kept + lost) as f64;
        assert!((0.08..0.2).contains(&frac), "lost fraction {frac}");
        // Background and non-object pixels are never touched.
        assert_eq!(z.iter().filter(|&&d| d > 0.0).count(), kept * h);
    }
}
