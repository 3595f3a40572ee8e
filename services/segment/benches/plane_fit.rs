//! Plane fit on a real VGA cloud (TUM fr1/desk frame 1) at a fixed iteration count, and the
//! whole segment stage on a VGA frame.
//!
//! `cargo bench -p depthflow-segment --bench plane_fit -- --warm-up-time 1 --measurement-time 3`

use criterion::{Criterion, criterion_group, criterion_main};
use depthflow_contract::{FrameHeader, Intrinsics};
use depthflow_segment::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

fn load(sub: &str, k: Intrinsics, unit: f64) -> Option<(FrameHeader, Vec<u16>)> {
    let path = depthflow_contract::data_or_skip(sub)?;
    let img = image::open(&path).ok()?.into_luma16();
    let (w, h) = img.dimensions();
    let mut f = FrameHeader {
        width: w,
        height: h,
        depth_unit_m: unit,
        ..Default::default()
    };
    f.set_intrinsics(k);
    Some((f, img.into_raw()))
}

/// Iterations of the fixed-count comparison (the Open3D peer uses the same).
const ITERATIONS: usize = 1000;
const THRESHOLD_M: f64 = 0.01;

fn benches(c: &mut Criterion) {
    let Some((f, depth)) = load(
        "tum-fr1-desk/1_depth.png",
        Intrinsics::TUM_DEFAULT,
        1.0 / 5000.0,
    ) else {
        return;
    };
    let mut cloud = Cloud::default();
    let cp = CloudParams {
        downsample: 1,
        kernel: Kernel::Nearest,
        max_range_m: 100.0,
        threshold_m: THRESHOLD_M,
        noise_sigmas: 0.0,
    };
    Cloud::from_depth(&f, &depth, &cp, &mut cloud).unwrap();
    let params = FitParams {
        threshold_m: THRESHOLD_M,
        max_iterations: ITERATIONS,
        fixed_iterations: true,
        ..Default::default()
    };
    let mut g = c.benchmark_group(format!(
        "fit_plane_tum_vga_{}pts_{ITERATIONS}it",
        cloud.len()
    ));
    for m in [
        PlaneMethod::Mmlesac,
        PlaneMethod::Mlesac,
        PlaneMethod::Ransac,
    ] {
        g.bench_function(m.to_string(), |b| {
            b.iter(|| {
                let mut rng = ChaCha8Rng::seed_from_u64(1);
                black_box(fit_plane(&cloud, m, &params, &mut rng).unwrap())
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("segment_stage_vga");
    let mut labels = vec![0u16; depth.len()];
    let mut seg = Segmenter::new(SegmentConfig::default());
    g.bench_function("tum_fr1_desk_1", |b| {
        b.iter(|| black_box(seg.segment(&f, &depth, &mut labels).unwrap()))
    });
    if let Some((wf, wd)) = load(
        "washington-object-full/bowl/bowl_1/bowl_1_1_1_depth.png",
        Intrinsics::WASHINGTON,
        0.001,
    ) {
        g.bench_function("washington_bowl_1_1_1", |b| {
            b.iter(|| black_box(seg.segment(&wf, &wd, &mut labels).unwrap()))
        });
    }
    g.finish();
}

criterion_group!(plane_fit, benches);
criterion_main!(plane_fit);
