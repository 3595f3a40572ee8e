use criterion::{Criterion, criterion_group, criterion_main};
use depthflow_synth::{SceneConfig, render};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let cfg = SceneConfig::default();
    let mut i = 0u64;
    c.bench_function("render_vga_noise", |b| {
        b.iter(|| {
            i += 1;
            black_box(render(7, i % 64, &cfg))
        })
    });
    let clean = SceneConfig {
        noise: false,
        ..SceneConfig::default()
    };
    c.bench_function("render_vga_clean", |b| {
        b.iter(|| {
            i += 1;
            black_box(render(7, i % 64, &clean))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
