//! MLP baseline: one hidden ReLU layer, softmax output, cross-entropy, mini-batch Adam.
//!
//! Written here rather than taken from a crate: the maintained Rust NN crates (burn, candle,
//! tch) bring large dependency trees or native libraries for what is ~150 lines on
//! 10–100-dimensional inputs, and a hand-written one is trivially deterministic (ChaCha8
//! init and shuffle, sequential f32 arithmetic) and serialisable.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::ClassifyError;
use crate::standardize::Standardizer;

/// MLP hyper-parameters.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct MlpConfig {
    /// Hidden units.
    pub hidden: usize,
    /// Passes over the data.
    pub epochs: usize,
    /// Mini-batch size.
    pub batch: usize,
    /// Adam learning rate.
    pub learning_rate: f32,
    /// L2 weight decay (added to the gradient).
    pub l2: f32,
    /// Seed for initialisation and shuffling.
    pub seed: u64,
}

impl Default for MlpConfig {
    fn default() -> Self {
        Self {
            hidden: 64,
            epochs: 100,
            batch: 32,
            learning_rate: 0.005,
            l2: 1e-4,
            seed: 0x5eed,
        }
    }
}

/// A trained MLP.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Mlp {
    /// Configuration used.
    pub config: MlpConfig,
    /// Feature standardisation.
    pub standardizer: Standardizer,
    /// Input dimension.
    pub dim: usize,
    /// Number of classes.
    pub n_classes: usize,
    /// Hidden weights, `hidden × dim` row-major.
    pub w1: Vec<f32>,
    /// Hidden biases.
    pub b1: Vec<f32>,
    /// Output weights, `n_classes × hidden` row-major.
    pub w2: Vec<f32>,
    /// Output biases.
    pub b2: Vec<f32>,
    /// Best score below this gives class -1 (set by [`crate::Classifier`]).
    pub reject_threshold: f32,
}

struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Adam {
    fn new(n: usize) -> Self {
        Self {
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }
    fn step(&mut self, p: &mut [f32], g: &[f32], lr: f32, t: i32) {
        let (b1, b2, eps) = (0.9f32, 0.999f32, 1e-8f32);
        let c1 = 1.0 - b1.powi(t);
        let c2 = 1.0 - b2.powi(t);
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(&mut self.m).zip(&mut self.v) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= lr * (*m / c1) / ((*v / c2).sqrt() + eps);
        }
    }
}

impl Mlp {
    /// Forward pass on a standardised sample: hidden activations and logits.
    fn forward(&self, xs: &[f32], h: &mut Vec<f32>, out: &mut Vec<f32>) {
        let d = self.dim.max(1);
        let hn = self.b1.len();
        h.clear();
        h.extend(
            self.w1
                .chunks_exact(d)
                .zip(&self.b1)
                .map(|(w, &b)| (b + w.iter().zip(xs).map(|(a, c)| a * c).sum::<f32>()).max(0.0)),
        );
        out.clear();
        out.extend(
            self.w2
                .chunks_exact(hn.max(1))
                .zip(&self.b2)
                .map(|(w, &b)| b + w.iter().zip(h.iter()).map(|(a, c)| a * c).sum::<f32>()),
        );
    }

    fn softmax(v: &mut [f32]) {
        let m = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut s = 0.0;
        for x in v.iter_mut() {
            *x = (*x - m).exp();
            s += *x;
        }
        if s > 0.0 {
            v.iter_mut().for_each(|x| *x /= s);
        }
    }

