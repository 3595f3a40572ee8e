//! Bags written by the independent `rosbags` Python package (tests/python/write_rosbags.py)
//! read back pixel for pixel: ROS 1 (uncompressed, bz2, lz4 chunks) and ROS 2 directories
//! (MCAP, split over files; sqlite3 with the `sqlite` feature); and bad bags are errors, not
//! panics. Skipped (with a message) where python3 with rosbags is missing.

use depthflow_rosbag::{DepthBag, RosbagError, open};
use std::path::{Path, PathBuf};

const W: u32 = 640;
const H: u32 = 480;

/// What write_rosbags.py writes at (x, y) in frame i, millimetres.
fn depth_mm(x: u32, y: u32, i: u32) -> u16 {
    if (x + 2 * y + i).is_multiple_of(41) {
        0
    } else {
        (400 + (7 * x + 3 * y + 13 * i) % 3600) as u16
    }
}

fn stamp_ns(i: u64) -> u64 {
    (1_700_000_000 + i / 30) * 1_000_000_000 + (i % 30) * 33_333_333
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/python/write_rosbags.py")
}

/// Runs the writer; false (skip) without python3 + rosbags.
fn write(args: &[&str]) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import rosbags, numpy"])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        println!("skipped: python3 with rosbags and numpy not found (pip install rosbags)");
        return false;
    }
    let out = std::process::Command::new("python3")
        .arg(script())
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "write_rosbags.py {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    true
}

/// Every frame, value and stamp as written; the bag's CameraInfo.
fn check(bag: &mut dyn DepthBag, frames: u32, what: &str) {
    assert_eq!(bag.topic(), "/camera/depth/image_raw", "{what}");
    assert_eq!(bag.len(), frames as usize, "{what}");
    let k = bag.camera_info().expect("camera info");
    assert_eq!(
        (k.fx, k.fy, k.cx, k.cy),
        (580.5, 581.25, 318.75, 241.5),
        "{what}"
    );
    for pass in 0..2 {
        let mut i = 0u32;
        while let Some(r) = bag.next_depth() {
            let (msg, depth, unit) = r.unwrap_or_else(|e| panic!("{what} frame {i}: {e}"));
            assert_eq!((msg.width, msg.height, unit), (W, H, 0.001), "{what}");
            assert_eq!(msg.stamp_ns, stamp_ns(i as u64), "{what} frame {i}");
            assert_eq!(msg.frame_id, "camera_depth_optical_frame");
            for (p, &d) in depth.iter().enumerate() {
                let (x, y) = (p as u32 % W, p as u32 / W);
                assert_eq!(d, depth_mm(x, y, i), "{what} frame {i} at ({x}, {y})");
            }
            i += 1;
        }
        assert_eq!(i, frames, "{what} pass {pass}");
        bag.rewind();
    }
}

#[test]
fn ros1_bags_in_every_compression() {
    let tmp = tempfile::tempdir().unwrap();
    for (compression, encoding) in [("none", "16UC1"), ("bz2", "32FC1"), ("lz4", "16UC1")] {
        let p = tmp.path().join(format!("{compression}.bag"));
        let ps = p.to_str().unwrap();
        if !write(&[
            "--format",
            "ros1",
            "--out",
            ps,
            "--compression",
            compression,
            "--encoding",
            encoding,
            "--frames",
            "5",
        ]) {
            return;
        }
        let mut bag = open(&p, None).unwrap();
        assert!(bag.describe().starts_with("ROS 1 bag"));
        check(bag.as_mut(), 5, &format!("ros1 {compression} {encoding}"));
    }
}

#[test]
fn ros2_mcap_directory_split_over_files() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("split");
    let ds = d.to_str().unwrap();
    if !write(&[
        "--format",
        "ros2",
        "--storage",
        "mcap",
        "--out",
        ds,
        "--frames",
        "7",
        "--split",
        "3",
        "--encoding",
        "32FC1",
    ]) {
        return;
    }
    let mut bag = open(&d, None).unwrap();
    assert!(bag.describe().contains("3 files"), "{}", bag.describe());
    check(bag.as_mut(), 7, "ros2 mcap split");
    // one file of it, on its own
    let mut one = open(&d.join("split_0.mcap"), None).unwrap();
    assert!(!one.is_empty() && one.len() < 7);
    assert!(one.next_depth().unwrap().is_ok());
}

#[cfg(feature = "sqlite")]
#[test]
fn ros2_sqlite_directory_plain_and_split() {
    let tmp = tempfile::tempdir().unwrap();
    for split in ["1", "2"] {
        let d = tmp.path().join(format!("db{split}"));
        let ds = d.to_str().unwrap();
        if !write(&[
            "--format",
            "ros2",
            "--storage",
            "sqlite3",
            "--out",
            ds,
            "--frames",
            "6",
            "--split",
            split,
        ]) {
            return;
        }
        let mut bag = open(&d, None).unwrap();
        assert!(bag.describe().contains("sqlite3"), "{}", bag.describe());
        check(bag.as_mut(), 6, &format!("ros2 sqlite3 split {split}"));
    }
}

