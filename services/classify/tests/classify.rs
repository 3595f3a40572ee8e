//! KSP properties, baselines, and the model file.

mod common;

use common::*;
use depthflow_classify::ksp::epoch_orders;
use depthflow_classify::*;
use depthflow_reduce::{IsomapConfig, LandmarkIsomap};

fn ksp_cfg(k: KspConfig) -> ClassifierConfig {
    ClassifierConfig {
        kind: ClassifierKind::Ksp,
        ksp: k,
        ..Default::default()
    }
}

fn train(x: &[f32], dim: usize, y: &[usize], n: usize, cfg: &ClassifierConfig) -> Classifier {
    Classifier::train(x, dim, y, n, cfg, &mut |_, _| {}).unwrap()
}

fn predict_all(c: &Classifier, x: &[f32]) -> Vec<i32> {
    c.predict_batch(x)
        .unwrap()
        .iter()
        .map(|p| p.class)
        .collect()
}

fn acc(c: &Classifier, x: &[f32], y: &[usize]) -> f64 {
    accuracy(y, &predict_all(c, x))
}

fn ksp_of(c: &Classifier) -> &Ksp {
    match c {
        Classifier::Ksp(k) => k,
        _ => panic!("not ksp"),
    }
}

#[test]
fn ksp_separates_linearly_separable_data() {
    let (x, y) = separable(300, 1);
    let (xt, yt) = separable(300, 2);
    for kernel in [Kernel::Linear, Kernel::Rbf { gamma: 0.0 }] {
        let c = train(
            &x,
            4,
            &y,
            3,
            &ksp_cfg(KspConfig {
                kernel,
                epochs: 5,
                ..Default::default()
            }),
        );
        let (a, at) = (acc(&c, &x, &y), acc(&c, &xt, &yt));
        println!(
            "separable {kernel:?}: train {a:.4} test {at:.4}, {} SVs",
            ksp_of(&c).n_support()
        );
        assert_eq!(a, 1.0);
        assert_eq!(at, 1.0);
    }
}

#[test]
fn ksp_rbf_solves_xor() {
    let (x, y) = xor(800, 3);
    let (xt, yt) = xor(1000, 4);
    let c = train(
        &x,
        2,
        &y,
        2,
        &ksp_cfg(KspConfig {
            kernel: Kernel::Rbf { gamma: 2.0 },
            epochs: 10,
            ..Default::default()
        }),
    );
    let at = acc(&c, &xt, &yt);
    println!(
        "xor rbf: test accuracy {at:.4}, {} SVs, mistakes/epoch {:?}",
        ksp_of(&c).n_support(),
        ksp_of(&c).stats.mistakes_per_epoch
    );
    assert!(at >= 0.98, "xor accuracy {at}");
    // A linear perceptron cannot: sanity check that the kernel matters.
    let lin = train(
        &x,
        2,
        &y,
        2,
        &ksp_cfg(KspConfig {
            kernel: Kernel::Linear,
            ..Default::default()
        }),
    );
    let al = acc(&lin, &xt, &yt);
    println!("xor linear: test accuracy {al:.4}");
    assert!(al < 0.8);
    // Polynomial degree 2 captures x*y as well.
    let poly = train(
        &x,
        2,
        &y,
        2,
        &ksp_cfg(KspConfig {
            kernel: Kernel::Poly {
                degree: 2,
                gamma: 1.0,
                coef0: 1.0,
            },
            epochs: 20,
            ..Default::default()
        }),
    );
    let ap = acc(&poly, &xt, &yt);
    println!("xor poly2: test accuracy {ap:.4}");
    assert!(ap >= 0.95);
}

/// Primal multi-class perceptron with the same visiting order and update rule.
fn primal(x: &[f32], dim: usize, y: &[usize], k: usize, epochs: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut w = vec![vec![0f64; dim]; k];
    for order in epoch_orders(y.len(), epochs, seed) {
        for i in order {
            let xi = &x[i * dim..(i + 1) * dim];
            let s: Vec<f64> = w
                .iter()
                .map(|wc| wc.iter().zip(xi).map(|(a, &b)| a * f64::from(b)).sum())
                .collect();
            let mut r = usize::MAX;
            let mut best = f64::NEG_INFINITY;
            for (c, &v) in s.iter().enumerate() {
                if c != y[i] && v > best {
                    best = v;
                    r = c;
                }
            }
            if s[y[i]] - best <= 0.0 {
                for d in 0..dim {
                    w[y[i]][d] += f64::from(xi[d]);
                    w[r][d] -= f64::from(xi[d]);
                }
            }
        }
    }
    w
}

