//! Colours for viewers: a label image as RGB (the 16-bit label values 1-64 look black in any
//! image viewer), and a stable colour per class name.

use depthflow_contract::{SEGMENT_PLANE, SegmentsHeader};

/// HSV (all in 0..1) to 8-bit RGB.
fn hsv(h: f64, s: f64, v: f64) -> [u8; 3] {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let i = h6.floor();
    let f = h6 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    let (r, g, b) = match i as u32 % 6 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [r, g, b].map(|c| (c * 255.0).round().clamp(0.0, 255.0) as u8)
}

/// The colour of label `label` (1-based; 0 is black): hues a golden-ratio step apart, so
/// neighbouring labels differ; planes (floor, table, walls) muted, objects bright.
pub fn label_rgb(label: u16, plane: bool) -> [u8; 3] {
    if label == 0 {
        return [0, 0, 0];
    }
    let h = (label as f64 * 0.618_033_988_749_895).fract();
    if plane {
        hsv(h, 0.25, 0.55)
    } else {
        hsv(h, 0.75, 0.95)
    }
}

/// The label image as packed RGB8 (`width * height * 3` bytes); labels beyond the table are
/// drawn as objects.
pub fn labels_rgb(h: &SegmentsHeader, labels: &[u16]) -> Vec<u8> {
    let rows = h.segments();
    let mut lut = vec![[0u8; 3]; rows.len() + 1];
    for (i, s) in rows.iter().enumerate() {
        lut[i + 1] = label_rgb(i as u16 + 1, s.kind == SEGMENT_PLANE);
    }
    let mut out = Vec::with_capacity(labels.len() * 3);
    for &l in labels {
        match lut.get(l as usize) {
            Some(c) => out.extend_from_slice(c),
            None => out.extend_from_slice(&label_rgb(l, false)),
        }
    }
    out
}

/// A distinct, stable colour per class name (FNV-1a hash into a small palette), so the same
/// class keeps its colour across frames, runs and viewers; components in 0..1.
pub fn class_rgb(name: &str) -> [f64; 3] {
    const PALETTE: [[f64; 3]; 8] = [
        [0.90, 0.10, 0.10],
        [0.10, 0.70, 0.20],
        [0.15, 0.40, 0.95],
        [0.95, 0.75, 0.10],
        [0.70, 0.20, 0.85],
        [0.10, 0.80, 0.80],
        [0.95, 0.45, 0.10],
        [0.60, 0.60, 0.60],
    ];
    let h = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    });
    PALETTE[(h % PALETTE.len() as u64) as usize]
}

#[cfg(test)]
mod tests {
    use super::*;
    use depthflow_contract::{SEGMENT_OBJECT, SegmentRecord};

    #[test]
    fn labels_get_distinct_visible_colours() {
        let mut h = SegmentsHeader::default();
        let rows: Vec<SegmentRecord> = (0..64)
            .map(|i| SegmentRecord {
                kind: if i < 2 { SEGMENT_PLANE } else { SEGMENT_OBJECT },
                ..Default::default()
            })
            .collect();
        h.set_segments(&rows);
        let labels: Vec<u16> = (0..=64).collect();
        let rgb = labels_rgb(&h, &labels);
        assert_eq!(rgb.len(), 65 * 3);
        assert_eq!(&rgb[..3], &[0, 0, 0]);
        let colours: std::collections::BTreeSet<[u8; 3]> =
            rgb.chunks(3).skip(1).map(|c| [c[0], c[1], c[2]]).collect();
        assert_eq!(colours.len(), 64, "every label its own colour");
        // Objects are bright: some channel near full.
        for c in rgb.chunks(3).skip(3) {
            assert!(*c.iter().max().unwrap() >= 200, "{c:?}");
        }
        // A label beyond the table (not validated) still gets a colour, no panic.
        assert_eq!(labels_rgb(&h, &[200]).len(), 3);
        assert_eq!(class_rgb("apple"), class_rgb("apple"));
    }
}
