//! depthflow ingest: every depth source the project reads, behind one spec parser.
//!
//! A source spec is `FORMAT:PATH[?key=value[&key=value]...]`, e.g. `tum:data/fr1`,
//! `washington-object:data/rgbd-dataset?classes=apple,ball`, `synthetic:7?frames=100`.
//! [`open`] turns a spec into a [`Source`], an iterator of [`Frame`]s. A file that cannot be
//! read yields `Some(Err(..))` naming the file and the reason; the caller counts it and goes on.
//! Every command that reads data (`up`, `process`, `features`, `train`, `eval`, `bench`) goes
//! through [`open`], so they all read a dataset the same way.
//!
//! | format | path | options | unit | intrinsics |
//! |---|---|---|---|---|
//! | `tum` | sequence dir with `depth.txt`, plain dir of 16-bit PNGs, or one PNG | - | 0.0002 | `TUM_DEFAULT` |
//! | `washington-object` | dataset root (cropped and/or full-frame layout) | `classes` | 0.001 | `WASHINGTON` |
//! | `washington-scenes` | dir with `<scene>.mat` + `<scene>_<n>_depth.png` (v1) or `NNNNN-depth.png` (v2) | - | 0.001 / 0.0001 | `WASHINGTON` |
//! | `nyu-raw` | a raw `.pgm` or a dir of them | - | 0.001 | `NYU` |
//! | `images` | a 16-bit PNG / P5 PGM or a dir of them | `scale fx fy cx cy` | `scale` (0.001) | given, else Kinect 525/319.5/239.5 |
//! | `mcap` | a ROS 2 MCAP file | `topic fx fy cx cy` | 0.001 | its CameraInfo, else all four options, else Kinect with a warning |
//! | `rosbag` | ROS 1 `.bag`, ROS 2 bag directory, `.mcap` or `.db3` | `topic fx fy cx cy` | 0.001 | as `mcap` |
//! | `freenect` | a Kinect's index (libfreenect, feature `freenect`) | `fx fy cx cy` | 0.001 | the device's zero plane |
//! | `zenoh` | `ENDPOINT` (another host's bridge, `tcp/HOST:7447`) or a `--zenoh` spec | `edge prefix` | sender's | sender's |
//! | `ros2` (feature `ros2`) | a live ROS 2 image topic | `qos depth info fx fy cx cy` | 0.001 | its `camera_info` topic, or given |
//! | `synthetic` | seed | `frames classes objects=N/MIN-MAX distance=A-B elevation=A-B cut=F close=G width height noise=0/1` | renderer's | renderer's |
//!
//! All file sources are finite, rewindable and ordered naturally (`2` before `10`); unknown
//! `?options` are rejected. `SourceOptions::depth_scale` overrides the unit of the file formats
//! (not of `nyu-raw`, which converts to mm, nor of `synthetic`).

use depthflow_contract::{FrameHeader, PixelBox};
use std::path::PathBuf;
use thiserror::Error;

pub mod depth_io;
pub mod freenect;
pub mod images;
pub mod mat;
pub mod mcap;
pub mod nyu;
#[cfg(feature = "ros2")]
pub mod ros2;
pub mod rosbag;
mod stage;
pub mod synthetic;
pub mod tum;
mod util;
pub mod washington_object;
pub mod washington_scenes;
#[cfg(feature = "zenoh")]
pub mod zenoh;

pub use depth_io::{load_depth_png, load_mask_png, load_pgm, probe_png, write_depth_png};
pub use stage::{IngestConfig, IngestStage, ground_truth_header};
pub use util::{natural_cmp, safe_stem};

/// One depth frame as a source produced it.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Width, height, intrinsics, depth unit, stem and capture wall time are set by the source;
    /// `sequence` and the monotonic capture stamp are set by whoever publishes the frame.
    pub header: FrameHeader,
    /// `width * height` depth counts, row-major, 0 = no reading.
    pub depth: Vec<u16>,
    pub meta: FrameMeta,
    /// Ground truth where the dataset has it.
    pub truth: Option<GroundTruth>,
}

