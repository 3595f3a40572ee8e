//! Real-data check on the Washington RGB-D Object crops (skipped without the data).
//!
//! apple_1, ball_1, bowl_1 (videos 1, 2, 4) and banana_1 (video 1 only), every `STEP`-th frame.
//! Leave one video out: codebooks are learned on the training videos only, then a linear
//! classifier (one-vs-rest ridge regression on the descriptor, a stand-in for the final
//! scikit-learn linear SVM) is trained on them and tested on the held-out video. banana has a
//! single video, so its frames are split into three contiguous thirds that play videos 1, 2, 4.
//!
//! Set `DESCRIPTOR_CSV_DIR` to also write `fold_<v>.csv` (columns `test,class,f0..`) for an
//! external linear SVM.

use depthflow_contract::{Intrinsics, PixelBox};
use depthflow_descriptor::*;
use std::path::Path;

const CLASSES: [&str; 4] = ["apple", "ball", "bowl", "banana"];
const VIDEOS: [u32; 3] = [1, 2, 4];
const STEP: usize = 10;

struct Sample {
    class: usize,
    fold: u32,
    pf: PatchFeatures,
}

struct Crop {
    w: usize,
    h: usize,
    depth: Vec<u16>,
    mask: Vec<u8>,
    intr: Intrinsics,
}

fn load(stem: &Path) -> Crop {
    let s = stem.to_string_lossy();
    let depth = image::open(format!("{s}_depthcrop.png"))
        .unwrap()
        .to_luma16();
    let mask = image::open(format!("{s}_maskcrop.png")).unwrap().to_luma8();
    let loc = std::fs::read_to_string(format!("{s}_loc.txt")).unwrap();
    let mut it = loc
        .trim()
        .split(',')
        .map(|v| v.trim().parse::<f64>().unwrap());
    let (col, row) = (it.next().unwrap(), it.next().unwrap());
    assert_eq!(depth.dimensions(), mask.dimensions(), "{s}");
    let (w, h) = depth.dimensions();
    let k = Intrinsics::WASHINGTON;
    Crop {
        w: w as usize,
        h: h as usize,
        depth: depth.into_raw(),
        mask: mask.into_raw(),
        // The crop is the frame: shift the principal point by the 1-based crop corner.
        intr: Intrinsics {
            cx: k.cx - (col - 1.0),
            cy: k.cy - (row - 1.0),
            ..k
        },
    }
}

/// (stem, video, frame) of every depth crop of `<cat>_1`.
fn frames(root: &Path, cat: &str) -> Vec<(std::path::PathBuf, u32, u32)> {
    let dir = root.join(cat).join(format!("{cat}_1"));
    let prefix = format!("{cat}_1_");
    let mut out = Vec::new();
    for e in std::fs::read_dir(&dir).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().to_string();
        let Some(rest) = name.strip_suffix("_depthcrop.png") else {
            continue;
        };
        let Some(ids) = rest.strip_prefix(&prefix) else {
            continue;
        };
        let mut p = ids.split('_');
        let (Some(v), Some(f)) = (p.next(), p.next()) else {
            continue;
        };
        out.push((dir.join(rest), v.parse().unwrap(), f.parse().unwrap()));
    }
    out.sort_by_key(|x| (x.1, x.2));
    out
}

/// One-vs-rest linear ridge regression in dual form: scores = (x - μ) Xcᵀ (XcXcᵀ + λI)⁻¹ Y.
fn ridge_predict(train: &[(usize, Vec<f32>)], test: &[Vec<f32>], classes: usize) -> Vec<usize> {
    let n = train.len();
    let d = train[0].1.len();
    let mut mu = vec![0f64; d];
    for (_, x) in train {
        for (m, v) in mu.iter_mut().zip(x) {
            *m += *v as f64 / n as f64;
        }
    }
    let xc: Vec<Vec<f64>> = train
        .iter()
        .map(|(_, x)| x.iter().zip(&mu).map(|(v, m)| *v as f64 - m).collect())
        .collect();
    let ip = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let mut k = vec![vec![0f64; n]; n];
    for i in 0..n {
        for j in 0..=i {
            let v = ip(&xc[i], &xc[j]);
            k[i][j] = v;
            k[j][i] = v;
        }
    }
    let tr: f64 = (0..n).map(|i| k[i][i]).sum::<f64>() / n as f64;
    let lambda = 1e-2 * tr;
    // Augmented system [K + λI | Y], Gauss-Jordan (SPD: no pivoting needed).
    let mut a: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            let mut r = k[i].clone();
            r[i] += lambda;
            r.extend((0..classes).map(|c| if train[i].0 == c { 1.0 } else { -1.0 }));
            r
        })
        .collect();
    for col in 0..n {
        let p = a[col][col];
        for v in a[col].iter_mut() {
            *v /= p;
        }
        let pivot = a[col].clone();
        for (r, row) in a.iter_mut().enumerate() {
            if r != col {
                let f = row[col];
                if f != 0.0 {
                    for (v, q) in row.iter_mut().zip(&pivot) {
                        *v -= f * q;
                    }
                }
            }
        }
    }
    test.iter()
        .map(|x| {
            let xt: Vec<f64> = x.iter().zip(&mu).map(|(v, m)| *v as f64 - m).collect();
            let kx: Vec<f64> = xc.iter().map(|t| ip(t, &xt)).collect();
            (0..classes)
                .map(|c| (0..n).map(|i| kx[i] * a[i][n + c]).sum::<f64>())
                .enumerate()
                .max_by(|p, q| p.1.total_cmp(&q.1))
                .unwrap()
                .0
        })
        .collect()
}

