//! depthflow classify stage library (paper section 3.5).
//!
//! * [`Ksp`]: the kernel sliding perceptron (see [`ksp`] for exactly what is implemented).
//! * Baselines on the same features (the paper's third experiment): [`Svm`] (RBF, smartcore),
//!   [`Rf`] (random forest, smartcore), [`Mlp`] (small hand-written MLP).
//! * [`Classifier`]: one enum over all four with a common train/predict API.
//! * [`Model`]: the versioned model file bundling descriptor, Isomap and classifier.
//! * [`eval`]: confusion matrix, accuracy, k-fold and leave-group-out splits.
//!
//! **Scores and rejection.** Every classifier produces one score per class where larger is
//! better: KSP temperature-scaled softmax probabilities of its normalised dual scores (see
//! [`ksp`]), SVM pairwise-vote fractions, RF tree-vote fractions, MLP softmax probabilities.
//! The prediction is the highest score (lowest index on ties); `margin` is its distance to the
//! runner-up. A sample is "unknown" (class `-1`) when its best score is below
//! `reject_threshold` (default 0: never rejects, since all winning scores are `>= 0`).

pub mod calibrate;
pub mod eval;
pub mod kernel;
pub mod ksp;
pub mod mlp;
pub mod rf;
pub mod stage;
pub mod standardize;
pub mod svm;

use serde::{Deserialize, Serialize};

pub use calibrate::{Calibrator, EVIDENCE_LEN, Evidence};
pub use depthflow_model::{
    FORMAT_VERSION, MAGIC, MAX_MODEL_BYTES, Model, ModelError, TrainingInfo,
};
pub use eval::{accuracy, confusion_matrix, kfold, leave_group_out};
pub use kernel::Kernel;
pub use ksp::{Ksp, KspConfig, KspStats};
pub use mlp::{Mlp, MlpConfig};
pub use rf::{Rf, RfConfig};
pub use stage::{
    ClassifyConfig, ClassifyStage, DEFAULT_SCORE_MIN, NOVEL_ABOVE, classify_into, decide,
};
pub use standardize::Standardizer;
pub use svm::{Svm, SvmConfig};

/// Errors of training and prediction.
#[derive(Debug, thiserror::Error)]
pub enum ClassifyError {
    /// Bad training or prediction input.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// Bad configuration value.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// A (loaded) model is internally inconsistent.
    #[error("invalid classifier model: {0}")]
    InvalidModel(String),
    /// smartcore failed or returned something unexpected.
    #[error("classifier backend: {0}")]
    Backend(String),
}

/// Which classifier.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ClassifierKind {
    /// Kernel sliding perceptron (the paper's classifier).
    Ksp,
    /// One-vs-one RBF SVM baseline.
    Svm,
    /// Random-forest baseline.
    Rf,
    /// MLP baseline.
    Mlp,
}

impl ClassifierKind {
    /// All kinds, in a fixed order.
    pub const ALL: [ClassifierKind; 4] = [Self::Ksp, Self::Svm, Self::Rf, Self::Mlp];

    /// Lower-case name (as in configuration files).
    pub fn name(self) -> &'static str {
        match self {
            Self::Ksp => "ksp",
            Self::Svm => "svm",
            Self::Rf => "rf",
            Self::Mlp => "mlp",
        }
    }
}

impl std::str::FromStr for ClassifierKind {
    type Err = ClassifyError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                ClassifyError::InvalidConfig(format!(
                    "unknown classifier {s:?} (expected ksp, svm, rf or mlp)"
                ))
            })
    }
}

/// Configuration of all classifiers; `kind` selects which one is trained.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ClassifierConfig {
    /// Which classifier to train.
    pub kind: ClassifierKind,
    /// KSP parameters.
    pub ksp: KspConfig,
    /// SVM parameters.
    pub svm: SvmConfig,
    /// Random-forest parameters.
    pub rf: RfConfig,
    /// MLP parameters.
    pub mlp: MlpConfig,
    /// Best score below this gives class -1 ("unknown").
    pub reject_threshold: f32,
}

