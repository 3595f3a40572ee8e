//! The graph's frames and detections as ROS 2 messages, one function per message, shared by
//! the bridge node and its tests.

use crate::msgs::{
    BoundingBox2D, BoundingBox3D, CameraInfo, Detection2D, Detection2DArray, Detection3D,
    Detection3DArray, Header, Image, ObjectHypothesis, ObjectHypothesisWithPose, Point, Point2D,
    Pose, Pose2D, PoseWithCovariance, Time, Vector3,
};
use depthflow_contract::{Detection, FrameHeader, Intrinsics, PixelBox};

/// The header of every message about `frame`: its capture time (the camera's own stamp on a
/// ROS 2 or MCAP source, else the wall clock when ingest read it) and `frame_id`.
pub fn header(frame: &FrameHeader, frame_id: &str) -> Result<Header, String> {
    Ok(Header {
        stamp: Time::from_ns(frame.capture_wall_ns)?,
        frame_id: frame_id.into(),
    })
}

/// The hypothesis of a detection: the class as the contract names it (`unknown` for a
/// segment the classify stage did not name) and its score, with the segment's centroid
/// (camera optical frame, metres) as the pose and no covariance (zeros: not estimated).
fn hypothesis(d: &Detection) -> ObjectHypothesisWithPose {
    ObjectHypothesisWithPose {
        hypothesis: ObjectHypothesis {
            class_id: d.class_name(),
            score: d.score as f64,
        },
        pose: PoseWithCovariance {
            pose: centroid_pose(d),
            covariance: [0.0; 36],
        },
    }
}

fn centroid_pose(d: &Detection) -> Pose {
    let [x, y, z] = d.centroid.map(f64::from);
    Pose {
        position: Point { x, y, z },
        orientation: Default::default(),
    }
}

/// `vision_msgs/msg/Detection3DArray` of one frame. Each detection has one hypothesis (the
/// class and score the classify stage gave) and as its box the segment's 3-D centroid as the
/// centre (the mean of its points, not the middle of the box) and the extent of its points
/// along the camera axes as the size, unrotated. `id` is empty: detections are not tracked
/// across frames. The i-th detection here and in [`detections_2d`] is the same object.
pub fn detections_3d(
    frame: &FrameHeader,
    dets: &[Detection],
    frame_id: &str,
) -> Result<Detection3DArray, String> {
    let header = header(frame, frame_id)?;
    let detections = dets
        .iter()
        .map(|d| {
            let [x, y, z] = d.extent.map(f64::from);
            Detection3D {
                header: header.clone(),
                results: vec![hypothesis(d)],
                bbox: BoundingBox3D {
                    center: centroid_pose(d),
                    size: Vector3 { x, y, z },
                },
                id: String::new(),
            }
        })
        .collect();
    Ok(Detection3DArray { header, detections })
}

/// A pixel box (`x0..x1` by `y0..y1`, end exclusive) as a `vision_msgs/BoundingBox2D`: in
/// continuous image coordinates, where pixel `i` spans `[i, i + 1)`, so the centre is
/// `(x0 + x1) / 2` and the size `x1 - x0` (exact in `f64`; [`pixel_box`] inverts it).
pub fn bounding_box_2d(b: &PixelBox) -> BoundingBox2D {
    BoundingBox2D {
        center: Pose2D {
            position: Point2D {
                x: (b.x0 as f64 + b.x1 as f64) / 2.0,
                y: (b.y0 as f64 + b.y1 as f64) / 2.0,
            },
            theta: 0.0,
        },
        size_x: b.width() as f64,
        size_y: b.height() as f64,
    }
}

/// The pixel box of a [`bounding_box_2d`] (rounded to whole pixels; `None` for a rotated,
/// negative or non-finite box).
pub fn pixel_box(b: &BoundingBox2D) -> Option<PixelBox> {
    let (cx, cy) = (b.center.position.x, b.center.position.y);
    let vals = [cx, cy, b.size_x, b.size_y, b.center.theta];
    if !vals.iter().all(|v| v.is_finite()) || b.center.theta != 0.0 {
        return None;
    }
    let lo = |c: f64, s: f64| (c - s / 2.0).round();
    let hi = |c: f64, s: f64| (c + s / 2.0).round();
    let (x0, y0, x1, y1) = (
        lo(cx, b.size_x),
        lo(cy, b.size_y),
        hi(cx, b.size_x),
        hi(cy, b.size_y),
    );
    let ok = |v: f64| (0.0..=u32::MAX as f64).contains(&v);
    (ok(x0) && ok(y0) && x1 >= x0 && y1 >= y0 && ok(x1) && ok(y1)).then_some(PixelBox {
        x0: x0 as u32,
        y0: y0 as u32,
        x1: x1 as u32,
        y1: y1 as u32,
    })
}

/// `vision_msgs/msg/Detection2DArray` of one frame: the pixel boxes (see
/// [`bounding_box_2d`]) with the same hypotheses as [`detections_3d`].
pub fn detections_2d(
    frame: &FrameHeader,
    dets: &[Detection],
    frame_id: &str,
) -> Result<Detection2DArray, String> {
    let header = header(frame, frame_id)?;
    let detections = dets
        .iter()
        .map(|d| Detection2D {
            header: header.clone(),
            results: vec![hypothesis(d)],
            bbox: bounding_box_2d(&d.bbox),
            id: String::new(),
        })
        .collect();
    Ok(Detection2DArray { header, detections })
}

