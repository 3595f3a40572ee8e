//! Plane recovery on synthetic point sets with known outlier fractions, bad input,
//! determinism.

mod common;
use common::*;
use depthflow_contract::{Intrinsics, SEGMENT_OBJECT, SEGMENT_PLANE};
use depthflow_segment::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A plane `n.p + d = 0` sampled in front of the camera with Gaussian noise `sigma`, plus a
/// fraction `outliers` of points uniform in the box. Returns the cloud and inlier flags.
fn plane_set(seed: u64, n_pts: usize, outliers: f64, sigma: f64) -> (Cloud, Vec<bool>, [f64; 4]) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = [0.1f64, -0.8, -0.4];
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    let n = [n[0] / l, n[1] / l, n[2] / l];
    let d = 0.7;
    let mut pts = Vec::new();
    let mut truth = Vec::new();
    for _ in 0..n_pts {
        if rng.random::<f64>() < outliers {
            pts.push([
                rng.random_range(-1.5f32..1.5),
                rng.random_range(-1.5f32..1.5),
                rng.random_range(0.5f32..3.5),
            ]);
            truth.push(false);
        } else {
            let x: f64 = rng.random_range(-1.0..1.0);
            let z: f64 = rng.random_range(1.0..3.0);
            let y = -(n[0] * x + n[2] * z + d) / n[1];
            // Box-Muller noise along the normal.
            let (a, b): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
            let e = sigma * (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos();
            pts.push([
                (x + e * n[0]) as f32,
                (y + e * n[1]) as f32,
                (z + e * n[2]) as f32,
            ]);
            truth.push(true);
        }
    }
    (
        Cloud::from_points(&pts),
        truth,
        orient([n[0], n[1], n[2], d]),
    )
}

fn f1(fit: &PlaneFit, truth: &[bool]) -> f64 {
    let mut pred = vec![false; truth.len()];
    for &i in &fit.inliers {
        pred[i as usize] = true;
    }
    let tp = pred.iter().zip(truth).filter(|(p, t)| **p && **t).count() as f64;
    let fp = pred.iter().zip(truth).filter(|(p, t)| **p && !**t).count() as f64;
    let fneg = pred.iter().zip(truth).filter(|(p, t)| !**p && **t).count() as f64;
    2.0 * tp / (2.0 * tp + fp + fneg)
}

#[test]
fn all_methods_recover_planes_under_outliers() {
    for method in [
        PlaneMethod::Mmlesac,
        PlaneMethod::Mlesac,
        PlaneMethod::Ransac,
    ] {
        for (k, &outliers) in [0.1, 0.5, 0.8].iter().enumerate() {
            let (cloud, truth, gt) = plane_set(10 + k as u64, 20_000, outliers, 0.002);
            let params = FitParams {
                threshold_m: 0.006,
                max_iterations: 2000,
                ..Default::default()
            };
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let fit = fit_plane(&cloud, method, &params, &mut rng).unwrap();
            let angle = normal_angle_deg(fit.coeffs, gt);
            let f = f1(&fit, &truth);
            println!(
                "{method} outliers {outliers}: angle {angle:.3} deg, d err {:.4} m, F1 {f:.4}, iterations {}",
                (fit.coeffs[3] - gt[3]).abs(),
                fit.iterations
            );
            assert!(angle < 0.5, "{method} {outliers}: angle {angle}");
            assert!((fit.coeffs[3] - gt[3]).abs() < 0.005);
            assert!(f > 0.95, "{method} {outliers}: F1 {f}");
            assert!(fit.coeffs[3] > 0.0, "normal towards the camera");
        }
    }
}

#[test]
fn fit_rejects_too_few_and_degenerate_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let p = FitParams::default();
    let two = Cloud::from_points(&[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]);
    assert!(matches!(
        fit_plane(&two, PlaneMethod::Mmlesac, &p, &mut rng),
        Err(SegmentError::TooFewPoints(2))
    ));
    let line: Vec<[f32; 3]> = (0..100).map(|i| [i as f32 * 0.01, 0.0, 1.0]).collect();
    for m in [
        PlaneMethod::Mmlesac,
        PlaneMethod::Mlesac,
        PlaneMethod::Ransac,
    ] {
        let r = fit_plane(&Cloud::from_points(&line), m, &p, &mut rng);
        assert!(
            matches!(r, Err(SegmentError::Degenerate { .. })),
            "{m}: {r:?}"
        );
    }
}