impl Default for ClassifierConfig {
    fn default() -> Self {
        Self {
            kind: ClassifierKind::Ksp,
            ksp: KspConfig::default(),
            svm: SvmConfig::default(),
            rf: RfConfig::default(),
            mlp: MlpConfig::default(),
            reject_threshold: 0.0,
        }
    }
}

/// Result for one sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Predicted class, or -1 when rejected as unknown.
    pub class: i32,
    /// Highest-scoring class (also when rejected).
    pub best: u32,
    /// Score of `best`.
    pub score: f32,
    /// `score` minus the runner-up's score (0 with one class).
    pub margin: f32,
    /// All class scores.
    pub scores: Vec<f32>,
}

impl Prediction {
    /// Builds a prediction from class scores (lowest index wins ties).
    pub fn from_scores(scores: Vec<f32>, reject_threshold: f32) -> Self {
        let mut best = 0usize;
        for (i, &s) in scores.iter().enumerate() {
            if s > scores[best] {
                best = i;
            }
        }
        let score = scores.get(best).copied().unwrap_or(0.0);
        let runner = scores
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != best)
            .map(|(_, &s)| s)
            .fold(f32::NEG_INFINITY, f32::max);
        let margin = if runner.is_finite() {
            score - runner
        } else {
            0.0
        };
        let class = if scores.is_empty() || score < reject_threshold {
            -1
        } else {
            best as i32
        };
        Self {
            class,
            best: best as u32,
            score,
            margin,
            scores,
        }
    }
}

/// A trained classifier of any kind.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub enum Classifier {
    /// Kernel sliding perceptron.
    Ksp(Ksp),
    /// One-vs-one SVM.
    Svm(Svm),
    /// Random forest.
    Rf(Rf),
    /// MLP.
    Mlp(Mlp),
    /// An object classifier behind an object-or-background gate ([`Gated`]).
    Gated(Box<Gated>),
}

/// An object classifier behind gates that can only take a class away (class -1, unknown):
/// a two-class background gate (0 object, 1 background) on the same inputs, and the known
/// classes' sizes ([`SizeGate`]).
///
/// Every segment gets a class, and clutter (cables, papers, a laptop's screen, table legs)
/// would be named whatever object it is least unlike. The gate is learnt from the training
/// scenes' segments that overlap no labelled object, apart from the object classifier: as a
/// class of its own, background moved the decisions between the objects (desk_1 halves named
/// 0.958 / 1.000 -> 0.854 / 0.923), while the gate leaves them as they are.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Gated {
    /// The object classifier.
    #[serde(deserialize_with = "not_gated")]
    pub main: Classifier,
    /// Object (0) or background (1); none when the training had no background segments.
    #[serde(deserialize_with = "not_gated_opt")]
    pub gate: Option<Classifier>,
    /// A segment is background only when the gate's background score beats its object
    /// score by at least this. Near 1 keeps every found object: at 0 the gate took 9-10
    /// found objects of 41-51 on the desk_1 halves, at 0.99 none.
    pub margin: f32,
    /// The range of sizes each class was trained on.
    pub sizes: Option<SizeGate>,
    /// With a calibration, the gates, the novelty and the size ranges are its inputs and
    /// take no class away themselves: the calibrated score does, through the classify
    /// stage's `score_min` ([`Classifier::decide`]).
    pub calibrator: Option<Calibrator>,
}

/// The sizes each class was trained on: per class, the least and greatest value of chosen
/// inputs (the descriptor's metric extents and area, which the reduction passes through
/// unchanged). A segment named `c` whose value lies below `lo / below` or above `hi * above`
/// of class `c` is called unknown instead. The lower bound is the looser one: a view can hide
/// part of an object (the image's edge, an occluder), so a real object comes out smaller than
/// every whole one of its class, never larger.
///
/// Why: the classifier weighs size with everything else, so a 2 cm piece of clutter with a
/// ball's curvature is named `ball` at full score; the novelty radius looks at the nearest
/// training descriptor of any class, and a fragment lies near some small class. The range
/// is the training's whole range, not a quantile: metric sizes are what the segment stage
/// measures on that class's views, and with quantiles (1 % / 99 %) real objects of desk_1
/// fell outside and lost their names.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SizeGate {
    /// Input indices checked.
    pub dims: Vec<u32>,
    /// `[lo, hi]` per class and dim, class-major (`class * dims.len() + j`).
    pub ranges: Vec<[f32; 2]>,
    /// Factor (>= 1) that widens each range downwards.
    pub below: f32,
    /// Factor (>= 1) that widens each range upwards.
    pub above: f32,
}

