//! Unit tests: fast paths against the literal kernel formulas, invariances, errors.
#![allow(clippy::type_complexity, clippy::approx_constant)]

use super::*;
use crate::basis::{KronProjection, dot, gauss};
use crate::extract::dense_family;
use crate::kernels::{self as kn, Kernels};

/// A `w x h` frame with a smooth bump (metres-scale shape) on a tilted plane, mm units.
fn synth_depth(w: usize, h: usize, base_mm: f64, seed: u64) -> Vec<u16> {
    let mut out = vec![0u16; w * h];
    let s = seed as f64;
    for r in 0..h {
        for c in 0..w {
            let (x, y) = (c as f64 - w as f64 / 2.0, r as f64 - h as f64 / 2.0);
            let bump = 40.0 * (-(x * x + y * y) / (2.0 * (w as f64 / 4.0).powi(2))).exp();
            let ripple = 3.0 * ((x * 0.3 + s).sin() * (y * 0.2 - s).cos());
            out[r * w + c] = (base_mm - bump + 0.2 * x + 0.1 * y + ripple).round() as u16;
        }
    }
    out
}

fn view<'a>(w: usize, h: usize, depth: &'a [u16], mask: &'a [u8]) -> ObjectView<'a> {
    ObjectView {
        width: w as u32,
        height: h as u32,
        depth,
        depth_unit_m: 0.001,
        intrinsics: Intrinsics {
            fx: 570.3,
            fy: 570.3,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0,
        },
        mask: Mask::Bytes(mask),
        bbox: PixelBox {
            x0: 0,
            y0: 0,
            x1: w as u32,
            y1: h as u32,
        },
    }
}

/// The view of segment `label` of a label image, in its box `bbox`.
fn label_view<'a>(
    w: usize,
    h: usize,
    depth: &'a [u16],
    labels: &'a [u16],
    label: u16,
    bbox: PixelBox,
) -> ObjectView<'a> {
    ObjectView {
        mask: Mask::Labels { labels, label },
        bbox,
        ..view(w, h, depth, &[])
    }
}

fn rel_err(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-12)
}

/// The literal descriptor through the full joint basis: `F_k = Σ_z w_z G_k · (φ_A(x_z) ⊗ φ_B(y_z))`.
fn literal_desc(kp: &KronProjection, items: &[(Vec<f64>, Vec<f64>, f64)]) -> Vec<f64> {
    let rows: Vec<Vec<f64>> = (0..kp.dim()).map(|k| kp.joint_row(k)).collect();
    let mut f = vec![0f64; kp.dim()];
    for (x, y, w) in items {
        let pa = kp.a.phi(x);
        let pb = kp.b.phi(y);
        let joint: Vec<f64> = pa
            .iter()
            .flat_map(|a| pb.iter().map(move |b| a * b))
            .collect();
        for (k, row) in rows.iter().enumerate() {
            f[k] += w * dot(row, &joint);
        }
    }
    f
}

/// The exact match kernel `Σ_z Σ_z' w w' k_A k_B` (what the projection approximates).
fn exact_kernel(
    kp: &KronProjection,
    p: &[(Vec<f64>, Vec<f64>, f64)],
    q: &[(Vec<f64>, Vec<f64>, f64)],
) -> f64 {
    let mut s = 0.0;
    for (x, y, w) in p {
        for (x2, y2, w2) in q {
            s += w * w2 * gauss(kp.a.gamma, x, x2) * gauss(kp.b.gamma, y, y2);
        }
    }
    s
}

#[test]
fn kronecker_pairs_are_eigenpairs_of_the_joint_matrix() {
    let k = Kernels::new(16).unwrap();
    for kp in [&k.grad, &k.spin] {
        let (na, nb) = (kp.a.len(), kp.b.len());
        let joint_pts: Vec<(usize, usize)> =
            (0..na).flat_map(|i| (0..nb).map(move |j| (i, j))).collect();
        let kij = |p: (usize, usize), q: (usize, usize)| {
            gauss(kp.a.gamma, &kp.a.points[p.0], &kp.a.points[q.0])
                * gauss(kp.b.gamma, &kp.b.points[p.1], &kp.b.points[q.1])
        };
        for &kk in &[0usize, 1, 50, kp.dim() - 1] {
            let (i, j, c) = kp.pairs[kk];
            let lam = kp.a.eig.vals[i] * kp.b.eig.vals[j];
            assert!((c - 1.0 / lam.sqrt()).abs() < 1e-9 * c.abs().max(1.0));
            let v = kp.joint_row(kk).iter().map(|x| x / c).collect::<Vec<_>>();
            let mut err = 0f64;
            for (r, &p) in joint_pts.iter().enumerate() {
                let kv: f64 = joint_pts.iter().zip(&v).map(|(&q, x)| kij(p, q) * x).sum();
                err = err.max((kv - lam * v[r]).abs());
            }
            assert!(
                err < 1e-9 * kp.a.eig.vals[0] * kp.b.eig.vals[0],
                "pair {kk}: residual {err}"
            );
        }
        // Kept eigenvalues are the largest of the joint spectrum: the last kept one is no
        // smaller than any product left out.
        let kept: Vec<f64> = kp
            .pairs
            .iter()
            .map(|&(i, j, _)| kp.a.eig.vals[i] * kp.b.eig.vals[j])
            .collect();
        let min_kept = kept.iter().cloned().fold(f64::INFINITY, f64::min);
        let mut left = 0f64;
        for (i, a) in kp.a.eig.vals.iter().enumerate() {
            for (j, b) in kp.b.eig.vals.iter().enumerate() {
                if !kp.pairs.iter().any(|&(x, y, _)| x == i && y == j) {
                    left = left.max(a * b);
                }
            }
        }
        assert!(
            left <= min_kept * (1.0 + 1e-9),
            "left out {left} > kept {min_kept}"
        );
    }
}

