//! SVM baseline (the paper's third experiment), trained with smartcore.
//!
//! smartcore 0.7's `SVC` is used for training only: its fitted model borrows its parameters
//! (kernel included) and skips them when serialised, and `MultiClassSVC` is not serialisable
//! and votes through a `HashMap` (tie order not deterministic). So we train one binary `SVC`
//! per class pair (one-vs-one, as libsvm), read the fitted dual solution (support vectors,
//! coefficients, bias) out of it through its serde representation, and evaluate
//! `f(x) = b + Σ w_i K(x_i, x)` ourselves (same formula as smartcore's `decision_function`,
//! checked in tests). Scores are the fraction of pairwise contests a class wins; vote ties go
//! to the lowest class index (as in libsvm).

use serde::{Deserialize, Serialize};
use smartcore::linalg::basic::matrix::DenseMatrix;
use smartcore::svm::Kernels;
use smartcore::svm::svc::{SVC, SVCParameters};

use crate::standardize::Standardizer;
use crate::{ClassifyError, kernel::Kernel};

/// SVM hyper-parameters.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SvmConfig {
    /// Kernel (RBF gamma 0 = `1/dim`).
    pub kernel: Kernel,
    /// Soft-margin penalty.
    pub c: f64,
    /// Stopping tolerance.
    pub tol: f64,
    /// smartcore optimiser passes.
    pub epochs: usize,
    /// Seed of smartcore's shuffle.
    pub seed: u64,
}

impl Default for SvmConfig {
    fn default() -> Self {
        Self {
            kernel: Kernel::default(),
            c: 10.0,
            tol: 1e-3,
            epochs: 2,
            seed: 0x5eed,
        }
    }
}

/// One binary machine between classes `neg` (f ≤ 0) and `pos` (f > 0).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PairMachine {
    /// Class voted for when `f(x) <= 0`.
    pub neg: u32,
    /// Class voted for when `f(x) > 0`.
    pub pos: u32,
    /// Support vectors, row-major `n × dim` (standardised space).
    pub sv: Vec<f64>,
    /// Coefficients `w_i` (label × dual variable).
    pub w: Vec<f64>,
    /// Bias.
    pub b: f64,
}

/// A trained one-vs-one SVM.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Svm {
    /// Configuration with the kernel resolved.
    pub config: SvmConfig,
    /// Feature standardisation.
    pub standardizer: Standardizer,
    /// Input dimension.
    pub dim: usize,
    /// Number of classes.
    pub n_classes: usize,
    /// Classes that had training samples (only these get votes).
    pub present: Vec<u32>,
    /// Pairwise machines.
    pub machines: Vec<PairMachine>,
    /// Best score below this gives class -1 (set by [`crate::Classifier`]).
    pub reject_threshold: f32,
}

/// Mirror of smartcore's serialised `SVC` fields we need (unknown fields are ignored).
#[derive(Deserialize)]
struct SvcParts {
    classes: Option<(i32, i32)>,
    instances: Option<Vec<Vec<f64>>>,
    w: Option<Vec<f64>>,
    b: Option<f64>,
}

fn to_smartcore(k: Kernel) -> Kernels {
    match k {
        Kernel::Linear => Kernels::linear(),
        Kernel::Rbf { gamma } => Kernels::rbf().with_gamma(f64::from(gamma)),
        Kernel::Poly {
            degree,
            gamma,
            coef0,
        } => Kernels::polynomial()
            .with_degree(f64::from(degree))
            .with_gamma(f64::from(gamma))
            .with_coef0(f64::from(coef0)),
    }
}

/// The same formulas as smartcore's `Kernels::apply`, in f64.
fn eval_f64(k: &Kernel, a: &[f64], b: &[f64]) -> f64 {
    match *k {
        Kernel::Linear => a.iter().zip(b).map(|(x, y)| x * y).sum(),
        Kernel::Rbf { gamma } => {
            let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
            (-f64::from(gamma) * d).exp()
        }
        Kernel::Poly {
            degree,
            gamma,
            coef0,
        } => {
            let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
            (f64::from(gamma) * dot + f64::from(coef0)).powf(f64::from(degree))
        }
    }
}

