#![allow(clippy::needless_range_loop)]
use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_image(w: usize, h: usize, seed: u64) -> Vec<u16> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..w * h).map(|_| rng.random_range(500..5000)).collect()
}

/// Naive O(N^2) 2-D DFT (N = pixels) of the mirror-padded image with the same H, in f64.
fn reference_lpf(
    img: &[f64],
    w: usize,
    h: usize,
    pad: u32,
    cutoff: f64,
    mode: CutoffMode,
) -> Vec<f64> {
    let wp = lpf::next_fast_len(w + 2 * pad as usize);
    let hp = lpf::next_fast_len(h + 2 * pad as usize);
    let mut p = vec![0.0; wp * hp];
    for y in 0..hp {
        for x in 0..wp {
            p[y * wp + x] = img[lpf::pad_source(y, h, hp) * w + lpf::pad_source(x, w, wp)];
        }
    }
    let signed = |k: usize, n: usize| {
        if k <= n / 2 {
            k as f64 / n as f64
        } else {
            (k as f64 - n as f64) / n as f64
        }
    };
    let tau = std::f64::consts::TAU;
    let mut g = vec![(0.0f64, 0.0f64); wp * hp];
    for ky in 0..hp {
        for kx in 0..wp {
            let (fx, fy) = (signed(kx, wp), signed(ky, hp));
            let d = match mode {
                CutoffMode::CyclesPerPixel => (fx * fx + fy * fy).sqrt(),
                CutoffMode::PaperSamples => {
                    ((fx * w as f64).powi(2) + (fy * h as f64).powi(2)).sqrt()
                }
                CutoffMode::HalfDiagonalFraction => {
                    ((fx * w as f64).powi(2) + (fy * h as f64).powi(2)).sqrt()
                        / (((w * w + h * h) as f64).sqrt() / 2.0)
                }
            };
            if d > cutoff {
                continue;
            }
            let (mut re, mut im) = (0.0, 0.0);
            for y in 0..hp {
                for x in 0..wp {
                    let a = -tau
                        * (kx as f64 * x as f64 / wp as f64 + ky as f64 * y as f64 / hp as f64);
                    re += p[y * wp + x] * a.cos();
                    im += p[y * wp + x] * a.sin();
                }
            }
            g[ky * wp + kx] = (re, im);
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut re = 0.0;
            for ky in 0..hp {
                for kx in 0..wp {
                    let (gr, gi) = g[ky * wp + kx];
                    if gr == 0.0 && gi == 0.0 {
                        continue;
                    }
                    let a =
                        tau * (kx as f64 * x as f64 / wp as f64 + ky as f64 * y as f64 / hp as f64);
                    re += gr * a.cos() - gi * a.sin();
                }
            }
            out[y * w + x] = re / (wp * hp) as f64;
        }
    }
    out
}

#[test]
fn matches_naive_dft_reference() {
    let cases = [
        (8, 6, 0, 0.17, CutoffMode::CyclesPerPixel),
        (8, 6, 3, 0.31, CutoffMode::CyclesPerPixel),
        (16, 12, 0, 0.23, CutoffMode::CyclesPerPixel),
        (16, 12, 2, 3.3, CutoffMode::PaperSamples),
        (16, 12, 4, 0.45, CutoffMode::HalfDiagonalFraction),
        (7, 5, 1, 0.29, CutoffMode::CyclesPerPixel),
    ];
    let mut worst = 0.0f64;
    for (i, &(w, h, pad, cutoff, mode)) in cases.iter().enumerate() {
        let img = random_image(w, h, i as u64);
        let imgf: Vec<f64> = img.iter().map(|&v| f64::from(v)).collect();
        let want = reference_lpf(&imgf, w, h, pad, cutoff, mode);
        // Unrounded: the FFT path itself.
        let mut lp = lpf::LowPass::new(w, h, pad, cutoff, mode);
        assert!(!lp.all_pass);
        lp.load(&imgf);
        lp.run().unwrap();
        for y in 0..h {
            for x in 0..w {
                let d = (f64::from(lp.real[y * lp.wp + x]) + lp.offset - want[y * w + x]).abs();
                worst = worst.max(d);
                // f32 transform: round-off well below a count.
                assert!(d < 0.01, "case {i} ({x},{y}): diff {d}");
            }
        }
        // Public API: rounded counts, tolerance < 1 count (rounding at .5 may differ by 1).
        let cfg = PreprocessConfig {
            cutoff,
            cutoff_mode: mode,
            pad,
            ..PreprocessConfig::paper()
        };
        let mut out = vec![0u16; w * h];
        Preprocessor::new(cfg)
            .process(w as u32, h as u32, &img, &mut out)
            .unwrap();
        let max_count_diff = out
            .iter()
            .zip(&want)
            .map(|(&o, &r)| (f64::from(o) - r.round().clamp(1.0, 65535.0)).abs())
            .fold(0.0, f64::max);
        assert!(max_count_diff <= 1.0, "case {i}: {max_count_diff}");
    }
    println!("max |FFT - naive DFT| before rounding: {worst:.3e} counts");
}

