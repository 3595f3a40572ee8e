//! `depthflow top` and `depthflow stats`: live views of the stats service.
//!
//! Every stage replica publishes a [`StageStats`] sample once a second on `<prefix>/stats`.
//! The stats service has no event service, so both views poll it on a short timer (200 ms);
//! for a viewer that is cheap and the added delay is invisible.

use crate::remote::StatsFeed;
use anyhow::Context;
use depthflow_contract::{
    LatencySummary, STATE_FINISHED, STATE_READY, STATE_RUNNING, STATE_STOPPED, StageId, StageStats,
};
use depthflow_runtime::{mono_ns, termination_requested};
use serde_json::json;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How often the views look at the stats subscriber.
const POLL: Duration = Duration::from_millis(200);
/// `--once` collects this long: one stats period (1 s) plus margin.
const ONCE_WINDOW: Duration = Duration::from_millis(1500);
/// Rates are measured over at least this much publication time, so the extra samples a
/// stage sends on ready/stop (right after a periodic one) do not make a noisy rate.
const MIN_RATE_INTERVAL_NS: u64 = 200_000_000;
/// A replica silent this long is shown as `stale` (it publishes every second).
const STALE_NS: u64 = 3_000_000_000;

/// One replica in a view: the newest sample and the rates derived from its predecessors.
#[derive(Debug, Clone)]
struct Entry {
    latest: StageStats,
    /// The sample the current rates were measured from.
    base: StageStats,
    /// Frames out per second and CPU % over the last interval; `None` until two samples
    /// at least [`MIN_RATE_INTERVAL_NS`] apart have arrived.
    rates: Option<(f64, f64)>,
}

/// Latest stats per (stage, replica), with fps from frames_out deltas over the last interval
/// and CPU % from cpu_ns deltas over mono_ns deltas.
///
/// Until a replica has sent two samples, its fps and CPU % are the averages over its uptime
/// (`frames_out / uptime`, `cpu_ns / uptime_ns`): `stats --once` listens for only ~1.5 s and
/// may see just one sample of a replica. A new pid under the same (stage, replica, name) is
/// a restarted process and starts afresh.
#[derive(Debug, Clone, Default)]
pub struct StatsView {
    /// Keyed by (stage id, replica, name): pipeline order, then replica; the name separates
    /// external stages that share a stage id.
    entries: BTreeMap<(u16, u16, String), Entry>,
}

/// One line of a view.
#[derive(Debug, Clone, PartialEq)]
pub struct StageRow {
    pub stage: u16,
    pub name: String,
    pub replica: u16,
    pub replicas: u32,
    pub pid: u32,
    pub state: &'static str,
    pub fps: f64,
    pub frames_in: u64,
    pub frames_out: u64,
    pub dropped: u64,
    pub rejected: u64,
    pub skipped: u64,
    pub processing_p50_ms: f64,
    pub processing_p99_ms: f64,
    pub queueing_p99_ms: f64,
    pub end_to_end_p50_ms: f64,
    pub end_to_end_p99_ms: f64,
    /// Frames that contributed to `end_to_end` (0: the stage has no end-to-end latency).
    pub end_to_end_count: u64,
    pub cpu_percent: f64,
    pub rss_mb: f64,
    pub uptime_s: f64,
    /// Publication time of the newest sample, `CLOCK_MONOTONIC` ns.
    pub last_seen_ns: u64,
}

/// The graph's end-to-end latency: capture → output of the last stage in pipeline order.
#[derive(Debug, Clone, PartialEq)]
pub struct GraphLatency {
    pub stage: String,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub count: u64,
}

pub fn state_name(state: u32) -> &'static str {
    match state {
        STATE_READY => "ready",
        STATE_RUNNING => "running",
        STATE_FINISHED => "finished",
        STATE_STOPPED => "stopped",
        depthflow_contract::STATE_BLOCKED => "blocked",
        _ => "unknown",
    }
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

/// Rates from `a` to `b` (same process, `b` later).
fn rates_between(a: &StageStats, b: &StageStats) -> Option<(f64, f64)> {
    let dt = b.mono_ns.checked_sub(a.mono_ns)?;
    if dt < MIN_RATE_INTERVAL_NS {
        return None;
    }
    let frames = b.frames_out.checked_sub(a.frames_out)?;
    let cpu = b.cpu_ns.checked_sub(a.cpu_ns)?;
    let secs = dt as f64 / 1e9;
    Some((frames as f64 / secs, cpu as f64 / dt as f64 * 100.0))
}

