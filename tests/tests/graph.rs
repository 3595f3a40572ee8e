//! ingest + preprocess as separate processes over iceoryx2: counts, bit-exact outputs,
//! replicas, bad samples, SIGTERM, Ctrl-C drain, SIGKILL and restart.

mod common;

use common::*;
use depthflow_contract::{Edge, FrameHeader, Qos};
use depthflow_preprocess::{PreprocessConfig, Preprocessor};
use std::path::Path;
use std::time::{Duration, Instant};

/// Every `<stem>_clean.png` in `out` equals the preprocess library's output for that frame
/// (the paper's preprocessing, as [`preprocess_manifest`] configures it).
fn assert_bit_exact(spec: &str, out: &Path) -> usize {
    let mut source = depthflow_ingest::open(spec, &Default::default()).expect("open source");
    let mut pre = Preprocessor::new(PreprocessConfig::paper());
    let mut checked = 0;
    while let Some(frame) = source.next_frame() {
        let frame = frame.expect("frame");
        let h = frame.header;
        let mut expected = vec![0u16; h.pixel_count()];
        pre.process(h.width, h.height, &frame.depth, &mut expected)
            .expect("preprocess");
        let path = out.join(format!("{}_clean.png", h.stem()));
        let img = image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .into_luma16();
        assert_eq!((img.width(), img.height()), (h.width, h.height));
        assert!(
            img.as_raw() == &expected,
            "{}: live output differs from the library's",
            path.display()
        );
        checked += 1;
    }
    checked
}

fn check_counts(summary: &serde_json::Value, n: u64) {
    assert_eq!(summary["frames"], n, "{summary:#}");
    let ingest = stage(summary, "ingest");
    let pre = stage(summary, "preprocess");
    assert_eq!(ingest.len(), 1);
    assert_eq!(ingest[0]["frames_out"], n);
    let out: u64 = pre.iter().map(|s| s["frames_out"].as_u64().unwrap()).sum();
    let inn: u64 = pre.iter().map(|s| s["frames_in"].as_u64().unwrap()).sum();
    assert_eq!(out, n, "{summary:#}");
    assert_eq!(inn, n, "{summary:#}");
    for p in &pre {
        assert_ne!(
            p["pid"], ingest[0]["pid"],
            "stages must be separate processes"
        );
        assert_eq!(p["rejected"], 0);
        assert_eq!(p["dropped"], 0);
    }
    assert!(summary["end_to_end_ms"]["p99"].as_f64().unwrap() > 0.0);
}

#[test]
fn generated_frames_flow_lossless_and_bit_exact() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    generated_frames(&frames, 12);
    let spec = format!("images:{}", frames.display());
    assert_eq!(flow_lossless(tmp.path(), &spec, "gen", &[], 12), 12);
}

#[test]
fn real_tum_frames_flow_lossless_and_bit_exact() {
    let Some(dir) = depthflow_contract::data_or_skip("tum-fr1-desk") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let spec = format!("tum:{}", dir.display());
    let extra = ["--loop", "--frames", "10"];
    assert_eq!(flow_lossless(tmp.path(), &spec, "tum", &extra, 10), 2);
}

#[test]
fn two_preprocess_replicas_share_the_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    generated_frames(&frames, 20);
    let spec = format!("images:{}", frames.display());
    let (out, s) = up_preprocess(tmp.path(), &spec, "rep", 2, &[]);
    check_counts(&s, 20);
    let pre = stage(&s, "preprocess");
    assert_eq!(pre.len(), 2, "{s:#}");
    for p in &pre {
        assert_eq!(
            p["frames_out"], 10,
            "sequence modulo 2 splits 20 frames evenly: {s:#}"
        );
    }
    assert_ne!(pre[0]["pid"], pre[1]["pid"]);
    assert_eq!(assert_bit_exact(&spec, &out), 20);
}