#[test]
fn full_pad_is_symmetric_extension() {
    let n = 5;
    let got: Vec<usize> = (0..2 * n).map(|j| lpf::pad_source(j, n, 2 * n)).collect();
    assert_eq!(got, vec![0, 1, 2, 3, 4, 4, 3, 2, 1, 0]);
    // Odd pad region: first half mirrors the far edge, rest the near edge.
    let got: Vec<usize> = (0..8).map(|j| lpf::pad_source(j, 5, 8)).collect();
    assert_eq!(got, vec![0, 1, 2, 3, 4, 4, 3, 0]);
    // Pad region longer than the image.
    let got: Vec<usize> = (0..7).map(|j| lpf::pad_source(j, 2, 7)).collect();
    assert_eq!(got, vec![0, 1, 1, 0, 0, 1, 0]);
    assert_eq!(lpf::next_fast_len(641), 640 + 8); // 648 = 2^3 3^4
    assert_eq!(lpf::next_fast_len(1), 1);
}

#[test]
fn single_hole_gets_median_of_neighbours() {
    let (w, h) = (5usize, 5usize);
    let mut img: Vec<u16> = (0..25).map(|i| 1000 + 10 * i as u16).collect();
    img[12] = 0;
    let mut out = vec![0u16; 25];
    let st = fill_holes(HoleFill::Dilation, 8, w as u32, h as u32, &img, &mut out).unwrap();
    assert_eq!((st.valid_in, st.filled, st.unfilled), (24, 1, 0));
    // Neighbours 1060 1070 1080 1110 1130 1160 1170 1180: lower median 1110.
    assert_eq!(out[12], 1110);
    let mut o2 = out.clone();
    fill_holes(HoleFill::DilationMax, 8, 5, 5, &img, &mut o2).unwrap();
    assert_eq!(o2[12], 1180);
    fill_holes(HoleFill::Nearest, 8, 5, 5, &img, &mut o2).unwrap();
    assert!([1070, 1110, 1130, 1170].contains(&o2[12]));
    fill_holes(HoleFill::PushPull, 8, 5, 5, &img, &mut o2).unwrap();
    assert!((1060..=1180).contains(&o2[12]), "{}", o2[12]);
    fill_holes(HoleFill::None, 8, 5, 5, &img, &mut o2).unwrap();
    assert_eq!(o2[12], 0);
    // Valid pixels are untouched by every method.
    for (i, (&a, &b)) in img.iter().zip(&out).enumerate() {
        if a != 0 {
            assert_eq!(a, b, "pixel {i}");
        }
    }
}

#[test]
fn large_hole_centre_stays_invalid() {
    let (w, h) = (40usize, 40usize);
    let mut img = vec![2000u16; w * h];
    let inside = |x: usize, y: usize| (5..35).contains(&x) && (5..35).contains(&y);
    for y in 0..h {
        for x in 0..w {
            if inside(x, y) {
                img[y * w + x] = 0;
            }
        }
    }
    // Brute force: fillable iff some valid pixel within Euclidean distance 8.
    let mut want_unfilled = 0;
    for y in 0..h {
        for x in 0..w {
            if !inside(x, y) {
                continue;
            }
            let mut best = u64::MAX;
            for yy in 0..h {
                for xx in 0..w {
                    if !inside(xx, yy) {
                        let d =
                            ((x as i64 - xx as i64).pow(2) + (y as i64 - yy as i64).pow(2)) as u64;
                        best = best.min(d);
                    }
                }
            }
            want_unfilled += usize::from(best > 64);
        }
    }
    assert_eq!(want_unfilled, 14 * 14);
    for m in [
        HoleFill::Nearest,
        HoleFill::Dilation,
        HoleFill::DilationMax,
        HoleFill::PushPull,
    ] {
        let mut out = vec![0u16; w * h];
        let st = fill_holes(m, 8, w as u32, h as u32, &img, &mut out).unwrap();
        assert_eq!(st.unfilled, want_unfilled, "{m:?}");
        assert_eq!(st.filled, 30 * 30 - want_unfilled, "{m:?}");
        assert_eq!(out[20 * w + 20], 0);
        assert_eq!(out[6 * w + 6], 2000, "{m:?}");
        // Through the whole pipeline: the constant survives, the centre stays 0.
        let mut p = Preprocessor::new(PreprocessConfig {
            hole_fill: m,
            ..PreprocessConfig::paper()
        });
        let st2 = p.process(w as u32, h as u32, &img, &mut out).unwrap();
        assert_eq!(st2.unfilled, want_unfilled);
        for (i, &o) in out.iter().enumerate() {
            let (x, y) = (i % w, i / w);
            let centre = (13..27).contains(&x) && (13..27).contains(&y);
            assert_eq!(o, if centre { 0 } else { 2000 }, "{m:?} ({x},{y})");
        }
    }
}

