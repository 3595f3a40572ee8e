//! Real vs synthetic sensor statistics (the numbers quoted in the crate docs).
mod common;
use common::*;
use depthflow_synth::*;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Median residual std of 20x20 plane fits over a grid of patches in `window`.
fn patch_stats(
    depth: &[u16],
    w: usize,
    k: &Intrinsics,
    window: (usize, usize, usize, usize),
) -> Vec<(f64, f64)> {
    let (u0, v0, ww, hh) = window;
    let mut out = Vec::new();
    let mut v = v0;
    while v + 20 <= v0 + hh {
        let mut u = u0;
        while u + 20 <= u0 + ww {
            if let Some((rms, z, _)) = patch_residual(depth, w, k, (u, v, 20, 20)) {
                out.push((rms, z));
            }
            u += 30;
        }
        v += 30;
    }
    out
}

fn load(path: &std::path::Path) -> (Vec<u16>, usize, usize) {
    let img = image::open(path).unwrap().into_luma16();
    let (w, h) = img.dimensions();
    (img.into_raw(), w as usize, h as usize)
}

/// The sensor model applied to a flat board like the real one: 1.06 m away, turned 10
/// degrees about the vertical axis, measured with the same patch fits.
fn synthetic_wall_residual(z0: f64) -> (f64, f64) {
    let k = Intrinsics::WASHINGTON;
    let (w, h) = (640usize, 480usize);
    let (s, c) = 10f64.to_radians().sin_cos();
    let n = [s, 0.0, -c]; // plane n.p + d = 0 through (0, 0, z0)
    let d = c * z0;
    let mut z = vec![0.0; w * h];
    for v in 0..h {
        for u in 0..w {
            let r = [(u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0];
            z[v * w + u] = d / -(n[0] * r[0] + n[1] * r[1] + n[2] * r[2]);
        }
    }
    apply_sensor(&mut z, w, h, &NoiseParams::default(), 1);
    let depth: Vec<u16> = z.iter().map(|&x| (x * 1000.0).round() as u16).collect();
    let res = patch_stats(&depth, w, &k, (160, 60, 270, 120));
    assert!(res.len() > 10, "only {} synthetic patches", res.len());
    let zm = res.iter().map(|r| r.1).sum::<f64>() / res.len() as f64;
    (median(res.into_iter().map(|r| r.0).collect()), zm)
}

#[test]
fn real_vs_synthetic() {
    // Synthetic side (always runs).
    let (syn_rms, syn_z) = synthetic_wall_residual(1.06);
    let cfg = SceneConfig::default();
    let mut syn_edge = Vec::new();
    let mut syn_invalid = Vec::new();
    for i in 0..20 {
        let f = render(5, i, &cfg);
        let (w, h) = (f.width as usize, f.height as usize);
        syn_edge.push(edge_invalid_fraction(&f.depth, w, h, 2, 50).0);
        syn_invalid.push(f.depth.iter().filter(|&&d| d == 0).count() as f64 / (w * h) as f64);
    }
    let syn_edge = median(syn_edge);
    println!(
        "synthetic: wall patch residual {:.2} mm at z {:.3} m ({:.2}e-3 z^2); invalid near edges {:.3}; invalid overall {:.3}",
        syn_rms * 1e3,
        syn_z,
        syn_rms / (syn_z * syn_z) * 1e3,
        syn_edge,
        median(syn_invalid)
    );
    // Sanity of the model itself: between the pure quantisation floor and twice the target.
    assert!(syn_rms > 0.0008 && syn_rms < 0.003, "{syn_rms}");

    // Real side.
    let Some(full) = depthflow_contract::data_or_skip("washington-object-full") else {
        return;
    };
    let k = Intrinsics::WASHINGTON;
    let mut real = Vec::new();
    let mut real_edge = Vec::new();
    for (cat, n) in [("apple", 2), ("bowl", 3)] {
        for j in 1..=n {
            let p = full.join(format!("{cat}/{cat}_1/{cat}_1_1_{j}_depth.png"));
            if !p.exists() {
                continue;
            }
            let (d, w, h) = load(&p);
            // the flat board behind the turntable
            real.extend(patch_stats(&d, w, &k, (160, 60, 270, 120)));
            real_edge.push(edge_invalid_fraction(&d, w, h, 2, 50).0);
        }
    }
    assert!(real.len() > 20);
    let real_rms = median(real.iter().map(|r| r.0).collect());
    let real_z = real.iter().map(|r| r.1).sum::<f64>() / real.len() as f64;
    let real_edge = median(real_edge);
    println!(
        "real (washington-object-full): wall patch residual {:.2} mm at z {:.3} m ({:.2}e-3 z^2); invalid near edges {:.3}",
        real_rms * 1e3,
        real_z,
        real_rms / (real_z * real_z) * 1e3,
        real_edge
    );
    let mut desk_edge = None;
    if let Some(desk) = depthflow_contract::data_or_skip("washington-scenes/desk/desk_1") {
        let mut e = Vec::new();
        for n in (1..=97).step_by(2) {
            let p = desk.join(format!("desk_1_{n}_depth.png"));
            if p.exists() {
                let (d, w, h) = load(&p);
                e.push(edge_invalid_fraction(&d, w, h, 2, 50).0);
            }
        }
        if !e.is_empty() {
            println!(
                "real (washington-scenes desk_1, {} frames): invalid near edges {:.3}",
                e.len(),
                median(e.clone())
            );
            desk_edge = Some(median(e));
        }
    }
    // Residual per z^2 within 30 % of the real one. The edge loss depends on the scene (jump
    // sizes and distances; the two real sets differ by 2.5x), so it is only asked to lie within
    // the range the real sets span, widened by 1.5x either side.
    let ratio = (syn_rms / (syn_z * syn_z)) / (real_rms / (real_z * real_z));
    assert!(
        (0.7..1.3).contains(&ratio),
        "synthetic/real residual ratio {ratio}"
    );
    let desk_edge = desk_edge.unwrap_or(real_edge);
    let (lo, hi) = (
        real_edge.min(desk_edge) / 1.5,
        real_edge.max(desk_edge) * 1.5,
    );
    assert!(
        (lo..hi).contains(&syn_edge),
        "edge loss {syn_edge} outside {lo}..{hi}"
    );
}
