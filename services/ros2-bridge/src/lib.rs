//! The ROS 2 bridge node (`depthflow-ros2`, feature `ros2`): a node of the graph that puts a
//! running graph's detections, cleaned depth and camera info on ROS 2 topics.
//!
//! It reads the `detections` and `clean_depth` edges as a tap, latest-wins: each wake-up
//! takes every sample that has arrived and keeps the newest per edge, and a thread of its own
//! converts and publishes them on DDS. A slow or absent ROS 2 subscriber, or DDS itself,
//! therefore never holds up an edge (the tap's queue is emptied at once, also on lossless
//! edges); frames the publishing thread could not keep up with are skipped and counted as
//! `dropped` in the node's stats (`depthflow top`, the run summary).
//!
//! What it publishes (see the README's "ROS 2" section; names and QoS come from the manifest's
//! `[ros2]` table, [`BridgeConfig`]):
//!
//! | topic | type | content |
//! |---|---|---|
//! | `/depthflow/detections` | `vision_msgs/msg/Detection3DArray` | class (`class_id`), score, centroid as the box centre, extent as its size |
//! | `/depthflow/detections_2d` | `vision_msgs/msg/Detection2DArray` | the same with the pixel boxes |
//! | `/depthflow/depth` | `sensor_msgs/msg/Image` | the cleaned depth, `16UC1` millimetres |
//! | `/depthflow/camera_info` | `sensor_msgs/msg/CameraInfo` | the depth's intrinsics |
//!
//! Every message is stamped with its frame's capture time and the configured `frame_id`.

pub use depthflow_ros2::{Depth, Durability, Reliability, TopicQos};
use serde::{Deserialize, Serialize};

/// The frame id of the default camera frame (REP 103/105: optical frame, z forward).
pub const DEFAULT_FRAME_ID: &str = "camera_depth_optical_frame";

/// One published topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicConfig {
    pub enabled: bool,
    /// An absolute ROS 2 topic name.
    pub topic: String,
    pub qos: TopicQos,
}

/// The manifest's `[ros2]` table.
///
/// ```toml
/// [ros2]
/// enabled = true                        # start the bridge with every `up`, without --ros2
/// frame_id = "camera_depth_optical_frame"
/// [ros2.detections]                     # also detections_2d, depth, camera_info
/// topic = "/depthflow/detections"
/// reliability = "reliable"              # or "best_effort"
/// depth = 10                            # keep the last N, or "all"
/// durability = "volatile"               # or "transient_local"
/// enabled = true
/// ```
///
/// Every key is optional; an unknown key is an error.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(try_from = "RawConfig")]
pub struct BridgeConfig {
    /// Started by every `up` of the manifest (else only with `--ros2`).
    pub enabled: bool,
    pub frame_id: String,
    pub detections: TopicConfig,
    pub detections_2d: TopicConfig,
    pub depth: TopicConfig,
    pub camera_info: TopicConfig,
}

#[derive(Debug, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
struct RawTopic {
    enabled: Option<bool>,
    topic: Option<String>,
    reliability: Option<Reliability>,
    depth: Option<Depth>,
    durability: Option<Durability>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    enabled: Option<bool>,
    frame_id: Option<String>,
    detections: Option<RawTopic>,
    detections_2d: Option<RawTopic>,
    depth: Option<RawTopic>,
    camera_info: Option<RawTopic>,
}

/// A valid absolute ROS 2 topic name: `/` then names of letters, digits and `_` (not starting
/// with a digit), joined by single `/`.
pub fn check_topic_name(t: &str) -> Result<(), String> {
    let bad = |why: &str| Err(format!("topic `{t}`: {why}"));
    let Some(rest) = t.strip_prefix('/') else {
        return bad("must be absolute (start with `/`)");
    };
    if rest.is_empty() {
        return bad("is empty");
    }
    for part in rest.split('/') {
        if part.is_empty() {
            return bad("has an empty name (`//` or a trailing `/`)");
        }
        if part.starts_with(|c: char| c.is_ascii_digit()) {
            return bad("a name may not start with a digit");
        }
        if !part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return bad("only letters, digits, `_` and `/`");
        }
    }
    Ok(())
}

fn topic(raw: Option<RawTopic>, default_topic: &str) -> Result<TopicConfig, String> {
    let raw = raw.unwrap_or_default();
    let d = TopicQos::default();
    let t = TopicConfig {
        enabled: raw.enabled.unwrap_or(true),
        topic: raw.topic.unwrap_or_else(|| default_topic.into()),
        qos: TopicQos {
            reliability: raw.reliability.unwrap_or(d.reliability),
            depth: raw.depth.unwrap_or(d.depth),
            durability: raw.durability.unwrap_or(d.durability),
        },
    };
    check_topic_name(&t.topic)?;
    Ok(t)
}

