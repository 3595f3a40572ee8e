//! Per-segment prediction time (target: KSP ≤ 100 µs) on 32-dim Isomap-like features.

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use depthflow_classify::{Classifier, ClassifierConfig, ClassifierKind, KspConfig, RfConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn blobs(n: usize, dim: usize, k: usize, seed: u64) -> (Vec<f32>, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = Vec::with_capacity(n * dim);
    let mut y = Vec::with_capacity(n);
    for i in 0..n {
        let c = i % k;
        for d in 0..dim {
            let centre = if d % k == c { 1.5 } else { 0.0 };
            x.push(centre + rng.random_range(-2.0f32..2.0));
        }
        y.push(c);
    }
    (x, y)
}

fn bench(c: &mut Criterion) {
    let dim = 32;
    let classes = 10;
    let (x, y) = blobs(3000, dim, classes, 1);
    let query: Vec<f32> = x[..dim].to_vec();
    for kind in ClassifierKind::ALL {
        let cfg = ClassifierConfig {
            kind,
            // Budget 1000 = the default: the worst case for KSP prediction cost.
            ksp: KspConfig {
                epochs: 3,
                budget: 1000,
                ..Default::default()
            },
            rf: RfConfig {
                n_trees: 100,
                ..Default::default()
            },
            ..Default::default()
        };
        let model = Classifier::train(&x, dim, &y, classes, &cfg, &mut |_, _| {}).unwrap();
        if let Classifier::Ksp(k) = &model {
            eprintln!("ksp: {} support vectors", k.n_support());
        }
        c.bench_function(
            &format!("predict_{}_dim{dim}_{classes}cls", kind.name()),
            |b| b.iter(|| model.predict(black_box(&query)).unwrap()),
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
