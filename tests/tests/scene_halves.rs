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
        println!(
            "trained on {}, evaluated on {}: found {found:.3}, named {named:.3}, per class {}",
            train.display(),
            test.display(),
            r["scene_per_class"]
        );
        assert!(r["scene_objects"]["known"].as_u64().unwrap() >= 40, "{r:#}");
        assert!(found >= 0.9, "found {found}");
        assert!(named >= 0.9, "named {named}");
    }
}
