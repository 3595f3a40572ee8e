//! The run summary (`--summary-json`) and its console form.

use depthflow_contract::{LatencySummary, StageId, StageStats};
use serde::Serialize;

#[derive(Debug, Clone, Copy, Serialize, Default, PartialEq)]
pub struct LatencyMs {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub max: f64,
}

impl From<&LatencySummary> for LatencyMs {
    fn from(s: &LatencySummary) -> Self {
        let ms = |ns: u64| (ns as f64 / 1e6 * 1000.0).round() / 1000.0;
        LatencyMs {
            p50: ms(s.p50_ns),
            p90: ms(s.p90_ns),
            p99: ms(s.p99_ns),
            max: ms(s.max_ns),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct StageSummary {
    pub name: String,
    pub replica: u16,
    pub pid: u32,
    pub frames_in: u64,
    pub frames_out: u64,
    pub dropped: u64,
    pub rejected: u64,
    /// Processing time (received → sent).
    pub latency_ms: LatencyMs,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub queue_ms: Option<LatencyMs>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cpu_percent: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rss_mb: Option<f64>,
    #[serde(skip)]
    pub restarts: u32,
}

impl StageSummary {
    pub fn from_stats(s: &StageStats, with_resources: bool) -> Self {
        let uptime_s = s.uptime_ns as f64 / 1e9;
        StageSummary {
            name: s.name(),
            replica: s.replica,
            pid: s.pid,
            frames_in: s.frames_in,
            frames_out: s.frames_out,
            dropped: s.dropped,
            rejected: s.rejected,
            latency_ms: (&s.processing).into(),
            queue_ms: with_resources.then(|| (&s.queueing).into()),
            cpu_percent: with_resources.then(|| {
                if uptime_s > 0.0 {
                    (s.cpu_ns as f64 / 1e9 / uptime_s * 1000.0).round() / 10.0
                } else {
                    0.0
                }
            }),
            rss_mb: with_resources.then(|| (s.rss_bytes as f64 / 1e6 * 10.0).round() / 10.0),
            restarts: 0,
        }
    }

    pub fn order_key(&self) -> (u16, u16) {
        (
            StageId::from_name(&self.name)
                .map(|s| s as u16)
                .unwrap_or(u16::MAX),
            self.replica,
        )
    }
}

/// A `[[node]]` of the run: its last process, restarts, why it ended before the graph did
/// (if it did), and its counters if it published stats.
#[derive(Debug, Clone, Serialize)]
pub struct NodeSummary {
    pub name: String,
    pub pid: u32,
    pub restarts: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ended: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stats: Option<StageSummary>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub frames: u64,
    pub wall_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    pub stages: Vec<StageSummary>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub nodes: Vec<NodeSummary>,
    pub end_to_end_ms: LatencyMs,
}

impl Summary {
    pub fn print(&self) {
        eprintln!(
            "\n{} frames in {:.2} s ({:.1} fps)",
            self.frames,
            self.wall_s,
            if self.wall_s > 0.0 {
                self.frames as f64 / self.wall_s
            } else {
                0.0
            }
        );
        eprintln!(
            "{:<12} {:>3} {:>8} {:>8} {:>8} {:>7} {:>7} {:>9} {:>9} {:>9}",
            "stage", "rep", "pid", "in", "out", "drop", "rej", "p50 ms", "p99 ms", "max ms"
        );
        for s in &self.stages {
            eprintln!(
                "{:<12} {:>3} {:>8} {:>8} {:>8} {:>7} {:>7} {:>9.3} {:>9.3} {:>9.3}",
                s.name,
                s.replica,
                s.pid,
                s.frames_in,
                s.frames_out,
                s.dropped,
                s.rejected,
                s.latency_ms.p50,
                s.latency_ms.p99,
                s.latency_ms.max
            );
        }
        for n in &self.nodes {
            let counts = n
                .stats
                .as_ref()
                .map(|s| {
                    format!(
                        ", in {} out {} dropped {}",
                        s.frames_in, s.frames_out, s.dropped
                    )
                })
                .unwrap_or_default();
            eprintln!(
                "node {} (pid {}, {} restarts{counts}){}",
                n.name,
                n.pid,
                n.restarts,
                n.ended
                    .as_deref()
                    .map(|e| format!(": {e}"))
                    .unwrap_or_default()
            );
        }
        let e = &self.end_to_end_ms;
        eprintln!(
            "end to end: p50 {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
            e.p50, e.p90, e.p99, e.max
        );
    }
}