/// A floor + a box-shaped object rendered as a depth image (pinhole), for stage tests.
fn toy_frame() -> (depthflow_contract::FrameHeader, Vec<u16>) {
    let (w, h) = (160u32, 120u32);
    let k = Intrinsics::WASHINGTON.scaled(0.25, 0.25);
    let f = header(w, h, k, 0.001);
    let mut depth = vec![0u16; (w * h) as usize];
    // Camera 1 m above a floor (y down = towards the floor), looking slightly down.
    for v in 0..h {
        for u in 0..w {
            let ray = [(u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0];
            // Tilt: floor plane 0.5 y + 0.866 ... simply a plane y*0.8 + z*0.6 = 1.2
            let n = [0.0, 0.8, 0.6];
            let denom = n[1] * ray[1] + n[2] * ray[2];
            let mut t = if denom > 1e-6 { 1.2 / denom } else { 0.0 };
            // Object: a fronto-parallel box face 0.2 m in front of the floor.
            if (60..100).contains(&u) && (40..70).contains(&v) {
                t = t.min(1.4);
            }
            if t > 0.0 && t < 6.0 {
                depth[(v * w + u) as usize] = (t * 1000.0).round() as u16;
            }
        }
    }
    (f, depth)
}

#[test]
fn same_seed_gives_identical_labels() {
    let (f, depth) = toy_frame();
    let mut a = vec![0u16; depth.len()];
    let mut b = vec![0u16; depth.len()];
    // The toy's object is a lone fronto-parallel face in front of the floor, resting on
    // nothing: support reasoning (its own tests: support.rs) would make it structure.
    let cfg = SegmentConfig {
        support: depthflow_segment::SupportMode::Off,
        ..Default::default()
    };
    let mut s1 = Segmenter::new(cfg.clone());
    let r1 = s1.segment(&f, &depth, &mut a).unwrap();
    // The same segmenter twice (scratch reuse) and a fresh one.
    let r2 = s1.segment(&f, &depth, &mut b).unwrap();
    assert_eq!(a, b);
    assert_eq!(r1, r2);
    let mut s2 = Segmenter::new(cfg);
    let r3 = s2.segment(&f, &depth, &mut b).unwrap();
    assert_eq!(a, b);
    assert_eq!(r1, r3);
    assert!(r1.iter().any(|s| s.kind == SEGMENT_PLANE));
    assert!(r1.iter().any(|s| s.kind == SEGMENT_OBJECT));
    for s in &r1 {
        assert!(
            s.centroid
                .iter()
                .chain(&s.extent)
                .chain(&s.plane)
                .all(|v| v.is_finite())
        );
    }
}

#[test]
fn bad_input_is_an_error_or_empty_never_a_panic() {
    let (f, depth) = toy_frame();
    let mut seg = Segmenter::new(SegmentConfig::default());
    let mut labels = vec![0u16; depth.len()];
    // Wrong depth length.
    assert!(matches!(
        seg.segment(&f, &depth[1..], &mut labels),
        Err(SegmentError::Frame { .. })
    ));
    // Wrong label length.
    let mut short = vec![0u16; 10];
    assert!(matches!(
        seg.segment(&f, &depth, &mut short),
        Err(SegmentError::LabelLength { .. })
    ));
    // All-zero depth: empty table, all labels 0.
    let zeros = vec![0u16; depth.len()];
    labels.fill(7);
    let r = seg.segment(&f, &zeros, &mut labels).unwrap();
    assert!(r.is_empty());
    assert!(labels.iter().all(|&l| l == 0));
    // A constant depth (one fronto-parallel wall) and a single valid pixel.
    let wall = vec![1500u16; depth.len()];
    let r = seg.segment(&f, &wall, &mut labels).unwrap();
    assert!(r.iter().all(|s| s.plane.iter().all(|v| v.is_finite())));
    let mut one = vec![0u16; depth.len()];
    one[500] = 800;
    let r = seg.segment(&f, &one, &mut labels).unwrap();
    assert!(r.iter().all(|s| s.kind != SEGMENT_PLANE));
    // Broken intrinsics and a bad config.
    let mut bad = f;
    bad.fx = f64::NAN;
    assert!(seg.segment(&bad, &depth, &mut labels).is_err());
    let mut s = Segmenter::new(SegmentConfig {
        downsample: 0,
        ..Default::default()
    });
    assert!(matches!(
        s.segment(&f, &depth, &mut labels),
        Err(SegmentError::Config(_))
    ));
}

/// Frames of odd and tiny sizes (the row loops work in blocks of 8 and 16 pixels and look
/// at neighbouring rows and columns): a floor with boxes standing on it, dropouts and
/// noise; every label names a row of the table.
#[test]
fn odd_frame_sizes_segment_without_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut seg = Segmenter::new(SegmentConfig::default());
    let mut objects = 0;
    for &(w, h) in &[
        (1u32, 1u32),
        (1, 9),
        (9, 1),
        (2, 2),
        (3, 3),
        (15, 4),
        (17, 9),
        (33, 20),
        (65, 47),
        (161, 121),
    ] {
        let k = Intrinsics::WASHINGTON.scaled(w as f64 / 640.0, h as f64 / 480.0);
        let f = header(w, h, k, 0.001);
        let mut depth = vec![0u16; (w * h) as usize];
        for v in 0..h {
            for u in 0..w {
                let ray_y = (v as f64 - k.cy) / k.fy;
                let denom = 0.8 * ray_y + 0.6;
                let mut t = if denom > 1e-6 { 1.2 / denom } else { 0.0 };
                if (u * 4 / w.max(1)) % 2 == 1 && (v * 3 / h.max(1)) == 1 {
                    t = t.min(1.3);
                }
                if rng.random_bool(0.1) {
                    t = 0.0;
                } else if rng.random_bool(0.05) {
                    t *= rng.random_range(0.5..1.5);
                }
                if t > 0.0 && t < 6.0 {
                    depth[(v * w + u) as usize] = (t * 1000.0).round() as u16;
                }
            }
        }
        let mut labels = vec![0u16; depth.len()];
        let rows = seg.segment(&f, &depth, &mut labels).unwrap();
        assert!(
            labels.iter().all(|&l| (l as usize) <= rows.len()),
            "{w}x{h}: a label past the table's {} rows",
            rows.len()
        );
        for (k, r) in rows.iter().enumerate() {
            let n = labels.iter().filter(|&&l| l as usize == k + 1).count() as u32;
            assert_eq!(r.pixel_count, n, "{w}x{h}, row {k}");
        }
        objects += rows.iter().filter(|r| r.kind == SEGMENT_OBJECT).count();
    }
    // The larger frames are segmented, not only survived.
    assert!(objects > 0);
}

