//! `ros2:/camera/depth/image_raw[?qos=best_effort|reliable&depth=N|all&info=TOPIC|none&fx=&fy=&cx=&cy=]`:
//! a live ROS 2 depth topic (`sensor_msgs/msg/Image`, `16UC1` millimetres, `mono16`, or
//! `32FC1` metres) from any ROS 2 camera driver on the DDS domain of `ROS_DOMAIN_ID` (see
//! `depthflow_ros2::Discovery` for the environment it reads).
//!
//! * Intrinsics come from the `sensor_msgs/msg/CameraInfo` topic beside the image topic
//!   (`/camera/depth/camera_info` for `/camera/depth/image_raw`, the image_transport
//!   convention; `info=` names another): the message with the image's stamp, else the latest
//!   one. `fx`, `fy`, `cx`, `cy` override its K; with all four given, or `info=none`, no
//!   camera info is needed. An image with no camera info within [`INFO_WAIT`] is skipped,
//!   with the reason, and counted.
//! * QoS (`qos`, `depth`): best effort, keep the last 5 by default (ROS 2's sensor-data
//!   profile, which matches reliable and best-effort publishers). While the graph is busy the
//!   reader keeps the newest `depth` images; `qos=reliable&depth=all` keeps every one
//!   (a recording played into the graph, the interop test).
//! * Each frame's capture time is the image's `header.stamp`, so everything downstream
//!   (the bridge's topics, `--out` files) carries the camera's stamp; its stem is
//!   `<topic's last name>_<index>`. Its monotonic capture time is its arrival here, dated
//!   back by its age by the wall clock (`FrameMeta::capture_age_ns`) when the stamp is no
//!   more than 5 s old and not from the future (else the stamp is another host's clock or a
//!   replayed recording's, and says nothing here): end-to-end latency runs from the camera.
//!
//! The stream is endless: the source waits for the next image in slices of [`WAIT`] and
//! says [`SourceError::Idle`] between them, so the ingest process still hears its signals.

use crate::util::{FrameParts, check_options, parse_option, safe_stem, spec_err};
use crate::{Frame, FrameMeta, Source, SourceError, SourceOptions, SourceSpec};
use depthflow_contract::Intrinsics;
use depthflow_ros2::dds::{Ros2Node, Subscription, mio1};
use depthflow_ros2::msgs::{self, CameraInfo, Image};
use depthflow_ros2::{Depth, Discovery, TopicQos};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// The longest one call of `next_frame` waits for an image.
pub const WAIT: Duration = Duration::from_millis(100);
/// A camera stamp older than this (or from the future) is not this host's clock.
const MAX_AGE_NS: u64 = 5_000_000_000;
/// How long an image waits for its first camera info.
pub const INFO_WAIT: Duration = Duration::from_secs(2);
/// Camera infos kept to match an image's stamp.
const INFOS_KEPT: usize = 32;

const IMAGES: mio1::Token = mio1::Token(0);
const INFOS: mio1::Token = mio1::Token(1);

