//! Chaos: a lossless 30 Hz run of the whole graph (segment as two replicas) on real frames
//! (desk_1 through `washington-scenes:` when the data is there, synthetic scenes otherwise),
//! in which every stage process, and one of the two segment replicas, is killed with SIGKILL
//! at a random moment, one after another, and then a stage is stopped with SIGSTOP for 5 s
//! (alive, not progressing) until the launcher's watchdog restarts it.
//!
//! Asserted: each killed process is back (its replacement reports running) within 1 s of the
//! kill, and the hung one within the watchdog's timeout and 1.5 s; no other process is
//! restarted; at most 10 frames are lost per kill (the sequences that never reached the
//! graph's end, from the summary); the stop after the kills is clean and the summary covers
//! every incarnation; no service, shared-memory file or iceoryx2 file is left behind.

mod common;

use common::*;
use depthflow_contract::{STATE_RUNNING, STATE_STOPPED, StageId, StageStats};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const WATCHDOG_MS: u64 = 2000;

/// (stage, replica) -> newest stats sample.
type Latest = BTreeMap<(u16, u16), (StageStats, Instant)>;

struct Stats {
    _node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    sub: iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, StageStats, ()>,
    latest: Latest,
}

impl Stats {
    fn open(prefix: &str, iox: &Path) -> Stats {
        let node =
            depthflow_runtime::tool_node(&format!("chaos-test-{}", std::process::id()), Some(iox))
                .unwrap();
        let sub = depthflow_runtime::open_stats_subscriber(&node, prefix).unwrap();
        Stats {
            _node: node,
            sub,
            latest: BTreeMap::new(),
        }
    }

    fn drain(&mut self) {
        while let Ok(Some(s)) = self.sub.receive() {
            let s = *s.payload();
            if s.validate().is_ok() {
                self.latest
                    .insert((s.stage, s.replica), (s, Instant::now()));
            }
        }
    }

    /// The running process of (stage, replica), if it has reported.
    fn pid(&self, key: (u16, u16)) -> Option<u32> {
        self.latest
            .get(&key)
            .filter(|(s, _)| s.state >= STATE_RUNNING && s.state != STATE_STOPPED)
            .map(|(s, _)| s.pid)
    }

    fn pids(&self) -> BTreeMap<(u16, u16), u32> {
        self.latest
            .keys()
            .filter_map(|&k| self.pid(k).map(|p| (k, p)))
            .collect()
    }