/// The guided stopping bound (`FitParams::guided_bound`, the default) finds the plane as
/// the plain bound does. It runs at least `guided_min_iterations` (100) hypotheses, and at
/// 80 % outliers far fewer than the plain bound (measured: 106 against 560).
#[test]
fn guided_bound_recovers_planes_in_fewer_hypotheses() {
    for (k, &outliers) in [0.1, 0.5, 0.8].iter().enumerate() {
        let (cloud, truth, gt) = plane_set(10 + k as u64, 20_000, outliers, 0.002);
        let fit = |guided_bound: bool| {
            let params = FitParams {
                threshold_m: 0.006,
                max_iterations: 2000,
                guided_bound,
                ..Default::default()
            };
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            fit_plane(&cloud, PlaneMethod::Mmlesac, &params, &mut rng).unwrap()
        };
        let (plain, guided) = (fit(false), fit(true));
        println!(
            "outliers {outliers}: iterations plain {}, guided {}",
            plain.iterations, guided.iterations
        );
        assert!(normal_angle_deg(guided.coeffs, gt) < 0.5);
        assert!(f1(&guided, &truth) > 0.95);
        assert!(guided.iterations <= plain.iterations.max(100));
        if outliers >= 0.8 {
            assert!(guided.iterations < plain.iterations);
        }
    }
}
