//! The classify stage's per-frame step, shared by the live process and the offline commands.

use crate::{Classifier, ClassifyError};
use depthflow_contract::{Detection, DetectionsHeader, StageId, VectorsHeader};
use depthflow_model::{Part, StageModelConfig};
use depthflow_runtime::Stage;
use depthflow_runtime::port::{Detections, Embeddings, Frame};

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
/// `count` detections) and sets `out.count`. A segment unlike everything the model was trained
/// on (novelty above [`NOVEL_ABOVE`]) is called unknown (class -1) but keeps its best score:
/// a classifier scores every input against the known classes only, and table legs, cables
/// or a laptop's screen would otherwise be named whatever class they are least unlike.
pub fn classify_into(
    classifier: &Classifier,
    class_names: &[String],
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
        let p = classifier.predict(x)?;
        *d = Detection {
            label: r.label,
            class_id: decide(p.class, r.novelty),
            score: p.score,
            margin: p.margin,
            bbox: r.bbox,
            centroid: r.centroid,
            extent: r.extent,
            novelty: r.novelty,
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
}

impl ClassifyStage {
    /// The stage for a model's classifier and class names (the model file's, or a model in
    /// memory), checked against each other.
    pub fn from_model(classifier: Classifier, class_names: Vec<String>) -> anyhow::Result<Self> {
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
        Ok(ClassifyStage {
            classifier,
            class_names,
        })
    }
}

impl Stage for ClassifyStage {
    const ID: StageId = StageId::Classify;
    type Config = StageModelConfig;
    type Input = Embeddings;
    type Output = Detections;

    fn new(config: StageModelConfig) -> anyhow::Result<Self> {
        let (meta, classifier): (_, Classifier) = config.load_part(Part::Classifier)?;
        Self::from_model(classifier, meta.class_names)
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
            input.header,
            input.payload,
            header,
            output,
        )?;
        Ok(())
    }
}
