//! The ROS 2 messages depthflow publishes and reads, as serde structs in `.msg` field order
//! (CDR is positional). The `sensor_msgs` ones are the recorder's (`depthflow-bag`); the
//! `geometry_msgs` and `vision_msgs` ones are here.
//!
//! `vision_msgs` is the layout of version 4 (ROS 2 Humble and later: Iron, Jazzy, Kilted,
//! Rolling): a hypothesis is `ObjectHypothesis { class_id, score }` inside
//! `ObjectHypothesisWithPose`, and a 2-D box's centre is a `vision_msgs/Pose2D`. Foxy's and
//! Galactic's `vision_msgs` 2/3 differ and do not decode these messages.

pub use depthflow_bag::msgs::{CameraInfo, Header, Image, RegionOfInterest, Time};
pub use depthflow_bag::{image_depth, intrinsics_from_k};
use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// A ROS 2 message type: its package and name (`vision_msgs`, `Detection3DArray`). On DDS it
/// is `<package>::msg::dds_::<name>_`.
pub type TypeName = (&'static str, &'static str);

pub const IMAGE: TypeName = ("sensor_msgs", "Image");
pub const CAMERA_INFO: TypeName = ("sensor_msgs", "CameraInfo");
pub const DETECTION_2D_ARRAY: TypeName = ("vision_msgs", "Detection2DArray");
pub const DETECTION_3D_ARRAY: TypeName = ("vision_msgs", "Detection3DArray");

/// The DDS type name ROS 2 gives `ty`: `vision_msgs::msg::dds_::Detection3DArray_`.
pub fn dds_type_name(ty: TypeName) -> String {
    format!("{}::msg::dds_::{}_", ty.0, ty.1)
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    /// The identity rotation (ROS's default `w = 1`).
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    /// Row-major 6x6 (x, y, z, rotations about x, y, z).
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

impl Default for PoseWithCovariance {
    fn default() -> Self {
        Self {
            pose: Pose::default(),
            covariance: [0.0; 36],
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Point2D {
    pub x: f64,
    pub y: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Pose2D {
    pub position: Point2D,
    pub theta: f64,
}

/// Pixels, floating point: the centre and the total size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct BoundingBox2D {
    pub center: Pose2D,
    pub size_x: f64,
    pub size_y: f64,
}

/// Metres: the centre pose and the total size along the box's axes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct BoundingBox3D {
    pub center: Pose,
    pub size: Vector3,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct ObjectHypothesis {
    pub class_id: String,
    pub score: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct ObjectHypothesisWithPose {
    pub hypothesis: ObjectHypothesis,
    pub pose: PoseWithCovariance,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Detection2D {
    pub header: Header,
    pub results: Vec<ObjectHypothesisWithPose>,
    pub bbox: BoundingBox2D,
    pub id: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Detection2DArray {
    pub header: Header,
    pub detections: Vec<Detection2D>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Detection3D {
    pub header: Header,
    pub results: Vec<ObjectHypothesisWithPose>,
    pub bbox: BoundingBox3D,
    pub id: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Detection3DArray {
    pub header: Header,
    pub detections: Vec<Detection3D>,
}
