//! The open graph: a stage swapped for another program (a Python stage, another build), a
//! Python source, and `[[node]]`s that read edges, publish services of their own and are
//! supervised by `up` like the stages.

mod common;

use common::*;
use depthflow_contract::FrameHeader;
use depthflow_preprocess::{PreprocessConfig, Preprocessor};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/python")
}

fn pipelines() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/pipelines")
}

/// python3 with the official iceoryx2 package and `modules`; false (the caller skips) when
/// they are missing.
fn python_ok(modules: &[&str]) -> bool {
    let what = format!("iceoryx2==0.10.0 and {modules:?}");
    python_with(&[&["iceoryx2"], modules].concat(), &what)
}

/// `up MANIFEST --until STAGE --source SPEC --out DIR --summary-json ...` to the end of a
/// finite source; returns the summary.
fn up_to_end(manifest: &Path, until: &str, spec: &str, out: &Path, tag: &str) -> serde_json::Value {
    let summary = out.with_extension("json");
    let prefix = unique_prefix(tag);
    run_ok(depthflow(&[
        "up",
        manifest.to_str().unwrap(),
        "--until",
        until,
        "--source",
        spec,
        "--prefix",
        &prefix,
        "--out",
        out.to_str().unwrap(),
        "--summary-json",
        summary.to_str().unwrap(),
    ]));
    assert!(
        services_with_prefix(&prefix).is_empty(),
        "services of {prefix} left behind"
    );
    read_json(&summary)
}