#[test]
fn nearest_is_exact_euclidean() {
    let (w, h) = (23usize, 17usize);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let img: Vec<u16> = (0..w * h)
        .map(|_| {
            if rng.random_bool(0.08) {
                rng.random_range(1..60000)
            } else {
                0
            }
        })
        .collect();
    let mut vals = vec![0.0; w * h];
    let mut state = vec![0u8; w * h];
    let mut s = fill::FillScratch::default();
    fill::fill(
        HoleFill::Nearest,
        100,
        w,
        h,
        &img,
        &mut vals,
        &mut state,
        &mut s,
    );
    for i in 0..w * h {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        let best = (0..w * h)
            .filter(|&j| img[j] != 0)
            .map(|j| ((j % w) as i64 - x).pow(2) as u64 + ((j / w) as i64 - y).pow(2) as u64)
            .min()
            .unwrap();
        assert_eq!(s.d2[i], best, "pixel {i}");
        let n = s.near[i] as usize;
        assert_ne!(img[n], 0);
        assert_eq!(vals[i], f64::from(img[n]));
    }
}

#[test]
fn all_invalid_frame_stays_invalid() {
    let img = vec![0u16; 12 * 9];
    let mut out = vec![7u16; 12 * 9];
    let st = Preprocessor::new(PreprocessConfig::paper())
        .process(12, 9, &img, &mut out)
        .unwrap();
    assert!(out.iter().all(|&v| v == 0));
    assert_eq!((st.valid_in, st.filled, st.unfilled), (0, 0, 108));
}

#[test]
fn all_valid_frame_unchanged_by_filling() {
    let img = random_image(31, 19, 3);
    for m in [
        HoleFill::None,
        HoleFill::Nearest,
        HoleFill::Dilation,
        HoleFill::DilationMax,
        HoleFill::PushPull,
    ] {
        let mut out = vec![0u16; img.len()];
        let st = fill_holes(m, 8, 31, 19, &img, &mut out).unwrap();
        assert_eq!(out, img);
        assert_eq!((st.filled, st.unfilled), (0, 0));
    }
}

#[test]
fn infinite_cutoff_returns_filled_input() {
    let mut img = random_image(33, 21, 4);
    for i in (0..img.len()).step_by(7) {
        img[i] = 0;
    }
    let mut filled = vec![0u16; img.len()];
    fill_holes(
        PreprocessConfig::paper().hole_fill,
        8,
        33,
        21,
        &img,
        &mut filled,
    )
    .unwrap();
    for cutoff in [f64::INFINITY, 0.71] {
        let mut out = vec![0u16; img.len()];
        let mut p = Preprocessor::new(PreprocessConfig {
            cutoff,
            ..PreprocessConfig::paper()
        });
        p.process(33, 21, &img, &mut out).unwrap();
        assert_eq!(out, filled, "cutoff {cutoff}");
    }
    // Just below all-pass, through the FFT: only the corner bins go; within a few counts.
    let mut out = vec![0u16; img.len()];
    let mut p = Preprocessor::new(PreprocessConfig {
        cutoff: 0.7,
        pad: 0,
        ..PreprocessConfig::paper()
    });
    p.process(33, 21, &img, &mut out).unwrap();
    let rms = (out
        .iter()
        .zip(&filled)
        .map(|(&a, &b)| (f64::from(a) - f64::from(b)).powi(2))
        .sum::<f64>()
        / out.len() as f64)
        .sqrt();
    assert!(rms < 200.0, "rms {rms}"); // white-noise input: ~2 % of the power is cut
}

#[test]
fn constant_image_stays_constant() {
    for (w, h, pad) in [(64u32, 48u32, 16u32), (17, 13, 0), (1, 1, 3), (1, 9, 2)] {
        let n = (w * h) as usize;
        let mut img = vec![4321u16; n];
        if n > 4 {
            img[n / 2] = 0;
        }
        let mut out = vec![0u16; n];
        let mut p = Preprocessor::new(PreprocessConfig {
            pad,
            cutoff: 0.05,
            ..PreprocessConfig::paper()
        });
        p.process(w, h, &img, &mut out).unwrap();
        assert!(out.iter().all(|&v| v == 4321), "{w}x{h}");
    }
}