fn run(root: &Path, config: DescriptorConfig, label: &str) -> f64 {
    let ex0 = Extractor::new(DescriptorModel::untrained(config.clone())).unwrap();
    let mut samples = Vec::new();
    for (ci, cat) in CLASSES.iter().enumerate() {
        let all = frames(root, cat);
        let mut picked = Vec::new();
        for v in VIDEOS {
            picked.extend(all.iter().filter(|f| f.1 == v).step_by(STEP).cloned());
        }
        let videos: Vec<u32> = picked.iter().map(|f| f.1).collect();
        let single_video = videos.iter().all(|&v| v == videos[0]);
        let crops: Vec<Crop> = picked.iter().map(|f| load(&f.0)).collect();
        let views: Vec<ObjectView> = crops
            .iter()
            .map(|c| ObjectView {
                width: c.w as u32,
                height: c.h as u32,
                depth: &c.depth,
                depth_unit_m: 0.001,
                intrinsics: c.intr,
                mask: Mask::Bytes(&c.mask),
                bbox: PixelBox {
                    x0: 0,
                    y0: 0,
                    x1: c.w as u32,
                    y1: c.h as u32,
                },
            })
            .collect();
        let pfs = patch_features_many(&ex0, &views);
        let n = picked.len();
        for (i, (f, pf)) in picked.iter().zip(pfs).enumerate() {
            let Ok(pf) = pf else {
                println!("{}: {:?}", f.0.display(), pf.err());
                continue;
            };
            let fold = if single_video {
                VIDEOS[(i * 3 / n).min(2)]
            } else {
                f.1
            };
            samples.push(Sample {
                class: ci,
                fold,
                pf,
            });
        }
    }
    let (mut correct, mut total) = (0usize, 0usize);
    let csv_dir = std::env::var("DESCRIPTOR_CSV_DIR").ok();
    for v in VIDEOS {
        let train_pf: Vec<PatchFeatures> = samples
            .iter()
            .filter(|s| s.fold != v)
            .map(|s| s.pf.clone())
            .collect();
        let model = learn(config.clone(), &train_pf, 7).unwrap();
        let ex = Extractor::new(model).unwrap();
        let vecs: Vec<Vec<f32>> = samples.iter().map(|s| ex.pool(&s.pf).unwrap()).collect();
        let train: Vec<(usize, Vec<f32>)> = samples
            .iter()
            .zip(&vecs)
            .filter(|(s, _)| s.fold != v)
            .map(|(s, x)| (s.class, x.clone()))
            .collect();
        let test_idx: Vec<usize> = (0..samples.len())
            .filter(|&i| samples[i].fold == v)
            .collect();
        let test: Vec<Vec<f32>> = test_idx.iter().map(|&i| vecs[i].clone()).collect();
        let pred = ridge_predict(&train, &test, CLASSES.len());
        let c = test_idx
            .iter()
            .zip(&pred)
            .filter(|(i, p)| samples[**i].class == **p)
            .count();
        println!("{label}: held-out video {v}: {c}/{} correct", test.len());
        correct += c;
        total += test.len();
        if let Some(dir) = &csv_dir {
            let mut s = String::new();
            for (smp, x) in samples.iter().zip(&vecs) {
                s.push_str(&format!("{},{}", (smp.fold == v) as u8, smp.class));
                for val in x {
                    s.push_str(&format!(",{val}"));
                }
                s.push('\n');
            }
            std::fs::write(Path::new(dir).join(format!("{label}_fold_{v}.csv")), s).unwrap();
        }
    }
    let acc = correct as f64 / total as f64;
    println!(
        "{label}: leave-video-out accuracy {correct}/{total} = {:.1} % (dim {})",
        100.0 * acc,
        DescriptorModel::untrained(config).dim()
    );
    acc
}

#[test]
fn washington_four_classes_leave_video_out() {
    let Some(root) = depthflow_contract::data_or_skip("washington-object") else {
        return;
    };
    let acc = run(&root, DescriptorConfig::default(), "all-families");
    assert!(acc >= 0.95, "accuracy {acc}");
}
