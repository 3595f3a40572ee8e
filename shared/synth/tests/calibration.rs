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

/// Lag-1 autocorrelation of the plane residual along rows and along columns, median over the
/// fully valid 20 x 20 patches of `window` (plane `z = a u + b v + c` fitted in image
/// coordinates; on a centred regular grid the three terms are orthogonal, so each is a
/// plain projection).
fn residual_autocorr(depth: &[u16], w: usize, window: (usize, usize, usize, usize)) -> [f64; 2] {
    let (u0, v0, ww, hh) = window;
    let (mut ax, mut ay) = (Vec::new(), Vec::new());
    for pv in (v0..v0 + hh - 19).step_by(20) {
        for pu in (u0..u0 + ww - 19).step_by(20) {
            let z: Vec<f64> = (0..400)
                .map(|i| depth[(pv + i / 20) * w + pu + i % 20] as f64)
                .collect();
            if z.contains(&0.0) {
                continue;
            }
            let c = |i: usize| (i as f64) - 9.5;
            let mean = z.iter().sum::<f64>() / 400.0;
            let ss: f64 = (0..20).map(|i| c(i) * c(i)).sum::<f64>() * 20.0;
            let a = (0..400).map(|i| c(i % 20) * z[i]).sum::<f64>() / ss;
            let b = (0..400).map(|i| c(i / 20) * z[i]).sum::<f64>() / ss;
            let r: Vec<f64> = (0..400)
                .map(|i| z[i] - mean - a * c(i % 20) - b * c(i / 20))
                .collect();
            let var: f64 = r.iter().map(|x| x * x).sum();
            if var <= 0.0 {
                continue;
            }
            let lag = |step: usize, ok: &dyn Fn(usize) -> bool| {
                (0..400 - step)
                    .filter(|&i| ok(i))
                    .map(|i| r[i] * r[i + step])
                    .sum::<f64>()
                    / var
            };
            ax.push(lag(1, &|i| i % 20 < 19) * 400.0 / 380.0);
            ay.push(lag(20, &|_| true) * 400.0 / 380.0);
        }
    }
    assert!(ax.len() > 10, "only {} patches", ax.len());
    [median(ax), median(ay)]
}

fn load(path: &std::path::Path) -> (Vec<u16>, usize, usize) {
    let img = image::open(path).unwrap().into_luma16();
    let (w, h) = img.dimensions();
    (img.into_raw(), w as usize, h as usize)
}

/// The sensor model applied to a flat board like the real one: 1.06 m away and sloping as
/// it does (depth grows 0.48 mm per pixel down the image and 0.07 mm per pixel to the
/// right at the window's centre), measured with the same patch fits. The slope matters for
/// the autocorrelation: quantisation steps crossed along a row decorrelate it. Returns the
/// median patch residual, the mean depth and the residual's lag-1 autocorrelation (rows,
/// columns).
fn synthetic_wall_residual(z0: f64, noise: &NoiseParams) -> (f64, f64, [f64; 2]) {
    let k = Intrinsics::WASHINGTON;
    let (w, h) = (640usize, 480usize);
    // Plane a x + b y - z + z0 = 0: depth z0 / (1 - a rx - b ry) along the ray (rx, ry, 1).
    let (a, b) = (0.07e-3 * k.fx / z0, 0.48e-3 * k.fy / z0);
    let (uc, vc) = (295.0, 120.0);
    let mut z = vec![0.0; w * h];
    for v in 0..h {
        for u in 0..w {
            let (rx, ry) = ((u as f64 - uc) / k.fx, (v as f64 - vc) / k.fy);
            z[v * w + u] = z0 / (1.0 - a * rx - b * ry);
        }
    }
    apply_sensor(&mut z, w, h, noise, 1);
    let depth: Vec<u16> = z.iter().map(|&x| (x * 1000.0).round() as u16).collect();
    let res = patch_stats(&depth, w, &k, (160, 60, 270, 120));
    assert!(res.len() > 10, "only {} synthetic patches", res.len());
    let corr = residual_autocorr(&depth, w, (160, 60, 270, 120));
    let zm = res.iter().map(|r| r.1).sum::<f64>() / res.len() as f64;
    (median(res.into_iter().map(|r| r.0).collect()), zm, corr)
}

#[test]
fn real_vs_synthetic() {
    // Synthetic side (always runs).
    let (syn_rms, syn_z, syn_corr) = synthetic_wall_residual(1.06, &NoiseParams::default());
    let (cor_rms, cor_z, cor_corr) = synthetic_wall_residual(1.06, &NoiseParams::correlated());
    println!(
        "synthetic, NoiseParams::correlated(): wall patch residual {:.2} mm at z {:.3} m ({:.2}e-3 z^2), lag-1 autocorrelation rows {:.2} columns {:.2}",
        cor_rms * 1e3,
        cor_z,
        cor_rms / (cor_z * cor_z) * 1e3,
        cor_corr[0],
        cor_corr[1]
    );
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
        "synthetic: wall patch residual {:.2} mm at z {:.3} m ({:.2}e-3 z^2), lag-1 autocorrelation rows {:.2} columns {:.2}; invalid near edges {:.3}; invalid overall {:.3}",
        syn_rms * 1e3,
        syn_z,
        syn_rms / (syn_z * syn_z) * 1e3,
        syn_corr[0],
        syn_corr[1],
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
    let mut real_corr = Vec::new();
    for (cat, n) in [("apple", 2), ("bowl", 3)] {
        for j in 1..=n {
            let p = full.join(format!("{cat}/{cat}_1/{cat}_1_1_{j}_depth.png"));
            if !p.exists() {
                continue;
            }
            let (d, w, h) = load(&p);
            // the flat board behind the turntable
            real.extend(patch_stats(&d, w, &k, (160, 60, 270, 120)));
            real_corr.push(residual_autocorr(&d, w, (160, 60, 270, 120)));
            real_edge.push(edge_invalid_fraction(&d, w, h, 2, 50).0);
        }
    }
    assert!(real.len() > 20);
    let real_rms = median(real.iter().map(|r| r.0).collect());
    let real_z = real.iter().map(|r| r.1).sum::<f64>() / real.len() as f64;
    let real_edge = median(real_edge);
    let real_corr = [
        median(real_corr.iter().map(|c| c[0]).collect()),
        median(real_corr.iter().map(|c| c[1]).collect()),
    ];
    println!(
        "real (washington-object-full): wall patch residual {:.2} mm at z {:.3} m ({:.2}e-3 z^2), lag-1 autocorrelation rows {:.2} columns {:.2}; invalid near edges {:.3}",
        real_rms * 1e3,
        real_z,
        real_rms / (real_z * real_z) * 1e3,
        real_corr[0],
        real_corr[1],
        real_edge
    );
    // The correlated model is as correlated as the real noise (within 0.15 either way) at
    // the same residual (within 15 %); the default is white.
    let cor_ratio = (cor_rms / (cor_z * cor_z)) / (real_rms / (real_z * real_z));
    assert!(
        (0.85..1.15).contains(&cor_ratio),
        "correlated/real residual ratio {cor_ratio}"
    );
    assert!(syn_corr.iter().all(|c| c.abs() < 0.1), "{syn_corr:?}");
    for (axis, (s, r)) in ["rows", "columns"]
        .iter()
        .zip(cor_corr.iter().zip(real_corr))
    {
        assert!(
            (s - r).abs() < 0.15,
            "lag-1 autocorrelation along {axis}: synthetic {s:.2}, real {r:.2}"
        );
    }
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
