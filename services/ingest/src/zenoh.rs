//! `zenoh:ENDPOINT?edge=raw_depth&prefix=P`: the frames another host's graph publishes through
//! its Zenoh bridge (`depthflow up --zenoh ... --zenoh-edges raw_depth`), so a camera board
//! can stream to a compute board. `ENDPOINT` is where the other host listens (`tcp/HOST:7447`);
//! a path with `=` in it is a whole `--zenoh` spec (`listen=tcp/0.0.0.0:7447,...`). Every sample
//! is decoded and validated as a shared-memory frame is; an invalid one is a skipped frame,
//! named by its key and reason. The frame keeps its name, size, intrinsics, unit and capture
//! wall time; its hop stamps (the other host's clock) are dropped, and its capture is dated
//! back on this host's clock by its age (from the bridge's stamp), so end-to-end latency here
//! counts from the capture there. Frames the sender's bridge dropped, or lost on the way,
//! show as `missed` in the log once a second; the stream is live: it never ends by itself.

use crate::{Frame, FrameMeta, Source, SourceError, SourceSpec};
use depthflow_contract::{Edge, FrameHeader, wire};
use depthflow_remote::session::{EdgeSubscriber, Session};
use depthflow_remote::{GapCounter, ZenohSpec};
use std::time::{Duration, Instant};

/// How long one call waits for a frame before it reports the source idle (so the ingest loop
/// hears a stop or an end of stream in time).
const WAIT: Duration = Duration::from_millis(100);

pub struct ZenohSource {
    _session: Session,
    sub: EdgeSubscriber,
    gaps: GapCounter,
    last_report: Instant,
}

pub fn open(spec: &SourceSpec) -> Result<Box<dyn Source>, SourceError> {
    let bad = |reason: String| SourceError::Spec {
        spec: spec.to_string(),
        reason,
    };
    let mut edge = Edge::RawDepth;
    let mut prefix = "depthflow".to_string();
    for (k, v) in &spec.options {
        match k.as_str() {
            "edge" => {
                edge = match Edge::from_name(v) {
                    Some(e @ (Edge::RawDepth | Edge::CleanDepth)) => e,
                    _ => return Err(bad(format!("edge `{v}`: raw_depth or clean_depth"))),
                }
            }
            "prefix" => prefix = v.clone(),
            o => return Err(bad(format!("unknown option `{o}` (edge, prefix)"))),
        }
    }
    let z = if spec.path.contains('=') {
        spec.path.clone()
    } else {
        format!("connect={}", spec.path)
    };
    let z = ZenohSpec::parse(&z).map_err(|e| bad(e.to_string()))?;
    let session = depthflow_remote::session::open(&z).map_err(|e| bad(e.to_string()))?;
    // Newest frames first: a slow graph here takes the latest frame, as a live camera does.
    let sub =
        EdgeSubscriber::declare(&session, &prefix, edge, 2).map_err(|e| bad(e.to_string()))?;
    tracing::info!("zenoh source: {} ({})", sub.key, z.to_arg());
    Ok(Box::new(ZenohSource {
        _session: session,
        sub,
        gaps: GapCounter::default(),
        last_report: Instant::now(),
    }))
}

impl Source for ZenohSource {
    fn next_frame(&mut self) -> Option<Result<Frame, SourceError>> {
        let r = match self.sub.recv_timeout(WAIT) {
            Ok(Some(r)) => r,
            Ok(None) => return Some(Err(SourceError::Idle)),
            Err(e) => return Some(Err(SourceError::Other(e.to_string()))),
        };
        if let Some(s) = &r.stamp {
            self.gaps.record(s.index);
        }
        if self.last_report.elapsed() > Duration::from_secs(1) && self.gaps.missed > 0 {
            tracing::info!(
                "{}: {} frames received, {} missed (dropped by the sender's bridge or lost)",
                r.key,
                self.gaps.received,
                self.gaps.missed
            );
            self.last_report = Instant::now();
        }
        let d = match wire::decode::<FrameHeader, u16>(&r.bytes) {
            Ok(d) => d,
            Err(e) => {
                return Some(Err(SourceError::Other(format!(
                    "zenoh {}: sample not valid: {e}",
                    r.key
                ))));
            }
        };
        let mut header = d.header;
        // The other host's hops and ground-truth flag do not travel on.
        header.hop_count = 0;
        header.hops = Default::default();
        header.flags = 0;
        header.sequence = 0;
        let age = r
            .stamp
            .map(|s| s.age_ns(header.capture_mono_ns, depthflow_runtime::wall_ns()));
        header.capture_mono_ns = 0;
        Some(Ok(Frame {
            header,
            depth: d.payload,
            meta: FrameMeta {
                capture_age_ns: age,
                ..Default::default()
            },
            truth: None,
        }))
    }
}
