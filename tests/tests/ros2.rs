#![cfg(feature = "ros2")]
//! depthflow as a ROS 2 citizen, checked against an independent DDS: Eclipse Cyclone DDS (the
//! DDS under `rmw_cyclonedds_cpp`) from Python, with the ROS 2 message types declared in its
//! IDL (`examples/python/ros2_msgs.py`). A Cyclone publisher plays depth frames into a
//! `ros2:` source, the whole graph runs with the ROS 2 bridge, and a Cyclone subscriber takes
//! the bridge's detections, depth and camera info.
//!
//! Everything runs inside a network namespace the test creates, with only its loopback
//! interface (multicast turned on there): DDS discovery multicasts, and no packet may leave
//! for another address. Needs root (`ip netns`) and python3 with `cyclonedds`
//! (`deploy/install-deps.sh`); without them the test says why and skips, except under CI,
//! where it fails.

mod common;

use common::*;
use depthflow_contract::PixelBox;
use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Frames played into the graph.
const FRAMES: usize = 12;

fn skip_or_fail(reason: &str) {
    if std::env::var_os("CI").is_some() {
        panic!("the ROS 2 interop test cannot run: {reason}");
    }
    println!("skipped: {reason}");
}

/// A network namespace with its own loopback, deleted on drop.
struct Netns {
    name: String,
}

impl Netns {
    fn create(tag: &str) -> Result<Netns, String> {
        let name = format!("df{tag}{}", std::process::id());
        let ip = |args: &[&str]| {
            Command::new("ip")
                .args(args)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .output()
                .map_err(|e| format!("ip: {e}"))
                .and_then(|o| {
                    o.status.success().then_some(()).ok_or_else(|| {
                        format!(
                            "ip {}: {}",
                            args.join(" "),
                            String::from_utf8_lossy(&o.stderr)
                        )
                    })
                })
        };
        ip(&["netns", "add", &name])?;
        let ns = Netns { name };
        for args in [
            &["link", "set", "lo", "up"][..],
            &["link", "set", "lo", "multicast", "on"],
            // Multicast goes out of lo: the namespace has no other interface.
            &["route", "add", "224.0.0.0/4", "dev", "lo"],
        ] {
            let mut full = vec!["netns", "exec", &ns.name, "ip"];
            full.extend_from_slice(args);
            ip(&full)?;
        }
        Ok(ns)
    }

    fn command(&self, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.name]).arg(program);
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip")
            .args(["netns", "del", &self.name])
            .status();
    }
}

/// A child that is killed (and reaped) if the test ends before it does.
struct Guard(Option<Child>);

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The frames of `spec` as the peer plays them: raw little-endian millimetres plus
/// `frames.json`; returns their stems in order.
fn write_frames(spec: &str, dir: &Path) -> Vec<String> {
    std::fs::create_dir_all(dir).unwrap();
    let mut source = depthflow_ingest::open(spec, &Default::default()).unwrap();
    let mut meta = vec![];
    let mut stems = vec![];
    while let Some(f) = source.next_frame() {
        let f = f.unwrap();
        let h = f.header;
        assert_eq!(h.depth_unit_m, 0.001, "the peer plays millimetres");
        let file = format!("{:04}.bin", stems.len());
        let bytes: Vec<u8> = f.depth.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(dir.join(&file), bytes).unwrap();
        meta.push(serde_json::json!({
            "file": file, "width": h.width, "height": h.height,
            "fx": h.fx, "fy": h.fy, "cx": h.cx, "cy": h.cy,
        }));
        stems.push(h.stem());
    }
    std::fs::write(dir.join("frames.json"), Value::Array(meta).to_string()).unwrap();
    stems
}

/// Class, score, pixel box, centroid and extent of a detection.
type Det = (String, f32, PixelBox, [f32; 3], [f32; 3]);

/// The detections of a `<stem>_detections.json`.
fn file_detections(path: &Path) -> Vec<Det> {
    let v = read_json(path);
    v["detections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            let b: Vec<u32> = serde_json::from_value(d["bbox"].clone()).unwrap();
            let f3 = |k: &str| -> [f32; 3] { serde_json::from_value(d[k].clone()).unwrap() };
            (
                d["class"].as_str().unwrap().to_string(),
                d["score"].as_f64().unwrap() as f32,
                PixelBox {
                    x0: b[0],
                    y0: b[1],
                    x1: b[2],
                    y1: b[3],
                },
                f3("centroid"),
                f3("extent"),
            )
        })
        .collect()
}

