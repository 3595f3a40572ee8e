//! Kernels for the kernel sliding perceptron.

use serde::{Deserialize, Serialize};

use crate::ClassifyError;

/// Kernel function `K(a, b)` on standardised features.
///
/// In TOML: `kernel = "linear"` or `kernel = { rbf = { gamma = 0.5 } }` (externally tagged,
/// which bincode can also decode).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Kernel {
    /// `a·b` (for testing: the dual perceptron then equals the primal one).
    Linear,
    /// `exp(-gamma |a-b|²)`.
    Rbf {
        /// Width; on standardised features `1/dim` is a sensible start.
        gamma: f32,
    },
    /// `(gamma a·b + coef0)^degree`.
    Poly {
        /// Polynomial degree.
        degree: u32,
        /// Scale of the dot product.
        gamma: f32,
        /// Additive constant.
        coef0: f32,
    },
}

impl Default for Kernel {
    fn default() -> Self {
        // gamma 0 means "1/dim", resolved at training time.
        Kernel::Rbf { gamma: 0.0 }
    }
}

#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[inline]
fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = x - y;
            d * d
        })
        .sum()
}

impl Kernel {
    /// Evaluates the kernel.
    #[inline]
    pub fn eval(&self, a: &[f32], b: &[f32]) -> f32 {
        match *self {
            Kernel::Linear => dot(a, b),
            Kernel::Rbf { gamma } => (-gamma * sq_dist(a, b)).exp(),
            Kernel::Poly {
                degree,
                gamma,
                coef0,
            } => (gamma * dot(a, b) + coef0).powi(degree as i32),
        }
    }

    /// Replaces a zero gamma by `1/dim` (the usual default).
    pub fn resolved(self, dim: usize) -> Self {
        let auto = 1.0 / dim.max(1) as f32;
        match self {
            Kernel::Rbf { gamma: 0.0 } => Kernel::Rbf { gamma: auto },
            Kernel::Poly {
                degree,
                gamma: 0.0,
                coef0,
            } => Kernel::Poly {
                degree,
                gamma: auto,
                coef0,
            },
            k => k,
        }
    }

    /// Checks parameters are finite and in range.
    pub fn validate(&self) -> Result<(), ClassifyError> {
        let ok = match *self {
            Kernel::Linear => true,
            Kernel::Rbf { gamma } => gamma.is_finite() && gamma >= 0.0,
            Kernel::Poly {
                degree,
                gamma,
                coef0,
            } => (1..=16).contains(&degree) && gamma.is_finite() && coef0.is_finite(),
        };
        if ok {
            Ok(())
        } else {
            Err(ClassifyError::InvalidConfig(format!(
                "invalid kernel parameters: {self:?}"
            )))
        }
    }
}
