//! depthflow ingest: every depth source the project reads, behind one spec parser.
//!
//! A source spec is `FORMAT:PATH[?key=value[&key=value]...]`, e.g. `tum:data/fr1`,
//! `washington-object:data/rgbd-dataset?classes=apple,ball`, `synthetic:7?frames=100`.
//! [`open`] turns a spec into a [`Source`], an iterator of [`Frame`]s. A file that cannot be
//! read yields `Some(Err(..))` naming the file and the reason; the caller counts it and goes on.
//! Every command that reads data (`up`, `process`, `features`, `train`, `eval`, `bench`) goes
//! through [`open`], so they all read a dataset the same way.

use depthflow_contract::{FrameHeader, PixelBox};
use std::path::PathBuf;
use thiserror::Error;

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
    /// Washington: `apple`; synthetic: the class of the single object in crop layouts.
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
        for kv in query.into_iter().flat_map(|q| q.split('&')).filter(|s| !s.is_empty()) {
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

/// Opens a source from its spec.
pub fn open(spec: &str, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    let parsed = SourceSpec::parse(spec)?;
    let _ = opts;
    Err(SourceError::Spec {
        spec: spec.to_string(),
        reason: format!("unknown format `{}`", parsed.format),
    })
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
    }
}
