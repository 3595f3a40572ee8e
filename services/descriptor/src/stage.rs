//! The descriptor stage's per-frame step, shared by the live process and the offline
//! commands.

use crate::{Extractor, describe_segments};
use depthflow_contract::{FrameHeader, SEGMENT_OBJECT, SegmentRecord, SegmentRef};

/// Object segments whose 3-D box is longer than this on any side are scene structure (wall
/// pieces, table edges, chairs), not the hand-sized objects of the Washington categories
/// (the largest, a cereal box, is about 0.3 m): they are not described or classified.
pub const MAX_OBJECT_EXTENT_M: f32 = 0.6;

/// Descriptors of every object segment of a frame: the segment references and the vectors
/// (row-major, `model.dim()` each). A segment whose descriptor fails (too small, no valid
/// depth) is left out and logged.
pub fn describe_frame(
    ex: &Extractor,
    frame: &FrameHeader,
    depth: &[u16],
    labels: &[u16],
    segments: &[SegmentRecord],
) -> (Vec<SegmentRef>, Vec<f32>) {
    let dim = ex.model().dim();
    // Planes and oversized segments are turned into planes for the descriptor's purposes
    // (skipped); labels keep their numbers.
    let candidates: Vec<SegmentRecord> = segments
        .iter()
        .map(|s| {
            let big = s.extent.iter().any(|&e| e > MAX_OBJECT_EXTENT_M);
            let mut s = *s;
            if s.kind == SEGMENT_OBJECT && big {
                s.kind = depthflow_contract::SEGMENT_PLANE;
            }
            s
        })
        .collect();
    let segments = &candidates[..];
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
