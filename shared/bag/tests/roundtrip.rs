//! Our writer → our reader: pixels, stamps, intrinsics and detections come back exactly.

use depthflow_bag::{BagReader, BagWriter, DetectionRecord};
use depthflow_contract::{Intrinsics, PixelBox};

const W: u32 = 40;
const H: u32 = 30;

fn frame(i: u64) -> Vec<u16> {
    (0..W * H)
        .map(|p| ((p as u64 * 31 + i * 977) % 9000) as u16)
        .collect()
}

fn stamp(i: u64) -> u64 {
    1_700_000_000_000_000_000 + i * 33_333_333 + 7
}

fn dets() -> Vec<DetectionRecord> {
    vec![
        DetectionRecord {
            class_name: "apple".into(),
            score: 0.875,
            bbox: PixelBox {
                x0: 2,
                y0: 3,
                x1: 12,
                y1: 15,
            },
            centroid: [0.05, -0.025, 0.8125],
        },
        DetectionRecord {
            class_name: "cereal_box".into(),
            score: 0.5,
            bbox: PixelBox {
                x0: 20,
                y0: 0,
                x1: 40,
                y1: 30,
            },
            centroid: [0.25, 0.0, 1.5],
        },
    ]
}

fn write_bag(path: &std::path::Path) {
    let mut w = BagWriter::create(path).unwrap();
    for i in 0..3 {
        let frame_id = "camera_depth_optical_frame";
        w.write_camera_info(
            "/depthflow/camera_info",
            stamp(i),
            frame_id,
            W,
            H,
            Intrinsics::WASHINGTON,
        )
        .unwrap();
        w.write_depth(
            "/depthflow/depth",
            stamp(i),
            frame_id,
            W,
            H,
            0.001,
            &frame(i),
        )
        .unwrap();
        let labels: Vec<u16> = (0..W * H).map(|p| (p % 3) as u16).collect();
        w.write_labels("/depthflow/labels", stamp(i), frame_id, W, H, &labels)
            .unwrap();
        w.write_detections("/depthflow/detections", stamp(i), frame_id, &dets())
            .unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn depth_camera_info_and_stamps_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rt.mcap");
    write_bag(&path);

    // `None` must pick the depth topic, not the (mono16) label topic.
    let mut r = BagReader::open(&path, None).unwrap();
    assert_eq!(r.topic(), "/depthflow/depth");
    assert_eq!(r.len(), 3);
    assert_eq!(r.camera_info(), Some(Intrinsics::WASHINGTON));
    let topics = r.topics();
    println!("topics: {topics:?}");
    let names: Vec<(&str, &str, u64)> = topics
        .iter()
        .map(|(t, s, n)| (t.as_str(), s.as_str(), *n))
        .collect();
    assert_eq!(
        names,
        vec![
            ("/depthflow/camera_info", "sensor_msgs/msg/CameraInfo", 3),
            ("/depthflow/depth", "sensor_msgs/msg/Image", 3),
            (
                "/depthflow/depth/annotations",
                "foxglove.ImageAnnotations",
                3
            ),
            ("/depthflow/detections", "depthflow.Detections", 3),
            ("/depthflow/labels", "sensor_msgs/msg/Image", 3),
        ]
    );
    for pass in 0..2 {
        for i in 0..3 {
            let (meta, depth, unit) = r.next_depth().unwrap().unwrap();
            assert_eq!(meta.stamp_ns, stamp(i), "pass {pass} frame {i}");
            assert_eq!(meta.log_time_ns, stamp(i));
            assert_eq!((meta.width, meta.height), (W, H));
            assert_eq!(meta.encoding, "16UC1");
            assert_eq!(meta.frame_id, "camera_depth_optical_frame");
            assert_eq!(unit, 0.001);
            assert_eq!(depth, frame(i), "pass {pass} frame {i}");
        }
        assert!(r.next_depth().is_none());
        r.rewind();
    }
    println!(
        "3 frames x {} pixels identical after write/read/rewind",
        W * H
    );

    // The label topic replays too (explicitly asked for), with its values intact.
    let mut l = BagReader::open(&path, Some("/depthflow/labels")).unwrap();
    let (meta, labels, _) = l.next_depth().unwrap().unwrap();
    assert_eq!(meta.encoding, "mono16");
    assert_eq!(labels[..6], [0, 1, 2, 0, 1, 2]);
}

#[test]
fn detections_and_annotations_are_valid_json() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("det.mcap");
    write_bag(&path);
    let bytes = std::fs::read(&path).unwrap();
    let mut seen_dets = 0;
    let mut seen_ann = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        match m.channel.topic.as_str() {
            "/depthflow/detections" => {
                assert_eq!(schema.name, "depthflow.Detections");
                assert_eq!(schema.encoding, "jsonschema");
                assert_eq!(m.channel.message_encoding, "json");
                let _: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                let back: Vec<DetectionRecord> =
                    serde_json::from_value(v["detections"].clone()).unwrap();
                assert_eq!(back, dets());
                let t = stamp(seen_dets);
                assert_eq!(v["timestamp"]["sec"], t / 1_000_000_000);
                assert_eq!(v["timestamp"]["nsec"], t % 1_000_000_000);
                assert_eq!(v["frame_id"], "camera_depth_optical_frame");
                seen_dets += 1;
            }
            "/depthflow/depth/annotations" => {
                assert_eq!(schema.name, "foxglove.ImageAnnotations");
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                assert_eq!(v["points"].as_array().unwrap().len(), 2);
                assert_eq!(v["points"][0]["type"], 2);
                assert_eq!(v["points"][0]["points"][2]["x"], 12.0);
                assert_eq!(v["points"][0]["points"][2]["y"], 15.0);
                assert_eq!(v["texts"][1]["text"], "cereal_box 0.50");
                assert_eq!(v["circles"].as_array().unwrap().len(), 0);
                seen_ann += 1;
            }
            _ => {}
        }
    }
    assert_eq!((seen_dets, seen_ann), (3, 3));
}

