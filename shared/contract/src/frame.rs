use crate::{
    ContractError, FORMAT_VERSION, MAX_DIMENSION, MAX_HOPS, STEM_LEN, read_fixed_str,
    write_fixed_str,
};
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

/// The stages of the graph. The numeric id travels in [`HopStamp::stage`]; a swapped-in
/// process in another language uses the id of the stage it replaces, or [`StageId::External`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[repr(u16)]
pub enum StageId {
    Ingest = 1,
    Preprocess = 2,
    Segment = 3,
    Descriptor = 4,
    Reduce = 5,
    Classify = 6,
    External = 100,
}

impl StageId {
    /// The six stages in graph order.
    pub const PIPELINE: [StageId; 6] = [
        StageId::Ingest,
        StageId::Preprocess,
        StageId::Segment,
        StageId::Descriptor,
        StageId::Reduce,
        StageId::Classify,
    ];

    pub fn name(self) -> &'static str {
        match self {
            StageId::Ingest => "ingest",
            StageId::Preprocess => "preprocess",
            StageId::Segment => "segment",
            StageId::Descriptor => "descriptor",
            StageId::Reduce => "reduce",
            StageId::Classify => "classify",
            StageId::External => "external",
        }
    }

    pub fn from_name(name: &str) -> Option<StageId> {
        Self::PIPELINE
            .into_iter()
            .chain([StageId::External])
            .find(|s| s.name() == name)
    }

    pub fn from_u16(v: u16) -> Option<StageId> {
        Self::PIPELINE
            .into_iter()
            .chain([StageId::External])
            .find(|s| *s as u16 == v)
    }

    /// The edge this stage publishes.
    pub fn output(self) -> Option<Edge> {
        match self {
            StageId::Ingest => Some(Edge::RawDepth),
            StageId::Preprocess => Some(Edge::CleanDepth),
            StageId::Segment => Some(Edge::Segments),
            StageId::Descriptor => Some(Edge::Descriptors),
            StageId::Reduce => Some(Edge::Embeddings),
            StageId::Classify => Some(Edge::Detections),
            StageId::External => None,
        }
    }
}

/// The services of the graph. Each is a pub-sub service plus an event service of the same name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Edge {
    /// `[u16]` depth counts, header [`FrameHeader`].
    RawDepth,
    /// `[u16]` depth counts after hole filling and low-pass filtering, header [`FrameHeader`].
    CleanDepth,
    /// `[u16]` label image, header [`crate::SegmentsHeader`].
    Segments,
    /// `[f32]` one descriptor per object segment, header [`crate::VectorsHeader`].
    Descriptors,
    /// `[f32]` one embedding per object segment, header [`crate::VectorsHeader`].
    Embeddings,
    /// `[crate::Detection]`, header [`crate::DetectionsHeader`].
    Detections,
    /// `[u16]` ground-truth instance image of synthetic frames, header [`crate::GroundTruthHeader`].
    GroundTruth,
    /// `[crate::StageStats]` (one element), header `()`: 1 Hz per stage replica.
    Stats,
}

impl Edge {
    pub const ALL: [Edge; 8] = [
        Edge::RawDepth,
        Edge::CleanDepth,
        Edge::Segments,
        Edge::Descriptors,
        Edge::Embeddings,
        Edge::Detections,
        Edge::GroundTruth,
        Edge::Stats,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Edge::RawDepth => "raw_depth",
            Edge::CleanDepth => "clean_depth",
            Edge::Segments => "segments",
            Edge::Descriptors => "descriptors",
            Edge::Embeddings => "embeddings",
            Edge::Detections => "detections",
            Edge::GroundTruth => "ground_truth",
            Edge::Stats => "stats",
        }
    }

    pub fn from_name(name: &str) -> Option<Edge> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }

    /// `<prefix>/<edge>`, e.g. `depthflow/raw_depth`. Two pipelines with different prefixes
    /// share nothing.
    pub fn service_name(self, prefix: &str) -> String {
        format!("{prefix}/{}", self.name())
    }
}