fn primal_predict(w: &[Vec<f64>], x: &[f32], dim: usize) -> Vec<i32> {
    x.chunks(dim)
        .map(|r| {
            let mut best = 0;
            let mut bs = f64::NEG_INFINITY;
            for (c, wc) in w.iter().enumerate() {
                let s: f64 = wc.iter().zip(r).map(|(a, &b)| a * f64::from(b)).sum();
                if s > bs {
                    bs = s;
                    best = c;
                }
            }
            best as i32
        })
        .collect()
}

#[test]
fn ksp_linear_dual_equals_primal() {
    // Integer features: every dot product and sum is exact in both forms.
    let (xf, y) = blobs(240, 5, 4, 1.5, 11);
    let xi: Vec<f32> = xf.iter().map(|v| (v * 2.0).round()).collect();
    // And plain Gaussian floats: equal within rounding.
    for (name, x, tol) in [("integer", xi, 0.0), ("float", xf, 1e-5)] {
        let cfg = KspConfig {
            kernel: Kernel::Linear,
            epochs: 6,
            budget: 0,
            averaging: false,
            standardize: false,
            seed: 99,
            ..Default::default()
        };
        let c = train(&x, 5, &y, 4, &ksp_cfg(cfg.clone()));
        let w = primal(&x, 5, &y, 4, cfg.epochs, cfg.seed);
        let wd = ksp_of(&c).linear_weights();
        let mut max_diff = 0f64;
        for (a, b) in w.iter().flatten().zip(wd.iter().flatten()) {
            max_diff = max_diff.max((a - b).abs());
        }
        let pd = predict_all(&c, &x);
        let pp = primal_predict(&w, &x, 5);
        println!(
            "{name}: {} updates, max |w_primal - w_dual| = {max_diff:e}, train acc {:.3}",
            ksp_of(&c).n_support(),
            accuracy(&y, &pp)
        );
        assert!(max_diff <= tol, "{name}: weight difference {max_diff}");
        assert_eq!(pd, pp, "{name}: predictions differ");
    }
}

#[test]
fn ksp_budget_never_exceeded() {
    let (x, mut y) = xor(600, 5);
    flip_labels(&mut y, 0.1, 6); // noise keeps it making mistakes
    for shrink in [1.0, 0.9] {
        for budget in [1, 7, 50] {
            let c = train(
                &x,
                2,
                &y,
                2,
                &ksp_cfg(KspConfig {
                    kernel: Kernel::Rbf { gamma: 2.0 },
                    epochs: 4,
                    budget,
                    shrink,
                    ..Default::default()
                }),
            );
            let k = ksp_of(&c);
            println!(
                "budget {budget} shrink {shrink}: max window {}, removed {}, kept {}",
                k.stats.max_window,
                k.stats.removed,
                k.n_support()
            );
            // max_window is the window size measured after every single update.
            assert!(k.stats.max_window <= budget);
            assert_eq!(k.stats.max_window, budget);
            assert!(k.stats.removed > 0);
            assert!(k.n_support() <= budget);
            c.validate().unwrap();
        }
    }
}

#[test]
fn ksp_averaging_on_noisy_data() {
    let (x, mut y) = blobs(1000, 10, 2, 2.0, 21);
    flip_labels(&mut y, 0.2, 22);
    let (xt, yt) = blobs(2000, 10, 2, 2.0, 23);
    for budget in [0, 300] {
        let mut res = Vec::new();
        for averaging in [false, true] {
            let c = train(
                &x,
                10,
                &y,
                2,
                &ksp_cfg(KspConfig {
                    kernel: Kernel::Rbf { gamma: 0.0 },
                    epochs: 5,
                    budget,
                    averaging,
                    ..Default::default()
                }),
            );
            res.push(acc(&c, &xt, &yt));
        }
        println!(
            "noisy blobs (20% label noise), budget {budget}, clean test accuracy: plain {:.4}, averaged {:.4}",
            res[0], res[1]
        );
        // Exact averaging only without a budget (see the ksp module docs).
        if budget == 0 {
            assert!(res[1] >= res[0] - 0.005, "averaging hurt: {res:?}");
        }
    }
}

