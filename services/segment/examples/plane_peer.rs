//! Times `fit_plane` on a depth PNG's full-resolution cloud at a fixed iteration count and
//! exports the cloud as `.npy` (float32, N x 3) for the Open3D peer
//! (`benches/peers/open3d_plane.py`).
//!
//! `plane_peer <depth.png> <out.npy> <fx> <fy> <cx> <cy> <unit_m> <threshold_m> <iterations> <repeats>`
//! prints one JSON line per method: `{"method", "ms", "plane", "inliers", "iterations"}`.

use depthflow_contract::{FrameHeader, Intrinsics};
use depthflow_segment::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::io::Write;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 11 {
        return Err("usage: plane_peer <depth.png> <out.npy> <fx> <fy> <cx> <cy> <unit_m> <threshold_m> <iterations> <repeats>".into());
    }
    let num = |i: usize| a[i].parse::<f64>();
    let img = image::open(&a[1])?.into_luma16();
    let (w, h) = img.dimensions();
    let mut f = FrameHeader {
        width: w,
        height: h,
        depth_unit_m: num(7)?,
        ..Default::default()
    };
    f.set_intrinsics(Intrinsics {
        fx: num(3)?,
        fy: num(4)?,
        cx: num(5)?,
        cy: num(6)?,
    });
    let depth = img.into_raw();
    let threshold = num(8)?;
    let iterations: usize = a[9].parse()?;
    let repeats: usize = a[10].parse()?;
    let mut cloud = Cloud::default();
    let cp = CloudParams {
        downsample: 1,
        kernel: Kernel::Nearest,
        max_range_m: 1e9,
        threshold_m: threshold,
        noise_sigmas: 0.0,
    };
    Cloud::from_depth(&f, &depth, &cp, &mut cloud)?;
    write_npy(&a[2], &cloud)?;
    let params = FitParams {
        threshold_m: threshold,
        max_iterations: iterations,
        fixed_iterations: true,
        ..Default::default()
    };
    for m in [
        PlaneMethod::Mmlesac,
        PlaneMethod::Mlesac,
        PlaneMethod::Ransac,
    ] {
        let mut times = Vec::new();
        let mut last = None;
        for r in 0..repeats.max(1) {
            let mut rng = ChaCha8Rng::seed_from_u64(r as u64);
            let t = std::time::Instant::now();
            let fit = fit_plane(&cloud, m, &params, &mut rng)?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            last = Some(fit);
        }
        times.sort_by(f64::total_cmp);
        let fit = last.ok_or("no fit")?;
        println!(
            "{{\"method\": \"{m}\", \"ms\": {:.3}, \"plane\": [{:.6}, {:.6}, {:.6}, {:.6}], \"inliers\": {}, \"iterations\": {}, \"points\": {}}}",
            times[times.len() / 2],
            fit.coeffs[0],
            fit.coeffs[1],
            fit.coeffs[2],
            fit.coeffs[3],
            fit.inliers.len(),
            fit.iterations,
            cloud.len()
        );
    }
    Ok(())
}

/// NumPy `.npy` v1.0, little-endian float32, shape (N, 3).
fn write_npy(path: &str, c: &Cloud) -> std::io::Result<()> {
    let mut header = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, 3), }}",
        c.len()
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    out.write_all(b"\x93NUMPY\x01\x00")?;
    out.write_all(&(header.len() as u16).to_le_bytes())?;
    out.write_all(header.as_bytes())?;
    for i in 0..c.len() {
        for v in c.point(i) {
            out.write_all(&v.to_le_bytes())?;
        }
    }
    out.flush()
}