/// Event ids on an edge's event service. A publisher notifies [`EVENT_SAMPLE`] after each
/// send; the service emits [`EVENT_PUBLISHER_CREATED`] by itself when a publisher's notifier
/// appears, which wakes idle subscribers so they connect to the new publisher before its
/// queue to them fills (iceoryx2 drops a sample for a subscriber that has not yet connected
/// once its queue is full, even on a lossless edge).
pub const EVENT_SAMPLE: usize = 0;
pub const EVENT_PUBLISHER_CREATED: usize = 1;

/// The launcher's control event service, `<prefix>/control`: a source started with
/// `--wait-start` publishes nothing until it sees [`EVENT_START`] there, so every stage and
/// the launcher's own tap are connected before the first frame. On
/// [`EVENT_END_OF_STREAM`] a source stops publishing after the frame in hand and behaves as
/// if its input had ended: it reports `finished` and stays up, so the frames it has sent stay
/// readable while the stages downstream drain them (the launcher's Ctrl-C).
pub fn control_service_name(prefix: &str) -> String {
    format!("{prefix}/control")
}
pub const EVENT_START: usize = 1;
pub const EVENT_END_OF_STREAM: usize = 2;

/// Delivery policy of one edge. Both ends of an edge must agree (it is a property of the
/// iceoryx2 service), so the launcher hands the same value to publisher and subscribers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Qos {
    /// Backpressure: the publisher waits until every subscriber has room. No frame is lost.
    #[default]
    Lossless,
    /// Newest wins: a full subscriber queue drops its oldest sample; drops are counted.
    Latest,
}

impl std::str::FromStr for Qos {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "lossless" => Ok(Qos::Lossless),
            "latest" => Ok(Qos::Latest),
            other => Err(format!("unknown qos `{other}` (lossless|latest)")),
        }
    }
}

impl std::fmt::Display for Qos {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Qos::Lossless => "lossless",
            Qos::Latest => "latest",
        })
    }
}

/// One stage's passage of a frame: when the stage took it and when it published its output.
/// `received_ns - previous.sent_ns` is the hop's queueing time, `sent_ns - received_ns` the
/// stage's processing time. Clock: `CLOCK_MONOTONIC`, shared by all processes of one machine.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("depthflow::HopStamp")]
pub struct HopStamp {
    pub stage: u16,
    pub replica: u16,
    pub reserved: u32,
    pub received_ns: u64,
    pub sent_ns: u64,
}

/// Flag: the frame carries ground truth on the [`Edge::GroundTruth`] side service.
pub const FLAG_HAS_GROUND_TRUTH: u32 = 1;
/// Flag: [`FrameHeader::device_stamp`] holds the sensor's own time stamp of the frame.
pub const FLAG_DEVICE_STAMP: u32 = 2;

/// The header that begins every sample on every frame edge.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("depthflow::FrameHeader")]
pub struct FrameHeader {
    /// [`FORMAT_VERSION`] of the writer.
    pub version: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Frame sequence, 0-based, assigned by ingest; unique within one run of a source.
    pub sequence: u64,
    /// Which source produced the frame (a hash of the source spec).
    pub source_id: u64,
    /// Capture time, `CLOCK_MONOTONIC` ns (for latency).
    pub capture_mono_ns: u64,
    /// Capture time, wall clock ns since the Unix epoch (the recording's own stamp on replay).
    pub capture_wall_ns: u64,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Metres per depth count (0.001 for millimetres, 0.0002 for TUM).
    pub depth_unit_m: f64,
    pub hop_count: u32,
    /// The sensor's own clock at the frame, raw, where the source has one
    /// ([`FLAG_DEVICE_STAMP`] set): a Kinect v1 counts at 60 MHz and wraps every 71.6 s.
    /// 0 otherwise. (Reserved, always 0, before; the layout is unchanged.)
    pub device_stamp: u32,
    pub hops: [HopStamp; MAX_HOPS],
    /// The frame's name (file stem), NUL padded: `--out` files are named after it.
    pub stem: [u8; STEM_LEN],
}

