//! Bags written by the independent `rosbags` package (tests/python/write_rosbags.py), replayed
//! through the graph.

use super::*;
use std::path::Path;

/// Runs the writer with `args`; false (the caller skips) without python3 + rosbags.
pub fn write_rosbag(args: &[&str]) -> bool {
    if !python_with(
        &["rosbags", "numpy"],
        "rosbags and numpy (pip install rosbags)",
    ) {
        return false;
    }
    run_python(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("python/write_rosbags.py"),
        args,
    );
    true
}

/// What write_rosbags.py writes at (x, y) in frame i, millimetres.
pub fn rosbag_depth_mm(x: u32, y: u32, i: u32) -> u16 {
    if (x + 2 * y + i).is_multiple_of(41) {
        0
    } else {
        (400 + (7 * x + 3 * y + 13 * i) % 3600) as u16
    }
}

/// `depthflow up --source SPEC --until ingest --frames N --out`: the summary, after checking
/// that every one of the `frames` depth images ingest published (`<stem>_NNNNNN_depth.png`)
/// holds exactly what was written, and no service is left behind.
pub fn replay_through_the_graph(
    dir: &Path,
    spec: &str,
    stem: &str,
    frames: u32,
    tag: &str,
) -> serde_json::Value {
    let out = dir.join(format!("out_{tag}"));
    let summary = dir.join(format!("summary_{tag}.json"));
    let n = frames.to_string();
    let prefix = unique_prefix(tag);
    run_ok(depthflow(&[
        "up",
        "--source",
        spec,
        "--until",
        "ingest",
        "--frames",
        &n,
        "--prefix",
        &prefix,
        "--out",
        out.to_str().unwrap(),
        "--summary-json",
        summary.to_str().unwrap(),
    ]));
    for i in 0..frames {
        let p = out.join(format!("{stem}_{i:06}_depth.png"));
        let img = image::open(&p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .into_luma16();
        assert_eq!((img.width(), img.height()), (640, 480));
        for (k, &d) in img.as_raw().iter().enumerate() {
            let (x, y) = (k as u32 % 640, k as u32 / 640);
            assert_eq!(
                d,
                rosbag_depth_mm(x, y, i),
                "{spec} frame {i} at ({x}, {y})"
            );
        }
    }
    assert!(services_with_prefix(&prefix).is_empty());
    read_json(&summary)
}
