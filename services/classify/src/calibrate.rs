//! Calibrated scores: the probability that a detection is an object of its best class.
//!
//! The paper's perceptron (and every baseline here) scores a segment against the known
//! classes only; its softmax says which class is likeliest, not whether the segment is an
//! object at all, and on real clutter it reads 1.00 for window blinds and staplers alike.
//! [`Calibrator`] is a logistic regression (Platt scaling with several inputs) from what the
//! classify stage knows of a segment ([`Evidence`]: the classifier's top-two ratio, the
//! background gate, the novelty, how far the segment's size lies outside its class's
//! range) to the probability that its best class is right, where background segments and
//! misnamed objects are the wrong outcomes. `train` fits it on out-of-fold predictions
//! (classifiers fitted without the samples they predict), so the probabilities hold for
//! segments the classifier has not seen, not for its own training data.
//!
//! Why a logistic regression: on the must-show training recipe's out-of-fold predictions it
//! gave the lowest expected calibration error of the candidates tried (temperature scaling of
//! the classifier's softmax alone cannot see background at all); see `docs/measurements.md`.

use crate::ClassifyError;
use serde::{Deserialize, Serialize};

/// Inputs of the calibration, per segment.
pub const EVIDENCE_LEN: usize = 5;

/// Clamp of the log ratios (saturated softmax outputs).
const LOG_CAP: f32 = 20.0;
const EPS: f32 = 1e-7;

/// What the classify stage knows of one segment, as the calibration's inputs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Evidence {
    /// `ln p1 - ln(1 - p1)` of the classifier's best class.
    pub top: f32,
    /// `ln p1 - ln p2`: how far the best class leads the runner-up.
    pub lead: f32,
    /// `ln P(object) - ln P(background)` of the background gate (0 without one).
    pub gate: f32,
    /// Distance to the nearest training descriptor over the novelty radius.
    pub novelty: f32,
    /// How far (natural log of the ratio) the segment's size lies outside its best class's
    /// widened size range (0 inside, or without ranges).
    pub size_excess: f32,
}

impl Evidence {
    /// From class probabilities `scores` (best first found here), the gate's probabilities
    /// `[object, background]`, the novelty and the size excess.
    pub fn new(scores: &[f32], gate: Option<[f32; 2]>, novelty: f32, size_excess: f32) -> Self {
        let (mut p1, mut p2) = (0f32, 0f32);
        for &s in scores {
            if s > p1 {
                p2 = p1;
                p1 = s;
            } else if s > p2 {
                p2 = s;
            }
        }
        let ln = |v: f32| v.max(EPS).ln();
        let cap = |v: f32| {
            if v.is_finite() {
                v.clamp(-LOG_CAP, LOG_CAP)
            } else {
                0.0
            }
        };
        Evidence {
            top: cap(ln(p1) - ln(1.0 - p1)),
            lead: cap(ln(p1) - ln(p2)),
            gate: gate.map_or(0.0, |[o, b]| cap(ln(o) - ln(b))),
            novelty: if novelty.is_finite() {
                novelty.clamp(0.0, 10.0)
            } else {
                10.0
            },
            size_excess: if size_excess.is_finite() {
                size_excess.clamp(0.0, 5.0)
            } else {
                5.0
            },
        }
    }

    pub fn to_array(self) -> [f32; EVIDENCE_LEN] {
        [
            self.top,
            self.lead,
            self.gate,
            self.novelty,
            self.size_excess,
        ]
    }
}

/// Logistic regression on standardised [`Evidence`].
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Calibrator {
    pub mean: [f32; EVIDENCE_LEN],
    pub scale: [f32; EVIDENCE_LEN],
    pub weights: [f32; EVIDENCE_LEN],
    pub bias: f32,
    /// Out-of-fold samples it was fitted on, and how many of them were right.
    pub samples: u64,
    pub right: u64,
}

