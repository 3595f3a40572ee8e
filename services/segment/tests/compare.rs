//! Prints the MMLESAC / MLESAC / RANSAC comparison table of `PLANES.md`.
//! `cargo test -p depthflow-segment --release --test compare -- --ignored --nocapture`

mod common;
use common::*;
use depthflow_contract::Intrinsics;
use depthflow_segment::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const METHODS: [PlaneMethod; 3] = [
    PlaneMethod::Mmlesac,
    PlaneMethod::Mlesac,
    PlaneMethod::Ransac,
];
const THRESHOLD_M: f64 = 0.01;
const SEEDS: u64 = 10;

/// Careful reference: iterated LS refits of the consensus at `THRESHOLD_M`.
fn reference(cloud: &Cloud, start: [f64; 4]) -> [f64; 4] {
    let mut p = start;
    for _ in 0..10 {
        let idx: Vec<u32> = (0..cloud.len())
            .filter(|&i| {
                let q = cloud.point(i);
                (p[0] * q[0] as f64 + p[1] * q[1] as f64 + p[2] * q[2] as f64 + p[3]).abs()
                    < THRESHOLD_M
            })
            .map(|i| i as u32)
            .collect();
        match fit_least_squares(cloud, &idx) {
            Some(n) => p = n,
            None => break,
        }
    }
    p
}

fn f1(inliers: &[u32], truth: &[bool]) -> f64 {
    let mut pred = vec![false; truth.len()];
    for &i in inliers {
        pred[i as usize] = true;
    }
    let tp = pred.iter().zip(truth).filter(|(p, t)| **p && **t).count() as f64;
    let fp = pred.iter().zip(truth).filter(|(p, t)| **p && !**t).count() as f64;
    let fneg = pred.iter().zip(truth).filter(|(p, t)| !**p && **t).count() as f64;
    2.0 * tp / (2.0 * tp + fp + fneg).max(1.0)
}

/// One row per method: mean angle error, mean F1 (if truth), mean iterations, mean ms.
fn rows(name: &str, cloud: &Cloud, gt: Option<[f64; 4]>, truth: Option<&[bool]>) {
    let params = FitParams {
        threshold_m: THRESHOLD_M,
        max_iterations: 1000,
        ..Default::default()
    };
    let mut reference_plane = gt;
    // MMLESAC twice: with its default stopping bound (the guided sampler's) and the plain one.
    let variants = METHODS.iter().flat_map(|&m| {
        let plain = (m == PlaneMethod::Mmlesac).then_some((m, false));
        std::iter::once((m, true)).chain(plain)
    });
    for (m, guided_bound) in variants {
        let params = FitParams {
            guided_bound,
            ..params
        };
        let label = if guided_bound {
            m.to_string()
        } else {
            format!("{m}, plain bound")
        };
        let (mut ang, mut f, mut it, mut ms) = (0.0, 0.0, 0.0, 0.0);
        for s in 0..SEEDS {
            let mut rng = ChaCha8Rng::seed_from_u64(s);
            let t = std::time::Instant::now();
            let fit = fit_plane(cloud, m, &params, &mut rng).unwrap();
            ms += t.elapsed().as_secs_f64() * 1e3;
            let r = *reference_plane.get_or_insert_with(|| reference(cloud, fit.coeffs));
            ang += normal_angle_deg(fit.coeffs, r);
            if let Some(t) = truth {
                f += f1(&fit.inliers, t);
            }
            it += fit.iterations as f64;
        }
        let k = SEEDS as f64;
        let f1s = if truth.is_some() {
            format!("{:.4}", f / k)
        } else {
            "-".into()
        };
        println!(
            "| {name} ({} pts) | {label} | {:.3} | {f1s} | {:.0} | {:.2} |",
            cloud.len(),
            ang / k,
            it / k,
            ms / k
        );
    }
}

#[test]
#[ignore = "prints the PLANES.md table; run in release"]
fn plane_method_table() {
    println!("| cloud | method | angle error (deg) | inlier F1 | iterations | ms |");
    println!("|---|---|---|---|---|---|");
    let cp = |s: usize| CloudParams {
        downsample: s,
        kernel: Kernel::Box,
        max_range_m: 100.0,
        threshold_m: THRESHOLD_M,
        noise_sigmas: 0.0,
    };
    if let Some(p) = depthflow_contract::data_or_skip("tum-fr1-desk/1_depth.png") {
        let (w, h, d) = read_u16(&p);
        let f = header(w, h, Intrinsics::TUM_DEFAULT, 1.0 / 5000.0);
        for s in [1, 4] {
            let mut c = Cloud::default();
            Cloud::from_depth(&f, &d, &cp(s), &mut c).unwrap();
            rows(&format!("TUM fr1/desk 1, s={s}"), &c, None, None);
        }
    }
    if let Some(dir) = depthflow_contract::data_or_skip("washington-object-full") {
        for (depth, _) in washington_frames(&dir).iter().step_by(3) {
            let (w, h, d) = read_u16(depth);
            let f = header(w, h, washington(), 0.001);
            let mut c = Cloud::default();
            Cloud::from_depth(&f, &d, &cp(4), &mut c).unwrap();
            let name = depth
                .file_name()
                .unwrap()
                .to_string_lossy()
                .replace("_depth.png", "");
            rows(&format!("Washington {name}, s=4"), &c, None, None);
        }
    }
    // Synthetic: the largest ground-truth plane of each scene, truth = its pixels.
    for i in 0..3u64 {
        let s = depthflow_synth::render(2020, i, &depthflow_synth::SceneConfig::default());
        let f = {
            let mut f = header(s.width, s.height, s.intrinsics, s.depth_unit_m);
            f.set_intrinsics(s.intrinsics);
            f
        };
        let mut c = Cloud::default();
        Cloud::from_depth(&f, &s.depth, &cp(1), &mut c).unwrap();
        let (pi, plane) = s
            .planes
            .iter()
            .enumerate()
            .max_by_key(|(_, p)| p.pixel_count)
            .unwrap();
        let truth: Vec<bool> = c
            .pixel
            .iter()
            .map(|&px| s.plane_label[px as usize] as usize == pi + 1)
            .collect();
        rows(
            &format!("synthetic {i} ({})", plane.kind.name()),
            &c,
            Some(plane.coeffs),
            Some(&truth),
        );
    }
}
