//! The contract on a byte stream (Zenoh, a socket, a file): a sample is its user header's
//! bytes followed by its payload's, exactly as they lie in shared memory (`#[repr(C)]`, no
//! padding, which the `Pod` derives prove at compile time; little-endian, the byte order of
//! every host depthflow runs on). A receiver validates what it decodes exactly as it validates
//! a shared-memory sample ([`EdgeHeader::validate`]), so a byte stream is trusted no more than
//! another process's memory is.
//!
//! | edge | header | payload |
//! |---|---|---|
//! | `raw_depth`, `clean_depth` | [`FrameHeader`] (352 bytes) | `u16` depth counts |
//! | `segments` | [`SegmentsHeader`] | `u16` labels |
//! | `descriptors`, `embeddings` | [`VectorsHeader`] | `f32`, `count * dim` |
//! | `detections` | [`DetectionsHeader`] | [`Detection`], `count` |
//! | `ground_truth` | [`GroundTruthHeader`] | `u16` instance ids |
//! | `stats` | none | one [`StageStats`] |

use crate::{
    ContractError, Detection, DetectionsHeader, EdgeHeader, StageStats, validate_detections,
};
/// The bound of every type that goes on the wire (the contract's types derive it).
pub use bytemuck::Pod;

/// `header` then `payload`, as one buffer.
pub fn encode<H: Pod, T: Pod>(header: &H, payload: &[T]) -> Vec<u8> {
    let mut out = Vec::with_capacity(size_of::<H>() + std::mem::size_of_val(payload));
    out.extend_from_slice(bytemuck::bytes_of(header));
    out.extend_from_slice(bytemuck::cast_slice(payload));
    out
}

/// A sample decoded from bytes: header and payload, copied out (a byte stream's buffer has no
/// alignment to rely on).
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded<H, T> {
    pub header: H,
    pub payload: Vec<T>,
}

fn wire_error(what: String) -> ContractError {
    ContractError::Wire(what)
}

/// Splits `bytes` into a header and a payload of whole elements, checking only the lengths.
fn split<H: Pod, T: Pod>(bytes: &[u8]) -> Result<Decoded<H, T>, ContractError> {
    let hsize = size_of::<H>();
    let tsize = size_of::<T>().max(1);
    if bytes.len() < hsize {
        return Err(wire_error(format!(
            "{} bytes, shorter than the {hsize}-byte {}",
            bytes.len(),
            std::any::type_name::<H>()
                .rsplit("::")
                .next()
                .unwrap_or("header")
        )));
    }
    let body = &bytes[hsize..];
    if !body.len().is_multiple_of(tsize) {
        return Err(wire_error(format!(
            "payload of {} bytes is not a whole number of {tsize}-byte elements",
            body.len()
        )));
    }
    let header: H = bytemuck::pod_read_unaligned(&bytes[..hsize]);
    let mut payload = vec![T::zeroed(); body.len() / tsize];
    bytemuck::cast_slice_mut::<T, u8>(&mut payload).copy_from_slice(body);
    Ok(Decoded { header, payload })
}

/// Decodes and validates a frame edge's sample (the checks a shared-memory subscriber makes).
pub fn decode<H: EdgeHeader + Pod, T: Pod>(bytes: &[u8]) -> Result<Decoded<H, T>, ContractError> {
    let d = split::<H, T>(bytes)?;
    d.header.validate(d.payload.len())?;
    Ok(d)
}

/// Decodes a detections sample and validates every detection in it too.
pub fn decode_detections(
    bytes: &[u8],
) -> Result<Decoded<DetectionsHeader, Detection>, ContractError> {
    let d = split::<DetectionsHeader, Detection>(bytes)?;
    validate_detections(&d.header, &d.payload)?;
    Ok(d)
}

/// Decodes and validates one stats sample.
pub fn decode_stats(bytes: &[u8]) -> Result<StageStats, ContractError> {
    if bytes.len() != size_of::<StageStats>() {
        return Err(wire_error(format!(
            "stats sample of {} bytes, expected {}",
            bytes.len(),
            size_of::<StageStats>()
        )));
    }
    let s: StageStats = bytemuck::pod_read_unaligned(bytes);
    s.validate()?;
    Ok(s)
}