#[cfg(not(feature = "sqlite"))]
#[test]
fn ros2_sqlite_without_the_feature_says_how() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("db");
    if !write(&[
        "--format",
        "ros2",
        "--storage",
        "sqlite3",
        "--out",
        d.to_str().unwrap(),
        "--frames",
        "2",
    ]) {
        return;
    }
    let e = open(&d, None).err().unwrap().to_string();
    assert!(e.contains("rosbag-sqlite"), "{e}");
}

#[test]
fn topics_are_chosen_or_named_and_bad_names_listed() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("t.bag");
    if !write(&[
        "--format",
        "ros1",
        "--out",
        p.to_str().unwrap(),
        "--frames",
        "3",
        "--no-camera-info",
    ]) {
        return;
    }
    let bag = open(&p, Some("/camera/depth/image_raw")).unwrap();
    assert!(bag.camera_info().is_none());
    let e = open(&p, Some("/nope")).err().unwrap().to_string();
    assert!(
        e.contains("no topic /nope")
            && e.contains("/camera/rgb/image_color [sensor_msgs/Image, 1]"),
        "{e}"
    );
    // a colour topic named explicitly: every message is a counted error, not a panic
    let mut rgb = open(&p, Some("/camera/rgb/image_color")).unwrap();
    let e = rgb.next_depth().unwrap().unwrap_err().to_string();
    assert!(
        e.contains("message #0") && e.contains("encoding `rgb8` is not a depth encoding"),
        "{e}"
    );
    assert!(rgb.next_depth().is_none());
}

#[test]
fn truncated_and_corrupt_bags_are_errors_not_panics() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("full.bag");
    if !write(&[
        "--format",
        "ros1",
        "--out",
        p.to_str().unwrap(),
        "--frames",
        "6",
    ]) {
        return;
    }
    let bytes = std::fs::read(&p).unwrap();
    // Cut at many places: before the first message nothing opens; after it, the frames
    // before the cut replay and the cut is reported once.
    let mut replayed = vec![];
    for cut in (13..bytes.len()).step_by(bytes.len() / 97) {
        let q = tmp.path().join("cut.bag");
        std::fs::write(&q, &bytes[..cut]).unwrap();
        match open(&q, None) {
            Err(e) => {
                let e = e.to_string();
                assert!(e.contains("cut.bag"), "{e}");
            }
            Ok(mut bag) => {
                let mut ok = 0;
                let mut errs = 0;
                while let Some(r) = bag.next_depth() {
                    match r {
                        Ok(_) => ok += 1,
                        Err(e) => {
                            errs += 1;
                            let e = e.to_string();
                            assert!(e.contains("truncated") || e.contains("past the end"), "{e}");
                        }
                    }
                }
                assert!(errs <= 1);
                replayed.push(ok);
            }
        }
    }
    assert!(replayed.iter().any(|&n| n > 0 && n < 6), "{replayed:?}");
    // Flipped bytes all over: errors or frames, never a panic.
    for k in 0..40usize {
        let mut b = bytes.clone();
        let at = 13 + (k * 7919) % (b.len() - 13);
        b[at] ^= 0x5a;
        let q = tmp.path().join("flip.bag");
        std::fs::write(&q, &b).unwrap();
        if let Ok(mut bag) = open(&q, None) {
            while bag.next_depth().is_some() {}
        }
    }
    // Not bags at all
    let q = tmp.path().join("x.bag");
    std::fs::write(&q, b"#ROSBAG V1.2\nxx").unwrap();
    let e = open(&q, None).err().unwrap().to_string();
    assert!(e.contains("1.2"), "{e}");
    std::fs::write(&q, b"hello").unwrap();
    assert!(matches!(open(&q, None), Err(RosbagError::File { .. })));
    let e = open(tmp.path(), None).err().unwrap().to_string();
    assert!(e.contains("metadata.yaml"), "{e}");
}

#[test]
fn ros2_directories_with_bad_metadata_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("bag");
    if !write(&[
        "--format",
        "ros2",
        "--storage",
        "mcap",
        "--out",
        d.to_str().unwrap(),
        "--frames",
        "2",
    ]) {
        return;
    }
    let meta = std::fs::read_to_string(d.join("metadata.yaml")).unwrap();
    let cases = [
        (
            meta.replace("storage_identifier: mcap", "storage_identifier: rocks"),
            "rocks",
        ),
        (meta.replace("bag.mcap", "gone.mcap"), "gone.mcap"),
        (
            meta.replace("compression_format: ''", "compression_format: zstd"),
            "decompress",
        ),
        ("rosbag2_bagfile_information: [".to_string(), "not YAML"),
    ];
    for (text, needle) in cases {
        std::fs::write(d.join("metadata.yaml"), &text).unwrap();
        let e = open(&d, None)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains(needle), "{needle}: {e}");
    }
}
