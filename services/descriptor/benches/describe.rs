//! One ~150x150 px object segment in a 640x480 frame, all five families, one thread.

use criterion::{Criterion, criterion_group, criterion_main};
use depthflow_contract::{Intrinsics, PixelBox};
use depthflow_descriptor::*;

const W: usize = 640;
const H: usize = 480;

/// A sphere-ish object of radius `r` px at `(cx, cy)` in front of a wall.
fn scene(cx: usize, cy: usize, r: usize) -> (Vec<u16>, Vec<u8>, PixelBox) {
    let mut d = vec![1500u16; W * H];
    let mut m = vec![0u8; W * H];
    for y in cy - r..cy + r {
        for x in cx - r..cx + r {
            let (dx, dy) = (x as f64 - cx as f64, y as f64 - cy as f64);
            let q = 1.0 - (dx * dx + dy * dy) / (r * r) as f64;
            if q > 0.0 {
                d[y * W + x] = (900.0 - 80.0 * q.sqrt() + 2.0 * (x as f64 * 0.7).sin()) as u16;
                m[y * W + x] = 1;
            }
        }
    }
    let b = PixelBox {
        x0: (cx - r) as u32,
        y0: (cy - r) as u32,
        x1: (cx + r) as u32,
        y1: (cy + r) as u32,
    };
    (d, m, b)
}

fn view<'a>(d: &'a [u16], m: &'a [u8], b: PixelBox) -> ObjectView<'a> {
    ObjectView {
        width: W as u32,
        height: H as u32,
        depth: d,
        depth_unit_m: 0.001,
        intrinsics: Intrinsics::WASHINGTON,
        mask: Mask::Bytes(m),
        bbox: b,
    }
}

fn bench(c: &mut Criterion) {
    let scenes: Vec<_> = (0..16)
        .map(|i| scene(150 + 20 * i, 150 + 8 * i, 60 + 3 * i))
        .collect();
    let ex0 = Extractor::new(DescriptorModel::untrained(DescriptorConfig::default())).unwrap();
    let pf: Vec<_> = scenes
        .iter()
        .map(|(d, m, b)| ex0.patch_features(&view(d, m, *b)).unwrap())
        .collect();
    let model = learn(DescriptorConfig::default(), &pf, 1).unwrap();
    let ex = Extractor::new(model).unwrap();
    let (d, m, _) = scene(320, 240, 75);
    let b = PixelBox {
        x0: 245,
        y0: 165,
        x1: 395,
        y1: 315,
    };
    c.bench_function("describe_150x150_all_families", |bch| {
        bch.iter(|| ex.describe(&view(&d, &m, b)).unwrap())
    });
    c.bench_function("patch_features_150x150", |bch| {
        bch.iter(|| ex.patch_features(&view(&d, &m, b)).unwrap())
    });
    c.bench_function("extractor_new", |bch| {
        bch.iter(|| Extractor::new(ex.model().clone()).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