    /// Trains with mini-batch Adam.
    pub(crate) fn train(
        x: &[f32],
        dim: usize,
        y: &[usize],
        n_classes: usize,
        config: &MlpConfig,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self, ClassifyError> {
        if config.hidden == 0
            || config.batch == 0
            || config.learning_rate.is_nan()
            || config.learning_rate <= 0.0
        {
            return Err(ClassifyError::InvalidConfig(
                "mlp.hidden, mlp.batch and mlp.learning_rate must be > 0".into(),
            ));
        }
        let standardizer = Standardizer::fit(x, dim);
        let xs = standardizer.apply_all(x);
        let hn = config.hidden;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        // He initialisation for ReLU, Xavier-like for the output layer.
        let s1 = (2.0 / dim.max(1) as f32).sqrt();
        let s2 = (1.0 / hn as f32).sqrt();
        let mut uni = |s: f32| (rng.random::<f32>() * 2.0 - 1.0) * s * 3f32.sqrt();
        let w1: Vec<f32> = (0..hn * dim).map(|_| uni(s1)).collect();
        let w2: Vec<f32> = (0..n_classes * hn).map(|_| uni(s2)).collect();
        let mut m = Self {
            config: config.clone(),
            standardizer,
            dim,
            n_classes,
            w1,
            b1: vec![0.0; hn],
            w2,
            b2: vec![0.0; n_classes],
            reject_threshold: 0.0,
        };
        let (mut a_w1, mut a_b1) = (Adam::new(m.w1.len()), Adam::new(hn));
        let (mut a_w2, mut a_b2) = (Adam::new(m.w2.len()), Adam::new(n_classes));
        let (mut g_w1, mut g_b1) = (vec![0f32; m.w1.len()], vec![0f32; hn]);
        let (mut g_w2, mut g_b2) = (vec![0f32; m.w2.len()], vec![0f32; n_classes]);
        let (mut h, mut out, mut dh) = (Vec::new(), Vec::new(), vec![0f32; hn]);
        let mut order: Vec<usize> = (0..y.len()).collect();
        let mut t = 0i32;
        progress(0, config.epochs);
        for epoch in 0..config.epochs {
            order.shuffle(&mut rng);
            for batch in order.chunks(config.batch) {
                g_w1.iter_mut().for_each(|v| *v = 0.0);
                g_b1.iter_mut().for_each(|v| *v = 0.0);
                g_w2.iter_mut().for_each(|v| *v = 0.0);
                g_b2.iter_mut().for_each(|v| *v = 0.0);
                let inv = 1.0 / batch.len() as f32;
                for &i in batch {
                    let xi = &xs[i * dim..(i + 1) * dim];
                    m.forward(xi, &mut h, &mut out);
                    Self::softmax(&mut out);
                    out[y[i]] -= 1.0; // dLoss/dlogits
                    dh.iter_mut().for_each(|v| *v = 0.0);
                    for (c, &go) in out.iter().enumerate() {
                        let go = go * inv;
                        g_b2[c] += go;
                        let row = &mut g_w2[c * hn..(c + 1) * hn];
                        let wrow = &m.w2[c * hn..(c + 1) * hn];
                        for j in 0..hn {
                            row[j] += go * h[j];
                            dh[j] += go * wrow[j];
                        }
                    }
                    for j in 0..hn {
                        if h[j] <= 0.0 {
                            continue;
                        }
                        g_b1[j] += dh[j];
                        let row = &mut g_w1[j * dim..(j + 1) * dim];
                        for (g, &v) in row.iter_mut().zip(xi) {
                            *g += dh[j] * v;
                        }
                    }
                }
                for (g, &w) in g_w1.iter_mut().zip(&m.w1) {
                    *g += config.l2 * w;
                }
                for (g, &w) in g_w2.iter_mut().zip(&m.w2) {
                    *g += config.l2 * w;
                }
                t += 1;
                let lr = config.learning_rate;
                a_w1.step(&mut m.w1, &g_w1, lr, t);
                a_b1.step(&mut m.b1, &g_b1, lr, t);
                a_w2.step(&mut m.w2, &g_w2, lr, t);
                a_b2.step(&mut m.b2, &g_b2, lr, t);
            }
            progress(epoch + 1, config.epochs);
        }
        if m.w1.iter().chain(&m.w2).any(|v| !v.is_finite()) {
            return Err(ClassifyError::Backend(
                "mlp training diverged (non-finite weights); lower mlp.learning_rate".into(),
            ));
        }
        Ok(m)
    }

    /// Softmax probabilities for a raw sample of length `dim`.
    pub fn scores(&self, x: &[f32]) -> Vec<f32> {
        let mut xs = Vec::with_capacity(self.dim);
        self.standardizer.apply_into(x, &mut xs);
        let (mut h, mut out) = (Vec::new(), Vec::new());
        self.forward(&xs, &mut h, &mut out);
        Self::softmax(&mut out);
        out
    }

    /// Internal consistency (for models loaded from files).
    pub fn validate(&self) -> Result<(), ClassifyError> {
        let bad = |m: String| Err(ClassifyError::InvalidModel(format!("mlp: {m}")));
        self.standardizer.validate()?;
        let hn = self.b1.len();
        if hn == 0
            || self.standardizer.dim() != self.dim
            || self.w1.len() != hn * self.dim
            || self.w2.len() != self.n_classes * hn
            || self.b2.len() != self.n_classes
        {
            return bad(format!(
                "layer sizes disagree (dim {}, hidden {hn}, classes {}, w1 {}, w2 {}, b2 {})",
                self.dim,
                self.n_classes,
                self.w1.len(),
                self.w2.len(),
                self.b2.len()
            ));
        }
        if self
            .w1
            .iter()
            .chain(&self.b1)
            .chain(&self.w2)
            .chain(&self.b2)
            .any(|v| !v.is_finite())
        {
            return bad("non-finite weights".into());
        }
        Ok(())
    }
}