impl Calibrator {
    /// Fits on `rows` with outcomes `right`, each sample counted `weight` times (the
    /// training set's balance of objects and background is not the live one's; the caller
    /// reweighs it); `l2` penalises the weights (standardised units). Targets are Platt's
    /// smoothed `(n+ + 1) / (n+ + 2)` and `1 / (n- + 2)` on the weighted counts, so an
    /// outcome seen in every sample still gives a finite fit.
    pub fn fit(
        rows: &[Evidence],
        right: &[bool],
        weight: &[f64],
        l2: f64,
    ) -> Result<Calibrator, ClassifyError> {
        if rows.is_empty() || rows.len() != right.len() || rows.len() != weight.len() {
            return Err(ClassifyError::InvalidInput(format!(
                "calibration on {} samples with {} outcomes and {} weights",
                rows.len(),
                right.len(),
                weight.len()
            )));
        }
        if let Some(w) = weight.iter().find(|w| !(w.is_finite() && **w > 0.0)) {
            return Err(ClassifyError::InvalidInput(format!(
                "calibration sample weight {w} must be finite and > 0"
            )));
        }
        if !(l2.is_finite() && l2 >= 0.0) {
            return Err(ClassifyError::InvalidConfig(format!(
                "calibration l2 {l2} must be >= 0"
            )));
        }
        let n = rows.len() as f64;
        let x: Vec<[f64; EVIDENCE_LEN]> =
            rows.iter().map(|r| r.to_array().map(f64::from)).collect();
        let mut mean = [0f64; EVIDENCE_LEN];
        for r in &x {
            for k in 0..EVIDENCE_LEN {
                mean[k] += r[k] / n;
            }
        }
        let mut scale = [0f64; EVIDENCE_LEN];
        for r in &x {
            for k in 0..EVIDENCE_LEN {
                scale[k] += (r[k] - mean[k]).powi(2) / n;
            }
        }
        // A constant input carries nothing: scale 1 and it standardises to 0.
        let scale = scale.map(|v| if v > 1e-12 { v.sqrt() } else { 1.0 });
        let z: Vec<[f64; EVIDENCE_LEN]> = x
            .iter()
            .map(|r| std::array::from_fn(|k| (r[k] - mean[k]) / scale[k]))
            .collect();
        let total: f64 = weight.iter().sum();
        let pos: f64 = right
            .iter()
            .zip(weight)
            .filter(|(r, _)| **r)
            .map(|(_, w)| w)
            .sum();
        let neg = total - pos;
        let (t_pos, t_neg) = ((pos + 1.0) / (pos + 2.0), 1.0 / (neg + 2.0));
        let t: Vec<f64> = right
            .iter()
            .map(|&r| if r { t_pos } else { t_neg })
            .collect();
        // Newton's method on the penalised log loss, parameters [weights.., bias], each step
        // halved until the loss falls (a full step can overshoot where the outcomes are
        // nearly separable).
        const P: usize = EVIDENCE_LEN + 1;
        let feature =
            |zi: &[f64; EVIDENCE_LEN], k: usize| if k < EVIDENCE_LEN { zi[k] } else { 1.0 };
        let loss = |w: &[f64; P]| -> f64 {
            let mut l = 0.0;
            for ((zi, &ti), &wi) in z.iter().zip(&t).zip(weight) {
                let a: f64 = (0..P).map(|k| w[k] * feature(zi, k)).sum();
                // log(1 + e^a) - t a, stably.
                l += wi * (a.max(0.0) + (-a.abs()).exp().ln_1p() - ti * a);
            }
            l + 0.5 * l2 * (0..EVIDENCE_LEN).map(|k| w[k] * w[k]).sum::<f64>()
        };
        let mut w = [0f64; P];
        let prior = ((t_pos * pos + t_neg * neg) / total).clamp(1e-9, 1.0 - 1e-9);
        w[EVIDENCE_LEN] = (prior / (1.0 - prior)).ln();
        let mut current = loss(&w);
        for _ in 0..100 {
            let mut g = [0f64; P];
            let mut h = [[0f64; P]; P];
            for ((zi, &ti), &wi) in z.iter().zip(&t).zip(weight) {
                let a: f64 = (0..P).map(|k| w[k] * feature(zi, k)).sum();
                let p = 1.0 / (1.0 + (-a).exp());
                let v = wi * (p * (1.0 - p)).max(1e-12);
                for a in 0..P {
                    g[a] += wi * (p - ti) * feature(zi, a);
                    let fa = feature(zi, a);
                    for (b, hab) in h[a].iter_mut().enumerate() {
                        *hab += v * fa * feature(zi, b);
                    }
                }
            }
            for k in 0..EVIDENCE_LEN {
                g[k] += l2 * w[k];
                // A constant input standardises to 0 and leaves its row of `h` empty: a
                // vanishing ridge keeps the system solvable (its weight stays 0).
                h[k][k] += l2 + 1e-9 * total;
            }
            let Some(step) = solve(h, g) else { break };
            let mut scale = 1.0;
            let mut moved = false;
            while scale > 1e-6 {
                let next: [f64; P] = std::array::from_fn(|k| w[k] - scale * step[k]);
                let l = loss(&next);
                if l <= current {
                    w = next;
                    moved = current - l > 1e-12 * current.abs().max(1.0);
                    current = l;
                    break;
                }
                scale *= 0.5;
            }
            if !moved {
                break;
            }
        }
        let cal = Calibrator {
            mean: mean.map(|v| v as f32),
            scale: scale.map(|v| v as f32),
            weights: std::array::from_fn(|k| w[k] as f32),
            bias: w[EVIDENCE_LEN] as f32,
            samples: rows.len() as u64,
            right: right.iter().filter(|&&r| r).count() as u64,
        };
        cal.validate().map_err(ClassifyError::InvalidInput)?;
        Ok(cal)
    }

