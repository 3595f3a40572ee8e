//! Output files of a stage, written the same way by `depthflow process --out` (offline) and
//! `depthflow up --out` (from the live graph), so the two can be diffed; and the launcher's
//! sink on the last edge.

use anyhow::{Context, anyhow};
use depthflow_contract::{
    Detection, DetectionsHeader, Edge, EdgeHeader, FrameHeader, Qos, SEGMENT_PLANE,
    SEGMENT_STRUCTURE, SegmentsHeader, VectorsHeader, reason_name,
};
use depthflow_runtime::Tap;
use serde_json::json;
use std::cell::Cell;
use std::path::{Path, PathBuf};

/// File stem of a frame: its source name, or its sequence when the source gave none.
pub fn stem_of(f: &FrameHeader) -> String {
    let s = f.stem();
    if s.is_empty() {
        format!("frame_{:06}", f.sequence)
    } else {
        s
    }
}

pub fn write_png16(path: &Path, width: u32, height: u32, data: &[u16]) -> anyhow::Result<()> {
    let img =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(width, height, data.to_vec())
            .ok_or_else(|| {
                anyhow!(
                    "{}: {} values for {width}x{height}",
                    path.display(),
                    data.len()
                )
            })?;
    img.save(path)
        .with_context(|| format!("write {}", path.display()))
}

/// `<stem>_depth.png` (raw, ingest) or `<stem>_clean.png` (preprocess): 16-bit, same unit.
pub fn write_depth(dir: &Path, edge: Edge, h: &FrameHeader, depth: &[u16]) -> anyhow::Result<()> {
    let suffix = if edge == Edge::RawDepth {
        "depth"
    } else {
        "clean"
    };
    write_png16(
        &dir.join(format!("{}_{suffix}.png", stem_of(h))),
        h.width,
        h.height,
        depth,
    )
}

fn frame_json(f: &FrameHeader) -> serde_json::Value {
    let mut j = json!({
        "sequence": f.sequence,
        "stem": stem_of(f),
        "width": f.width,
        "height": f.height,
        "depth_unit_m": f.depth_unit_m,
        "intrinsics": [f.fx, f.fy, f.cx, f.cy],
    });
    // Only sensors have their own clock (a Kinect's 60 MHz counter).
    if f.flags & depthflow_contract::FLAG_DEVICE_STAMP != 0 {
        j["device_stamp"] = f.device_stamp.into();
    }
    j
}

/// The segment table as JSON (labels are `index + 1`).
pub fn segments_json(h: &SegmentsHeader) -> serde_json::Value {
    let rows: Vec<_> = h
        .segments()
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let kind = match s.kind {
                SEGMENT_PLANE => "plane",
                SEGMENT_STRUCTURE => "structure",
                _ => "object",
            };
            json!({
                "label": i + 1,
                "kind": kind,
                "reason": reason_name(s.reason),
                "pixel_count": s.pixel_count,
                "bbox": [s.bbox.x0, s.bbox.y0, s.bbox.x1, s.bbox.y1],
                "centroid": s.centroid,
                "extent": s.extent,
                "plane": s.plane,
                "support": s.support,
                "height_m": s.height_m,
            })
        })
        .collect();
    json!({ "frame": frame_json(&h.frame), "segments": rows })
}

/// `<stem>_labels.png` (16-bit labels), `<stem>_labels_color.png` (the same labels in colour,
/// planes muted, objects bright, for a person to look at) and `<stem>_segments.json`.
pub fn write_segments(dir: &Path, h: &SegmentsHeader, labels: &[u16]) -> anyhow::Result<()> {
    let stem = stem_of(&h.frame);
    write_png16(
        &dir.join(format!("{stem}_labels.png")),
        h.frame.width,
        h.frame.height,
        labels,
    )?;
    let path = dir.join(format!("{stem}_labels_color.png"));
    image::RgbImage::from_raw(
        h.frame.width,
        h.frame.height,
        depthflow_bag::colors::labels_rgb(h, labels),
    )
    .ok_or_else(|| anyhow!("{}: label image size", path.display()))?
    .save(&path)
    .with_context(|| format!("write {}", path.display()))?;
    write_json(
        &dir.join(format!("{stem}_segments.json")),
        &segments_json(h),
    )
}

