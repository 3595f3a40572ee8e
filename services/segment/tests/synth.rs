//! Synthetic tabletop scenes (depthflow-synth, Kinect v1 noise) with per-pixel ground truth.

use depthflow_contract::{FrameHeader, SEGMENT_OBJECT, SEGMENT_PLANE, SegmentRecord};
use depthflow_segment::{SegmentConfig, Segmenter, normal_angle_deg};
use depthflow_synth::{PlaneKind, SceneConfig, SynthFrame, render};

fn header(s: &SynthFrame) -> FrameHeader {
    let mut f = FrameHeader {
        width: s.width,
        height: s.height,
        depth_unit_m: s.depth_unit_m,
        ..Default::default()
    };
    f.set_intrinsics(s.intrinsics);
    f
}

/// IoU of the object segment that best covers ground-truth instance `inst` (its pixels with
/// a depth reading: nothing can be segmented without one).
fn best_object_iou(segs: &[SegmentRecord], labels: &[u16], s: &SynthFrame, inst: u16) -> f64 {
    let mut best = 0.0f64;
    for (k, r) in segs.iter().enumerate() {
        if r.kind != SEGMENT_OBJECT {
            continue;
        }
        let l = k as u16 + 1;
        let (mut inter, mut uni) = (0u64, 0u64);
        for ((&a, &b), &d) in labels.iter().zip(&s.instance).zip(&s.depth) {
            let p = a == l;
            let t = b == inst && d != 0;
            inter += (p && t) as u64;
            uni += (p || t) as u64;
        }
        if uni > 0 {
            best = best.max(inter as f64 / uni as f64);
        }
    }
    best
}

/// (mean object IoU, mean table/floor normal error, max normal error, objects, planes)
fn evaluate(cfg: SegmentConfig, scenes: u64) -> (f64, f64, f64, usize, usize) {
    let mut seg = Segmenter::new(cfg);
    let (mut iou_sum, mut n_obj) = (0.0, 0usize);
    let (mut ang_sum, mut ang_max, mut n_pl) = (0.0, 0.0f64, 0usize);
    for i in 0..scenes {
        let s = render(2020, i, &SceneConfig::default());
        let f = header(&s);
        let mut labels = vec![0u16; s.depth.len()];
        let segs = seg.segment(&f, &s.depth, &mut labels).unwrap();
        let mut scene_iou = Vec::new();
        for o in &s.objects {
            let best = best_object_iou(&segs, &labels, &s, o.instance);
            scene_iou.push(best);
            iou_sum += best;
            n_obj += 1;
        }
        let mut scene_ang = Vec::new();
        for (pi, p) in s.planes.iter().enumerate() {
            if p.kind == PlaneKind::Wall || p.pixel_count < 5000 {
                continue;
            }
            // The predicted plane that covers most of this plane's pixels.
            let gl = pi as u8 + 1;
            let mut overlap = vec![0u64; segs.len() + 1];
            for (&a, &g) in labels.iter().zip(&s.plane_label) {
                if g == gl {
                    overlap[a as usize] += 1;
                }
            }
            let best = (1..=segs.len())
                .filter(|&k| segs[k - 1].kind == SEGMENT_PLANE)
                .max_by_key(|&k| (overlap[k], std::cmp::Reverse(k)));
            let ang = match best {
                Some(k) if overlap[k] > 0 => {
                    let q = segs[k - 1].plane;
                    normal_angle_deg(
                        p.coeffs,
                        [q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64],
                    )
                }
                _ => 90.0,
            };
            scene_ang.push((p.kind.name(), ang));
            ang_sum += ang;
            ang_max = ang_max.max(ang);
            n_pl += 1;
        }
        println!("scene {i}: object IoU {scene_iou:.3?} plane error deg {scene_ang:.3?}");
    }
    (
        iou_sum / n_obj.max(1) as f64,
        ang_sum / n_pl.max(1) as f64,
        ang_max,
        n_obj,
        n_pl,
    )
}

