//! Real Kinect frames: Washington RGB-D Object full frames (turntable scenes).

mod common;
use common::*;
use depthflow_segment::{SegmentConfig, Segmenter};

fn washington_mean_iou(single_object: bool) -> Option<f64> {
    washington_mean_iou_with(SegmentConfig {
        single_object,
        ..Default::default()
    })
}

fn washington_mean_iou_with(cfg: SegmentConfig) -> Option<f64> {
    let single_object = cfg.single_object;
    let dir = depthflow_contract::data_or_skip("washington-object-full")?;
    let frames = washington_frames(&dir);
    assert_eq!(frames.len(), 11, "expected the 11 Washington full frames");
    let mut seg = Segmenter::new(cfg);
    let mut sum = 0.0;
    for (depth, mask) in &frames {
        let (w, h, d) = read_u16(depth);
        let m = read_mask(mask);
        let f = header(w, h, washington(), 0.001);
        let mut labels = vec![0u16; d.len()];
        let segs = seg.segment(&f, &d, &mut labels).unwrap();
        let iou = best_object_iou(&labels, &segs, &m);
        {
            let best = (0..segs.len())
                .filter(|&k| segs[k].kind == depthflow_contract::SEGMENT_OBJECT)
                .max_by(|&a, &b| {
                    common::iou(&labels, a as u16 + 1, &m).total_cmp(&common::iou(
                        &labels,
                        b as u16 + 1,
                        &m,
                    ))
                });
            if let Some(k) = best {
                let l = k as u16 + 1;
                let pred = labels.iter().filter(|&&a| a == l).count();
                let mask = m.iter().filter(|&&a| a).count();
                let inter = labels
                    .iter()
                    .zip(&m)
                    .filter(|(a, b)| **a == l && **b)
                    .count();
                let nodepth = m.iter().zip(&d).filter(|(a, b)| **a && **b == 0).count();
                println!("   pred {pred} mask {mask} inter {inter} mask-without-depth {nodepth}");
            }
        }
        if let Some(dir) = std::env::var_os("SEGMENT_DUMP") {
            // Debug view: planes grey levels, objects coloured, mask outline red.
            let mut img = image::RgbImage::new(w, h);
            for (i, px) in img.pixels_mut().enumerate() {
                let l = labels[i] as usize;
                let c = match segs.get(l.wrapping_sub(1)) {
                    None => [0, 0, 0],
                    Some(s) if s.kind == depthflow_contract::SEGMENT_PLANE => {
                        let g = (40 + 35 * l) as u8;
                        [g, g, g]
                    }
                    Some(_) => [(l * 67 % 200) as u8 + 55, (l * 131 % 200) as u8 + 55, 255],
                };
                px.0 = if m[i] { [255, c[1] / 2, c[2] / 2] } else { c };
            }
            let name = depth
                .file_name()
                .unwrap()
                .to_string_lossy()
                .replace("_depth", &format!("_seg{}", single_object as u8));
            img.save(std::path::Path::new(&dir).join(&name)).unwrap();
            // Zoom on the mask's box.
            let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
            for (i, &b) in m.iter().enumerate() {
                if b {
                    let (u, v) = (i as u32 % w, i as u32 / w);
                    (x0, y0, x1, y1) = (x0.min(u), y0.min(v), x1.max(u), y1.max(v));
                }
            }
            let (x0, y0) = (x0.saturating_sub(20), y0.saturating_sub(20));
            let (cw, ch) = ((x1 + 20).min(w - 1) - x0, (y1 + 20).min(h - 1) - y0);
            let crop = image::imageops::crop_imm(&img, x0, y0, cw, ch).to_image();
            let big = image::imageops::resize(
                &crop,
                cw * 4,
                ch * 4,
                image::imageops::FilterType::Nearest,
            );
            big.save(std::path::Path::new(&dir).join(format!("zoom_{name}")))
                .unwrap();
        }
        println!(
            "{} single={single_object}: planes {} objects {} best IoU {iou:.3} stats {:?}",
            depth.file_name().unwrap().to_string_lossy(),
            seg.stats().planes,
            seg.stats().objects,
            seg.stats().plane_iterations
        );
        println!(
            "   plane areas {:.3?} pixels {:?}",
            seg.stats().plane_areas_m2,
            segs.iter()
                .filter(|s| s.kind == 1)
                .map(|s| s.pixel_count)
                .collect::<Vec<_>>()
        );
        let mut hist = std::collections::BTreeMap::new();
        for (i, &l) in labels.iter().enumerate() {
            if m[i] {
                let kind = if l == 0 { 0 } else { segs[l as usize - 1].kind };
                *hist.entry((l, kind)).or_insert(0usize) += 1;
            }
        }
        println!("   mask pixels by (label, kind): {hist:?}");
        sum += iou;
    }
    let mean = sum / frames.len() as f64;
    println!("washington mean best-object IoU (single_object={single_object}): {mean:.3}");
    Some(mean)
}