    /// Waits until (stage, replica) runs in a process other than `old`; the time it took.
    fn wait_replaced(&mut self, key: (u16, u16), old: u32, limit: Duration) -> Option<Duration> {
        let start = Instant::now();
        while start.elapsed() < limit {
            self.drain();
            if self.pid(key).is_some_and(|p| p != old) {
                return Some(start.elapsed());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }

    fn frames_out(&self, stage: StageId) -> u64 {
        self.latest
            .iter()
            .filter(|(k, _)| k.0 == stage as u16)
            .map(|(_, (s, _))| s.frames_out)
            .sum()
    }
}

/// xorshift: the kill moments, reproducible from the printed seed.
fn next(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}

/// An iceoryx2 configuration of the project's with its own root folder and file prefix, so
/// that what this run leaves in /dev/shm and on disk can be told from other runs'.
fn private_iceoryx2_config(dir: &Path, tag: &str) -> (PathBuf, PathBuf) {
    let root = dir.join("iox");
    std::fs::create_dir_all(&root).unwrap();
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/iceoryx2.toml");
    let text = std::fs::read_to_string(base).unwrap();
    let text = text
        .replace(
            "root-path = \"/tmp/iceoryx2/\"",
            &format!("root-path = \"{}/\"", root.display()),
        )
        .replace("prefix = \"iox2_\"", &format!("prefix = \"{tag}_\""));
    assert!(text.contains(&root.display().to_string()) && text.contains(&format!("\"{tag}_\"")));
    let p = dir.join("iceoryx2.toml");
    std::fs::write(&p, text).unwrap();
    (p, root)
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = vec![];
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(files_under(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

fn shm_files(tag: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(tag))
                .collect()
        })
        .unwrap_or_default()
}

// `CHAOS_SEED=0x...` replays a run's kill moments (each run prints its seed).
#[test]
fn every_stage_killed_and_one_hung_the_graph_recovers() {
    let tmp = tempfile::tempdir().unwrap();
    let model = small_model(tmp.path());
    let (source, what) = match depthflow_contract::data_or_skip("washington-scenes/desk") {
        Some(d) => (
            format!("washington-scenes:{}", d.display()),
            "desk_1 (real frames, looped)",
        ),
        None => (
            "synthetic:7?frames=60".to_string(),
            "synthetic scenes (no data)",
        ),
    };
    println!("frames: {what}");
    let tag = format!("dfchaos{}", std::process::id());
    let (iox, iox_root) = private_iceoryx2_config(tmp.path(), &tag);
    let manifest = tmp.path().join("chaos.toml");
    std::fs::write(
        &manifest,
        format!(
            "[pipeline]\nqos = \"lossless\"\niceoryx2_config = \"{}\"\nmodel = \"{}\"\n\
             stats_interval_ms = 200\n\
             [restart]\nmode = \"on-failure\"\nmax_restarts = 10\nbackoff_ms = 100\nbackoff_max_ms = 400\n\
             [watchdog]\ntimeout_ms = {WATCHDOG_MS}\n\
             [[stage]]\nname = \"ingest\"\n\
             [[stage]]\nname = \"preprocess\"\n[stage.config]\nhole_fill = \"none\"\ncutoff = 1.0\n\
             [[stage]]\nname = \"segment\"\nreplicas = 2\n\
             [[stage]]\nname = \"descriptor\"\n[[stage]]\nname = \"reduce\"\n[[stage]]\nname = \"classify\"\n",
            iox.display(),
            model.display()
        ),
    )
    .unwrap();
    let prefix = unique_prefix("chaos");
    let summary_path = tmp.path().join("summary.json");
    let mut up = depthflow(&[
        "up",
        manifest.to_str().unwrap(),
        "--source",
        &source,
        "--loop",
        "--rate",
        "30",
        "--prefix",
        &prefix,
        "--summary-json",
        summary_path.to_str().unwrap(),
    ])
    .spawn()
    .unwrap();
    let mut stats = Stats::open(&prefix, &iox);
    let keys: Vec<(u16, u16)> = StageId::PIPELINE
        .iter()
        .flat_map(|&s| {
            let n = if s == StageId::Segment { 2 } else { 1 };
            (0..n).map(move |r| (s as u16, r))
        })
        .collect();
    let start = Instant::now();
    while stats.pids().len() < keys.len() && start.elapsed() < Duration::from_secs(120) {
        stats.drain();
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(stats.pids().len(), keys.len(), "every process started");
    std::thread::sleep(Duration::from_secs(2));

    // CHAOS_SEED=0x... replays a run's kill moments (the seed is printed).
    let seed = std::env::var("CHAOS_SEED")
        .ok()
        .and_then(|v| u64::from_str_radix(v.trim_start_matches("0x"), 16).ok())
        .unwrap_or(0x5eed_c4a0 ^ std::process::id() as u64);
    println!("kill moments from seed {seed:#x}");
    let mut rng = seed;
    let name = |k: (u16, u16)| {
        let s = StageId::from_u16(k.0).unwrap().name();
        if k.0 == StageId::Segment as u16 {
            format!("{s}[{}]", k.1)
        } else {
            s.to_string()
        }
    };
    let victims: Vec<(u16, u16)> = StageId::PIPELINE.iter().map(|&s| (s as u16, 0)).collect();
    let mut report = vec![];
    for &key in &victims {
        // a random moment: 0.5-2.5 s after the graph has been flowing again
        std::thread::sleep(Duration::from_millis(500 + next(&mut rng) % 2000));
        stats.drain();
        let before = stats.pids();
        let victim = before[&key];
        let flowing = stats.frames_out(StageId::Classify);
        // SAFETY: kill(2) on a stage process of this test's own graph.
        unsafe { libc::kill(victim as i32, libc::SIGKILL) };
        let back = stats
            .wait_replaced(key, victim, Duration::from_secs(10))
            .unwrap_or_else(|| panic!("{} was not restarted", name(key)));
        let after = stats.pids();
        for (k, p) in &before {
            if *k != key {
                assert_eq!(
                    after.get(k),
                    Some(p),
                    "{} restarted when {} was killed",
                    name(*k),
                    name(key)
                );
            }
        }
        // the graph flows again before the next kill
        let t = Instant::now();
        while stats.frames_out(StageId::Classify) <= flowing + 5
            && t.elapsed() < Duration::from_secs(20)
        {
            stats.drain();
            std::thread::sleep(Duration::from_millis(20));
        }
        println!(
            "SIGKILL {:<12} back in {:.3} s",
            name(key),
            back.as_secs_f64()
        );
        report.push((name(key), "SIGKILL", back));
        assert!(
            back <= Duration::from_secs(1),
            "{} back after {back:?}",
            name(key)
        );
    }
    // Hung, not dead: the watchdog must find it (no progress while its input waits).
    std::thread::sleep(Duration::from_millis(500 + next(&mut rng) % 1000));
    stats.drain();
    let hung = (StageId::Segment as u16, 1);
    let before = stats.pids();
    let stopped = before[&hung];
    // SAFETY: as above.
    unsafe { libc::kill(stopped as i32, libc::SIGSTOP) };
    let t0 = Instant::now();
    let back = stats
        .wait_replaced(hung, stopped, Duration::from_secs(5))
        .unwrap_or_else(|| panic!("the watchdog did not restart the stopped {}", name(hung)));
    let after = stats.pids();
    for (k, p) in &before {
        if *k != hung {
            assert_eq!(
                after.get(k),
                Some(p),
                "{} restarted when {} hung",
                name(*k),
                name(hung)
            );
        }
    }
    println!(
        "SIGSTOP {:<12} restarted by the watchdog after {:.3} s (timeout {WATCHDOG_MS} ms)",
        name(hung),
        back.as_secs_f64()
    );
    report.push((name(hung), "SIGSTOP", back));
    std::thread::sleep(Duration::from_secs(5).saturating_sub(t0.elapsed()));
    // SAFETY: as above (the watchdog killed it: ESRCH is fine).
    unsafe { libc::kill(stopped as i32, libc::SIGCONT) };
    // the timeout, the launcher's 100 ms look, the backoff and a start-up
    assert!(
        back <= Duration::from_millis(WATCHDOG_MS + 1500),
        "hung stage back after {back:?}"
    );
    std::thread::sleep(Duration::from_secs(2));

    // Ctrl-C drains and stops; the summary is written and the exit is clean.
    // SAFETY: signalling our own child.
    unsafe { libc::kill(up.id() as i32, libc::SIGINT) };
    let status = wait_timeout(&mut up, Duration::from_secs(60)).expect("up stops");
    let s = read_json(&summary_path);
    println!("{}", serde_json::to_string_pretty(&s).unwrap());
    assert!(status.success(), "depthflow up exit {status}: {s:#}");
    assert!(
        s["failures"].as_array().is_none_or(|f| f.is_empty()),
        "{s:#}"
    );

    // Restarts: one per kill, one more for the hung replica, none elsewhere.
    for k in &keys {
        let st = &s["stages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["name"] == StageId::from_u16(k.0).unwrap().name() && e["replica"] == k.1)
            .unwrap_or_else(|| panic!("{} in the summary", name(*k)))
            .clone();
        let expected = u64::from(victims.contains(k)) + u64::from(*k == hung);
        assert_eq!(st["restarts"], expected, "{}: {s:#}", name(*k));
        assert_eq!(
            st["incarnations"].as_array().map(|a| a.len() as u64),
            Some(expected + 1),
            "{}",
            name(*k)
        );
        // the stage entry sums its incarnations
        let sum = |f: &str| -> u64 {
            st["incarnations"]
                .as_array()
                .unwrap()
                .iter()
                .map(|i| i[f].as_u64().unwrap())
                .sum()
        };
        for f in ["frames_in", "frames_out", "dropped", "rejected"] {
            assert_eq!(st[f].as_u64(), Some(sum(f)), "{} {f}", name(*k));
        }
        if *k == hung {
            let inc = st["incarnations"].as_array().unwrap();
            assert!(
                inc.iter()
                    .any(|i| i["end"].as_str().is_some_and(|e| e.contains("watchdog"))),
                "{s:#}"
            );
        }
    }
    // Frames lost: each missing sequence belongs to the event nearest it in sequence.
    let seq = &s["sequences"];
    let events: Vec<u64> = s["stages"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|st| st["incarnations"].as_array().unwrap().iter())
        .filter_map(|i| i["ended_at_sequence"].as_u64())
        .collect();
    assert_eq!(events.len(), victims.len() + 1, "{s:#}");
    let mut lost = vec![0u64; events.len()];
    for r in seq["missing_ranges"].as_array().unwrap() {
        let (a, b) = (r[0].as_u64().unwrap(), r[1].as_u64().unwrap());
        for q in a..=b {
            let (i, _) = events
                .iter()
                .enumerate()
                .min_by_key(|&(_, &e)| e.abs_diff(q))
                .unwrap();
            lost[i] += 1;
        }
    }
    let total: u64 = lost.iter().sum();
    assert_eq!(total, seq["missing"].as_u64().unwrap(), "{s:#}");
    println!(
        "frames lost per event (by sequence): {lost:?}, {total} of {} in all",
        seq["last"]
    );
    for (e, l) in events.iter().zip(&lost) {
        assert!(*l <= 10, "{l} frames lost around sequence {e}: {s:#}");
    }
    for (name, how, t) in &report {
        println!("{how:<8} {name:<14} {:.3} s", t.as_secs_f64());
    }

    // Nothing left behind.
    drop(stats);
    let left = depthflow_runtime::services_with_prefix(&prefix, Some(&iox)).unwrap();
    assert!(left.is_empty(), "services left: {left:?}");
    // iceoryx2 keeps one 16-byte node counter per domain (`<prefix>_..._node.*.global_mgmt`,
    // persistent by design: created on first use, never removed; the default domain has its
    // own). Anything else is a leak. This run's domain is private: remove its counter too.
    let (counter, shm): (Vec<String>, Vec<String>) = shm_files(&tag)
        .into_iter()
        .partition(|n| n.ends_with(".global_mgmt"));
    for c in &counter {
        let _ = std::fs::remove_file(Path::new("/dev/shm").join(c));
    }
    assert!(shm.is_empty(), "/dev/shm files left: {shm:?}");
    let files = files_under(&iox_root);
    assert!(files.is_empty(), "iceoryx2 files left: {files:?}");
}
