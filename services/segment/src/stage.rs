//! The segment stage's per-frame step, shared by the live process and the offline commands
//! so both produce the same bytes.

use crate::{SegmentConfig, SegmentError, Segmenter};
use depthflow_contract::{FrameHeader, SegmentsHeader, StageId};
use depthflow_runtime::port::{CleanDepth, Frame, Segments};

/// Segments `depth` into `labels` (a loaned sample in the live stage) and fills the table of
/// `out` (whose frame header the caller has set).
pub fn segment_into(
    segmenter: &mut Segmenter,
    frame: &FrameHeader,
    depth: &[u16],
    out: &mut SegmentsHeader,
    labels: &mut [u16],
) -> Result<(), SegmentError> {
    let rows = segmenter.segment(frame, depth, labels)?;
    out.set_segments(&rows);
    Ok(())
}

/// The segment stage: clean depth in, label image and segment table out. The same value runs
/// in the stage process and in the offline commands.
pub struct SegmentStage {
    segmenter: Segmenter,
}

impl SegmentStage {
    pub fn segmenter(&self) -> &Segmenter {
        &self.segmenter
    }
}

impl depthflow_runtime::Stage for SegmentStage {
    const ID: StageId = StageId::Segment;
    type Config = SegmentConfig;
    type Input = CleanDepth;
    type Output = Segments;

    fn new(config: SegmentConfig) -> anyhow::Result<Self> {
        config.validate()?;
        Ok(SegmentStage {
            segmenter: Segmenter::new(config),
        })
    }

    fn output_len(&mut self, input: &Frame<'_, CleanDepth>) -> anyhow::Result<usize> {
        Ok(input.frame().pixel_count())
    }

    fn process(
        &mut self,
        input: Frame<'_, CleanDepth>,
        header: &mut SegmentsHeader,
        output: &mut [u16],
    ) -> anyhow::Result<()> {
        segment_into(
            &mut self.segmenter,
            input.frame(),
            input.payload,
            header,
            output,
        )?;
        Ok(())
    }
}