/// Items of a 16x16 all-valid patch: exact attributes of each pixel (gradient angle from the
/// unbinned gradient, or the LBP pattern) and KDES-normalised weights.
fn gradient_items(
    seed: u64,
    offset_mm: f64,
) -> (
    Vec<(Vec<f64>, Vec<f64>, f64)>,
    Vec<f32>,
    Vec<(Vec<f64>, Vec<f64>, f64)>,
    Vec<f32>,
) {
    let (w, h) = (16, 16);
    let d = synth_depth(w, h, 900.0 + offset_mm, seed);
    let m = vec![1u8; w * h];
    let p = prep::prepare(&view(w, h, &d, &m), 3, 0, 0).unwrap();
    let k = Kernels::new(16).unwrap();
    let (gx, gy) = prep::gradients(&p.z, w, h);
    let norm = p
        .gmag
        .iter()
        .map(|v| (v * v) as f64)
        .sum::<f64>()
        .sqrt()
        .max(kn::GRAD_CONTRAST as f64);
    let gitems: Vec<_> = (0..w * h)
        .map(|i| {
            let t = (gy[i] as f64).atan2(gx[i] as f64);
            (
                vec![t.cos(), t.sin()],
                kn::position(16, i / 16, i % 16),
                p.gmag[i] as f64 / norm,
            )
        })
        .collect();
    let gfast = dense_family(
        &p,
        16,
        8,
        &p.gmag,
        |i| p.gbin[i] as usize,
        &k.grad_angle,
        &k.grad_rows,
        &k.grad_cols,
        kn::GRAD_CONTRAST,
    );
    let lnorm = p
        .lstd
        .iter()
        .map(|v| (v * v) as f64)
        .sum::<f64>()
        .sqrt()
        .max(kn::LBP_CONTRAST as f64);
    let litems: Vec<_> = (0..w * h)
        .map(|i| {
            (
                kn::pattern_bits(p.lbp[i] as usize),
                kn::position(16, i / 16, i % 16),
                p.lstd[i] as f64 / lnorm,
            )
        })
        .collect();
    let lfast = dense_family(
        &p,
        16,
        8,
        &p.lstd,
        |i| p.lbp[i] as usize,
        &k.lbp_pattern,
        &k.lbp_rows,
        &k.lbp_cols,
        kn::LBP_CONTRAST,
    );
    assert_eq!(gfast.len(), 1);
    assert_eq!(lfast.len(), 1);
    (gitems, gfast.values, litems, lfast.values)
}

#[test]
fn gradient_and_lbp_fast_paths_match_the_literal_double_sum() {
    let k = Kernels::new(16).unwrap();
    let (gp, gfp, lp, lfp) = gradient_items(1, 0.0);
    let (gq, gfq, lq, lfq) = gradient_items(7, 30.0);
    for (name, kp, p, fp, q, fq, tol) in [
        ("gradient", &k.grad, &gp, &gfp, &gq, &gfq, 2e-3),
        ("lbp", &k.lbp, &lp, &lfp, &lq, &lfq, 1e-4),
    ] {
        let lit_p = literal_desc(kp, p);
        let lit_q = literal_desc(kp, q);
        // Descriptor entries: fast (tables, f32) vs literal (2,500- or 6,400-vector, f64).
        let scale = lit_p.iter().map(|v| v * v).sum::<f64>().sqrt();
        let max_diff = lit_p
            .iter()
            .zip(fp)
            .map(|(a, b)| (a - *b as f64).abs())
            .fold(0.0, f64::max);
        assert!(
            max_diff / scale < tol,
            "{name}: max entry diff {max_diff} (scale {scale})"
        );
        // Inner products: fast vs the literal formula of the approximation.
        let fast_pq: f64 = fp.iter().zip(fq).map(|(a, b)| *a as f64 * *b as f64).sum();
        let lit_pq = dot(&lit_p, &lit_q);
        let lit_pp = dot(&lit_p, &lit_p);
        assert!(
            rel_err(fast_pq, lit_pq) < tol,
            "{name}: fast {fast_pq} vs literal {lit_pq}"
        );
        // Approximation error of the 200-dim KPCA projection against the exact match kernel.
        let exact_pq = exact_kernel(kp, p, q);
        let exact_pp = exact_kernel(kp, p, p);
        println!(
            "{name}: K(P,Q) exact {exact_pq:.5} projected {lit_pq:.5} (rel err {:.2e}); K(P,P) exact {exact_pp:.5} projected {lit_pp:.5} (rel err {:.2e})",
            rel_err(exact_pq, lit_pq),
            rel_err(exact_pp, lit_pp)
        );
        // The LBP pattern kernel exp(-3 hamming) is nearly diagonal over 256 patterns, so 200 of
        // the 6,400 joint dimensions keep only about half of it (measured 47 %); the gradient
        // kernel is smooth and keeps ~98 %.
        let bound = if name == "lbp" { 0.6 } else { 0.05 };
        assert!(
            rel_err(exact_pq, lit_pq) < bound,
            "{name}: projection error too large"
        );
    }
}

