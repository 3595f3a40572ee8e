//! The descriptor stage's per-frame step, shared by the live process and the offline
//! commands.

use crate::{DescriptorModel, Extractor, describe_segments};
use depthflow_contract::{FrameHeader, SegmentRecord, SegmentRef, StageId, VectorsHeader};
use depthflow_model::{Part, StageModelConfig};
use depthflow_runtime::port::{CleanDepth, Descriptors, Segments};
use depthflow_runtime::{InputFrames, Joined, Stage};

/// Descriptors of every object segment of a frame: the segment references and the vectors
/// (row-major, `model.dim()` each). Planes and structure (what the segment stage's support
/// test set aside, and segments larger than an object) are not described. A segment whose
/// descriptor fails (too small, no valid depth) is left out and logged.
pub fn describe_frame(
    ex: &Extractor,
    frame: &FrameHeader,
    depth: &[u16],
    labels: &[u16],
    segments: &[SegmentRecord],
) -> (Vec<SegmentRef>, Vec<f32>) {
    let dim = ex.model().dim();
    let mut refs = Vec::new();
    let mut data = Vec::with_capacity(segments.len() * dim);
    for (r, v) in describe_segments(ex, frame, depth, labels, segments) {
        match v {
            Ok(v) if v.len() == dim => {
                refs.push(r);
                data.extend_from_slice(&v);
            }
            Ok(v) => tracing::warn!(
                stem = %frame.stem(),
                label = r.label,
                "descriptor has {} values, expected {dim}",
                v.len()
            ),
            Err(e) => {
                tracing::debug!(stem = %frame.stem(), label = r.label, "segment left out: {e}")
            }
        }
    }
    (refs, data)
}

/// The descriptor stage: segments joined with their clean depth by frame sequence (the
/// runtime's [`depthflow_runtime::Join`]: a partner more than three frames late is copied
/// out of shared memory, so the join never stops taking either input, and one lost upstream
/// is dropped after 32 newer pairs), one depth-kernel-descriptor vector per object segment
/// out. The same value runs in the stage
/// process and in the offline commands.
pub struct DescriptorStage {
    extractor: Extractor,
    /// The frame described in [`Stage::output_len`] (its size is known only then), copied
    /// into the output by [`Stage::process`].
    described: Option<(Vec<SegmentRef>, Vec<f32>)>,
}

impl DescriptorStage {
    /// The stage for a model's descriptor part (the model file's, or one in memory).
    pub fn from_model(model: DescriptorModel) -> anyhow::Result<Self> {
        Ok(DescriptorStage {
            extractor: Extractor::new(model)?,
            described: None,
        })
    }

    pub fn extractor(&self) -> &Extractor {
        &self.extractor
    }
}

impl Stage for DescriptorStage {
    const ID: StageId = StageId::Descriptor;
    type Config = StageModelConfig;
    type Input = Joined<Segments, CleanDepth>;
    type Output = Descriptors;

    fn new(config: StageModelConfig) -> anyhow::Result<Self> {
        let (_, model): (_, DescriptorModel) = config.load_part(Part::Descriptor)?;
        Self::from_model(model)
    }

    fn output_hint(&self) -> usize {
        64 * self.extractor.model().dim()
    }

    fn output_len(&mut self, input: &InputFrames<'_, Self>) -> anyhow::Result<usize> {
        let (segments, depth) = input;
        let sh = segments.header;
        sh.validate_labels(segments.payload)?;
        if depth.frame().pixel_count() != sh.frame.pixel_count() {
            anyhow::bail!(
                "depth ({}x{}) and labels ({}x{}) differ in size",
                depth.frame().width,
                depth.frame().height,
                sh.frame.width,
                sh.frame.height
            );
        }
        let (refs, vectors) = describe_frame(
            &self.extractor,
            depth.frame(),
            depth.payload,
            segments.payload,
            sh.segments(),
        );
        let n = vectors.len();
        self.described = Some((refs, vectors));
        Ok(n)
    }

    fn process(
        &mut self,
        _input: InputFrames<'_, Self>,
        header: &mut VectorsHeader,
        output: &mut [f32],
    ) -> anyhow::Result<()> {
        let (refs, vectors) = self
            .described
            .take()
            .ok_or_else(|| anyhow::anyhow!("no frame described"))?;
        let model = self.extractor.model();
        header.set_records(&refs, model.dim(), &model.layout());
        output.copy_from_slice(&vectors);
        Ok(())
    }
}
