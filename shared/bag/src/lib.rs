//! MCAP recording and replay in the formats ROS 2 and Foxglove tools use.
//!
//! [`BagWriter`] records what flows through the depthflow graph; [`BagReader`] replays depth
//! images from any ROS 2 MCAP bag (rosbag2's `mcap` storage, `mcap_ros2` in Python, ours).
//!
//! # What a recording holds
//!
//! | written by | topic (example) | schema (encoding) | message encoding |
//! |---|---|---|---|
//! | [`BagWriter::write_depth`] | `/depthflow/depth` | `sensor_msgs/msg/Image` (`ros2msg`) | `cdr` |
//! | [`BagWriter::write_camera_info`] | `/depthflow/camera_info` | `sensor_msgs/msg/CameraInfo` (`ros2msg`) | `cdr` |
//! | [`BagWriter::write_labels`] | `/depthflow/labels` | `sensor_msgs/msg/Image` (`ros2msg`) | `cdr` |
//! | [`BagWriter::write_detections`] | `/depthflow/detections` | `depthflow.Detections` (`jsonschema`) | `json` |
//! | [`BagWriter::write_detections`] | `<depth topic>/annotations` | `foxglove.ImageAnnotations` (`jsonschema`) | `json` |
//!
//! CDR messages carry the 4-byte encapsulation header `00 01 00 00` (little-endian plain CDR)
//! and the schema text is the concatenated `ros2msg` format rosbag2 writes (the main definition,
//! then each dependency after a line of 80 `=` and `MSG: <package>/<Type>`).
//!
//! ## Depth
//!
//! Depth is always written as `16UC1` millimetres, the ROS convention (REP 118) that
//! `depth_image_proc`, RViz and Foxglove expect. A frame whose `depth_unit_m` is not 0.001
//! (TUM's 0.2 mm counts, say) is converted to the nearest millimetre; a count whose value
//! exceeds 65 535 mm is written as 0 ("no reading"). We chose this over `32FC1` metres because
//! it keeps bags half the size and every consumer reads it; the cost is sub-millimetre precision,
//! which is below the noise of the sensors in question.
//!
//! ## Labels
//!
//! The label image is written as `mono16` rather than `16UC1`: the values are the same, but
//! a reader looking for depth (ours included, see [`BagReader::open`] with `None`) must not
//! mistake a label topic for a depth topic.
//!
//! ## Detections: `depthflow.Detections` (JSON)
//!
//! `vision_msgs` changed its message layout between ROS 2 releases (e.g. `BoundingBox2D.center`
//! moved from `geometry_msgs/Pose2D` to `vision_msgs/Pose2D`), so a CDR bag written against one
//! release's schema does not decode with another's. We therefore write a self-describing JSON
//! message with an embedded JSON Schema ([`DETECTIONS_SCHEMA_NAME`]):
//!
//! ```json
//! {
//!   "timestamp": { "sec": 1700000000, "nsec": 5000 },
//!   "frame_id": "camera_depth_optical_frame",
//!   "detections": [
//!     { "class_name": "apple", "score": 0.93,
//!       "bbox": { "x0": 10, "y0": 20, "x1": 50, "y1": 70 },
//!       "centroid": [0.05, -0.02, 0.81] }
//!   ]
//! }
//! ```
//!
//! `bbox` is in pixels, end exclusive (a [`depthflow_contract::PixelBox`]); `centroid` is in
//! metres in the camera optical frame (x right, y down, z forward). For viewing, each call also
//! writes a `foxglove.ImageAnnotations` message (a box outline and a `class score` text per
//! detection) to `<depth topic>/annotations`, where `<depth topic>` is the topic of the most
//! recent [`BagWriter::write_depth`] (or `<detections topic>/annotations` before any depth
//! was written). Foxglove's Image panel offers it as an annotation layer of the depth image.
//!
//! # Replay
//!
//! [`BagReader`] streams the file (it never holds more than one chunk in memory), reads
//! `sensor_msgs/msg/Image` messages in file order and converts them to depth counts with a unit:
//! `16UC1` (and `mono16`) are millimetres, `32FC1` metres is converted to millimetres.
//! Every message is bounds-checked; a corrupt one yields a [`BagError::Message`] naming the
//! topic, the message's index on the topic and the reason, and the next call goes on with the
//! next message.

mod chunks;
pub mod colors;
pub mod msgs;
mod reader;
mod writer;

pub use msgs::{
    CameraInfo, Header, Image, RegionOfInterest, Time, decode as decode_cdr, encode as encode_cdr,
};
pub use reader::{
    BagReader, DepthFrame, ImageMsg, decode_image_depth, image_depth, intrinsics_from_k, namespace,
};
pub use writer::BagWriter;

use depthflow_contract::{Detection, PixelBox};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use thiserror::Error;

/// Schema name of the detections messages (JSON Schema embedded in the file).
pub const DETECTIONS_SCHEMA_NAME: &str = "depthflow.Detections";
/// Schema name of the Foxglove overlay messages.
pub const ANNOTATIONS_SCHEMA_NAME: &str = "foxglove.ImageAnnotations";

/// Why a bag could not be written or read.
#[derive(Debug, Error)]
pub enum BagError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: MCAP: {reason}")]
    Mcap { path: PathBuf, reason: String },
    /// One message could not be decoded; `index` is its 0-based position on the topic.
    #[error("{path}: topic {topic} message #{index}: {reason}")]
    Message {
        path: PathBuf,
        topic: String,
        index: u64,
        reason: String,
    },
    #[error("{path}: {reason}")]
    Topic { path: PathBuf, reason: String },
    /// The caller handed the writer something that cannot be recorded.
    #[error("{path}: cannot write to {topic}: {reason}")]
    Input {
        path: PathBuf,
        topic: String,
        reason: String,
    },
}

/// One detection as recorded (see the crate doc for the JSON layout).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionRecord {
    pub class_name: String,
    pub score: f32,
    /// Pixels, end exclusive.
    pub bbox: PixelBox,
    /// Metres, camera optical frame.
    pub centroid: [f32; 3],
}

impl From<&Detection> for DetectionRecord {
    fn from(d: &Detection) -> Self {
        Self {
            class_name: d.class_name(),
            score: d.score,
            bbox: d.bbox,
            centroid: d.centroid,
        }
    }
}