impl TryFrom<RawConfig> for BridgeConfig {
    type Error = String;
    fn try_from(r: RawConfig) -> Result<Self, String> {
        let frame_id = r.frame_id.unwrap_or_else(|| DEFAULT_FRAME_ID.into());
        if frame_id.is_empty() {
            return Err("frame_id is empty".into());
        }
        let c = BridgeConfig {
            enabled: r.enabled.unwrap_or(false),
            frame_id,
            detections: topic(r.detections, "/depthflow/detections")?,
            detections_2d: topic(r.detections_2d, "/depthflow/detections_2d")?,
            depth: topic(r.depth, "/depthflow/depth")?,
            camera_info: topic(r.camera_info, "/depthflow/camera_info")?,
        };
        let names = c.topics().map(|t| &t.topic).collect::<Vec<_>>();
        for (i, n) in names.iter().enumerate() {
            if names[..i].contains(n) {
                return Err(format!("topic {n} is configured twice"));
            }
        }
        Ok(c)
    }
}

impl Default for BridgeConfig {
    fn default() -> Self {
        RawConfig::default()
            .try_into()
            .expect("the defaults are valid")
    }
}

impl BridgeConfig {
    /// From the manifest's `[ros2]` table (`None`: every default).
    pub fn from_table(t: Option<&toml::Table>) -> Result<BridgeConfig, String> {
        match t {
            None => Ok(BridgeConfig::default()),
            Some(t) => toml::Value::Table(t.clone())
                .try_into()
                .map_err(|e: toml::de::Error| format!("[ros2]: {}", e.message())),
        }
    }

    fn topics(&self) -> impl Iterator<Item = &TopicConfig> {
        [
            &self.detections,
            &self.detections_2d,
            &self.depth,
            &self.camera_info,
        ]
        .into_iter()
    }

    /// Whether any detections topic is on (the bridge taps the detections edge).
    pub fn wants_detections(&self) -> bool {
        self.detections.enabled || self.detections_2d.enabled
    }

    /// Whether the depth or camera info topic is on (the bridge taps a depth edge).
    pub fn wants_depth(&self) -> bool {
        self.depth.enabled || self.camera_info.enabled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<BridgeConfig, String> {
        let t: toml::Table = toml::from_str(text).unwrap();
        BridgeConfig::from_table(Some(&t))
    }

    #[test]
    fn defaults_are_the_documented_topics() {
        let c = BridgeConfig::default();
        assert!(!c.enabled);
        assert_eq!(c.frame_id, DEFAULT_FRAME_ID);
        assert_eq!(c.detections.topic, "/depthflow/detections");
        assert_eq!(c.detections_2d.topic, "/depthflow/detections_2d");
        assert_eq!(c.depth.topic, "/depthflow/depth");
        assert_eq!(c.camera_info.topic, "/depthflow/camera_info");
        assert!(
            c.topics()
                .all(|t| t.enabled && t.qos == TopicQos::default())
        );
        assert_eq!(parse("").unwrap(), c);
    }

    #[test]
    fn topics_and_qos_are_configurable() {
        let c = parse(
            "enabled = true\nframe_id = \"head_cam\"\n[depth]\ntopic = \"/robot/depth\"\n\
             reliability = \"best_effort\"\ndepth = 2\n[camera_info]\nenabled = false\n\
             [detections]\ndepth = \"all\"\ndurability = \"transient_local\"\n",
        )
        .unwrap();
        assert!(c.enabled);
        assert_eq!(c.frame_id, "head_cam");
        assert_eq!(c.depth.topic, "/robot/depth");
        assert_eq!(c.depth.qos.reliability, Reliability::BestEffort);
        assert_eq!(c.depth.qos.depth, Depth::Last(2));
        assert!(!c.camera_info.enabled);
        assert!(c.wants_depth());
        assert_eq!(c.detections.qos.depth, Depth::All);
        assert_eq!(c.detections.qos.durability, Durability::TransientLocal);
    }

    #[test]
    fn typos_and_bad_values_are_errors() {
        for bad in [
            "enable = true",
            "[depth]\ntopik = \"/a\"",
            "[depth]\nreliability = \"reliabel\"",
            "[depth]\ndepth = 0",
            "[depth]\ndepth = \"many\"",
            "[depth]\ntopic = \"relative\"",
            "[depth]\ntopic = \"/a//b\"",
            "[depth]\ntopic = \"/a/1b\"",
            "[depth]\ntopic = \"/depthflow/detections\"",
            "frame_id = \"\"",
        ] {
            assert!(parse(bad).is_err(), "{bad}");
        }
        assert!(check_topic_name("/camera/depth/image_raw").is_ok());
    }
}