/// Encodes one stats sample.
pub fn encode_stats(s: &StageStats) -> Vec<u8> {
    bytemuck::bytes_of(s).to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{FrameHeader, Intrinsics, PixelBox, SegmentsHeader, VectorsHeader};

    fn frame(w: u32, h: u32) -> FrameHeader {
        let mut f = FrameHeader {
            width: w,
            height: h,
            sequence: 41,
            capture_mono_ns: 7,
            ..Default::default()
        };
        f.set_intrinsics(Intrinsics::WASHINGTON);
        f.set_stem("desk_1_12");
        f
    }

    #[test]
    fn layouts_have_the_documented_sizes() {
        // The Python mirrors (examples/python/depthflow_types.py) use the same sizes.
        assert_eq!(size_of::<FrameHeader>(), 352);
        assert_eq!(size_of::<DetectionsHeader>(), 360);
        assert_eq!(size_of::<Detection>(), 100);
        assert_eq!(size_of::<SegmentsHeader>(), 4968);
        assert_eq!(size_of::<VectorsHeader>(), 3792);
    }

    #[test]
    fn depth_round_trips_byte_for_byte_and_is_validated() {
        let f = frame(4, 3);
        let depth: Vec<u16> = (0..12).map(|i| i * 1000 + 1).collect();
        let bytes = encode(&f, &depth);
        assert_eq!(bytes.len(), 352 + 24);
        // Any offset: a network buffer has no alignment.
        let mut shifted = vec![0u8; 1];
        shifted.extend_from_slice(&bytes);
        let d = decode::<FrameHeader, u16>(&shifted[1..]).unwrap();
        assert_eq!(d.header, f);
        assert_eq!(d.payload, depth);
        assert_eq!(encode(&d.header, &d.payload), bytes);
        // One pixel short: the header's size no longer matches.
        assert!(matches!(
            decode::<FrameHeader, u16>(&bytes[..bytes.len() - 2]),
            Err(ContractError::PayloadLength {
                found: 11,
                expected: 12
            })
        ));
        assert!(matches!(
            decode::<FrameHeader, u16>(&bytes[..bytes.len() - 1]),
            Err(ContractError::Wire(_))
        ));
        assert!(matches!(
            decode::<FrameHeader, u16>(&bytes[..100]),
            Err(ContractError::Wire(_))
        ));
        let mut bad = f;
        bad.version = 77;
        assert!(matches!(
            decode::<FrameHeader, u16>(&encode(&bad, &depth)),
            Err(ContractError::Version { found: 77, .. })
        ));
    }

    #[test]
    fn detections_are_checked_one_by_one() {
        let h = DetectionsHeader {
            frame: frame(640, 480),
            count: 2,
            reserved: 0,
        };
        let mut a = Detection {
            class_id: 3,
            score: 0.9,
            bbox: PixelBox {
                x0: 10,
                y0: 20,
                x1: 30,
                y1: 40,
            },
            ..Default::default()
        };
        a.set_class_name("coffee_mug");
        let b = Detection::default();
        let bytes = encode(&h, &[a, b]);
        let d = decode_detections(&bytes).unwrap();
        assert_eq!(d.payload[0].class_name(), "coffee_mug");
        assert_eq!(d.payload, vec![a, b]);
        a.bbox.x1 = 700;
        assert!(matches!(
            decode_detections(&encode(&h, &[a, b])),
            Err(ContractError::Detection { index: 0, .. })
        ));
        // The count must match the elements.
        assert!(decode_detections(&encode(&h, &[b])).is_err());
    }

    #[test]
    fn stats_round_trip_and_reject() {
        let mut s = StageStats {
            frames_in: 5,
            frames_out: 4,
            ..Default::default()
        };
        s.set_name("segment");
        let bytes = encode_stats(&s);
        assert_eq!(decode_stats(&bytes).unwrap(), s);
        assert!(decode_stats(&bytes[1..]).is_err());
        s.replica = 3;
        assert!(decode_stats(&encode_stats(&s)).is_err());
    }

    #[test]
    fn vectors_and_segments_decode() {
        let mut v = VectorsHeader {
            frame: frame(8, 8),
            ..Default::default()
        };
        v.count = 1;
        v.dim = 3;
        let d = decode::<VectorsHeader, f32>(&encode(&v, &[1.0f32, 2.0, 3.0])).unwrap();
        assert_eq!(d.payload, vec![1.0, 2.0, 3.0]);
        assert!(decode::<VectorsHeader, f32>(&encode(&v, &[1.0f32, 2.0])).is_err());
        let s = SegmentsHeader {
            frame: frame(2, 2),
            ..Default::default()
        };
        assert!(decode::<SegmentsHeader, u16>(&encode(&s, &[0u16; 4])).is_ok());
    }
}