#[test]
fn deterministic_and_replans_on_size_change() {
    let mut a = random_image(40, 30, 5);
    for i in (0..a.len()).step_by(5) {
        a[i] = 0;
    }
    let b = random_image(20, 10, 6);
    let mut p = Preprocessor::new(PreprocessConfig::paper());
    let mut o1 = vec![0u16; a.len()];
    let mut o2 = vec![0u16; a.len()];
    let mut ob = vec![0u16; b.len()];
    p.process(40, 30, &a, &mut o1).unwrap();
    p.process(20, 10, &b, &mut ob).unwrap();
    p.process(40, 30, &a, &mut o2).unwrap();
    assert_eq!(o1, o2);
    let mut o3 = vec![0u16; a.len()];
    Preprocessor::new(PreprocessConfig::paper())
        .process(40, 30, &a, &mut o3)
        .unwrap();
    assert_eq!(o1, o3);
    let mut ob2 = vec![0u16; b.len()];
    Preprocessor::new(PreprocessConfig::paper())
        .process(20, 10, &b, &mut ob2)
        .unwrap();
    assert_eq!(ob, ob2);
}

#[test]
fn bad_inputs_are_errors() {
    let mut p = Preprocessor::new(PreprocessConfig::paper());
    let img = vec![1u16; 12];
    let mut out = vec![0u16; 12];
    assert!(matches!(
        p.process(4, 4, &img, &mut out),
        Err(PreprocessError::LengthMismatch { what: "input", .. })
    ));
    let mut short = vec![0u16; 11];
    assert!(matches!(
        p.process(4, 3, &img, &mut short),
        Err(PreprocessError::LengthMismatch { what: "output", .. })
    ));
    assert!(matches!(
        p.process(0, 3, &[], &mut []),
        Err(PreprocessError::ZeroSize { .. })
    ));
    assert!(matches!(
        p.process(9000, 1, &img, &mut out),
        Err(PreprocessError::TooLarge { .. })
    ));
    for cutoff in [0.0, -1.0, f64::NAN] {
        let mut p = Preprocessor::new(PreprocessConfig {
            cutoff,
            ..PreprocessConfig::paper()
        });
        assert!(matches!(
            p.process(4, 3, &img, &mut out),
            Err(PreprocessError::InvalidConfig(_))
        ));
    }
    assert!(fill_holes(HoleFill::Nearest, 3, 4, 4, &img, &mut out).is_err());
}

#[test]
fn config_serde_defaults() {
    let cfg: PreprocessConfig = serde_json::from_str(r#"{"hole_fill":"push_pull"}"#).unwrap();
    assert_eq!(cfg.hole_fill, HoleFill::PushPull);
    assert_eq!(cfg.cutoff, PreprocessConfig::default().cutoff);
    let back: PreprocessConfig =
        serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
    assert_eq!(back, cfg);
}

#[test]
fn rows_without_valid_pixels_get_placeholders_from_neighbour_rows() {
    // Rows 0-4 and 9-11 have no valid pixel; with r = 1 most of them are unfillable.
    let (w, h) = (9usize, 12usize);
    let img: Vec<u16> = (0..w * h)
        .map(|i| {
            if (5..9).contains(&(i / w)) {
                1000 + (i % w) as u16
            } else {
                0
            }
        })
        .collect();
    let mut vals = vec![0.0; w * h];
    let mut state = vec![0u8; w * h];
    let mut s = fill::FillScratch::default();
    let c = fill::fill(
        HoleFill::Nearest,
        1,
        w,
        h,
        &img,
        &mut vals,
        &mut state,
        &mut s,
    );
    assert_eq!(c.filled, 2 * w);
    for i in 0..w * h {
        assert_ne!(img[s.near[i] as usize], 0, "pixel {i}");
        // Placeholders come from the same column of the nearest row with data.
        assert_eq!(vals[i], f64::from(1000 + (i % w) as u16), "pixel {i}");
    }
}

#[test]
fn default_passes_depth_through() {
    let mut img = random_image(64, 48, 9);
    for i in (0..img.len()).step_by(3) {
        img[i] = 0;
    }
    let mut out = vec![7u16; img.len()];
    let st = Preprocessor::new(PreprocessConfig::default())
        .process(64, 48, &img, &mut out)
        .unwrap();
    assert_eq!(out, img);
    // The same numbers as the general path (fill, then write out) gives.
    let mut slow = vec![7u16; img.len()];
    let st_slow = fill_holes(HoleFill::None, 8, 64, 48, &img, &mut slow).unwrap();
    assert_eq!(slow, img);
    assert_eq!(
        (st.valid_in, st.filled, st.unfilled),
        (st_slow.valid_in, st_slow.filled, st_slow.unfilled)
    );
}
