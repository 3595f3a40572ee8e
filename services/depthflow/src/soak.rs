//! `depthflow bench --soak DURATION`: the graph run for a long time (lossless, a looped
//! recording at a fixed rate), every stage process's resident memory, open file descriptors
//! and CPU time read from `/proc` once a minute, and at the end what grew: RSS from the
//! first sample after warm-up to the last, fds, services left behind, frames dropped.

use crate::launch::{self, UpOptions};
use crate::summary::Summary;
use anyhow::{Context, bail};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// One reading of one stage process.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ResourceSample {
    /// Seconds since the graph was up.
    pub t_s: f64,
    pub stage: String,
    pub replica: u16,
    pub pid: u32,
    pub rss_mb: f64,
    pub fds: u64,
    /// User + system CPU time so far, seconds.
    pub cpu_s: f64,
}

impl ResourceSample {
    /// Reads `/proc/<pid>` (None if the process is gone).
    pub fn read(t_s: f64, stage: &str, replica: u16, pid: u32) -> Option<ResourceSample> {
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
        let rss_kb: f64 = status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())?;
        let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        // fields after the `(comm)`: state is field 3, utime 14, stime 15
        let rest = &stat[stat.rfind(')')? + 2..];
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
        // SAFETY: sysconf has no preconditions.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
        Some(ResourceSample {
            t_s,
            stage: stage.to_string(),
            replica,
            pid,
            rss_mb: (rss_kb / 1024.0 * 100.0).round() / 100.0,
            fds,
            cpu_s: (ticks / hz * 100.0).round() / 100.0,
        })
    }
}

/// What one stage replica's samples show.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Growth {
    pub stage: String,
    pub replica: u16,
    /// RSS at the first sample after warm-up and at the last, MB.
    pub rss_start_mb: f64,
    pub rss_end_mb: f64,
    pub rss_max_mb: f64,
    pub rss_growth_percent: f64,
    pub fds_min: u64,
    pub fds_max: u64,
    /// Mean CPU use between the first and the last sample, % of one core.
    pub cpu_percent: f64,
    /// Processes seen (more than one: it was restarted).
    pub pids: usize,
}

/// Per stage replica, over the samples from `warmup_s` on (the first minute fills caches,
/// pools and the allocator's arenas).
pub fn growth(samples: &[ResourceSample], warmup_s: f64) -> Vec<Growth> {
    let mut by: BTreeMap<(u16, String, u16), Vec<&ResourceSample>> = BTreeMap::new();
    for s in samples {
        let order = depthflow_contract::StageId::from_name(&s.stage).map_or(u16::MAX, |i| i as u16);
        by.entry((order, s.stage.clone(), s.replica))
            .or_default()
            .push(s);
    }
    by.into_iter()
        .filter_map(|((_, stage, replica), all)| {
            let pids = all
                .iter()
                .map(|s| s.pid)
                .collect::<std::collections::BTreeSet<_>>()
                .len();
            let warm: Vec<&&ResourceSample> = all.iter().filter(|s| s.t_s >= warmup_s).collect();
            let v = if warm.len() >= 2 {
                warm
            } else {
                all.iter().collect()
            };
            let (first, last) = (v.first()?, v.last()?);
            let dt = last.t_s - first.t_s;
            let cpu = if dt > 0.0 && first.pid == last.pid {
                (last.cpu_s - first.cpu_s) / dt * 100.0
            } else {
                0.0
            };
            let r = |x: f64| (x * 100.0).round() / 100.0;
            Some(Growth {
                stage,
                replica,
                rss_start_mb: first.rss_mb,
                rss_end_mb: last.rss_mb,
                rss_max_mb: v.iter().map(|s| s.rss_mb).fold(0.0, f64::max),
                rss_growth_percent: if first.rss_mb > 0.0 {
                    r((last.rss_mb - first.rss_mb) / first.rss_mb * 100.0)
                } else {
                    0.0
                },
                fds_min: v.iter().map(|s| s.fds).min().unwrap_or(0),
                fds_max: v.iter().map(|s| s.fds).max().unwrap_or(0),
                cpu_percent: r(cpu),
                pids,
            })
        })
        .collect()
}

