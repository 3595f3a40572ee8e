//! Measurements on real frames behind the paper configuration's choices (printed; run with
//! --nocapture): hole-filling RMSE per method on knocked-out known pixels, the effect of
//! padding at the border, and what D0 does to a real frame. Skips cleanly without the data
//! folder.

#![allow(clippy::needless_range_loop)]

use std::path::Path;

use depthflow_preprocess::{HoleFill, PreprocessConfig, Preprocessor, fill_holes};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Frame {
    name: String,
    w: u32,
    h: u32,
    depth: Vec<u16>,
    /// Counts per millimetre.
    per_mm: f64,
}

fn png(path: &Path, name: &str, per_mm: f64) -> Frame {
    let img = image::open(path).unwrap().into_luma16();
    let (w, h) = img.dimensions();
    Frame {
        name: name.into(),
        w,
        h,
        depth: img.into_raw(),
        per_mm,
    }
}

/// Binary 16-bit PGM (big-endian, as the format specifies), millimetres.
fn pgm(path: &Path, name: &str) -> Frame {
    let d = std::fs::read(path).unwrap();
    let mut fields = Vec::new();
    let mut i = 0;
    while fields.len() < 4 {
        while d[i].is_ascii_whitespace() {
            i += 1;
        }
        let s = i;
        while !d[i].is_ascii_whitespace() {
            i += 1;
        }
        fields.push(String::from_utf8(d[s..i].to_vec()).unwrap());
    }
    i += 1;
    let (w, h): (u32, u32) = (fields[1].parse().unwrap(), fields[2].parse().unwrap());
    let depth = d[i..i + (w * h * 2) as usize]
        .chunks_exact(2)
        .map(|c| u16::from_be_bytes([c[0], c[1]]))
        .collect();
    Frame {
        name: name.into(),
        w,
        h,
        depth,
        per_mm: 1.0,
    }
}

fn frames() -> Vec<Frame> {
    let mut v = Vec::new();
    if let Some(d) = depthflow_contract::data_or_skip("tum-fr1-desk") {
        v.push(png(&d.join("1_depth.png"), "tum-fr1-desk/1", 5.0));
        v.push(png(&d.join("2_depth.png"), "tum-fr1-desk/2", 5.0));
    }
    if let Some(d) = depthflow_contract::data_or_skip("kinect-room") {
        v.push(pgm(&d.join("depth/1.pgm"), "kinect-room/1"));
    }
    if let Some(d) = depthflow_contract::data_or_skip("washington-object-full") {
        v.push(png(
            &d.join("bowl/bowl_1/bowl_1_1_1_depth.png"),
            "washington-full/bowl_1_1_1",
            1.0,
        ));
    }
    v
}

/// Knock-out masks of known-valid pixels: `blobs` = random ellipses (radii 2-7 px, like the
/// specular / dark-surface dropouts), `shadows` = bands 2-8 px wide left of every far-to-near
/// depth edge (> 10 % jump), like Kinect v1 occlusion shadows.
fn masks(f: &Frame, seed: u64) -> [Vec<bool>; 2] {
    let (w, h) = (f.w as usize, f.h as usize);
    let d = &f.depth;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut blobs = vec![false; w * h];
    let mut placed = 0;
    while placed < 150 {
        let (cx, cy) = (rng.random_range(0..w), rng.random_range(0..h));
        if d[cy * w + cx] == 0 {
            continue;
        }
        placed += 1;
        let (rx, ry) = (rng.random_range(2.0..7.0f64), rng.random_range(2.0..7.0f64));
        for y in cy.saturating_sub(8)..(cy + 8).min(h) {
            for x in cx.saturating_sub(8)..(cx + 8).min(w) {
                let (u, v) = ((x as f64 - cx as f64) / rx, (y as f64 - cy as f64) / ry);
                if u * u + v * v <= 1.0 && d[y * w + x] != 0 {
                    blobs[y * w + x] = true;
                }
            }
        }
    }
    let mut shadows = vec![false; w * h];
    for y in 0..h {
        let band = rng.random_range(2..=8usize);
        for x in 1..w {
            let (a, b) = (d[y * w + x - 1], d[y * w + x]);
            if a != 0 && b != 0 && f64::from(a) > 1.1 * f64::from(b) {
                for xx in x.saturating_sub(band)..x {
                    if d[y * w + xx] != 0 {
                        shadows[y * w + xx] = true;
                    }
                }
            }
        }
    }
    [blobs, shadows]
}

const METHODS: [HoleFill; 4] = [
    HoleFill::Nearest,
    HoleFill::Dilation,
    HoleFill::DilationMax,
    HoleFill::PushPull,
];

