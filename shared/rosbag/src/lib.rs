//! Depth images from robot recordings, one API for the bag formats robots keep:
//!
//! | path | format | storage |
//! |---|---|---|
//! | `FILE.bag` | ROS 1 bag, format 2.0 ([`ros1`]) | chunks uncompressed, bz2 or lz4; indexed or not (a recording cut short is read up to its last whole record) |
//! | `DIR/` with `metadata.yaml` | ROS 2 bag ([`ros2`]) | `mcap`, or `sqlite3` (`.db3`, cargo feature `sqlite`); split files in the order `metadata.yaml` lists them |
//! | `FILE.mcap`, `FILE.db3` | one file of a ROS 2 bag | as above |
//!
//! [`open`] picks the depth topic (the first `sensor_msgs/Image` or `sensor_msgs/msg/Image`
//! topic whose first image is `16UC1` or `32FC1`, unless `topic` names one; a named topic may
//! also be `mono16`) and the intrinsics of the
//! `CameraInfo` in the same namespace (`/cam/depth/image_raw` pairs with
//! `/cam/depth/camera_info`), and replays the images in recording order as millimetre counts
//! (see [`depthflow_bag::image_depth`]). Every length is checked before it is used; a
//! message that does not decode is an error naming the file, the topic and the message's
//! index, and the replay goes on with the next one.

pub mod ros1;
pub mod ros2;
mod yaml;

use depthflow_bag::DepthFrame;
use depthflow_contract::Intrinsics;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a bag could not be read, or one of its messages.
#[derive(Debug, Error)]
pub enum RosbagError {
    #[error("{}: {reason}", path.display())]
    File { path: PathBuf, reason: String },
    /// One message did not decode; `index` is its 0-based position on the topic.
    #[error("{}: topic {topic} message #{index}: {reason}", path.display())]
    Message {
        path: PathBuf,
        topic: String,
        index: u64,
        reason: String,
    },
}

impl RosbagError {
    pub(crate) fn file(path: &Path, reason: impl Into<String>) -> RosbagError {
        RosbagError::File {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }
}

impl From<depthflow_bag::BagError> for RosbagError {
    fn from(e: depthflow_bag::BagError) -> Self {
        use depthflow_bag::BagError as B;
        match e {
            B::Message {
                path,
                topic,
                index,
                reason,
            } => RosbagError::Message {
                path,
                topic,
                index,
                reason,
            },
            B::Io { path, source } => RosbagError::File {
                path,
                reason: source.to_string(),
            },
            B::Mcap { path, reason } | B::Topic { path, reason } => {
                RosbagError::File { path, reason }
            }
            B::Input { path, reason, .. } => RosbagError::File { path, reason },
        }
    }
}

/// A bag's depth images, replayed in recording order.
pub trait DepthBag: Send {
    /// The next image as depth counts with their unit, `None` at the end.
    fn next_depth(&mut self) -> Option<Result<DepthFrame, RosbagError>>;
    /// Back to the first image.
    fn rewind(&mut self);
    /// Images on the topic.
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The topic replayed.
    fn topic(&self) -> &str;
    /// Intrinsics of the topic's `CameraInfo`, if the bag has one with a usable K.
    fn camera_info(&self) -> Option<Intrinsics>;
    /// What was opened (format, storage, files), for the log.
    fn describe(&self) -> String;
}

/// Opens a bag: a ROS 1 `.bag` file, a ROS 2 bag directory, or one `.mcap` / `.db3` file.
pub fn open(path: &Path, topic: Option<&str>) -> Result<Box<dyn DepthBag>, RosbagError> {
    let meta = std::fs::metadata(path).map_err(|e| RosbagError::file(path, e.to_string()))?;
    if meta.is_dir() {
        return Ok(Box::new(ros2::Ros2Bag::open_dir(path, topic)?));
    }
    let mut magic = [0u8; 13];
    let n = read_prefix(path, &mut magic)?;
    if magic[..n].starts_with(ros1::MAGIC) {
        return Ok(Box::new(ros1::Ros1Bag::open(path, topic)?));
    }
    if magic[..n].starts_with(b"#ROSBAG V") {
        return Err(RosbagError::file(
            path,
            format!(
                "ROS bag format {} is not read (only 2.0, what ROS 1 has written since 2010)",
                String::from_utf8_lossy(&magic[9..n]).trim()
            ),
        ));
    }
    let storage = if magic[..n].starts_with(b"\x89MCAP") {
        Some(ros2::Storage::Mcap)
    } else if magic[..n].starts_with(b"SQLite format") {
        Some(ros2::Storage::Sqlite)
    } else {
        None
    };
    match storage {
        Some(s) => Ok(Box::new(ros2::Ros2Bag::open_files(
            path,
            s,
            vec![path.to_path_buf()],
            topic,
        )?)),
        None => Err(RosbagError::file(
            path,
            "not a bag: expected a ROS 1 .bag (starting `#ROSBAG V2.0`), a ROS 2 bag directory \
             (with metadata.yaml), or one .mcap or .db3 file of one",
        )),
    }
}

fn read_prefix(path: &Path, buf: &mut [u8]) -> Result<usize, RosbagError> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| RosbagError::file(path, e.to_string()))?;
    let mut n = 0;
    while n < buf.len() {
        match f.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(RosbagError::file(path, e.to_string())),
        }
    }
    Ok(n)
}

/// `topic [type, count], ...` for error messages.
pub(crate) fn listing(topics: &[(String, String, u64)]) -> String {
    if topics.is_empty() {
        return "none".into();
    }
    topics
        .iter()
        .map(|(t, s, n)| format!("{t} [{s}, {n}]"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Whether an image's encoding marks a depth topic (`mono16` is taken when named, not
/// picked: label images use it).
pub(crate) fn is_depth_encoding(e: &str) -> bool {
    matches!(e, "16UC1" | "32FC1")
}
