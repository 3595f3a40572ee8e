#![cfg(feature = "rosbag-sqlite")]
//! `rosbag:` on ROS 2 bag directories in sqlite3 storage (rosbag2's default before Iron),
//! written by the independent `rosbags` package, replayed with `depthflow up`: every frame's
//! depth arrives exactly as written, for one file and for a bag split over two. Needs the
//! robot build (`cargo build --release --workspace --bins --all-features`).

mod common;

use common::bags::*;
use common::*;

#[test]
fn ros2_sqlite_directory_replays_through_the_graph_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    for (split, frames) in [("1", 12u32), ("2", 9)] {
        let dir = tmp.path().join(format!("bag{split}"));
        let d = dir.to_str().unwrap();
        let n = frames.to_string();
        let enc = if split == "1" { "16UC1" } else { "32FC1" };
        let args = [
            "--format",
            "ros2",
            "--storage",
            "sqlite3",
            "--out",
            d,
            "--frames",
            &n,
            "--split",
            split,
            "--encoding",
            enc,
        ];
        if !write_rosbag(&args) {
            return;
        }
        let spec = format!("rosbag:{d}");
        let mut src = depthflow_ingest::open(&spec, &Default::default()).unwrap();
        let h = src.next_frame().unwrap().unwrap().header;
        assert_eq!([h.fx, h.fy, h.cx, h.cy], [580.5, 581.25, 318.75, 241.5]);
        assert_eq!(src.len_hint(), Some(frames as usize));
        let s = replay_through_the_graph(
            tmp.path(),
            &spec,
            &format!("bag{split}"),
            frames,
            &format!("sqlite{split}"),
        );
        let ingest = &stage(&s, "ingest")[0];
        assert_eq!(ingest["frames_out"], frames, "{s:#}");
        assert_eq!(ingest["rejected"], 0, "{s:#}");
    }
}

#[test]
fn a_damaged_database_is_an_error_not_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bag");
    let d = dir.to_str().unwrap();
    if !write_rosbag(&[
        "--format",
        "ros2",
        "--storage",
        "sqlite3",
        "--out",
        d,
        "--frames",
        "4",
    ]) {
        return;
    }
    let db = dir.join("bag.db3");
    let bytes = std::fs::read(&db).unwrap();
    for cut in [100, bytes.len() / 2, bytes.len() - 4096] {
        std::fs::write(&db, &bytes[..cut]).unwrap();
        match depthflow_ingest::open(&format!("rosbag:{d}"), &Default::default()) {
            Err(e) => assert!(e.to_string().contains("bag.db3"), "{e}"),
            Ok(mut s) => {
                while let Some(f) = s.next_frame() {
                    if let Err(e) = f {
                        assert!(e.to_string().contains("bag.db3"), "{e}");
                    }
                }
            }
        }
    }
}
