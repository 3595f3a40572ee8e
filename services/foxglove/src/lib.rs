//! What the Foxglove node shows, as plain data (the node itself, `depthflow-foxglove`, is built
//! with the `foxglove` feature and turns these into Foxglove's messages):
//!
//! | topic | schema | from |
//! |---|---|---|
//! | `/depthflow/depth` | `foxglove.RawImage`, `16UC1` millimetres | `raw_depth` |
//! | `/depthflow/labels` | `foxglove.RawImage`, `rgb8` (planes muted, objects bright) | `segments` |
//! | `/depthflow/depth/annotations` | `foxglove.ImageAnnotations`: a box and `class score` per detection | `detections` |
//! | `/depthflow/latency` | `depthflow.Latency` (JSON): each frame's queueing and processing per stage, end to end | `detections` |
//! | `/depthflow/stats` | `depthflow.StageStats` (JSON): each stage replica's counters and latency percentiles, once a second | `stats` |

use depthflow_contract::{Detection, DetectionsHeader, FrameHeader, StageId, StageStats};
use serde_json::{Value, json};

pub const DEPTH_TOPIC: &str = "/depthflow/depth";
pub const LABELS_TOPIC: &str = "/depthflow/labels";
pub const ANNOTATIONS_TOPIC: &str = "/depthflow/depth/annotations";
pub const LATENCY_TOPIC: &str = "/depthflow/latency";
pub const STATS_TOPIC: &str = "/depthflow/stats";
pub const FRAME_ID: &str = "camera_depth_optical_frame";

