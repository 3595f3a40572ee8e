use depthflow_reduce::synthetic::{noisy_roll, swiss_roll};
use depthflow_reduce::{IsomapConfig, LandmarkIsomap, LandmarkSelection, ReduceError};

/// Centres the rows (n x 2) in place and returns the centroid.
fn centre(x: &mut [f64]) -> [f64; 2] {
    let n = (x.len() / 2) as f64;
    let mut c = [0.0; 2];
    for p in x.chunks_exact(2) {
        c[0] += p[0] / n;
        c[1] += p[1] / n;
    }
    for p in x.chunks_exact_mut(2) {
        p[0] -= c[0];
        p[1] -= c[1];
    }
    c
}

/// Similarity Procrustes of `y` onto `x` (both n x 2): returns (rotation/reflection R,
/// scale s, centroid of y, centroid of x, normalised residual ‖x − s·y·R‖² / ‖x‖²).
struct Procrustes {
    r: [[f64; 2]; 2],
    s: f64,
    cy: [f64; 2],
    cx: [f64; 2],
    residual: f64,
}

fn procrustes(x: &[f32], y: &[f32]) -> Procrustes {
    let mut x: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
    let mut y: Vec<f64> = y.iter().map(|&v| f64::from(v)).collect();
    let cx = centre(&mut x);
    let cy = centre(&mut y);
    // M = yᵀ x; R = U Vᵀ from the SVD of M maximises tr(Rᵀ M).
    let mut m = faer::Mat::<f64>::zeros(2, 2);
    for (px, py) in x.chunks_exact(2).zip(y.chunks_exact(2)) {
        for a in 0..2 {
            for b in 0..2 {
                m[(a, b)] += py[a] * px[b];
            }
        }
    }
    let svd = m.svd().unwrap();
    let (u, v, s) = (svd.U(), svd.V(), svd.S());
    let mut r = [[0.0; 2]; 2];
    for (a, row) in r.iter_mut().enumerate() {
        for (b, val) in row.iter_mut().enumerate() {
            *val = u[(a, 0)] * v[(b, 0)] + u[(a, 1)] * v[(b, 1)];
        }
    }
    let yy: f64 = y.iter().map(|v| v * v).sum();
    let xx: f64 = x.iter().map(|v| v * v).sum();
    let scale = (s[0] + s[1]) / yy;
    let mut res = 0.0;
    for (px, py) in x.chunks_exact(2).zip(y.chunks_exact(2)) {
        for b in 0..2 {
            let z = scale * (py[0] * r[0][b] + py[1] * r[1][b]);
            res += (px[b] - z).powi(2);
        }
    }
    Procrustes {
        r,
        s: scale,
        cy,
        cx,
        residual: res / xx,
    }
}

impl Procrustes {
    fn apply(&self, y: &[f32]) -> [f64; 2] {
        let p = [f64::from(y[0]) - self.cy[0], f64::from(y[1]) - self.cy[1]];
        [
            self.s * (p[0] * self.r[0][0] + p[1] * self.r[1][0]) + self.cx[0],
            self.s * (p[0] * self.r[0][1] + p[1] * self.r[1][1]) + self.cx[1],
        ]
    }
}

/// Pearson correlation of pairwise distances (every `stride`-th point).
fn distance_correlation(x: &[f32], y: &[f32], stride: usize) -> f64 {
    let n = x.len() / 2;
    let d = |v: &[f32], i: usize, j: usize| {
        f64::from((v[2 * i] - v[2 * j]).hypot(v[2 * i + 1] - v[2 * j + 1]))
    };
    let (mut sa, mut sb, mut saa, mut sbb, mut sab, mut cnt) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for i in (0..n).step_by(stride) {
        for j in (i + stride..n).step_by(stride) {
            let (a, b) = (d(x, i, j), d(y, i, j));
            sa += a;
            sb += b;
            saa += a * a;
            sbb += b * b;
            sab += a * b;
            cnt += 1.0;
        }
    }
    let cov = sab / cnt - sa * sb / cnt / cnt;
    let va = saa / cnt - sa * sa / cnt / cnt;
    let vb = sbb / cnt - sb * sb / cnt / cnt;
    cov / (va * vb).sqrt()
}

fn roll_cfg(selection: LandmarkSelection) -> IsomapConfig {
    IsomapConfig {
        k: 10,
        components: 2,
        landmarks: 100,
        seed: 7,
        landmark_selection: selection,
        ..IsomapConfig::default()
    }
}

