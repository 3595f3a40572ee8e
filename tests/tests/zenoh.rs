#![cfg(feature = "zenoh")]
//! Two hosts on one machine: network namespaces joined by a veth pair. Host A runs the graph
//! with the Zenoh bridge; host B, with its own `/dev/shm` and `/tmp/iceoryx2` (a mount
//! namespace of its own, so nothing crosses through shared memory), reads it with `depthflow
//! stats`, `depthflow echo` and the Python client over Zenoh. Then the link is cut for 5 s
//! and restored: the graph on A keeps its rate and loses nothing on its own edges, B resumes.
//! Needs root (CI runs as root); skipped with a message otherwise.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The namespaces, the veth pair and every process started in them; all removed on drop,
/// whatever happens.
struct Hosts {
    a: String,
    b: String,
    veth_a: String,
    addr_a: String,
    children: Vec<Child>,
}

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stderr(Stdio::inherit())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

impl Hosts {
    fn create() -> Option<Hosts> {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            println!("skipped: the two-host test needs root (network namespaces)");
            return None;
        }
        if Command::new("ip").arg("-V").output().is_err()
            || Command::new("unshare").arg("--version").output().is_err()
        {
            println!("skipped: `ip` (iproute2) or `unshare` (util-linux) is missing");
            return None;
        }
        let id = std::process::id();
        // A /30 of its own per run, inside namespaces this test creates: no other address is
        // ever a destination.
        let net = id % 250 + 1;
        let h = Hosts {
            a: format!("dfzA{id}"),
            b: format!("dfzB{id}"),
            veth_a: format!("dfa{}", id % 100_000),
            addr_a: format!("10.200.{net}.1"),
            children: vec![],
        };
        let veth_b = format!("dfb{}", id % 100_000);
        let addr_b = format!("10.200.{net}.2");
        let ok = ip(&["netns", "add", &h.a])
            && ip(&["netns", "add", &h.b])
            && ip(&[
                "link", "add", &h.veth_a, "type", "veth", "peer", "name", &veth_b,
            ])
            && ip(&["link", "set", &h.veth_a, "netns", &h.a])
            && ip(&["link", "set", &veth_b, "netns", &h.b])
            && ip(&[
                "-n",
                &h.a,
                "addr",
                "add",
                &format!("{}/30", h.addr_a),
                "dev",
                &h.veth_a,
            ])
            && ip(&[
                "-n",
                &h.b,
                "addr",
                "add",
                &format!("{addr_b}/30"),
                "dev",
                &veth_b,
            ])
            && ip(&["-n", &h.a, "link", "set", "lo", "up"])
            && ip(&["-n", &h.b, "link", "set", "lo", "up"])
            && ip(&["-n", &h.a, "link", "set", &h.veth_a, "up"])
            && ip(&["-n", &h.b, "link", "set", &veth_b, "up"]);
        assert!(ok, "could not set up the namespaces and the veth pair");
        Some(h)
    }

    /// A command on host A (the machine's shared memory, its own network).
    fn on_a(&self, prog: &Path, args: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.a]).arg(prog).args(args);
        c.env("DEPTHFLOW_LOG", "warn");
        c
    }

    /// A command on host B: its own network, and its own /dev/shm and /tmp/iceoryx2.
    fn on_b(&self, prog: &Path, args: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args([
            "netns",
            "exec",
            &self.b,
            "unshare",
            "-m",
            "--propagation",
            "private",
        ])
        .args([
            "sh",
            "-c",
            "mount -t tmpfs none /dev/shm && mkdir -p /tmp/iceoryx2 && \
                 mount -t tmpfs none /tmp/iceoryx2 && exec \"$0\" \"$@\"",
        ])
        .arg(prog)
        .args(args);
        c.env("DEPTHFLOW_LOG", "warn");
        c
    }

    fn endpoint(&self) -> String {
        format!("tcp/{}:7447", self.addr_a)
    }

    fn link(&self, up: bool) {
        assert!(ip(&[
            "-n",
            &self.a,
            "link",
            "set",
            &self.veth_a,
            if up { "up" } else { "down" }
        ]));
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for c in &mut self.children {
            // SAFETY: kill(2) on a child we started.
            unsafe { libc::kill(c.id() as i32, libc::SIGKILL) };
            let _ = c.wait();
        }
        // Deleting a namespace deletes its end of the veth pair, and so the pair.
        let _ = ip(&["netns", "del", &self.a]);
        let _ = ip(&["netns", "del", &self.b]);
    }
}

fn python_client() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/python/zenoh_detections.py")
}