/// `depthflow up MANIFEST --source SPEC --prefix P --out DIR/out --summary-json DIR/s.json
/// EXTRA...` with `replicas` preprocess processes; returns (out dir, summary).
fn up_preprocess(
    dir: &Path,
    spec: &str,
    tag: &str,
    replicas: u16,
    extra: &[&str],
) -> (std::path::PathBuf, serde_json::Value) {
    let out = dir.join("out");
    let summary = dir.join("s.json");
    let manifest = preprocess_manifest(dir, replicas);
    let prefix = unique_prefix(tag);
    let mut args = vec![
        "up",
        manifest.to_str().unwrap(),
        "--source",
        spec,
        "--prefix",
        &prefix,
        "--out",
        out.to_str().unwrap(),
        "--summary-json",
        summary.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    run_ok(depthflow(&args));
    let s = read_json(&summary);
    (out, s)
}

/// ingest + one preprocess, lossless, to the end of `spec` (`EXTRA` added): `frames` frames
/// counted through both stages; returns how many output files [`assert_bit_exact`] checked.
fn flow_lossless(dir: &Path, spec: &str, tag: &str, extra: &[&str], frames: u64) -> usize {
    let mut args = vec!["--until", "preprocess", "--qos", "lossless"];
    args.extend_from_slice(extra);
    let (out, s) = up_preprocess(dir, spec, tag, 1, &args);
    check_counts(&s, frames);
    assert_bit_exact(spec, &out)
}

#[test]
fn malformed_sample_is_rejected_counted_and_the_stream_goes_on() {
    let prefix = unique_prefix("bad");
    let mut child = std::process::Command::new(program("depthflow-preprocess"))
        .args(["--prefix", &prefix, "--stats-interval-ms", "100"])
        .env("DEPTHFLOW_LOG", "error")
        .spawn()
        .unwrap();
    let run = stage::malformed_sample_run(&mut child, &prefix);
    let seqs: Vec<u64> = run.passed.iter().map(|(h, _)| h.sequence).collect();
    assert_eq!(
        seqs,
        [0, 2],
        "the good frames around the bad one get through"
    );
    assert!(run.exit.success(), "preprocess exit {}", run.exit);
    let (frames_in, frames_out, rejected, pid) = run.stats.expect("preprocess stats");
    assert_eq!(
        (frames_in, frames_out, rejected),
        (3, 2, 1),
        "1 rejected, 2 processed"
    );
    assert_eq!(pid, child.id());
}

/// A stage blocked on a full lossless queue (its consumer reads nothing) that gets SIGTERM
/// exits 0. Before, the signal interrupted iceoryx2's sleep inside the blocked send, which
/// reported `InternalError`: the stage exited 1 with `send on clean_depth: InternalError`
/// and `up` called the stop unclean (after kills, when queues are full, two stops in three).
#[test]
fn sigterm_while_blocked_on_a_full_queue_exits_cleanly() {
    use depthflow_runtime::{Tap, mono_ns};
    use stage::{test_source, tiny_frame, wait_for_preprocess};
    for round in 0..3 {
        let prefix = unique_prefix(&format!("blocked{round}"));
        let mut child = std::process::Command::new(program("depthflow-preprocess"))
            .args(["--prefix", &prefix, "--stats-interval-ms", "100"])
            .args(["--config", "hole_fill = \"none\"\ncutoff = 1.0"])
            .env("DEPTHFLOW_LOG", "error")
            .spawn()
            .unwrap();
        let (mut src, out) = test_source(&prefix);
        let node = depthflow_runtime::tool_node(&format!("test-blocked-{round}"), None).unwrap();
        // a consumer that never reads: preprocess's queue to it fills, then it blocks
        let _tap =
            Tap::<u16, FrameHeader>::open(&node, &prefix, Edge::CleanDepth, Qos::Lossless, 8)
                .unwrap();
        wait_for_preprocess(&node, &prefix);
        let mut h = tiny_frame();
        // 4 fill the tap's queue, preprocess holds one more, the rest wait in its input
        for seq in 0..8 {
            h.sequence = seq;
            h.capture_mono_ns = mono_ns();
            out.send_with(&mut src, &h, mono_ns(), 64, |_, p| {
                p.fill(900);
                Ok::<(), std::convert::Infallible>(())
            })
            .unwrap();
        }
        std::thread::sleep(Duration::from_millis(800 + 300 * round));
        // SAFETY: signalling our own child.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let status = wait_timeout(&mut child, Duration::from_secs(10)).expect("preprocess stops");
        assert!(
            status.success(),
            "round {round}: preprocess blocked in a send exited {status}"
        );
    }
}

/// `depthflow up` of ingest and preprocess on a looped `source` at `rate`, once both stage
/// processes are there; returns the launcher and the stages' pids.
fn up_until_preprocess(source: &str, rate: &str, prefix: &str) -> (std::process::Child, Vec<u32>) {
    let up = depthflow(&[
        "up",
        "--source",
        source,
        "--loop",
        "--rate",
        rate,
        "--until",
        "preprocess",
        "--prefix",
        prefix,
    ])
    .spawn()
    .unwrap();
    let start = Instant::now();
    let mut kids = vec![];
    while start.elapsed() < Duration::from_secs(30) {
        kids = children_named(up.id(), "depthflow-ingest");
        kids.extend(children_named(up.id(), "depthflow-preprocess"));
        if kids.len() == 2 {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(kids.len(), 2, "both stages started");
    (up, kids)
}

#[test]
fn sigterm_stops_every_stage_cleanly_and_leaves_no_service() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    generated_frames_sized(&frames, 5, 160, 120);
    let spec = format!("images:{}", frames.display());
    let prefix = unique_prefix("term");
    let (mut up, kids) = up_until_preprocess(&spec, "50", &prefix);
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        !services_with_prefix(&prefix).is_empty(),
        "services exist while running"
    );
    // SAFETY: signalling our own child.
    unsafe { libc::kill(up.id() as i32, libc::SIGTERM) };
    let status = wait_timeout(&mut up, Duration::from_secs(30)).expect("up stops");
    assert!(status.success(), "depthflow up exit {status}");
    for k in kids {
        assert!(!pid_alive(k), "stage {k} still running");
    }
    let left = services_with_prefix(&prefix);
    assert!(left.is_empty(), "services left behind: {left:?}");
}

/// Ctrl-C to the launcher drains: the source ends its stream, every frame it sent runs
/// through the stages, then they stop. At `--rate max` there are always frames in flight
/// (before the drain, stopping every stage at once lost them: downstream counted fewer than
/// the source sent).
#[test]
fn interrupt_drains_the_frames_in_flight() {
    let tmp = tempfile::tempdir().unwrap();
    let summary = tmp.path().join("s.json");
    let prefix = unique_prefix("drain");
    let mut up = depthflow(&[
        "up",
        "--source",
        "synthetic:5",
        "--loop",
        "--rate",
        "max",
        "--until",
        "segment",
        "--prefix",
        &prefix,
        "--summary-json",
        summary.to_str().unwrap(),
    ])
    .spawn()
    .unwrap();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(30)
        && children_named(up.id(), "depthflow-segment").is_empty()
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(4));
    // SAFETY: signalling our own child. SIGINT to the launcher alone, as a terminal's Ctrl-C
    // is now that the stages have process groups of their own.
    unsafe { libc::kill(up.id() as i32, libc::SIGINT) };
    let status = wait_timeout(&mut up, Duration::from_secs(30)).expect("up stops");
    assert!(status.success(), "depthflow up exit {status}");
    let s = read_json(&summary);
    let sent = stage(&s, "ingest")[0]["frames_out"].as_u64().unwrap();
    assert!(sent > 20, "the graph ran before the interrupt: {s:#}");
    assert_eq!(s["frames"], sent, "every frame sent arrived: {s:#}");
    for name in ["preprocess", "segment"] {
        let st = stage(&s, name);
        assert_eq!(st.len(), 1, "{s:#}");
        assert_eq!(st[0]["frames_in"], sent, "{name}: {s:#}");
        assert_eq!(st[0]["frames_out"], sent, "{name}: {s:#}");
        assert_eq!(st[0]["dropped"], 0, "{name}: {s:#}");
    }
}