#[test]
fn swiss_roll_intrinsic_coordinates_recovered() {
    let (data, intr) = swiss_roll(2000, 1);
    for sel in [LandmarkSelection::MaxMin, LandmarkSelection::Random] {
        let (model, emb) = LandmarkIsomap::fit(&data, 3, &roll_cfg(sel)).unwrap();
        assert_eq!(emb.len(), 2000 * 2);
        assert_eq!(model.bridges(), 0);
        let p = procrustes(&intr, &emb);
        let corr = distance_correlation(&intr, &emb, 3);
        println!(
            "{sel:?}: Procrustes residual {:.5}, scale {:.4}, distance correlation {corr:.5}",
            p.residual, p.s
        );
        assert!(corr > 0.99, "distance correlation {corr}");
        assert!(p.residual < 0.01, "Procrustes residual {}", p.residual);
        // Isomap preserves geodesic lengths: the best scale is ~1.
        assert!((p.s - 1.0).abs() < 0.1, "scale {}", p.s);
    }
}

#[test]
fn out_of_sample_matches_fit_and_held_out_points() {
    let (data, intr) = swiss_roll(2000, 1);
    let (model, emb) = LandmarkIsomap::fit(&data, 3, &roll_cfg(LandmarkSelection::MaxMin)).unwrap();
    // Training points re-embedded through the out-of-sample path land where fit put them:
    // the point itself is its nearest neighbour, so the geodesic estimate is exact up to
    // f32 rounding of the min.
    let scale = emb.iter().fold(0f32, |a, v| a.max(v.abs()));
    let mut worst = 0f32;
    let mut out = [0f32; 2];
    for (i, x) in data.chunks_exact(3).enumerate() {
        model.transform_into(x, &mut out).unwrap();
        for c in 0..2 {
            worst = worst.max((out[c] - emb[i * 2 + c]).abs());
        }
    }
    println!("training re-embedding: max |diff| {worst:e} (embedding scale {scale})");
    assert!(worst <= 1e-5 * scale, "max diff {worst}");

    // Held-out points from the same roll, mapped into intrinsic coordinates with the
    // Procrustes transform fitted on the training embedding.
    let p = procrustes(&intr, &emb);
    let (test, test_intr) = swiss_roll(300, 99);
    let spread = {
        let mut t = intr.iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
        centre(&mut t);
        (t.iter().map(|v| v * v).sum::<f64>() / 2000.0).sqrt()
    };
    let mut sq = 0.0;
    for (x, truth) in test.chunks_exact(3).zip(test_intr.chunks_exact(2)) {
        let y = model.transform(x).unwrap();
        let a = p.apply(&y);
        sq += (a[0] - f64::from(truth[0])).powi(2) + (a[1] - f64::from(truth[1])).powi(2);
    }
    let rms = (sq / 300.0).sqrt();
    println!(
        "held-out: RMS error {rms:.4} intrinsic units, {:.4} of spread {spread:.2}",
        rms / spread
    );
    assert!(
        rms / spread < 0.05,
        "held-out relative RMS {}",
        rms / spread
    );
}

#[test]
fn approximate_search_matches_exact_search() {
    // High-dimensional noisy roll: the PCA-subspace search against exact brute force.
    let (data, _) = noisy_roll(1500, 256, 0.1, 3);
    let base = IsomapConfig {
        k: 10,
        components: 2,
        landmarks: 100,
        seed: 5,
        ..IsomapConfig::default()
    };
    let (approx, emb) = LandmarkIsomap::fit(&data, 256, &base).unwrap();
    assert_eq!(approx.search_dims(), 32);
    let exact_cfg = IsomapConfig {
        search_dims: 0,
        ..base.clone()
    };
    let (exact, emb_exact) = LandmarkIsomap::fit(&data, 256, &exact_cfg).unwrap();
    assert_eq!(exact.search_dims(), 0);
    // The search does not affect fitting.
    assert_eq!(emb, emb_exact);

    // Perturbed training points (new vectors near the manifold).
    let scale = emb.iter().fold(0f32, |a, v| a.max(v.abs()));
    let mut same = 0;
    let mut worst = 0f32;
    let mut worst_train = 0f32;
    let n = 1500;
    let (noise, _) = noisy_roll(n, 256, 0.05, 1234); // reuse as a noise source
    for i in 0..n {
        let x = &data[i * 256..(i + 1) * 256];
        let t = approx.transform(x).unwrap();
        for c in 0..2 {
            worst_train = worst_train.max((t[c] - emb[i * 2 + c]).abs());
        }
        let q: Vec<f32> = x
            .iter()
            .zip(&noise[i * 256..(i + 1) * 256])
            .map(|(a, b)| a + 0.02 * b)
            .collect();
        let ya = approx.transform(&q).unwrap();
        let ye = exact.transform(&q).unwrap();
        let d = (ya[0] - ye[0]).abs().max((ya[1] - ye[1]).abs());
        if d <= 1e-5 * scale {
            same += 1;
        }
        worst = worst.max(d);
    }
    println!(
        "approx vs exact search: {same}/{n} identical, max |diff| {worst:e} (scale {scale}); \
         training re-embedding max |diff| {worst_train:e}"
    );
    assert!(worst_train <= 1e-5 * scale);
    assert!(same as f64 / n as f64 >= 0.95, "{same}/{n} identical");
    assert!(worst <= 0.05 * scale, "max diff {worst}");
}