/// `DURATION` as `90s`, `30m`, `2h` or plain seconds.
pub fn parse_duration(s: &str) -> anyhow::Result<Duration> {
    let s = s.trim();
    let (num, unit) = match s.find(|c: char| !c.is_ascii_digit() && c != '.') {
        Some(i) => (&s[..i], &s[i..]),
        None => (s, "s"),
    };
    let v: f64 = num
        .parse()
        .with_context(|| format!("duration `{s}`: expected e.g. 90s, 30m, 2h"))?;
    let secs = match unit {
        "s" => v,
        "m" | "min" => v * 60.0,
        "h" => v * 3600.0,
        other => bail!("duration `{s}`: unknown unit `{other}` (s, m, h)"),
    };
    if !(secs.is_finite() && secs > 0.0) {
        bail!("duration `{s}` must be positive");
    }
    Ok(Duration::from_secs_f64(secs))
}

/// The soak report (`--json`).
#[derive(Debug, Serialize)]
pub struct SoakReport {
    pub source: String,
    pub rate: String,
    pub duration_s: f64,
    pub sample_every_s: f64,
    pub frames: u64,
    pub fps: f64,
    /// Frames dropped or rejected by any stage, and sequences that never reached the end.
    pub dropped: u64,
    pub rejected: u64,
    pub missing_sequences: u64,
    pub restarts: u32,
    /// Services of the run's prefix left after the stop.
    pub stale_services: Vec<String>,
    pub growth: Vec<Growth>,
    pub summary: Summary,
}

#[allow(clippy::too_many_arguments)]
pub fn soak(
    duration: Duration,
    source: &str,
    rate: &str,
    manifest: Option<PathBuf>,
    model: Option<PathBuf>,
    json: Option<&Path>,
    prefix: Option<String>,
    sample_every: Duration,
    preload: bool,
) -> anyhow::Result<SoakReport> {
    // As `bench`: a finite source decoded into memory first costs what a sensor would.
    let spec = if preload {
        crate::commands::bench_source(source)
    } else {
        source.to_string()
    };
    let source = spec.as_str();
    let manifest = match manifest {
        Some(p) => depthflow_runtime::manifest::Manifest::load(&p)?,
        None => launch::default_manifest()?,
    };
    let model = match model {
        Some(m) => Some(m),
        None if manifest.stages.len() > 3 => Some(crate::commands::default_model()?),
        None => None,
    };
    let prefix = prefix.unwrap_or_else(|| format!("soak{}", std::process::id()));
    let iox = manifest.pipeline.iceoryx2_config.clone();
    let opts = UpOptions {
        source: Some(source.to_string()),
        looping: true,
        rate: Some(rate.to_string()),
        qos: Some(depthflow_contract::Qos::Lossless),
        prefix: Some(prefix.clone()),
        with_resources: true,
        model,
        run_for: Some(duration),
        sample_every: Some(sample_every),
        ready_timeout: Some(Duration::from_secs(if preload { 900 } else { 60 })),
        ..Default::default()
    };
    eprintln!(
        "soak: {source} at {rate} Hz for {:.0} s, resources every {:.0} s",
        duration.as_secs_f64(),
        sample_every.as_secs_f64()
    );
    let summary = launch::up(manifest, &opts)?;
    let stale_services = depthflow_runtime::services_with_prefix(&prefix, iox.as_deref())?;
    let samples = summary.resources.clone().unwrap_or_default();
    let report = SoakReport {
        source: source.to_string(),
        rate: rate.to_string(),
        duration_s: summary.wall_s,
        sample_every_s: sample_every.as_secs_f64(),
        frames: summary.frames,
        fps: summary.fps.unwrap_or(0.0),
        dropped: summary.stages.iter().map(|s| s.dropped).sum(),
        rejected: summary.stages.iter().map(|s| s.rejected).sum(),
        missing_sequences: summary.sequences.missing,
        restarts: summary.stages.iter().map(|s| s.restarts).sum(),
        stale_services,
        growth: growth(&samples, sample_every.as_secs_f64().min(60.0)),
        summary,
    };
    if let Some(p) = json {
        std::fs::write(p, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("write {}", p.display()))?;
    }
    Ok(report)
}

