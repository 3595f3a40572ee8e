//! `stats`, `top` and `echo` from another host (`--zenoh connect=ENDPOINT`): the same views,
//! fed by a graph's Zenoh bridge instead of shared memory. Every sample is the contract's
//! bytes, decoded and validated as a shared-memory sample is; times on the sending host's
//! monotonic clock are brought onto this host's through the bridge's stamp.

use depthflow_contract::StageStats;
#[cfg(feature = "zenoh")]
use depthflow_remote::BridgeStamp;

/// The error a build without the `zenoh` feature gives for `--zenoh`.
#[cfg(not(feature = "zenoh"))]
pub fn unavailable() -> anyhow::Error {
    anyhow::anyhow!(
        "this depthflow was built without the `zenoh` feature: rebuild with \
         `cargo build --release --workspace --bins --features zenoh` (or `--all-features`)"
    )
}

/// A time on the sender's monotonic clock as this host's monotonic clock (the same value on
/// one machine; across machines as good as the hosts' wall-clock synchronisation).
#[cfg(feature = "zenoh")]
pub fn to_local_mono(stamp: &BridgeStamp, sender_mono_ns: u64) -> u64 {
    let wall = stamp.sender_wall_ns(sender_mono_ns) as i128;
    let offset = depthflow_runtime::wall_ns() as i128 - depthflow_runtime::mono_ns() as i128;
    (wall - offset).max(0) as u64
}

/// The stats a view reads: this host's stats service, or a remote graph's over Zenoh.
pub enum StatsFeed {
    Local {
        node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        sub:
            iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, StageStats, ()>,
    },
    #[cfg(feature = "zenoh")]
    Remote {
        _session: depthflow_remote::session::Session,
        sub: depthflow_remote::session::EdgeSubscriber,
    },
}

impl StatsFeed {
    pub fn open(name: &str, prefix: &str, zenoh: Option<&str>) -> anyhow::Result<StatsFeed> {
        use anyhow::Context;
        match zenoh {
            None => {
                let node = depthflow_runtime::tool_node(name, None)?;
                let sub = depthflow_runtime::open_stats_subscriber(&node, prefix)
                    .with_context(|| format!("stats service of prefix `{prefix}`"))?;
                Ok(StatsFeed::Local { node, sub })
            }
            #[cfg(feature = "zenoh")]
            Some(spec) => {
                // Registers the SIGINT/SIGTERM handler (no iceoryx2 node does it here).
                let _ = depthflow_runtime::termination_requested();
                let spec = depthflow_remote::ZenohSpec::parse(spec)?;
                let session = depthflow_remote::session::open(&spec)?;
                let sub = depthflow_remote::session::EdgeSubscriber::declare(
                    &session,
                    prefix,
                    depthflow_contract::Edge::Stats,
                    256,
                )?;
                Ok(StatsFeed::Remote {
                    _session: session,
                    sub,
                })
            }
            #[cfg(not(feature = "zenoh"))]
            Some(_) => Err(unavailable()),
        }
    }

    /// Every waiting, valid sample (times on this host's clock); invalid ones are logged.
    pub fn drain(&self, mut each: impl FnMut(StageStats)) -> anyhow::Result<()> {
        match self {
            StatsFeed::Local { sub, .. } => loop {
                match sub.receive() {
                    Ok(Some(sample)) => {
                        let s = *sample.payload();
                        match s.validate() {
                            Ok(()) => each(s),
                            Err(e) => tracing::warn!(pid = s.pid, "invalid stats sample: {e}"),
                        }
                    }
                    Ok(None) => return Ok(()),
                    Err(e) => return Err(anyhow::anyhow!("receive stats: {e:?}")),
                }
            },
            #[cfg(feature = "zenoh")]
            StatsFeed::Remote { sub, .. } => {
                while let Some(r) = sub.try_recv()? {
                    match depthflow_contract::wire::decode_stats(&r.bytes) {
                        Ok(mut s) => {
                            if let Some(st) = &r.stamp {
                                s.mono_ns = to_local_mono(st, s.mono_ns);
                            }
                            each(s)
                        }
                        Err(e) => tracing::warn!("invalid stats sample on {}: {e}", r.key),
                    }
                }
                Ok(())
            }
        }
    }