/// Lifetime averages, for a replica seen once.
fn lifetime_rates(s: &StageStats) -> (f64, f64) {
    if s.uptime_ns == 0 {
        return (0.0, 0.0);
    }
    let secs = s.uptime_ns as f64 / 1e9;
    (
        s.frames_out as f64 / secs,
        s.cpu_ns as f64 / s.uptime_ns as f64 * 100.0,
    )
}

impl StatsView {
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes one sample. Samples older than the one held (reordered or duplicated) are
    /// ignored.
    pub fn update(&mut self, s: StageStats) {
        let key = (s.stage, s.replica, s.name());
        match self.entries.get_mut(&key) {
            Some(e) if e.latest.pid == s.pid && s.mono_ns <= e.latest.mono_ns => {}
            Some(e) if e.latest.pid == s.pid && s.frames_out >= e.latest.frames_out => {
                if let Some(r) = rates_between(&e.base, &s) {
                    e.rates = Some(r);
                    e.base = s;
                }
                e.latest = s;
            }
            _ => {
                self.entries.insert(
                    key,
                    Entry {
                        latest: s,
                        base: s,
                        rates: None,
                    },
                );
            }
        }
    }

    /// Forgets replicas whose newest sample is older than `max_age_ns` at `now_ns`.
    pub fn prune(&mut self, now_ns: u64, max_age_ns: u64) {
        self.entries
            .retain(|_, e| now_ns.saturating_sub(e.latest.mono_ns) <= max_age_ns);
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// One row per replica, in pipeline order (stage id), then replica.
    pub fn rows(&self) -> Vec<StageRow> {
        self.entries
            .values()
            .map(|e| {
                let s = &e.latest;
                let (fps, cpu) = if s.state == STATE_STOPPED {
                    (0.0, 0.0)
                } else {
                    e.rates.unwrap_or_else(|| lifetime_rates(s))
                };
                StageRow {
                    stage: s.stage,
                    name: s.name(),
                    replica: s.replica,
                    replicas: s.replicas,
                    pid: s.pid,
                    state: state_name(s.state),
                    fps,
                    frames_in: s.frames_in,
                    frames_out: s.frames_out,
                    dropped: s.dropped,
                    rejected: s.rejected,
                    skipped: s.skipped,
                    processing_p50_ms: ms(s.processing.p50_ns),
                    processing_p99_ms: ms(s.processing.p99_ns),
                    queueing_p99_ms: ms(s.queueing.p99_ns),
                    end_to_end_p50_ms: ms(s.end_to_end.p50_ns),
                    end_to_end_p99_ms: ms(s.end_to_end.p99_ns),
                    end_to_end_count: s.end_to_end.count,
                    cpu_percent: cpu,
                    rss_mb: s.rss_bytes as f64 / (1024.0 * 1024.0),
                    uptime_s: s.uptime_ns as f64 / 1e9,
                    last_seen_ns: s.mono_ns,
                }
            })
            .collect()
    }

    /// The end-to-end latency of the last pipeline stage that has measured one. Replicas
    /// cannot be merged exactly from percentiles, so with several replicas this is the
    /// worst replica's p50 and p99 (a conservative figure).
    pub fn graph_latency(&self) -> Option<GraphLatency> {
        let with_e2e = |e: &&Entry| e.latest.end_to_end.count > 0;
        let pipeline = |e: &&Entry| {
            StageId::PIPELINE
                .iter()
                .any(|p| *p as u16 == e.latest.stage)
        };
        let last = self
            .entries
            .values()
            .filter(with_e2e)
            .filter(pipeline)
            .map(|e| e.latest.stage)
            .max()?;
        let mut out: Option<GraphLatency> = None;
        for e in self.entries.values().filter(|e| e.latest.stage == last) {
            let l: &LatencySummary = &e.latest.end_to_end;
            let g = out.get_or_insert(GraphLatency {
                stage: e.latest.name(),
                p50_ms: 0.0,
                p99_ms: 0.0,
                count: 0,
            });
            g.p50_ms = g.p50_ms.max(ms(l.p50_ns));
            g.p99_ms = g.p99_ms.max(ms(l.p99_ns));
            g.count += l.count;
        }
        out
    }

    /// The `stats --json` document: `{"stages":[..], "end_to_end_ms": {..} | null}`.
    pub fn to_json(&self) -> serde_json::Value {
        let stages: Vec<serde_json::Value> = self
            .rows()
            .iter()
            .map(|r| {
                json!({
                    "stage": r.stage,
                    "name": r.name,
                    "replica": r.replica,
                    "pid": r.pid,
                    "state": r.state,
                    "fps": round3(r.fps),
                    "frames_in": r.frames_in,
                    "frames_out": r.frames_out,
                    "dropped": r.dropped,
                    "rejected": r.rejected,
                    "processing_ms": {"p50": round3(r.processing_p50_ms), "p99": round3(r.processing_p99_ms)},
                    "queueing_ms": {"p99": round3(r.queueing_p99_ms)},
                    "end_to_end_ms": {"p50": round3(r.end_to_end_p50_ms), "p99": round3(r.end_to_end_p99_ms)},
                    "cpu_percent": round3(r.cpu_percent),
                    "rss_mb": round3(r.rss_mb),
                })
            })
            .collect();
        let graph = self
            .graph_latency()
            .map(|g| json!({"stage": g.stage, "p50": round3(g.p50_ms), "p99": round3(g.p99_ms)}));
        json!({ "stages": stages, "end_to_end_ms": graph })
    }

    /// A plain-text table (for `stats` without `--json`).
    pub fn to_table(&self) -> String {
        let mut out = format!(
            "{:<12} {:>3} {:>8} {:<8} {:>7} {:>9} {:>9} {:>7} {:>7} {:>9} {:>9} {:>9} {:>6} {:>8}\n",
            "stage",
            "rep",
            "pid",
            "state",
            "fps",
            "in",
            "out",
            "dropped",
            "reject",
            "proc p50",
            "proc p99",
            "queue p99",
            "cpu%",
            "rss MB"
        );
        for r in self.rows() {
            out.push_str(&format!(
                "{:<12} {:>3} {:>8} {:<8} {:>7.1} {:>9} {:>9} {:>7} {:>7} {:>9.2} {:>9.2} {:>9.2} {:>6.1} {:>8.1}\n",
                r.name,
                r.replica,
                r.pid,
                r.state,
                r.fps,
                r.frames_in,
                r.frames_out,
                r.dropped,
                r.rejected,
                r.processing_p50_ms,
                r.processing_p99_ms,
                r.queueing_p99_ms,
                r.cpu_percent,
                r.rss_mb
            ));
        }
        match self.graph_latency() {
            Some(g) => out.push_str(&format!(
                "end to end (capture -> {} out): p50 {:.2} ms, p99 {:.2} ms\n",
                g.stage, g.p50_ms, g.p99_ms
            )),
            None => out.push_str("end to end: no frames yet\n"),
        }
        out
    }
}

/// Three decimals are plenty for ms, %, MB and fps, and keep the JSON readable.
fn round3(v: f64) -> f64 {
    if v.is_finite() {
        (v * 1000.0).round() / 1000.0
    } else {
        0.0
    }
}

/// Moves every waiting sample into the view; invalid samples are logged and skipped.
fn drain(feed: &StatsFeed, view: &mut StatsView) -> anyhow::Result<()> {
    feed.drain(|s| view.update(s))
}

/// `depthflow stats [--json] [--once] [--zenoh CONFIG]`. With `--once`: listens ~1.5 s
/// (with `--zenoh`, a little longer, for the session to connect) and prints one document
/// (JSON, or the table); otherwise prints a JSON line (or a table) every second until
/// SIGINT/SIGTERM.
pub fn stats(prefix: &str, json: bool, once: bool, zenoh: Option<&str>) -> anyhow::Result<()> {
    let feed = StatsFeed::open("depthflow-stats", prefix, zenoh)?;
    let window = if zenoh.is_some() {
        ONCE_WINDOW + Duration::from_secs(1)
    } else {
        ONCE_WINDOW
    };
    let mut view = StatsView::new();
    let print = |view: &StatsView| {
        if json {
            if once {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&view.to_json()).unwrap_or_default()
                );
            } else {
                println!("{}", view.to_json());
            }
        } else {
            println!("{}", view.to_table());
        }
    };
    let start = Instant::now();
    let mut last_print = Instant::now();
    loop {
        drain(&feed, &mut view)?;
        if once && start.elapsed() >= window {
            if view.is_empty() {
                // A script asking "is it running?" gets its answer in the exit status.
                anyhow::bail!(
                    "no stats received on `{prefix}/stats` within {:.1} s (is a pipeline running with this prefix?)",
                    window.as_secs_f64()
                );
            }
            print(&view);
            return Ok(());
        }
        if !once && last_print.elapsed() >= Duration::from_secs(1) {
            view.prune(mono_ns(), 60 * STALE_NS);
            print(&view);
            last_print = Instant::now();
        }
        if !feed.wait(POLL) {
            return Ok(());
        }
    }
}

