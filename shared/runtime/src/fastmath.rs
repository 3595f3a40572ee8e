//! Vectorisable `exp` and `ln_1p` for the stages' hot loops.
//!
//! libm's `expf`/`log1pf` are one call per value (no SIMD), and `expf` takes a slow path on
//! underflow. These are plain arithmetic on bit patterns, so a loop over them vectorises, and
//! they round identically on every CPU (no FMA contraction, no libm). Relative error below
//! 3e-7 (`exp_neg`) and 4e-7 (`ln_1p`), about 2 ulp; see the tests.

/// `eˣ` for `x ≤ 0`; arguments below -87 (and NaN) give 0, positive ones are clamped to 0.
/// Cody-Waite reduction to `r ∈ [-ln2/2, ln2/2]`, degree-6 Taylor polynomial, `2ⁿ` from
/// exponent bits.
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let a = x.clamp(-87.0, 0.0);
    // Round to nearest by the 1.5·2²³ trick (`f32::round` is a libm call without SSE4.1):
    // `k` has an ulp of 1, so its bits are those of 1.5·2²³ plus the integer.
    const MAGIC: f32 = 12_582_912.0;
    let k = a * LOG2E + MAGIC;
    let n = k - MAGIC;
    let r = (a - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // n ∈ [-126, 0]: a normal power of two. The integer comes from `k`'s bits, not from
    // `n as i32`, whose saturating conversion does not vectorise.
    let ni = k.to_bits() as i32 - MAGIC.to_bits() as i32;
    let scale = f32::from_bits(((ni + 127) as u32) << 23);
    if x >= -87.0 { p * scale } else { 0.0 }
}

/// `ln(1 + x)` for finite `x ≥ 0`. `u = 1 + x` is split into `2ᵉ m` with `m ∈ [√½, √2)`,
/// `ln m = 2 atanh((m-1)/(m+1))` by its odd series; Goldberg's correction `x / (u - 1)` keeps
/// small `x` (where `1 + x` rounds) accurate.
#[inline(always)]
pub fn ln_1p(x: f32) -> f32 {
    const LN2: f32 = std::f32::consts::LN_2;
    let u = 1.0 + x.max(0.0);
    let bits = u.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = m > std::f32::consts::SQRT_2;
    m = if big { m * 0.5 } else { m };
    e += big as i32;
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let lnm = 2.0 * s * (1.0 + s2 * (1.0 / 3.0 + s2 * (1.0 / 5.0 + s2 * (1.0 / 7.0 + s2 / 9.0))));
    let ln_u = e as f32 * LN2 + lnm;
    let d = u - 1.0;
    if d == 0.0 { x } else { ln_u * (x / d) }
}

/// `ln(1 + eˢ)` (softplus) for finite `s`, as `max(s, 0) + ln(1 + e^(-|s|))`; the last
/// term, `ln(1 + y)` for `y ∈ (0, 1]`, by a degree-8 polynomial `y p(y)` (a Chebyshev fit
/// of `ln(1+y)/y` on [0, 1]), so there is one `exp` and no division or `ln`. Absolute error
/// below 1e-6 (relative to `max(1, s)`), see the tests.
#[inline(always)]
pub fn softplus(s: f32) -> f32 {
    let y = exp_neg(-s.abs());
    let p = 0.999_999_5
        + y * (-0.499_963_55
            + y * (0.332_652_4
                + y * (-0.244_533_25
                    + y * (0.176_597_32
                        + y * (-0.106_797_87 + y * (0.043_658_515 + y * -0.008_466_253))))));
    s.max(0.0) + y * p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_neg_matches_libm() {
        let mut worst = 0f64;
        for i in 0..200_000 {
            let x = -(i as f32) * 87.0 / 200_000.0;
            let e = (x as f64).exp();
            worst = worst.max((exp_neg(x) as f64 - e).abs() / e);
        }
        assert!(worst < 3e-7, "worst relative error {worst:e}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(-87.5), 0.0);
        assert_eq!(exp_neg(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp_neg(f32::NAN), 0.0);
    }

    #[test]
    fn ln_1p_matches_libm() {
        let mut worst = 0f64;
        // Logarithmic sweep from 1e-12 to 1e30, plus 0.
        for i in 0..200_000 {
            let x = 10f64.powf(-12.0 + 42.0 * i as f64 / 200_000.0) as f32;
            let e = (x as f64).ln_1p();
            worst = worst.max((ln_1p(x) as f64 - e).abs() / e);
        }
        assert!(worst < 4e-7, "worst relative error {worst:e}");
        assert_eq!(ln_1p(0.0), 0.0);
    }

    #[test]
    fn softplus_matches_f64() {
        let mut worst = 0f64;
        for i in 0..400_001 {
            let s = -100.0 + 200.0 * i as f64 / 400_000.0;
            let e = if s > 0.0 {
                s + (-s).exp().ln_1p()
            } else {
                s.exp().ln_1p()
            };
            let got = softplus(s as f32) as f64;
            worst = worst.max((got - e).abs() / s.abs().max(1.0));
        }
        assert!(worst < 1e-6, "worst error {worst:e}");
        assert_eq!(softplus(-200.0), 0.0);
        assert!((softplus(0.0) as f64 - std::f64::consts::LN_2).abs() < 1e-6);
    }
}