/// A launcher killed with SIGKILL cannot stop its stages; the kernel does (they are out of
/// the terminal's process group, so nothing else would).
#[test]
fn killed_launcher_takes_its_stages_down() {
    let prefix = unique_prefix("orphan");
    let (mut up, kids) = up_until_preprocess("synthetic:5", "20", &prefix);
    std::thread::sleep(Duration::from_secs(1));
    up.kill().unwrap();
    up.wait().unwrap();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(15) && kids.iter().any(|&k| pid_alive(k)) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let alive: Vec<u32> = kids.into_iter().filter(|&k| pid_alive(k)).collect();
    assert!(
        alive.is_empty(),
        "stages outlived their launcher: {alive:?}"
    );
}

#[test]
fn killed_stage_is_restarted_and_the_stream_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    generated_frames_sized(&frames, 5, 160, 120);
    let spec = format!("images:{}", frames.display());
    let summary = tmp.path().join("s.json");
    let prefix = unique_prefix("kill");
    let mut up = depthflow(&[
        "up",
        "--source",
        &spec,
        "--loop",
        "--frames",
        "150",
        "--rate",
        "50",
        "--until",
        "preprocess",
        "--prefix",
        &prefix,
        "--summary-json",
        summary.to_str().unwrap(),
    ])
    .spawn()
    .unwrap();
    let start = Instant::now();
    let mut victim = None;
    while start.elapsed() < Duration::from_secs(30) && victim.is_none() {
        victim = children_named(up.id(), "depthflow-preprocess")
            .first()
            .copied();
        std::thread::sleep(Duration::from_millis(50));
    }
    let victim = victim.expect("preprocess started");
    std::thread::sleep(Duration::from_millis(1200));
    // SAFETY: signalling a process of our own test.
    unsafe { libc::kill(victim as i32, libc::SIGKILL) };
    let start = Instant::now();
    let mut replacement = None;
    while start.elapsed() < Duration::from_secs(20) && replacement.is_none() {
        replacement = children_named(up.id(), "depthflow-preprocess")
            .into_iter()
            .find(|&p| p != victim);
        std::thread::sleep(Duration::from_millis(50));
    }
    let replacement = replacement.expect("the launcher restarted preprocess");
    let status = wait_timeout(&mut up, Duration::from_secs(90)).expect("up finishes");
    assert!(status.success(), "depthflow up exit {status}");
    let s = read_json(&summary);
    let pre = stage(&s, "preprocess");
    assert_eq!(pre.len(), 1, "{s:#}");
    assert_eq!(pre[0]["pid"], replacement, "{s:#}");
    assert!(
        pre[0]["frames_out"].as_u64().unwrap() > 20,
        "the restarted stage processed frames: {s:#}"
    );
    // Frames inside the killed process are lost, and so are those the source publishes while
    // no preprocess is subscribed (cleanup of the dead one, backoff, start-up); the stream
    // must go on.
    assert!(s["frames"].as_u64().unwrap() >= 100, "{s:#}");
}

