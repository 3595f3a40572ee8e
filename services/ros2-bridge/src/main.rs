//! `depthflow-ros2`: the ROS 2 bridge node (see the library's documentation). `depthflow up
//! --ros2` starts and supervises it; by hand: `depthflow-ros2 --prefix P [--config TOML]`
//! beside a running graph.

use anyhow::{Context, anyhow, bail};
use clap::Parser;
use depthflow_contract::{
    Detection, DetectionsHeader, Edge, EdgeHeader, FrameHeader, Qos, StageId, validate_detections,
};
use depthflow_ros2::dds::{Publisher, Ros2Node};
use depthflow_ros2::msgs::{self, CameraInfo, Detection2DArray, Detection3DArray, Image};
use depthflow_ros2::{Discovery, convert};
use depthflow_ros2_bridge::{BridgeConfig, TopicConfig};
use depthflow_runtime::{StageArgs, StageProcess, Tap, init_tracing, mono_ns};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

#[derive(Parser)]
#[command(name = "depthflow-ros2", about = "depthflow's ROS 2 bridge node")]
struct Args {
    /// `--config` is the manifest's `[ros2]` table (TOML).
    #[command(flatten)]
    stage: StageArgs,
    /// QoS of the detections edge (as the graph runs it), or `off`.
    #[arg(long, default_value = "lossless")]
    detections_qos: String,
    /// The depth edge to publish: `clean_depth`, `raw_depth`, or `off`.
    #[arg(long, default_value = "clean_depth")]
    depth_edge: String,
    /// QoS of the depth edge.
    #[arg(long, default_value_t = Qos::Lossless)]
    depth_qos: Qos,
}

/// One frame's detections, copied out of shared memory.
struct DetFrame {
    frame: FrameHeader,
    dets: Vec<Detection>,
    received_ns: u64,
}

/// One frame's depth, copied out of shared memory.
struct DepthFrame {
    frame: FrameHeader,
    depth: Vec<u16>,
    received_ns: u64,
}

/// The newest frame of each edge not yet published (latest wins: a newer one replaces it).
#[derive(Default)]
struct Slots {
    det: Option<DetFrame>,
    depth: Option<DepthFrame>,
    stop: bool,
}

#[derive(Default)]
struct Shared {
    slots: Mutex<Slots>,
    wake: Condvar,
}

/// What the publishing thread did with a frame of `edge`.
enum Report {
    Published {
        edge: Edge,
        received_ns: u64,
        sent_ns: u64,
        capture_ns: u64,
    },
    Failed {
        edge: Edge,
        sequence: u64,
        reason: String,
    },
}

/// The ROS 2 publishers of the enabled topics.
struct Publishers {
    det3: Option<Publisher<Detection3DArray>>,
    det2: Option<Publisher<Detection2DArray>>,
    depth: Option<Publisher<Image>>,
    info: Option<Publisher<CameraInfo>>,
    frame_id: String,
}

fn publisher<M: serde::Serialize>(
    node: &mut Ros2Node,
    t: &TopicConfig,
    ty: msgs::TypeName,
) -> anyhow::Result<Option<Publisher<M>>> {
    if !t.enabled {
        return Ok(None);
    }
    let p = node.publisher::<M>(&t.topic, ty, t.qos)?;
    tracing::info!("publishing {} ({}/msg/{}, {})", t.topic, ty.0, ty.1, t.qos);
    Ok(Some(p))
}

impl Publishers {
    fn open(node: &mut Ros2Node, c: &BridgeConfig) -> anyhow::Result<Publishers> {
        Ok(Publishers {
            det3: publisher(node, &c.detections, msgs::DETECTION_3D_ARRAY)?,
            det2: publisher(node, &c.detections_2d, msgs::DETECTION_2D_ARRAY)?,
            depth: publisher(node, &c.depth, msgs::IMAGE)?,
            info: publisher(node, &c.camera_info, msgs::CAMERA_INFO)?,
            frame_id: c.frame_id.clone(),
        })
    }

    fn detections(&self, d: &DetFrame) -> Result<(), String> {
        if let Some(p) = &self.det3 {
            let m = convert::detections_3d(&d.frame, &d.dets, &self.frame_id)?;
            p.publish(m)
                .map_err(|e| format!("publish 3-D detections: {e}"))?;
        }
        if let Some(p) = &self.det2 {
            let m = convert::detections_2d(&d.frame, &d.dets, &self.frame_id)?;
            p.publish(m)
                .map_err(|e| format!("publish 2-D detections: {e}"))?;
        }
        Ok(())
    }

    fn depth(&self, d: &DepthFrame) -> Result<(), String> {
        if let Some(p) = &self.info {
            let m = convert::camera_info(&d.frame, &self.frame_id)?;
            p.publish(m)
                .map_err(|e| format!("publish camera info: {e}"))?;
        }
        if let Some(p) = &self.depth {
            let m = convert::depth_image(&d.frame, &d.depth, &self.frame_id)?;
            p.publish(m).map_err(|e| format!("publish depth: {e}"))?;
        }
        Ok(())
    }
}