/// Restores the terminal however `top` ends (return, `?`, panic unwinding).
struct TerminalGuard;

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

/// `depthflow top`: a live terminal view of every stage replica, refreshed each second.
/// 'q', Esc or Ctrl-C quits. No mouse capture and only the basic ANSI attributes, so it
/// works over SSH and in tmux.
pub fn top(prefix: &str, zenoh: Option<&str>) -> anyhow::Result<()> {
    let feed = StatsFeed::open("depthflow-top", prefix, zenoh)?;
    // `try_init` installs a panic hook that restores the terminal; the guard covers errors.
    let mut terminal = ratatui::try_init().context("terminal")?;
    let _guard = TerminalGuard;
    let mut view = StatsView::new();
    let mut last_draw: Option<Instant> = None;
    let mut dirty = true;
    loop {
        drain(&feed, &mut view)?;
        if dirty || last_draw.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            view.prune(mono_ns(), 60 * STALE_NS);
            terminal
                .draw(|f| render(f, prefix, &view, mono_ns()))
                .context("draw")?;
            last_draw = Some(Instant::now());
            dirty = false;
        }
        if termination_requested() {
            return Ok(());
        }
        if crossterm::event::poll(POLL).context("terminal events")? {
            use crossterm::event::{Event, KeyCode, KeyEventKind, KeyModifiers};
            match crossterm::event::read().context("terminal events")? {
                Event::Key(k) if k.kind != KeyEventKind::Release => match k.code {
                    KeyCode::Char('q') | KeyCode::Esc => return Ok(()),
                    KeyCode::Char('c') if k.modifiers.contains(KeyModifiers::CONTROL) => {
                        return Ok(());
                    }
                    _ => {}
                },
                Event::Resize(..) => dirty = true,
                _ => {}
            }
        }
    }
}