/// Most inputs a [`SizeGate`] may check (a model file is outside data).
pub const MAX_SIZE_DIMS: usize = 64;

impl SizeGate {
    /// Learns the ranges from row-major training inputs `x` (`y.len() x dim`), labels `y`.
    /// A class without samples gets an open range (nothing is taken from it).
    pub fn fit(
        x: &[f32],
        dim: usize,
        y: &[usize],
        n_classes: usize,
        dims: Vec<u32>,
        [below, above]: [f32; 2],
    ) -> Result<Self, ClassifyError> {
        let bad = |m: String| Err(ClassifyError::InvalidInput(m));
        if dims.is_empty() || dims.len() > MAX_SIZE_DIMS {
            return bad(format!("size gate on {} inputs", dims.len()));
        }
        if let Some(d) = dims.iter().find(|&&d| d as usize >= dim) {
            return bad(format!("size gate input {d} >= dim {dim}"));
        }
        if x.len() != y.len() * dim {
            return bad(format!(
                "{} values for {} samples of dim {dim}",
                x.len(),
                y.len()
            ));
        }
        if ![below, above].iter().all(|f| f.is_finite() && *f >= 1.0) {
            return Err(ClassifyError::InvalidConfig(format!(
                "size gate factors {below}, {above} must be >= 1"
            )));
        }
        let k = dims.len();
        let mut ranges = vec![[f32::INFINITY, f32::NEG_INFINITY]; n_classes * k];
        for (row, &c) in x.chunks_exact(dim).zip(y) {
            if c >= n_classes {
                return bad(format!("label {c} >= n_classes {n_classes}"));
            }
            for (j, &d) in dims.iter().enumerate() {
                let v = row[d as usize];
                let r = &mut ranges[c * k + j];
                r[0] = r[0].min(v);
                r[1] = r[1].max(v);
            }
        }
        let mut gate = SizeGate {
            dims,
            ranges,
            below,
            above,
        };
        for c in 0..n_classes {
            if gate.ranges[c * k][0] > gate.ranges[c * k][1] {
                gate.open_class(c);
            }
        }
        Ok(gate)
    }

    /// Leaves class `class`'s range open: nothing is taken from it.
    pub fn open_class(&mut self, class: usize) {
        let k = self.dims.len();
        if let Some(r) = self.ranges.get_mut(class * k..(class + 1) * k) {
            r.fill([0.0, f32::MAX]);
        }
    }

    /// How far input `x` lies outside class `class`'s widened ranges: the largest natural
    /// log of the ratio by which a value overshoots its bound (0 inside every range).
    pub fn excess(&self, class: usize, x: &[f32]) -> f32 {
        let k = self.dims.len();
        let mut worst = 0f32;
        for (j, &d) in self.dims.iter().enumerate() {
            let (Some(r), Some(&v)) = (self.ranges.get(class * k + j), x.get(d as usize)) else {
                continue;
            };
            let (lo, hi) = (r[0] / self.below, r[1] * self.above);
            let e = if v < lo {
                if v > 0.0 {
                    (lo / v).ln()
                } else {
                    f32::INFINITY
                }
            } else if v > hi && hi > 0.0 {
                (v / hi).ln()
            } else {
                0.0
            };
            worst = worst.max(e);
        }
        worst
    }

    /// Whether input `x` lies within class `class`'s widened ranges.
    pub fn admits(&self, class: usize, x: &[f32]) -> bool {
        let k = self.dims.len();
        self.dims.iter().enumerate().all(|(j, &d)| {
            match (self.ranges.get(class * k + j), x.get(d as usize)) {
                (Some(r), Some(&v)) => v >= r[0] / self.below && v <= r[1] * self.above,
                _ => true,
            }
        })
    }

