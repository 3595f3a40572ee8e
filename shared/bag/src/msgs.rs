//! ROS 2 message types as serde structs for `cdr-encoding`, their `ros2msg` schema texts, and
//! the CDR encapsulation header.
//!
//! Field order matters: CDR is positional, so each struct lists its fields exactly in the order
//! of the `.msg` definition.

// `cdr-encoding` takes its byte order as a `byteorder` type parameter.
use byteorder::{BigEndian, LittleEndian};
use depthflow_contract::Intrinsics;
use serde::{Deserialize, Serialize, de::DeserializeOwned};

/// Encapsulation header of little-endian plain CDR (`CDR_LE`), as rmw writes it.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    pub data: Vec<u8>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

const SEP: &str =
    "================================================================================\n";

const HEADER_MSG: &str = "\
# Standard metadata for higher-level stamped data types.
builtin_interfaces/Time stamp
string frame_id
";

const TIME_MSG: &str = "\
int32 sec
uint32 nanosec
";

const IMAGE_MSG: &str = "\
# This message contains an uncompressed image
std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
";

const CAMERA_INFO_MSG: &str = "\
std_msgs/Header header
uint32 height
uint32 width
string distortion_model
float64[] d
float64[9]  k
float64[9]  r
float64[12] p
uint32 binning_x
uint32 binning_y
RegionOfInterest roi
";

const ROI_MSG: &str = "\
uint32 x_offset
uint32 y_offset
uint32 height
uint32 width
bool do_rectify
";

/// `sensor_msgs/msg/Image` in the concatenated `ros2msg` format (dependencies follow the main
/// definition, each after a `=====` line and `MSG: <type>`), as rosbag2 writes it.
pub fn image_schema() -> String {
    format!(
        "{IMAGE_MSG}\n{SEP}MSG: std_msgs/Header\n{HEADER_MSG}\n{SEP}MSG: builtin_interfaces/Time\n{TIME_MSG}"
    )
}

/// `sensor_msgs/msg/CameraInfo` in the concatenated `ros2msg` format.
pub fn camera_info_schema() -> String {
    format!(
        "{CAMERA_INFO_MSG}\n{SEP}MSG: std_msgs/Header\n{HEADER_MSG}\n{SEP}MSG: builtin_interfaces/Time\n{TIME_MSG}\n{SEP}MSG: sensor_msgs/RegionOfInterest\n{ROI_MSG}"
    )
}

pub const IMAGE_TYPE: &str = "sensor_msgs/msg/Image";
pub const CAMERA_INFO_TYPE: &str = "sensor_msgs/msg/CameraInfo";

impl Time {
    /// `ns` since the epoch; an error past 2038 (`sec` is an int32).
    pub fn from_ns(ns: u64) -> Result<Time, String> {
        let sec = i32::try_from(ns / 1_000_000_000).map_err(|_| {
            format!("stamp {ns} ns does not fit builtin_interfaces/Time (int32 sec)")
        })?;
        Ok(Time {
            sec,
            nanosec: (ns % 1_000_000_000) as u32,
        })
    }

    /// Nanoseconds since the epoch; an error for a negative or malformed time.
    pub fn to_ns(&self) -> Result<u64, String> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return Err(format!("stamp {self:?} is not a valid time"));
        }
        Ok(self.sec as u64 * 1_000_000_000 + self.nanosec as u64)
    }
}

/// Checks that `len` pixels make a `width` x `height` image.
pub fn check_image_size(width: u32, height: u32, len: usize) -> Result<(), String> {
    let expected = width as usize * height as usize;
    if width == 0 || height == 0 {
        Err(format!("image size {width}x{height} is empty"))
    } else if width > u32::MAX / 2 {
        Err(format!("width {width} overflows the row step"))
    } else if len != expected {
        Err(format!(
            "{len} pixels for a {width}x{height} image ({expected})"
        ))
    } else {
        Ok(())
    }
}