#[test]
fn ksp_reject_threshold() {
    let (x, y) = separable(300, 1);
    let mut c = train(&x, 4, &y, 3, &ksp_cfg(KspConfig::default()));
    let far = [40.0, -40.0, 40.0, 40.0];
    let p = c.predict(&far).unwrap();
    println!("far point: {p:?}");
    // Far from every support vector all RBF terms vanish: probabilities ~1/3 each.
    assert!((p.score - 1.0 / 3.0).abs() < 0.01, "{p:?}");
    c.set_reject_threshold(0.5);
    assert_eq!(c.predict(&far).unwrap().class, -1);
    let kept = predict_all(&c, &x).iter().filter(|&&p| p >= 0).count();
    println!("with threshold 0.5: {kept}/300 training points accepted");
    assert!(kept >= 290);
}

fn all_kinds_cfg(kind: ClassifierKind) -> ClassifierConfig {
    ClassifierConfig {
        kind,
        rf: RfConfig {
            n_trees: 50,
            ..Default::default()
        },
        mlp: MlpConfig {
            epochs: 60,
            ..Default::default()
        },
        ..Default::default()
    }
}

#[test]
fn baselines_on_gaussian_blobs() {
    let (x, y) = blobs(600, 10, 3, 4.0, 31);
    let (xt, yt) = blobs(1500, 10, 3, 4.0, 32);
    for kind in ClassifierKind::ALL {
        let mut steps = 0;
        let c =
            Classifier::train(&x, 10, &y, 3, &all_kinds_cfg(kind), &mut |_, _| steps += 1).unwrap();
        let pred = predict_all(&c, &xt);
        let a = accuracy(&yt, &pred);
        println!(
            "3 blobs, {}: test accuracy {a:.4}, confusion {:?}",
            kind.name(),
            confusion_matrix(&yt, &pred, 3)
        );
        assert!(steps >= 2, "progress not reported");
        assert!(a >= 0.9, "{} accuracy {a}", kind.name());
    }
}

#[test]
fn deterministic_training() {
    let (x, y) = blobs(200, 6, 3, 3.0, 41);
    for kind in ClassifierKind::ALL {
        let cfg = all_kinds_cfg(kind);
        let a = train(&x, 6, &y, 3, &cfg);
        let b = train(&x, 6, &y, 3, &cfg);
        assert_eq!(a, b, "{} not deterministic", kind.name());
    }
    let mut other = ksp_cfg(KspConfig::default());
    other.ksp.seed = 1234;
    assert_ne!(
        train(&x, 6, &y, 3, &ksp_cfg(KspConfig::default())),
        train(&x, 6, &y, 3, &other)
    );
}

#[test]
fn bad_inputs_are_errors() {
    let (x, y) = blobs(30, 3, 3, 3.0, 1);
    let cfg = ClassifierConfig::default();
    let t = |x: &[f32], d, y: &[usize], n| Classifier::train(x, d, y, n, &cfg, &mut |_, _| {});
    assert!(t(&x, 4, &y, 3).is_err());
    assert!(t(&x, 3, &y, 2).is_err());
    assert!(t(&x, 3, &[0; 30], 3).is_err());
    let mut xn = x.clone();
    xn[5] = f32::NAN;
    assert!(t(&xn, 3, &y, 3).is_err());
    let c = t(&x, 3, &y, 3).unwrap();
    assert!(c.predict(&[1.0, 2.0]).is_err());
    assert!(c.predict(&[1.0, f32::INFINITY, 2.0]).is_err());
}

// ---------------------------------------------------------------- model file

#[derive(serde::Serialize, serde::Deserialize, Debug, Clone, PartialEq)]
struct FakeDescriptor {
    name: String,
    codebook: Vec<f32>,
}

