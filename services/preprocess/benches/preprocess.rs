//! VGA preprocess timing: a real TUM fr1/desk frame when the data folder is present, else a
//! generated 640x480 scene with holes.

use criterion::{Criterion, criterion_group, criterion_main};
use depthflow_preprocess::{HoleFill, PreprocessConfig, Preprocessor};

fn frame() -> (u32, u32, Vec<u16>) {
    if let Some(img) = depthflow_contract::data_or_skip("tum-fr1-desk")
        .and_then(|dir| image::open(dir.join("1_depth.png")).ok())
    {
        let img = img.into_luma16();
        let (w, h) = img.dimensions();
        return (w, h, img.into_raw());
    }
    let (w, h) = (640u32, 480u32);
    let d = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if (x / 37 + y / 23) % 11 == 0 {
                0
            } else if (200..400).contains(&x) && (150..330).contains(&y) {
                4000
            } else {
                8000 + (y * 7) as u16
            }
        })
        .collect();
    (w, h, d)
}

fn bench(c: &mut Criterion) {
    let (w, h, input) = frame();
    let mut out = vec![0u16; input.len()];
    for (name, cfg) in [
        // The default graph's: nothing filled or filtered (a copy).
        ("default", PreprocessConfig::default()),
        ("paper", PreprocessConfig::paper()),
        (
            "pad0",
            PreprocessConfig {
                pad: 0,
                ..PreprocessConfig::paper()
            },
        ),
        (
            "fill_only",
            PreprocessConfig {
                cutoff: f64::INFINITY,
                ..PreprocessConfig::paper()
            },
        ),
        (
            "push_pull",
            PreprocessConfig {
                hole_fill: HoleFill::PushPull,
                ..PreprocessConfig::paper()
            },
        ),
        (
            "nearest",
            PreprocessConfig {
                hole_fill: HoleFill::Nearest,
                ..PreprocessConfig::paper()
            },
        ),
    ] {
        let mut p = Preprocessor::new(cfg);
        c.bench_function(&format!("vga_{name}"), |b| {
            b.iter(|| p.process(w, h, &input, &mut out).unwrap())
        });
    }
}

fn bench_fill(c: &mut Criterion) {
    let (w, h, input) = frame();
    let mut out = vec![0u16; input.len()];
    for (name, m) in [
        ("none", HoleFill::None),
        ("nearest", HoleFill::Nearest),
        ("push_pull", HoleFill::PushPull),
    ] {
        let mut p = Preprocessor::new(PreprocessConfig {
            hole_fill: m,
            cutoff: f64::INFINITY,
            ..PreprocessConfig::paper()
        });
        c.bench_function(&format!("vga_fill_{name}"), |b| {
            b.iter(|| p.process(w, h, &input, &mut out).unwrap())
        });
    }
}

criterion_group!(benches, bench, bench_fill);
criterion_main!(benches);