impl Default for FrameHeader {
    fn default() -> Self {
        Self {
            version: FORMAT_VERSION,
            flags: 0,
            sequence: 0,
            source_id: 0,
            capture_mono_ns: 0,
            capture_wall_ns: 0,
            width: 0,
            height: 0,
            fx: 0.0,
            fy: 0.0,
            cx: 0.0,
            cy: 0.0,
            depth_unit_m: 0.001,
            hop_count: 0,
            device_stamp: 0,
            hops: [HopStamp::default(); MAX_HOPS],
            stem: [0; STEM_LEN],
        }
    }
}

impl FrameHeader {
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn stem(&self) -> String {
        read_fixed_str(&self.stem)
    }

    pub fn set_stem(&mut self, stem: &str) {
        write_fixed_str(&mut self.stem, stem);
    }

    /// The valid hop stamps (clamped: never trust `hop_count` for indexing).
    pub fn hops(&self) -> &[HopStamp] {
        &self.hops[..(self.hop_count as usize).min(MAX_HOPS)]
    }

    /// Appends a stamp; when full the oldest non-ingest stamp is dropped so the source stamp
    /// and the newest hops survive.
    pub fn push_hop(&mut self, hop: HopStamp) {
        let n = (self.hop_count as usize).min(MAX_HOPS);
        if n < MAX_HOPS {
            self.hops[n] = hop;
            self.hop_count = n as u32 + 1;
        } else {
            self.hops.copy_within(2.., 1);
            self.hops[MAX_HOPS - 1] = hop;
            self.hop_count = MAX_HOPS as u32;
        }
    }

    /// Sent stamp of the last hop (the upstream publisher), if any.
    pub fn last_sent_ns(&self) -> Option<u64> {
        self.hops().last().map(|h| h.sent_ns)
    }

    /// Checks everything a receiver relies on. `payload_len` is in elements.
    pub fn validate(&self) -> Result<(), ContractError> {
        if self.version != FORMAT_VERSION {
            return Err(ContractError::Version {
                found: self.version,
                expected: FORMAT_VERSION,
            });
        }
        if self.width == 0
            || self.height == 0
            || self.width > MAX_DIMENSION
            || self.height > MAX_DIMENSION
        {
            return Err(ContractError::Dimensions {
                width: self.width,
                height: self.height,
                max: MAX_DIMENSION,
            });
        }
        if self.hop_count as usize > MAX_HOPS {
            return Err(ContractError::HopCount(self.hop_count));
        }
        if !(self.depth_unit_m.is_finite() && self.depth_unit_m > 0.0) {
            return Err(ContractError::DepthUnit(self.depth_unit_m));
        }
        let ok = |v: f64| v.is_finite();
        if !(ok(self.fx) && ok(self.fy) && ok(self.cx) && ok(self.cy))
            || self.fx <= 0.0
            || self.fy <= 0.0
        {
            return Err(ContractError::Intrinsics {
                fx: self.fx,
                fy: self.fy,
                cx: self.cx,
                cy: self.cy,
            });
        }
        Ok(())
    }

    /// Validation of a depth edge (`[u16]` of `width * height`).
    pub fn validate_depth(&self, payload_len: usize) -> Result<(), ContractError> {
        self.validate()?;
        expect_len(payload_len, self.pixel_count())
    }

    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }

    pub fn set_intrinsics(&mut self, k: Intrinsics) {
        self.fx = k.fx;
        self.fy = k.fy;
        self.cx = k.cx;
        self.cy = k.cy;
    }
}

pub(crate) fn expect_len(found: usize, expected: usize) -> Result<(), ContractError> {
    if found == expected {
        Ok(())
    } else {
        Err(ContractError::PayloadLength { found, expected })
    }
}