fn render(f: &mut ratatui::Frame, prefix: &str, view: &StatsView, now_ns: u64) {
    use ratatui::layout::{Constraint, Layout};
    use ratatui::style::{Modifier, Style};
    use ratatui::text::Line;
    use ratatui::widgets::{Block, Cell, Paragraph, Row, Table};

    let [head, body, foot] = Layout::vertical([
        Constraint::Length(2),
        Constraint::Min(3),
        Constraint::Length(1),
    ])
    .areas(f.area());

    let e2e = match view.graph_latency() {
        Some(g) => format!(
            "end to end (capture -> {} out): p50 {:.2} ms  p99 {:.2} ms  ({} frames)",
            g.stage, g.p50_ms, g.p99_ms, g.count
        ),
        None => "end to end: no frames yet".to_string(),
    };
    f.render_widget(
        Paragraph::new(vec![
            Line::styled(
                format!("depthflow top  prefix `{prefix}`"),
                Style::default().add_modifier(Modifier::BOLD),
            ),
            Line::from(e2e),
        ]),
        head,
    );

    let header = Row::new([
        "stage",
        "rep",
        "pid",
        "state",
        "fps",
        "in",
        "out",
        "dropped",
        "reject",
        "proc p50",
        "proc p99",
        "queue p99",
        "cpu %",
        "rss MB",
    ])
    .style(Style::default().add_modifier(Modifier::BOLD | Modifier::REVERSED));
    let rows: Vec<Row> = view
        .rows()
        .into_iter()
        .map(|r| {
            let stale = now_ns.saturating_sub(r.last_seen_ns) > STALE_NS;
            let state = if stale && r.state != "stopped" {
                "stale"
            } else {
                r.state
            };
            let row = Row::new([
                Cell::from(r.name.clone()),
                Cell::from(r.replica.to_string()),
                Cell::from(r.pid.to_string()),
                Cell::from(state),
                Cell::from(format!("{:.1}", r.fps)),
                Cell::from(r.frames_in.to_string()),
                Cell::from(r.frames_out.to_string()),
                Cell::from(r.dropped.to_string()),
                Cell::from(r.rejected.to_string()),
                Cell::from(format!("{:.2} ms", r.processing_p50_ms)),
                Cell::from(format!("{:.2} ms", r.processing_p99_ms)),
                Cell::from(format!("{:.2} ms", r.queueing_p99_ms)),
                Cell::from(format!("{:.1}", r.cpu_percent)),
                Cell::from(format!("{:.1}", r.rss_mb)),
            ]);
            if stale || r.state == "stopped" {
                row.style(Style::default().add_modifier(Modifier::DIM))
            } else {
                row
            }
        })
        .collect();
    let widths = [
        Constraint::Min(10),
        Constraint::Length(3),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(7),
        Constraint::Length(9),
        Constraint::Length(9),
        Constraint::Length(7),
        Constraint::Length(6),
        Constraint::Length(10),
        Constraint::Length(10),
        Constraint::Length(10),
        Constraint::Length(6),
        Constraint::Length(7),
    ];
    let empty = view.is_empty();
    let table = Table::new(rows, widths)
        .header(header)
        .column_spacing(1)
        .block(Block::bordered().title(if empty {
            " waiting for stats samples... "
        } else {
            " stages "
        }));
    f.render_widget(table, body);
    f.render_widget(
        Paragraph::new("q / Esc / Ctrl-C quit   fps and cpu % over the last stats interval"),
        foot,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(
        stage: StageId,
        replica: u16,
        mono_ns: u64,
        frames_out: u64,
        cpu_ns: u64,
    ) -> StageStats {
        let mut s = StageStats {
            stage: stage as u16,
            replica,
            replicas: 2,
            pid: 1000 + stage as u32,
            state: STATE_RUNNING,
            mono_ns,
            uptime_ns: mono_ns,
            frames_in: frames_out,
            frames_out,
            cpu_ns,
            rss_bytes: 64 * 1024 * 1024,
            ..Default::default()
        };
        s.set_name(stage.name());
        s
    }

    #[test]
    fn fps_and_cpu_from_two_samples() {
        let mut v = StatsView::new();
        // 1 s apart: 30 frames, 0.25 s of CPU.
        v.update(sample(
            StageId::Preprocess,
            0,
            10_000_000_000,
            300,
            2_000_000_000,
        ));
        v.update(sample(
            StageId::Preprocess,
            0,
            11_000_000_000,
            330,
            2_250_000_000,
        ));
        let rows = v.rows();
        assert_eq!(rows.len(), 1);
        assert!((rows[0].fps - 30.0).abs() < 1e-9, "{}", rows[0].fps);
        assert!(
            (rows[0].cpu_percent - 25.0).abs() < 1e-9,
            "{}",
            rows[0].cpu_percent
        );
        assert_eq!(rows[0].frames_out, 330);
        assert!((rows[0].rss_mb - 64.0).abs() < 1e-9);
        // A sample 50 ms later keeps the 1 s rate; one 2 s later measures from the last base.
        v.update(sample(
            StageId::Preprocess,
            0,
            11_050_000_000,
            400,
            2_260_000_000,
        ));
        assert!((v.rows()[0].fps - 30.0).abs() < 1e-9);
        assert_eq!(v.rows()[0].frames_out, 400);
        v.update(sample(
            StageId::Preprocess,
            0,
            13_000_000_000,
            350 + 330,
            2_250_000_000 + 1_000_000_000,
        ));
        assert!(
            (v.rows()[0].fps - 175.0).abs() < 1e-9,
            "{}",
            v.rows()[0].fps
        );
        assert!((v.rows()[0].cpu_percent - 50.0).abs() < 1e-9);
    }

    #[test]
    fn one_sample_uses_lifetime_average_and_restart_resets() {
        let mut v = StatsView::new();
        v.update(sample(
            StageId::Segment,
            0,
            4_000_000_000,
            40,
            1_000_000_000,
        ));
        let r = &v.rows()[0];
        assert!((r.fps - 10.0).abs() < 1e-9);
        assert!((r.cpu_percent - 25.0).abs() < 1e-9);
        // Same key, new pid, counters from zero: a restarted process, not a negative rate.
        let mut s = sample(StageId::Segment, 0, 6_000_000_000, 5, 100_000_000);
        s.pid = 77;
        s.uptime_ns = 1_000_000_000;
        v.update(s);
        let r = &v.rows()[0];
        assert_eq!(r.pid, 77);
        assert!((r.fps - 5.0).abs() < 1e-9);
        // An older sample is ignored.
        let mut old = sample(StageId::Segment, 0, 5_500_000_000, 6, 100_000_000);
        old.pid = 77;
        v.update(old);
        assert_eq!(v.rows()[0].frames_out, 5);
    }

    #[test]
    fn rows_in_pipeline_then_replica_order() {
        let mut v = StatsView::new();
        v.update(sample(StageId::Classify, 0, 1_000_000_000, 1, 0));
        v.update(sample(StageId::Segment, 1, 1_000_000_000, 1, 0));
        v.update(sample(StageId::Ingest, 0, 1_000_000_000, 1, 0));
        v.update(sample(StageId::Segment, 0, 1_000_000_000, 1, 0));
        v.update(sample(StageId::Reduce, 0, 1_000_000_000, 1, 0));
        let order: Vec<(String, u16)> = v.rows().into_iter().map(|r| (r.name, r.replica)).collect();
        let want: Vec<(String, u16)> = [
            ("ingest", 0),
            ("segment", 0),
            ("segment", 1),
            ("reduce", 0),
            ("classify", 0),
        ]
        .into_iter()
        .map(|(n, r)| (n.to_string(), r))
        .collect();
        assert_eq!(order, want);
    }

    #[test]
    fn json_shape_and_graph_latency() {
        let mut v = StatsView::new();
        let mut a = sample(StageId::Preprocess, 0, 1_000_000_000, 10, 0);
        a.processing.p50_ns = 2_000_000;
        a.processing.p99_ns = 5_500_000;
        a.queueing.p99_ns = 300_000;
        a.end_to_end = LatencySummary {
            count: 10,
            p50_ns: 4_000_000,
            p99_ns: 9_000_000,
            ..Default::default()
        };
        let mut b = sample(StageId::Segment, 0, 1_000_000_000, 10, 0);
        b.end_to_end = LatencySummary {
            count: 10,
            p50_ns: 20_000_000,
            p99_ns: 40_000_000,
            ..Default::default()
        };
        let mut c = sample(StageId::Segment, 1, 1_000_000_000, 10, 0);
        c.end_to_end = LatencySummary {
            count: 8,
            p50_ns: 25_000_000,
            p99_ns: 35_000_000,
            ..Default::default()
        };
        for s in [c, a, b] {
            v.update(s);
        }
        let j = v.to_json();
        let stages = j["stages"].as_array().unwrap();
        assert_eq!(stages.len(), 3);
        let p = &stages[0];
        assert_eq!(p["name"], "preprocess");
        assert_eq!(p["replica"], 0);
        assert_eq!(p["pid"], 1002);
        assert_eq!(p["state"], "running");
        assert_eq!(p["fps"], 10.0);
        assert_eq!(p["frames_in"], 10);
        assert_eq!(p["frames_out"], 10);
        assert_eq!(p["dropped"], 0);
        assert_eq!(p["rejected"], 0);
        assert_eq!(p["processing_ms"]["p50"], 2.0);
        assert_eq!(p["processing_ms"]["p99"], 5.5);
        assert_eq!(p["queueing_ms"]["p99"], 0.3);
        assert_eq!(p["end_to_end_ms"]["p50"], 4.0);
        assert_eq!(p["end_to_end_ms"]["p99"], 9.0);
        assert_eq!(p["cpu_percent"], 0.0);
        assert_eq!(p["rss_mb"], 64.0);
        assert_eq!(stages[1]["name"], "segment");
        assert_eq!(stages[2]["replica"], 1);
        // The graph's latency is the last stage's, worst replica.
        assert_eq!(j["end_to_end_ms"]["stage"], "segment");
        assert_eq!(j["end_to_end_ms"]["p50"], 25.0);
        assert_eq!(j["end_to_end_ms"]["p99"], 40.0);
        let g = v.graph_latency().unwrap();
        assert_eq!(g.count, 18);
        // It round-trips as text, and an empty view is `{"stages":[], "end_to_end_ms":null}`.
        let text = j.to_string();
        assert_eq!(serde_json::from_str::<serde_json::Value>(&text).unwrap(), j);
        let e = StatsView::new().to_json();
        assert_eq!(e["stages"].as_array().unwrap().len(), 0);
        assert!(e["end_to_end_ms"].is_null());
        assert!(v.to_table().contains("segment"));
    }

    #[test]
    fn stopped_replica_reports_zero_rate_and_prune_forgets_old() {
        let mut v = StatsView::new();
        v.update(sample(StageId::Reduce, 0, 1_000_000_000, 10, 0));
        let mut s = sample(StageId::Reduce, 0, 2_000_000_000, 20, 0);
        s.state = STATE_STOPPED;
        v.update(s);
        assert_eq!(v.rows()[0].fps, 0.0);
        assert_eq!(v.rows()[0].state, "stopped");
        v.prune(10_000_000_000, 5_000_000_000);
        assert!(v.is_empty());
    }
}
