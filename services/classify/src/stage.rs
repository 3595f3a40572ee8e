//! The classify stage's per-frame step, shared by the live process and the offline commands.

use crate::{Classifier, ClassifyError};
use depthflow_contract::{Detection, DetectionsHeader, VectorsHeader};

/// Classifies every embedding row of `data` into `dets` (a loaned sample in the live stage:
/// `count` detections) and sets `out.count`.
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
            class_id: p.class,
            score: p.score,
            margin: p.margin,
            bbox: r.bbox,
            centroid: r.centroid,
            extent: r.extent,
            ..Default::default()
        };
        let name = usize::try_from(p.class)
            .ok()
            .and_then(|c| class_names.get(c))
            .map(String::as_str)
            .unwrap_or("unknown");
        d.set_class_name(name);
    }
    out.count = input.count.min(dets.len() as u32);
    Ok(())
}
