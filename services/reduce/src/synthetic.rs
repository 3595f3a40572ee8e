//! Synthetic manifolds with known intrinsic coordinates, for tests, benches and the
//! scikit-learn peer script (which reads the data this module makes, via the
//! `isomap_peer` example).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A standard normal draw (Box–Muller; rand_distr is not needed for this).
fn normal(rng: &mut impl Rng) -> f32 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Arc length of the spiral `r = t` from 0 to t: the roll's intrinsic first coordinate.
fn arc_length(t: f64) -> f64 {
    0.5 * (t * (1.0 + t * t).sqrt() + t.asinh())
}

/// A swiss roll of `n` points: `(data n x 3, intrinsic n x 2)`, intrinsic = (arc length,
/// height), so geodesic distances on the roll are Euclidean distances of the intrinsic
/// coordinates. t ∈ [1.5π, 4.5π], height ∈ [0, 21] as in Tenenbaum et al.
pub fn swiss_roll(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut data = Vec::with_capacity(n * 3);
    let mut intr = Vec::with_capacity(n * 2);
    for _ in 0..n {
        let t = 1.5 * std::f64::consts::PI * (1.0 + 2.0 * rng.random::<f64>());
        let h = 21.0 * rng.random::<f64>();
        data.extend_from_slice(&[(t * t.cos()) as f32, h as f32, (t * t.sin()) as f32]);
        intr.extend_from_slice(&[arc_length(t) as f32, h as f32]);
    }
    (data, intr)
}

/// A noisy swiss roll in `dim` dimensions: the 3-D roll mapped by a fixed random linear map
/// (entries N(0, 1/dim), so lengths are roughly preserved) plus isotropic Gaussian noise of
/// total norm ≈ `noise`. Returns `(data n x dim, intrinsic n x 2)`.
pub fn noisy_roll(n: usize, dim: usize, noise: f32, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let (roll, intr) = swiss_roll(n, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(1));
    let scale = 1.0 / (dim.max(1) as f32).sqrt();
    let map: Vec<f32> = (0..dim * 3).map(|_| normal(&mut rng) * scale).collect();
    let sigma = noise / (dim.max(1) as f32).sqrt();
    let mut data = Vec::with_capacity(n * dim);
    for p in roll.chunks_exact(3) {
        for r in map.chunks_exact(3) {
            data.push(r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + sigma * normal(&mut rng));
        }
    }
    (data, intr)
}