fn has_python_zenoh() -> bool {
    Command::new("python3")
        .args(["-c", "import zenoh"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

fn output_within(mut c: Command, d: Duration) -> std::process::Output {
    let mut child = c
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let pid = child.id();
    let start = Instant::now();
    loop {
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        if start.elapsed() > d {
            // SAFETY: kill(2) on a child we started.
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().expect("output");
    assert!(
        out.status.success(),
        "{c:?} failed or timed out ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `stats --json --once` on A (shared memory) or B (Zenoh); no stage seen yet (it then exits
/// 1 with nothing on stdout) is an empty list.
fn stats_json(c: Command) -> serde_json::Value {
    let out = output_within(c, Duration::from_secs(30));
    if !out.status.success() && out.stdout.is_empty() {
        return serde_json::json!({ "stages": [] });
    }
    serde_json::from_slice(&out.stdout).expect("stats JSON")
}

fn classify_out(stats: &serde_json::Value) -> u64 {
    stats["stages"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["name"] == "classify")
        .map(|s| s["frames_out"].as_u64().unwrap())
        .sum()
}

/// The `frame N` sequences the Python client printed, and the latencies (ms) it gave.
fn frames_and_latencies(text: &str) -> (Vec<u64>, Vec<f64>) {
    let mut seqs = vec![];
    let mut lat = vec![];
    for l in text.lines().filter(|l| l.starts_with("frame ")) {
        if let Some(s) = l.split_whitespace().nth(1).and_then(|v| v.parse().ok()) {
            seqs.push(s);
        }
        if let Some(v) = l
            .split(" latency ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|v| v.parse().ok())
        {
            lat.push(v);
        }
    }
    (seqs, lat)
}

#[test]
fn two_hosts_stats_echo_python_and_a_cut_link() {
    let Some(mut hosts) = Hosts::create() else {
        return;
    };
    if !has_python_zenoh() {
        // install-deps.sh installs it; without it the Python part cannot run.
        panic!("python3 cannot import zenoh: run deploy/install-deps.sh (eclipse-zenoh)");
    }
    let tmp = tempfile::tempdir().unwrap();
    let m = small_model(tmp.path());
    let prefix = unique_prefix("zenoh");
    let summary = tmp.path().join("summary.json");
    let depthflow_bin = program("depthflow");
    program("depthflow-zenoh");
    let listen = format!("listen={}", hosts.endpoint());
    let connect = format!("connect={}", hosts.endpoint());

    // Host A: the graph at 10 Hz with the bridge.
    let graph = hosts
        .on_a(
            &depthflow_bin,
            &[
                "up",
                "--source",
                "synthetic:7?frames=200",
                "--loop",
                "--rate",
                "10",
                "--model",
                m.to_str().unwrap(),
                "--prefix",
                &prefix,
                "--zenoh",
                &listen,
                "--summary-json",
                summary.to_str().unwrap(),
            ],
        )
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the graph on A");
    let graph_pid = graph.id();
    hosts.children.push(graph);

    // Host B: every stage listed, through Zenoh only.
    let stage_names = pipeline_stages();
    let deadline = Instant::now() + Duration::from_secs(90);
    let remote = loop {
        let s = stats_json(hosts.on_b(
            &depthflow_bin,
            &[
                "stats", "--json", "--once", "--prefix", &prefix, "--zenoh", &connect,
            ],
        ));
        let names: Vec<String> = s["stages"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["name"].as_str().unwrap_or("").to_string())
            .collect();
        if stage_names.iter().all(|n| names.iter().any(|m| m == n)) && classify_out(&s) > 0 {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "host B did not see the six stages: {s}"
        );
    };
    let listed: Vec<&str> = remote["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    println!("host B lists: {listed:?}");
    println!(
        "host B end to end (capture -> classify out, A's stats): {}",
        remote["end_to_end_ms"]
    );

    // Host B: 20 detections with their end-to-end latency, in Python.
    let out = output_within(
        hosts.on_b(
            Path::new("/usr/bin/env"),
            &[
                "python3",
                python_client().to_str().unwrap(),
                "--connect",
                &hosts.endpoint(),
                "--prefix",
                &prefix,
                "--count",
                "20",
                "--timeout",
                "30",
            ],
        ),
        Duration::from_secs(60),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let (seqs, lat) = frames_and_latencies(&text);
    assert_eq!(seqs.len(), 20, "{text}");
    assert_eq!(lat.len(), 20, "every frame has its latency: {text}");
    let mut sorted = lat.clone();
    sorted.sort_by(f64::total_cmp);
    println!(
        "python on B: 20 detections, end-to-end latency p50 {:.2} ms, max {:.2} ms (first: {})",
        sorted[10],
        sorted[19],
        text.lines().find(|l| l.starts_with("frame ")).unwrap_or("")
    );
    assert!(
        sorted.iter().all(|&v| v > 0.0 && v < 5_000.0),
        "latencies {sorted:?}"
    );

    // Host B: echo over Zenoh.
    let out = output_within(
        hosts.on_b(
            &depthflow_bin,
            &[
                "echo",
                "detections",
                "--prefix",
                &prefix,
                "--count",
                "3",
                "--zenoh",
                &connect,
            ],
        ),
        Duration::from_secs(60),
    );
    let echo = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        echo.lines().filter(|l| l.starts_with("seq ")).count(),
        3,
        "{echo}"
    );
    println!("echo on B: {}", echo.lines().next().unwrap_or(""));

    // The cut: B's client keeps listening; A must not notice.
    let log = tmp.path().join("client.log");
    let client = hosts
        .on_b(
            Path::new("/usr/bin/env"),
            &[
                "python3",
                python_client().to_str().unwrap(),
                "--connect",
                &hosts.endpoint(),
                "--prefix",
                &prefix,
            ],
        )
        .stdout(std::fs::File::create(&log).unwrap())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    hosts.children.push(client);
    std::thread::sleep(Duration::from_secs(3));
    let a_stats = || {
        stats_json(hosts.on_a(
            &depthflow_bin,
            &["stats", "--json", "--once", "--prefix", &prefix],
        ))
    };
    // The rate without a cut, over a window as long as the cut's: the baseline (a loaded host
    // may not make the source's 10 Hz at all).
    let base0 = (classify_out(&a_stats()), Instant::now());
    std::thread::sleep(Duration::from_secs(5));
    let before = (classify_out(&a_stats()), Instant::now());
    let base_rate = (before.0 - base0.0) as f64 / (before.1 - base0.1).as_secs_f64();
    let (seen_before, _) = frames_and_latencies(&std::fs::read_to_string(&log).unwrap());
    assert!(
        !seen_before.is_empty(),
        "B's client got nothing before the cut"
    );
    hosts.link(false);
    let cut = Instant::now();
    std::thread::sleep(Duration::from_secs(5));
    hosts.link(true);
    println!("link cut for {:.1} s", cut.elapsed().as_secs_f64());
    let after = (classify_out(&a_stats()), Instant::now());
    let rate = (after.0 - before.0) as f64 / (after.1 - before.1).as_secs_f64();
    println!(
        "graph on A across the cut: {} frames in {:.1} s = {rate:.2} fps; before it {base_rate:.2} fps (source at 10 Hz)",
        after.0 - before.0,
        (after.1 - before.1).as_secs_f64()
    );
    assert!(
        rate >= 0.75 * base_rate,
        "the graph on A slowed down during the cut: {rate:.2} fps against {base_rate:.2}"
    );

    // B resumes: frames made after the link came back arrive.
    let restored_at = after.0;
    let deadline = Instant::now() + Duration::from_secs(60);
    let resumed = loop {
        let (seqs, _) = frames_and_latencies(&std::fs::read_to_string(&log).unwrap());
        let fresh = seqs.iter().filter(|&&s| s > restored_at).count();
        if fresh >= 10 {
            break (seqs.len(), fresh);
        }
        assert!(
            Instant::now() < deadline,
            "B did not resume after the link came back ({} frames in all, {fresh} fresh)",
            seqs.len()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    println!(
        "B resumed: {} frames in all, {} made after the link came back",
        resumed.0, resumed.1
    );

    // Stop A (Ctrl-C drains) and look at its own edges.
    // SAFETY: kill(2) on the launcher we started (`ip netns exec` execs it).
    unsafe { libc::kill(graph_pid as i32, libc::SIGINT) };
    let graph = hosts
        .children
        .iter_mut()
        .find(|c| c.id() == graph_pid)
        .unwrap();
    let status = wait_timeout(graph, Duration::from_secs(60)).expect("graph on A stopped");
    assert!(status.success(), "graph on A: {status}");
    let s = read_json(&summary);
    let ingest = stage(&s, "ingest")[0]["frames_out"].as_u64().unwrap();
    for name in stage_names {
        for r in stage(&s, name) {
            assert_eq!(r["dropped"], 0, "{name} dropped frames: {s}");
            assert_eq!(r["rejected"], 0, "{name} rejected frames: {s}");
            if name != "ingest" {
                assert_eq!(r["frames_in"].as_u64().unwrap(), ingest, "{name}: {s}");
            }
        }
    }
    assert_eq!(s["frames"].as_u64().unwrap(), ingest, "{s}");
    let bridge = stage(&s, "zenoh");
    assert_eq!(bridge.len(), 1, "{s}");
    println!(
        "graph on A: {ingest} frames, nothing dropped or rejected on its edges; the bridge read {}, sent {}, dropped {}",
        bridge[0]["frames_in"], bridge[0]["frames_out"], bridge[0]["dropped"]
    );
}