/// Default config, the check that matters: measured 0.881 (apple 0.930 0.918, ball 0.829
/// 0.829 0.834, bowl 0.940 0.947 0.952, cell phone 0.836 0.833 0.838; with the plain MMLESAC
/// bound 0.878: apple 0.919, phones 0.823 0.805 0.846).
#[test]
fn washington_default_mode_iou() {
    if let Some(mean) = washington_mean_iou(false) {
        assert!(mean >= 0.85, "mean IoU {mean:.3}");
    }
}

/// The score must not hinge on a lucky RNG seed. Measured at seeds 1-6: 0.877, 0.878,
/// 0.879, 0.883, 0.877, 0.877 (with the plain MMLESAC bound, `guided_bound = false`: 0.877,
/// 0.878, 0.876, 0.877, 0.878, 0.877). Before the planes were ordered by size and merged parts kept
/// their whole footprints: 0.841, 0.836, 0.876 at seeds 1-3 (a bowl split in two, or merged
/// with its neighbour when a smaller plane was found before the table).
#[test]
fn washington_iou_does_not_depend_on_the_seed() {
    for seed in 1..=6 {
        let cfg = SegmentConfig {
            seed,
            ..Default::default()
        };
        if let Some(mean) = washington_mean_iou_with(cfg) {
            assert!(mean >= 0.87, "seed {seed}: mean IoU {mean:.3}");
        }
    }
}

/// Turntable mode: measured 0.881 (the same segment is picked on every frame).
#[test]
fn washington_single_object_iou() {
    if let Some(mean) = washington_mean_iou(true) {
        assert!(mean >= 0.85, "mean IoU {mean:.3}");
    }
}

/// RGB-D Scenes v2 frame 00620 (not used for training or tuning anything else): a bowl, a
/// soda can and a cereal box on a round table, seen from close by. Boxes drawn by hand on
/// the colour image (`[x0, y0, x1, y1)`, which the depth is registered to). Each object must
/// be one segment: before the rim test of `merge_overlapping` the bowl came out as its inside
/// and its near outer wall (box IoU 0.574 and 0.672).
#[test]
fn scenes_v2_objects_are_one_segment_each() {
    let Some(dir) = depthflow_contract::data_or_skip("washington-scenes-v2") else {
        return;
    };
    let (w, h, d) = read_u16(&dir.join("00620-depth.png"));
    let f = header(w, h, washington(), 0.0001);
    let mut seg = Segmenter::new(SegmentConfig::default());
    let mut labels = vec![0u16; d.len()];
    let segs = seg.segment(&f, &d, &mut labels).unwrap();
    let truth = [
        ("bowl", [145, 195, 238, 278]),
        ("soda_can", [250, 285, 304, 387]),
        ("cereal_box", [378, 84, 486, 317]),
    ];
    let area = |b: [u32; 4]| f64::from((b[2] - b[0]) * (b[3] - b[1]));
    for (name, t) in truth {
        let ious: Vec<f64> = segs
            .iter()
            .filter(|s| s.kind == depthflow_contract::SEGMENT_OBJECT)
            .map(|s| {
                let b = [s.bbox.x0, s.bbox.y0, s.bbox.x1, s.bbox.y1];
                let iw = b[2].min(t[2]).saturating_sub(b[0].max(t[0]));
                let ih = b[3].min(t[3]).saturating_sub(b[1].max(t[1]));
                let inter = f64::from(iw * ih);
                inter / (area(b) + area(t) - inter)
            })
            .filter(|&iou| iou > 0.1)
            .collect();
        println!("scenes v2 00620 {name}: box IoU of the overlapping object segments {ious:.3?}");
        assert_eq!(ious.len(), 1, "{name}: {ious:?}");
        assert!(ious[0] >= 0.8, "{name}: {ious:?}");
    }
}