    fn validate(&self, dim: usize, n_classes: usize) -> Result<(), String> {
        if self.dims.is_empty() || self.dims.len() > MAX_SIZE_DIMS {
            return Err(format!("size gate on {} inputs", self.dims.len()));
        }
        if let Some(d) = self.dims.iter().find(|&&d| d as usize >= dim) {
            return Err(format!("size gate input {d} >= classifier dim {dim}"));
        }
        if self.ranges.len() != n_classes * self.dims.len() {
            return Err(format!(
                "size gate has {} ranges for {n_classes} classes of {} inputs",
                self.ranges.len(),
                self.dims.len()
            ));
        }
        if let Some(r) = self
            .ranges
            .iter()
            .find(|r| !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]))
        {
            return Err(format!("size gate range {r:?}"));
        }
        if ![self.below, self.above]
            .iter()
            .all(|f| f.is_finite() && *f >= 1.0)
        {
            return Err(format!("size gate factors {}, {}", self.below, self.above));
        }
        Ok(())
    }
}

thread_local! {
    static GATED_DEPTH: std::cell::Cell<u32> = const { std::cell::Cell::new(0) };
}

/// Decodes a part of a [`Gated`], refusing a gated classifier inside it while decoding: the
/// type is recursive, and a crafted model file nesting it a million deep would overflow the
/// stack before [`Classifier::validate`] could reject it.
fn not_gated<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Classifier, D::Error> {
    struct Leave;
    impl Drop for Leave {
        fn drop(&mut self) {
            GATED_DEPTH.with(|c| c.set(c.get().saturating_sub(1)));
        }
    }
    let depth = GATED_DEPTH.with(|c| {
        let v = c.get();
        c.set(v + 1);
        v
    });
    let _leave = Leave;
    if depth > 0 {
        return Err(serde::de::Error::custom("nested gated classifier"));
    }
    Classifier::deserialize(d)
}

fn not_gated_opt<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<Classifier>, D::Error> {
    #[derive(Deserialize)]
    struct Inner(#[serde(deserialize_with = "not_gated")] Classifier);
    Ok(Option::<Inner>::deserialize(d)?.map(|i| i.0))
}

impl Gated {
    /// The calibration's inputs for `x` with novelty `novelty`, from the object classifier's
    /// prediction `p` of it.
    pub fn evidence(
        &self,
        x: &[f32],
        p: &Prediction,
        novelty: f32,
    ) -> Result<Evidence, ClassifyError> {
        let gate = match &self.gate {
            Some(g) => {
                let s = g.scores(x)?;
                Some([
                    s.first().copied().unwrap_or(0.0),
                    s.get(1).copied().unwrap_or(0.0),
                ])
            }
            None => None,
        };
        let excess = self
            .sizes
            .as_ref()
            .map_or(0.0, |s| s.excess(p.best as usize, x));
        Ok(Evidence::new(&p.scores, gate, novelty, excess))
    }

    /// The object classifier's prediction, class -1 when the gate calls it background or
    /// its size is not its class's.
    pub fn predict(&self, x: &[f32]) -> Result<Prediction, ClassifyError> {
        let mut p = self.main.predict(x)?;
        if let Some(gate) = &self.gate {
            let q = gate.predict(x)?;
            if q.best == 1 && q.margin >= self.margin {
                p.class = -1;
            }
        }
        if let (Ok(c), Some(sizes)) = (usize::try_from(p.class), &self.sizes)
            && !sizes.admits(c, x)
        {
            p.class = -1;
        }
        Ok(p)
    }
}

/// Wrapper adding the reject threshold to a kind-specific model; `Gated` delegates to its
/// object classifier (`$g => $ge`).
macro_rules! each {
    ($self:expr, $m:ident => $e:expr, $g:ident => $ge:expr) => {
        match $self {
            Classifier::Ksp($m) => $e,
            Classifier::Svm($m) => $e,
            Classifier::Rf($m) => $e,
            Classifier::Mlp($m) => $e,
            Classifier::Gated($g) => $ge,
        }
    };
}

/// What the classify stage makes of one segment ([`Classifier::decide`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// The class published, or -1 (unknown).
    pub class: i32,
    /// The classifier's best class.
    pub best: u32,
    /// Probability that `best` is right (calibrated when the model has a calibration,
    /// else the classifier's own score).
    pub score: f32,
    /// The classifier's own score of `best`.
    pub raw_score: f32,
    /// The classifier's own margin of `best` over the runner-up.
    pub margin: f32,
}

