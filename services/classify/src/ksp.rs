//! Kernel sliding perceptron (KSP), paper section 3.5.
//!
//! What is implemented (the paper only names the method, so the details are ours):
//!
//! * **Dual-form multi-class kernel perceptron**, one implicit weight vector per class
//!   (Crammer-Singer style, not one-vs-rest). For a training sample `(x, y)` the scores are
//!   `s_c(x) = Σ_j a_jc K(x_j, x)`. Let `r = argmax_{c≠y} s_c` (lowest index on ties). If
//!   `s_y - s_r <= 0` (a mistake, ties included) a support vector `x` is added with `+1` for
//!   class `y` and `-1` for class `r`. With the linear kernel, no budget and no averaging this
//!   is exactly the primal multi-class perceptron `w_y += x, w_r -= x` (tested).
//! * **Sliding budget**: at most `budget` support vectors; when full the *oldest* is removed
//!   before the new one is added (the "remove oldest" budget perceptron of the Forgetron
//!   paper, Dekel, Shalev-Shwartz, Singer 2008). Optionally every update first multiplies all
//!   existing coefficients by a **fixed** shrink factor `shrink` (Forgetron's shrinking step;
//!   the Forgetron picks `φ_t` adaptively from its bound, we use a constant because the paper
//!   gives no value and a constant is simpler to reason about). `shrink = 1` disables it.
//! * **Averaging** (averaged perceptron in dual form): each support vector accumulates the sum
//!   of its coefficient over all training steps it was in the window; the final coefficients
//!   are that sum divided by the number of steps. With a budget, a removed vector takes its
//!   accumulated share with it, so the averaged model stays within the budget (without a
//!   budget this is exactly the averaged perceptron). Measured (tests/classify.rs, 2 noisy
//!   blobs, 20% label noise): no budget: plain 0.686 → averaged 0.828 test accuracy; budget
//!   300 (window full, most mass evicted): plain 0.650 → averaged 0.551. So averaging is off
//!   by default and worth enabling when the window rarely fills (or `budget = 0`).
//! * Epochs (the paper's "iterations") visit the samples in a seeded ChaCha8 shuffle.
//! * Features are standardised inside the model (mean/std stored).
//! * Output scores are class probabilities: the dual scores divided by `Σ_j |a_j|` (RBF: in
//!   `[-1, 1]` whatever the number of support vectors), then a softmax with a temperature
//!   fitted after training by minimising the log loss on the training set (temperature
//!   scaling, Guo et al. 2017; on training data it is somewhat over-confident). Neither step
//!   changes the decision. Raw normalised scores are tiny (a typical winner scores ~0.01,
//!   because every support vector far from x adds ~0), so without it every detection would
//!   print "0.00"; a point far from all training data gets ~`1/classes` for every class, so a
//!   reject threshold above that marks it unknown.

use std::collections::VecDeque;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::standardize::Standardizer;
use crate::{ClassifyError, kernel::Kernel};

/// KSP hyper-parameters.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct KspConfig {
    /// Kernel (RBF gamma 0 = `1/dim`).
    pub kernel: Kernel,
    /// Passes over the training data (the paper's "iterations").
    pub epochs: usize,
    /// Maximum number of support vectors; 0 = unbounded.
    pub budget: usize,
    /// Fixed Forgetron-style shrink factor in `(0, 1]` applied before each update; 1 = off.
    pub shrink: f32,
    /// Use the averaged coefficients for prediction.
    pub averaging: bool,
    /// Standardise features (z-score) inside the model.
    pub standardize: bool,
    /// Seed of the per-epoch shuffle.
    pub seed: u64,
}

impl Default for KspConfig {
    fn default() -> Self {
        Self {
            kernel: Kernel::default(),
            epochs: 10,
            budget: 1000,
            shrink: 1.0,
            averaging: false,
            standardize: true,
            seed: 0x5eed,
        }
    }
}

