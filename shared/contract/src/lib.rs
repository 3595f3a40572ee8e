//! The depthflow contract: what every process on the graph agrees on.
//!
//! * service names under a configurable prefix ([`Edge::service_name`]),
//! * the `#[repr(C)]` frame header carried on every edge ([`FrameHeader`]),
//! * the per-edge user headers and payload element types,
//! * validation of everything read from shared memory ([`EdgeHeader::validate`]),
//! * the same samples as bytes for other transports ([`wire`]).
//!
//! Every edge is an iceoryx2 publish-subscribe service whose payload is a slice (`[T]`) and whose
//! user header begins with a [`FrameHeader`], plus an event service of the same name that a
//! publisher notifies after each `send()`. Any process, in any language, that lays out these
//! structs the same way (see `examples/python/`) can publish or subscribe.

mod frame;
mod payloads;
mod stats;
pub mod wire;

pub use frame::*;
pub use payloads::*;
pub use stats::*;

use thiserror::Error;

/// Version of the binary layout of every type in this crate. Bumped on any layout change.
/// 2: `SegmentRef` and `Detection` carry `novelty`.
/// 3: structure segments (`SegmentRecord::reason`, `height_m`), `Detection::best_class` and
/// `raw_score`, `StageStats::objects_out` and `objects_set_aside`.
pub const FORMAT_VERSION: u32 = 3;
/// Largest width or height accepted on an edge (8 MP frames fit; a corrupt header does not).
pub const MAX_DIMENSION: u32 = 8192;
/// Most hop stamps a frame can carry (six stages plus two swapped-in or extra processes).
pub const MAX_HOPS: usize = 8;
/// Most segments per frame on the segments, descriptors, embeddings and detections edges.
pub const MAX_SEGMENTS: usize = 64;
/// Bytes of the frame stem (the name of the file or frame it came from), NUL padded.
pub const STEM_LEN: usize = 64;
/// Bytes of a class name in a detection, NUL padded.
pub const CLASS_NAME_LEN: usize = 32;
/// Bytes of a stage name in the stats, NUL padded.
pub const STAGE_NAME_LEN: usize = 32;
/// Most descriptor families recorded in a vector layout.
pub const MAX_FAMILIES: usize = 8;
/// Largest vector dimension accepted on the descriptors and embeddings edges.
pub const MAX_VECTOR_DIM: u32 = 65_536;

/// Why a sample read from shared memory (or built from a file) is not trusted.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ContractError {
    #[error("format version {found} (this build speaks {expected})")]
    Version { found: u32, expected: u32 },
    #[error("frame size {width}x{height} is out of range (1..={max})")]
    Dimensions { width: u32, height: u32, max: u32 },
    #[error("payload has {found} elements, the header implies {expected}")]
    PayloadLength { found: usize, expected: usize },
    #[error("hop count {0} exceeds {MAX_HOPS}")]
    HopCount(u32),
    #[error("depth unit {0} m per count is not a positive finite number")]
    DepthUnit(f64),
    #[error("intrinsics fx={fx} fy={fy} cx={cx} cy={cy} are not usable")]
    Intrinsics { fx: f64, fy: f64, cx: f64, cy: f64 },
    #[error("segment count {found} exceeds {max}")]
    SegmentCount { found: u32, max: usize },
    #[error("segment {index}: {reason}")]
    Segment { index: usize, reason: String },
    #[error("label {label} at pixel {pixel} names no segment (count {count})")]
    Label {
        label: u16,
        pixel: usize,
        count: u32,
    },
    #[error("vector dimension {0} is out of range")]
    VectorDim(u32),
    #[error("vector layout: {0}")]
    Layout(String),
    #[error("detection {index}: {reason}")]
    Detection { index: usize, reason: String },
    #[error("stats: {0}")]
    Stats(String),
    #[error("name `{0}` is not a valid service name")]
    ServiceName(String),
    /// A sample read from a byte stream (Zenoh) whose length does not fit its layout.
    #[error("wire sample: {0}")]
    Wire(String),
}

/// Copies `s` into a NUL-padded fixed buffer, truncating at a UTF-8 boundary.
pub fn write_fixed_str<const N: usize>(dst: &mut [u8; N], s: &str) {
    *dst = [0; N];
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    dst[..end].copy_from_slice(&s.as_bytes()[..end]);
}

/// Reads a NUL-padded fixed buffer; invalid UTF-8 is replaced, never trusted.
pub fn read_fixed_str(src: &[u8]) -> String {
    let end = src.iter().position(|&b| b == 0).unwrap_or(src.len());
    String::from_utf8_lossy(&src[..end]).into_owned()
}

/// The real-data folder for tests and benchmarks: `$DEPTHFLOW_DATA`, else `../shared/data`
/// beside the checkout. `None` (and a printed "skipped: no data") when it is absent, so a
/// user's clone passes its tests without it.
pub fn data_dir() -> Option<std::path::PathBuf> {
    let dir = match std::env::var_os("DEPTHFLOW_DATA") {
        Some(d) => std::path::PathBuf::from(d),
        None => {
            // shared/contract -> checkout root -> its parent
            let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
            root.join("../shared/data")
        }
    };
    dir.is_dir().then_some(dir)
}

/// [`data_dir`] joined with `sub`, or a printed `skipped: no data (<what>)` and `None`.
pub fn data_or_skip(sub: &str) -> Option<std::path::PathBuf> {
    match data_dir().map(|d| d.join(sub)).filter(|p| p.exists()) {
        Some(p) => Some(p),
        None => {
            println!("skipped: no data ({sub} not found; set DEPTHFLOW_DATA)");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_strings_round_trip_and_truncate() {
        let mut b = [0u8; 8];
        write_fixed_str(&mut b, "apple");
        assert_eq!(read_fixed_str(&b), "apple");
        write_fixed_str(&mut b, "cereal_box_1");
        assert_eq!(read_fixed_str(&b), "cereal_b");
        // multi-byte char not split
        write_fixed_str(&mut b, "aaaaaaaé");
        assert_eq!(read_fixed_str(&b), "aaaaaaa");
    }
}
