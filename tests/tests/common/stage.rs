//! A preprocess stage (any program that speaks the contract) fed by hand: a stand-in source
//! on its input, a tap on its output, its stats read as the launcher reads them.

use super::wait_timeout;
use depthflow_contract::{Edge, FrameHeader, Intrinsics, Qos, StageId};
use depthflow_runtime::{Output, StageArgs, StageProcess, Tap, mono_ns, open_stats_subscriber};
use iceoryx2::prelude::{Node, ipc};
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

/// A stand-in source of `prefix`: a stage named `test-source` and its raw-depth output.
pub fn test_source(prefix: &str) -> (StageProcess, Output<u16, FrameHeader>) {
    let args = StageArgs {
        prefix: prefix.to_string(),
        ..Default::default()
    };
    let src = StageProcess::named(StageId::Ingest, "test-source", &args).unwrap();
    let out = src.output::<u16, FrameHeader>(Edge::RawDepth, 64).unwrap();
    (src, out)
}

/// An 8x8 frame header with Washington's intrinsics.
pub fn tiny_frame() -> FrameHeader {
    let mut h = FrameHeader {
        width: 8,
        height: 8,
        ..Default::default()
    };
    h.set_intrinsics(Intrinsics::WASHINGTON);
    h
}

/// Subscribers of `prefix`'s raw depth (0 while the service does not exist).
fn raw_depth_subscribers(node: &Node<ipc::Service>, prefix: &str) -> usize {
    use iceoryx2::prelude::*;
    let name: ServiceName = Edge::RawDepth
        .service_name(prefix)
        .as_str()
        .try_into()
        .unwrap();
    node.service_builder(&name)
        .publish_subscribe::<[u16]>()
        .user_header::<FrameHeader>()
        .open()
        .map(|s| s.dynamic_config().number_of_subscribers())
        .unwrap_or(0)
}

/// Waits (at most 20 s) until preprocess has subscribed to the raw depth.
pub fn wait_for_preprocess(node: &Node<ipc::Service>, prefix: &str) {
    let start = Instant::now();
    while raw_depth_subscribers(node, prefix) == 0 && start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The pixels of every frame [`malformed_sample_run`] sends: a ramp, so that a stage that
/// moves or drops pixels is seen.
pub fn ramp(n: usize) -> Vec<u16> {
    (0..n).map(|i| 1000 + i as u16).collect()
}

/// What the stage did with a good, a malformed and a good frame.
pub struct MalformedRun {
    /// The valid samples on clean depth, in arrival order (the invalid ones panic).
    pub passed: Vec<(FrameHeader, Vec<u16>)>,
    /// The stage's last stats: (frames_in, frames_out, rejected, pid), None if none came.
    pub stats: Option<(u64, u64, u64, u32)>,
    /// Its exit status after SIGTERM.
    pub exit: ExitStatus,
}

/// Feeds the preprocess stage `child` (started on `prefix` with `--stats-interval-ms 100`)
/// sequences 0, 1, 2 of [`tiny_frame`] with [`ramp`] pixels, 1 short by 14 pixels (its
/// payload does not match its header), collects what it publishes and its stats once it has
/// accounted for all three frames, then stops it with SIGTERM.
pub fn malformed_sample_run(child: &mut Child, prefix: &str) -> MalformedRun {
    let (mut src, out) = test_source(prefix);
    let node = depthflow_runtime::tool_node(&format!("{prefix}-sink"), None).unwrap();
    let tap =
        Tap::<u16, FrameHeader>::open(&node, prefix, Edge::CleanDepth, Qos::Lossless, 8).unwrap();
    let stats = open_stats_subscriber(&node, prefix).unwrap();
    let mut last = None;
    let read_stats = |last: &mut Option<(u64, u64, u64, u32)>| {
        while let Ok(Some(s)) = stats.receive() {
            let s = s.payload();
            if s.name() == "preprocess" {
                *last = Some((s.frames_in, s.frames_out, s.rejected, s.pid));
            }
        }
    };
    // Ready once it has subscribed to its input and published its first stats.
    wait_for_preprocess(&node, prefix);
    let start = Instant::now();
    while last.is_none() && start.elapsed() < Duration::from_secs(30) {
        read_stats(&mut last);
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(last.is_some(), "the preprocess stage came up");
    let pixels = ramp(64);
    for (seq, len) in [(0u64, 64usize), (1, 50), (2, 64)] {
        let mut h = tiny_frame();
        h.sequence = seq;
        h.capture_mono_ns = mono_ns();
        out.send_with(&mut src, &h, mono_ns(), len, |_, p| {
            p.copy_from_slice(&pixels[..len]);
            Ok::<(), std::convert::Infallible>(())
        })
        .unwrap();
    }
    let mut passed = vec![];
    let start = Instant::now();
    while passed.len() < 2 && start.elapsed() < Duration::from_secs(20) {
        match tap.receive().unwrap() {
            Some(Ok(s)) => passed.push((*s.user_header(), s.payload().to_vec())),
            Some(Err(e)) => panic!("preprocess published an invalid sample: {e}"),
            None => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    // Stats are sampled between frames: wait for one that counts all three.
    let settled = |s: &Option<(u64, u64, u64, u32)>| matches!(s, Some((3, done, rejected, _)) if done + rejected == 3);
    let start = Instant::now();
    while !settled(&last) && start.elapsed() < Duration::from_secs(10) {
        read_stats(&mut last);
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: signalling the caller's child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let exit = wait_timeout(child, Duration::from_secs(10)).expect("preprocess stops");
    MalformedRun {
        passed,
        stats: last,
        exit,
    }
}
