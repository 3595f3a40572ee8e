//! The classify stage's per-frame step, shared by the live process and the offline commands.

use crate::{Classifier, ClassifyError};
use depthflow_contract::{Detection, DetectionsHeader, StageId, VectorsHeader};
use depthflow_model::Part;
use depthflow_runtime::Stage;
use depthflow_runtime::port::{Detections, Embeddings, Frame};
use std::path::PathBuf;

/// A calibrated model names a detection when its score (the probability that it is an
/// object of its best class) is at least this, unless the classify stage's `score_min` says
/// otherwise. Chosen from the data: see the classify stage's entry in `docs/measurements.md`.
pub const DEFAULT_SCORE_MIN: f32 = 0.5;

/// The classify stage's `[stage.config]`.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassifyConfig {
    /// Model file (`depthflow train --out`); the launcher fills it from the manifest or
    /// `--model`.
    pub model: Option<PathBuf>,
    /// Detections scoring below this are published as unknown (default
    /// [`DEFAULT_SCORE_MIN`] for a calibrated model, 0 for one without calibration).
    pub score_min: Option<f32>,
}

impl ClassifyConfig {
    /// Where the model is, as the model crate's loader wants it.
    pub fn model_config(&self) -> depthflow_model::StageModelConfig {
        depthflow_model::StageModelConfig {
            model: self.model.clone(),
        }
    }

    /// The threshold for `classifier`.
    pub fn score_min(&self, classifier: &Classifier) -> Result<f32, ClassifyError> {
        match self.score_min {
            Some(t) if t.is_finite() && (0.0..=1.0).contains(&t) => Ok(t),
            Some(t) => Err(ClassifyError::InvalidConfig(format!(
                "score_min {t} must be in 0..=1"
            ))),
            None if classifier.calibrator().is_some() => Ok(DEFAULT_SCORE_MIN),
            None => Ok(0.0),
        }
    }
}

/// A segment whose novelty ([`depthflow_contract::SegmentRef::novelty`]) exceeds this is
/// called unknown. The novelty is already scaled to the model's radius (a quantile of the
/// distances from each training descriptor to the nearest one of another recording,
/// `isomap.novelty_quantile` of the training config), so that quantile is the knob, and this
/// stays 1.
pub const NOVEL_ABOVE: f32 = 1.0;

/// The class a segment is given: the classifier's (`class`, -1 when rejected by its score) unless
/// the segment is novel. The offline commands decide with this too.
pub fn decide(class: i32, novelty: f32) -> i32 {
    if novelty > NOVEL_ABOVE { -1 } else { class }
}

/// Classifies every embedding row of `data` into `dets` (a loaned sample in the live stage:
/// `count` detections) and sets `out.count`, each by [`Classifier::decide`]: a detection
/// whose score is below `score_min`, or (models without calibration) that a gate or its
/// novelty takes the name from, is called unknown (class -1) and keeps its best class and
/// score: a classifier scores every input against the known classes only, and table legs,
/// cables or a laptop's screen would otherwise be named whatever class they are least
/// unlike.
pub fn classify_into(
    classifier: &Classifier,
    class_names: &[String],
    score_min: f32,
    input: &VectorsHeader,
    data: &[f32],
    out: &mut DetectionsHeader,
    dets: &mut [Detection],
) -> Result<(), ClassifyError> {
    let k = input.dim as usize;
    for (i, (r, d)) in input.records().iter().zip(dets.iter_mut()).enumerate() {
        let x = data
            .get(i * k..(i + 1) * k)
            .ok_or_else(|| ClassifyError::InvalidInput(format!("embedding row {i} missing")))?;
        let p = classifier.decide(x, r.novelty, score_min)?;
        *d = Detection {
            label: r.label,
            class_id: p.class,
            score: p.score,
            margin: p.margin,
            bbox: r.bbox,
            centroid: r.centroid,
            extent: r.extent,
            novelty: r.novelty,
            best_class: p.best as i32,
            raw_score: p.raw_score,
            ..Default::default()
        };
        let name = usize::try_from(d.class_id)
            .ok()
            .and_then(|c| class_names.get(c))
            .map(String::as_str)
            .unwrap_or("unknown");
        d.set_class_name(name);
    }
    out.count = input.count.min(dets.len() as u32);
    Ok(())
}

/// The classify stage: embeddings in, detections (class, score, box, 3-D centroid) out. The
/// same value runs in the stage process and in the offline commands.
pub struct ClassifyStage {
    classifier: Classifier,
    class_names: Vec<String>,
    /// Detections scoring below this are published as unknown ([`ClassifyConfig::score_min`]).
    score_min: f32,
}

impl ClassifyStage {
    /// The stage for a model's classifier and class names (the model file's, or a model in
    /// memory), checked against each other, publishing scores below `score_min` as unknown
    /// (see [`ClassifyConfig::score_min`]).
    pub fn from_model(
        classifier: Classifier,
        class_names: Vec<String>,
        score_min: f32,
    ) -> anyhow::Result<Self> {
        classifier
            .validate()
            .map_err(|e| anyhow::anyhow!("the model's classifier: {e}"))?;
        if classifier.n_classes() != class_names.len() {
            anyhow::bail!(
                "the model has {} class names for {} classes",
                class_names.len(),
                classifier.n_classes()
            );
        }
        if !(score_min.is_finite() && (0.0..=1.0).contains(&score_min)) {
            anyhow::bail!("score_min {score_min} must be in 0..=1");
        }
        Ok(ClassifyStage {
            classifier,
            class_names,
            score_min,
        })
    }
}

impl Stage for ClassifyStage {
    const ID: StageId = StageId::Classify;
    type Config = ClassifyConfig;
    type Input = Embeddings;
    type Output = Detections;

    fn new(config: ClassifyConfig) -> anyhow::Result<Self> {
        let (meta, classifier): (_, Classifier) =
            config.model_config().load_part(Part::Classifier)?;
        let score_min = config.score_min(&classifier)?;
        Self::from_model(classifier, meta.class_names, score_min)
    }

    fn output_hint(&self) -> usize {
        64
    }

    fn output_len(&mut self, input: &Frame<'_, Embeddings>) -> anyhow::Result<usize> {
        Ok(input.header.count as usize)
    }

    fn process(
        &mut self,
        input: Frame<'_, Embeddings>,
        header: &mut DetectionsHeader,
        output: &mut [Detection],
    ) -> anyhow::Result<()> {
        classify_into(
            &self.classifier,
            &self.class_names,
            self.score_min,
            input.header,
            input.payload,
            header,
            output,
        )?;
        Ok(())
    }
}