/// The values as `f32`: what travels as `float64` is the `f32` of the contract, widened, and
/// serde_json's default float parsing may miss the last bit of a `f64` (never of an `f32`).
fn f32s(v: &Value) -> Vec<f32> {
    f64s(v).into_iter().map(|x| x as f32).collect()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn cyclone_dds_plays_frames_in_and_receives_detections_and_depth() {
    let has_cyclone = Command::new("python3")
        .args(["-c", "import cyclonedds.idl"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !has_cyclone {
        return skip_or_fail(
            "python3 with the cyclonedds package not found (deploy/install-deps.sh)",
        );
    }
    let ns = match Netns::create("r2") {
        Ok(ns) => ns,
        Err(e) => return skip_or_fail(&format!("no network namespace ({e}); needs root")),
    };
    let tmp = tempfile::tempdir().unwrap();
    let spec = format!("synthetic:31?frames={FRAMES}");
    let stems = write_frames(&spec, &tmp.path().join("frames"));
    let model = small_model(tmp.path());

    // The graph's own detections for the same frames, offline.
    let reference = tmp.path().join("reference");
    run_ok(depthflow(&[
        "process",
        "--source",
        &spec,
        "--out",
        reference.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
    ]));

    let cyclone = tmp.path().join("cyclone.xml");
    std::fs::write(
        &cyclone,
        "<CycloneDDS><Domain id=\"any\"><General><Interfaces>\
         <NetworkInterface name=\"lo\" multicast=\"true\"/></Interfaces>\
         <AllowMulticast>true</AllowMulticast></General></Domain></CycloneDDS>",
    )
    .unwrap();
    let domain = (std::process::id() % 200 + 1).to_string();
    let live = tmp.path().join("live");
    let summary = tmp.path().join("summary.json");
    let prefix = unique_prefix("ros2");
    let mut up = ns.command(&program("depthflow"));
    up.args([
        "up",
        "--source",
        "ros2:/camera/depth/image_raw?qos=reliable&depth=all",
        "--ros2",
        "--prefix",
        &prefix,
        "--model",
        model.to_str().unwrap(),
        "--out",
        live.to_str().unwrap(),
        "--summary-json",
        summary.to_str().unwrap(),
    ])
    .env("ROS_DOMAIN_ID", &domain)
    .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    .env("DEPTHFLOW_LOG", "warn")
    .stdout(std::fs::File::create(tmp.path().join("up.out")).unwrap())
    .stderr(std::fs::File::create(tmp.path().join("up.err")).unwrap());
    let mut up = Guard(Some(up.spawn().unwrap()));

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/python/ros2_peer.py");
    let peer = ns
        .command(Path::new("python3"))
        .arg(&script)
        .args(["--publish", tmp.path().join("frames").to_str().unwrap()])
        .args(["--expect", &FRAMES.to_string(), "--encoding", "mixed"])
        .args(["--rate", "4", "--timeout", "240"])
        .env("ROS_DOMAIN_ID", &domain)
        .env("CYCLONEDDS_URI", format!("file://{}", cyclone.display()))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&peer.stdout).to_string();

    // Ctrl-C drains the graph: the source ends its stream, the frames in flight run through.
    let child = up.0.as_mut().unwrap();
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = wait_timeout(child, Duration::from_secs(60));
    let read = |f: &str| std::fs::read_to_string(tmp.path().join(f)).unwrap_or_default();
    let log = format!(
        "peer: {}\n{text}\n{}\nup: {status:?}\n{}\n{}",
        peer.status,
        String::from_utf8_lossy(&peer.stderr),
        read("up.out"),
        read("up.err")
    );
    assert!(peer.status.success(), "{log}");
    assert!(status.is_some_and(|s| s.success()), "{log}");

    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    let of = |kind: &str| -> Vec<&Value> { lines.iter().filter(|l| l["kind"] == kind).collect() };
    let published: Vec<&Value> = of("published");
    assert_eq!(published.len(), FRAMES, "{log}");
    let stamps: Vec<&Value> = published.iter().map(|p| &p["stamp"]).collect();

    // Every frame processed: N through the graph, N of each detections message.
    let s = read_json(&summary);
    assert_eq!(s["frames"], FRAMES, "{s:#}");
    let ingest = stage(&s, "ingest");
    assert_eq!(ingest[0]["frames_out"], FRAMES, "{s:#}");
    assert_eq!(ingest[0]["rejected"], 0, "{s:#}");
    let bridge = stage(&s, "ros2");
    assert_eq!(bridge.len(), 1, "the bridge node is in the summary: {s:#}");
    assert_eq!(bridge[0]["frames_in"], FRAMES, "{s:#}");
    assert_eq!(bridge[0]["frames_out"], FRAMES, "{s:#}");
    assert_eq!(bridge[0]["rejected"], 0, "{s:#}");

    let d3 = of("detections");
    let d2 = of("detections_2d");
    assert_eq!(d3.len(), FRAMES, "{log}");
    assert_eq!(d2.len(), FRAMES, "{log}");
    let mut objects = 0;
    let mut named = 0;
    for (i, stem) in stems.iter().enumerate() {
        // Stamped with the frame's capture time: the stamp the peer's image carried.
        assert_eq!(&d3[i]["stamp"], stamps[i], "frame {i}");
        assert_eq!(&d2[i]["stamp"], stamps[i], "frame {i}");
        assert_eq!(d3[i]["frame_id"], "camera_depth_optical_frame");
        let offline = file_detections(&reference.join(format!("{stem}_detections.json")));
        let live_file = live.join(format!("image_raw_{i:06}_detections.json"));
        assert_eq!(
            file_detections(&live_file),
            offline,
            "frame {i}: the live graph fed through ros2: differs from `process`"
        );
        let a3 = d3[i]["detections"].as_array().unwrap();
        let a2 = d2[i]["detections"].as_array().unwrap();
        assert_eq!(a3.len(), offline.len(), "frame {i}");
        assert_eq!(a2.len(), offline.len(), "frame {i}");
        for ((m3, m2), (class, score, bbox, centroid, extent)) in a3.iter().zip(a2).zip(&offline) {
            for m in [m3, m2] {
                let r = &m["results"].as_array().unwrap()[0];
                assert_eq!(r["class_id"].as_str().unwrap(), class, "frame {i}");
                assert_eq!(r["score"].as_f64().unwrap() as f32, *score, "frame {i}");
                assert_eq!(f32s(&r["position"]), centroid.to_vec(), "frame {i}");
                assert_eq!(m["stamp"], *stamps[i]);
                assert_eq!(m["id"], "");
            }
            assert_eq!(f32s(&m3["center"]), centroid.to_vec(), "frame {i}");
            assert_eq!(f32s(&m3["size"]), extent.to_vec(), "frame {i}");
            assert_eq!(f64s(&m3["orientation"]), vec![0.0, 0.0, 0.0, 1.0]);
            let (c, sz) = (f64s(&m2["center"]), f64s(&m2["size"]));
            let back = depthflow_ros2::convert::pixel_box(&depthflow_ros2::msgs::BoundingBox2D {
                center: depthflow_ros2::msgs::Pose2D {
                    position: depthflow_ros2::msgs::Point2D { x: c[0], y: c[1] },
                    theta: m2["theta"].as_f64().unwrap(),
                },
                size_x: sz[0],
                size_y: sz[1],
            });
            assert_eq!(back, Some(*bbox), "frame {i}");
            objects += 1;
            named += (class != "unknown") as usize;
        }
    }
    assert!(
        objects >= FRAMES && named > 0,
        "a test worth its name has objects: {objects} detections, {named} named"
    );

    // Depth: the cleaned depth (the default graph passes depth through), pixel for pixel what
    // the peer sent, whichever encoding it sent; camera info with the frame's intrinsics.
    let depth = of("depth");
    assert!(!depth.is_empty(), "{log}");
    for d in &depth {
        assert_eq!(d["matches"], true, "{d}");
        assert_eq!(d["encoding"], "16UC1");
        assert_eq!(d["step"], 2 * d["width"].as_u64().unwrap());
        assert!(stamps.contains(&&d["stamp"]));
    }
    let infos = of("camera_info");
    assert!(!infos.is_empty(), "{log}");
    let meta = read_json(&tmp.path().join("frames/frames.json"));
    for ci in &infos {
        let i = stamps.iter().position(|s| **s == ci["stamp"]).unwrap();
        let f = &meta[i];
        let k = f64s(&ci["k"]);
        assert_eq!(
            (k[0], k[4], k[2], k[5]),
            (
                f["fx"].as_f64().unwrap(),
                f["fy"].as_f64().unwrap(),
                f["cx"].as_f64().unwrap(),
                f["cy"].as_f64().unwrap()
            )
        );
        assert_eq!(ci["width"], f["width"]);
    }
    println!(
        "{FRAMES} frames through ros2: (16UC1 and 32FC1), {objects} detections ({named} \
         named) equal to `process`; {} depth images and {} camera infos received",
        depth.len(),
        infos.len()
    );
}

/// A `ros2:` spec that cannot work is an error naming the reason, before any DDS traffic.
#[test]
fn ros2_source_specs_are_checked() {
    for (spec, reason) in [
        ("ros2:camera/depth/image_raw", "absolute"),
        ("ros2:/camera//image_raw", "absolute"),
        ("ros2:/camera/depth/image_raw?qos=fast", "best_effort"),
        ("ros2:/camera/depth/image_raw?depth=0", "depth"),
        (
            "ros2:/camera/depth/image_raw?info=none&fx=500",
            "fx, fy, cx and cy",
        ),
        ("ros2:/camera/depth/image_raw?topic=/x", "unknown option"),
        ("ros2:/camera/depth/image_raw?fx=abc", "fx=abc"),
    ] {
        let e = depthflow_ingest::open(spec, &Default::default())
            .err()
            .unwrap_or_else(|| panic!("{spec} opened"))
            .to_string();
        assert!(e.contains(reason), "{spec}: {e}");
    }
}
