#![allow(clippy::needless_range_loop)]
mod common;
use common::*;
use depthflow_synth::*;

fn clean(w: u32, h: u32) -> SceneConfig {
    SceneConfig {
        width: w,
        height: h,
        noise: false,
        ..SceneConfig::default()
    }
}

/// How far (m) a camera point lies outside the object's oriented box.
fn outside(o: &SynthObject, p: [f64; 3]) -> f64 {
    let q = [
        p[0] - o.center_f64[0],
        p[1] - o.center_f64[1],
        p[2] - o.center_f64[2],
    ];
    let r = &o.rotation;
    let mut worst = 0.0f64;
    for k in 0..3 {
        // object axis k in camera frame is column k of `rotation`
        let along = r[0][k] * q[0] + r[1][k] * q[1] + r[2][k] * q[2];
        worst = worst.max(along.abs() - o.size[k] as f64 / 2.0);
    }
    worst
}

/// Sensor noise bound (m) at depth z: 5 sigma plus one quantisation step.
fn noise_bound(z: f64) -> f64 {
    let p = NoiseParams::default();
    let fb = p.disparity_focal_px * p.baseline_m;
    (5.0 * p.disparity_sigma_px + 1.5 * p.disparity_step_px) * z * z / fb + 0.001
}

fn check_ground_truth(cfg: &SceneConfig, frames: u64, bound: impl Fn(f64) -> f64) -> (f64, f64) {
    let mut worst_obj = 0.0f64;
    let mut worst_plane = 0.0f64;
    for i in 0..frames {
        let f = render(11, i, cfg);
        let w = f.width as usize;
        assert!(!f.objects.is_empty(), "frame {i} has no object");
        for (j, &d) in f.depth.iter().enumerate() {
            if d == 0 {
                continue;
            }
            let z = d as f64 / 1000.0;
            let p = back(&f.intrinsics, j % w, j / w, z);
            let id = f.instance[j];
            if id > 0 {
                let o = &f.objects[id as usize - 1];
                assert_eq!(o.instance, id);
                let e = outside(o, p);
                worst_obj = worst_obj.max(e);
                assert!(
                    e <= bound(z),
                    "frame {i} px {j}: {} {e} m outside its box",
                    o.class_name
                );
            }
            let l = f.plane_label[j];
            if l > 0 {
                assert_eq!(id, 0);
                let c = f.planes[l as usize - 1].coeffs;
                // distance along the ray to the plane, in depth units
                let e = (c[0] * p[0] + c[1] * p[1] + c[2] * p[2] + c[3]).abs();
                worst_plane = worst_plane.max(e);
                assert!(e <= bound(z), "frame {i} px {j}: {e} m off the plane");
            }
        }
    }
    (worst_obj, worst_plane)
}

#[test]
fn ground_truth_matches_exact_depth() {
    // mm rounding: 0.5 mm along z, so at most ~0.6 mm in 3D
    let (o, p) = check_ground_truth(&clean(640, 480), 12, |_| 0.0008);
    println!(
        "noise off: worst object excess {:.4} mm, worst plane residual {:.4} mm",
        o * 1e3,
        p * 1e3
    );
}

#[test]
fn ground_truth_matches_noisy_depth_within_noise() {
    let cfg = SceneConfig::default();
    let (o, p) = check_ground_truth(&cfg, 8, noise_bound);
    println!(
        "noise on: worst object excess {:.2} mm, worst plane residual {:.2} mm",
        o * 1e3,
        p * 1e3
    );
}

#[test]
fn fitted_planes_recover_true_coefficients() {
    // floor and table (walls are 2-4 m away, where the noise is 4-16x larger)
    for noise in [false, true] {
        let cfg = SceneConfig {
            noise,
            ..SceneConfig::default()
        };
        let mut worst = 0.0f64;
        let mut fitted = 0;
        for i in 0..10 {
            let f = render(3, i, &cfg);
            let w = f.width as usize;
            for (k, pl) in f.planes.iter().enumerate() {
                let pts: Vec<[f64; 3]> = (0..f.depth.len())
                    .filter(|&j| f.plane_label[j] as usize == k + 1 && f.depth[j] > 0)
                    .map(|j| back(&f.intrinsics, j % w, j / w, f.depth[j] as f64 / 1000.0))
                    .collect();
                if pts.len() < 2000 || pl.kind == PlaneKind::Wall {
                    continue;
                }
                let (est, _) = fit_plane(&pts);
                let a = angle_deg(est, pl.coeffs);
                let dd = (est[3] - pl.coeffs[3]).abs();
                worst = worst.max(a);
                fitted += 1;
                assert!(
                    a < 0.5,
                    "frame {i} {}: normal off by {a} deg",
                    pl.kind.name()
                );
                assert!(
                    dd < 0.01,
                    "frame {i} {}: offset off by {dd} m",
                    pl.kind.name()
                );
            }
        }
        println!("noise {noise}: {fitted} planes fitted, worst normal error {worst:.4} deg");
        assert!(fitted >= 10);
    }
}