fn make_model(
    kind: ClassifierKind,
) -> (Model<FakeDescriptor, LandmarkIsomap, Classifier>, Vec<f32>) {
    let (x, y) = blobs(150, 8, 3, 4.0, 51);
    let icfg = IsomapConfig {
        k: 8,
        components: 3,
        landmarks: 40,
        search_dims: 0,
        ..Default::default()
    };
    let (iso, emb) = LandmarkIsomap::fit(&x, 8, &icfg).unwrap();
    let cfg = all_kinds_cfg(kind);
    let classifier = train(&emb, 3, &y, 3, &cfg);
    let model = Model {
        created_by: "depthflow 0.1.0".into(),
        training: TrainingInfo {
            command: "depthflow train --test".into(),
            datasets: vec!["synthetic-blobs".into()],
            class_counts: vec![50, 50, 50],
            n_samples: 150,
            seed: 51,
            ..Default::default()
        },
        class_names: vec!["a".into(), "b".into(), "c".into()],
        layout: vec![(0, 0, 5), (1, 5, 3)],
        descriptor: FakeDescriptor {
            name: "fake".into(),
            codebook: vec![0.5; 16],
        },
        isomap: iso,
        classifier,
    };
    (model, x)
}

fn predict_through(
    m: &Model<FakeDescriptor, LandmarkIsomap, Classifier>,
    x: &[f32],
) -> Vec<Prediction> {
    x.chunks(8)
        .map(|r| {
            let e = m.isomap.transform(r).unwrap();
            m.classifier.predict(&e).unwrap()
        })
        .collect()
}

#[test]
fn model_round_trip_every_kind() {
    let dir = tempfile::tempdir().unwrap();
    for kind in ClassifierKind::ALL {
        let (m, x) = make_model(kind);
        let path = dir.path().join(format!("{}.dfmodel", kind.name()));
        m.save(&path).unwrap();
        let l = Model::<FakeDescriptor, LandmarkIsomap, Classifier>::load(&path).unwrap();
        assert_eq!(l.classifier, m.classifier);
        assert_eq!(l.descriptor, m.descriptor);
        assert_eq!(l.training, m.training);
        assert_eq!(l.class_names, m.class_names);
        let (a, b) = (predict_through(&m, &x), predict_through(&l, &x));
        assert_eq!(a, b);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes, l.to_bytes().unwrap(), "re-encoding differs");
        let n_ok = a.iter().zip(x.chunks(8)).count();
        println!(
            "{}: {} bytes, {n_ok} predictions identical after reload",
            kind.name(),
            bytes.len()
        );
        // No temp files left behind.
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().contains(".tmp."))
            .collect();
        assert!(left.is_empty());
    }
}

#[test]
fn corrupt_model_files_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (m, _) = make_model(ClassifierKind::Ksp);
    let good = m.to_bytes().unwrap();
    let path = dir.path().join("bad.dfmodel");
    let load = |bytes: &[u8]| {
        std::fs::write(&path, bytes).unwrap();
        Model::<FakeDescriptor, LandmarkIsomap, Classifier>::load(&path)
    };
    let show = |what: &str, e: &ModelError| {
        let s = e.to_string();
        println!("{what}: {s}");
        assert!(
            s.contains("bad.dfmodel"),
            "error does not name the file: {s}"
        );
    };

    let mut b = good.clone();
    b[0] ^= 0xff;
    let e = load(&b).unwrap_err();
    show("wrong magic", &e);
    assert!(matches!(e, ModelError::BadMagic { .. }));

    let mut b = good.clone();
    b[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    let e = load(&b).unwrap_err();
    show("newer version", &e);
    assert!(
        matches!(e, ModelError::UnsupportedVersion { found, .. } if found == FORMAT_VERSION + 1)
    );
    assert!(e.to_string().contains("newer"));

    let mut b = good.clone();
    let mid = good.len() / 2;
    b[mid] ^= 0x10;
    let e = load(&b).unwrap_err();
    show("flipped byte", &e);
    assert!(matches!(e, ModelError::Checksum { .. }));

    for cut in [0, 5, 8, 20, 23, 24, good.len() / 3, good.len() - 1] {
        let e = load(&good[..cut]).unwrap_err();
        show(&format!("truncated to {cut}"), &e);
        assert!(matches!(
            e,
            ModelError::Truncated { .. } | ModelError::BadMagic { .. }
        ));
    }

    let missing =
        Model::<FakeDescriptor, LandmarkIsomap, Classifier>::load(&dir.path().join("none.dfmodel"))
            .unwrap_err();
    println!("missing: {missing}");
    assert!(matches!(missing, ModelError::Io { .. }));

    // Flipped bytes with a recomputed checksum reach the decoder and validation:
    // they must give an error or a valid model, never a panic.
    let payload = &good[24..];
    let step = (payload.len() / 400).max(1);
    let (mut errs, mut oks) = (0, 0);
    for pos in (0..payload.len()).step_by(step) {
        for mask in [0x01u8, 0x80, 0xff] {
            let mut p = payload.to_vec();
            p[pos] ^= mask;
            let mut b = good[..24].to_vec();
            b[20..24].copy_from_slice(&crc32fast::hash(&p).to_le_bytes());
            b.extend_from_slice(&p);
            match Model::<FakeDescriptor, LandmarkIsomap, Classifier>::from_bytes(&b) {
                Ok(_) => oks += 1,
                Err(_) => errs += 1,
            }
        }
    }
    println!("checksum-fixed flips: {errs} rejected, {oks} decoded to a valid model");
    assert!(errs > 0);
}