    /// Waits `d`; false once SIGINT/SIGTERM has arrived.
    pub fn wait(&self, d: std::time::Duration) -> bool {
        match self {
            StatsFeed::Local { node, .. } => depthflow_runtime::node_wait(node, d),
            #[cfg(feature = "zenoh")]
            StatsFeed::Remote { .. } => {
                std::thread::sleep(d);
                !depthflow_runtime::termination_requested()
            }
        }
    }
}

/// `echo SERVICE --zenoh CONFIG`: one line per sample from a remote graph, with its age from
/// capture to arrival here and what was missed on the way (the bridge's stamp counts).
#[cfg(feature = "zenoh")]
pub fn echo(service: &str, prefix: &str, count: Option<u64>, zenoh: &str) -> anyhow::Result<()> {
    use crate::echo::*;
    use depthflow_contract::wire::{Decoded, decode, decode_detections, decode_stats};
    use depthflow_contract::{
        ContractError, Edge, EdgeHeader, FrameHeader, GroundTruthHeader, SegmentsHeader,
        VectorsHeader,
    };
    use depthflow_remote::GapCounter;
    use std::time::Duration;

    let edge = parse_service(service)?;
    let _ = depthflow_runtime::termination_requested();
    let spec = depthflow_remote::ZenohSpec::parse(zenoh)?;
    let session = depthflow_remote::session::open(&spec)?;
    let sub = depthflow_remote::session::EdgeSubscriber::declare(&session, prefix, edge, 64)?;
    eprintln!("listening on {} ({})", sub.key, spec.to_arg());
    let mut gaps = GapCounter::default();
    let mut n = 0u64;

    fn frame_line<H: EdgeHeader, T>(
        d: Result<Decoded<H, T>, ContractError>,
        stamp: Option<&BridgeStamp>,
        describe: fn(&H, &[T]) -> String,
    ) -> String {
        match d {
            Ok(d) => {
                let f = d.header.frame();
                let age = match stamp {
                    Some(s) => s.age_ns(f.capture_mono_ns, depthflow_runtime::wall_ns()),
                    None => 0,
                };
                line(f, age, &describe(&d.header, &d.payload))
            }
            Err(e) => format!("invalid: {e}"),
        }
    }

    while !depthflow_runtime::termination_requested() && count.is_none_or(|c| n < c) {
        let Some(r) = sub.recv_timeout(Duration::from_millis(500))? else {
            continue;
        };
        n += 1;
        if let Some(s) = &r.stamp {
            gaps.record(s.index);
        }
        let st = r.stamp.as_ref();
        let text = match edge {
            Edge::RawDepth | Edge::CleanDepth => {
                frame_line(decode::<FrameHeader, u16>(&r.bytes), st, describe_depth)
            }
            Edge::Segments => frame_line(
                decode::<SegmentsHeader, u16>(&r.bytes),
                st,
                describe_segments,
            ),
            Edge::Descriptors | Edge::Embeddings => {
                frame_line(decode::<VectorsHeader, f32>(&r.bytes), st, describe_vectors)
            }
            Edge::Detections => frame_line(decode_detections(&r.bytes), st, describe_detections),
            Edge::GroundTruth => frame_line(
                decode::<GroundTruthHeader, u16>(&r.bytes),
                st,
                describe_truth,
            ),
            Edge::Stats => match decode_stats(&r.bytes) {
                Ok(s) => stats_line(&s),
                Err(e) => format!("invalid: {e}"),
            },
        };
        let net = st
            .map(|s| depthflow_runtime::wall_ns().saturating_sub(s.sent_wall_ns) as f64 / 1e6)
            .unwrap_or(0.0);
        println!("{text} | net {net:.3} ms missed {}", gaps.missed);
    }
    Ok(())
}