/// The publishing thread: owns the DDS node, waits for frames in the slots, publishes them.
fn publish_loop(
    shared: Arc<Shared>,
    config: BridgeConfig,
    node_name: String,
    ready: mpsc::Sender<anyhow::Result<Discovery>>,
    reports: mpsc::Sender<Report>,
) {
    let opened = Discovery::from_env()
        .map_err(anyhow::Error::from)
        .and_then(|d| {
            let mut node = Ros2Node::open(&node_name, d)?;
            let pubs = Publishers::open(&mut node, &config)?;
            Ok((node, pubs))
        });
    let (node, pubs) = match opened {
        Ok(v) => v,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _ = ready.send(Ok(node.discovery()));
    loop {
        let (det, depth) = {
            let Ok(mut s) = shared.slots.lock() else {
                return;
            };
            while s.det.is_none() && s.depth.is_none() && !s.stop {
                s = match shared.wake.wait(s) {
                    Ok(s) => s,
                    Err(_) => return,
                };
            }
            if s.det.is_none() && s.depth.is_none() {
                break; // stopping, and everything taken has been published
            }
            (s.det.take(), s.depth.take())
        };
        // Detections first: small, and what a robot acts on.
        if let Some(d) = det {
            let r = pubs.detections(&d);
            let _ = reports.send(report(Edge::Detections, &d.frame, d.received_ns, r));
        }
        if let Some(d) = depth {
            let r = pubs.depth(&d);
            let _ = reports.send(report(Edge::CleanDepth, &d.frame, d.received_ns, r));
        }
    }
    drop(pubs);
    drop(node);
}

fn report(edge: Edge, f: &FrameHeader, received_ns: u64, r: Result<(), String>) -> Report {
    match r {
        Ok(()) => Report::Published {
            edge,
            received_ns,
            sent_ns: mono_ns(),
            capture_ns: f.capture_mono_ns,
        },
        Err(reason) => Report::Failed {
            edge,
            sequence: f.sequence,
            reason,
        },
    }
}

/// Counts of the edge that is not the node's primary one (logged at exit).
#[derive(Default, Debug)]
struct SideCounts {
    taken: u64,
    published: u64,
    skipped: u64,
    failed: u64,
}

/// Counts what the publishing thread did with a frame: the primary edge's in the node's
/// stats (with its latency), the other edge's in `side`.
fn count_report(stage: &mut StageProcess, side: &mut SideCounts, primary: Edge, r: Report) {
    match r {
        Report::Published {
            edge,
            received_ns,
            sent_ns,
            capture_ns,
        } => {
            if edge == primary {
                stage.record_output(received_ns, sent_ns, capture_ns);
            } else {
                side.published += 1;
            }
        }
        Report::Failed {
            edge,
            sequence,
            reason,
        } => {
            tracing::warn!("frame {sequence} not published: {reason}");
            if edge == primary {
                stage.stats_mut().rejected += 1;
            } else {
                side.failed += 1;
            }
        }
    }
}

/// A ROS 2 node name from the service prefix: letters, digits and `_`, not starting with a
/// digit.
fn node_name(prefix: &str) -> String {
    let mut n: String = prefix
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if n.is_empty() || n.starts_with(|c: char| c.is_ascii_digit()) {
        n.insert_str(0, "depthflow_");
    }
    n
}

fn parse_qos(s: &str, what: &str) -> anyhow::Result<Option<Qos>> {
    match s {
        "off" => Ok(None),
        q => q.parse().map(Some).map_err(|e| anyhow!("--{what}: {e}")),
    }
}

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let table: toml::Table = toml::from_str(&args.stage.config).context("--config")?;
    let config = BridgeConfig::from_table(Some(&table)).map_err(|e| anyhow!(e))?;
    let det_qos =
        parse_qos(&args.detections_qos, "detections-qos")?.filter(|_| config.wants_detections());
    let depth_edge = match args.depth_edge.as_str() {
        "off" => None,
        e => match Edge::from_name(e) {
            Some(e @ (Edge::CleanDepth | Edge::RawDepth)) => Some(e),
            _ => bail!("--depth-edge `{e}`: clean_depth, raw_depth or off"),
        },
    }
    .filter(|_| config.wants_depth());
    if det_qos.is_none() && depth_edge.is_none() {
        bail!("nothing to publish: every topic is disabled or its edge is off");
    }

    let mut stage = StageProcess::named(StageId::External, "ros2", &args.stage)?;
    let prefix = args.stage.prefix.clone();
    let subs = args.stage.max_subscribers;
    let det_tap = det_qos
        .map(|q| {
            Tap::<Detection, DetectionsHeader>::open(
                stage.node(),
                &prefix,
                Edge::Detections,
                q,
                subs,
            )
        })
        .transpose()?;
    let depth_tap = depth_edge
        .map(|e| Tap::<u16, FrameHeader>::open(stage.node(), &prefix, e, args.depth_qos, subs))
        .transpose()?;

    let shared = Arc::new(Shared::default());
    let (ready_tx, ready_rx) = mpsc::channel();
    let (report_tx, reports) = mpsc::channel();
    let worker = {
        let (shared, config, name) = (shared.clone(), config.clone(), node_name(&prefix));
        std::thread::Builder::new()
            .name("ros2-publish".into())
            .spawn(move || publish_loop(shared, config, name, ready_tx, report_tx))
            .context("start the publishing thread")?
    };
    let discovery = ready_rx
        .recv_timeout(Duration::from_secs(30))
        .map_err(|_| anyhow!("the DDS node did not come up within 30 s"))??;
    tracing::info!(
        "ROS 2 bridge on DDS domain {}{}, frame id {}",
        discovery.domain_id,
        if discovery.localhost_only {
            " (this host only)"
        } else {
            ""
        },
        config.frame_id
    );

    // The primary edge (detections when published, else depth) is what the stats count.
    let primary = if det_tap.is_some() {
        Edge::Detections
    } else {
        Edge::CleanDepth
    };
    let mut side = SideCounts::default();
    let mut listeners = Vec::new();
    if let Some(t) = &det_tap {
        listeners.push(&t.listener);
    }
    if let Some(t) = &depth_tap {
        listeners.push(&t.listener);
    }
    let put = |slot_det: Option<DetFrame>, slot_depth: Option<DepthFrame>| -> (bool, bool) {
        let mut s = shared.slots.lock().expect("slots");
        let mut replaced = (false, false);
        if let Some(d) = slot_det {
            replaced.0 = s.det.replace(d).is_some();
        }
        if let Some(d) = slot_depth {
            replaced.1 = s.depth.replace(d).is_some();
        }
        shared.wake.notify_one();
        replaced
    };
    let run = stage.run(&listeners, |stage| {
        let mut count = |stage: &mut StageProcess, edge: Edge, taken: bool, skipped: bool| {
            let is_primary = (edge == Edge::Detections) == (primary == Edge::Detections);
            if is_primary {
                let s = stage.stats_mut();
                s.frames_in += taken as u64;
                s.dropped += skipped as u64;
            } else {
                side.taken += taken as u64;
                side.skipped += skipped as u64;
            }
        };
        if let Some(tap) = &det_tap {
            while let Some(s) = tap.receive()? {
                let valid = s.and_then(|s| {
                    validate_detections(s.user_header(), s.payload())
                        .map(|()| s)
                        .map_err(|e| format!("detections: {e}"))
                });
                match valid {
                    Ok(s) => {
                        let d = DetFrame {
                            frame: *s.user_header().frame(),
                            dets: s.payload().to_vec(),
                            received_ns: mono_ns(),
                        };
                        drop(s);
                        let (skipped, _) = put(Some(d), None);
                        count(stage, Edge::Detections, true, skipped);
                    }
                    Err(e) => {
                        tracing::warn!("rejected sample: {e}");
                        stage.stats_mut().rejected += 1;
                    }
                }
            }
        }
        if let Some(tap) = &depth_tap {
            while let Some(s) = tap.receive()? {
                match s {
                    Ok(s) => {
                        let d = DepthFrame {
                            frame: *s.user_header().frame(),
                            depth: s.payload().to_vec(),
                            received_ns: mono_ns(),
                        };
                        drop(s);
                        let (_, skipped) = put(None, Some(d));
                        count(stage, Edge::CleanDepth, true, skipped);
                    }
                    Err(e) => {
                        tracing::warn!("rejected sample: {e}");
                        stage.stats_mut().rejected += 1;
                    }
                }
            }
        }
        for r in reports.try_iter() {
            count_report(stage, &mut side, primary, r);
        }
        Ok(())
    });
    // Publish what was taken, then let the thread close the DDS node.
    if let Ok(mut s) = shared.slots.lock() {
        s.stop = true;
        shared.wake.notify_one();
    }
    let _ = worker.join();
    // What the thread published after the loop's last look (the last frames before the
    // stop) is counted too, in a last stats sample after the one the loop sent on stopping.
    for r in reports.try_iter() {
        count_report(&mut stage, &mut side, primary, r);
    }
    stage.publish_stats();
    let st = stage.stats();
    tracing::info!(
        "{}: {} taken, {} published, {} skipped (latest wins), {} rejected; {}: {side:?}",
        primary.name(),
        st.frames_in,
        st.frames_out,
        st.dropped,
        st.rejected,
        if primary == Edge::Detections {
            "depth"
        } else {
            "detections"
        }
    );
    run
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_names_follow_ros_rules() {
        assert_eq!(node_name("depthflow"), "depthflow");
        assert_eq!(node_name("dftest_ros2_12"), "dftest_ros2_12");
        assert_eq!(node_name("a/b-c"), "a_b_c");
        assert_eq!(node_name("7x"), "depthflow_7x");
    }
}