#[test]
fn inconsistent_model_is_rejected() {
    let (mut m, _) = make_model(ClassifierKind::Rf);
    m.class_names.pop();
    let e = Model::<FakeDescriptor, LandmarkIsomap, Classifier>::from_bytes(&m.to_bytes().unwrap())
        .unwrap_err();
    println!("{e}");
    assert!(matches!(e, ModelError::Invalid { .. }));
    let (mut m, _) = make_model(ClassifierKind::Mlp);
    m.layout = vec![(0, 0, 4)];
    let e = m.validate("x").unwrap_err();
    println!("{e}");
    let (mut m, _) = make_model(ClassifierKind::Ksp);
    if let Classifier::Ksp(k) = &mut m.classifier {
        k.sv_alpha[0] = f32::NAN;
    }
    let e = Model::<FakeDescriptor, LandmarkIsomap, Classifier>::from_bytes(&m.to_bytes().unwrap())
        .unwrap_err();
    println!("{e}");
    assert!(e.to_string().contains("non-finite"));
}

/// The classify stage's step: a segment the reduce stage marked novel (novelty above
/// `NOVEL_ABOVE`) is called unknown but keeps its best score; the others get the
/// classifier's class.
#[test]
fn classify_into_calls_novel_segments_unknown() {
    use depthflow_contract::{Detection, DetectionsHeader, SegmentRef, VectorsHeader};
    let (x, y) = separable(300, 1);
    let c = train(&x, 4, &y, 3, &ksp_cfg(KspConfig::default()));
    let names: Vec<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
    let mut input = VectorsHeader::default();
    let refs: Vec<SegmentRef> = [0.0, 0.99, 1.01, 7.5]
        .iter()
        .enumerate()
        .map(|(i, &novelty)| SegmentRef {
            label: i as u32 + 1,
            novelty,
            ..Default::default()
        })
        .collect();
    input.set_records(&refs, 4, &[]);
    let rows = &x[..4 * 4];
    let mut out = DetectionsHeader::default();
    let mut dets = vec![Detection::default(); 4];
    classify_into(&c, &names, 0.0, &input, rows, &mut out, &mut dets).unwrap();
    assert_eq!(out.count, 4);
    for (i, d) in dets.iter().enumerate() {
        let p = c.predict(&rows[i * 4..(i + 1) * 4]).unwrap();
        assert_eq!(d.novelty, refs[i].novelty);
        assert_eq!(d.score, p.score);
        if refs[i].novelty > NOVEL_ABOVE {
            assert_eq!((d.class_id, d.class_name().as_str()), (-1, "unknown"));
        } else {
            assert_eq!(d.class_id, p.class);
            assert_eq!(d.class_name(), names[p.class as usize]);
        }
    }
    assert_eq!(decide(2, 1.0), 2);
    assert_eq!(decide(2, 1.000_001), -1);
    assert_eq!(decide(-1, 0.0), -1);
}

