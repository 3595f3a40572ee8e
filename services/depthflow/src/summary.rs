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
    /// The process's CPU time (user + system) from the graph's start to its stop, per frame
    /// it handled: what a frame costs the stage, whatever the cores' contention did to its
    /// latency. Startup (loading a model) is left out.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cpu_ms_per_frame: Option<f64>,
    #[serde(skip)]
    pub restarts: u32,
}

impl StageSummary {
    /// Sets `cpu_ms_per_frame` from the CPU time the process had when the graph started
    /// (`base_ns`, 0 for a process started later: a restart's startup counts then).
    pub fn set_cpu_per_frame(&mut self, cpu_ns: u64, base_ns: u64) {
        let frames = self.frames_in.max(self.frames_out);
        self.cpu_ms_per_frame = (frames > 0).then(|| {
            let ms = cpu_ns.saturating_sub(base_ns) as f64 / 1e6 / frames as f64;
            (ms * 1000.0).round() / 1000.0
        });
    }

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
            cpu_ms_per_frame: None,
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

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub frames: u64,
    pub wall_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    pub stages: Vec<StageSummary>,
    pub end_to_end_ms: LatencyMs,
    /// The stages' `cpu_ms_per_frame` summed (replicas too): the graph's CPU per frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cpu_ms_per_frame: Option<f64>,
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
            "{:<12} {:>3} {:>8} {:>8} {:>8} {:>7} {:>7} {:>9} {:>9} {:>9} {:>9}",
            "stage",
            "rep",
            "pid",
            "in",
            "out",
            "drop",
            "rej",
            "p50 ms",
            "p99 ms",
            "max ms",
            "cpu ms/f"
        );
        for s in &self.stages {
            let cpu = s
                .cpu_ms_per_frame
                .map_or_else(|| "-".to_string(), |c| format!("{c:.3}"));
            eprintln!(
                "{:<12} {:>3} {:>8} {:>8} {:>8} {:>7} {:>7} {:>9.3} {:>9.3} {:>9.3} {cpu:>9}",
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
        let e = &self.end_to_end_ms;
        eprintln!(
            "end to end: p50 {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
            e.p50, e.p90, e.p99, e.max
        );
        if let Some(c) = self.cpu_ms_per_frame {
            eprintln!("stages' CPU: {c:.3} ms per frame");
        }
    }
}