/// Where a frame came from, as far as the dataset's names tell.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameMeta {
    /// Washington: `apple`; synthetic: the class of the single object in crop layouts; a
    /// labelled recording (`?label=`, see [`open`]): the class of the object the camera is
    /// pointed at, in every frame (such frames have no [`GroundTruth`]).
    pub category: Option<String>,
    /// Washington: `apple_1`.
    pub instance: Option<String>,
    /// Washington video number (the `1` of `apple_1_1_12`).
    pub video: Option<u32>,
    /// Frame number within the video or sequence.
    pub frame: Option<u32>,
    /// The depth file, when the frame came from one.
    pub path: Option<PathBuf>,
    /// The recording's own time stamp of this frame (TUM, MCAP), ns; used by `--realtime`.
    pub timestamp_ns: Option<u64>,
    /// The frame holds one object crop put back into an otherwise empty sensor frame
    /// (Washington crops): there is no scene around the object for the segment stage.
    pub cropped: bool,
    /// A frame from another host (`zenoh:`): how long before it was read here it was
    /// captured there; ingest dates its capture back by this much.
    pub capture_age_ns: Option<u64>,
}

/// Ground truth that travels with a frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GroundTruth {
    /// Per-pixel instance ids (`width * height`, 0 = none). Washington masks give 1 = object.
    pub instance: Option<Vec<u16>>,
    pub objects: Vec<TruthObject>,
    pub planes: Vec<TruthPlane>,
}

/// One labelled object.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthObject {
    /// Its value in [`GroundTruth::instance`] (0 when only a box is known).
    pub instance: u16,
    /// Category, e.g. `soda_can`.
    pub class_name: String,
    /// Instance name where the dataset has one, e.g. `soda_can_6`.
    pub instance_name: Option<String>,
    pub bbox: PixelBox,
    /// 3-D box (camera frame, metres) where known.
    pub center: Option<[f32; 3]>,
    pub size: Option<[f32; 3]>,
    pub yaw: Option<f32>,
}

/// One labelled plane `n·p + d = 0` (camera frame, metres).
#[derive(Debug, Clone, PartialEq)]
pub struct TruthPlane {
    /// `floor`, `table` or `wall`.
    pub kind: String,
    pub coeffs: [f64; 4],
}

/// Why a source could not be opened, or why one of its frames was skipped.
#[derive(Debug, Error)]
pub enum SourceError {
    #[error("bad source spec `{spec}`: {reason}")]
    Spec { spec: String, reason: String },
    #[error("{}: {reason}", path.display())]
    File { path: PathBuf, reason: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Other(String),
    /// A live source had no frame within its wait; not an error, and not a frame: ask again.
    #[error("no frame yet (live source)")]
    Idle,
}

/// Options that apply to every source (from the command line); spec `?key=value` options are
/// per format.
#[derive(Debug, Clone, Default)]
pub struct SourceOptions {
    /// Metres per count for `images:` (and an override for formats that have their own).
    pub depth_scale: Option<f64>,
}

/// A stream of frames.
pub trait Source: Send {
    /// The next frame; `None` at the end; `Some(Err)` for a frame that was skipped.
    fn next_frame(&mut self) -> Option<Result<Frame, SourceError>>;
    /// Frames in one pass, when known (finite sources).
    fn len_hint(&self) -> Option<usize> {
        None
    }
    /// Starts again from the first frame (`--loop`). Sources that cannot rewind return false.
    fn rewind(&mut self) -> bool {
        false
    }
    /// Skips `n` frames without decoding them where the source can (file lists, synthetic
    /// scenes); the default reads and drops them. Returns how many were skipped.
    fn skip(&mut self, n: u64) -> u64 {
        let mut k = 0;
        while k < n && self.next_frame().is_some() {
            k += 1;
        }
        k
    }
}

/// Positions a source whose first frame gets sequence `first` (a restarted ingest process):
/// a finite source skips `first` frames, modulo its length when it loops; a live one skips
/// nothing. Returns the frames skipped in the current pass. (Rejected frames take no
/// sequence, so after some the position is that many frames early.)
pub fn resume(source: &mut dyn Source, first: u64, looping: bool) -> u64 {
    let Some(len) = source.len_hint().filter(|&l| l > 0 && first > 0) else {
        return 0;
    };
    let n = if looping { first % len as u64 } else { first };
    source.skip(n)
}

/// A parsed `FORMAT:PATH[?k=v&...]` spec.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceSpec {
    pub format: String,
    pub path: String,
    pub options: Vec<(String, String)>,
}