/// `<stem>_descriptors.json` or `<stem>_embeddings.json`: one vector per object segment.
pub fn write_vectors(
    dir: &Path,
    edge: Edge,
    h: &VectorsHeader,
    data: &[f32],
) -> anyhow::Result<()> {
    let kind = if edge == Edge::Descriptors {
        "descriptors"
    } else {
        "embeddings"
    };
    let dim = h.dim as usize;
    let rows: Vec<_> = h
        .records()
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let v = data.get(i * dim..(i + 1) * dim).unwrap_or(&[]);
            json!({
                "label": r.label,
                "bbox": [r.bbox.x0, r.bbox.y0, r.bbox.x1, r.bbox.y1],
                "centroid": r.centroid,
                "vector": v,
            })
        })
        .collect();
    let layout: Vec<_> = h
        .layout()
        .iter()
        .map(|f| json!({"family": f.family, "start": f.start, "len": f.len}))
        .collect();
    write_json(
        &dir.join(format!("{}_{kind}.json", stem_of(&h.frame))),
        &json!({"frame": frame_json(&h.frame), "dim": dim, "layout": layout, "segments": rows}),
    )
}

pub fn detections_json(h: &DetectionsHeader, d: &[Detection]) -> serde_json::Value {
    let rows: Vec<_> = d
        .iter()
        .map(|x| {
            json!({
                "label": x.label,
                "class": x.class_name(),
                "class_id": x.class_id,
                "score": x.score,
                "margin": x.margin,
                "bbox": [x.bbox.x0, x.bbox.y0, x.bbox.x1, x.bbox.y1],
                "centroid": x.centroid,
                "extent": x.extent,
                "novelty": x.novelty,
                "best_class": x.best_class,
                "raw_score": x.raw_score,
            })
        })
        .collect();
    json!({"frame": frame_json(&h.frame), "detections": rows})
}

/// `<stem>_detections.json`.
pub fn write_detections(dir: &Path, h: &DetectionsHeader, d: &[Detection]) -> anyhow::Result<()> {
    write_json(
        &dir.join(format!("{}_detections.json", stem_of(&h.frame))),
        &detections_json(h, d),
    )
}

fn write_json(path: &Path, v: &serde_json::Value) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(v)? + "\n";
    std::fs::write(path, text).with_context(|| format!("write {}", path.display()))
}

/// One line per frame for the console (demo): the named objects, then how many segments
/// were called unknown (their details are in `echo detections` and the JSON outputs).
pub fn detections_line(h: &DetectionsHeader, d: &[Detection]) -> String {
    let mut s = format!("frame {:>5} {}:", h.frame.sequence, stem_of(&h.frame));
    let unknown = d.iter().filter(|x| x.class_id < 0).count();
    if unknown == d.len() {
        s.push_str(" no objects");
    }
    for x in d.iter().filter(|x| x.class_id >= 0) {
        s.push_str(&format!(
            " [{} {:.2} box ({},{})-({},{}) at ({:.2}, {:.2}, {:.2}) m]",
            x.class_name(),
            x.score,
            x.bbox.x0,
            x.bbox.y0,
            x.bbox.x1,
            x.bbox.y1,
            x.centroid[0],
            x.centroid[1],
            x.centroid[2]
        ));
    }
    if unknown > 0 {
        s.push_str(&format!(" (+{unknown} unknown)"));
    }
    s
}

pub enum SinkEvent {
    /// A valid frame arrived; its frame header (sequence, capture time, hop stamps).
    Frame {
        frame: Box<FrameHeader>,
    },
    Rejected,
}

enum SinkTap {
    Depth(Tap<u16, FrameHeader>),
    Segments(Tap<u16, SegmentsHeader>),
    Vectors(Tap<f32, VectorsHeader>),
    Detections(Tap<Detection, DetectionsHeader>),
}

/// The launcher's subscriber on the last edge: counts frames, measures end-to-end latency,
/// writes `--out` files and prints detections.
pub struct Sink {
    edge: Edge,
    tap: SinkTap,
    out: Option<PathBuf>,
    print: bool,
    frames: Cell<u64>,
    rejected: Cell<u64>,
    dropped: Cell<u64>,
    highest: Cell<Option<u64>>,
    qos: Qos,
}

impl Sink {
    pub fn open(
        node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        prefix: &str,
        edge: Edge,
        qos: Qos,
        out: Option<PathBuf>,
        print: bool,
    ) -> anyhow::Result<Sink> {
        if let Some(d) = &out {
            std::fs::create_dir_all(d).with_context(|| format!("create {}", d.display()))?;
        }
        let n = 8;
        let tap = match edge {
            Edge::RawDepth | Edge::CleanDepth => {
                SinkTap::Depth(Tap::open(node, prefix, edge, qos, n)?)
            }
            Edge::Segments => SinkTap::Segments(Tap::open(node, prefix, edge, qos, n)?),
            Edge::Descriptors | Edge::Embeddings => {
                SinkTap::Vectors(Tap::open(node, prefix, edge, qos, n)?)
            }
            Edge::Detections => SinkTap::Detections(Tap::open(node, prefix, edge, qos, n)?),
            other => return Err(anyhow!("{} is not a stage output", other.name())),
        };
        Ok(Sink {
            edge,
            tap,
            out,
            print,
            frames: Cell::new(0),
            rejected: Cell::new(0),
            dropped: Cell::new(0),
            highest: Cell::new(None),
            qos,
        })
    }

