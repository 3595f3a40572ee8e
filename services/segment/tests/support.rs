//! Support reasoning on a ray-cast room: a table on a floor in front of a wall, with boxes
//! that rest on the table and on the floor, one hanging in the air above the table, one at
//! the table's height beyond its far edge, and a box hanging on the wall. Each box's
//! segment must come out as an object or as structure with the right reason.

mod common;
use common::*;
use depthflow_contract::{
    Intrinsics, REASON_NO_SUPPORT, REASON_NONE, REASON_OFF_SURFACE, SEGMENT_OBJECT,
    SEGMENT_STRUCTURE, SegmentRecord,
};
use depthflow_segment::{SegmentConfig, Segmenter, SupportMode};

const W: usize = 640;
const H: usize = 480;

/// World: x right, y up, z forward; metres.
#[derive(Clone, Copy)]
struct Aabb {
    lo: [f64; 3],
    hi: [f64; 3],
}

/// Ray `o + t d` against a box: the entry distance, if it hits in front.
fn hit(b: &Aabb, o: [f64; 3], d: [f64; 3]) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k] < b.lo[k] || o[k] > b.hi[k] {
                return None;
            }
            continue;
        }
        let (a, c) = ((b.lo[k] - o[k]) / d[k], (b.hi[k] - o[k]) / d[k]);
        t0 = t0.max(a.min(c));
        t1 = t1.min(a.max(c));
    }
    (t0 <= t1 && t0 > 1e-9).then_some(t0)
}

/// Renders the scene: depth in millimetres and, per pixel, the index of the box it shows
/// (`u16::MAX` none). The camera is at 1.3 m looking down by `pitch_deg`.
fn render(boxes: &[Aabb], pitch_deg: f64, k: Intrinsics) -> (Vec<u16>, Vec<u16>) {
    let (s, c) = pitch_deg.to_radians().sin_cos();
    let eye = [0.0, 1.3, 0.0];
    let mut depth = vec![0u16; W * H];
    let mut which = vec![u16::MAX; W * H];
    for v in 0..H {
        for u in 0..W {
            // Camera frame: x right, y down, z forward; rotated to the world by the pitch.
            let (xc, yc) = ((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy);
            let d = [xc, -yc * c - s, -yc * s + c];
            let mut best = (f64::INFINITY, u16::MAX);
            for (i, b) in boxes.iter().enumerate() {
                if let Some(t) = hit(b, eye, d)
                    && t < best.0
                {
                    best = (t, i as u16);
                }
            }
            // z of the camera frame is the ray parameter (the direction's forward part is 1).
            if best.0 < 4.0 {
                depth[v * W + u] = (best.0 * 1000.0).round() as u16;
                which[v * W + u] = best.1;
            }
        }
    }
    (depth, which)
}

/// The non-plane segment holding most of box `i`'s pixels.
fn segment_of<'a>(
    i: u16,
    which: &[u16],
    labels: &[u16],
    segs: &'a [SegmentRecord],
) -> Option<&'a SegmentRecord> {
    let mut count = vec![0usize; segs.len() + 1];
    for (&w, &l) in which.iter().zip(labels) {
        if w == i && l > 0 && segs[l as usize - 1].kind != depthflow_contract::SEGMENT_PLANE {
            count[l as usize] += 1;
        }
    }
    let (l, &n) = count.iter().enumerate().max_by_key(|&(_, n)| *n)?;
    (n > 0).then(|| &segs[l - 1])
}

#[test]
fn boxes_on_supports_are_objects_and_the_rest_structure() {
    let floor = Aabb {
        lo: [-4.0, -0.05, -1.0],
        hi: [4.0, 0.0, 2.5],
    };
    let wall = Aabb {
        lo: [-4.0, 0.0, 2.5],
        hi: [4.0, 3.0, 2.6],
    };
    let table = Aabb {
        lo: [-0.6, 0.72, 0.5],
        hi: [0.6, 0.75, 1.5],
    };
    let on_table = Aabb {
        lo: [-0.25, 0.75, 0.9],
        hi: [-0.13, 0.87, 1.0],
    };
    let hanging = Aabb {
        lo: [0.1, 1.0, 1.0],
        hi: [0.22, 1.1, 1.1],
    };
    let on_floor = Aabb {
        lo: [0.75, 0.0, 1.0],
        hi: [0.95, 0.2, 1.2],
    };
    let past_the_table = Aabb {
        lo: [-0.1, 0.75, 1.75],
        hi: [0.1, 0.9, 1.85],
    };
    let on_the_wall = Aabb {
        lo: [-0.3, 0.45, 2.35],
        hi: [-0.05, 0.65, 2.5],
    };
    let boxes = [
        floor,
        wall,
        table,
        on_table,
        hanging,
        on_floor,
        past_the_table,
        on_the_wall,
    ];
    let k = Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };
    let (depth, which) = render(&boxes, 35.0, k);
    let frame = header(W as u32, H as u32, k, 0.001);
    let expect = [
        (3u16, "on the table", SEGMENT_OBJECT, REASON_NONE),
        (4, "hanging above it", SEGMENT_STRUCTURE, REASON_NO_SUPPORT),
        (5, "on the floor", SEGMENT_OBJECT, REASON_NONE),
        (
            6,
            "past the table's edge",
            SEGMENT_STRUCTURE,
            REASON_OFF_SURFACE,
        ),
        (7, "on the wall", SEGMENT_STRUCTURE, REASON_NO_SUPPORT),
    ];
    let mut seg = Segmenter::new(SegmentConfig::default());
    let mut labels = vec![0u16; W * H];
    let segs = seg.segment(&frame, &depth, &mut labels).unwrap();
    for s in segs
        .iter()
        .filter(|s| s.kind == depthflow_contract::SEGMENT_PLANE)
    {
        println!("plane {:?} {} px {:?}", s.plane, s.pixel_count, s.bbox);
    }
    for &(i, what, kind, reason) in &expect {
        let s = segment_of(i, &which, &labels, &segs)
            .unwrap_or_else(|| panic!("box {what}: no segment"));
        println!(
            "box {what}: kind {} reason {} height {:.3} m",
            s.kind, s.reason, s.height_m
        );
        assert_eq!((s.kind, s.reason), (kind, reason), "box {what}");
    }
    // The object on the table is 12 cm tall.
    let s = segment_of(3, &which, &labels, &segs).unwrap();
    assert!((s.height_m - 0.12).abs() < 0.01, "{}", s.height_m);
    // Structure is counted per reason, and nothing of it is an object.
    let st = seg.stats();
    assert!(st.structure[REASON_NO_SUPPORT as usize] >= 2, "{st:?}");
    assert!(st.structure[REASON_OFF_SURFACE as usize] >= 1, "{st:?}");
    assert_eq!(
        st.objects,
        segs.iter().filter(|s| s.kind == SEGMENT_OBJECT).count()
    );

    // Off: every box is an object, as in the paper.
    let mut off = Segmenter::new(SegmentConfig {
        support: SupportMode::Off,
        ..Default::default()
    });
    let segs = off.segment(&frame, &depth, &mut labels).unwrap();
    for &(i, what, _, _) in &expect {
        let s = segment_of(i, &which, &labels, &segs).unwrap();
        assert_eq!(s.kind, SEGMENT_OBJECT, "box {what} with support off");
    }
}