/// Every file of `a` is in `b` with the same bytes, and no other; returns the file count.
fn assert_same_files(a: &Path, b: &Path) -> usize {
    let names = |d: &Path| {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap_or_else(|e| panic!("{}: {e}", d.display()))
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    let (na, nb) = (names(a), names(b));
    assert_eq!(
        na,
        nb,
        "{} and {} hold other files",
        a.display(),
        b.display()
    );
    for n in &na {
        let (x, y) = (
            std::fs::read(a.join(n)).unwrap(),
            std::fs::read(b.join(n)).unwrap(),
        );
        assert!(
            x == y,
            "{n} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
    na.len()
}

fn counts(s: &serde_json::Value, name: &str) -> (u64, u64, u64, u64) {
    let st = stage(s, name);
    assert_eq!(st.len(), 1, "{name}: {s:#}");
    let v = |k: &str| st[0][k].as_u64().unwrap();
    (v("frames_in"), v("frames_out"), v("rejected"), v("dropped"))
}

/// The issue's must-show: deploy/pipelines/python-preprocess.toml (the default graph with
/// its preprocess stage swapped for examples/python/passthrough_preprocess.py) gives the
/// default graph's segments, byte for byte, on synthetic and (with the data) real frames.
#[test]
fn python_preprocess_stage_gives_the_default_graphs_segments() {
    if !python_ok(&[]) {
        return;
    }
    let mut specs = vec!["synthetic:1?frames=12".to_string()];
    if let Some(d) = depthflow_contract::data_dir() {
        let tum = d.join("tum-fr1-desk");
        if tum.exists() {
            specs.push(format!("tum:{}", tum.display()));
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    let swapped = pipelines().join("python-preprocess.toml");
    let default = pipelines().join("default.toml");
    for (i, spec) in specs.iter().enumerate() {
        let py = tmp.path().join(format!("py{i}"));
        let rs = tmp.path().join(format!("rs{i}"));
        let s_py = up_to_end(&swapped, "segment", spec, &py, "pyswap");
        let s_rs = up_to_end(&default, "segment", spec, &rs, "rsswap");
        let n = s_rs["frames"].as_u64().unwrap();
        assert!(n > 0, "{spec}: {s_rs:#}");
        assert_eq!(s_py["frames"], n, "{spec}: {s_py:#}");
        // The Python stage publishes the contract's stats: the launcher counts it as a stage.
        let pre = stage(&s_py, "preprocess");
        assert_ne!(pre[0]["pid"], stage(&s_py, "ingest")[0]["pid"]);
        assert_eq!(counts(&s_py, "preprocess"), (n, n, 0, 0), "{s_py:#}");
        assert_eq!(counts(&s_py, "segment"), (n, n, 0, 0), "{s_py:#}");
        let files = assert_same_files(&rs, &py);
        assert_eq!(
            files as u64,
            3 * n,
            "labels, labels in colour and segments per frame"
        );
        println!("{spec}: {n} frames, {files} files identical (Python preprocess vs Rust)");
    }
}

/// The Python stage validates what it reads, as a Rust stage does: a sample whose payload
/// does not match its header is counted as rejected, and the frames around it go through.
#[test]
fn python_stage_rejects_a_malformed_sample_and_goes_on() {
    use depthflow_contract::StageId;
    if !python_ok(&[]) {
        return;
    }
    let prefix = unique_prefix("pybad");
    let mut child = std::process::Command::new("python3")
        .arg(examples().join("passthrough_preprocess.py"))
        .args(["--prefix", &prefix, "--stats-interval-ms", "100"])
        .spawn()
        .unwrap();
    let run = stage::malformed_sample_run(&mut child, &prefix);
    for (h, depth) in &run.passed {
        assert_eq!(depth, &stage::ramp(64), "depth passes through unchanged");
        assert_eq!(h.hops().len(), 2, "the source's hop and the Python stage's");
        assert_eq!(h.hops()[1].stage, StageId::Preprocess as u16);
    }
    let seqs: Vec<u64> = run.passed.iter().map(|(h, _)| h.sequence).collect();
    assert_eq!(
        seqs,
        [0, 2],
        "the good frames around the bad one get through"
    );
    assert!(run.exit.success(), "Python stage exit {}", run.exit);
    assert_eq!(
        run.stats,
        Some((3, 2, 1, child.id())),
        "1 rejected, 2 processed, by the Python stage"
    );
}

/// examples/python/publish_depth.py in place of ingest feeds the Rust stages: every frame
/// arrives, and preprocess's output equals the library's on the same files.
#[test]
fn python_publisher_feeds_the_graph_in_place_of_ingest() {
    if !python_ok(&["numpy", "PIL"]) {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    generated_frames(&frames, 10);
    let manifest = tmp.path().join("pyingest.toml");
    std::fs::write(
        &manifest,
        format!(
            "[pipeline]\nqos = \"lossless\"\n[[stage]]\nname = \"ingest\"\ncommand = [\"python3\", \"{}\"]\n[[stage]]\nname = \"preprocess\"\n",
            examples().join("publish_depth.py").display()
        ),
    )
    .unwrap();
    let spec = format!("images:{}", frames.display());
    let out = tmp.path().join("out");
    let s = up_to_end(&manifest, "preprocess", &spec, &out, "pyingest");
    assert_eq!(s["frames"], 10, "{s:#}");
    assert_eq!(counts(&s, "ingest"), (0, 10, 0, 0), "{s:#}");
    assert_eq!(counts(&s, "preprocess"), (10, 10, 0, 0), "{s:#}");
    // The same frames read by the Rust reader and run through the library.
    let mut source = depthflow_ingest::open(&spec, &Default::default()).unwrap();
    let mut pre = Preprocessor::new(PreprocessConfig::default());
    let mut checked = 0;
    while let Some(frame) = source.next_frame() {
        let frame = frame.unwrap();
        let h = frame.header;
        let mut expected = vec![0u16; h.pixel_count()];
        pre.process(h.width, h.height, &frame.depth, &mut expected)
            .unwrap();
        let path = out.join(format!("{}_clean.png", h.stem()));
        let img = image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .into_luma16();
        assert!(img.as_raw() == &expected, "{}", path.display());
        checked += 1;
    }
    assert_eq!(checked, 10);
}

/// A stage can be swapped for another build of a stage program: it gets the stage arguments
/// through `{stage_args}`.
#[test]
fn stage_swapped_for_another_program_gets_the_stage_arguments() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    generated_frames_sized(&frames, 6, 160, 120);
    let copy = tmp.path().join("my-preprocess");
    std::fs::copy(program("depthflow-preprocess"), &copy).unwrap();
    let manifest = tmp.path().join("swap.toml");
    std::fs::write(
        &manifest,
        format!(
            "[pipeline]\nqos = \"lossless\"\n[[stage]]\nname = \"ingest\"\n[[stage]]\nname = \"preprocess\"\ncommand = [\"{}\", \"--stage-args\", \"{{stage_args}}\"]\n",
            copy.display()
        ),
    )
    .unwrap();
    let spec = format!("images:{}", frames.display());
    let s = up_to_end(
        &manifest,
        "preprocess",
        &spec,
        &tmp.path().join("out"),
        "swapbuild",
    );
    assert_eq!(counts(&s, "preprocess"), (6, 6, 0, 0), "{s:#}");
}

/// One sample of the depth monitor's service: (sequence, values).
fn monitor_samples(
    sub: &iceoryx2::port::subscriber::Subscriber<
        iceoryx2::prelude::ipc::Service,
        [f64],
        FrameHeader,
    >,
    out: &mut Vec<(u64, Vec<f64>)>,
) {
    while let Ok(Some(s)) = sub.receive() {
        out.push((s.user_header().sequence, s.payload().to_vec()));
    }
}

/// A Python `[[node]]` (examples/python/depth_monitor.py) reads clean_depth and publishes a
/// service of its own: its values are right for every frame it published; killed, it is
/// restarted and goes on; the summary lists it with its restarts and counters; at the end
/// it is stopped and nothing of the graph is left.
#[test]
// The launcher is waited for in the reading loop (or killed and waited for after it).
#[allow(clippy::zombie_processes)]
fn node_reads_an_edge_publishes_its_own_service_and_is_supervised() {
    use iceoryx2::prelude::*;
    if !python_ok(&["numpy"]) {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let manifest = tmp.path().join("node.toml");
    std::fs::write(
        &manifest,
        format!(
            r#"[pipeline]
qos = "lossless"
[restart]
backoff_ms = 100
[[stage]]
name = "ingest"
[[stage]]
name = "preprocess"
[stage.config]
hole_fill = "none"
cutoff = 1.0
[[node]]
name = "depth-monitor"
command = ["python3", "{}"]
reads = ["clean_depth"]
publishes = ["depth_stats"]
[node.config]
edge = "clean_depth"
"#,
            examples().join("depth_monitor.py").display()
        ),
    )
    .unwrap();
    let spec = "synthetic:4?frames=200";
    let prefix = unique_prefix("node");
    let summary = tmp.path().join("s.json");
    let mut up = depthflow(&[
        "up",
        manifest.to_str().unwrap(),
        "--source",
        spec,
        "--frames",
        "60",
        "--rate",
        "10",
        "--prefix",
        &prefix,
        "--summary-json",
        summary.to_str().unwrap(),
    ])
    .spawn()
    .unwrap();
    // The node's service exists before the start gate opens (ready = "services").
    let service = format!("{prefix}/depth_stats");
    let start = Instant::now();
    while !services_with_prefix(&prefix).contains(&service)
        && start.elapsed() < Duration::from_secs(30)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name: ServiceName = service.as_str().try_into().unwrap();
    let sub = node
        .service_builder(&name)
        .publish_subscribe::<[f64]>()
        .user_header::<FrameHeader>()
        .open()
        .expect("the node's service")
        .subscriber_builder()
        .create()
        .unwrap();
    let mut got = vec![];
    let start = Instant::now();
    while got.len() < 10 && start.elapsed() < Duration::from_secs(30) {
        monitor_samples(&sub, &mut got);
        std::thread::sleep(Duration::from_millis(20));
    }
    let victim = children_named(up.id(), "python3")
        .first()
        .copied()
        .expect("the node runs");
    // SAFETY: signalling a process of our own test.
    unsafe { libc::kill(victim as i32, libc::SIGKILL) };
    let before = got.len();
    let start = Instant::now();
    let mut status = None;
    while status.is_none() && start.elapsed() < Duration::from_secs(60) {
        monitor_samples(&sub, &mut got);
        status = wait_timeout(&mut up, Duration::from_millis(20));
    }
    if status.is_none() {
        let _ = up.kill();
        status = up.wait().ok();
    }
    let status = status.expect("up ran");
    assert!(status.success(), "depthflow up exit {status}");
    monitor_samples(&sub, &mut got);
    assert!(
        got.len() > before + 5,
        "the restarted node published again ({before} before the kill, {} in all)",
        got.len()
    );
    // Each sample's values from the frame it names (preprocess passes depth through).
    let mut frames = std::collections::BTreeMap::new();
    let mut source = depthflow_ingest::open(spec, &Default::default()).unwrap();
    let mut seq = 0u64;
    while let Some(f) = source.next_frame() {
        frames.insert(seq, f.unwrap());
        seq += 1;
    }
    for (seq, v) in &got {
        let f = &frames[seq];
        let unit = f.header.depth_unit_m;
        let valid: Vec<f64> = f
            .depth
            .iter()
            .filter(|&&d| d > 0)
            .map(|&d| d as f64 * unit)
            .collect();
        let mean = valid.iter().sum::<f64>() / valid.len() as f64;
        let min = valid.iter().copied().fold(f64::INFINITY, f64::min);
        let max = valid.iter().copied().fold(0.0, f64::max);
        assert_eq!(v.len(), 4);
        assert_eq!(
            v[0],
            valid.len() as f64 / f.depth.len() as f64,
            "frame {seq}"
        );
        assert_eq!((v[1], v[2]), (min, max), "frame {seq}");
        assert!(
            (v[3] - mean).abs() < 1e-9 * mean,
            "frame {seq}: {} vs {mean}",
            v[3]
        );
    }
    let s = read_json(&summary);
    assert_eq!(s["frames"], 60, "{s:#}");
    let nodes = s["nodes"].as_array().expect("nodes in the summary");
    assert_eq!(nodes.len(), 1, "{s:#}");
    assert_eq!(nodes[0]["name"], "depth-monitor");
    assert_eq!(nodes[0]["restarts"], 1, "{s:#}");
    assert_ne!(nodes[0]["pid"], victim, "{s:#}");
    assert!(
        nodes[0]["stats"]["frames_out"].as_u64().unwrap() > 0,
        "{s:#}"
    );
    assert!(
        stage(&s, "depth-monitor").is_empty(),
        "a node is not a stage: {s:#}"
    );
    drop(sub);
    let left = services_with_prefix(&prefix);
    assert!(left.is_empty(), "services left behind: {left:?}");
    println!(
        "{} samples of the node's service checked, {before} before its kill; summary node entry: {}",
        got.len(),
        nodes[0]
    );
}

/// A node that finishes (exit 0) and an optional one that fails and is given up on leave
/// the graph running; the summary says what became of each.
#[test]
fn finished_and_given_up_nodes_leave_the_graph_running() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = tmp.path().join("nodes.toml");
    std::fs::write(
        &manifest,
        r#"[pipeline]
qos = "lossless"
[restart]
backoff_ms = 50
max_restarts = 2
[[stage]]
name = "ingest"
[[stage]]
name = "preprocess"
[[node]]
name = "one-shot"
command = ["sh", "-c", "sleep 1"]
[[node]]
name = "flaky"
command = ["sh", "-c", "sleep 1; exit 3"]
required = false
[[node]]
name = "prefix-echo"
command = ["sh", "-c", "test \"$DEPTHFLOW_PREFIX\" = \"{prefix}\" && test -n \"$DEPTHFLOW_STAGE_ARGS\" && sleep 30"]
restart = "never"
"#,
    )
    .unwrap();
    let summary = tmp.path().join("s.json");
    let prefix = unique_prefix("nodes");
    run_ok(depthflow(&[
        "up",
        manifest.to_str().unwrap(),
        "--source",
        "synthetic:2?frames=200",
        "--frames",
        "50",
        "--rate",
        "10",
        "--prefix",
        &prefix,
        "--summary-json",
        summary.to_str().unwrap(),
    ]));
    let s = read_json(&summary);
    assert_eq!(s["frames"], 50, "{s:#}");
    let node = |n: &str| {
        s["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["name"] == n)
            .unwrap_or_else(|| panic!("{n}: {s:#}"))
            .clone()
    };
    assert!(
        node("one-shot")["ended"]
            .as_str()
            .unwrap()
            .starts_with("finished"),
        "{s:#}"
    );
    assert_eq!(node("one-shot")["restarts"], 0);
    let flaky = node("flaky");
    assert_eq!(flaky["restarts"], 2, "{s:#}");
    assert!(
        flaky["ended"].as_str().unwrap().contains("gives up"),
        "{s:#}"
    );
    // Still running at the end (so its environment checks passed), stopped by the launcher.
    assert!(node("prefix-echo").get("ended").is_none(), "{s:#}");
}

/// A required node that keeps failing stops the graph with an error naming it.
#[test]
fn required_node_given_up_on_stops_the_graph() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = tmp.path().join("fail.toml");
    std::fs::write(
        &manifest,
        "[pipeline]\n[restart]\nbackoff_ms = 50\nmax_restarts = 1\n[[stage]]\nname = \"ingest\"\n[[node]]\nname = \"bad\"\ncommand = [\"sh\", \"-c\", \"sleep 1; exit 4\"]\n",
    )
    .unwrap();
    let prefix = unique_prefix("reqnode");
    let out = depthflow(&[
        "up",
        manifest.to_str().unwrap(),
        "--source",
        "synthetic:2",
        "--loop",
        "--rate",
        "10",
        "--prefix",
        &prefix,
    ])
    .output()
    .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("node bad exited") && err.contains("gives up"),
        "{err}"
    );
    assert!(services_with_prefix(&prefix).is_empty());
}
