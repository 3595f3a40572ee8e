//! `rosbag:` through the graph: a ROS 1 bag and a ROS 2 bag directory (MCAP storage, split
//! over files) written by the independent `rosbags` package, replayed with `depthflow up`;
//! every frame's depth arrives exactly as written. A bag cut short replays what it holds and
//! the cut is counted, not fatal. (sqlite3 storage: `rosbag_sqlite.rs`, robot build.)

mod common;

use common::bags::*;
use common::*;

fn spec_intrinsics(spec: &str) -> [f64; 4] {
    let mut s = depthflow_ingest::open(spec, &Default::default()).unwrap();
    let h = s.next_frame().unwrap().unwrap().header;
    [h.fx, h.fy, h.cx, h.cy]
}

#[test]
fn ros1_bag_replays_through_the_graph_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("robot.bag");
    let b = bag.to_str().unwrap();
    if !write_rosbag(&[
        "--format",
        "ros1",
        "--out",
        b,
        "--compression",
        "lz4",
        "--frames",
        "12",
    ]) {
        return;
    }
    let spec = format!("rosbag:{b}");
    assert_eq!(spec_intrinsics(&spec), [580.5, 581.25, 318.75, 241.5]);
    let s = replay_through_the_graph(tmp.path(), &spec, "robot", 12, "ros1");
    let ingest = &stage(&s, "ingest")[0];
    assert_eq!(
        (ingest["frames_out"].as_u64(), ingest["rejected"].as_u64()),
        (Some(12), Some(0))
    );
}

#[test]
fn ros2_mcap_directory_replays_through_the_graph_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run_2026");
    let d = dir.to_str().unwrap();
    let args = [
        "--format",
        "ros2",
        "--storage",
        "mcap",
        "--out",
        d,
        "--frames",
        "10",
        "--split",
        "3",
    ];
    if !write_rosbag(&args) {
        return;
    }
    let spec = format!("rosbag:{d}");
    assert_eq!(spec_intrinsics(&spec), [580.5, 581.25, 318.75, 241.5]);
    let s = replay_through_the_graph(tmp.path(), &spec, "run_2026", 10, "ros2mcap");
    assert_eq!(stage(&s, "ingest")[0]["rejected"], 0);
}

#[test]
fn a_bag_cut_short_replays_what_it_holds_and_counts_the_cut() {
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("crash.bag");
    let b = bag.to_str().unwrap();
    if !write_rosbag(&[
        "--format",
        "ros1",
        "--out",
        b,
        "--frames",
        "8",
        "--no-camera-info",
    ]) {
        return;
    }
    // As a recorder killed mid-write leaves it: no index, the last message half written.
    let bytes = std::fs::read(&bag).unwrap();
    std::fs::write(&bag, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let mut src = depthflow_ingest::open(
        &format!("rosbag:{b}?fx=570&fy=570&cx=320&cy=240"),
        &Default::default(),
    )
    .unwrap();
    let (mut ok, mut bad) = (0, vec![]);
    while let Some(f) = src.next_frame() {
        match f {
            Ok(f) => {
                assert_eq!((f.header.fx, f.header.cy), (570.0, 240.0));
                ok += 1
            }
            Err(e) => bad.push(e.to_string()),
        }
    }
    assert!((1..8).contains(&ok), "{ok}");
    assert_eq!(bad.len(), 1, "{bad:?}");
    assert!(
        bad[0].contains("crash.bag") && bad[0].contains("truncated"),
        "{}",
        bad[0]
    );
    // Through the graph: the same frames out, the cut counted as rejected.
    let out = tmp.path().join("out");
    let summary = tmp.path().join("s.json");
    let prefix = unique_prefix("ros1cut");
    run_ok(depthflow(&[
        "up",
        "--source",
        &format!("rosbag:{b}?fx=570&fy=570&cx=320&cy=240"),
        "--until",
        "ingest",
        "--prefix",
        &prefix,
        "--out",
        out.to_str().unwrap(),
        "--summary-json",
        summary.to_str().unwrap(),
    ]));
    let s = read_json(&summary);
    let ingest = &stage(&s, "ingest")[0];
    assert_eq!(ingest["frames_out"], ok, "{s:#}");
    assert_eq!(ingest["rejected"], 1, "{s:#}");
    // Without a CameraInfo, some but not all intrinsics is an error; none is a warning.
    let e = depthflow_ingest::open(&format!("rosbag:{b}?fx=570"), &Default::default())
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("give all of fx, fy, cx and cy"),
        "{e}"
    );
    let k = spec_intrinsics(&format!("rosbag:{b}"));
    assert_eq!(k, [525.0, 525.0, 319.5, 239.5]);
}