impl SourceSpec {
    pub fn parse(spec: &str) -> Result<SourceSpec, SourceError> {
        let bad = |reason: &str| SourceError::Spec {
            spec: spec.to_string(),
            reason: reason.to_string(),
        };
        let (format, rest) = spec
            .split_once(':')
            .ok_or_else(|| bad("expected FORMAT:PATH"))?;
        if format.is_empty() {
            return Err(bad("empty format"));
        }
        let (path, query) = match rest.split_once('?') {
            Some((p, q)) => (p, Some(q)),
            None => (rest, None),
        };
        if path.is_empty() {
            return Err(bad("empty path"));
        }
        let mut options = Vec::new();
        for kv in query
            .into_iter()
            .flat_map(|q| q.split('&'))
            .filter(|s| !s.is_empty())
        {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| bad(&format!("option `{kv}` is not key=value")))?;
            options.push((k.to_string(), v.to_string()));
        }
        Ok(SourceSpec {
            format: format.to_string(),
            path: path.to_string(),
            options,
        })
    }

    pub fn option(&self, key: &str) -> Option<&str> {
        self.options
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

impl std::fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.format, self.path)?;
        for (i, (k, v)) in self.options.iter().enumerate() {
            write!(f, "{}{k}={v}", if i == 0 { '?' } else { '&' })?;
        }
        Ok(())
    }
}

/// The formats [`open`] knows, for help texts (`freenect`, `zenoh` and `ros2` need their cargo
/// features).
pub const FORMATS: [&str; 11] = [
    "tum",
    "washington-object",
    "washington-scenes",
    "nyu-raw",
    "images",
    "synthetic",
    "mcap",
    "rosbag",
    "freenect",
    "zenoh",
    "ros2",
];

