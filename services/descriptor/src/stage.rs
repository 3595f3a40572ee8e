//! The descriptor stage's per-frame step, shared by the live process and the offline
//! commands.

use crate::{Extractor, describe_segments};
use depthflow_contract::{FrameHeader, SegmentRecord, SegmentRef};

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