/// Training statistics (kept in the model for reports).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct KspStats {
    /// Mistakes (= updates) per epoch.
    pub mistakes_per_epoch: Vec<u64>,
    /// Support vectors removed by the budget.
    pub removed: u64,
    /// Largest window size seen right after any update (≤ budget).
    pub max_window: usize,
    /// Training steps (samples × epochs).
    pub steps: u64,
}

/// A trained kernel sliding perceptron.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Ksp {
    /// Configuration with the kernel's automatic gamma resolved.
    pub config: KspConfig,
    /// Feature standardisation.
    pub standardizer: Standardizer,
    /// Input dimension.
    pub dim: usize,
    /// Number of classes.
    pub n_classes: usize,
    /// Support vectors, row-major `n_sv × dim`, standardised.
    pub sv_x: Vec<f32>,
    /// Class receiving `+alpha` for each support vector.
    pub sv_pos: Vec<u32>,
    /// Class receiving `-alpha`.
    pub sv_neg: Vec<u32>,
    /// Coefficient (averaged when `config.averaging`).
    pub sv_alpha: Vec<f32>,
    /// `Σ |alpha|` used to normalise scores (1 when there are no vectors).
    pub norm: f32,
    /// Softmax temperature of the normalised scores (fitted on the training set).
    pub temperature: f32,
    /// Training statistics.
    pub stats: KspStats,
    /// Best score below this gives class -1 (set by [`crate::Classifier`]).
    pub reject_threshold: f32,
}

struct Sv {
    x: Vec<f32>,
    pos: u32,
    neg: u32,
    alpha: f64,
    /// Σ of alpha over the steps it has been in the window, up to `last`.
    acc: f64,
    /// First step not yet counted in `acc`.
    last: u64,
}

fn window_scores(window: &VecDeque<Sv>, kernel: &Kernel, x: &[f32], scores: &mut [f64]) {
    scores.iter_mut().for_each(|s| *s = 0.0);
    for sv in window {
        let k = f64::from(kernel.eval(&sv.x, x)) * sv.alpha;
        scores[sv.pos as usize] += k;
        scores[sv.neg as usize] -= k;
    }
}

/// The visiting order of epoch `epoch` (all epochs share one ChaCha8 stream seeded by
/// `seed`, so this replays the stream). Public so tests can replay training.
pub fn epoch_orders(n: usize, epochs: usize, seed: u64) -> Vec<Vec<usize>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut order: Vec<usize> = (0..n).collect();
    (0..epochs)
        .map(|_| {
            order.shuffle(&mut rng);
            order.clone()
        })
        .collect()
}