/// FNV-1a of the spec text: a stable [`FrameHeader::source_id`] (same spec, same id, on every
/// machine and run).
pub fn source_id(spec: &str) -> u64 {
    spec.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Sets `source_id` (and a labelled recording's [`Label`]) on every frame of the inner source.
struct Tagged {
    inner: Box<dyn Source>,
    id: u64,
    label: Option<Label>,
}

impl Source for Tagged {
    fn next_frame(&mut self) -> Option<Result<Frame, SourceError>> {
        let mut r = self.inner.next_frame()?;
        if let Ok(f) = &mut r {
            f.header.source_id = self.id;
            if let Some(l) = &self.label {
                f.meta.category = Some(l.category.clone());
                f.meta.instance = Some(l.instance.clone());
                f.meta.video = l.video;
            }
        }
        Some(r)
    }
    fn len_hint(&self) -> Option<usize> {
        self.inner.len_hint()
    }
    fn rewind(&mut self) -> bool {
        self.inner.rewind()
    }
    fn skip(&mut self, n: u64) -> u64 {
        self.inner.skip(n)
    }
}

/// Opens a source from its spec. Frames come with width, height, intrinsics, depth unit,
/// stem, `capture_wall_ns` (the recording's stamp, else 0) and `source_id` ([`source_id`] of
/// the spec) set; `sequence` is left 0 for the publisher, and so is `capture_mono_ns` except
/// by a live sensor, which sets when the frame arrived (latency counts from there).
///
/// A recording without ground truth (`tum:`, `nyu-raw:`, `images:`, `mcap:`) becomes training
/// data with `?label=CLASS` (and optionally `&instance=NAME`, default `CLASS_1`, and
/// `&video=N`): every frame shows one object of class `CLASS` that the camera is pointed
/// at, and `train` learns the object segment whose box centre lies nearest the image
/// centre, as the segment stage cuts it out.
pub fn open(spec: &str, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    let mut parsed = SourceSpec::parse(spec)?;
    let label = Label::take(&mut parsed)?;
    let preload = take_preload(&mut parsed)?;
    if preload.is_some() && LIVE_FORMATS.contains(&parsed.format.as_str()) {
        // Reading a live stream to its end before the first frame would wait forever.
        return Err(SourceError::Spec {
            spec: spec.to_string(),
            reason: format!(
                "preload: `{}:` is a live source, it never ends",
                parsed.format
            ),
        });
    }
    let inner = match parsed.format.as_str() {
        "tum" => tum::open(&parsed, opts)?,
        "washington-object" => washington_object::open(&parsed, opts)?,
        "washington-scenes" => washington_scenes::open(&parsed, opts)?,
        "nyu-raw" => nyu::open(&parsed, opts)?,
        "images" => images::open(&parsed, opts)?,
        "mcap" => mcap::open(&parsed, opts)?,
        #[cfg(feature = "ros2")]
        "ros2" => ros2::open(&parsed, opts)?,
        #[cfg(not(feature = "ros2"))]
        "ros2" => {
            return Err(SourceError::Spec {
                spec: spec.to_string(),
                reason: "this build has no ROS 2: build with the `ros2` cargo feature \
                         (`cargo build --release --workspace --bins --features ros2`)"
                    .into(),
            });
        }
        "synthetic" => synthetic::open(&parsed, opts)?,
        "rosbag" => rosbag::open(&parsed, opts)?,
        "freenect" => freenect::open(&parsed, opts)?,
        #[cfg(feature = "zenoh")]
        "zenoh" => zenoh::open(&parsed)?,
        #[cfg(not(feature = "zenoh"))]
        "zenoh" => {
            return Err(SourceError::Spec {
                spec: spec.to_string(),
                reason: "this build has no Zenoh support (build with the `zenoh` feature)".into(),
            });
        }
        other => {
            return Err(SourceError::Spec {
                spec: spec.to_string(),
                reason: format!("unknown format `{other}` (known: {})", FORMATS.join(", ")),
            });
        }
    };
    let inner = match preload {
        Some(max_bytes) => Box::new(Preloaded::read(inner, max_bytes, spec)?),
        None => inner,
    };
    Ok(Box::new(Tagged {
        inner,
        id: source_id(spec),
        label,
    }))
}

/// Formats whose frames arrive as they happen (sensors, topics): never preloaded.
pub const LIVE_FORMATS: [&str; 3] = ["freenect", "ros2", "zenoh"];

/// Most bytes of depth a `?preload=1` source holds in memory.
pub const PRELOAD_MAX_BYTES: usize = 4 << 30;

/// Takes `preload` out of the spec's options: `1` (or `true`) reads the whole recording
/// into memory before the first frame is handed on (`0`, `false`: as usual).
fn take_preload(spec: &mut SourceSpec) -> Result<Option<usize>, SourceError> {
    let v = spec.option("preload").map(str::to_string);
    spec.options.retain(|(k, _)| k != "preload");
    match v.as_deref() {
        None | Some("0") | Some("false") => Ok(None),
        Some("1") | Some("true") => Ok(Some(PRELOAD_MAX_BYTES)),
        Some(o) => Err(SourceError::Spec {
            spec: spec.to_string(),
            reason: format!("preload `{o}`: 1 or 0"),
        }),
    }
}

/// A finite recording decoded into memory once, then replayed from there: a replay then
/// costs its reader what a sensor's driver costs (a copy per frame), not the decoding of
/// files (`depthflow bench --source`). Frames the reader rejected are replayed as the same
/// errors, so every pass counts them.
struct Preloaded {
    /// Frames, and the readers' errors as their messages.
    frames: Vec<Result<Frame, String>>,
    next: usize,
}

impl Preloaded {
    fn read(mut inner: Box<dyn Source>, max_bytes: usize, spec: &str) -> Result<Self, SourceError> {
        let mut frames = Vec::new();
        let mut bytes = 0usize;
        while let Some(f) = inner.next_frame() {
            if let Ok(f) = &f {
                bytes += f.depth.len() * 2;
                if bytes > max_bytes {
                    return Err(SourceError::Spec {
                        spec: spec.to_string(),
                        reason: format!(
                            "preload: the recording holds more than {} MB of depth",
                            max_bytes >> 20
                        ),
                    });
                }
            }
            frames.push(f.map_err(|e| e.to_string()));
        }
        if !frames.iter().any(|f| f.is_ok()) {
            return Err(SourceError::Spec {
                spec: spec.to_string(),
                reason: "preload: the recording has no readable frame".into(),
            });
        }
        Ok(Preloaded { frames, next: 0 })
    }
}

impl Source for Preloaded {
    fn next_frame(&mut self) -> Option<Result<Frame, SourceError>> {
        let f = self.frames.get(self.next)?;
        self.next += 1;
        Some(match f {
            Ok(f) => Ok(f.clone()),
            Err(e) => Err(SourceError::Other(e.clone())),
        })
    }
    fn len_hint(&self) -> Option<usize> {
        Some(self.frames.len())
    }
    fn rewind(&mut self) -> bool {
        self.next = 0;
        true
    }
}

/// The class, instance and video a labelled recording gives all of its frames.
#[derive(Debug, Clone)]
struct Label {
    category: String,
    instance: String,
    video: Option<u32>,
}

impl Label {
    /// Takes `label`, `instance` and `video` out of the spec's options.
    fn take(spec: &mut SourceSpec) -> Result<Option<Label>, SourceError> {
        let bad = |spec: &SourceSpec, reason: String| SourceError::Spec {
            spec: spec.to_string(),
            reason,
        };
        let mut take = |key: &str| {
            let v = spec.option(key).map(str::to_string);
            spec.options.retain(|(k, _)| k != key);
            v
        };
        let (category, instance, video) = (take("label"), take("instance"), take("video"));
        let Some(category) = category else {
            if instance.is_some() || video.is_some() {
                return Err(bad(spec, "`instance` and `video` need `label`".into()));
            }
            return Ok(None);
        };
        let name_ok = |n: &str| {
            !n.is_empty()
                && n.len() <= 64
                && n.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        };
        if !name_ok(&category) {
            return Err(bad(
                spec,
                format!("label `{category}`: 1-64 letters, digits, `_` or `-`"),
            ));
        }
        if spec.format == "ros2" {
            return Err(bad(
                spec,
                "a live topic is not a training set: record it to MCAP first (`ros2 bag \
                 record -s mcap`) and label that (`mcap:FILE?label=...`)"
                    .into(),
            ));
        }
        if matches!(
            spec.format.as_str(),
            "washington-object" | "washington-scenes" | "synthetic"
        ) {
            return Err(bad(
                spec,
                format!(
                    "`label` is for recordings without ground truth; `{}` has its own",
                    spec.format
                ),
            ));
        }
        let instance = instance.unwrap_or_else(|| format!("{category}_1"));
        if !name_ok(&instance) {
            return Err(bad(
                spec,
                format!("instance `{instance}`: 1-64 letters, digits, `_` or `-`"),
            ));
        }
        let video = video
            .map(|v| {
                v.parse::<u32>()
                    .map_err(|_| bad(spec, format!("video `{v}` is not a number")))
            })
            .transpose()?;
        Ok(Some(Label {
            category,
            instance,
            video,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_parses_options() {
        let s = SourceSpec::parse("synthetic:7?frames=10&classes=apple,ball").unwrap();
        assert_eq!(s.format, "synthetic");
        assert_eq!(s.path, "7");
        assert_eq!(s.option("frames"), Some("10"));
        assert_eq!(s.option("classes"), Some("apple,ball"));
        assert!(SourceSpec::parse("nocolon").is_err());
        assert!(SourceSpec::parse("tum:").is_err());
        assert!(SourceSpec::parse("tum:x?bad").is_err());
        assert_eq!(s.to_string(), "synthetic:7?frames=10&classes=apple,ball");
        assert!(open("bogus:x", &SourceOptions::default()).is_err());
        assert_eq!(source_id("a"), source_id("a"));
        assert_ne!(source_id("tum:a"), source_id("tum:b"));
    }

    #[test]
    fn live_sources_refuse_preload() {
        for spec in [
            "freenect:0?preload=1",
            "ros2:/depth?preload=1",
            "zenoh:x?preload=1",
        ] {
            let e = open(spec, &SourceOptions::default())
                .err()
                .unwrap()
                .to_string();
            assert!(e.contains("live source"), "{spec}: {e}");
        }
    }

    #[cfg(not(feature = "ros2"))]
    #[test]
    fn ros2_sources_name_the_feature_they_need() {
        let e = open("ros2:/camera/depth/image_raw", &SourceOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("`ros2` cargo feature"), "{e}");
    }

    #[test]
    fn label_options_name_every_frame() {
        let mut s =
            SourceSpec::parse("images:d?scale=0.001&label=mug&instance=mug_7&video=3").unwrap();
        let l = Label::take(&mut s).unwrap().unwrap();
        assert_eq!(
            (l.category.as_str(), l.instance.as_str(), l.video),
            ("mug", "mug_7", Some(3))
        );
        // the format's own options are left for its reader
        assert_eq!(s.to_string(), "images:d?scale=0.001");
        let mut s = SourceSpec::parse("tum:d?label=mug").unwrap();
        let l = Label::take(&mut s).unwrap().unwrap();
        assert_eq!((l.instance.as_str(), l.video), ("mug_1", None));
        let mut s = SourceSpec::parse("tum:d").unwrap();
        assert!(Label::take(&mut s).unwrap().is_none());
        for bad in [
            "tum:d?label=",
            "tum:d?label=a/b",
            "tum:d?label=mug&video=x",
            "tum:d?video=1",
            "washington-object:d?label=mug",
            "ros2:/camera/depth/image_raw?label=mug",
        ] {
            let mut s = SourceSpec::parse(bad).unwrap();
            assert!(Label::take(&mut s).is_err(), "{bad}");
        }
    }
}
