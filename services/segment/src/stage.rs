//! The segment stage's per-frame step, shared by the live process and the offline commands
//! so both produce the same bytes.

use crate::{SegmentError, Segmenter};
use depthflow_contract::{FrameHeader, SegmentsHeader};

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