fn sc_err(what: &str, e: impl std::fmt::Display) -> ClassifyError {
    ClassifyError::Backend(format!("{what}: {e}"))
}

impl Svm {
    /// Trains `n_present·(n_present-1)/2` binary machines.
    pub(crate) fn train(
        x: &[f32],
        dim: usize,
        y: &[usize],
        n_classes: usize,
        config: &SvmConfig,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self, ClassifyError> {
        config.kernel.validate()?;
        if !(config.c.is_finite() && config.c > 0.0 && config.tol.is_finite() && config.tol > 0.0) {
            return Err(ClassifyError::InvalidConfig(format!(
                "svm.c and svm.tol must be positive, got c={} tol={}",
                config.c, config.tol
            )));
        }
        let standardizer = Standardizer::fit(x, dim);
        let xs = standardizer.apply_all(x);
        let mut cfg = config.clone();
        cfg.kernel = config.kernel.resolved(dim);
        let params: SVCParameters<f64, i32, DenseMatrix<f64>, Vec<i32>> = SVCParameters::default()
            .with_c(cfg.c)
            .with_tol(cfg.tol)
            .with_epoch(cfg.epochs.max(1))
            .with_kernel(to_smartcore(cfg.kernel))
            .with_seed(Some(cfg.seed));

        let mut counts = vec![0usize; n_classes];
        for &c in y {
            counts[c] += 1;
        }
        let present: Vec<u32> = (0..n_classes as u32)
            .filter(|&c| counts[c as usize] > 0)
            .collect();
        let total = present.len() * present.len().saturating_sub(1) / 2;
        let mut machines = Vec::with_capacity(total);
        progress(0, total);
        for (ia, &a) in present.iter().enumerate() {
            for &b in &present[ia + 1..] {
                let idx: Vec<usize> = (0..y.len())
                    .filter(|&i| y[i] == a as usize || y[i] == b as usize)
                    .collect();
                let mut vals = Vec::with_capacity(idx.len() * dim);
                for &i in &idx {
                    vals.extend(xs[i * dim..(i + 1) * dim].iter().map(|&v| f64::from(v)));
                }
                let labels: Vec<i32> = idx
                    .iter()
                    .map(|&i| if y[i] == b as usize { 1 } else { 0 })
                    .collect();
                let xm = DenseMatrix::new(idx.len(), dim, vals, false)
                    .map_err(|e| sc_err("svm matrix", e))?;
                let svc = SVC::fit(&xm, &labels, &params)
                    .map_err(|e| sc_err(&format!("svm fit for classes {a} vs {b}"), e))?;
                let parts: SvcParts = serde_json::to_value(&svc)
                    .and_then(serde_json::from_value)
                    .map_err(|e| sc_err("reading smartcore SVC solution", e))?;
                let (Some((c0, c1)), Some(inst), Some(w), Some(bias)) =
                    (parts.classes, parts.instances, parts.w, parts.b)
                else {
                    return Err(ClassifyError::Backend(
                        "smartcore SVC returned an unfitted model".into(),
                    ));
                };
                if (c0, c1) != (0, 1)
                    || inst.len() != w.len()
                    || inst.iter().any(|r| r.len() != dim)
                {
                    return Err(ClassifyError::Backend(format!(
                        "unexpected smartcore SVC layout: classes ({c0}, {c1}), {} vectors, {} weights",
                        inst.len(),
                        w.len()
                    )));
                }
                machines.push(PairMachine {
                    neg: a,
                    pos: b,
                    sv: inst.into_iter().flatten().collect(),
                    w,
                    b: bias,
                });
                progress(machines.len(), total);
            }
        }
        Ok(Self {
            config: cfg,
            standardizer,
            dim,
            n_classes,
            present,
            machines,
            reject_threshold: 0.0,
        })
    }

    /// Decision value of each machine for a standardised sample.
    pub fn decisions_standardized(&self, xs: &[f64]) -> Vec<f64> {
        let d = self.dim.max(1);
        self.machines
            .iter()
            .map(|m| {
                m.b + m
                    .sv
                    .chunks_exact(d)
                    .zip(&m.w)
                    .map(|(row, &w)| w * eval_f64(&self.config.kernel, row, xs))
                    .sum::<f64>()
            })
            .collect()
    }

    /// Vote fractions per class for a raw sample of length `dim`.
    pub fn scores(&self, x: &[f32]) -> Vec<f32> {
        let mut buf = Vec::with_capacity(self.dim);
        self.standardizer.apply_into(x, &mut buf);
        let xs: Vec<f64> = buf.iter().map(|&v| f64::from(v)).collect();
        let mut votes = vec![0u32; self.n_classes];
        for (m, f) in self.machines.iter().zip(self.decisions_standardized(&xs)) {
            let c = if f > 0.0 { m.pos } else { m.neg };
            if let Some(v) = votes.get_mut(c as usize) {
                *v += 1;
            }
        }
        let contests = self.present.len().saturating_sub(1).max(1) as f32;
        votes.iter().map(|&v| v as f32 / contests).collect()
    }

    /// Internal consistency (for models loaded from files).
    pub fn validate(&self) -> Result<(), ClassifyError> {
        let bad = |m: String| Err(ClassifyError::InvalidModel(format!("svm: {m}")));
        self.standardizer.validate()?;
        self.config.kernel.validate()?;
        if self.standardizer.dim() != self.dim {
            return bad("standardizer dim differs from model dim".into());
        }
        let nc = self.n_classes as u32;
        if self.present.iter().any(|&c| c >= nc) {
            return bad("class index out of range".into());
        }
        for (i, m) in self.machines.iter().enumerate() {
            if m.neg >= nc || m.pos >= nc {
                return bad(format!("machine {i}: class index out of range"));
            }
            if m.sv.len() != m.w.len() * self.dim {
                return bad(format!(
                    "machine {i}: {} values for {} vectors of dim {}",
                    m.sv.len(),
                    m.w.len(),
                    self.dim
                ));
            }
            if !m.b.is_finite() || m.sv.iter().chain(&m.w).any(|v| !v.is_finite()) {
                return bad(format!("machine {i}: non-finite values"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Our decision function equals smartcore's on unseen points.
    #[test]
    fn decision_matches_smartcore() {
        let dim = 2;
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..60 {
            let t = i as f64 * 0.37;
            let (cx, lab) = if i % 2 == 0 { (-1.0, 0) } else { (1.0, 1) };
            x.push(cx + 0.8 * t.sin());
            x.push(0.8 * (1.7 * t).cos());
            y.push(lab);
        }
        let params: SVCParameters<f64, i32, DenseMatrix<f64>, Vec<i32>> = SVCParameters::default()
            .with_c(10.0)
            .with_kernel(to_smartcore(Kernel::Rbf { gamma: 0.5 }))
            .with_seed(Some(3));
        let xm = DenseMatrix::new(60, dim, x.clone(), false).unwrap();
        let svc = SVC::fit(&xm, &y, &params).unwrap();
        let parts: SvcParts = serde_json::from_value(serde_json::to_value(&svc).unwrap()).unwrap();
        let inst = parts.instances.unwrap();
        let w = parts.w.unwrap();
        let b = parts.b.unwrap();
        let test: Vec<f64> = (0..40).map(|i| (i as f64 * 0.91).sin() * 2.0).collect();
        let tm = DenseMatrix::new(20, dim, test.clone(), false).unwrap();
        let theirs = svc.decision_function(&tm).unwrap();
        for (r, &f) in test.chunks(2).zip(&theirs) {
            let ours: f64 = b + inst
                .iter()
                .zip(&w)
                .map(|(s, &wi)| wi * eval_f64(&Kernel::Rbf { gamma: 0.5 }, s, r))
                .sum::<f64>();
            assert!((ours - f).abs() < 1e-9, "{ours} vs {f}");
        }
    }
}
