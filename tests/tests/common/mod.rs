//! Helpers for the multi-process tests: find the built programs, run `depthflow`, read its
//! summary. The programs must be built first (`cargo build --release --workspace --bins`,
//! part of the README's test command).
#![allow(dead_code)]

pub mod bags;
pub mod stage;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

/// `target/<profile>/` of this test binary.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let deps = exe.parent().expect("deps dir");
    deps.parent().expect("profile dir").to_path_buf()
}

pub fn program(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is missing: build the programs first with `cargo build --release --workspace --bins`",
        p.display()
    );
    p
}

/// A service prefix no other test (or pipeline) uses.
pub fn unique_prefix(tag: &str) -> String {
    format!("dftest_{tag}_{}", std::process::id())
}

pub fn depthflow(args: &[&str]) -> Command {
    let mut c = Command::new(program("depthflow"));
    c.args(args).env("DEPTHFLOW_LOG", "warn");
    c
}

pub fn run_ok(mut c: Command) -> Output {
    let out = c.output().unwrap_or_else(|e| panic!("{c:?}: {e}"));
    assert!(
        out.status.success(),
        "{:?} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        c,
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

pub fn stage<'a>(summary: &'a serde_json::Value, name: &str) -> Vec<&'a serde_json::Value> {
    summary["stages"]
        .as_array()
        .expect("stages")
        .iter()
        .filter(|s| s["name"] == name)
        .collect()
}

/// Writes `n` generated 16-bit VGA depth PNGs (a tilted plane with a box and holes).
pub fn generated_frames(dir: &Path, n: usize) {
    generated_frames_sized(dir, n, 640, 480)
}

/// [`generated_frames`] at another size.
pub fn generated_frames_sized(dir: &Path, n: usize, w: u32, h: u32) {
    std::fs::create_dir_all(dir).unwrap();
    for k in 0..n {
        let mut img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(w, h);
        for (x, y, p) in img.enumerate_pixels_mut() {
            let mut z = 900.0 + 2.0 * y as f64 + 0.5 * x as f64 + 7.0 * k as f64;
            if (40..80).contains(&x) && (30..70).contains(&y) {
                z -= 150.0;
            }
            let hole = (x * 7 + y * 13 + k as u32).is_multiple_of(29);
            p.0[0] = if hole { 0 } else { z as u16 };
        }
        img.save(dir.join(format!("{k:04}.png"))).unwrap();
    }
}

/// Children of `pid` whose command name is `comm`.
pub fn children_named(pid: u32, comm: &str) -> Vec<u32> {
    let mut out = vec![];
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in rd.flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        // pid (comm) state ppid ...
        let Some(close) = stat.rfind(')') else {
            continue;
        };
        let name = &stat[stat.find('(').map(|i| i + 1).unwrap_or(0)..close];
        let ppid: u32 = stat[close + 2..]
            .split_whitespace()
            .nth(1)
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        if ppid == pid && comm.starts_with(name) {
            out.push(p);
        }
    }
    out
}

pub fn wait_timeout(child: &mut Child, d: Duration) -> Option<std::process::ExitStatus> {
    let start = Instant::now();
    while start.elapsed() < d {
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

pub fn pid_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
        && std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map(|s| !s.contains(") Z "))
            .unwrap_or(false)
}

/// Whether python3 can import every one of `modules`; when not, prints `skipped: python3 with
/// WHAT not found` and returns false (the caller skips).
pub fn python_with(modules: &[&str], what: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {}", modules.join(", "))])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        println!("skipped: python3 with {what} not found");
    }
    ok
}

/// Runs `python3 SCRIPT ARGS...` to its end and asserts that it succeeded.
pub fn run_python(script: &Path, args: &[&str]) -> Output {
    let out = Command::new("python3")
        .arg(script)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("python3 {}: {e}", script.display()));
    assert!(
        out.status.success(),
        "{} {args:?} failed ({}): {}",
        script.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The six stages' names, in pipeline order.
pub fn pipeline_stages() -> [&'static str; 6] {
    depthflow_contract::StageId::PIPELINE.map(depthflow_contract::StageId::name)
}

/// Services whose name starts with `prefix/`.
pub fn services_with_prefix(prefix: &str) -> Vec<String> {
    depthflow_runtime::services_with_prefix(prefix, None).unwrap()
}

/// A manifest of ingest + preprocess with the paper's hole filling and low-pass filter (work
/// to share among replicas), `replicas` preprocess processes.
pub fn preprocess_manifest(dir: &Path, replicas: u16) -> PathBuf {
    let p = dir.join(format!("pre{replicas}.toml"));
    std::fs::write(
        &p,
        format!(
            "[pipeline]\nqos = \"lossless\"\n[[stage]]\nname = \"ingest\"\n[[stage]]\nname = \"preprocess\"\nreplicas = {replicas}\n[stage.config]\nhole_fill = \"push_pull\"\ncutoff = 0.3\n"
        ),
    )
    .unwrap();
    p
}

/// A small model (`train` on 40 synthetic frames, about 10 s) in `dir`, for tests that run
/// the whole graph.
pub fn small_model(dir: &Path) -> PathBuf {
    let m = dir.join("m.dfm");
    run_ok(depthflow(&[
        "train",
        "--dataset",
        "synthetic:5?frames=40",
        "--out",
        m.to_str().unwrap(),
    ]));
    m
}

/// [`small_model`] trained once per test binary, for the tests that only read it.
pub fn shared_model() -> &'static Path {
    static MODEL: std::sync::OnceLock<(tempfile::TempDir, PathBuf)> = std::sync::OnceLock::new();
    let (_, p) = MODEL.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let model = small_model(tmp.path());
        (tmp, model)
    });
    p
}
