//! Configuration typos are errors before anything runs: `up` with a mistyped `[stage.config]`
//! key exits non-zero naming the key, the stage and its known keys, and starts no stage; a
//! mistyped training config key stops `train` before it reads any data.

mod common;

use common::*;
use std::time::{Duration, Instant};

#[test]
fn up_with_a_mistyped_stage_key_fails_before_any_stage_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = tmp.path().join("typo.toml");
    std::fs::write(
        &manifest,
        "[pipeline]\nsource = \"synthetic:1?frames=5\"\n[[stage]]\nname = \"ingest\"\n\
         [[stage]]\nname = \"preprocess\"\n[stage.config]\nhole_fil = \"none\"\ncutoff = 1.0\n",
    )
    .unwrap();
    let prefix = unique_prefix("typo");
    let mut c = depthflow(&["up", manifest.to_str().unwrap(), "--prefix", &prefix]);
    // info level: a stage that started would log `ready`
    c.env("DEPTHFLOW_LOG", "info").env("RUST_BACKTRACE", "0");
    let start = Instant::now();
    let out = c.output().unwrap();
    let took = start.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    println!("exit {}, {:.2} s:\n{err}", out.status, took.as_secs_f64());
    assert!(!out.status.success(), "a typo must fail: {err}");
    assert!(err.contains("unknown key `hole_fil`"), "{err}");
    assert!(err.contains("stage `preprocess`"), "{err}");
    assert!(
        err.contains("hole_fill") && err.contains("cutoff_mode"),
        "known keys listed: {err}"
    );
    assert!(!err.contains("ready"), "no stage may start: {err}");
    assert!(services_with_prefix(&prefix).is_empty());
    assert!(took < Duration::from_secs(10));
}

#[test]
fn train_with_a_mistyped_config_key_fails_before_reading_data() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("train.toml");
    std::fs::write(&cfg, "[classifier.ksp]\nepoch = 3\n").unwrap();
    let out_model = tmp.path().join("m.dfm");
    let mut c = depthflow(&[
        "train",
        "--dataset",
        "synthetic:1?frames=400",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out_model.to_str().unwrap(),
    ]);
    c.env("RUST_BACKTRACE", "0");
    let out = c.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("unknown field `epoch`"), "{err}");
    assert!(err.contains("epochs"), "the known keys are listed: {err}");
    assert!(!out_model.exists());
}
