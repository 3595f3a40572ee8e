#![cfg(feature = "foxglove")]
//! `depthflow up --foxglove ADDR`: a Foxglove WebSocket client (a small Python script speaking
//! the protocol the Foxglove app speaks) receives the advertised channels, a depth image, the
//! label image in colour, the detections as image annotations and a frame's latency per stage.

mod common;

use common::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

#[test]
fn foxglove_client_sees_depth_labels_annotations_and_latency() {
    let has_client = Command::new("python3")
        .args(["-c", "import websocket"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        has_client,
        "python3 cannot import websocket: run deploy/install-deps.sh (websocket-client)"
    );
    program("depthflow-foxglove");
    let tmp = tempfile::tempdir().unwrap();
    let model = small_model(tmp.path());
    let prefix = unique_prefix("foxglove");
    let addr = format!("127.0.0.1:{}", free_port());
    let mut graph = depthflow(&[
        "up",
        "--source",
        "synthetic:3?frames=300",
        "--rate",
        "10",
        "--model",
        model.to_str().unwrap(),
        "--prefix",
        &prefix,
        "--foxglove",
        &addr,
    ])
    .stdout(Stdio::null())
    .spawn()
    .unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/foxglove_client.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(format!("ws://{addr}"))
        .args(["--timeout", "90"])
        .output()
        .unwrap();
    // SAFETY: kill(2) on the launcher we started; it stops its stages and nodes.
    unsafe { libc::kill(graph.id() as i32, libc::SIGTERM) };
    let status = wait_timeout(&mut graph, Duration::from_secs(30));
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}");
    assert!(
        out.status.success(),
        "client: {}\n{text}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(status.is_some_and(|s| s.success()), "graph: {status:?}");
    let r: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(r["subprotocol"], "foxglove.sdk.v1");
    let ch = &r["channels"];
    assert_eq!(ch["/depthflow/depth"]["schemaName"], "foxglove.RawImage");
    assert_eq!(ch["/depthflow/labels"]["schemaName"], "foxglove.RawImage");
    assert_eq!(
        ch["/depthflow/depth/annotations"]["schemaName"],
        "foxglove.ImageAnnotations"
    );
    assert_eq!(ch["/depthflow/latency"]["encoding"], "json");
    assert_eq!(ch["/depthflow/stats"]["encoding"], "json");
    let m = &r["messages"];
    let depth = &m["/depthflow/depth"];
    assert_eq!(
        (&depth["width"], &depth["height"], &depth["encoding"]),
        (&640.into(), &480.into(), &"16UC1".into())
    );
    assert_eq!(depth["data_len"], 640 * 480 * 2);
    assert!(depth["nonzero"].as_u64().unwrap() > 100, "{depth}");
    let labels = &m["/depthflow/labels"];
    assert_eq!(labels["encoding"], "rgb8");
    assert_eq!(labels["data_len"], 640 * 480 * 3);
    let ann = &m["/depthflow/depth/annotations"];
    let boxes = ann["boxes"].as_array().unwrap();
    assert!(!boxes.is_empty() && boxes.iter().all(|b| b == 4), "{ann}");
    assert_eq!(ann["texts"].as_array().unwrap().len(), boxes.len());
    let lat = &m["/depthflow/latency"];
    for s in pipeline_stages() {
        assert!(lat["stages"][s]["proc_ms"].as_f64().is_some(), "{s}: {lat}");
    }
    assert!(lat["end_to_end_ms"].as_f64().unwrap() > 0.0, "{lat}");
}
