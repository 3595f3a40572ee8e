//! `mcap:FILE[?topic=/camera/depth/image_raw&fx=&fy=&cx=&cy=]`: replays the depth images of a
//! ROS 2 bag (`sensor_msgs/msg/Image`, 16UC1 millimetres or 32FC1 metres), written by the
//! official tools or by `depthflow record`, with their own time stamps (`--realtime` paces by
//! them). Without `topic`, the first depth image topic. One MCAP file as `rosbag:` reads it
//! (the same reader, intrinsics rule and frame names; `rosbag:` also takes whole bag
//! directories and ROS 1 bags): intrinsics from the `sensor_msgs/msg/CameraInfo` beside the
//! image topic (the options replace its values), else from all four options, else Kinect
//! defaults with a warning (see `rosbag::bag_intrinsics`).

use crate::util::{check_options, spec_err};
use crate::{Source, SourceError, SourceOptions, SourceSpec};
use std::path::Path;

pub fn open(spec: &SourceSpec, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    check_options(spec, &["topic", "fx", "fy", "cx", "cy"])?;
    let path = Path::new(&spec.path);
    if !path.is_file() {
        return Err(spec_err(spec, "no such file"));
    }
    crate::rosbag::open_files(spec, opts, Some(depthflow_rosbag::ros2::Storage::Mcap))
}
