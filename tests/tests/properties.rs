//! Property tests of every entry point that reads outside data: the fuzz targets' harnesses
//! (`depthflow_tests::fuzz`, the same functions `fuzz/` runs under libFuzzer) on 10,000
//! proptest cases each, in the normal stable test run. A case is either arbitrary bytes or a
//! valid seed with a few bytes flipped, set, inserted or cut (half of the edits in its first
//! 64 bytes, where the headers are). Whatever the bytes, the harness must not panic.

use depthflow_tests::fuzz;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

const CASES: u32 = 10_000;

fn edit(mut b: Vec<u8>, edits: &[(u32, u8, u8)]) -> Vec<u8> {
    for &(pos, val, op) in edits {
        if b.is_empty() {
            b.push(val);
            continue;
        }
        // half of the edits land in the first 64 bytes
        let p = if pos & 1 == 0 {
            (pos as usize >> 1) % b.len().min(64)
        } else {
            (pos as usize >> 1) % b.len()
        };
        match op % 4 {
            0 => b[p] ^= 1 << (val % 8),
            1 => b[p] = val,
            2 => b.insert(p, val),
            _ => b.truncate(p),
        }
    }
    b
}

fn inputs(seeds: Vec<Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    let n = seeds.len();
    (
        0..n.max(1),
        prop::collection::vec((any::<u32>(), any::<u8>(), any::<u8>()), 0..6),
        0u8..8,
        prop::collection::vec(any::<u8>(), 0..256),
    )
        .prop_map(move |(i, edits, mode, noise)| match seeds.get(i) {
            // one case in eight is arbitrary bytes
            Some(s) if mode != 0 => edit(s.clone(), &edits),
            _ => noise,
        })
}

/// Runs `target` on CASES inputs; prints the time and how many decoded (not panicking is the
/// property; the harness asserts what a successful decode promises).
fn check(target: &str, seeds: Vec<Vec<u8>>) {
    let mut runner = TestRunner::new(Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    });
    let start = std::time::Instant::now();
    runner
        .run(&inputs(seeds), |data| {
            fuzz::run(target, &data);
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{target}: {e}"));
    println!(
        "{target}: {CASES} cases in {:.2} s",
        start.elapsed().as_secs_f64()
    );
}

#[test]
fn depth_png() {
    check("depth_png", fuzz::seeds("depth_png"));
}

#[test]
fn pgm() {
    check("pgm", fuzz::seeds("pgm"));
}

#[test]
fn readers() {
    check("readers", fuzz::seeds("readers"));
}

#[test]
fn mat() {
    check("mat", fuzz::seeds("mat"));
}

#[test]
fn mcap() {
    check("mcap", fuzz::seeds("mcap"));
}

#[test]
fn contract() {
    check("contract", fuzz::seeds("contract"));
}

#[test]
fn source_spec() {
    check("source_spec", fuzz::seeds("source_spec"));
}

#[test]
fn manifest() {
    check("manifest", fuzz::seeds("manifest"));
}

/// The model target needs a real model file: a deliberately tiny one (4-word codebooks, 8
/// landmarks, 2 components), so a case decodes in microseconds.
#[test]
fn model() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(
        &cfg,
        "[descriptor]\ncodebook_size = 4\npyramid = [1]\nkmeans_iterations = 2\nkpca_points = 40\n\
         [isomap]\nk = 3\ncomponents = 2\nlandmarks = 8\nsearch_dims = 0\n\
         [classifier.ksp]\nepochs = 2\n[background]\nenabled = false\n",
    )
    .unwrap();
    let m = tmp.path().join("tiny.dfm");
    let bin = std::env::current_exe().unwrap();
    let depthflow = bin.parent().unwrap().parent().unwrap().join("depthflow");
    assert!(
        depthflow.exists(),
        "{} is missing: build the programs first (cargo build --release --workspace --bins)",
        depthflow.display()
    );
    let out = std::process::Command::new(&depthflow)
        .args(["train", "--dataset", "synthetic:3?frames=6", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&m)
        .env("DEPTHFLOW_LOG", "error")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "train: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&m).unwrap();
    println!("tiny model: {} bytes", bytes.len());
    fuzz::DepthflowModel::from_bytes(&bytes).expect("the tiny model loads");
    // the payload alone too: the harness puts a matching header on it
    let payload = bytes[24..].to_vec();
    check("model", vec![bytes, payload]);
}
