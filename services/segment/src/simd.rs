//! Run-time SIMD dispatch of the segmenter's per-pixel passes (design: `SIMD.md`).
//!
//! Each pass over the image that the compiler vectorises is a *kernel*, declared with
//! [`kernel!`]: one body, compiled twice, once for the baseline target (x86-64: SSE2) and
//! once with AVX2 enabled, the AVX2 copy chosen at each call when the CPU has it. Helpers a
//! kernel calls are `#[inline(always)]` so that they are compiled into both copies. Kernels
//! are whole passes (one call per frame, or per plane), so the check costs nothing next to
//! their work, and each pass's code is compiled with the instructions it runs.
//!
//! AVX2 only, never FMA: a fused multiply-add rounds once where the baseline rounds twice,
//! and the label images and tables must be bit for bit those of any other CPU.

/// Whether this CPU runs the AVX2 copies (std caches the CPUID answer; this is a load and
/// a test). In unit tests, `baseline_only` can turn them off for the current thread.
#[inline]
pub(crate) fn avx2() -> bool {
    #[cfg(test)]
    if BASELINE.with(std::cell::Cell::get) {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
thread_local! {
    static BASELINE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with every kernel on its baseline copy (this thread only), to compare the two.
#[cfg(test)]
pub(crate) fn baseline_only<R>(f: impl FnOnce() -> R) -> R {
    BASELINE.with(|b| b.set(true));
    let r = f();
    BASELINE.with(|b| b.set(false));
    r
}

/// Declares a kernel `name`, dispatching at each call ([`avx2`]) to `body` compiled for
/// AVX2 or for the baseline target. `body` has the kernel's signature and is
/// `#[inline(always)]`, so that each copy compiles all of it (and rustfmt formats it, which
/// it does not do inside a macro's braces). Parameters are plain identifiers (no patterns,
/// no generics): the macro forwards them.
///
/// ```ignore
/// kernel! {
///     /// Docs of the kernel.
///     pub(super) fn sum_sq(x: &[f32]) -> f32 => sum_sq_body;
/// }
/// #[inline(always)]
/// fn sum_sq_body(x: &[f32]) -> f32 {
///     x.iter().fold(0.0, |a, &v| a + v * v)
/// }
/// ```
macro_rules! kernel {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? => $body:path;
    ) => {
        $(#[$attr])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            #[allow(clippy::too_many_arguments)]
            fn avx2($($arg: $ty),*) $(-> $ret)? {
                $body($($arg),*)
            }

            #[cfg(target_arch = "x86_64")]
            if $crate::simd::avx2() {
                // SAFETY: the CPU has AVX2 (checked just above).
                return unsafe { avx2($($arg),*) };
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use kernel;

#[cfg(test)]
mod tests {
    use super::*;

    kernel! {
        /// Sums in order (the vectorised copies must not reassociate it).
        fn sum_sq(x: &[f32]) -> f32 => sum_sq_body;
    }

    #[inline(always)]
    fn sum_sq_body(x: &[f32]) -> f32 {
        x.iter().fold(0.0, |a, &v| a + v * v)
    }

    #[test]
    fn both_copies_agree_bit_for_bit() {
        let x: Vec<f32> = (0..1000).map(|i| (i as f32 * 0.37).sin() * 1e3).collect();
        let fast = sum_sq(&x);
        let base = baseline_only(|| sum_sq(&x));
        assert_eq!(fast.to_bits(), base.to_bits());
        assert!(!baseline_only(avx2));
    }
}