/// The targets over 100 scenes: table/floor normal error at most 1 deg, mean
/// object IoU at least 0.9. Measured: IoU 0.906 with the renderer's version 3 (necked soda
/// cans, arched cap visors); 0.907 with version 2 (0.872 before thin objects were closed and
/// coplanar patches kept, see `SegmentConfig::thin_close_px`), and with the segmenter's RNG
/// seeded 0, 1, 2, 3 instead: 0.906, 0.906, 0.906, 0.905. Per class (version 2, default
/// seed): apple 0.99, banana 0.99,
/// cereal box 0.98, soda and food cans 0.96, bowl 0.95, coffee mug 0.88, cap 0.85, comb
/// 0.75, scissors 0.74. Combs are lost whole beyond about 1.4 m, where their 8 mm lie
/// inside the band and the disparity step is 6-7 mm. Mugs lose pixels the fill gives them:
/// ground truth here counts only pixels with a reading.
#[test]
fn synthetic_scenes_planes_and_objects() {
    let (iou, ang, ang_max, n_obj, n_pl) = evaluate(SegmentConfig::default(), 100);
    println!(
        "synthetic 100 scenes: mean object IoU {iou:.3} over {n_obj} objects; table/floor \
         normal error mean {ang:.3} deg, max {ang_max:.3} deg over {n_pl} planes"
    );
    assert!(ang <= 1.0, "mean normal error {ang}");
    assert!(iou >= 0.9, "mean object IoU {iou}");
}

/// Each rendered object's best object segment and how many of its pixels with a reading it
/// covers (IoU), over `frames` frames of seed `seed`.
fn object_ious(seed: u64, frames: u64, cfg: &SceneConfig) -> Vec<f64> {
    let mut seg = Segmenter::new(SegmentConfig::default());
    let mut out = Vec::new();
    for i in 0..frames {
        let s = render(seed, i, cfg);
        let f = header(&s);
        let mut labels = vec![0u16; s.depth.len()];
        let segs = seg.segment(&f, &s.depth, &mut labels).unwrap();
        for o in &s.objects {
            out.push(best_object_iou(&segs, &labels, &s, o.instance));
        }
    }
    out
}

/// One bowl per frame seen from low (8-15 degrees of elevation), where the largest plane
/// is the wall behind the table.
fn low_bowls(frames: u64) -> Vec<f64> {
    let cfg = SceneConfig {
        classes: vec!["bowl".into()],
        min_objects: 1,
        max_objects: 1,
        elevation_deg: Some((8.0, 15.0)),
        ..SceneConfig::default()
    };
    object_ious(9, frames, &cfg)
}

/// Seen from low, a bowl's far wall shows over its front rim as a strip of its own, and
/// only the frame of the plane it stands on (not the wall's) lets `merge_overlapping`
/// join the two. Over these 40 frames: 8 whole (IoU >= 0.8), mean IoU 0.700, in the
/// largest plane's frame; 21 whole, mean 0.784, in the supporting plane's.
#[test]
fn bowls_seen_from_low_stay_whole() {
    let ious = low_bowls(40);
    let whole = ious.iter().filter(|&&v| v >= 0.8).count();
    let mean = ious.iter().sum::<f64>() / ious.len().max(1) as f64;
    println!(
        "bowls from 8-15 degrees: {whole} of {} whole (IoU >= 0.8), mean IoU {mean:.3}",
        ious.len()
    );
    assert!(whole >= 20, "{whole} whole");
    assert!(mean >= 0.77, "mean IoU {mean}");
}

/// Objects standing close (`close_gap_m`): where two sides meet at one depth no depth step
/// parts them, and the segment stage joins them. The share found (IoU >= 0.5) falls with the
/// gap: over these 40 frames 145 of 155 objects at 0.5-2.5 cm, 145 of 150 at 2-4 cm, 136
/// of 137 with the default spacing. The floors guard those shares; they are not a goal.
#[test]
fn close_objects_share_found() {
    let found = |gap: Option<f64>| {
        let cfg = SceneConfig {
            close_gap_m: gap,
            ..SceneConfig::default()
        };
        let ious = object_ious(9, 40, &cfg);
        let n = ious.iter().filter(|&&v| v >= 0.5).count();
        (n, ious.len())
    };
    let (near, n_near) = found(Some(0.005));
    let (mid, n_mid) = found(Some(0.02));
    let (apart, n_apart) = found(None);
    println!(
        "objects found (IoU >= 0.5): {near} of {n_near} at 0.5-2.5 cm, {mid} of {n_mid} at \
         2-4 cm, {apart} of {n_apart} with the default spacing"
    );
    let share = |a: usize, n: usize| a as f64 / n.max(1) as f64;
    assert!(share(apart, n_apart) >= 0.97, "{apart} of {n_apart}");
    assert!(share(mid, n_mid) >= 0.93, "{mid} of {n_mid}");
    assert!(share(near, n_near) >= 0.9, "{near} of {n_near}");
}
