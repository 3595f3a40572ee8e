//! `depthflow echo SERVICE`: what flows on an edge, one line per sample.

use anyhow::anyhow;
use depthflow_contract::{
    Detection, DetectionsHeader, Edge, EdgeHeader, FrameHeader, GroundTruthHeader, Qos,
    SegmentsHeader, StageId, StageStats, VectorsHeader,
};
use depthflow_runtime::{Tap, mono_ns, open_stats_subscriber, termination_requested, tool_node};
use std::time::Duration;

fn hops(f: &FrameHeader) -> String {
    let mut s = String::new();
    let mut prev: Option<u64> = None;
    for h in f.hops() {
        let name = StageId::from_u16(h.stage).map(|s| s.name()).unwrap_or("?");
        let q = prev.map(|p| h.received_ns.saturating_sub(p)).unwrap_or(0);
        s.push_str(&format!(
            " {name}[{}] q {:.3} ms proc {:.3} ms;",
            h.replica,
            q as f64 / 1e6,
            h.sent_ns.saturating_sub(h.received_ns) as f64 / 1e6
        ));
        prev = Some(h.sent_ns);
    }
    s
}

/// One sample's line; `age_ns` is capture to now (on this host's clock, or across hosts from
/// the bridge's stamp).
pub(crate) fn line(f: &FrameHeader, age_ns: u64, extra: &str) -> String {
    format!(
        "seq {} stem {} {}x{} unit {} m fx {:.1} age {:.3} ms |{} {extra}",
        f.sequence,
        f.stem(),
        f.width,
        f.height,
        f.depth_unit_m,
        f.fx,
        age_ns as f64 / 1e6,
        hops(f)
    )
}

fn tap_loop<T, H>(
    tap: Tap<T, H>,
    count: Option<u64>,
    describe: impl Fn(&H, &[T]) -> String,
) -> anyhow::Result<()>
where
    T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static,
    H: EdgeHeader + Default,
{
    let mut n = 0;
    while !termination_requested() && count.is_none_or(|c| n < c) {
        match tap.receive()? {
            Some(Ok(s)) => {
                n += 1;
                let f = s.user_header().frame();
                println!(
                    "{}",
                    line(
                        f,
                        mono_ns().saturating_sub(f.capture_mono_ns),
                        &describe(s.user_header(), s.payload())
                    )
                );
            }
            Some(Err(e)) => println!("invalid: {e}"),
            None => {
                let _ = tap.listener.timed_wait(|_| {}, Duration::from_millis(500));
            }
        }
    }
    Ok(())
}

pub(crate) fn describe_depth(_: &FrameHeader, p: &[u16]) -> String {
    let valid = p.iter().filter(|&&v| v > 0).count();
    format!("| {} px, {} valid", p.len(), valid)
}

pub(crate) fn describe_segments(h: &SegmentsHeader, _: &[u16]) -> String {
    let planes = h.segments().iter().filter(|s| s.kind == 1).count();
    format!("| {} segments ({planes} planes)", h.count)
}

pub(crate) fn describe_vectors(h: &VectorsHeader, _: &[f32]) -> String {
    format!("| {} vectors of {}", h.count, h.dim)
}

pub(crate) fn describe_detections(_: &DetectionsHeader, d: &[Detection]) -> String {
    let names: Vec<String> = d
        .iter()
        .map(|x| format!("{} {:.2}", x.class_name(), x.score))
        .collect();
    format!("| {}", names.join(", "))
}

pub(crate) fn describe_truth(h: &GroundTruthHeader, _: &[u16]) -> String {
    format!("| {} objects, {} planes", h.object_count, h.plane_count)
}

pub(crate) fn stats_line(s: &StageStats) -> String {
    format!(
        "{}[{}] pid {} state {} in {} out {} dropped {} rejected {} p50 {:.3} ms p99 {:.3} ms",
        s.name(),
        s.replica,
        s.pid,
        s.state,
        s.frames_in,
        s.frames_out,
        s.dropped,
        s.rejected,
        s.processing.p50_ns as f64 / 1e6,
        s.processing.p99_ns as f64 / 1e6
    )
}

/// `echo SERVICE` names an edge (`detections`, or `depthflow/detections`).
pub(crate) fn parse_service(service: &str) -> anyhow::Result<Edge> {
    let name = service.rsplit('/').next().unwrap_or(service);
    Edge::from_name(name).ok_or_else(|| anyhow!("unknown service `{service}`"))
}

pub fn run(service: &str, prefix: &str, qos: Qos, count: Option<u64>) -> anyhow::Result<()> {
    let edge = parse_service(service)?;
    let node = tool_node(&format!("echo-{}", std::process::id()), None)?;
    match edge {
        Edge::RawDepth | Edge::CleanDepth => {
            let tap = Tap::<u16, FrameHeader>::open(&node, prefix, edge, qos, 8)?;
            tap_loop(tap, count, describe_depth)
        }
        Edge::Segments => {
            let tap = Tap::<u16, SegmentsHeader>::open(&node, prefix, edge, qos, 8)?;
            tap_loop(tap, count, describe_segments)
        }
        Edge::Descriptors | Edge::Embeddings => {
            let tap = Tap::<f32, VectorsHeader>::open(&node, prefix, edge, qos, 8)?;
            tap_loop(tap, count, describe_vectors)
        }
        Edge::Detections => {
            let tap = Tap::<Detection, DetectionsHeader>::open(&node, prefix, edge, qos, 8)?;
            tap_loop(tap, count, describe_detections)
        }
        Edge::GroundTruth => {
            let tap = Tap::<u16, GroundTruthHeader>::open(&node, prefix, edge, qos, 8)?;
            tap_loop(tap, count, describe_truth)
        }
        Edge::Stats => {
            let sub = open_stats_subscriber(&node, prefix)?;
            let mut n = 0;
            while !termination_requested() && count.is_none_or(|c| n < c) {
                match sub.receive() {
                    Ok(Some(s)) => {
                        n += 1;
                        println!("{}", stats_line(s.payload()));
                    }
                    _ => std::thread::sleep(Duration::from_millis(100)),
                }
            }
            Ok(())
        }
    }
}