/// The frame's depth as `sensor_msgs/msg/Image` `16UC1` millimetres (as `depthflow record`
/// writes it).
pub fn depth_image(frame: &FrameHeader, depth: &[u16], frame_id: &str) -> Result<Image, String> {
    depthflow_bag::msgs::depth_image(
        frame.capture_wall_ns,
        frame_id,
        (frame.width, frame.height),
        frame.depth_unit_m,
        depth,
    )
}

/// The frame's `sensor_msgs/msg/CameraInfo` (its intrinsics, no distortion).
pub fn camera_info(frame: &FrameHeader, frame_id: &str) -> Result<CameraInfo, String> {
    depthflow_bag::msgs::camera_info(
        frame.capture_wall_ns,
        frame_id,
        (frame.width, frame.height),
        Intrinsics {
            fx: frame.fx,
            fy: frame.fy,
            cx: frame.cx,
            cy: frame.cy,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use depthflow_bag::msgs::{decode, encode};

    fn frame() -> FrameHeader {
        let mut f = FrameHeader {
            width: 640,
            height: 480,
            capture_wall_ns: 1_700_000_000_123_456_789,
            ..Default::default()
        };
        f.set_intrinsics(Intrinsics::WASHINGTON);
        f
    }

    fn detection(class: &str, class_id: i32) -> Detection {
        let mut d = Detection {
            label: 3,
            class_id,
            score: 0.8125,
            bbox: PixelBox {
                x0: 10,
                y0: 21,
                x1: 55,
                y1: 90,
            },
            centroid: [0.1, -0.05, 0.9],
            extent: [0.07, 0.12, 0.06],
            ..Default::default()
        };
        d.set_class_name(class);
        d
    }

    #[test]
    fn detections_carry_class_score_boxes_and_stamp() {
        let dets = [detection("coffee_mug", 2), detection("unknown", -1)];
        let d3 = detections_3d(&frame(), &dets, "cam").unwrap();
        assert_eq!(d3.header.stamp.sec, 1_700_000_000);
        assert_eq!(d3.header.stamp.nanosec, 123_456_789);
        assert_eq!(d3.header.frame_id, "cam");
        assert_eq!(d3.detections.len(), 2);
        let h = &d3.detections[0].results[0].hypothesis;
        assert_eq!((h.class_id.as_str(), h.score), ("coffee_mug", 0.8125));
        assert_eq!(d3.detections[1].results[0].hypothesis.class_id, "unknown");
        let b = &d3.detections[0].bbox;
        assert_eq!(b.center.position.z, 0.9f32 as f64);
        assert_eq!(b.size.y, 0.12f32 as f64);
        assert_eq!(b.center.orientation.w, 1.0);
        let d2 = detections_2d(&frame(), &dets, "cam").unwrap();
        let b = d2.detections[0].bbox;
        assert_eq!(
            (b.center.position.x, b.center.position.y, b.size_x, b.size_y),
            (32.5, 55.5, 45.0, 69.0)
        );
        assert_eq!(pixel_box(&b), Some(dets[0].bbox));
        // CDR round trips (what goes on the wire decodes to the same message)
        let back: Detection3DArray = decode(&encode(&d3, 1024).unwrap()).unwrap();
        assert_eq!(back, d3);
        let back: Detection2DArray = decode(&encode(&d2, 1024).unwrap()).unwrap();
        assert_eq!(back, d2);
    }

    #[test]
    fn pixel_boxes_round_trip_exactly() {
        for (x0, y0, x1, y1) in [(0, 0, 1, 1), (0, 0, 640, 480), (7, 3, 8, 100), (5, 5, 5, 5)] {
            let b = PixelBox { x0, y0, x1, y1 };
            assert_eq!(pixel_box(&bounding_box_2d(&b)), Some(b));
        }
        let mut rotated = bounding_box_2d(&PixelBox::default());
        rotated.center.theta = 0.1;
        assert_eq!(pixel_box(&rotated), None);
    }

    #[test]
    fn depth_and_camera_info_follow_the_frame() {
        let mut f = frame();
        f.width = 4;
        f.height = 2;
        f.depth_unit_m = 0.0002;
        let img = depth_image(&f, &[5000, 0, 5003, 1, 2, 3, 4, 5], "cam").unwrap();
        assert_eq!((img.encoding.as_str(), img.step), ("16UC1", 8));
        assert_eq!(&img.data[..6], &[0xe8, 0x03, 0, 0, 0xe9, 0x03]);
        let ci = camera_info(&f, "cam").unwrap();
        assert_eq!((ci.width, ci.height), (4, 2));
        assert_eq!(ci.k[0], Intrinsics::WASHINGTON.fx);
        assert_eq!(ci.header.stamp, img.header.stamp);
        assert!(depth_image(&f, &[1, 2, 3], "cam").is_err());
        f.capture_wall_ns = u64::MAX;
        assert!(camera_info(&f, "cam").is_err());
    }
}