/// The background gate: objects keep the object classifier's class, background (a fourth
/// blob the object classifier never saw) becomes -1 where the gate is sure, the margin
/// decides how sure, a malformed gate is rejected, and a gated model survives its file.
#[test]
fn background_gate_rejects_background_and_keeps_objects() {
    let (x, y) = blobs(400, 4, 4, 6.0, 7);
    let (xo, yo): (Vec<f32>, Vec<usize>) = x.chunks(4).zip(&y).filter(|(_, c)| **c < 3).fold(
        (vec![], vec![]),
        |(mut a, mut b), (r, &c)| {
            a.extend_from_slice(r);
            b.push(c);
            (a, b)
        },
    );
    let cfg = ksp_cfg(KspConfig::default());
    let main = train(&xo, 4, &yo, 3, &cfg);
    let gate_y: Vec<usize> = y.iter().map(|&c| usize::from(c == 3)).collect();
    let gate = train(&x, 4, &gate_y, 2, &cfg);
    let gated = |margin: f32| {
        Classifier::Gated(Box::new(Gated {
            calibrator: None,
            main: main.clone(),
            gate: Some(gate.clone()),
            margin,
            sizes: None,
        }))
    };
    let g = gated(0.0);
    g.validate().unwrap();
    assert_eq!(
        (g.dim(), g.n_classes(), g.kind()),
        (4, 3, ClassifierKind::Ksp)
    );
    let (xt, yt) = blobs(400, 4, 4, 6.0, 8);
    let (p, pm) = (predict_all(&g, &xt), predict_all(&main, &xt));
    let (mut kept, mut objects, mut rejected, mut background) = (0, 0, 0, 0);
    for ((&c, &a), &b) in yt.iter().zip(&p).zip(&pm) {
        if c == 3 {
            background += 1;
            rejected += usize::from(a == -1);
        } else {
            objects += 1;
            kept += usize::from(a == b);
        }
    }
    println!(
        "gate: {kept} of {objects} objects keep their class, {rejected} of {background} background rejected"
    );
    assert_eq!(kept, objects);
    assert_eq!(rejected, background);
    // A margin above any score difference turns the gate off.
    assert_eq!(predict_all(&gated(10.0), &xt), pm);
    // A gate of the wrong shape is an invalid model.
    let bad = Classifier::Gated(Box::new(Gated {
        calibrator: None,
        main: main.clone(),
        gate: Some(main.clone()),
        margin: 0.5,
        sizes: None,
    }));
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("background gate")
    );
    // Through the model file.
    let (mut m, _) = make_model(ClassifierKind::Ksp);
    let e: Vec<f32> = xt.chunks(4).flat_map(|r| [r[0], r[1], r[2]]).collect();
    let g3 = train(
        &e,
        3,
        &yt.iter().map(|&c| usize::from(c == 3)).collect::<Vec<_>>(),
        2,
        &cfg,
    );
    m.classifier = Classifier::Gated(Box::new(Gated {
        calibrator: None,
        main: m.classifier.clone(),
        gate: Some(g3),
        margin: 0.5,
        sizes: None,
    }));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gated.dfmodel");
    m.save(&path).unwrap();
    let l = Model::<FakeDescriptor, LandmarkIsomap, Classifier>::load(&path).unwrap();
    assert_eq!(l.classifier, m.classifier);
    // A gated classifier inside a gated one is refused while decoding (the type nests).
    m.classifier = Classifier::Gated(Box::new(Gated {
        calibrator: None,
        main: m.classifier.clone(),
        gate: Some(m.classifier.clone()),
        margin: 0.5,
        sizes: None,
    }));
    let err =
        Model::<FakeDescriptor, LandmarkIsomap, Classifier>::from_bytes(&m.to_bytes().unwrap())
            .unwrap_err()
            .to_string();
    println!("nested gate: {err}");
    assert!(err.contains("nested gated classifier"), "{err}");
}