#[test]
fn same_seed_gives_identical_output() {
    let (data, _) = noisy_roll(800, 64, 0.1, 11);
    let cfg = IsomapConfig {
        k: 8,
        components: 3,
        landmarks: 60,
        seed: 42,
        search_dims: 16,
        ..IsomapConfig::default()
    };
    let (m1, e1) = LandmarkIsomap::fit(&data, 64, &cfg).unwrap();
    let (m2, e2) = LandmarkIsomap::fit(&data, 64, &cfg).unwrap();
    // Single-threaded pool: results must not depend on the thread count.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (m3, e3) = pool
        .install(|| LandmarkIsomap::fit(&data, 64, &cfg))
        .unwrap();
    assert_eq!(e1, e2);
    assert_eq!(e1, e3);
    assert_eq!(m1.landmark_indices(), m3.landmark_indices());
    let q = &data[..64];
    assert_eq!(m1.transform(q).unwrap(), m2.transform(q).unwrap());
    assert_eq!(m1.transform(q).unwrap(), m3.transform(q).unwrap());
    let random = IsomapConfig {
        landmark_selection: LandmarkSelection::Random,
        ..cfg.clone()
    };
    let (r1, er1) = LandmarkIsomap::fit(&data, 64, &random).unwrap();
    let (r2, er2) = pool
        .install(|| LandmarkIsomap::fit(&data, 64, &random))
        .unwrap();
    assert_eq!(er1, er2);
    assert_eq!(r1.landmark_indices(), r2.landmark_indices());
    // A different seed picks different landmarks.
    let other = IsomapConfig { seed: 43, ..random };
    let (r3, _) = LandmarkIsomap::fit(&data, 64, &other).unwrap();
    assert_ne!(r1.landmark_indices(), r3.landmark_indices());
}

#[test]
fn disconnected_graph_is_joined() {
    // Two rolls far apart: with k = 5 no kNN edge crosses between them.
    let (a, _) = swiss_roll(300, 1);
    let (b, _) = swiss_roll(300, 2);
    let mut data = a;
    data.extend(b.chunks_exact(3).flat_map(|p| [p[0] + 1000.0, p[1], p[2]]));
    let cfg = IsomapConfig {
        k: 5,
        components: 2,
        landmarks: 50,
        ..IsomapConfig::default()
    };
    let (model, emb) = LandmarkIsomap::fit(&data, 3, &cfg).unwrap();
    println!("bridges added: {}", model.bridges());
    assert!(model.bridges() >= 1);
    assert!(emb.iter().all(|v| v.is_finite()));
    // The two rolls separate along the first component.
    let mean = |r: std::ops::Range<usize>| r.clone().map(|i| emb[i * 2]).sum::<f32>() / 300.0;
    assert!((mean(0..300) - mean(300..600)).abs() > 500.0);
}