/// Depth as little-endian `16UC1` millimetres, the unit ROS and Foxglove expect (REP 118); a
/// count beyond 65,535 mm is 0, no reading.
pub fn depth_mm_le(h: &FrameHeader, depth: &[u16]) -> Vec<u8> {
    let unit_mm = h.depth_unit_m * 1000.0;
    let mut out = Vec::with_capacity(depth.len() * 2);
    if unit_mm == 1.0 {
        for &d in depth {
            out.extend_from_slice(&d.to_le_bytes());
        }
    } else {
        for &d in depth {
            let mm = (d as f64 * unit_mm).round();
            let v = if mm <= 65_535.0 { mm as u16 } else { 0 };
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// One box to draw: pixel corners (end exclusive), its text and its colour (0..1).
#[derive(Debug, Clone, PartialEq)]
pub struct BoxAnnotation {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
    pub text: String,
    pub rgb: [f64; 3],
    /// Text position (bottom left): above the box, or just inside it at the image's top.
    pub text_x: f64,
    pub text_y: f64,
}

/// The detections as boxes: named ones in their class's colour, `unknown` ones grey.
pub fn boxes(dets: &[Detection]) -> Vec<BoxAnnotation> {
    dets.iter()
        .map(|d| {
            let named = d.class_id >= 0;
            let name = if named {
                d.class_name()
            } else {
                "unknown".to_string()
            };
            let (x0, y0) = (d.bbox.x0 as f64, d.bbox.y0 as f64);
            BoxAnnotation {
                x0,
                y0,
                x1: d.bbox.x1 as f64,
                y1: d.bbox.y1 as f64,
                text: format!("{name} {:.2}", d.score),
                rgb: if named {
                    depthflow_bag::colors::class_rgb(&name)
                } else {
                    [0.55, 0.55, 0.55]
                },
                text_x: x0,
                text_y: if y0 >= 14.0 { y0 - 2.0 } else { y0 + 12.0 },
            }
        })
        .collect()
}

fn ms(ns: u64) -> f64 {
    (ns as f64 / 1e6 * 1000.0).round() / 1000.0
}

/// A frame's latency, stage by stage, from its hop stamps (all on the graph's host clock):
/// `{"sequence", "end_to_end_ms", "stages": {"segment": {"queue_ms", "proc_ms"}, ...}}`, so a
/// Foxglove Plot panel can follow `/depthflow/latency.stages.segment.proc_ms`.
pub fn latency_json(h: &DetectionsHeader, now_mono_ns: u64) -> Value {
    let f = &h.frame;
    let mut stages = serde_json::Map::new();
    let mut prev: Option<u64> = None;
    for hop in f.hops() {
        let name = StageId::from_u16(hop.stage)
            .map(|s| s.name())
            .unwrap_or("external");
        let queue = prev.map(|p| hop.received_ns.saturating_sub(p)).unwrap_or(0);
        stages.insert(
            name.to_string(),
            json!({"queue_ms": ms(queue), "proc_ms": ms(hop.sent_ns.saturating_sub(hop.received_ns))}),
        );
        prev = Some(hop.sent_ns);
    }
    let last = f.last_sent_ns().unwrap_or(f.capture_mono_ns);
    json!({
        "sequence": f.sequence,
        "stem": f.stem(),
        "end_to_end_ms": ms(last.saturating_sub(f.capture_mono_ns)),
        "age_ms": ms(now_mono_ns.saturating_sub(f.capture_mono_ns)),
        "detections": h.count,
        "stages": stages,
    })
}

pub fn latency_schema() -> Value {
    let hop = json!({"type": "object", "properties": {
        "queue_ms": {"type": "number"}, "proc_ms": {"type": "number"}}});
    json!({
        "title": "depthflow.Latency",
        "description": "One frame's latency through the graph: per stage queueing and processing, capture to the last stage's output",
        "type": "object",
        "properties": {
            "sequence": {"type": "integer"},
            "stem": {"type": "string"},
            "end_to_end_ms": {"type": "number"},
            "age_ms": {"type": "number"},
            "detections": {"type": "integer"},
            "stages": {"type": "object", "additionalProperties": hop}
        }
    })
}

/// One stage replica's stats sample.
pub fn stats_json(s: &StageStats) -> Value {
    json!({
        "name": s.name(),
        "replica": s.replica,
        "pid": s.pid,
        "state": s.state,
        "frames_in": s.frames_in,
        "frames_out": s.frames_out,
        "dropped": s.dropped,
        "rejected": s.rejected,
        "processing_ms": {"p50": ms(s.processing.p50_ns), "p99": ms(s.processing.p99_ns)},
        "queueing_ms": {"p99": ms(s.queueing.p99_ns)},
        "end_to_end_ms": {"p50": ms(s.end_to_end.p50_ns), "p99": ms(s.end_to_end.p99_ns)},
        "cpu_s": s.cpu_ns as f64 / 1e9,
        "rss_mb": s.rss_bytes as f64 / 1e6,
    })
}

pub fn stats_schema() -> Value {
    let p = json!({"type": "object", "properties": {"p50": {"type": "number"}, "p99": {"type": "number"}}});
    json!({
        "title": "depthflow.StageStats",
        "description": "One stage replica's counters and latency percentiles (its whole run)",
        "type": "object",
        "properties": {
            "name": {"type": "string"}, "replica": {"type": "integer"}, "pid": {"type": "integer"},
            "state": {"type": "integer"},
            "frames_in": {"type": "integer"}, "frames_out": {"type": "integer"},
            "dropped": {"type": "integer"}, "rejected": {"type": "integer"},
            "processing_ms": p, "queueing_ms": p, "end_to_end_ms": p,
            "cpu_s": {"type": "number"}, "rss_mb": {"type": "number"}
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use depthflow_contract::{HopStamp, Intrinsics, PixelBox};

    #[test]
    fn depth_in_millimetres() {
        let mut h = FrameHeader {
            width: 3,
            height: 1,
            depth_unit_m: 0.0002,
            ..Default::default()
        };
        h.set_intrinsics(Intrinsics::TUM_FR1);
        let b = depth_mm_le(&h, &[5000, 5003, 0]);
        assert_eq!(b, [232, 3, 233, 3, 0, 0]); // 1000, 1001 (1000.6), 0
        h.depth_unit_m = 0.001;
        assert_eq!(depth_mm_le(&h, &[258]), [2, 1]);
    }

    #[test]
    fn boxes_and_latency() {
        let mut d = Detection {
            class_id: 1,
            score: 0.875,
            bbox: PixelBox {
                x0: 10,
                y0: 40,
                x1: 50,
                y1: 90,
            },
            ..Default::default()
        };
        d.set_class_name("soda_can");
        let unknown = Detection {
            bbox: PixelBox {
                x0: 0,
                y0: 5,
                x1: 4,
                y1: 9,
            },
            ..Default::default()
        };
        let b = boxes(&[d, unknown]);
        assert_eq!(b[0].text, "soda_can 0.88");
        assert_eq!((b[0].x1, b[0].y1, b[0].text_y), (50.0, 90.0, 38.0));
        assert_eq!(b[1].text, "unknown 0.00");
        assert_eq!(b[1].text_y, 17.0);

        let mut h = DetectionsHeader::default();
        h.frame.capture_mono_ns = 1_000_000;
        h.frame.push_hop(HopStamp {
            stage: StageId::Ingest as u16,
            received_ns: 1_000_000,
            sent_ns: 2_000_000,
            ..Default::default()
        });
        h.frame.push_hop(HopStamp {
            stage: StageId::Segment as u16,
            received_ns: 2_500_000,
            sent_ns: 14_500_000,
            ..Default::default()
        });
        let j = latency_json(&h, 20_000_000);
        assert_eq!(j["end_to_end_ms"], 13.5);
        assert_eq!(j["age_ms"], 19.0);
        assert_eq!(j["stages"]["segment"]["queue_ms"], 0.5);
        assert_eq!(j["stages"]["segment"]["proc_ms"], 12.0);
    }
}