#[test]
fn hole_fill_rmse_on_real_frames() {
    let frames = frames();
    if frames.is_empty() {
        return;
    }
    // Sum of squared errors and counts per method per shape, over all frames.
    let mut total = [[(0.0f64, 0usize); 2]; 4];
    println!(
        "| frame | shape | knocked | {} |",
        METHODS.map(|m| format!("{m:?}")).join(" | ")
    );
    for (fi, f) in frames.iter().enumerate() {
        let n = f.depth.len();
        for (si, mask) in masks(f, fi as u64).iter().enumerate() {
            let mut inp = f.depth.clone();
            let mut k = 0;
            for i in 0..n {
                if mask[i] {
                    inp[i] = 0;
                    k += 1;
                }
            }
            let mut row = Vec::new();
            for (mi, &m) in METHODS.iter().enumerate() {
                let mut out = vec![0u16; n];
                fill_holes(m, 8, f.w, f.h, &inp, &mut out).unwrap();
                let (mut se, mut c) = (0.0, 0usize);
                for i in 0..n {
                    // Same set for every method: knocked out and fillable.
                    if mask[i] && out[i] != 0 {
                        let e = (f64::from(out[i]) - f64::from(f.depth[i])) / f.per_mm;
                        se += e * e;
                        c += 1;
                    }
                }
                assert!(c > k * 9 / 10, "{} {m:?}: filled {c} of {k}", f.name);
                total[mi][si].0 += se;
                total[mi][si].1 += c;
                row.push(format!("{:.1}", (se / c as f64).sqrt()));
            }
            let shape = ["blobs", "shadows"][si];
            println!("| {} | {shape} | {k} | {} |", f.name, row.join(" | "));
        }
    }
    let rmse = |t: (f64, usize)| (t.0 / t.1 as f64).sqrt();
    let all: Vec<f64> = total
        .iter()
        .map(|t| rmse((t[0].0 + t[1].0, t[0].1 + t[1].1)))
        .collect();
    for (mi, m) in METHODS.iter().enumerate() {
        println!(
            "{m:?}: blobs {:.2} mm, shadows {:.2} mm, all {:.2} mm",
            rmse(total[mi][0]),
            rmse(total[mi][1]),
            all[mi]
        );
    }
    // The fill of the paper's configuration (`hole_fill = "push_pull"`) must be the best
    // (lowest overall RMSE) of the measured methods.
    let def = PreprocessConfig::paper().hole_fill;
    assert_eq!(def, HoleFill::PushPull);
    let di = METHODS.iter().position(|&m| m == def).unwrap();
    let best = all.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        all[di] <= best * 1.0001,
        "default {def:?} {:.2} vs best {best:.2}",
        all[di]
    );
}

#[test]
fn padding_and_cutoff_effects_on_real_frame() {
    let Some(f) = frames().into_iter().next() else {
        return;
    };
    let (w, h) = (f.w as usize, f.h as usize);
    let run = |cfg: PreprocessConfig| {
        let mut out = vec![0u16; w * h];
        Preprocessor::new(cfg)
            .process(f.w, f.h, &f.depth, &mut out)
            .unwrap();
        out
    };
    let rms = |a: &[u16], b: &[u16], sel: &dyn Fn(usize) -> bool| {
        let (mut s, mut c) = (0.0, 0usize);
        for i in 0..w * h {
            if a[i] != 0 && b[i] != 0 && sel(i) {
                s += ((f64::from(a[i]) - f64::from(b[i])) / f.per_mm).powi(2);
                c += 1;
            }
        }
        (s / c.max(1) as f64).sqrt()
    };
    let border = |i: usize| {
        let (x, y) = (i % w, i / w);
        x < 16 || y < 16 || x >= w - 16 || y >= h - 16
    };
    // Padding: distance from the full symmetric extension (no wrap-around jump at all).
    let full = run(PreprocessConfig {
        pad: (w.max(h) / 2) as u32,
        ..PreprocessConfig::paper()
    });
    for pad in [0u32, 8, 16, 32] {
        let o = run(PreprocessConfig {
            pad,
            ..PreprocessConfig::paper()
        });
        println!(
            "pad {pad:>2}: RMS vs full mirror, 16-px border band {:.2} mm, interior {:.3} mm",
            rms(&o, &full, &border),
            rms(&o, &full, &|i| !border(i))
        );
    }
    // Cutoff: how much the filter changes valid depth, and how many pixels move > 2 %.
    let filled = run(PreprocessConfig {
        cutoff: f64::INFINITY,
        ..PreprocessConfig::paper()
    });
    for d0 in [0.1, 0.2, 0.25, 0.3, 0.4, 0.5] {
        let o = run(PreprocessConfig {
            cutoff: d0,
            ..PreprocessConfig::paper()
        });
        let moved = (0..w * h)
            .filter(|&i| {
                filled[i] != 0
                    && (f64::from(o[i]) - f64::from(filled[i])).abs() > 0.02 * f64::from(filled[i])
            })
            .count();
        println!(
            "D0 {d0:.2} cyc/px: RMS change {:.1} mm, pixels moved > 2 %: {:.2} %",
            rms(&o, &filled, &|_| true),
            100.0 * moved as f64 / (w * h) as f64
        );
    }
}
