//! New views of a real scene: the scenes must-show's training recipe (`washington-object` +
//! Scenes + `synthetic:1`) with one half of desk_1, evaluated on the other half, through
//! `depthflow train` and `depthflow eval` as a user runs them (`DEPTHFLOW_DATA`).
//!
//! The camera sweeps round the desk, so frames 51-97 see the objects from other sides and
//! nearer than frames 1-49. It is the nearest thing here to the held-out scenes check; the
//! halves show the same three object instances, so it is not a new scene.

mod common;

use common::*;
use std::path::Path;

/// A folder holding `desk_1.mat` and the depth frames of desk_1 whose number is in `range`,
/// as symlinks (the data is read-only and must not be copied).
fn half(desk: &Path, out: &Path, range: std::ops::RangeInclusive<u32>) -> usize {
    let frames = out.join("desk_1");
    std::fs::create_dir_all(&frames).unwrap();
    std::os::unix::fs::symlink(desk.join("desk_1.mat"), out.join("desk_1.mat")).unwrap();
    let mut n = 0;
    for e in std::fs::read_dir(desk.join("desk_1")).unwrap() {
        let e = e.unwrap();
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(num) = name
            .strip_prefix("desk_1_")
            .and_then(|s| s.strip_suffix("_depth.png"))
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        if range.contains(&num) {
            std::os::unix::fs::symlink(e.path(), frames.join(&name)).unwrap();
            n += 1;
        }
    }
    n
}

#[test]
fn desk_1_other_half_is_found_and_named() {
    let (Some(scenes), Some(objects)) = (
        depthflow_contract::data_or_skip("washington-scenes"),
        depthflow_contract::data_or_skip("washington-object"),
    ) else {
        return;
    };
    let desk = scenes.join("desk");
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("first"), tmp.path().join("second"));
    assert!(half(&desk, &a, 1..=49) >= 20);
    assert!(half(&desk, &b, 51..=97) >= 20);
    let objects = format!("washington-object:{}", objects.display());
    for (i, (train, test)) in [(&a, &b), (&b, &a)].into_iter().enumerate() {
        let model = tmp.path().join(format!("m{i}.dfm"));
        let report = tmp.path().join(format!("r{i}"));
        let train_spec = format!("washington-scenes:{}", train.display());
        let test_spec = format!("washington-scenes:{}", test.display());
        run_ok(depthflow(&[
            "train",
            "--dataset",
            &objects,
            "--dataset",
            &train_spec,
            "--dataset",
            "synthetic:1",
            "--out",
            model.to_str().unwrap(),
        ]));
        run_ok(depthflow(&[
            "eval",
            "--model",
            model.to_str().unwrap(),
            "--dataset",
            &test_spec,
            "--report",
            report.to_str().unwrap(),
        ]));
        let r = read_json(&report.join("report.json"));
        let (found, named) = (r["found"].as_f64().unwrap(), r["named"].as_f64().unwrap());
        let d = &r["detection"];
        let (precision, recall, false_per_frame, ece) = (
            d["precision"].as_f64().unwrap(),
            d["recall"].as_f64().unwrap(),
            d["false_per_frame"].as_f64().unwrap(),
            d["ece"].as_f64().unwrap(),
        );
        println!(
            "trained on {}, evaluated on {}: found {found:.3}, named {named:.3}; named \
             detections: precision {precision:.3}, recall {recall:.3}, {false_per_frame:.2} \
             false per frame, calibration error {ece:.3}; per class {}",
            train.display(),
            test.display(),
            r["scene_per_class"]
        );
        // Measured (2026-12-25, score_min 0.5): first -> second: found 0.980, precision
        // 1.000, recall 0.882, 0.00 false per frame, ECE 0.017; second -> first: found 0.951,
        // precision 0.912, recall 0.756 (7 of the 12 found caps score below 0.5 with their
        // class right), 0.12 false per frame, ECE 0.021.
        assert!(r["scene_objects"]["known"].as_u64().unwrap() >= 40, "{r:#}");
        assert!(found >= 0.9, "found {found}");
        assert!(precision >= 0.85, "precision {precision}");
        assert!(recall >= 0.7, "recall {recall}");
        assert!(false_per_frame <= 1.0, "false per frame {false_per_frame}");
        assert!(ece <= 0.1, "calibration error {ece}");
        let classes: Vec<String> = r["classes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap().to_string())
            .collect();
        scenes_v2_frame_is_named(&model, &classes, &tmp.path().join(format!("v2_{i}")));
    }
}

/// The one RGB-D Scenes v2 frame here (00620: a bowl, a soda can and a cereal box on a
/// round table, another room and other instances than desk_1's), through `depthflow
/// process`: each object's detection (box IoU >= 0.5 with a box drawn by hand on the colour
/// image) has its class as `best_class`, and is published with it or as `unknown`, never
/// as another class. (Measured 2026-12-25: all three right as `best_class`; with scores of
/// 0.10-0.67 in this new room, the soda can of the second half's model is published named,
/// the rest `unknown`.)
fn scenes_v2_frame_is_named(model: &Path, classes: &[String], out: &Path) {
    let Some(v2) = depthflow_contract::data_or_skip("washington-scenes-v2") else {
        return;
    };
    run_ok(depthflow(&[
        "process",
        "--source",
        &format!("washington-scenes:{}", v2.display()),
        "--until",
        "classify",
        "--model",
        model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    let d = read_json(&out.join("00620_detections.json"));
    let dets = d["detections"].as_array().unwrap();
    let iou = |a: [f64; 4], b: [f64; 4]| {
        let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
        let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
        let area = |r: [f64; 4]| (r[2] - r[0]) * (r[3] - r[1]);
        iw * ih / (area(a) + area(b) - iw * ih)
    };
    for (name, t) in [
        ("bowl", [145.0, 195.0, 238.0, 278.0]),
        ("soda_can", [250.0, 285.0, 304.0, 387.0]),
        ("cereal_box", [378.0, 84.0, 486.0, 317.0]),
    ] {
        let best = dets
            .iter()
            .map(|x| {
                let b: Vec<f64> = x["bbox"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter_map(|v| v.as_f64())
                    .collect();
                (
                    iou([b[0], b[1], b[2], b[3]], t),
                    x["class"].as_str().unwrap_or(""),
                    x["best_class"]
                        .as_u64()
                        .and_then(|k| classes.get(k as usize))
                        .map_or("", |c| c.as_str()),
                    x["score"].as_f64().unwrap_or(0.0),
                )
            })
            .max_by(|a, b| a.0.total_cmp(&b.0));
        println!("scenes v2 00620 {name}: best detection {best:?}");
        assert!(
            matches!(best, Some((i, c, bc, _)) if i >= 0.5 && bc == name && (c == name || c == "unknown")),
            "{name}: {best:?}"
        );
    }
}
