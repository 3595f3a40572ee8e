//! `rosbag:PATH[?topic=/camera/depth/image_raw&fx=&fy=&cx=&cy=]`: depth images of robot
//! recordings (depthflow-rosbag): a ROS 1 `.bag` (format 2.0; uncompressed, bz2 or lz4
//! chunks), a ROS 2 bag directory (`metadata.yaml`; MCAP storage, and sqlite3 with the cargo
//! feature `rosbag-sqlite`; split files in order), or one `.mcap` / `.db3` file.
//! `sensor_msgs/Image` in `16UC1` (millimetres) or `32FC1` (metres, to millimetres), with
//! the recording's own time stamps (`--realtime` paces by them). Without `topic`, the first
//! depth image topic. Intrinsics: see [`bag_intrinsics`].

use crate::util::{FrameParts, check_options, parse_option, safe_stem, spec_err};
use crate::{FrameMeta, Source, SourceError, SourceOptions, SourceSpec};
use depthflow_contract::Intrinsics;
use depthflow_rosbag::DepthBag;
use std::path::PathBuf;

pub fn open(spec: &SourceSpec, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    check_options(spec, &["topic", "fx", "fy", "cx", "cy"])?;
    if !std::path::Path::new(&spec.path).exists() {
        return Err(spec_err(spec, "no such file or directory"));
    }
    open_files(spec, opts, None)
}

/// The bag of `spec.path`; `storage` forces how one file is read (`mcap:`), else it is told
/// by its first bytes.
pub(crate) fn open_files(
    spec: &SourceSpec,
    _opts: &SourceOptions,
    storage: Option<depthflow_rosbag::ros2::Storage>,
) -> Result<Box<dyn Source>, SourceError> {
    let path = PathBuf::from(&spec.path);
    let topic = spec.option("topic");
    let bag = match storage {
        Some(s) => depthflow_rosbag::ros2::Ros2Bag::open_files(&path, s, vec![path.clone()], topic)
            .map(|b| Box::new(b) as Box<dyn DepthBag>),
        None => depthflow_rosbag::open(&path, topic),
    };
    let bag = bag.map_err(|e| match e {
        depthflow_rosbag::RosbagError::File { path, reason } => SourceError::File { path, reason },
        other => SourceError::Other(other.to_string()),
    })?;
    let intrinsics = bag_intrinsics(spec, bag.camera_info(), bag.topic())?;
    tracing::info!("{}: {}", spec.path, bag.describe());
    let name = path
        .file_stem()
        .or_else(|| path.file_name())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(Box::new(RosbagSource {
        bag,
        path,
        intrinsics,
        prefix: safe_stem(&name),
        index: 0,
    }))
}

/// The intrinsics of a recording's depth images: the `CameraInfo` beside the topic, with any
/// of `?fx=&fy=&cx=&cy=` replacing its values. Without a `CameraInfo` all four options are
/// needed; with none of them the Kinect v1's nominal values are used, with a warning: every
/// metric size (and so the classes' size gates) is only right if they are this camera's.
pub(crate) fn bag_intrinsics(
    spec: &SourceSpec,
    camera_info: Option<Intrinsics>,
    topic: &str,
) -> Result<Intrinsics, SourceError> {
    let given: [Option<f64>; 4] = [
        parse_option(spec, "fx")?,
        parse_option(spec, "fy")?,
        parse_option(spec, "cx")?,
        parse_option(spec, "cy")?,
    ];
    for (k, v) in ["fx", "fy"].iter().zip(&given[..2]) {
        if v.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
            return Err(spec_err(spec, format!("{k} must be a positive number")));
        }
    }
    for (k, v) in ["cx", "cy"].iter().zip(&given[2..]) {
        if v.is_some_and(|v| !v.is_finite()) {
            return Err(spec_err(spec, format!("{k} must be a number")));
        }
    }
    let base = match camera_info {
        Some(k) => k,
        // all four given: they replace every value below
        None if given.iter().all(Option::is_some) => crate::images::KINECT_DEFAULT,
        None if given.iter().any(Option::is_some) => {
            return Err(spec_err(
                spec,
                format!("no sensor_msgs/CameraInfo beside {topic}: give all of fx, fy, cx and cy"),
            ));
        }
        None => {
            let k = crate::images::KINECT_DEFAULT;
            tracing::warn!(
                "{}: no sensor_msgs/CameraInfo beside {topic}; assuming a Kinect v1's fx={} \
                 fy={} cx={} cy={}. Metric sizes (and the classes' size gates) are only right \
                 if that is this camera: give its own as `?fx=..&fy=..&cx=..&cy=..`",
                spec.path,
                k.fx,
                k.fy,
                k.cx,
                k.cy
            );
            k
        }
    };
    Ok(Intrinsics {
        fx: given[0].unwrap_or(base.fx),
        fy: given[1].unwrap_or(base.fy),
        cx: given[2].unwrap_or(base.cx),
        cy: given[3].unwrap_or(base.cy),
    })
}

struct RosbagSource {
    bag: Box<dyn DepthBag>,
    path: PathBuf,
    intrinsics: Intrinsics,
    prefix: String,
    index: u32,
}

impl Source for RosbagSource {
    fn next_frame(&mut self) -> Option<Result<crate::Frame, SourceError>> {
        let r = self.bag.next_depth()?;
        let i = self.index;
        self.index += 1;
        Some(match r {
            Err(e) => Err(SourceError::Other(e.to_string())),
            Ok((msg, depth, unit)) => Ok(FrameParts {
                stem: format!("{}_{i:06}", self.prefix),
                width: msg.width,
                height: msg.height,
                intrinsics: self.intrinsics,
                depth_unit_m: unit,
                depth,
                meta: FrameMeta {
                    frame: Some(i),
                    path: Some(self.path.clone()),
                    timestamp_ns: Some(msg.stamp_ns),
                    ..Default::default()
                },
                truth: None,
            }
            .into_frame()),
        })
    }

    fn len_hint(&self) -> Option<usize> {
        Some(self.bag.len())
    }

    fn rewind(&mut self) -> bool {
        self.bag.rewind();
        self.index = 0;
        true
    }
}