    pub fn listener(&self) -> &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service> {
        match &self.tap {
            SinkTap::Depth(t) => &t.listener,
            SinkTap::Segments(t) => &t.listener,
            SinkTap::Vectors(t) => &t.listener,
            SinkTap::Detections(t) => &t.listener,
        }
    }

    pub fn frames(&self) -> u64 {
        self.frames.get()
    }
    pub fn rejected(&self) -> u64 {
        self.rejected.get()
    }
    pub fn dropped(&self) -> u64 {
        self.dropped.get()
    }

    /// Takes one sample off the last edge, if any.
    pub fn poll(&self) -> anyhow::Result<Option<SinkEvent>> {
        let out = self.out.clone();
        let edge = self.edge;
        let print = self.print;
        let frame = match &self.tap {
            SinkTap::Depth(t) => take(t, |h, p| match &out {
                Some(d) => write_depth(d, edge, h, p),
                None => Ok(()),
            })?,
            SinkTap::Segments(t) => take(t, |h, p| match &out {
                Some(d) => write_segments(d, h, p),
                None => Ok(()),
            })?,
            SinkTap::Vectors(t) => take(t, |h, p| match &out {
                Some(d) => write_vectors(d, edge, h, p),
                None => Ok(()),
            })?,
            SinkTap::Detections(t) => take(t, |h, p| {
                if print {
                    println!("{}", detections_line(h, p));
                }
                match &out {
                    Some(d) => write_detections(d, h, p),
                    None => Ok(()),
                }
            })?,
        };
        Ok(match frame {
            None => None,
            Some(Err(e)) => {
                tracing::warn!("rejected at the sink: {e}");
                self.rejected.set(self.rejected.get() + 1);
                Some(SinkEvent::Rejected)
            }
            Some(Ok(f)) => {
                self.frames.set(self.frames.get() + 1);
                if self.qos == Qos::Latest {
                    match self.highest.get() {
                        Some(h) if f.sequence > h => {
                            self.dropped.set(self.dropped.get() + f.sequence - h - 1);
                            self.highest.set(Some(f.sequence));
                        }
                        Some(_) => self.dropped.set(self.dropped.get().saturating_sub(1)),
                        None => self.highest.set(Some(f.sequence)),
                    }
                }
                Some(SinkEvent::Frame { frame: Box::new(f) })
            }
        })
    }
}

fn take<T, H>(
    tap: &Tap<T, H>,
    mut write: impl FnMut(&H, &[T]) -> anyhow::Result<()>,
) -> anyhow::Result<Option<Result<FrameHeader, String>>>
where
    T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static,
    H: EdgeHeader + Default,
{
    Ok(match tap.receive()? {
        None => None,
        Some(Err(e)) => Some(Err(e)),
        Some(Ok(sample)) => {
            let h = sample.user_header();
            write(h, sample.payload())?;
            Some(Ok(*h.frame()))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use depthflow_contract::{Intrinsics, SEGMENT_OBJECT, SegmentRecord};

    #[test]
    fn label_images_are_written_in_16_bits_and_in_colour() {
        let dir = std::env::temp_dir().join(format!("df_labels_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut h = SegmentsHeader::default();
        h.frame.width = 3;
        h.frame.height = 1;
        h.frame.set_intrinsics(Intrinsics::WASHINGTON);
        h.frame.set_stem("f");
        h.set_segments(&[
            SegmentRecord {
                kind: SEGMENT_PLANE,
                ..Default::default()
            },
            SegmentRecord {
                kind: SEGMENT_OBJECT,
                ..Default::default()
            },
        ]);
        write_segments(&dir, &h, &[0, 1, 2]).unwrap();
        let grey = image::open(dir.join("f_labels.png")).unwrap().into_luma16();
        assert_eq!(grey.as_raw(), &vec![0, 1, 2]);
        let rgb = image::open(dir.join("f_labels_color.png"))
            .unwrap()
            .into_rgb8();
        let px: Vec<[u8; 3]> = rgb.pixels().map(|p| p.0).collect();
        assert_eq!(px[0], [0, 0, 0]);
        assert_eq!(px[1], depthflow_bag::colors::label_rgb(1, true));
        assert_eq!(px[2], depthflow_bag::colors::label_rgb(2, false));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
