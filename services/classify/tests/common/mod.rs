//! Synthetic data for the classify tests and benches.
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn normal(rng: &mut impl Rng) -> f32 {
    // Box-Muller; 1-u keeps ln away from 0.
    let u: f32 = 1.0 - rng.random::<f32>();
    let v: f32 = rng.random::<f32>();
    (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
}

/// `k` Gaussian blobs in `dim` dimensions, centres `sep` apart along axes, unit variance.
pub fn blobs(n: usize, dim: usize, k: usize, sep: f32, seed: u64) -> (Vec<f32>, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = Vec::with_capacity(n * dim);
    let mut y = Vec::with_capacity(n);
    for i in 0..n {
        let c = i % k;
        for d in 0..dim {
            let centre = if d == c { sep } else { 0.0 };
            x.push(centre + normal(&mut rng));
        }
        y.push(c);
    }
    (x, y)
}

/// Linearly separable 3 classes in 4-D: uniform boxes around well separated centres.
pub fn separable(n: usize, seed: u64) -> (Vec<f32>, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centres = [
        [4.0, 0.0, 0.0, 1.0],
        [0.0, 4.0, 0.0, -1.0],
        [0.0, 0.0, 4.0, 0.5],
    ];
    let mut x = Vec::new();
    let mut y = Vec::new();
    for i in 0..n {
        let c = i % 3;
        for v in centres[c] {
            x.push(v + rng.random_range(-1.0f32..1.0));
        }
        y.push(c);
    }
    (x, y)
}

/// XOR in 2-D with a small gap around the axes: label = (x > 0) xor (y > 0).
pub fn xor(n: usize, seed: u64) -> (Vec<f32>, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = Vec::new();
    let mut y = Vec::new();
    while y.len() < n {
        let a = rng.random_range(-1.0f32..1.0);
        let b = rng.random_range(-1.0f32..1.0);
        if a.abs() < 0.05 || b.abs() < 0.05 {
            continue;
        }
        x.push(a);
        x.push(b);
        y.push(usize::from((a > 0.0) != (b > 0.0)));
    }
    (x, y)
}

/// Flips a fraction of labels (2 classes).
pub fn flip_labels(y: &mut [usize], frac: f64, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for v in y.iter_mut() {
        if rng.random::<f64>() < frac {
            *v = 1 - *v;
        }
    }
}
