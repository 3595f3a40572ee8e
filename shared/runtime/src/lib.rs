//! The depthflow stage runtime: what every stage process shares.
//!
//! A stage implements [`Stage`] (typed input and output edges, a configuration, a per-frame
//! step) in its library's `stage.rs`; its `main.rs` is one call:
//!
//! ```ignore
//! fn main() -> anyhow::Result<()> {
//!     depthflow_runtime::run::<depthflow_preprocess::PreprocessStage>()
//! }
//! ```
//!
//! The runner parses the stage's arguments (`--stage-args`, as `depthflow up` passes them, or
//! the flags of [`StageArgs`]), opens its input edge(s) (one [`port::Port`], or [`Joined`]: two
//! by frame sequence, paired by [`Join`]) and its output, and for every frame loans the output sample, lets
//! the stage fill it in place and publishes it. The offline commands hold the same values as
//! [`OfflineStage`] trait objects and run them in turn on each frame, so offline results
//! equal live results by construction. A source (ingest) implements [`SourceStage`] and runs with
//! [`run_source`].
//!
//! What the runtime takes care of:
//! * **Event-driven loop**: a WaitSet wakes the stage on its inputs' event services and on
//!   the 1 Hz stats timer; nothing polls, so an idle stage uses ~0 % CPU.
//! * **QoS per edge**: `lossless` (no safe overflow, the publisher retries until every
//!   subscriber has room: backpressure) or `latest` (safe overflow: the newest sample replaces
//!   the oldest; the loss shows as sequence gaps, counted as `dropped`).
//! * **Replicas**: replica `i` of `n` takes the frames with `sequence % n == i` and skips the
//!   rest (a skipped sample is released at once, nothing is copied), so downstream sees every
//!   frame once.
//! * **Hop stamps and stats**: every output carries its input's header plus this stage's
//!   `(stage, replica, received, sent)` stamp; processing, queueing and end-to-end latency go
//!   into HDR histograms published with the counters, CPU time and RSS once a second.
//! * **Shutdown and recovery**: SIGINT/SIGTERM end the loop after the frame in hand (exit 0);
//!   a source also ends its stream on the launcher's end-of-stream event, so the launcher can
//!   drain the graph before it stops the stages;
//!   at start the stage removes the resources of dead nodes (a peer killed with SIGKILL) and
//!   retries opening services while a dead peer still holds their slots.

mod args;
mod clock;
mod edge;
pub mod fastmath;
mod join;
pub mod manifest;
mod pacing;
pub mod port;
pub mod relay;
mod stage;
mod stats;
mod task;

pub use args::{STAGE_ARGS_ENV, StageArgs, StageCli};
pub use clock::{mono_ns, wall_ns};
pub use edge::{
    EdgeSizing, Input, Output, Received, SourceControl, Tap, open_start_gate,
    open_stats_subscriber, send_end_of_stream, services_with_prefix, tool_node,
};
pub use join::{Held, Join, JoinLimits, Spill};
pub use pacing::Pacer;
pub use stage::{
    StageProcess, node_wait, note_termination, note_waitset_result, termination_count,
    termination_requested,
};
pub use stats::{LatencyHistogram, process_cpu_ns, process_rss_bytes};
pub use task::{
    EachInput, EdgeStore, InputFrames, Inputs, JOIN_LIMITS, JoinLive, Joined, OfflineStage,
    SourceStage, Stage, run, run_source, serve,
};

/// Starts `tracing` output on stderr, filtered by `DEPTHFLOW_LOG`, else `RUST_LOG` (the
/// Rust ecosystem's usual variable), else `info`. Colours only on a terminal (not into pipes,
/// files or journald) and never with `NO_COLOR` set. A filter that does not parse is said so
/// on stderr and `info` is used: logging must not stop a stage.
pub fn init_tracing() {
    use std::io::IsTerminal;
    let (var, asked) = match (std::env::var("DEPTHFLOW_LOG"), std::env::var("RUST_LOG")) {
        (Ok(v), _) => ("DEPTHFLOW_LOG", v),
        (Err(_), Ok(v)) => ("RUST_LOG", v),
        _ => ("", "info".to_string()),
    };
    let mut directives = asked.clone();
    // Libraries whose `info` is per-packet chatter, or whose warnings are not ours to act on
    // (RustDDS warns of every datagram over 1,500 bytes, ros2-client of an unset
    // ROS_DISTRO), are quieter unless DEPTHFLOW_LOG names them (`rustdds=info`).
    for (target, level) in [
        ("rustdds", "warn"),
        ("rustdds::network::udp_sender", "error"),
        ("ros2_client", "warn"),
        ("ros2_client::distributions", "error"),
    ] {
        if !asked.contains(target.split("::").next().unwrap_or(target)) {
            directives.push_str(&format!(",{target}={level}"));
        }
    }
    let filter = tracing_subscriber::EnvFilter::try_new(&directives).unwrap_or_else(|e| {
        eprintln!("{var}={asked:?} is not a log filter ({e}); logging at info");
        tracing_subscriber::EnvFilter::new("info")
    });
    let ansi = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
    // iceoryx2 logs through its own logger; keep it to warnings unless asked.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
}