#[test]
fn non_millimetre_units_are_converted_to_mm() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tum.mcap");
    // TUM counts: 0.2 mm each.
    let counts: Vec<u16> = vec![0, 5000, 5003, 65535, 12, 7];
    let mut w = BagWriter::create(&path).unwrap();
    w.write_depth("/tum/depth", 5, "f", 3, 2, 0.0002, &counts)
        .unwrap();
    w.finish().unwrap();
    let mut r = BagReader::open(&path, None).unwrap();
    let (meta, mm, unit) = r.next_depth().unwrap().unwrap();
    assert_eq!(meta.stamp_ns, 5);
    assert_eq!(unit, 0.001);
    assert_eq!(mm, vec![0, 1000, 1001, 13107, 2, 1]);
    assert_eq!(r.camera_info(), None);
}

#[test]
fn writer_rejects_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = BagWriter::create(&dir.path().join("bad.mcap")).unwrap();
    let e = w
        .write_depth("/d", 0, "f", 4, 4, 0.001, &[0; 15])
        .unwrap_err();
    assert!(e.to_string().contains("15 pixels for a 4x4 image"), "{e}");
    let e = w.write_depth("/d", 0, "f", 2, 2, 0.0, &[0; 4]).unwrap_err();
    assert!(e.to_string().contains("depth unit"), "{e}");
    let e = w
        .write_depth("/d", u64::MAX, "f", 2, 2, 0.001, &[0; 4])
        .unwrap_err();
    assert!(e.to_string().contains("int32 sec"), "{e}");
    w.write_depth("/d", 0, "f", 2, 2, 0.001, &[0; 4]).unwrap();
    let e = w
        .write_camera_info("/d", 0, "f", 2, 2, Intrinsics::TUM_FR1)
        .unwrap_err();
    assert!(
        e.to_string()
            .contains("already carries sensor_msgs/msg/Image"),
        "{e}"
    );
    w.finish().unwrap();
}