const PINNED_CHECKSUM: u64 = 0x0c79_4cbf_e16e_ffc0;

#[test]
fn rendering_is_deterministic_and_seeds_differ() {
    let cfg = SceneConfig::default();
    let a = render(42, 5, &cfg);
    let b = render(42, 5, &cfg);
    assert_eq!(a, b);
    let c = render(43, 5, &cfg);
    let d = render(42, 6, &cfg);
    assert_ne!(a.depth, c.depth);
    assert_ne!(a.depth, d.depth);
    // the scene does not depend on the noise switch
    let e = render(42, 5, &clean(640, 480));
    assert_eq!(a.instance, e.instance);
    assert_eq!(a.objects, e.objects);
    // a fixed frame's checksum (FNV-1a of the depth bytes) pins the output across machines
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in &a.depth {
        for b in v.to_le_bytes() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    println!("checksum of render(42, 5): {h:016x}");
    // Pinned: a change here means the generator changed (update it on purpose, with
    // `GENERATOR_VERSION`) or the
    // platform's float maths differs (which the crate promises not to depend on).
    assert_eq!(h, PINNED_CHECKSUM);
}

/// `elevation_deg` puts every frame's camera in that range (video 5); the default mix's
/// random views reach below 20 degrees, where a robot's camera sees objects nearly side on.
#[test]
fn elevation_range_is_kept() {
    let low = SceneConfig {
        elevation_deg: Some((10.0, 12.0)),
        ..clean(160, 120)
    };
    for i in 0..20 {
        let f = render(3, i, &low);
        assert_eq!(f.camera.video, 5);
        assert!((10.0..=12.0).contains(&f.camera.elevation_deg));
    }
    let mix = clean(160, 120);
    let below_20 = (0..400)
        .filter(|&i| render(3, i, &mix).camera.elevation_deg < 20.0)
        .count();
    // 25 % random views, 12 of their 67 degrees below 20: about 18 of 400 frames.
    assert!(
        (6..=36).contains(&below_20),
        "{below_20} of 400 frames below 20 degrees"
    );
    let bad = SceneConfig {
        elevation_deg: Some((30.0, 20.0)),
        ..SceneConfig::default()
    };
    assert!(bad.validate().is_err());
}

/// Whether the object's visible box reaches the image's edge.
fn touches_edge(o: &SynthObject, f: &SynthFrame) -> bool {
    o.bbox.x0 == 0 || o.bbox.y0 == 0 || o.bbox.x1 == f.width || o.bbox.y1 == f.height
}

/// `edge_cut_fraction` is each object's chance to be drawn where the image's edge cuts it:
/// none are cut at 0 (whole objects keep 2 px from the edge); at 1 about half are (a view
/// whose table lies inside the image, or whose table edge beyond the image is out of range,
/// has no such place, and the object is placed whole).
#[test]
fn edge_cut_share_is_kept() {
    let count = |fraction: f64| {
        let cfg = SceneConfig {
            edge_cut_fraction: fraction,
            ..clean(160, 120)
        };
        let (mut cut, mut all) = (0, 0);
        for i in 0..60 {
            let f = render(4, i, &cfg);
            all += f.objects.len();
            cut += f.objects.iter().filter(|o| touches_edge(o, &f)).count();
        }
        (cut, all)
    };
    let (none, n0) = count(0.0);
    let (most, n1) = count(1.0);
    let (some, n2) = count(0.15);
    println!(
        "objects cut by the edge: {none} of {n0} at 0, {some} of {n2} at 0.15, {most} of {n1} at 1"
    );
    assert_eq!(none, 0);
    assert!(most * 10 >= n1 * 4, "{most} of {n1}");
    assert!(
        some * 100 >= n2 * 4 && some * 100 <= n2 * 20,
        "{some} of {n2}"
    );
    let bad = SceneConfig {
        edge_cut_fraction: 1.5,
        ..SceneConfig::default()
    };
    assert!(bad.validate().is_err());
}

#[test]
fn every_class_appears_and_objects_are_visible() {
    let cfg = clean(320, 240);
    let mut seen = [0usize; 10];
    let mut videos = [0usize; 6];
    let mut counts = [0usize; 33];
    for i in 0..100 {
        let f = render(9, i, &cfg);
        assert!(!f.objects.is_empty() && f.objects.len() <= 6);
        counts[f.objects.len()] += 1;
        videos[f.camera.video as usize] += 1;
        for o in &f.objects {
            seen[o.class_id as usize] += 1;
            assert_eq!(CLASSES[o.class_id as usize], o.class_name);
            assert!(
                o.pixel_count >= 25,
                "{} has {} px",
                o.class_name,
                o.pixel_count
            );
            assert!(o.bbox.x1 <= f.width && o.bbox.y1 <= f.height && o.bbox.area() > 0);
            let n = (o.bbox.y0..o.bbox.y1)
                .flat_map(|y| (o.bbox.x0..o.bbox.x1).map(move |x| (y * f.width + x) as usize))
                .filter(|&j| f.instance[j] == o.instance)
                .count();
            assert_eq!(n as u32, o.pixel_count);
        }
        assert!((8.0..=75.0).contains(&f.camera.elevation_deg));
        assert!((0.6..=1.5).contains(&f.camera.distance_m));
    }
    println!(
        "class counts over 100 scenes: {seen:?}; videos 1/2/4/5: {:?}; objects per scene: {:?}",
        [videos[1], videos[2], videos[4], videos[5]],
        &counts[..7]
    );
    assert!(seen.iter().all(|&n| n > 0), "{seen:?}");
    assert!(videos[1] > 0 && videos[2] > 0 && videos[4] > 0 && videos[5] > 0);
}

#[test]
fn class_filter_and_other_sizes() {
    let cfg = SceneConfig {
        width: 160,
        height: 120,
        classes: vec!["bowl".into(), "soda_can".into()],
        min_objects: 2,
        max_objects: 3,
        ..SceneConfig::default()
    };
    cfg.validate().unwrap();
    for i in 0..10 {
        let f = render(1, i, &cfg);
        assert_eq!(f.depth.len(), 160 * 120);
        assert!((f.intrinsics.fx - 570.3 / 4.0).abs() < 1e-9);
        for o in &f.objects {
            assert!(o.class_name == "bowl" || o.class_name == "soda_can");
        }
    }
    assert_eq!(class_id("scissors"), Some(8));
    assert_eq!(class_id("ball"), None);
    let bad = SceneConfig {
        classes: vec!["ball".into()],
        ..SceneConfig::default()
    };
    assert!(bad.validate().is_err());
}

/// `close_gap_m` puts objects beside each other: the nearest neighbour's footprint (the
/// box's larger half-extent around its centre, in the table plane) lies a few centimetres
/// away, where the default keeps them apart.
#[test]
fn close_objects_stand_close() {
    let gaps = |close: Option<f64>| {
        let cfg = SceneConfig {
            close_gap_m: close,
            min_objects: 3,
            max_objects: 5,
            ..clean(160, 120)
        };
        let mut out = Vec::new();
        for i in 0..40 {
            let f = render(6, i, &cfg);
            let Some(table) = f.planes.last() else {
                continue;
            };
            let n = table.coeffs;
            for (a, oa) in f.objects.iter().enumerate() {
                let nearest = f
                    .objects
                    .iter()
                    .enumerate()
                    .filter(|&(b, _)| b != a)
                    .map(|(_, ob)| {
                        let d: Vec<f64> = (0..3)
                            .map(|k| ob.center_f64[k] - oa.center_f64[k])
                            .collect();
                        let up: f64 = (0..3).map(|k| d[k] * n[k]).sum();
                        let flat = ((0..3).map(|k| d[k] * d[k]).sum::<f64>() - up * up)
                            .max(0.0)
                            .sqrt();
                        let r = |o: &SynthObject| f64::from(o.size[0].max(o.size[1])) / 2.0;
                        flat - r(oa) - r(ob)
                    })
                    .fold(f64::INFINITY, f64::min);
                if nearest.is_finite() {
                    out.push(nearest);
                }
            }
        }
        out.sort_by(f64::total_cmp);
        out
    };
    let (near, apart) = (gaps(Some(0.005)), gaps(None));
    let median = |v: &[f64]| v.get(v.len() / 2).copied().unwrap_or(f64::NAN);
    println!(
        "nearest footprint gap, median: {:.3} m close ({} objects), {:.3} m default ({})",
        median(&near),
        near.len(),
        median(&apart),
        apart.len()
    );
    assert!(median(&near) < 0.03, "{}", median(&near));
    assert!(median(&apart) > 0.06, "{}", median(&apart));
    let bad = SceneConfig {
        close_gap_m: Some(0.8),
        ..SceneConfig::default()
    };
    assert!(bad.validate().is_err());
}
