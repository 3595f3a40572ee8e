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
    /// The newest process.
    pub pid: u32,
    /// Frames in/out/dropped/rejected: summed over every process the replica ran in.
    pub frames_in: u64,
    pub frames_out: u64,
    pub dropped: u64,
    pub rejected: u64,
    /// Processing time (received → sent); over all processes (see [`StageSummary::merge`]).
    pub latency_ms: LatencyMs,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub queue_ms: Option<LatencyMs>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cpu_percent: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rss_mb: Option<f64>,
    /// The process's CPU time (user + system) from the graph's start to its stop, per frame
    /// it handled: what a frame costs the stage, whatever the cores' contention did to its
    /// latency. Startup (loading a model) is left out; a restarted replica's later processes
    /// count whole (their start-up is what the restart cost).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cpu_ms_per_frame: Option<f64>,
    pub restarts: u32,
    /// Every process of this replica, first to newest.
    pub incarnations: Vec<Incarnation>,
}

/// One process of a stage replica: its counts (as its last stats sample gave them) and how
/// it ended.
#[derive(Debug, Clone, Serialize, Default)]
pub struct Incarnation {
    pub pid: u32,
    pub frames_in: u64,
    pub frames_out: u64,
    pub dropped: u64,
    pub rejected: u64,
    /// Seconds after the graph was up (negative: during start-up).
    pub started_s: f64,
    /// When it reported running, if it did.
    pub ready_s: Option<f64>,
    /// `running`, `stopped`, or why it ended: `exited (signal 9 ...)`, `watchdog: ...`.
    pub end: String,
    /// An end the launcher did not ask for: the highest sequence that had reached the
    /// graph's end when it was noticed (the frames lost to it lie about there).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ended_at_sequence: Option<u64>,
    /// From the end being noticed to its replacement reporting running, ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replaced_in_ms: Option<f64>,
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
            incarnations: Vec::new(),
        }
    }

    /// The entry of a replica that ran in several processes: `stats` (each process's last
    /// sample, oldest first, with its [`Incarnation`] record) summed; the resources are the
    /// newest process's. A process's latency histogram dies with it, so with more than one
    /// process the latency comes from `hops`: the processing times (sent minus received)
    /// this replica stamped on the frames that reached the graph's end, in every process.
    /// `cpu_base` is each process's CPU time (ns) when the frames started; a process not in
    /// it started later and counts whole.
    pub fn merge(
        stats: &[(Option<StageStats>, Incarnation)],
        hops: Option<&LatencySummary>,
        with_resources: bool,
        cpu_base: &std::collections::BTreeMap<u32, u64>,
    ) -> Option<Self> {
        let newest = stats.iter().rev().find_map(|(s, _)| s.as_ref())?;
        let mut out = StageSummary::from_stats(newest, with_resources);
        out.pid = stats.last().map(|(_, i)| i.pid).unwrap_or(out.pid);
        out.frames_in = stats.iter().map(|(_, i)| i.frames_in).sum();
        out.frames_out = stats.iter().map(|(_, i)| i.frames_out).sum();
        out.dropped = stats.iter().map(|(_, i)| i.dropped).sum();
        out.rejected = stats.iter().map(|(_, i)| i.rejected).sum();
        out.restarts = stats.len().saturating_sub(1) as u32;
        if stats.len() > 1
            && let Some(h) = hops.filter(|h| h.count > 0)
        {
            out.latency_ms = h.into();
        }
        if with_resources {
            let cpu_ns: u64 = stats
                .iter()
                .filter_map(|(s, _)| s.as_ref())
                .map(|s| {
                    s.cpu_ns
                        .saturating_sub(cpu_base.get(&s.pid).copied().unwrap_or(0))
                })
                .sum();
            out.set_cpu_per_frame(cpu_ns, 0);
        }
        out.incarnations = stats.iter().map(|(_, i)| i.clone()).collect();
        Some(out)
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
/// (if it did), and its counters (summed over its processes) if it published stats.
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

/// Which sequences reached the graph's end. The source numbers its frames 0, 1, 2, ...
/// (a restarted source goes on from where its predecessor stopped), so a sequence below the
/// last that never arrived is a frame lost on the way (or rejected: see the stages' counts).
#[derive(Debug, Clone, Serialize, Default, PartialEq)]
pub struct Sequences {
    pub first: Option<u64>,
    pub last: Option<u64>,
    pub received: u64,
    /// Sequences between `first` and `last` that never arrived.
    pub missing: u64,
    /// The missing ones as inclusive ranges (the first 100).
    pub missing_ranges: Vec<[u64; 2]>,
}

/// The set of sequences seen, as disjoint inclusive ranges.
#[derive(Debug, Clone, Default)]
pub struct SequenceSet {
    ranges: std::collections::BTreeMap<u64, u64>,
    count: u64,
}

impl SequenceSet {
    pub fn insert(&mut self, q: u64) {
        if let Some((_, &b)) = self.ranges.range(..=q).next_back()
            && q <= b
        {
            return;
        }
        self.count += 1;
        let mut start = q;
        if let Some((&a, &b)) = self.ranges.range(..q).next_back()
            && b + 1 == q
        {
            start = a;
        }
        let end = q
            .checked_add(1)
            .and_then(|n| self.ranges.remove(&n))
            .unwrap_or(q);
        self.ranges.insert(start, end);
    }

    pub fn highest(&self) -> Option<u64> {
        self.ranges.values().next_back().copied()
    }

    pub fn summary(&self) -> Sequences {
        let first = self.ranges.keys().next().copied();
        let last = self.highest();
        let mut missing_ranges = Vec::new();
        let mut missing = 0;
        let mut prev: Option<u64> = None;
        for (&a, &b) in &self.ranges {
            if let Some(p) = prev {
                missing += a - p - 1;
                if missing_ranges.len() < 100 {
                    missing_ranges.push([p + 1, a - 1]);
                }
            }
            prev = Some(b);
        }
        Sequences {
            first,
            last,
            received: self.count,
            missing,
            missing_ranges,
        }
    }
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
    pub sequences: Sequences,
    /// What went wrong (a stage the restart policy gave up on, one that did not stop
    /// cleanly, a start-up that failed); empty on a clean run. `up` exits non-zero then,
    /// after writing the summary.
    pub failures: Vec<String>,
    /// Every stage process's RSS, open fds and CPU time over the run (`bench --soak`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resources: Option<Vec<crate::soak::ResourceSample>>,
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
            "{:<12} {:>3} {:>8} {:>4} {:>8} {:>8} {:>7} {:>7} {:>9} {:>9} {:>9} {:>9}",
            "stage",
            "rep",
            "pid",
            "rst",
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
                "{:<12} {:>3} {:>8} {:>4} {:>8} {:>8} {:>7} {:>7} {:>9.3} {:>9.3} {:>9.3} {cpu:>9}",
                s.name,
                s.replica,
                s.pid,
                s.restarts,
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
        if self.sequences.missing > 0 {
            eprintln!(
                "{} of the source's sequences {}..={} never reached the end",
                self.sequences.missing,
                self.sequences.first.unwrap_or(0),
                self.sequences.last.unwrap_or(0)
            );
        }
        for f in &self.failures {
            eprintln!("failure: {f}");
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_set_counts_gaps() {
        let mut s = SequenceSet::default();
        for q in [0, 1, 2, 5, 3, 9, 7, 8, 2, 12] {
            s.insert(q);
        }
        let m = s.summary();
        assert_eq!((m.first, m.last, m.received), (Some(0), Some(12), 9));
        assert_eq!(m.missing, 4);
        assert_eq!(m.missing_ranges, vec![[4, 4], [6, 6], [10, 11]]);
        assert_eq!(SequenceSet::default().summary(), Sequences::default());
    }

    #[test]
    fn a_restarted_replica_sums_its_processes() {
        let mut a = StageStats {
            pid: 10,
            frames_in: 100,
            frames_out: 98,
            rejected: 1,
            ..Default::default()
        };
        a.set_name("segment");
        let mut b = a;
        b.pid = 11;
        b.frames_in = 50;
        b.frames_out = 50;
        b.rejected = 0;
        let inc = |s: &StageStats, end: &str| Incarnation {
            pid: s.pid,
            frames_in: s.frames_in,
            frames_out: s.frames_out,
            dropped: s.dropped,
            rejected: s.rejected,
            end: end.into(),
            ..Default::default()
        };
        let hops = LatencySummary {
            count: 148,
            p50_ns: 2_000_000,
            ..Default::default()
        };
        let m = StageSummary::merge(
            &[(Some(a), inc(&a, "exited")), (Some(b), inc(&b, "stopped"))],
            Some(&hops),
            false,
            &Default::default(),
        )
        .unwrap();
        assert_eq!(
            (m.pid, m.frames_in, m.frames_out, m.rejected),
            (11, 150, 148, 1)
        );
        assert_eq!((m.restarts, m.incarnations.len()), (1, 2));
        assert_eq!(m.latency_ms.p50, 2.0);
        // one process: its own figures
        let one = StageSummary::merge(
            &[(Some(b), inc(&b, "stopped"))],
            Some(&hops),
            false,
            &Default::default(),
        )
        .unwrap();
        assert_eq!((one.restarts, one.latency_ms.p50), (0, 0.0));
    }
}