impl Classifier {
    /// The one decision of the live classify stage and the offline commands for a segment's
    /// embedding `x` with novelty `novelty`: a calibrated model scores it with its
    /// calibration and names it when that score reaches `score_min`; a model without one
    /// names it unless a gate, the novelty ([`NOVEL_ABOVE`]) or the reject threshold takes
    /// the name away, and its score below `score_min` does too.
    pub fn decide(
        &self,
        x: &[f32],
        novelty: f32,
        score_min: f32,
    ) -> Result<Decision, ClassifyError> {
        if let Classifier::Gated(g) = self
            && let Some(cal) = &g.calibrator
        {
            let p = g.main.predict(x)?;
            let e = g.evidence(x, &p, novelty)?;
            let score = cal.probability(&e);
            tracing::trace!(best = p.best, score, evidence = ?e, "calibrated");
            return Ok(Decision {
                class: if score >= score_min {
                    p.best as i32
                } else {
                    -1
                },
                best: p.best,
                score,
                raw_score: p.score,
                margin: p.margin,
            });
        }
        let p = self.predict(x)?;
        let class = decide(p.class, novelty);
        Ok(Decision {
            class: if p.score >= score_min { class } else { -1 },
            best: p.best,
            score: p.score,
            raw_score: p.score,
            margin: p.margin,
        })
    }

    /// The calibration, if the model has one.
    pub fn calibrator(&self) -> Option<&Calibrator> {
        match self {
            Classifier::Gated(g) => g.calibrator.as_ref(),
            _ => None,
        }
    }

