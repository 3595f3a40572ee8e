//! Per-feature standardisation (z-score), stored inside every model so that
//! prediction sees exactly the transform used in training.

use serde::{Deserialize, Serialize};

use crate::ClassifyError;

/// Mean and standard deviation per feature.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Standardizer {
    /// Per-feature mean.
    pub mean: Vec<f32>,
    /// Per-feature standard deviation; constant features get 1 so they map to 0.
    pub std: Vec<f32>,
}

impl Standardizer {
    /// Fits mean/std on row-major `x` with `dim` columns.
    pub fn fit(x: &[f32], dim: usize) -> Self {
        let n = x.len().checked_div(dim).unwrap_or(0);
        let mut mean = vec![0f64; dim];
        let mut var = vec![0f64; dim];
        for row in x.chunks_exact(dim.max(1)).take(n) {
            for (m, &v) in mean.iter_mut().zip(row) {
                *m += f64::from(v);
            }
        }
        let nf = n.max(1) as f64;
        for m in &mut mean {
            *m /= nf;
        }
        for row in x.chunks_exact(dim.max(1)).take(n) {
            for ((s, &m), &v) in var.iter_mut().zip(&mean).zip(row) {
                let d = f64::from(v) - m;
                *s += d * d;
            }
        }
        let std = var
            .iter()
            .map(|&s| {
                let sd = (s / nf).sqrt();
                // Constant (or nearly) features: divide by 1 rather than blow up.
                if sd > 1e-12 { sd as f32 } else { 1.0 }
            })
            .collect();
        Self {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std,
        }
    }

    /// Identity transform (used when standardisation is switched off).
    pub fn identity(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            std: vec![1.0; dim],
        }
    }

    /// Input dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Writes the standardised `x` into `out` (cleared first).
    pub fn apply_into(&self, x: &[f32], out: &mut Vec<f32>) {
        out.clear();
        out.extend(
            x.iter()
                .zip(self.mean.iter().zip(&self.std))
                .map(|(&v, (&m, &s))| (v - m) / s),
        );
    }

    /// Standardises a whole row-major matrix.
    pub fn apply_all(&self, x: &[f32]) -> Vec<f32> {
        let d = self.dim().max(1);
        let mut out = Vec::with_capacity(x.len());
        let mut row_buf = Vec::with_capacity(d);
        for row in x.chunks_exact(d) {
            self.apply_into(row, &mut row_buf);
            out.extend_from_slice(&row_buf);
        }
        out
    }

    /// Checks shape and finiteness (for models loaded from files).
    pub fn validate(&self) -> Result<(), ClassifyError> {
        if self.mean.len() != self.std.len() {
            return Err(ClassifyError::InvalidModel(format!(
                "standardizer has {} means but {} stds",
                self.mean.len(),
                self.std.len()
            )));
        }
        if self.mean.iter().any(|v| !v.is_finite())
            || self.std.iter().any(|v| !v.is_finite() || *v <= 0.0)
        {
            return Err(ClassifyError::InvalidModel(
                "standardizer has non-finite mean or non-positive std".into(),
            ));
        }
        Ok(())
    }
}