impl Ksp {
    /// Trains on row-major `x` (`n × dim`) with labels `y < n_classes`.
    /// Inputs are assumed validated by the caller ([`crate::Classifier::train`]).
    pub(crate) fn train(
        x: &[f32],
        dim: usize,
        y: &[usize],
        n_classes: usize,
        config: &KspConfig,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self, ClassifyError> {
        config.kernel.validate()?;
        if !(config.shrink > 0.0 && config.shrink <= 1.0) {
            return Err(ClassifyError::InvalidConfig(format!(
                "ksp.shrink must be in (0, 1], got {}",
                config.shrink
            )));
        }
        let n = y.len();
        let standardizer = if config.standardize {
            Standardizer::fit(x, dim)
        } else {
            Standardizer::identity(dim)
        };
        let xs = standardizer.apply_all(x);
        let mut cfg = config.clone();
        cfg.kernel = config.kernel.resolved(dim);
        let kernel = cfg.kernel;
        let shrink = f64::from(cfg.shrink);

        let mut window: VecDeque<Sv> = VecDeque::new();
        let mut stats = KspStats::default();
        let mut scores = vec![0f64; n_classes];
        let mut t: u64 = 0;
        progress(0, cfg.epochs);
        for (epoch, order) in epoch_orders(n, cfg.epochs, cfg.seed)
            .into_iter()
            .enumerate()
        {
            let mut mistakes = 0u64;
            for i in order {
                t += 1;
                let xi = &xs[i * dim..(i + 1) * dim];
                let yi = y[i];
                if n_classes < 2 {
                    continue;
                }
                window_scores(&window, &kernel, xi, &mut scores);
                let mut r = usize::MAX;
                let mut best = f64::NEG_INFINITY;
                for (c, &s) in scores.iter().enumerate() {
                    if c != yi && s > best {
                        best = s;
                        r = c;
                    }
                }
                if scores[yi] - best > 0.0 {
                    continue;
                }
                mistakes += 1;
                if shrink < 1.0 {
                    for sv in window.iter_mut() {
                        sv.acc += sv.alpha * (t - sv.last) as f64;
                        sv.last = t;
                        sv.alpha *= shrink;
                    }
                }
                if cfg.budget > 0 && window.len() >= cfg.budget {
                    window.pop_front();
                    stats.removed += 1;
                }
                window.push_back(Sv {
                    x: xi.to_vec(),
                    pos: yi as u32,
                    neg: r as u32,
                    alpha: 1.0,
                    acc: 0.0,
                    last: t,
                });
                stats.max_window = stats.max_window.max(window.len());
                debug_assert!(cfg.budget == 0 || window.len() <= cfg.budget);
            }
            stats.mistakes_per_epoch.push(mistakes);
            progress(epoch + 1, cfg.epochs);
        }
        stats.steps = t;

        let mut sv_x = Vec::with_capacity(window.len() * dim);
        let mut sv_pos = Vec::with_capacity(window.len());
        let mut sv_neg = Vec::with_capacity(window.len());
        let mut sv_alpha = Vec::with_capacity(window.len());
        for sv in window {
            let a = if cfg.averaging && t > 0 {
                (sv.acc + sv.alpha * (t + 1 - sv.last) as f64) / t as f64
            } else {
                sv.alpha
            };
            sv_x.extend_from_slice(&sv.x);
            sv_pos.push(sv.pos);
            sv_neg.push(sv.neg);
            sv_alpha.push(a as f32);
        }
        let norm: f32 = sv_alpha.iter().map(|a| a.abs()).sum();
        let mut model = Self {
            config: cfg,
            standardizer,
            dim,
            n_classes,
            sv_x,
            sv_pos,
            sv_neg,
            sv_alpha,
            norm: if norm > 0.0 { norm } else { 1.0 },
            temperature: 1.0,
            stats,
            reject_threshold: 0.0,
        };
        model.temperature = model.fit_temperature(&xs, y);
        Ok(model)
    }

    /// Number of support vectors kept.
    pub fn n_support(&self) -> usize {
        self.sv_alpha.len()
    }

    /// Raw (unnormalised) dual scores of an already standardised sample.
    pub fn raw_scores_standardized(&self, xs: &[f32]) -> Vec<f32> {
        let mut scores = vec![0f32; self.n_classes];
        let d = self.dim.max(1);
        for (((row, &p), &q), &a) in self
            .sv_x
            .chunks_exact(d)
            .zip(&self.sv_pos)
            .zip(&self.sv_neg)
            .zip(&self.sv_alpha)
        {
            let k = self.config.kernel.eval(row, xs) * a;
            // Indices validated at training / load time.
            if let Some(s) = scores.get_mut(p as usize) {
                *s += k;
            }
            if let Some(s) = scores.get_mut(q as usize) {
                *s -= k;
            }
        }
        scores
    }

    /// Class probabilities of a raw (unstandardised) sample of length `dim`.
    pub fn scores(&self, x: &[f32]) -> Vec<f32> {
        let mut xs = Vec::with_capacity(self.dim);
        self.standardizer.apply_into(x, &mut xs);
        let mut s = self.raw_scores_standardized(&xs);
        softmax(&mut s, self.norm * self.temperature);
        s
    }

    /// Temperature minimising the mean log loss of the training set (golden-section search
    /// over log T; the loss is convex in 1/T).
    fn fit_temperature(&self, xs: &[f32], y: &[usize]) -> f32 {
        let d = self.dim.max(1);
        let raw: Vec<Vec<f32>> = xs
            .chunks_exact(d)
            .map(|r| {
                let mut s = self.raw_scores_standardized(r);
                s.iter_mut().for_each(|v| *v /= self.norm);
                s
            })
            .collect();
        if raw.is_empty() || self.n_classes < 2 {
            return 1.0;
        }
        let loss = |log_t: f64| -> f64 {
            let t = log_t.exp() as f32;
            let mut total = 0f64;
            let mut p = vec![0f32; self.n_classes];
            for (s, &yi) in raw.iter().zip(y) {
                p.copy_from_slice(s);
                softmax(&mut p, t);
                total -= f64::from(p.get(yi).copied().unwrap_or(0.0).max(1e-12)).ln();
            }
            total / raw.len() as f64
        };
        let (mut a, mut b) = ((1e-5f64).ln(), (10f64).ln());
        let g = (5f64.sqrt() - 1.0) / 2.0;
        for _ in 0..40 {
            let (c, e) = (b - g * (b - a), a + g * (b - a));
            if loss(c) < loss(e) {
                b = e;
            } else {
                a = c;
            }
        }
        ((a + b) / 2.0).exp() as f32
    }

    /// Primal weights `w_c = Σ_j a_jc x_j` (standardised space); meaningful for the linear
    /// kernel, where `s_c(x) = w_c · x`.
    pub fn linear_weights(&self) -> Vec<Vec<f64>> {
        let mut w = vec![vec![0f64; self.dim]; self.n_classes];
        let d = self.dim.max(1);
        for (((row, &p), &q), &a) in self
            .sv_x
            .chunks_exact(d)
            .zip(&self.sv_pos)
            .zip(&self.sv_neg)
            .zip(&self.sv_alpha)
        {
            for (k, &v) in row.iter().enumerate() {
                let c = f64::from(a) * f64::from(v);
                if let Some(wp) = w.get_mut(p as usize) {
                    wp[k] += c;
                }
                if let Some(wq) = w.get_mut(q as usize) {
                    wq[k] -= c;
                }
            }
        }
        w
    }

    /// Internal consistency (for models loaded from files).
    pub fn validate(&self) -> Result<(), ClassifyError> {
        let bad = |m: String| Err(ClassifyError::InvalidModel(format!("ksp: {m}")));
        self.standardizer.validate()?;
        self.config.kernel.validate()?;
        let n = self.sv_alpha.len();
        if self.standardizer.dim() != self.dim {
            return bad(format!(
                "standardizer dim {} != dim {}",
                self.standardizer.dim(),
                self.dim
            ));
        }
        if self.sv_pos.len() != n || self.sv_neg.len() != n || self.sv_x.len() != n * self.dim {
            return bad(format!(
                "support vector arrays disagree: {n} alphas, {} pos, {} neg, {} values for dim {}",
                self.sv_pos.len(),
                self.sv_neg.len(),
                self.sv_x.len(),
                self.dim
            ));
        }
        if self.config.budget > 0 && n > self.config.budget {
            return bad(format!(
                "{n} support vectors exceed budget {}",
                self.config.budget
            ));
        }
        let nc = self.n_classes as u32;
        if self.sv_pos.iter().chain(&self.sv_neg).any(|&c| c >= nc) {
            return bad(format!("support vector class index >= {}", self.n_classes));
        }
        if self
            .sv_x
            .iter()
            .chain(&self.sv_alpha)
            .any(|v| !v.is_finite())
            || !(self.norm.is_finite() && self.norm > 0.0)
        {
            return bad("non-finite support vector values".into());
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return bad(format!("temperature {} is not positive", self.temperature));
        }
        Ok(())
    }
}

/// `s <- softmax(s / t)` in place (max subtracted first, so it cannot overflow).
fn softmax(s: &mut [f32], t: f32) {
    let m = s.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0f32;
    for v in s.iter_mut() {
        *v = ((*v - m) / t).exp();
        sum += *v;
    }
    if sum > 0.0 && sum.is_finite() {
        s.iter_mut().for_each(|v| *v /= sum);
    }
}