/// Every patch of `dense_family` (the shared-row-sum and tiled paths) against its direct
/// definition `scale Σ_z w_z A[idx_z] ⊙ Y[r_z] ⊙ X[c_z]` in f64, on an irregular mask whose
/// sides are not multiples of the stride (clipped tiles, skipped sparse patches).
#[test]
fn dense_family_matches_the_per_patch_sum() {
    let (w, h) = (53, 41);
    let d = synth_depth(w, h, 900.0, 3);
    let m: Vec<u8> = (0..w * h)
        .map(|i| {
            let (r, c) = ((i / w) as f64, (i % w) as f64);
            u8::from(
                (r - 20.0).powi(2) / 400.0 + (c - 26.0).powi(2) / 900.0 < 1.0
                    && !(r as usize * 7 + c as usize * 3).is_multiple_of(11),
            )
        })
        .collect();
    let p = prep::prepare(&view(w, h, &d, &m), 3, 0, 0).unwrap();
    let k = Kernels::new(16).unwrap();
    for stride in [8usize, 6, 16] {
        let fast = dense_family(
            &p,
            16,
            stride,
            &p.lstd,
            |i| p.lbp[i] as usize,
            &k.lbp_pattern,
            &k.lbp_rows,
            &k.lbp_cols,
            kn::LBP_CONTRAST,
        );
        let mut want: Vec<f64> = Vec::new();
        let mut count = 0;
        for &py in &extract::grid(h, 16, stride) {
            for &px in &extract::grid(w, 16, stride) {
                let mut f = vec![0f64; k.lbp.dim()];
                let (mut s2, mut n) = (0f64, 0usize);
                for r in py..(py + 16).min(h) {
                    for c in px..(px + 16).min(w) {
                        let i = r * w + c;
                        if !p.obj[i] {
                            continue;
                        }
                        let wt = p.lstd[i] as f64;
                        s2 += wt * wt;
                        n += 1;
                        let (ar, yr, xr) = (
                            k.lbp_pattern.row(p.lbp[i] as usize),
                            k.lbp_rows.row(r - py),
                            k.lbp_cols.row(c - px),
                        );
                        for e in 0..f.len() {
                            f[e] += wt * ar[e] as f64 * yr[e] as f64 * xr[e] as f64;
                        }
                    }
                }
                if n < 256 / 8 {
                    continue;
                }
                let scale = 1.0 / s2.sqrt().max(kn::LBP_CONTRAST as f64);
                want.extend(f.iter().map(|v| v * scale));
                count += 1;
            }
        }
        assert_eq!(fast.len(), count, "stride {stride}");
        let scale = want.iter().map(|v| v * v).sum::<f64>().sqrt();
        let diff = want
            .iter()
            .zip(&fast.values)
            .map(|(a, b)| (a - *b as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            diff / scale < 1e-5,
            "stride {stride}: relative error {}",
            diff / scale
        );
    }
}

#[test]
fn kpca_spectrum_matches_f64() {
    // An apple-sized sphere cap (7 cm radius at 0.9 m), 1,600 points, σ = 3 cm.
    let pts: Vec<[f32; 3]> = (0..1600)
        .map(|i| {
            let u = (i as f64 + 0.5) / 1600.0;
            let (th, ph) = ((1.0 - 0.8 * u).acos(), i as f64 * 2.399963);
            [
                (0.07 * th.sin() * ph.cos()) as f32,
                (0.07 * th.sin() * ph.sin()) as f32,
                (0.9 - 0.07 * th.cos()) as f32,
            ]
        })
        .collect();
    let got = extract::kpca_spectrum(&pts, 120, 0.03, 25).unwrap();
    let pick: Vec<[f64; 3]> = (0..120)
        .map(|j| pts[j * 1600 / 120].map(|v| v as f64))
        .collect();
    let g = 1.0 / (2.0 * 0.03f64 * 0.03);
    let e = basis::sym_eig(120, |i, j| {
        let d2: f64 = (0..3).map(|t| (pick[i][t] - pick[j][t]).powi(2)).sum();
        (-g * d2).exp()
    })
    .unwrap();
    let total: f64 = e.vals.iter().sum::<f64>() / 120.0;
    assert!((total - 1.0).abs() < 1e-12, "trace/n {total}");
    let mut worst = 0f64;
    for (a, b) in got.iter().zip(&e.vals) {
        worst = worst.max(rel_err(*a as f64, b / 120.0));
    }
    println!(
        "kpca f32 vs f64: worst relative error {worst:.2e} (top {:.4}, 25th {:.2e})",
        got[0], got[24]
    );
    assert!(worst < 1e-4, "{worst}");
}

#[test]
fn separable_position_and_spin_tables_factor_the_joint_rows() {
    // rows[r] ⊙ cols[c] against the B-side row of the joint basis, computed through all 25
    // (or 50) basis points.
    let k = Kernels::new(16).unwrap();
    let (na, nb) = kn::spin_bins();
    let cases: [(
        &KronProjection,
        &basis::Table,
        &basis::Table,
        Box<dyn Fn(usize, usize) -> Vec<f64>>,
        usize,
        usize,
    ); 3] = [
        (
            &k.grad,
            &k.grad_rows,
            &k.grad_cols,
            Box::new(|r, c| kn::position(16, r, c)),
            16,
            16,
        ),
        (
            &k.lbp,
            &k.lbp_rows,
            &k.lbp_cols,
            Box::new(|r, c| kn::position(16, r, c)),
            16,
            16,
        ),
        (
            &k.spin,
            &k.spin_alpha,
            &k.spin_beta,
            Box::new(|i, j| {
                vec![
                    i as f64 * kn::SPIN_BIN_M,
                    -kn::SPIN_SUPPORT_M + j as f64 * kn::SPIN_BIN_M,
                ]
            }),
            na,
            nb,
        ),
    ];
    for (kp, rows, cols, attr, n1, n2) in cases {
        let mut worst = 0f64;
        for r in (0..n1).step_by(3) {
            for c in (0..n2).step_by(5) {
                let exact = kp.b_row(&attr(r, c));
                let norm = exact
                    .iter()
                    .map(|v| (*v as f64).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let d = exact
                    .iter()
                    .zip(rows.row(r).iter().zip(cols.row(c)))
                    .map(|(e, (y, x))| (*e as f64 - (*y as f64) * (*x as f64)).powi(2))
                    .sum::<f64>()
                    .sqrt();
                worst = worst.max(d / norm);
            }
        }
        assert!(worst < 1e-5, "relative row error {worst}");
    }
}

#[test]
fn smallest_eigvec_matches_a_general_solver() {
    // Covariances of noisy planar patches (thin along one axis) in many orientations, and a
    // few less planar ones, against faer's eigendecomposition.
    let mut worst = 0f64;
    for t in 0..300 {
        let (a, b) = (t as f64 * 0.37, t as f64 * 0.91);
        let n = [a.sin() * b.cos(), a.sin() * b.sin(), a.cos()];
        // Two tangent directions orthogonal to n.
        let helper = if n[0].abs() < 0.9 {
            [1.0, 0.0, 0.0]
        } else {
            [0.0, 1.0, 0.0]
        };
        let cross = |u: [f64; 3], v: [f64; 3]| {
            [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ]
        };
        let t1 = cross(n, helper);
        let l1 = t1.iter().map(|x| x * x).sum::<f64>().sqrt();
        let t1 = t1.map(|x| x / l1);
        let t2 = cross(n, t1);
        let thin = [1e-8, 1e-6, 3e-5][t % 3];
        let (s1, s2) = (1e-4 * (1.0 + (t % 7) as f64), 2e-4);
        let mut c = [[0f64; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] = s1 * t1[i] * t1[j] + s2 * t2[i] * t2[j] + thin * n[i] * n[j];
            }
        }
        let got = prep::smallest_eigvec(&c).unwrap();
        let e = basis::sym_eig(3, |i, j| c[i][j]).unwrap();
        let want = &e.vecs[2];
        let d: f64 = (0..3).map(|k| got[k] * want[k]).sum::<f64>().abs();
        worst = worst.max(1.0 - d);
    }
    println!("smallest_eigvec: worst 1 - |cos| {worst:.2e}");
    assert!(worst < 1e-9, "{worst}");
}

#[test]
fn fast_atan2_matches_f64() {
    let mut worst = 0f64;
    for i in 0..=400 {
        for j in 0..=400 {
            let (y, x) = ((i as f32 - 200.0) * 0.37, (j as f32 - 200.0) * 0.41);
            let e = (kn::atan2(y, x) as f64 - (y as f64).atan2(x as f64)).abs();
            // +-π for y = 0, x < 0 are the same angle.
            let e = e.min((e - std::f64::consts::TAU).abs());
            worst = worst.max(e);
        }
    }
    assert_eq!(kn::atan2(0.0, 0.0), 0.0);
    println!("fast atan2: worst error {worst:.2e} rad");
    assert!(worst < 1e-6, "{worst}");
}

#[test]
fn orientation_table_error() {
    // Nearest-bin orientation lookup against the exact row, over many angles.
    let k = Kernels::new(16).unwrap();
    let mut worst = 0f64;
    for i in 0..2000 {
        let t = -3.14159 + i as f64 * 6.2831 / 2000.0;
        let exact = k.grad.a_row(&[t.cos(), t.sin()]);
        let tab = k.grad_angle.row(kn::angle_bin(t as f32) as usize);
        let n = exact
            .iter()
            .map(|v| (*v as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        let d = exact
            .iter()
            .zip(tab)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        worst = worst.max(d / n);
    }
    println!("orientation table: worst relative row error {worst:.2e}");
    assert!(worst < 8e-3);
}

#[test]
fn spin_and_size_tables_match_the_literal_formula() {
    let k = Kernels::new(16).unwrap();
    // Spin: per-point feature from the tables vs the literal joint-basis projection.
    let pts: Vec<(f64, f64, f64)> = (0..40)
        .map(|i| {
            let f = i as f64 / 40.0;
            (
                0.055 * f,
                -0.05 + 0.1 * ((f * 7.3) % 1.0),
                -1.0 + 2.0 * ((f * 3.1) % 1.0),
            )
        })
        .collect();
    let items: Vec<_> = pts
        .iter()
        .map(|&(a, b, c)| (kn::normal_feature(c), vec![a, b], 1.0 / 40.0))
        .collect();
    let lit = literal_desc(&k.spin, &items);
    let mut fast = vec![0f32; k.spin.dim()];
    for &(a, b, c) in &pts {
        let ia = (a / kn::SPIN_BIN_M).round() as usize;
        let ib = ((b + kn::SPIN_SUPPORT_M) / kn::SPIN_BIN_M).round() as usize;
        let coord: Vec<f32> = k
            .spin_alpha
            .row(ia)
            .iter()
            .zip(k.spin_beta.row(ib))
            .map(|(x, y)| x * y)
            .collect();
        basis::accumulate(
            &mut fast,
            k.spin_normal.row(kn::normal_bin(c as f32)),
            &coord,
            1.0 / 40.0,
        );
    }
    let scale = lit.iter().map(|v| v * v).sum::<f64>().sqrt();
    let diff = lit
        .iter()
        .zip(&fast)
        .map(|(a, b)| (a - *b as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    println!("spin: table vs literal relative error {:.2e}", diff / scale);
    assert!(diff / scale < 0.03);
    let exact = exact_kernel(&k.spin, &items, &items);
    println!(
        "spin: K(P,P) exact {exact:.5} projected {:.5}",
        dot(&lit, &lit)
    );
    // Size: one-attribute family.
    let ds: Vec<f64> = (0..60).map(|i| i as f64 * 0.0137).collect();
    let sitems: Vec<_> = ds
        .iter()
        .map(|&d| (vec![d], vec![0.0], 1.0 / 60.0))
        .collect();
    let slit = literal_desc(&k.size, &sitems);
    let mut sfast = vec![0f32; k.size.dim()];
    for &d in &ds {
        let bin = (d / kn::SIZE_BIN_M).round() as usize;
        for (o, a) in sfast.iter_mut().zip(k.size_dist.row(bin)) {
            *o += a / 60.0;
        }
    }
    let scale = slit.iter().map(|v| v * v).sum::<f64>().sqrt();
    let diff = slit
        .iter()
        .zip(&sfast)
        .map(|(a, b)| (a - *b as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(diff / scale < 1e-3, "size table error {}", diff / scale);
    let exact = exact_kernel(&k.size, &sitems, &sitems);
    println!(
        "size: K(P,P) exact {exact:.5} projected {:.5} (rel err {:.2e})",
        dot(&slit, &slit),
        rel_err(exact, dot(&slit, &slit))
    );
    assert!(rel_err(exact, dot(&slit, &slit)) < 0.01);
}

#[test]
fn constant_depth_offset_leaves_gradient_and_lbp_unchanged() {
    let (w, h) = (40, 40);
    let d = synth_depth(w, h, 900.0, 3);
    let d2: Vec<u16> = d.iter().map(|v| v + 700).collect();
    let m = vec![1u8; w * h];
    let ex = Extractor::new(DescriptorModel::untrained(DescriptorConfig::default())).unwrap();
    let a = ex.patch_features(&view(w, h, &d, &m)).unwrap();
    let b = ex.patch_features(&view(w, h, &d2, &m)).unwrap();
    for (x, y) in [(&a.gradient, &b.gradient), (&a.lbp, &b.lbp)] {
        assert_eq!(x.len(), y.len());
        assert!(!x.is_empty());
        let worst = x
            .values
            .iter()
            .zip(&y.values)
            .map(|(p, q)| (p - q).abs())
            .fold(0f32, f32::max);
        assert!(worst < 1e-3, "offset changed a descriptor entry by {worst}");
    }
}

#[test]
fn rotating_by_180_degrees_flips_orientations() {
    let (w, h) = (31, 27);
    let d = synth_depth(w, h, 1000.0, 5);
    let rot: Vec<u16> = (0..w * h).map(|i| d[w * h - 1 - i]).collect();
    let m = vec![1u8; w * h];
    let p = prep::prepare(&view(w, h, &d, &m), 3, 0, 0).unwrap();
    let q = prep::prepare(&view(w, h, &rot, &m), 3, 0, 0).unwrap();
    let half = kn::ANGLE_BINS / 2;
    for i in 0..w * h {
        let j = w * h - 1 - i;
        assert!((p.gmag[i] - q.gmag[j]).abs() < 1e-3 * p.gmag[i].max(1.0));
        if p.gmag[i] > 1e-3 {
            let expect = (p.gbin[i] as usize + half) % kn::ANGLE_BINS;
            let got = q.gbin[j] as usize;
            let diff = expect
                .abs_diff(got)
                .min(kn::ANGLE_BINS - expect.abs_diff(got));
            assert!(
                diff <= 1,
                "pixel {i}: bin {} rotated to {got}, expected {expect}",
                p.gbin[i]
            );
        }
    }
    // The orientation kernel then sees the negated (cos, sin): rows of opposite bins are the
    // rows of the point-mirrored basis, which the symmetric 10x10 grid maps onto itself, so the
    // kernel between two patches is unchanged when both are rotated.
    let k = Kernels::new(16).unwrap();
    let a = k.grad.a_row(&[0.6, 0.8]);
    let b = k.grad.a_row(&[-0.6, -0.8]);
    let c = k.grad.a_row(&[0.28, 0.96]);
    let e = k.grad.a_row(&[-0.28, -0.96]);
    let ip = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(p, q)| (p * q) as f64).sum::<f64>();
    let r = rel_err(ip(&a, &c), ip(&b, &e));
    println!("orientation kernel under 180° rotation: relative change {r:.2e}");
    assert!(r < 0.02);
}

fn synth_objects() -> Vec<(Vec<u16>, Vec<u8>, usize, usize)> {
    (0..6)
        .map(|s| {
            let (w, h) = (70 + 10 * s, 64 + 6 * s);
            let d = synth_depth(w, h, 800.0 + 50.0 * s as f64, s as u64);
            let mut m = vec![0u8; w * h];
            for r in 0..h {
                for c in 0..w {
                    let (x, y) = (
                        (c as f64 - w as f64 / 2.0) / (w as f64 / 2.2),
                        (r as f64 - h as f64 / 2.0) / (h as f64 / 2.2),
                    );
                    if x * x + y * y < 1.0 || s % 2 == 0 {
                        m[r * w + c] = 1;
                    }
                }
            }
            (d, m, w, h)
        })
        .collect()
}

fn small_config() -> DescriptorConfig {
    DescriptorConfig {
        codebook_size: 8,
        kmeans_iterations: 5,
        ..Default::default()
    }
}

fn trained() -> (Extractor, Vec<(Vec<u16>, Vec<u8>, usize, usize)>) {
    let objs = synth_objects();
    let ex0 = Extractor::new(DescriptorModel::untrained(small_config())).unwrap();
    let pf: Vec<_> = objs
        .iter()
        .map(|(d, m, w, h)| ex0.patch_features(&view(*w, *h, d, m)).unwrap())
        .collect();
    let model = learn(small_config(), &pf, 42).unwrap();
    (Extractor::new(model).unwrap(), objs)
}

#[test]
fn describe_is_deterministic_and_matches_the_layout() {
    let (ex, objs) = trained();
    let model2 = learn(
        small_config(),
        &{
            let ex0 = Extractor::new(DescriptorModel::untrained(small_config())).unwrap();
            objs.iter()
                .map(|(d, m, w, h)| ex0.patch_features(&view(*w, *h, d, m)).unwrap())
                .collect::<Vec<_>>()
        },
        42,
    )
    .unwrap();
    assert_eq!(model2.codebooks, ex.model().codebooks);
    let layout = ex.model().layout();
    assert_eq!(
        layout.iter().map(|r| r.family).collect::<Vec<_>>(),
        vec![
            FAMILY_GRADIENT,
            FAMILY_LBP,
            FAMILY_SHAPE,
            FAMILY_SIZE,
            FAMILY_KPCA
        ]
    );
    for pair in layout.windows(2) {
        assert_eq!(pair[0].start + pair[0].len, pair[1].start);
    }
    for (d, m, w, h) in &objs {
        let a = ex.describe(&view(*w, *h, d, m)).unwrap();
        let b = ex.describe(&view(*w, *h, d, m)).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.len(), ex.model().dim());
        assert!(a.iter().all(|v| v.is_finite()));
        // Each pooled block is unit-length.
        let r = layout[0];
        let n: f32 = a[r.start as usize..(r.start + r.len) as usize]
            .iter()
            .map(|v| v * v)
            .sum();
        assert!((n - 1.0).abs() < 1e-4, "gradient block norm² {n}");
    }
    // Serde round trip of the model.
    let json = serde_json::to_string(ex.model()).unwrap();
    let back: DescriptorModel = serde_json::from_str(&json).unwrap();
    assert_eq!(back.codebooks, ex.model().codebooks);
    assert_eq!(back.config, ex.model().config);
}

#[test]
fn families_switch_off_and_layout_follows() {
    let cfg = DescriptorConfig {
        families: Families {
            gradient: false,
            lbp: true,
            shape: false,
            size: true,
            kpca: false,
        },
        ..small_config()
    };
    let objs = synth_objects();
    let ex0 = Extractor::new(DescriptorModel::untrained(cfg.clone())).unwrap();
    let pf: Vec<_> = objs
        .iter()
        .map(|(d, m, w, h)| ex0.patch_features(&view(*w, *h, d, m)).unwrap())
        .collect();
    assert!(pf[0].gradient.is_empty() && pf[0].shape.is_empty() && pf[0].kpca.is_empty());
    let model = learn(cfg, &pf, 1).unwrap();
    assert_eq!(model.codebooks.len(), 2);
    let layout = model.layout();
    assert_eq!(
        layout.iter().map(|r| r.family).collect::<Vec<_>>(),
        vec![FAMILY_LBP, FAMILY_SIZE]
    );
    let ex = Extractor::new(model).unwrap();
    let (d, m, w, h) = &objs[1];
    assert_eq!(
        ex.describe(&view(*w, *h, d, m)).unwrap().len(),
        ex.model().dim()
    );
}

#[test]
fn describe_segments_keeps_order_and_skips_planes() {
    let (ex, _) = trained();
    let (w, h) = (160, 120);
    let depth = synth_depth(w, h, 900.0, 2);
    let mut labels = vec![0u16; w * h];
    let boxes = [
        (5usize, 5usize, 60usize, 50usize),
        (70, 10, 150, 80),
        (20, 60, 90, 115),
    ];
    let mut segs = Vec::new();
    for (k, &(x0, y0, x1, y1)) in boxes.iter().enumerate() {
        for r in y0..y1 {
            for c in x0..x1 {
                labels[r * w + c] = k as u16 + 1;
            }
        }
        segs.push(SegmentRecord {
            kind: if k == 1 {
                depthflow_contract::SEGMENT_PLANE
            } else {
                SEGMENT_OBJECT
            },
            pixel_count: ((x1 - x0) * (y1 - y0)) as u32,
            bbox: PixelBox {
                x0: x0 as u32,
                y0: y0 as u32,
                x1: x1 as u32,
                y1: y1 as u32,
            },
            ..Default::default()
        });
    }
    let frame = FrameHeader {
        width: w as u32,
        height: h as u32,
        fx: 570.3,
        fy: 570.3,
        cx: 80.0,
        cy: 60.0,
        ..Default::default()
    };
    let out = describe_segments(&ex, &frame, &depth, &labels, &segs);
    assert_eq!(
        out.iter().map(|(r, _)| r.label).collect::<Vec<_>>(),
        vec![1, 3]
    );
    for (r, v) in &out {
        let idx = r.label as usize - 1;
        let single = ex
            .describe(&label_view(
                w,
                h,
                &depth,
                &labels,
                r.label as u16,
                segs[idx].bbox,
            ))
            .unwrap();
        assert_eq!(v.as_ref().unwrap(), &single);
    }
}

/// A label segment's box carried across the blind border to the frame's edge (as the
/// segment stage does for objects cut by it) gives the features of its pixels' own box.
#[test]
fn box_carried_to_the_frame_edge_gives_the_same_features() {
    let (ex, _) = trained();
    let (w, h) = (160usize, 120usize);
    let depth = synth_depth(w, h, 900.0, 3);
    let mut labels = vec![0u16; w * h];
    for r in 30..90 {
        for c in 100..148 {
            labels[r * w + c] = 2;
        }
    }
    let view = |bbox| label_view(w, h, &depth, &labels, 2, bbox);
    let tight = PixelBox {
        x0: 100,
        y0: 30,
        x1: 148,
        y1: 90,
    };
    let carried = PixelBox {
        x1: w as u32,
        y1: h as u32,
        ..tight
    };
    let a = ex.describe(&view(tight)).unwrap();
    assert_eq!(ex.describe(&view(carried)).unwrap(), a);
    // Only the sides at the frame's edge are trimmed: a box wider inside the frame is the
    // caller's crop, and its features are its own.
    let wider = PixelBox { x0: 90, ..tight };
    assert_ne!(ex.describe(&view(wider)).unwrap(), a);
}

#[test]
fn degenerate_segments_give_errors_not_panics() {
    let (ex, _) = trained();
    let (w, h) = (20, 20);
    let d = synth_depth(w, h, 900.0, 1);
    let mut one = vec![0u8; w * h];
    one[210] = 1;
    assert!(matches!(
        ex.describe(&view(w, h, &d, &one)),
        Err(DescriptorError::TooFewPixels { found: 1, .. })
    ));
    let zeros = vec![0u16; w * h];
    let all = vec![1u8; w * h];
    assert!(matches!(
        ex.describe(&view(w, h, &zeros, &all)),
        Err(DescriptorError::TooFewPixels { found: 0, .. })
    ));
    // A 1-pixel box.
    let mut v = view(w, h, &d, &all);
    v.bbox = PixelBox {
        x0: 3,
        y0: 3,
        x1: 4,
        y1: 4,
    };
    assert!(matches!(
        ex.describe(&v),
        Err(DescriptorError::TooFewPixels { .. })
    ));
    // Bad shapes and boxes.
    assert!(matches!(
        ex.describe(&view(w, h, &d[..10], &all)),
        Err(DescriptorError::View(_))
    ));
    let mut v = view(w, h, &d, &all);
    v.bbox = PixelBox {
        x0: 0,
        y0: 0,
        x1: 21,
        y1: 5,
    };
    assert!(matches!(ex.describe(&v), Err(DescriptorError::View(_))));
    let mut v = view(w, h, &d, &all);
    v.intrinsics.fx = f64::NAN;
    assert!(matches!(ex.describe(&v), Err(DescriptorError::View(_))));
    // A flat, tiny but valid segment still gives a finite vector.
    let flat = vec![1000u16; w * h];
    let out = ex.describe(&view(w, h, &flat, &all)).unwrap();
    assert!(out.iter().all(|x| x.is_finite()));
    // Untrained model.
    let ex0 = Extractor::new(DescriptorModel::untrained(small_config())).unwrap();
    assert!(matches!(
        ex0.describe(&view(w, h, &d, &all)),
        Err(DescriptorError::Model(_))
    ));
    // Too few patches to learn.
    assert!(matches!(
        learn(small_config(), &[], 1),
        Err(DescriptorError::Learn(_))
    ));
    // A model whose codebook does not fit its config.
    let mut m = ex.model().clone();
    m.codebooks[0].words.pop();
    assert!(matches!(m.validate(), Err(DescriptorError::Model(_))));
}

#[test]
fn compactness_of_simple_masks() {
    let check = |w: usize, h: usize, f: &dyn Fn(usize, usize) -> bool| {
        let d = vec![1000u16; w * h];
        let m: Vec<u8> = (0..w * h).map(|i| f(i % w, i / w) as u8).collect();
        let p = prep::prepare(&view(w, h, &d, &m), 3, 0, 0).unwrap();
        extract::compactness(&p)
    };
    let rect = check(30, 20, &|_, _| true);
    assert!((rect - 1.0).abs() < 1e-6, "{rect}");
    let disk = check(61, 61, &|x, y| {
        (x as f64 - 30.0).powi(2) + (y as f64 - 30.0).powi(2) <= 900.0
    });
    assert!(
        (disk as f64 - std::f64::consts::FRAC_PI_4).abs() < 0.03,
        "{disk}"
    );
    // A 45°-rotated square fills its minimum-area (rotated) rectangle.
    let diamond = check(61, 61, &|x, y| {
        (x as i64 - 30).abs() + (y as i64 - 30).abs() <= 30
    });
    assert!(diamond > 0.9, "{diamond}");
}

#[test]
fn erosion_drops_rings_but_keeps_enough_pixels() {
    let (w, h) = (10, 10);
    let full = vec![true; w * h];
    let count = |o: &[bool]| o.iter().filter(|&&b| b).count();
    let mut o = full.clone();
    assert!(prep::erode(&mut o, w, h, 2, 0));
    assert_eq!(count(&o), 36);
    assert!(o[2 * w + 2] && !o[w + 1]);
    // A second ring would leave 36 < 50: only the first goes.
    let mut o = full.clone();
    assert!(prep::erode(&mut o, w, h, 2, 50));
    assert_eq!(count(&o), 64);
    let mut o = full.clone();
    assert!(!prep::erode(&mut o, w, h, 2, 65));
    assert_eq!(o, full);
    // A pixel beside a hole goes too (its depth window straddles the hole's edge).
    let mut o = full.clone();
    o[5 * w + 5] = false;
    prep::erode(&mut o, w, h, 1, 0);
    assert_eq!(count(&o), 64 - 5);
}

#[test]
fn outline_rings_do_not_reach_the_descriptor() {
    // Whatever depth an object's two outer rings read (a Kinect edge pixel mixes the object
    // with what lies behind it), the descriptor is the same; without the erosion it moves.
    let (ex0, objs) = trained();
    let mut cfg = ex0.model().config.clone();
    cfg.border_px = 2;
    let ex = Extractor::new(DescriptorModel {
        config: cfg,
        codebooks: ex0.model().codebooks.clone(),
    })
    .unwrap();
    let (d, m, w, h) = &objs[1];
    let (w, h) = (*w, *h);
    let inside: Vec<bool> = m.iter().map(|&v| v != 0).collect();
    let mut core = inside.clone();
    prep::erode(&mut core, w, h, 2, 0);
    let mut behind = d.clone();
    let mut ring = 0;
    for i in 0..w * h {
        if inside[i] && !core[i] {
            behind[i] += 300;
            ring += 1;
        }
    }
    assert!(ring > 100, "{ring} ring pixels");
    let a = ex.describe(&view(w, h, d, m)).unwrap();
    let b = ex.describe(&view(w, h, &behind, m)).unwrap();
    assert_eq!(a, b);
    assert_eq!(ex0.model().config.border_px, 0);
    let a0 = ex0.describe(&view(w, h, d, m)).unwrap();
    let b0 = ex0.describe(&view(w, h, &behind, m)).unwrap();
    assert_ne!(a0, b0);
    assert_ne!(a, a0);
}

#[test]
fn extents_are_metric_and_sorted() {
    // Points of a 0.3 x 0.1 x 0.02 m box, rotated.
    let mut pts = Vec::new();
    for i in 0..30 {
        for j in 0..10 {
            for k in 0..3 {
                let (x, y, z) = (i as f32 * 0.01, j as f32 * 0.01, k as f32 * 0.01);
                pts.push([0.6 * x - 0.8 * y, 0.8 * x + 0.6 * y, z + 1.0]);
            }
        }
    }
    let e = extract::extents(&pts).unwrap();
    assert!(e[0] > e[1] && e[1] > e[2]);
    assert!(
        (e[0] - 0.26).abs() < 0.02 && (e[1] - 0.08).abs() < 0.02,
        "{e:?}"
    );
}

#[test]
fn curvatures_tell_convex_from_concave_at_any_scale() {
    // Depth images of analytic surfaces, `r_m` their lateral radius (metres) at range `z0`.
    let surface = |z0: f64, r_m: f64, f: &dyn Fn(f64, f64) -> Option<f64>| {
        let (w, h) = (81usize, 81usize);
        let mut d = vec![0u16; w * h];
        let mut m = vec![0u8; w * h];
        for r in 0..h {
            for c in 0..w {
                // Lateral position in units of the radius (the pixel grid spans +-1.2).
                let (x, y) = ((c as f64 - 40.0) / 33.0, (r as f64 - 40.0) / 33.0);
                if let Some(dz) = f(x, y) {
                    d[r * w + c] = ((z0 + dz * r_m) * 1000.0).round() as u16;
                    m[r * w + c] = 1;
                }
            }
        }
        let mut v = view(w, h, &d, &m);
        // Pixels are r_m / 33 apart at z0.
        v.intrinsics.fx = 33.0 * z0 / r_m;
        v.intrinsics.fy = v.intrinsics.fx;
        let p = prep::prepare(&v, 3, 0, 0).unwrap();
        extract::curvatures(&p).unwrap()
    };
    let disk = |x: f64, y: f64| (x * x + y * y <= 1.0).then_some(x * x + y * y);
    let dome = |x: f64, y: f64| disk(x, y).map(|q| 1.0 - (1.0 - q).sqrt());
    let bowl = |x: f64, y: f64| disk(x, y).map(|q| (1.0 - q).sqrt() - 1.0);
    let flat = |x: f64, y: f64| disk(x, y).map(|_| 0.3 * x + 0.1 * y);
    let can =
        |x: f64, y: f64| (x.abs() <= 1.0 && y.abs() <= 1.0).then(|| 1.0 - (1.0 - x * x).sqrt());

    let a = surface(1.0, 0.05, &dome);
    assert!(a[0] > 0.2 && a[1] > 0.8 * a[0], "dome {a:?}");
    // The same dome twice as large and twice as far: the same pair.
    let b = surface(2.0, 0.10, &dome);
    assert!(
        (a[0] - b[0]).abs() < 0.05 * a[0] && (a[1] - b[1]).abs() < 0.05 * a[0],
        "{a:?} {b:?}"
    );
    let c = surface(1.0, 0.05, &bowl);
    assert!(c[0] < -0.2 && c[1] < c[0] * 0.8, "bowl {c:?}");
    assert!(
        (c[0] + a[1]).abs() < 0.05 && (c[1] + a[0]).abs() < 0.05,
        "{a:?} {c:?}"
    );
    let f = surface(1.0, 0.05, &flat);
    assert!(f[0].abs() < 0.02 && f[1].abs() < 0.02, "flat {f:?}");
    let k = surface(1.0, 0.05, &can);
    assert!(k[0] > 0.2 && k[1].abs() < 0.05, "can {k:?}");
}

#[test]
fn curvature_fit_skips_the_outline_rings() {
    // Two outer rings reading 30 cm too deep (mixed with the table behind) leave the
    // curvatures as they are; the rest of the descriptor sees them.
    let (ex, objs) = trained();
    assert!(ex.model().config.curvature);
    let (d, m, w, h) = &objs[1];
    let (w, h) = (*w, *h);
    let inside: Vec<bool> = m.iter().zip(d).map(|(&v, &z)| v != 0 && z != 0).collect();
    let mut core = inside.clone();
    prep::erode(&mut core, w, h, 2, 0);
    let mut behind = d.clone();
    for i in 0..w * h {
        if inside[i] && !core[i] {
            behind[i] += 300;
        }
    }
    let pa = prep::prepare(&view(w, h, d, m), 3, 0, 0).unwrap();
    let pb = prep::prepare(&view(w, h, &behind, m), 3, 0, 0).unwrap();
    let (ka, kb) = (
        extract::curvatures(&pa).unwrap(),
        extract::curvatures(&pb).unwrap(),
    );
    assert_eq!(ka, kb);
    assert!(ka[0] != 0.0, "{ka:?}");
    // In the vector: right after compactness at the end of the shape block.
    let layout = ex.model().layout();
    let shape = layout.iter().find(|f| f.family == FAMILY_SHAPE).unwrap();
    let v = ex.describe(&view(w, h, d, m)).unwrap();
    let end = (shape.start + shape.len) as usize;
    let gw = ex.model().config.global_weight;
    assert_eq!(&v[end - 2..end], &[ka[0] * gw, ka[1] * gw]);
}

#[test]
fn lattice_step_bounds_the_pixels() {
    assert_eq!(prep::lattice_step(50_000, 0), 1);
    assert_eq!(prep::lattice_step(12_000, 12_000), 1);
    assert_eq!(prep::lattice_step(12_001, 12_000), 2);
    assert_eq!(prep::lattice_step(48_000, 12_000), 2);
    assert_eq!(prep::lattice_step(48_001, 12_000), 3);
    assert_eq!(prep::lattice_step(307_200, 12_000), 6);
}

/// A large segment on the coarser lattice keeps its metric size: the same extents and
/// area as with every pixel, within a lattice pixel's share.
#[test]
fn coarse_lattice_keeps_metric_size() {
    let (w, h) = (240, 200);
    let d = synth_depth(w, h, 700.0, 3);
    // A disc of 27,000-odd pixels: above the bound, so every third pixel of every third row.
    let m: Vec<u8> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64 - 120.0, (i / w) as f64 - 100.0);
            u8::from(x * x + y * y < 93.0 * 93.0)
        })
        .collect();
    let full = prep::prepare(&view(w, h, &d, &m), 3, 0, 0).unwrap();
    let coarse = prep::prepare(&view(w, h, &d, &m), 3, 0, 3_500).unwrap();
    let n = full.valid.len();
    assert!(n > 27_000, "{n} pixels");
    assert_eq!(prep::lattice_step(n, 3_500), 3);
    assert!(
        coarse.valid.len() <= 3_500 && coarse.valid.len() > 2_900,
        "{}",
        coarse.valid.len()
    );
    assert_eq!((coarse.w, coarse.h), (80, 67));
    let area = |p: &prep::Prepared| -> f64 {
        p.valid
            .iter()
            .map(|&i| (p.z[i as usize] as f64).powi(2) / (p.fx as f64 * p.fy as f64))
            .sum()
    };
    let (af, ac) = (area(&full), area(&coarse));
    assert!(
        (ac / af - 1.0).abs() < 0.01,
        "area {af} m2 full, {ac} coarse"
    );
    let ef = crate::extract::extents(&crate::extract::sample_points(&full, 1600)).unwrap();
    let ec = crate::extract::extents(&crate::extract::sample_points(&coarse, 1600)).unwrap();
    for k in 0..3 {
        assert!(
            (ec[k] - ef[k]).abs() <= 0.02 * ef[k].max(0.01),
            "extents {ef:?} full, {ec:?} coarse"
        );
    }
    // Slopes are per lattice pixel with the lattice's focal length: the same smooth surface
    // (a tilted dome, no ripple finer than the lattice) gives the same gradient magnitudes.
    let d: Vec<u16> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64 - 120.0, (i / w) as f64 - 100.0);
            (700.0 + 0.8 * x + 0.3 * y - 60.0 * (-(x * x + y * y) / 5000.0).exp()).round() as u16
        })
        .collect();
    let full = prep::prepare(&view(w, h, &d, &m), 3, 0, 0).unwrap();
    let coarse = prep::prepare(&view(w, h, &d, &m), 3, 0, 3_500).unwrap();
    let mean = |p: &prep::Prepared| -> f64 {
        p.valid
            .iter()
            .map(|&i| p.gmag[i as usize] as f64)
            .sum::<f64>()
            / p.valid.len() as f64
    };
    let (gf, gc) = (mean(&full), mean(&coarse));
    assert!(
        (gc / gf - 1.0).abs() < 0.05,
        "mean gradient {gf} full, {gc} coarse"
    );
}