/// Pinhole intrinsics in pixels (0-based pixel centres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Kinect v1 as the Washington datasets give it (cx, cy there are 1-based: 320, 240).
    pub const WASHINGTON: Intrinsics = Intrinsics {
        fx: 570.3,
        fy: 570.3,
        cx: 319.0,
        cy: 239.0,
    };
    /// TUM RGB-D freiburg1.
    pub const TUM_FR1: Intrinsics = Intrinsics {
        fx: 517.3,
        fy: 516.5,
        cx: 318.6,
        cy: 255.3,
    };
    /// TUM's "ROS default" intrinsics, given for the fr1-desk frames in `../shared/data`.
    pub const TUM_DEFAULT: Intrinsics = Intrinsics {
        fx: 520.9,
        fy: 521.0,
        cx: 325.1,
        cy: 249.7,
    };
    /// The Kinect room sequence.
    pub const KINECT_ROOM: Intrinsics = Intrinsics {
        fx: 518.0,
        fy: 519.0,
        cx: 325.5,
        cy: 253.5,
    };
    /// NYU Depth v2.
    pub const NYU: Intrinsics = Intrinsics {
        fx: 518.857_9,
        fy: 519.469_6,
        cx: 325.582_4,
        cy: 253.736_2,
    };

    /// Scales the intrinsics to another resolution of the same camera.
    pub fn scaled(self, sx: f64, sy: f64) -> Intrinsics {
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }
}

/// Anything that can stand first in a frame edge's user header.
pub trait EdgeHeader: Copy + std::fmt::Debug + ZeroCopySend + 'static {
    fn frame(&self) -> &FrameHeader;
    fn frame_mut(&mut self) -> &mut FrameHeader;
    /// Checks the header against the payload (`payload_len` in elements).
    fn validate(&self, payload_len: usize) -> Result<(), ContractError>;
}

impl EdgeHeader for FrameHeader {
    fn frame(&self) -> &FrameHeader {
        self
    }
    fn frame_mut(&mut self) -> &mut FrameHeader {
        self
    }
    fn validate(&self, payload_len: usize) -> Result<(), ContractError> {
        self.validate_depth(payload_len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> FrameHeader {
        let mut h = FrameHeader {
            width: 4,
            height: 3,
            ..Default::default()
        };
        h.set_intrinsics(Intrinsics::WASHINGTON);
        h
    }

    #[test]
    fn valid_depth_header_passes_and_wrong_length_fails() {
        let h = header();
        assert_eq!(h.validate_depth(12), Ok(()));
        assert_eq!(
            h.validate_depth(11),
            Err(ContractError::PayloadLength {
                found: 11,
                expected: 12
            })
        );
    }

    #[test]
    fn corrupt_fields_are_named() {
        let mut h = header();
        h.version = 99;
        assert!(matches!(h.validate(), Err(ContractError::Version { .. })));
        let mut h = header();
        h.width = 0;
        assert!(matches!(
            h.validate(),
            Err(ContractError::Dimensions { .. })
        ));
        let mut h = header();
        h.hop_count = 200;
        assert!(matches!(h.validate(), Err(ContractError::HopCount(200))));
        let mut h = header();
        h.depth_unit_m = f64::NAN;
        assert!(matches!(h.validate(), Err(ContractError::DepthUnit(_))));
        let mut h = header();
        h.fx = -1.0;
        assert!(matches!(
            h.validate(),
            Err(ContractError::Intrinsics { .. })
        ));
    }

    #[test]
    fn hops_keep_source_and_newest_when_full() {
        let mut h = header();
        for i in 0..(MAX_HOPS as u16 + 3) {
            h.push_hop(HopStamp {
                stage: i,
                ..Default::default()
            });
        }
        assert_eq!(h.hops().len(), MAX_HOPS);
        assert_eq!(h.hops()[0].stage, 0);
        assert_eq!(h.hops()[MAX_HOPS - 1].stage, MAX_HOPS as u16 + 2);
    }

    #[test]
    fn names_round_trip() {
        for s in StageId::PIPELINE {
            assert_eq!(StageId::from_name(s.name()), Some(s));
            assert_eq!(StageId::from_u16(s as u16), Some(s));
        }
        for e in Edge::ALL {
            assert_eq!(Edge::from_name(e.name()), Some(e));
        }
        assert_eq!(Edge::RawDepth.service_name("a/b"), "a/b/raw_depth");
    }
}