/// A depth count in `unit` metres as whole millimetres; 0 where it does not fit 16 bits.
pub fn to_mm(count: u16, unit: f64) -> u16 {
    let mm = (count as f64 * unit * 1000.0).round();
    if mm <= 65_535.0 { mm as u16 } else { 0 }
}

/// `32FC1` metres to millimetre counts; invalid or out-of-range readings are 0 ("no depth").
pub fn metres_to_mm(m: f32) -> u16 {
    if !(m.is_finite() && m > 0.0) {
        return 0;
    }
    let mm = (m as f64 * 1000.0).round();
    if mm <= 65_535.0 { mm as u16 } else { 0 }
}

/// Little-endian bytes of 16-bit values (an image's `data`).
pub fn le_bytes(values: impl Iterator<Item = u16>) -> Vec<u8> {
    values.flat_map(u16::to_le_bytes).collect()
}

/// A depth frame as `sensor_msgs/msg/Image` `16UC1` millimetres (REP 118; counts of another
/// unit are converted to the nearest millimetre, see the crate doc), `step = 2 * width`,
/// little-endian.
pub fn depth_image(
    stamp_ns: u64,
    frame_id: &str,
    (width, height): (u32, u32),
    depth_unit_m: f64,
    depth: &[u16],
) -> Result<Image, String> {
    check_image_size(width, height, depth.len())?;
    if !(depth_unit_m.is_finite() && depth_unit_m > 0.0) {
        return Err(format!("depth unit {depth_unit_m} m is not positive"));
    }
    let data = if depth_unit_m == 0.001 {
        le_bytes(depth.iter().copied())
    } else {
        le_bytes(depth.iter().map(|&c| to_mm(c, depth_unit_m)))
    };
    Ok(Image {
        header: Header {
            stamp: Time::from_ns(stamp_ns)?,
            frame_id: frame_id.into(),
        },
        height,
        width,
        encoding: "16UC1".into(),
        is_bigendian: 0,
        step: width * 2,
        data,
    })
}

/// `sensor_msgs/msg/CameraInfo` of pinhole intrinsics: K and P from them, R identity,
/// `plumb_bob` with zero distortion (depthflow works on rectified depth).
pub fn camera_info(
    stamp_ns: u64,
    frame_id: &str,
    (width, height): (u32, u32),
    k: Intrinsics,
) -> Result<CameraInfo, String> {
    let Intrinsics { fx, fy, cx, cy } = k;
    if ![fx, fy, cx, cy].iter().all(|v| v.is_finite()) {
        return Err(format!("intrinsics {k:?} are not finite"));
    }
    Ok(CameraInfo {
        header: Header {
            stamp: Time::from_ns(stamp_ns)?,
            frame_id: frame_id.into(),
        },
        height,
        width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: Default::default(),
    })
}

/// Serializes `msg` as little-endian CDR with its encapsulation header.
pub fn encode<T: Serialize>(msg: &T, size_hint: usize) -> Result<Vec<u8>, String> {
    let body = cdr_encoding::to_vec_with_size_hint::<T, LittleEndian>(msg, size_hint)
        .map_err(|e| format!("CDR encoding failed: {e}"))?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Parses the encapsulation header and the CDR body. Alignment in CDR counts from the first
/// byte after the 4-byte header, which is why the body is handed over as its own slice.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    let (head, body) = match bytes.split_first_chunk::<4>() {
        Some((h, b)) => (h, b),
        None => {
            return Err(format!(
                "{} bytes: shorter than the CDR header",
                bytes.len()
            ));
        }
    };
    let decoded = match (head[0], head[1]) {
        // CDR_BE / CDR_LE; 0x02/0x03 (PL_CDR) and XCDR2 are not used by ROS 2 for plain messages.
        (0x00, 0x00) => cdr_encoding::from_bytes::<T, BigEndian>(body),
        (0x00, 0x01) => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        (a, b) => {
            return Err(format!(
                "unsupported CDR encapsulation {a:#04x} {b:#04x} (expected CDR_LE or CDR_BE)"
            ));
        }
    };
    decoded
        .map(|(msg, _consumed)| msg)
        .map_err(|e| format!("CDR decoding failed: {e}"))
}