pub fn print(r: &SoakReport) {
    r.summary.print();
    eprintln!(
        "\nsoak: {} frames in {:.0} s ({:.2} fps), dropped {}, rejected {}, missing {}, restarts {}, stale services {}",
        r.frames,
        r.duration_s,
        r.fps,
        r.dropped,
        r.rejected,
        r.missing_sequences,
        r.restarts,
        r.stale_services.len()
    );
    eprintln!(
        "{:<12} {:>3} {:>10} {:>10} {:>10} {:>8} {:>9} {:>7}",
        "stage", "rep", "rss start", "rss end", "growth %", "fds", "cpu %", "pids"
    );
    for g in &r.growth {
        eprintln!(
            "{:<12} {:>3} {:>10.1} {:>10.1} {:>10.2} {:>8} {:>9.1} {:>7}",
            g.stage,
            g.replica,
            g.rss_start_mb,
            g.rss_end_mb,
            g.rss_growth_percent,
            if g.fds_min == g.fds_max {
                g.fds_min.to_string()
            } else {
                format!("{}-{}", g.fds_min, g.fds_max)
            },
            g.cpu_percent,
            g.pids
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(t: f64, stage: &str, rss: f64, fds: u64, cpu: f64) -> ResourceSample {
        ResourceSample {
            t_s: t,
            stage: stage.into(),
            replica: 0,
            pid: 7,
            rss_mb: rss,
            fds,
            cpu_s: cpu,
        }
    }

    #[test]
    fn growth_after_warm_up() {
        let v = vec![
            s(0.0, "segment", 10.0, 20, 0.0),
            s(60.0, "segment", 16.0, 22, 30.0),
            s(120.0, "segment", 16.4, 22, 60.0),
            s(180.0, "segment", 16.8, 22, 90.0),
            s(0.0, "ingest", 5.0, 9, 0.0),
            s(60.0, "ingest", 5.0, 9, 6.0),
            s(120.0, "ingest", 5.0, 9, 12.0),
        ];
        let g = growth(&v, 60.0);
        assert_eq!(g[0].stage, "ingest");
        assert_eq!((g[0].rss_growth_percent, g[0].cpu_percent), (0.0, 10.0));
        assert_eq!(g[1].stage, "segment");
        assert_eq!((g[1].rss_start_mb, g[1].rss_end_mb), (16.0, 16.8));
        assert_eq!(g[1].rss_growth_percent, 5.0);
        assert_eq!(
            (g[1].fds_min, g[1].fds_max, g[1].cpu_percent),
            (22, 22, 50.0)
        );
    }

    #[test]
    fn durations() {
        assert_eq!(parse_duration("90s").unwrap(), Duration::from_secs(90));
        assert_eq!(parse_duration("30m").unwrap(), Duration::from_secs(1800));
        assert_eq!(parse_duration("2h").unwrap(), Duration::from_secs(7200));
        assert_eq!(parse_duration("45").unwrap(), Duration::from_secs(45));
        assert!(parse_duration("30x").is_err());
        assert!(parse_duration("0").is_err());
        assert!(parse_duration("m").is_err());
    }

    #[test]
    fn reads_this_process() {
        let r = ResourceSample::read(0.0, "test", 0, std::process::id()).unwrap();
        assert!(r.rss_mb > 0.0 && r.fds >= 3, "{r:?}");
    }
}
