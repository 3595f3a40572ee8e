use crate::msgs::{self, Header, Image, Time};
use crate::{ANNOTATIONS_SCHEMA_NAME, BagError, DETECTIONS_SCHEMA_NAME, DetectionRecord};
use depthflow_contract::Intrinsics;
use mcap::records::MessageHeader;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

struct ChannelState {
    id: u16,
    schema: &'static str,
    next_sequence: u32,
}

/// Records depthflow output to an MCAP file (`ros2` profile, zstd chunks).
pub struct BagWriter {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    schemas: BTreeMap<&'static str, u16>,
    channels: BTreeMap<String, ChannelState>,
    last_depth_topic: Option<String>,
}

impl BagWriter {
    pub fn create(path: &Path) -> Result<Self, BagError> {
        let file = File::create(path).map_err(|source| BagError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("depthflow-bag/", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| mcap_err(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            last_depth_topic: None,
        })
    }

    /// `sensor_msgs/msg/Image`, `16UC1` millimetres (see the crate doc for the unit conversion
    /// when `depth_unit_m` is not 0.001), `step = 2 * width`, little-endian.
    #[allow(clippy::too_many_arguments)]
    pub fn write_depth(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        width: u32,
        height: u32,
        depth_unit_m: f64,
        depth: &[u16],
    ) -> Result<(), BagError> {
        let msg = msgs::depth_image(stamp_ns, frame_id, (width, height), depth_unit_m, depth)
            .map_err(|r| self.input(topic, r))?;
        self.write_image_msg(topic, stamp_ns, msg)?;
        self.last_depth_topic = Some(topic.to_string());
        Ok(())
    }

    /// `sensor_msgs/msg/CameraInfo`: K and P from the pinhole intrinsics, R identity,
    /// `plumb_bob` with zero distortion (depthflow works on rectified depth).
    pub fn write_camera_info(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        width: u32,
        height: u32,
        k: Intrinsics,
    ) -> Result<(), BagError> {
        let msg = msgs::camera_info(stamp_ns, frame_id, (width, height), k)
            .map_err(|r| self.input(topic, r))?;
        let data = msgs::encode(&msg, 512).map_err(|r| self.input(topic, r))?;
        let ch = self.channel(topic, msgs::CAMERA_INFO_TYPE, "ros2msg", "cdr")?;
        self.write_message(ch, stamp_ns, &data)
    }

    /// The label image (`0` = no segment, `i + 1` = segment `i`) as `sensor_msgs/msg/Image`
    /// `mono16` (see the crate doc for why not `16UC1`).
    pub fn write_labels(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        width: u32,
        height: u32,
        labels: &[u16],
    ) -> Result<(), BagError> {
        msgs::check_image_size(width, height, labels.len()).map_err(|r| self.input(topic, r))?;
        let data = msgs::le_bytes(labels.iter().copied());
        self.write_image(topic, stamp_ns, frame_id, width, height, "mono16", data)
    }

    /// `depthflow.Detections` JSON on `topic`, plus `foxglove.ImageAnnotations` on
    /// `<depth topic>/annotations` (see the crate doc).
    pub fn write_detections(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        dets: &[DetectionRecord],
    ) -> Result<(), BagError> {
        let stamp = self.header(topic, stamp_ns, frame_id)?.stamp;
        let ts = json!({ "sec": stamp.sec, "nsec": stamp.nanosec });
        for (i, d) in dets.iter().enumerate() {
            let finite = d.score.is_finite() && d.centroid.iter().all(|v| v.is_finite());
            if !finite || d.bbox.x0 > d.bbox.x1 || d.bbox.y0 > d.bbox.y1 {
                return Err(self.input(topic, format!("detection {i} is malformed: {d:?}")));
            }
        }
        let msg = json!({ "timestamp": ts, "frame_id": frame_id, "detections": dets });
        let ch = self.channel(topic, DETECTIONS_SCHEMA_NAME, "jsonschema", "json")?;
        self.write_message(ch, stamp_ns, msg.to_string().as_bytes())?;

        let ann_topic = format!(
            "{}/annotations",
            self.last_depth_topic.as_deref().unwrap_or(topic)
        );
        let ann = annotations(&ts, dets);
        let ch = self.channel(&ann_topic, ANNOTATIONS_SCHEMA_NAME, "jsonschema", "json")?;
        self.write_message(ch, stamp_ns, ann.to_string().as_bytes())
    }

    /// Writes the summary (indexes, statistics) and flushes the file. Without it the file is
    /// still readable by a linear reader but has no index.
    pub fn finish(mut self) -> Result<(), BagError> {
        let Some(mut writer) = self.writer.take() else {
            return Ok(());
        };
        writer.finish().map_err(|e| mcap_err(&self.path, e))?;
        let mut inner = writer.into_inner();
        inner.flush().map_err(|source| BagError::Io {
            path: self.path.clone(),
            source,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn write_image(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        frame_id: &str,
        width: u32,
        height: u32,
        encoding: &str,
        data: Vec<u8>,
    ) -> Result<(), BagError> {
        let msg = Image {
            header: self.header(topic, stamp_ns, frame_id)?,
            height,
            width,
            encoding: encoding.into(),
            is_bigendian: 0,
            step: width * 2,
            data,
        };
        self.write_image_msg(topic, stamp_ns, msg)
    }

    fn write_image_msg(&mut self, topic: &str, stamp_ns: u64, msg: Image) -> Result<(), BagError> {
        let bytes = msgs::encode(&msg, msg.data.len() + 128).map_err(|r| self.input(topic, r))?;
        let ch = self.channel(topic, msgs::IMAGE_TYPE, "ros2msg", "cdr")?;
        self.write_message(ch, stamp_ns, &bytes)
    }

    fn header(&self, topic: &str, stamp_ns: u64, frame_id: &str) -> Result<Header, BagError> {
        Ok(Header {
            stamp: Time::from_ns(stamp_ns).map_err(|r| self.input(topic, r))?,
            frame_id: frame_id.into(),
        })
    }

    /// The channel of `topic`, created (with its schema) on first use. A topic keeps one schema.
    fn channel(
        &mut self,
        topic: &str,
        schema: &'static str,
        schema_encoding: &str,
        message_encoding: &str,
    ) -> Result<u16, BagError> {
        if let Some(ch) = self.channels.get(topic) {
            if ch.schema != schema {
                return Err(self.input(
                    topic,
                    format!("topic already carries {}, not {schema}", ch.schema),
                ));
            }
            return Ok(ch.id);
        }
        let path = self.path.clone();
        let writer = self.writer.as_mut().ok_or_else(|| BagError::Mcap {
            path: path.clone(),
            reason: "writer already finished".into(),
        })?;
        let schema_id = match self.schemas.get(schema) {
            Some(&id) => id,
            None => {
                let text = schema_text(schema);
                let id = writer
                    .add_schema(schema, schema_encoding, text.as_bytes())
                    .map_err(|e| mcap_err(&path, e))?;
                self.schemas.insert(schema, id);
                id
            }
        };
        let id = writer
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(|e| mcap_err(&path, e))?;
        self.channels.insert(
            topic.to_string(),
            ChannelState {
                id,
                schema,
                next_sequence: 0,
            },
        );
        Ok(id)
    }

    fn write_message(&mut self, channel: u16, stamp_ns: u64, data: &[u8]) -> Result<(), BagError> {
        let sequence = match self.channels.values_mut().find(|c| c.id == channel) {
            Some(c) => {
                c.next_sequence = c.next_sequence.wrapping_add(1);
                c.next_sequence - 1
            }
            None => 0,
        };
        let header = MessageHeader {
            channel_id: channel,
            sequence,
            log_time: stamp_ns,
            publish_time: stamp_ns,
        };
        let path = &self.path;
        let writer = self.writer.as_mut().ok_or_else(|| BagError::Mcap {
            path: path.clone(),
            reason: "writer already finished".into(),
        })?;
        writer
            .write_to_known_channel(&header, data)
            .map_err(|e| mcap_err(path, e))
    }

    fn input(&self, topic: &str, reason: String) -> BagError {
        BagError::Input {
            path: self.path.clone(),
            topic: topic.into(),
            reason,
        }
    }
}

fn mcap_err(path: &Path, e: mcap::McapError) -> BagError {
    BagError::Mcap {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

fn schema_text(schema: &str) -> String {
    match schema {
        msgs::IMAGE_TYPE => msgs::image_schema(),
        msgs::CAMERA_INFO_TYPE => msgs::camera_info_schema(),
        DETECTIONS_SCHEMA_NAME => detections_json_schema().to_string(),
        _ => annotations_json_schema().to_string(),
    }
}

fn class_color(name: &str) -> Value {
    let [r, g, b] = crate::colors::class_rgb(name);
    json!({ "r": r, "g": g, "b": b, "a": 1.0 })
}

fn annotations(ts: &Value, dets: &[DetectionRecord]) -> Value {
    let mut points = Vec::with_capacity(dets.len());
    let mut texts = Vec::with_capacity(dets.len());
    for d in dets {
        let color = class_color(&d.class_name);
        let (x0, y0, x1, y1) = (
            d.bbox.x0 as f64,
            d.bbox.y0 as f64,
            d.bbox.x1 as f64,
            d.bbox.y1 as f64,
        );
        points.push(json!({
            "timestamp": ts,
            "type": 2, // LINE_LOOP
            "points": [
                { "x": x0, "y": y0 }, { "x": x1, "y": y0 },
                { "x": x1, "y": y1 }, { "x": x0, "y": y1 }
            ],
            "outline_color": color,
            "outline_colors": [],
            "fill_color": { "r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0 },
            "thickness": 2.0,
            "metadata": []
        }));
        texts.push(json!({
            "timestamp": ts,
            // Bottom-left of the text, just above the box (inside it at the top edge).
            "position": { "x": x0, "y": if y0 >= 14.0 { y0 - 2.0 } else { y0 + 12.0 } },
            "text": format!("{} {:.2}", d.class_name, d.score),
            "font_size": 12.0,
            "text_color": { "r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0 },
            "background_color": color,
            "metadata": []
        }));
    }
    json!({ "circles": [], "points": points, "texts": texts })
}

fn time_schema() -> Value {
    json!({
        "type": "object", "title": "time",
        "properties": {
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        }
    })
}

fn detections_json_schema() -> Value {
    let uint = json!({ "type": "integer", "minimum": 0 });
    json!({
        "title": DETECTIONS_SCHEMA_NAME,
        "description": "Named objects of one depth frame (depthflow classify stage)",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "frame_id": { "type": "string" },
            "detections": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "class_name": { "type": "string" },
                        "score": { "type": "number" },
                        "bbox": {
                            "type": "object",
                            "description": "Pixels, end exclusive",
                            "properties": { "x0": uint, "y0": uint, "x1": uint, "y1": uint },
                            "required": ["x0", "y0", "x1", "y1"]
                        },
                        "centroid": {
                            "type": "array", "items": { "type": "number" },
                            "minItems": 3, "maxItems": 3,
                            "description": "Metres, camera optical frame (x right, y down, z forward)"
                        }
                    },
                    "required": ["class_name", "score", "bbox", "centroid"]
                }
            }
        },
        "required": ["timestamp", "frame_id", "detections"]
    })
}

/// The subset of Foxglove's published `foxglove.ImageAnnotations` JSON Schema that we write
/// (same field names and types; descriptions shortened).
fn annotations_json_schema() -> Value {
    let color = json!({
        "title": "foxglove.Color", "type": "object",
        "properties": {
            "r": { "type": "number" }, "g": { "type": "number" },
            "b": { "type": "number" }, "a": { "type": "number" }
        },
        "required": ["r", "g", "b", "a"]
    });
    let point = json!({
        "title": "foxglove.Point2", "type": "object",
        "properties": { "x": { "type": "number" }, "y": { "type": "number" } },
        "required": ["x", "y"]
    });
    let kv = json!({
        "type": "array",
        "items": {
            "title": "foxglove.KeyValuePair", "type": "object",
            "properties": { "key": { "type": "string" }, "value": { "type": "string" } },
            "required": ["key", "value"]
        }
    });
    json!({
        "title": ANNOTATIONS_SCHEMA_NAME,
        "description": "Array of annotations for a 2D image",
        "type": "object",
        "properties": {
            "circles": {
                "type": "array",
                "items": {
                    "title": "foxglove.CircleAnnotation", "type": "object",
                    "properties": {
                        "timestamp": time_schema(), "position": point,
                        "diameter": { "type": "number" }, "thickness": { "type": "number" },
                        "fill_color": color, "outline_color": color, "metadata": kv
                    }
                }
            },
            "points": {
                "type": "array",
                "items": {
                    "title": "foxglove.PointsAnnotation", "type": "object",
                    "properties": {
                        "timestamp": time_schema(),
                        "type": {
                            "title": "foxglove.PointsAnnotationType",
                            "oneOf": [
                                { "title": "UNKNOWN", "const": 0 },
                                { "title": "POINTS", "const": 1 },
                                { "title": "LINE_LOOP", "const": 2 },
                                { "title": "LINE_STRIP", "const": 3 },
                                { "title": "LINE_LIST", "const": 4 }
                            ]
                        },
                        "points": { "type": "array", "items": point },
                        "outline_color": color,
                        "outline_colors": { "type": "array", "items": color },
                        "fill_color": color,
                        "thickness": { "type": "number" },
                        "metadata": kv
                    }
                }
            },
            "texts": {
                "type": "array",
                "items": {
                    "title": "foxglove.TextAnnotation", "type": "object",
                    "properties": {
                        "timestamp": time_schema(), "position": point,
                        "text": { "type": "string" }, "font_size": { "type": "number" },
                        "text_color": color, "background_color": color, "metadata": kv
                    }
                }
            }
        },
        "required": ["circles", "points", "texts"]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::msgs::to_mm;

    #[test]
    fn unit_conversion_rounds_and_drops_overflow() {
        assert_eq!(to_mm(5000, 0.0002), 1000);
        assert_eq!(to_mm(5003, 0.0002), 1001); // 1000.6 mm
        assert_eq!(to_mm(0, 0.0002), 0);
        assert_eq!(to_mm(7000, 0.01), 0); // 70 m does not fit
        assert_eq!(to_mm(6553, 0.01), 65_530);
    }

    #[test]
    fn colors_are_stable_per_class() {
        assert_eq!(class_color("apple"), class_color("apple"));
    }
}