    /// Probability that the segment's best class is right.
    pub fn probability(&self, e: &Evidence) -> f32 {
        let f = e.to_array();
        let mut a = self.bias;
        for (k, fk) in f.iter().enumerate() {
            a += self.weights[k] * (fk - self.mean[k]) / self.scale[k];
        }
        1.0 / (1.0 + (-a).exp())
    }

    pub fn validate(&self) -> Result<(), String> {
        let all = self
            .mean
            .iter()
            .chain(&self.scale)
            .chain(&self.weights)
            .chain(std::iter::once(&self.bias));
        if all.into_iter().any(|v| !v.is_finite()) || self.scale.iter().any(|&s| s <= 0.0) {
            return Err(format!(
                "calibration {self:?} is not finite with positive scales"
            ));
        }
        if self.right > self.samples {
            return Err(format!(
                "calibration has {} right of {} samples",
                self.right, self.samples
            ));
        }
        Ok(())
    }
}

/// Solves `h x = g` (symmetric positive definite) by Gaussian elimination with partial
/// pivoting; `None` when singular.
fn solve<const P: usize>(mut h: [[f64; P]; P], mut g: [f64; P]) -> Option<[f64; P]> {
    for c in 0..P {
        let p = (c..P).max_by(|&a, &b| h[a][c].abs().total_cmp(&h[b][c].abs()))?;
        if h[p][c].abs() < 1e-15 {
            return None;
        }
        h.swap(c, p);
        g.swap(c, p);
        for r in c + 1..P {
            let f = h[r][c] / h[c][c];
            let pivot = h[c];
            for (hk, ck) in h[r][c..].iter_mut().zip(&pivot[c..]) {
                *hk -= f * ck;
            }
            g[r] -= f * g[c];
        }
    }
    let mut x = [0f64; P];
    for c in (0..P).rev() {
        let s: f64 = (c + 1..P).map(|k| h[c][k] * x[k]).sum();
        x[c] = (g[c] - s) / h[c][c];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(top: f32, gate: f32) -> Evidence {
        Evidence {
            top,
            lead: top,
            gate,
            novelty: 0.5,
            size_excess: 0.0,
        }
    }

    #[test]
    fn evidence_from_scores() {
        let e = Evidence::new(&[0.1, 0.7, 0.2], Some([0.9, 0.1]), 0.4, 0.0);
        assert!((e.top - (0.7f32.ln() - 0.3f32.ln())).abs() < 1e-5);
        assert!((e.lead - (0.7f32.ln() - 0.2f32.ln())).abs() < 1e-5);
        assert!((e.gate - 9f32.ln()).abs() < 1e-5);
        let sat = Evidence::new(&[1.0, 0.0], None, f32::INFINITY, f32::NAN);
        let most = -EPS.ln();
        assert_eq!((sat.top, sat.lead, sat.gate), (most, most, 0.0));
        assert_eq!((sat.novelty, sat.size_excess), (10.0, 5.0));
    }

    #[test]
    fn recovers_a_known_logistic_relation() {
        // Outcomes drawn from p = sigmoid(2 gate - 1) on a grid of gate values: the fit's
        // probabilities match p, and its mean prediction matches the share right.
        let mut rows = Vec::new();
        let mut right = Vec::new();
        for i in 0..200 {
            let g = -3.0 + 6.0 * i as f32 / 199.0;
            let p = 1.0 / (1.0 + (-(2.0 * g - 1.0)).exp());
            // 100 samples per grid point, round(100 p) of them right.
            let k = (100.0 * p).round() as usize;
            for j in 0..100 {
                rows.push(ev(1.0, g));
                right.push(j < k);
            }
        }
        let c = Calibrator::fit(&rows, &right, &vec![1.0; rows.len()], 0.0).unwrap();
        for g in [-2.0f32, 0.0, 0.5, 2.0] {
            let want = 1.0 / (1.0 + (-(2.0 * g - 1.0)).exp());
            let got = c.probability(&ev(1.0, g));
            assert!((got - want).abs() < 0.01, "gate {g}: {got} vs {want}");
        }
        let mean: f64 =
            rows.iter().map(|r| c.probability(r) as f64).sum::<f64>() / rows.len() as f64;
        let share = right.iter().filter(|&&r| r).count() as f64 / right.len() as f64;
        assert!((mean - share).abs() < 1e-3, "{mean} vs {share}");
    }

    #[test]
    fn all_right_gives_a_finite_high_probability() {
        let rows = vec![ev(5.0, 3.0); 50];
        let c = Calibrator::fit(&rows, &[true; 50], &[1.0; 50], 1.0).unwrap();
        let p = c.probability(&rows[0]);
        assert!((p - 51.0 / 52.0).abs() < 1e-3, "{p}");
        assert!(Calibrator::fit(&[], &[], &[], 1.0).is_err());
        assert!(Calibrator::fit(&rows, &[true; 49], &[1.0; 49], 1.0).is_err());
        assert!(Calibrator::fit(&rows, &[true; 50], &[1.0; 49], 1.0).is_err());
        let mut w = [1.0; 50];
        w[3] = 0.0;
        assert!(Calibrator::fit(&rows, &[true; 50], &w, 1.0).is_err());
    }

    #[test]
    fn a_weight_counts_as_copies_and_moves_the_prior() {
        // 30 right and 70 wrong samples over a spread of gate values; background (the
        // wrong ones at low gate) counted 3 times equals the fit on three copies of them.
        let mut rows = Vec::new();
        let mut right = Vec::new();
        for i in 0..100 {
            let g = -2.0 + 4.0 * (i % 25) as f32 / 24.0;
            rows.push(ev(1.0, g + if i < 30 { 1.0 } else { 0.0 }));
            right.push(i < 30);
        }
        let w: Vec<f64> = right.iter().map(|&r| if r { 1.0 } else { 3.0 }).collect();
        let weighted = Calibrator::fit(&rows, &right, &w, 0.0).unwrap();
        let (mut rows3, mut right3) = (rows.clone(), right.clone());
        for _ in 0..2 {
            for (r, &ok) in rows.iter().zip(&right).filter(|(_, ok)| !**ok) {
                rows3.push(*r);
                right3.push(ok);
            }
        }
        let plain = Calibrator::fit(&rows, &right, &[1.0; 100], 0.0).unwrap();
        // Without a penalty the fit does not depend on the standardisation (of the
        // unweighted rows, so another one for the copies): the same probabilities.
        let copies = Calibrator::fit(&rows3, &right3, &vec![1.0; rows3.len()], 0.0).unwrap();
        for r in &rows {
            let (a, b) = (weighted.probability(r), copies.probability(r));
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
            assert!(weighted.probability(r) < plain.probability(r));
        }
    }
}