/// The size gate: a segment named `c` whose size lies outside class `c`'s trained range
/// (widened by its factors) is called unknown; within it, the class stays. Without a
/// background gate, through the model file, and a bad range is an invalid model.
#[test]
fn size_gate_calls_sizes_outside_the_class_range_unknown() {
    // Two classes told apart by input 0; input 1 is the size: class 0 from 1 to 2, class 1
    // from 4 to 6.
    let mut x = Vec::new();
    let mut y = Vec::new();
    for i in 0..40 {
        let c = i % 2;
        let t = (i / 2) as f32 / 19.0;
        x.extend([
            if c == 0 { -1.0 } else { 1.0 },
            if c == 0 { 1.0 + t } else { 4.0 + 2.0 * t },
        ]);
        y.push(c);
    }
    let cfg = ksp_cfg(KspConfig::default());
    let main = train(&x, 2, &y, 2, &cfg);
    let sizes = SizeGate::fit(&x, 2, &y, 2, vec![1], [1.25, 1.25]).unwrap();
    assert_eq!(sizes.ranges, vec![[1.0, 2.0], [4.0, 6.0]]);
    let g = Classifier::Gated(Box::new(Gated {
        calibrator: None,
        main: main.clone(),
        gate: None,
        margin: 0.99,
        sizes: Some(sizes.clone()),
    }));
    g.validate().unwrap();
    let class = |s: f32, side: f32| g.predict(&[side, s]).unwrap().class;
    // Within the widened range [0.8, 2.5] of class 0 and [3.2, 7.5] of class 1.
    assert_eq!((class(0.85, -1.0), class(2.4, -1.0)), (0, 0));
    assert_eq!((class(3.3, 1.0), class(7.4, 1.0)), (1, 1));
    // Outside: a fragment named class 0, a block named class 1.
    assert_eq!((class(0.7, -1.0), class(2.6, -1.0)), (-1, -1));
    assert_eq!((class(3.1, 1.0), class(7.6, 1.0)), (-1, -1));
    // The best class and its score stay (only the name is taken).
    let p = g.predict(&[-1.0, 0.5]).unwrap();
    assert_eq!((p.class, p.best), (-1, 0));
    assert_eq!(p.score, main.predict(&[-1.0, 0.5]).unwrap().score);
    // The factors apply apart: with `below` 2 class 0 reaches down to 0.5, still up to 2.5.
    let loose = Classifier::Gated(Box::new(Gated {
        calibrator: None,
        main: main.clone(),
        gate: None,
        margin: 0.99,
        sizes: Some(SizeGate::fit(&x, 2, &y, 2, vec![1], [2.0, 1.25]).unwrap()),
    }));
    let lc = |s: f32| loose.predict(&[-1.0, s]).unwrap().class;
    assert_eq!((lc(0.55), lc(0.45), lc(2.6)), (0, -1, -1));
    // Bad configurations and models.
    assert!(SizeGate::fit(&x, 2, &y, 2, vec![2], [1.25, 1.25]).is_err());
    assert!(SizeGate::fit(&x, 2, &y, 2, vec![1], [0.5, 1.25]).is_err());
    let mut bad = sizes.clone();
    bad.ranges[1] = [6.0, 4.0];
    let g_bad = Classifier::Gated(Box::new(Gated {
        calibrator: None,
        main: main.clone(),
        gate: None,
        margin: 0.99,
        sizes: Some(bad),
    }));
    assert!(
        g_bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("size gate")
    );
    // Through the model file, with the gate on the model's 3-dim embedding.
    let (mut m, _) = make_model(ClassifierKind::Ksp);
    let n = m.class_names.len();
    m.classifier = Classifier::Gated(Box::new(Gated {
        calibrator: None,
        main: m.classifier.clone(),
        gate: None,
        margin: 0.99,
        sizes: Some(SizeGate {
            dims: vec![2],
            ranges: vec![[0.0, 1.0]; n],
            below: 1.5,
            above: 1.25,
        }),
    }));
    let bytes = m.to_bytes().unwrap();
    let l = Model::<FakeDescriptor, LandmarkIsomap, Classifier>::from_bytes(&bytes).unwrap();
    assert_eq!(l.classifier, m.classifier);
    // A range for a class too few is refused on load.
    if let Classifier::Gated(g) = &mut m.classifier
        && let Some(s) = g.sizes.as_mut()
    {
        s.ranges.pop();
    }
    let err = Model::<FakeDescriptor, LandmarkIsomap, Classifier>::from_bytes(
        &m.to_bytes().unwrap_or(bytes),
    )
    .map(|_| ())
    .unwrap_err()
    .to_string();
    println!("short size gate: {err}");
    assert!(err.contains("size gate"), "{err}");
}
