//! Interoperability with the official Python `mcap` / `mcap-ros2-support` packages: a bag
//! written by `mcap_ros2.writer` replays exactly, and our bag decodes with `mcap_ros2`.
//! Skipped (with a printed reason) where python3 or the packages are missing.

use depthflow_bag::{BagReader, BagWriter, DetectionRecord};
use depthflow_contract::{Intrinsics, PixelBox};
use std::path::{Path, PathBuf};
use std::process::Command;

const W: u32 = 32;
const H: u32 = 24;

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join(name)
}

fn python_ready() -> bool {
    let ok = Command::new("python3")
        .args([
            "-c",
            "import mcap.reader, mcap_ros2.writer, mcap_ros2.decoder",
        ])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        println!("skipped: python mcap-ros2-support not installed");
    }
    ok
}

fn run(name: &str, arg: &Path) -> String {
    let out = Command::new("python3")
        .arg(script(name))
        .arg(arg)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{name} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The formula in write_ros2_bag.py.
fn value(x: u32, y: u32, i: u32) -> u16 {
    ((x * 7 + y * 13 + i * 101) % 5000 + 300) as u16
}

fn expected(i: u32) -> Vec<u16> {
    (0..H)
        .flat_map(|y| (0..W).map(move |x| value(x, y, i)))
        .collect()
}

fn stamp_ns(i: u64) -> u64 {
    (1_700_000_000 + i) * 1_000_000_000 + 123_456_789 + i
}

#[test]
fn replays_a_bag_written_by_mcap_ros2() {
    if !python_ready() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("py.mcap");
    run("write_ros2_bag.py", &path);

    let mut r = BagReader::open(&path, None).unwrap();
    println!("topics: {:?}", r.topics());
    assert_eq!(r.topic(), "/camera/depth/image_raw");
    assert_eq!(r.len(), 3);
    assert_eq!(
        r.camera_info(),
        Some(Intrinsics {
            fx: 570.3,
            fy: 570.4,
            cx: 319.5,
            cy: 239.5
        })
    );
    for i in 0..3u32 {
        let (meta, depth, unit) = r.next_depth().unwrap().unwrap();
        assert_eq!(meta.stamp_ns, stamp_ns(i as u64));
        assert_eq!(meta.log_time_ns, stamp_ns(i as u64) + 1000);
        assert_eq!((meta.width, meta.height, unit), (W, H, 0.001));
        assert_eq!(meta.frame_id, "camera_depth_optical_frame");
        assert_eq!(depth, expected(i), "16UC1 frame {i}");
    }
    assert!(r.next_depth().is_none());
    println!("16UC1: 3 frames x {} pixels exact", W * H);

    let mut m = BagReader::open(&path, Some("/camera/metric/image")).unwrap();
    assert_eq!(m.len(), 2);
    assert_eq!(m.camera_info(), None, "no CameraInfo in /camera/metric");
    for i in 0..2u32 {
        let (meta, depth, unit) = m.next_depth().unwrap().unwrap();
        assert_eq!(meta.encoding, "32FC1");
        assert_eq!(meta.stamp_ns, stamp_ns(i as u64));
        assert_eq!(unit, 0.001);
        let mut want = expected(i);
        // NaN, +inf, -1 m, 0 m, 70 m → no reading.
        want[..5].fill(0);
        assert_eq!(depth, want, "32FC1 frame {i}");
    }
    println!("32FC1: 2 frames exact in mm, NaN/inf/<=0/>65.535 m -> 0");

    for topic in ["/camera/be/image", "/camera/padded/image"] {
        let mut b = BagReader::open(&path, Some(topic)).unwrap();
        let (meta, depth, _) = b.next_depth().unwrap().unwrap();
        assert_eq!(meta.stamp_ns, stamp_ns(0));
        assert_eq!(depth, expected(0), "{topic}");
    }
    println!("big-endian and row-padded 16UC1 exact");
}

#[test]
fn mcap_ros2_decodes_our_bag() {
    if !python_ready() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ours.mcap");
    let depth: Vec<u16> = (0..W * H).map(|p| (p * 3 + 500) as u16).collect();
    let stamp = 1_700_000_123_000_000_456u64;
    let frame_id = "camera_depth_optical_frame";
    let mut w = BagWriter::create(&path).unwrap();
    w.write_camera_info(
        "/depthflow/camera_info",
        stamp,
        frame_id,
        W,
        H,
        Intrinsics::TUM_FR1,
    )
    .unwrap();
    w.write_depth("/depthflow/depth", stamp, frame_id, W, H, 0.001, &depth)
        .unwrap();
    w.write_labels(
        "/depthflow/labels",
        stamp,
        frame_id,
        W,
        H,
        &vec![7; (W * H) as usize],
    )
    .unwrap();
    let det = DetectionRecord {
        class_name: "mug".into(),
        score: 0.75,
        bbox: PixelBox {
            x0: 1,
            y0: 2,
            x1: 3,
            y1: 4,
        },
        centroid: [0.0, 0.5, 1.0],
    };
    w.write_detections("/depthflow/detections", stamp, frame_id, &[det])
        .unwrap();
    w.finish().unwrap();

    let out = run("read_our_bag.py", &path);
    print!("{out}");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let find = |topic: &str| {
        lines
            .iter()
            .find(|v| v["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic} not decoded"))
    };
    let (sec, nsec) = (stamp / 1_000_000_000, stamp % 1_000_000_000);

    let d = find("/depthflow/depth");
    assert_eq!(d["schema"], "sensor_msgs/msg/Image");
    assert_eq!(
        (d["sec"].as_u64(), d["nanosec"].as_u64()),
        (Some(sec), Some(nsec))
    );
    assert_eq!(d["frame_id"], frame_id);
    assert_eq!(d["encoding"], "16UC1");
    assert_eq!(d["step"], 2 * W);
    assert_eq!(d["is_bigendian"], 0);
    assert_eq!(d["data_len"], 2 * W * H);
    assert_eq!(d["first_pixels"], serde_json::json!([500, 503, 506, 509]));

    let l = find("/depthflow/labels");
    assert_eq!(l["encoding"], "mono16");
    assert_eq!(l["first_pixels"], serde_json::json!([7, 7, 7, 7]));

    let c = find("/depthflow/camera_info");
    let k = Intrinsics::TUM_FR1;
    assert_eq!(c["schema"], "sensor_msgs/msg/CameraInfo");
    assert_eq!(c["distortion_model"], "plumb_bob");
    assert_eq!(
        c["k"],
        serde_json::json!([k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0])
    );
    assert_eq!(c["d"], serde_json::json!([0.0, 0.0, 0.0, 0.0, 0.0]));
    assert_eq!(
        c["r"],
        serde_json::json!([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    );
    assert_eq!(c["p"][0], k.fx);
    assert_eq!(c["p"][6], k.cy);
    assert_eq!(
        (c["width"].as_u64(), c["height"].as_u64()),
        (Some(W as u64), Some(H as u64))
    );

    let det = find("/depthflow/detections");
    assert_eq!(det["schema"], "depthflow.Detections");
    assert_eq!(det["schema_encoding"], "jsonschema");
    assert_eq!(det["body"]["detections"][0]["class_name"], "mug");
    let ann = find("/depthflow/depth/annotations");
    assert_eq!(ann["schema"], "foxglove.ImageAnnotations");
    assert_eq!(ann["body"]["texts"][0]["text"], "mug 0.75");
}