/// Tiny frames (160x120) leave the source far faster than preprocess takes them: the lossless
/// edge must hold the source back instead of dropping what does not fit in the queue. (Before
/// the start gate, iceoryx2 dropped frames for a subscriber that had not yet connected to
/// the new publisher: 12 published, 9 received.)
#[test]
fn tiny_frames_flow_lossless() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    generated_frames_sized(&frames, 200, 160, 120);
    let spec = format!("images:{}", frames.display());
    let (_, s) = up_preprocess(tmp.path(), &spec, "tiny", 1, &[]);
    check_counts(&s, 200);
}

/// Writes a ROS 2 bag with the official Python writer (`mcap-ros2-support`); false when
/// python3 or the packages are missing (the caller skips).
fn python_bag(path: &Path, frames: usize, encoding: &str) -> bool {
    let what = "mcap, mcap-ros2-support and numpy";
    if !python_with(&["mcap_ros2.writer", "numpy"], what) {
        return false;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/python/write_ros2_bag.py");
    let frames = frames.to_string();
    let path = path.to_str().unwrap();
    let args = ["--out", path, "--frames", &frames, "--encoding", encoding];
    run_python(&script, &args);
    true
}

/// The pattern `write_ros2_bag.py` writes, in millimetres.
fn bag_depth_mm(x: u32, y: u32, i: u32) -> u16 {
    if (x + 2 * y + i).is_multiple_of(41) {
        0
    } else {
        (400 + (7 * x + 3 * y + 13 * i) % 3600) as u16
    }
}

#[test]
fn ros2_bag_from_the_official_python_writer_replays_through_the_graph() {
    let tmp = tempfile::tempdir().unwrap();
    for encoding in ["16UC1", "32FC1"] {
        let bag = tmp.path().join(format!("{encoding}.mcap"));
        if !python_bag(&bag, 8, encoding) {
            return;
        }
        // Every value, the stamps and the camera info come through the mcap source.
        let spec = format!("mcap:{}", bag.display());
        let mut source = depthflow_ingest::open(&spec, &Default::default()).expect("open bag");
        let mut i = 0u32;
        while let Some(frame) = source.next_frame() {
            let frame = frame.unwrap_or_else(|e| panic!("{encoding} frame {i}: {e}"));
            let h = frame.header;
            assert_eq!((h.width, h.height, h.depth_unit_m), (640, 480, 0.001));
            assert_eq!((h.fx, h.fy, h.cx, h.cy), (570.3, 570.3, 319.5, 239.5));
            let t = 1_700_000_000_000_000_000 + (i as u64 * 1_000_000_000) / 30;
            assert_eq!(frame.meta.timestamp_ns, Some(t), "{encoding} frame {i}");
            for (k, &d) in frame.depth.iter().enumerate() {
                let (x, y) = (k as u32 % 640, k as u32 / 640);
                assert_eq!(
                    d,
                    bag_depth_mm(x, y, i),
                    "{encoding} frame {i} at ({x}, {y})"
                );
            }
            i += 1;
        }
        assert_eq!(i, 8, "{encoding}: frames read");
    }
    // And through the graph: every frame arrives, preprocessed as the library does it.
    let spec = format!("mcap:{}", tmp.path().join("16UC1.mcap").display());
    assert_eq!(flow_lossless(tmp.path(), &spec, "bag", &[], 8), 8);
}

/// A typo in the manifest's `[ros2]` table stops `up` before anything starts, naming the key
/// (the bridge's configuration is checked by the launcher, in every build).
#[test]
fn ros2_table_typo_is_an_error_before_anything_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let m = tmp.path().join("m.toml");
    std::fs::write(
        &m,
        "[pipeline]\nsource = \"synthetic:1?frames=2\"\n[ros2]\nenabled = true\n\
         [ros2.depth]\ntopik = \"/x\"\n[[stage]]\nname = \"ingest\"\n",
    )
    .unwrap();
    let out = depthflow(&[
        "up",
        m.to_str().unwrap(),
        "--prefix",
        &unique_prefix("r2typo"),
    ])
    .output()
    .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("topik"), "{err}");
}