pub fn open(spec: &SourceSpec, _opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    check_options(spec, &["qos", "depth", "info", "fx", "fy", "cx", "cy"])?;
    let topic = spec.path.clone();
    if !topic.starts_with('/') || topic.ends_with('/') || topic.contains("//") {
        return Err(spec_err(
            spec,
            "the path is an absolute ROS 2 topic name, e.g. `ros2:/camera/depth/image_raw`",
        ));
    }
    let mut qos = TopicQos::SENSOR_DATA;
    if let Some(q) = spec.option("qos") {
        qos.reliability = q.parse().map_err(|e: String| spec_err(spec, e))?;
    }
    if let Some(d) = spec.option("depth") {
        qos.depth = d.parse().map_err(|e: String| spec_err(spec, e))?;
    }
    let k = [
        parse_option::<f64>(spec, "fx")?,
        parse_option::<f64>(spec, "fy")?,
        parse_option::<f64>(spec, "cx")?,
        parse_option::<f64>(spec, "cy")?,
    ];
    let info_topic = match spec.option("info") {
        Some("none") => None,
        Some(t) => Some(t.to_string()),
        None if k.iter().all(Option::is_some) => None,
        None => Some(format!("{}/camera_info", depthflow_bag::namespace(&topic))),
    };
    if info_topic.is_none() && !k.iter().all(Option::is_some) {
        return Err(spec_err(spec, "`info=none` needs fx, fy, cx and cy"));
    }
    let discovery = Discovery::from_env().map_err(|e| spec_err(spec, e.to_string()))?;
    let dds = |e: depthflow_ros2::Ros2Error| spec_err(spec, e.to_string());
    let mut node = Ros2Node::open("depthflow_ingest", discovery).map_err(dds)?;
    let mut images = node
        .subscription::<Image>(&topic, msgs::IMAGE, qos)
        .map_err(dds)?;
    // Camera info is small and drained at once: keep enough to match stamps.
    let info_qos = TopicQos {
        depth: Depth::Last(INFOS_KEPT as u32),
        ..qos
    };
    let mut infos = match &info_topic {
        Some(t) => Some(
            node.subscription::<CameraInfo>(t, msgs::CAMERA_INFO, info_qos)
                .map_err(dds)?,
        ),
        None => None,
    };
    let poll = mio1::Poll::new().map_err(|e| spec_err(spec, format!("poll: {e}")))?;
    let reg = |e: std::io::Error| spec_err(spec, format!("poll: {e}"));
    poll.registry()
        .register(&mut images, IMAGES, mio1::Interest::READABLE)
        .map_err(reg)?;
    if let Some(i) = infos.as_mut() {
        poll.registry()
            .register(i, INFOS, mio1::Interest::READABLE)
            .map_err(reg)?;
    }
    tracing::info!(
        "ROS 2 source {topic} ({qos}), camera info {}",
        info_topic.as_deref().unwrap_or("not used")
    );
    let name = safe_stem(topic.rsplit('/').next().unwrap_or("image"));
    Ok(Box::new(Ros2Source {
        spec: spec.to_string(),
        topic,
        info_topic,
        images,
        infos,
        poll,
        events: mio1::Events::with_capacity(8),
        known: VecDeque::new(),
        pending: None,
        overrides: k,
        name,
        index: 0,
        _node: node,
    }))
}

/// When an image was taken from the reader: for its wait for camera info and its capture time.
#[derive(Debug, Clone, Copy)]
struct Arrival {
    at: Instant,
    mono_ns: u64,
    wall_ns: u64,
}

impl Arrival {
    fn now() -> Arrival {
        Arrival {
            at: Instant::now(),
            mono_ns: depthflow_runtime::mono_ns(),
            wall_ns: depthflow_runtime::wall_ns(),
        }
    }

    /// How long before its arrival an image stamped `stamp_ns` was captured, when the stamp
    /// can be trusted to be this host's clock.
    fn age_ns(&self, stamp_ns: u64) -> Option<u64> {
        self.wall_ns
            .checked_sub(stamp_ns)
            .filter(|&age| age <= MAX_AGE_NS)
    }
}

/// One camera info: its stamp, size and intrinsics.
#[derive(Debug, Clone, Copy)]
struct Info {
    stamp_ns: Option<u64>,
    size: (u32, u32),
    k: Option<Intrinsics>,
}

struct Ros2Source {
    spec: String,
    topic: String,
    info_topic: Option<String>,
    images: Subscription<Image>,
    infos: Option<Subscription<CameraInfo>>,
    poll: mio1::Poll,
    events: mio1::Events,
    /// The newest camera infos, oldest first.
    known: VecDeque<Info>,
    /// An image waiting for its camera info, and when it arrived.
    pending: Option<(Image, Arrival)>,
    overrides: [Option<f64>; 4],
    name: String,
    index: u32,
    // Last: the subscriptions above belong to it.
    _node: Ros2Node,
}

// SAFETY of Send is the compiler's: every field is Send (the check below fails the build
// otherwise); the source is used by one thread at a time.
const _: fn() = || {
    fn send<T: Send>() {}
    send::<Ros2Source>();
};

impl Ros2Source {
    fn err(&self, reason: String) -> SourceError {
        SourceError::Other(format!("{}: {reason}", self.spec))
    }

    /// Takes every camera info that has arrived.
    fn drain_infos(&mut self) {
        let Some(sub) = &self.infos else {
            return;
        };
        loop {
            match sub.take() {
                Ok(Some((ci, _))) => {
                    let info = Info {
                        stamp_ns: ci.header.stamp.to_ns().ok(),
                        size: (ci.width, ci.height),
                        k: msgs::intrinsics_from_k(&ci.k),
                    };
                    if self.known.len() == INFOS_KEPT {
                        self.known.pop_front();
                    }
                    self.known.push_back(info);
                }
                Ok(None) => return,
                Err(e) => {
                    // A message that does not decode is not a camera info; the next may be.
                    tracing::warn!(
                        "{}: camera info not read: {e}",
                        self.info_topic.as_deref().unwrap_or("")
                    );
                }
            }
        }
    }

