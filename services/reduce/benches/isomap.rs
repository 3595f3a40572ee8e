//! Landmark Isomap: fit on n = 4000 noisy-manifold vectors and per-vector out-of-sample
//! embedding. Sizes via env: ISOMAP_BENCH_N (4000), ISOMAP_BENCH_DIM (1000),
//! ISOMAP_BENCH_CANDIDATES (64).

use criterion::{Criterion, criterion_group, criterion_main};
use depthflow_reduce::synthetic::noisy_roll;
use depthflow_reduce::{IsomapConfig, LandmarkIsomap, LandmarkSelection};
use std::hint::black_box;

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn bench(c: &mut Criterion) {
    let n = env("ISOMAP_BENCH_N", 4000);
    let dim = env("ISOMAP_BENCH_DIM", 1000);
    let (data, _) = noisy_roll(n, dim, 0.1, 1);
    let (queries, _) = noisy_roll(256, dim, 0.1, 2);
    let cfg = IsomapConfig {
        k: 10,
        components: 2,
        landmarks: 256,
        search_candidates: env("ISOMAP_BENCH_CANDIDATES", 64),
        ..IsomapConfig::default()
    };
    let mut g = c.benchmark_group("isomap");
    g.sample_size(10);
    for sel in [LandmarkSelection::MaxMin, LandmarkSelection::Random] {
        let cfg = IsomapConfig {
            landmark_selection: sel,
            ..cfg.clone()
        };
        g.bench_function(format!("fit_n{n}_d{dim}_{sel:?}"), |b| {
            b.iter(|| LandmarkIsomap::fit(black_box(&data), dim, &cfg).map(|r| r.1.len()))
        });
    }
    g.finish();

    let (model, _) = LandmarkIsomap::fit(&data, dim, &cfg).expect("fit");
    let exact = LandmarkIsomap::fit(
        &data,
        dim,
        &IsomapConfig {
            search_dims: 0,
            ..cfg.clone()
        },
    )
    .expect("fit")
    .0;
    let mut g = c.benchmark_group("isomap_transform");
    let mut out = vec![0f32; model.components()];
    let mut qi = 0;
    g.bench_function(
        format!("transform_pca{}_d{dim}", model.search_dims()),
        |b| {
            b.iter(|| {
                let q = &queries[(qi % 256) * dim..(qi % 256 + 1) * dim];
                qi += 1;
                model.transform_into(black_box(q), &mut out)
            })
        },
    );
    g.bench_function(format!("transform_exact_d{dim}"), |b| {
        b.iter(|| {
            let q = &queries[(qi % 256) * dim..(qi % 256 + 1) * dim];
            qi += 1;
            exact.transform_into(black_box(q), &mut out)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