    /// Trains `cfg.kind` on row-major `x` (`y.len() × dim`), labels `y[i] < n_classes`.
    /// `progress(done, total)` is called as training proceeds (units depend on the kind:
    /// epochs, class pairs, or 0/1 for the forest).
    pub fn train(
        x: &[f32],
        dim: usize,
        y: &[usize],
        n_classes: usize,
        cfg: &ClassifierConfig,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self, ClassifyError> {
        let bad = |m: String| Err(ClassifyError::InvalidInput(m));
        if dim == 0 || y.is_empty() {
            return bad(format!(
                "empty training set ({} samples, dim {dim})",
                y.len()
            ));
        }
        if x.len() != y.len() * dim {
            return bad(format!(
                "{} feature values for {} samples of dim {dim}",
                x.len(),
                y.len()
            ));
        }
        if let Some((i, &c)) = y.iter().enumerate().find(|&(_, &c)| c >= n_classes) {
            return bad(format!("label {c} of sample {i} >= n_classes {n_classes}"));
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return bad(format!("non-finite feature in sample {}", i / dim));
        }
        let mut present = vec![false; n_classes];
        y.iter().for_each(|&c| present[c] = true);
        if present.iter().filter(|&&p| p).count() < 2 {
            return bad("need samples of at least two classes".into());
        }
        if !cfg.reject_threshold.is_finite() {
            return Err(ClassifyError::InvalidConfig(
                "reject_threshold must be finite".into(),
            ));
        }
        let mut c = match cfg.kind {
            ClassifierKind::Ksp => {
                Classifier::Ksp(Ksp::train(x, dim, y, n_classes, &cfg.ksp, progress)?)
            }
            ClassifierKind::Svm => {
                Classifier::Svm(Svm::train(x, dim, y, n_classes, &cfg.svm, progress)?)
            }
            ClassifierKind::Rf => {
                Classifier::Rf(Rf::train(x, dim, y, n_classes, &cfg.rf, progress)?)
            }
            ClassifierKind::Mlp => {
                Classifier::Mlp(Mlp::train(x, dim, y, n_classes, &cfg.mlp, progress)?)
            }
        };
        c.set_reject_threshold(cfg.reject_threshold);
        Ok(c)
    }

    /// Which kind this is.
    pub fn kind(&self) -> ClassifierKind {
        match self {
            Classifier::Ksp(_) => ClassifierKind::Ksp,
            Classifier::Svm(_) => ClassifierKind::Svm,
            Classifier::Rf(_) => ClassifierKind::Rf,
            Classifier::Mlp(_) => ClassifierKind::Mlp,
            Classifier::Gated(g) => g.main.kind(),
        }
    }

    /// Input dimension.
    pub fn dim(&self) -> usize {
        each!(self, m => m.dim, g => g.main.dim())
    }

    /// Number of classes.
    pub fn n_classes(&self) -> usize {
        each!(self, m => m.n_classes, g => g.main.n_classes())
    }

    /// Current reject threshold.
    pub fn reject_threshold(&self) -> f32 {
        each!(self, m => m.reject_threshold, g => g.main.reject_threshold())
    }

    /// Changes the reject threshold (e.g. after tuning it on validation data).
    pub fn set_reject_threshold(&mut self, t: f32) {
        each!(self, m => m.reject_threshold = t, g => g.main.set_reject_threshold(t))
    }

    /// Class scores for one sample of length `dim` (no rejection).
    pub fn scores(&self, x: &[f32]) -> Result<Vec<f32>, ClassifyError> {
        if x.len() != self.dim() {
            return Err(ClassifyError::InvalidInput(format!(
                "sample has {} features, classifier expects {}",
                x.len(),
                self.dim()
            )));
        }
        if x.iter().any(|v| !v.is_finite()) {
            return Err(ClassifyError::InvalidInput("non-finite feature".into()));
        }
        each!(self, m => Ok(m.scores(x)), g => g.main.scores(x))
    }

    /// Predicts one sample of length `dim`.
    pub fn predict(&self, x: &[f32]) -> Result<Prediction, ClassifyError> {
        if let Classifier::Gated(g) = self {
            return g.predict(x);
        }
        Ok(Prediction::from_scores(
            self.scores(x)?,
            self.reject_threshold(),
        ))
    }

    /// Predicts every row of row-major `x`.
    pub fn predict_batch(&self, x: &[f32]) -> Result<Vec<Prediction>, ClassifyError> {
        let d = self.dim();
        if d == 0 || !x.len().is_multiple_of(d) {
            return Err(ClassifyError::InvalidInput(format!(
                "{} values are not a whole number of rows of {d}",
                x.len()
            )));
        }
        x.chunks_exact(d).map(|r| self.predict(r)).collect()
    }

    /// Internal consistency (run on every loaded model).
    pub fn validate(&self) -> Result<(), ClassifyError> {
        if self.dim() == 0 || self.n_classes() == 0 {
            return Err(ClassifyError::InvalidModel(format!(
                "classifier has dim {} and {} classes",
                self.dim(),
                self.n_classes()
            )));
        }
        if !self.reject_threshold().is_finite() {
            return Err(ClassifyError::InvalidModel(
                "non-finite reject threshold".into(),
            ));
        }
        each!(self, m => m.validate(), g => {
            g.main.validate()?;
            if matches!(g.main, Classifier::Gated(_)) {
                return Err(ClassifyError::InvalidModel("nested gated classifier".into()));
            }
            if let Some(gate) = &g.gate {
                gate.validate()?;
                if matches!(gate, Classifier::Gated(_)) {
                    return Err(ClassifyError::InvalidModel("nested gated classifier".into()));
                }
                if gate.n_classes() != 2 || gate.dim() != g.main.dim() || !g.margin.is_finite() {
                    return Err(ClassifyError::InvalidModel(format!(
                        "background gate has {} classes and dim {} (expected 2 and {}), margin {}",
                        gate.n_classes(),
                        gate.dim(),
                        g.main.dim(),
                        g.margin
                    )));
                }
            }
            if let Some(sizes) = &g.sizes {
                sizes
                    .validate(g.main.dim(), g.main.n_classes())
                    .map_err(ClassifyError::InvalidModel)?;
            }
            if let Some(c) = &g.calibrator {
                c.validate().map_err(ClassifyError::InvalidModel)?;
            }
            Ok(())
        })
    }
}

impl depthflow_model::ClassifierPart for Classifier {
    fn input_dim(&self) -> usize {
        self.dim()
    }
    fn classes(&self) -> usize {
        self.n_classes()
    }
    fn check(&self) -> Result<(), String> {
        self.validate().map_err(|e| e.to_string())
    }
}
