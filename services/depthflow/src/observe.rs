//! Prometheus exposition of the stats service (`--metrics ADDR` on `up` and `demo`).
//!
//! Metric names follow the Prometheus conventions: base units (seconds, bytes), `_total` for
//! counters, one family per quantity with `stage` and `replica` labels:
//! `depthflow_frames_in_total`, `depthflow_frames_out_total`, `depthflow_frames_dropped_total`,
//! `depthflow_frames_rejected_total`, `depthflow_cpu_seconds_total`,
//! `depthflow_resident_memory_bytes`, and histograms `depthflow_stage_processing_seconds`,
//! `depthflow_stage_queueing_seconds`, `depthflow_end_to_end_seconds` (the last per graph, as
//! measured where the last stage's output arrives).

use anyhow::Context;
use depthflow_contract::{LATENCY_BUCKETS_MS, LatencySummary, StageStats};
use depthflow_runtime::LatencyHistogram;
use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, NoLabelSet};
use prometheus_client::metrics::MetricType;
use prometheus_client::registry::{Registry, Unit};
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener};
use std::sync::{Arc, Mutex};

#[derive(Debug, Default)]
struct Snapshot {
    stats: Vec<StageStats>,
    end_to_end: LatencySummary,
}

#[derive(Debug)]
struct GraphCollector(Arc<Mutex<Snapshot>>);

fn cumulative(s: &LatencySummary) -> Vec<(f64, u64)> {
    let mut acc = 0;
    let mut out: Vec<(f64, u64)> = LATENCY_BUCKETS_MS
        .iter()
        .zip(s.buckets.iter())
        .map(|(ms, c)| {
            acc += c;
            (ms / 1000.0, acc)
        })
        .collect();
    out.push((f64::INFINITY, s.count));
    out
}

fn histogram(
    enc: &mut prometheus_client::encoding::MetricEncoder<'_>,
    s: &LatencySummary,
) -> std::fmt::Result {
    enc.encode_histogram::<NoLabelSet>(s.sum_ns as f64 / 1e9, s.count, &cumulative(s), None)
}

impl Collector for GraphCollector {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let snap = match self.0.lock() {
            Ok(s) => s,
            Err(p) => p.into_inner(),
        };
        let labels = |s: &StageStats| {
            vec![
                ("stage".to_string(), s.name()),
                ("replica".to_string(), s.replica.to_string()),
            ]
        };
        type Get = fn(&StageStats) -> u64;
        let counters: [(&str, &str, Get); 4] = [
            ("depthflow_frames_in", "Frames received by the stage", |s| {
                s.frames_in
            }),
            (
                "depthflow_frames_out",
                "Frames published by the stage",
                |s| s.frames_out,
            ),
            (
                "depthflow_frames_dropped",
                "Frames lost before the stage (latest QoS)",
                |s| s.dropped,
            ),
            (
                "depthflow_frames_rejected",
                "Frames that failed validation or processing",
                |s| s.rejected,
            ),
        ];
        for (name, help, get) in counters {
            let mut m = encoder.encode_descriptor(name, help, None, MetricType::Counter)?;
            for s in &snap.stats {
                let l = labels(s);
                m.encode_family(&l)?
                    .encode_counter::<NoLabelSet, _, u64>(&get(s), None)?;
            }
        }
        let mut m = encoder.encode_descriptor(
            "depthflow_cpu",
            "CPU time of the stage process",
            Some(&Unit::Seconds),
            MetricType::Counter,
        )?;
        for s in &snap.stats {
            let l = labels(s);
            m.encode_family(&l)?
                .encode_counter::<NoLabelSet, _, u64>(&(s.cpu_ns as f64 / 1e9), None)?;
        }
        let mut m = encoder.encode_descriptor(
            "depthflow_resident_memory",
            "Resident set size of the stage process",
            Some(&Unit::Bytes),
            MetricType::Gauge,
        )?;
        for s in &snap.stats {
            let l = labels(s);
            m.encode_family(&l)?.encode_gauge(&(s.rss_bytes as i64))?;
        }
        type Hist = fn(&StageStats) -> &LatencySummary;
        let hists: [(&str, &str, Hist); 2] = [
            (
                "depthflow_stage_processing",
                "Time from taking a frame to publishing its output",
                |s| &s.processing,
            ),
            (
                "depthflow_stage_queueing",
                "Time from the upstream publish to this stage taking the frame",
                |s| &s.queueing,
            ),
        ];
        for (name, help, get) in hists {
            let mut m = encoder.encode_descriptor(
                name,
                help,
                Some(&Unit::Seconds),
                MetricType::Histogram,
            )?;
            for s in &snap.stats {
                let l = labels(s);
                histogram(&mut m.encode_family(&l)?, get(s))?;
            }
        }
        let mut m = encoder.encode_descriptor(
            "depthflow_end_to_end",
            "Capture to arrival of the last stage's output",
            Some(&Unit::Seconds),
            MetricType::Histogram,
        )?;
        histogram(&mut m, &snap.end_to_end)?;
        Ok(())
    }
}

/// A small HTTP server answering `GET /metrics`.
pub struct MetricsServer {
    snapshot: Arc<Mutex<Snapshot>>,
}

impl MetricsServer {
    pub fn start(addr: SocketAddr) -> anyhow::Result<MetricsServer> {
        if !addr.ip().is_loopback() {
            tracing::warn!("metrics on {addr}: reachable from other machines");
        }
        let listener = TcpListener::bind(addr).with_context(|| format!("bind metrics {addr}"))?;
        let addr = listener.local_addr()?;
        let snapshot = Arc::new(Mutex::new(Snapshot::default()));
        let mut registry = Registry::default();
        registry.register_collector(Box::new(GraphCollector(snapshot.clone())));
        let registry = Arc::new(registry);
        std::thread::Builder::new()
            .name("metrics".into())
            .spawn(move || {
                for stream in listener.incoming().flatten() {
                    let _ = serve(stream, &registry);
                }
            })?;
        tracing::info!("Prometheus metrics on http://{addr}/metrics");
        Ok(MetricsServer { snapshot })
    }

    pub fn update(&mut self, stats: Vec<StageStats>, end_to_end: &LatencyHistogram) {
        if let Ok(mut s) = self.snapshot.lock() {
            s.stats = stats;
            s.end_to_end = end_to_end.summary();
        }
    }
}

fn serve(stream: std::net::TcpStream, registry: &Registry) -> std::io::Result<()> {
    stream.set_read_timeout(Some(std::time::Duration::from_secs(2)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    reader.read_line(&mut line)?;
    // Skip the request headers.
    let mut h = String::new();
    while reader.read_line(&mut h)? > 2 {
        h.clear();
    }
    let mut stream = stream;
    let path = line.split_whitespace().nth(1).unwrap_or("");
    if !line.starts_with("GET ") || !(path == "/metrics" || path == "/") {
        return stream.write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n");
    }
    let mut body = String::new();
    if prometheus_client::encoding::text::encode(&mut body, registry).is_err() {
        return stream
            .write_all(b"HTTP/1.1 500 Internal Server Error\r\nContent-Length: 0\r\n\r\n");
    }
    let head = format!(
        "HTTP/1.1 200 OK\r\nContent-Type: application/openmetrics-text; version=1.0.0; charset=utf-8\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes())?;
    stream.write_all(body.as_bytes())
}