#[test]
fn model_round_trips_and_validates() {
    let (data, _) = noisy_roll(600, 48, 0.1, 2);
    let cfg = IsomapConfig {
        k: 8,
        components: 2,
        landmarks: 40,
        search_dims: 8,
        ..IsomapConfig::default()
    };
    let (model, _) = LandmarkIsomap::fit(&data, 48, &cfg).unwrap();
    model.validate().unwrap();
    let json = serde_json::to_string(&model).unwrap();
    let back: LandmarkIsomap = serde_json::from_str(&json).unwrap();
    back.validate().unwrap();
    let q = &data[48..96];
    assert_eq!(model.transform(q).unwrap(), back.transform(q).unwrap());

    let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
    v["train_geo"].as_array_mut().unwrap().pop();
    let broken: LandmarkIsomap = serde_json::from_value(v).unwrap();
    assert!(matches!(
        broken.validate(),
        Err(ReduceError::InvalidModel(_))
    ));

    let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
    v["landmark_indices"][0] = serde_json::json!(100_000);
    let broken: LandmarkIsomap = serde_json::from_value(v).unwrap();
    assert!(matches!(
        broken.validate(),
        Err(ReduceError::InvalidModel(_))
    ));

    // Config defaults fill missing fields.
    let c: IsomapConfig =
        serde_json::from_str(r#"{"k": 12, "landmark_selection": "random"}"#).unwrap();
    assert_eq!(c.k, 12);
    assert_eq!(c.landmark_selection, LandmarkSelection::Random);
    assert_eq!(c.components, IsomapConfig::default().components);
}

#[test]
fn bad_input_gives_errors() {
    let cfg = roll_cfg(LandmarkSelection::MaxMin);
    let (data, _) = swiss_roll(200, 1);
    assert_eq!(
        LandmarkIsomap::fit(&[], 3, &cfg).unwrap_err(),
        ReduceError::EmptyData
    );
    assert_eq!(
        LandmarkIsomap::fit(&data, 0, &cfg).unwrap_err(),
        ReduceError::ZeroDim
    );
    assert!(matches!(
        LandmarkIsomap::fit(&data[..599], 3, &cfg),
        Err(ReduceError::RaggedData { .. })
    ));
    let mut nan = data.clone();
    nan[3 * 17 + 2] = f32::NAN;
    assert_eq!(
        LandmarkIsomap::fit(&nan, 3, &cfg).unwrap_err(),
        ReduceError::NonFinite { row: 17, col: 2 }
    );
    assert_eq!(
        LandmarkIsomap::fit(&data[..30], 3, &cfg).unwrap_err(),
        ReduceError::KTooLarge { k: 10, n: 10 }
    );
    let zero_k = IsomapConfig {
        k: 0,
        ..cfg.clone()
    };
    assert!(matches!(
        LandmarkIsomap::fit(&data, 3, &zero_k),
        Err(ReduceError::Config(_))
    ));
    let zero_c = IsomapConfig {
        components: 0,
        ..cfg.clone()
    };
    assert!(matches!(
        LandmarkIsomap::fit(&data, 3, &zero_c),
        Err(ReduceError::Config(_))
    ));
    let few = IsomapConfig {
        landmarks: 2,
        ..cfg.clone()
    };
    assert_eq!(
        LandmarkIsomap::fit(&data, 3, &few).unwrap_err(),
        ReduceError::TooFewLandmarks {
            landmarks: 2,
            components: 2
        }
    );
    // Points on a line have one positive MDS eigenvalue.
    let line: Vec<f32> = (0..100)
        .flat_map(|i| [i as f32, 2.0 * i as f32, 0.5])
        .collect();
    assert!(matches!(
        LandmarkIsomap::fit(&line, 3, &cfg),
        Err(ReduceError::Degenerate { components: 2, .. })
    ));

    let (model, _) = LandmarkIsomap::fit(&data, 3, &cfg).unwrap();
    assert_eq!(
        model.transform(&[1.0, 2.0]).unwrap_err(),
        ReduceError::DimMismatch {
            expected: 3,
            got: 2
        }
    );
    let mut out = [0f32; 3];
    assert_eq!(
        model
            .transform_into(&[1.0, 2.0, 3.0], &mut out)
            .unwrap_err(),
        ReduceError::OutputLength {
            expected: 2,
            got: 3
        }
    );
    assert_eq!(
        model.transform(&[1.0, f32::INFINITY, 3.0]).unwrap_err(),
        ReduceError::NonFinite { row: 0, col: 1 }
    );
    assert!(matches!(
        model.transform_batch(&[1.0; 4]),
        Err(ReduceError::RaggedData { .. })
    ));
    assert_eq!(model.transform_batch(&data).unwrap().len(), 200 * 2);
}

#[test]
fn passthrough_values_follow_the_embedding() {
    let (data, _) = swiss_roll(600, 3);
    let (model, emb) = LandmarkIsomap::fit(&data, 3, &roll_cfg(LandmarkSelection::MaxMin)).unwrap();
    assert!(matches!(
        model.clone().with_passthrough(vec![3]),
        Err(ReduceError::Config(_))
    ));
    let model = model.with_passthrough(vec![2, 0]).unwrap();
    assert_eq!((model.components(), model.out_dim()), (2, 4));
    model.validate().unwrap();
    let full = model.extend_embedding(&data, &emb);
    assert_eq!(full.len(), 600 * 4);
    let batch = model.transform_batch(&data).unwrap();
    for (i, x) in data.chunks_exact(3).enumerate() {
        let row = &full[i * 4..(i + 1) * 4];
        assert_eq!(&row[..2], &emb[i * 2..(i + 1) * 2]);
        assert_eq!(&row[2..], &[x[2], x[0]]);
        let b = &batch[i * 4..(i + 1) * 4];
        assert_eq!(&b[2..], &[x[2], x[0]]);
        assert!((b[0] - row[0]).abs() <= 1e-4 && (b[1] - row[1]).abs() <= 1e-4);
    }
}

/// The novelty radius is the configured quantile of the training points' nearest-neighbour
/// distances: held-out points of the same roll are within it, points off the roll are not, and
/// grouping the training points into "videos" (runs of neighbouring points) widens it.
#[test]
fn novelty_separates_held_out_points_from_far_ones() {
    let (data, _) = swiss_roll(2000, 1);
    let (mut model, _) =
        LandmarkIsomap::fit(&data, 3, &roll_cfg(LandmarkSelection::MaxMin)).unwrap();
    let r = model.novelty_radius();
    assert!(r.is_finite() && r > 0.0, "radius {r}");
    let mut out = [0f32; 2];
    // A training point is its own nearest neighbour.
    assert_eq!(model.transform_into(&data[..3], &mut out).unwrap(), 0.0);

    let (test, _) = swiss_roll(300, 99);
    let novel = |m: &LandmarkIsomap, x: &[f32]| m.transform_into(x, &mut [0f32; 2]).unwrap();
    let held: Vec<f32> = test.chunks_exact(3).map(|x| novel(&model, x)).collect();
    let inside = held.iter().filter(|&&v| v <= 1.0).count();
    println!("held-out roll points within the radius {r:.3}: {inside} of 300");
    assert!(
        inside >= 297,
        "{inside} of 300 held-out points within the radius"
    );
    // Off the roll: the axis of the spiral (x = z = 0) lies at least 1.5π from every sheet,
    // and a point 40 units above the top edge.
    for far in [[0.0f32, 10.0, 0.0], [0.0, 61.0, 0.0], [30.0, -40.0, 30.0]] {
        let v = novel(&model, &far);
        assert!(v > 1.0, "{far:?}: novelty {v}");
    }

    // Runs of 50 points sorted along the roll's first coordinate: the nearest point of
    // another run is farther than the plain nearest neighbour.
    let mut order: Vec<usize> = (0..2000).collect();
    order.sort_by(|&a, &b| data[a * 3].total_cmp(&data[b * 3]));
    let mut groups = vec![0u32; 2000];
    for (rank, &i) in order.iter().enumerate() {
        groups[i] = (rank / 50) as u32;
    }
    model.calibrate_novelty(&groups).unwrap();
    assert!(
        model.novelty_radius() > r,
        "{} <= {r}",
        model.novelty_radius()
    );
    // One group: nothing to compare with, the radius stays.
    let before = model.novelty_radius();
    model.calibrate_novelty(&vec![3; 2000]).unwrap();
    assert_eq!(model.novelty_radius(), before);
    assert!(matches!(
        model.calibrate_novelty(&[0, 1]),
        Err(ReduceError::Config(_))
    ));

    // Quantile 0: novelty off.
    let cfg = IsomapConfig {
        novelty_quantile: 0.0,
        ..roll_cfg(LandmarkSelection::MaxMin)
    };
    let (off, _) = LandmarkIsomap::fit(&data, 3, &cfg).unwrap();
    assert_eq!(novel(&off, &[0.0, 61.0, 0.0]), 0.0);
    let bad = IsomapConfig {
        novelty_quantile: 1.5,
        ..roll_cfg(LandmarkSelection::MaxMin)
    };
    assert!(matches!(
        LandmarkIsomap::fit(&data, 3, &bad),
        Err(ReduceError::Config(_))
    ));
}
