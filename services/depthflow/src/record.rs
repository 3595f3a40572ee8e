//! `depthflow record --out run.mcap`: what flows on the graph, to MCAP in the schemas ROS 2
//! tools and Foxglove read: depth as `sensor_msgs/msg/Image` (16UC1, CDR) with
//! `sensor_msgs/msg/CameraInfo`, the label images, and the detections (see depthflow-bag).

use anyhow::{Context, anyhow};
use depthflow_bag::{BagWriter, DetectionRecord};
use depthflow_contract::{Detection, DetectionsHeader, Edge, FrameHeader, Qos, SegmentsHeader};
use depthflow_runtime::{Tap, termination_requested, tool_node};
use iceoryx2::prelude::*;
use std::path::Path;
use std::time::{Duration, Instant};

const FRAME_ID: &str = "camera_depth_optical_frame";

fn stamp(f: &FrameHeader) -> u64 {
    f.capture_wall_ns
}

pub fn record(
    out: &Path,
    prefix: &str,
    qos: Qos,
    frames: Option<u64>,
    seconds: Option<f64>,
) -> anyhow::Result<()> {
    let node = tool_node(&format!("record-{}", std::process::id()), None)?;
    let depth = Tap::<u16, FrameHeader>::open(&node, prefix, Edge::RawDepth, qos, 8)?;
    let segments = Tap::<u16, SegmentsHeader>::open(&node, prefix, Edge::Segments, qos, 8)?;
    let detections =
        Tap::<Detection, DetectionsHeader>::open(&node, prefix, Edge::Detections, qos, 8)?;
    let mut bag = BagWriter::create(out).with_context(|| format!("create {}", out.display()))?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("waitset: {e:?}"))?;
    let _g1 = waitset
        .attach_notification(&depth.listener)
        .map_err(|e| anyhow!("{e:?}"))?;
    let _g2 = waitset
        .attach_notification(&segments.listener)
        .map_err(|e| anyhow!("{e:?}"))?;
    let _g3 = waitset
        .attach_notification(&detections.listener)
        .map_err(|e| anyhow!("{e:?}"))?;
    let tick = waitset
        .attach_interval(Duration::from_millis(200))
        .map_err(|e| anyhow!("{e:?}"))?;
    let start = Instant::now();
    let (mut n_depth, mut n_labels, mut n_dets) = (0u64, 0u64, 0u64);
    let mut failure = None;
    let run = waitset.wait_and_process(|id| {
        let mut step = || -> anyhow::Result<bool> {
            while let Some(s) = depth.receive()? {
                let Ok(s) = s.map_err(|e| tracing::warn!("{e}")) else {
                    continue;
                };
                let f = s.user_header();
                bag.write_camera_info(
                    "/depthflow/camera_info",
                    stamp(f),
                    FRAME_ID,
                    f.width,
                    f.height,
                    f.intrinsics(),
                )?;
                bag.write_depth(
                    "/depthflow/depth",
                    stamp(f),
                    FRAME_ID,
                    f.width,
                    f.height,
                    f.depth_unit_m,
                    s.payload(),
                )?;
                n_depth += 1;
            }
            while let Some(s) = segments.receive()? {
                let Ok(s) = s.map_err(|e| tracing::warn!("{e}")) else {
                    continue;
                };
                let f = &s.user_header().frame;
                bag.write_labels(
                    "/depthflow/labels",
                    stamp(f),
                    FRAME_ID,
                    f.width,
                    f.height,
                    s.payload(),
                )?;
                n_labels += 1;
            }
            while let Some(s) = detections.receive()? {
                let Ok(s) = s.map_err(|e| tracing::warn!("{e}")) else {
                    continue;
                };
                let recs: Vec<DetectionRecord> =
                    s.payload().iter().map(DetectionRecord::from).collect();
                bag.write_detections(
                    "/depthflow/detections",
                    stamp(&s.user_header().frame),
                    FRAME_ID,
                    &recs,
                )?;
                n_dets += 1;
            }
            let _ = id.has_event_from(&tick);
            let enough = frames.is_some_and(|n| n_depth >= n)
                || seconds.is_some_and(|s| start.elapsed().as_secs_f64() >= s);
            Ok(!enough && !termination_requested())
        };
        match step() {
            Ok(true) => CallbackProgression::Continue,
            Ok(false) => CallbackProgression::Stop,
            Err(e) => {
                failure = Some(e);
                CallbackProgression::Stop
            }
        }
    });
    depthflow_runtime::note_waitset_result(&run);
    bag.finish()?;
    if let Some(e) = failure {
        return Err(e);
    }
    eprintln!(
        "recorded {n_depth} depth frames, {n_labels} label images, {n_dets} detection sets to {}",
        out.display()
    );
    Ok(())
}