    /// The next image from the reader, if one has arrived; undecodable ones are errors.
    fn take_image(&mut self) -> Option<Result<Image, SourceError>> {
        match self.images.take() {
            Ok(Some((img, _))) => Some(Ok(img)),
            Ok(None) => None,
            Err(e) => Some(Err(
                self.err(format!("{}: message not read: {e}", self.topic))
            )),
        }
    }

    /// The intrinsics for an image: the overrides, on the camera info with the image's
    /// stamp, else on the latest one; `Err` when the camera info does not fit the image.
    fn intrinsics(&self, img: &Image, stamp_ns: u64) -> Option<Result<Intrinsics, String>> {
        let [fx, fy, cx, cy] = self.overrides;
        if let [Some(fx), Some(fy), Some(cx), Some(cy)] = self.overrides {
            return Some(Ok(Intrinsics { fx, fy, cx, cy }));
        }
        let info = self
            .known
            .iter()
            .rev()
            .find(|i| i.stamp_ns == Some(stamp_ns))
            .or(self.known.back())?;
        if info.size != (img.width, img.height) {
            return Some(Err(format!(
                "camera info is {}x{}, the image {}x{} (binning and ROI are not supported)",
                info.size.0, info.size.1, img.width, img.height
            )));
        }
        let Some(k) = info.k else {
            return Some(Err(
                "camera info has no usable K (an uncalibrated camera?): give fx, fy, cx, cy".into(),
            ));
        };
        Some(Ok(Intrinsics {
            fx: fx.unwrap_or(k.fx),
            fy: fy.unwrap_or(k.fy),
            cx: cx.unwrap_or(k.cx),
            cy: cy.unwrap_or(k.cy),
        }))
    }

    /// The frame of `img`, or why it is skipped; `None` while it waits for camera info.
    fn frame(&mut self, img: &Image, arrival: Arrival) -> Option<Result<Frame, SourceError>> {
        let stamp_ns = match img.header.stamp.to_ns() {
            Ok(t) => t,
            Err(e) => return Some(Err(self.err(e))),
        };
        let k = match self.intrinsics(img, stamp_ns) {
            Some(Ok(k)) => k,
            Some(Err(e)) => return Some(Err(self.err(e))),
            None if arrival.at.elapsed() < INFO_WAIT => return None,
            None => {
                return Some(Err(self.err(format!(
                    "no camera info on {} within {INFO_WAIT:?} (give fx, fy, cx, cy to go \
                     without)",
                    self.info_topic.as_deref().unwrap_or("")
                ))));
            }
        };
        let (depth, unit) = match msgs::image_depth(
            img.width,
            img.height,
            &img.encoding,
            img.is_bigendian != 0,
            img.step,
            &img.data,
        ) {
            Ok(d) => d,
            Err(e) => return Some(Err(self.err(e))),
        };
        let i = self.index;
        self.index = self.index.wrapping_add(1);
        let mut frame = FrameParts {
            stem: format!("{}_{i:06}", self.name),
            width: img.width,
            height: img.height,
            intrinsics: k,
            depth_unit_m: unit,
            depth,
            meta: FrameMeta {
                frame: Some(i),
                timestamp_ns: Some(stamp_ns),
                capture_age_ns: arrival.age_ns(stamp_ns),
                ..Default::default()
            },
            truth: None,
        }
        .into_frame();
        // A live source sets when the frame arrived (ingest dates it back by its age).
        frame.header.capture_mono_ns = arrival.mono_ns;
        Some(Ok(frame))
    }
}

impl Source for Ros2Source {
    /// The next image's frame, or [`SourceError::Idle`] when none came within [`WAIT`].
    fn next_frame(&mut self) -> Option<Result<Frame, SourceError>> {
        let until = Instant::now() + WAIT;
        loop {
            self.drain_infos();
            if self.pending.is_none() {
                match self.take_image() {
                    Some(Ok(img)) => self.pending = Some((img, Arrival::now())),
                    Some(Err(e)) => return Some(Err(e)),
                    None => {}
                }
            }
            if let Some((img, arrival)) = self.pending.take() {
                match self.frame(&img, arrival) {
                    Some(r) => return Some(r),
                    None => self.pending = Some((img, arrival)),
                }
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Some(Err(SourceError::Idle));
            }
            // Edge-triggered: the loop above has read everything that had arrived. A pending
            // image is looked at again within 50 ms for its wait to run out.
            let wait = if self.pending.is_some() {
                left.min(Duration::from_millis(50))
            } else {
                left
            };
            if let Err(e) = self.poll.poll(&mut self.events, Some(wait))
                && e.kind() != std::io::ErrorKind::Interrupted
            {
                return Some(Err(self.err(format!("poll: {e}"))));
            }
        }
    }
}
