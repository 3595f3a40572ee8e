//! The graph's edges beyond one host, over Zenoh.
//!
//! * [`ZenohSpec`]: what `--zenoh CONFIG` (or a manifest's `[zenoh]` table) asks for:
//!   `listen=ENDPOINT`, `connect=ENDPOINT`, `mode=peer|client|router`, `multicast=on|off`,
//!   `config=FILE` (a Zenoh JSON5 configuration underneath), comma-separated. Unknown keys are
//!   errors.
//! * [`key`]: an edge's key expression, `depthflow/<prefix>/<edge>`.
//! * The payload of every Zenoh sample is the contract's bytes
//!   ([`depthflow_contract::wire`]: header then payload, as in shared memory), validated on
//!   receipt as a shared-memory sample is. The attachment is a [`BridgeStamp`]: when the bridge
//!   sent the sample on its host's two clocks, and its running count per key, so a receiver
//!   can measure latency across hosts and count what it missed.
//! * With the `zenoh` feature, [`session`] opens sessions and declares publishers and
//!   subscribers on edges.

use depthflow_contract::Edge;
use thiserror::Error;

#[cfg(feature = "zenoh")]
pub mod session;

/// The root of every depthflow key: `depthflow/<prefix>/<edge>`.
pub const KEY_ROOT: &str = "depthflow";

/// Edges the bridge republishes when none are named: small, and what a remote user wants.
pub const DEFAULT_EDGES: [Edge; 2] = [Edge::Detections, Edge::Stats];

#[derive(Debug, Error, Clone, PartialEq)]
pub enum RemoteError {
    #[error("--zenoh `{spec}`: {reason}")]
    Spec { spec: String, reason: String },
    #[error(
        "prefix `{0}` cannot be part of a Zenoh key (no `*`, `$`, `?`, `#`, empty or `/`-edged parts)"
    )]
    Prefix(String),
    #[error(
        "unknown edge `{0}` (raw_depth, clean_depth, segments, descriptors, embeddings, detections, ground_truth, stats)"
    )]
    Edge(String),
    #[error("bridge stamp: {0}")]
    Stamp(String),
}

/// Zenoh's session role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    #[default]
    Peer,
    Client,
    Router,
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Mode, String> {
        match s {
            "peer" => Ok(Mode::Peer),
            "client" => Ok(Mode::Client),
            "router" => Ok(Mode::Router),
            o => Err(format!("mode `{o}` (peer, client, router)")),
        }
    }
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// How to reach other hosts. Multicast scouting is off unless asked for: a robot's network is
/// shared, and the endpoints say where the peers are.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSpec {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub mode: Mode,
    pub multicast: bool,
    /// A Zenoh JSON5 configuration file the rest is applied on top of.
    pub config: Option<std::path::PathBuf>,
}

impl ZenohSpec {
    /// Parses `listen=tcp/0.0.0.0:7447,connect=tcp/10.0.0.2:7447,...`.
    pub fn parse(spec: &str) -> Result<ZenohSpec, RemoteError> {
        let bad = |reason: String| RemoteError::Spec {
            spec: spec.to_string(),
            reason,
        };
        let mut out = ZenohSpec::default();
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| bad(format!("`{part}` is not key=value")))?;
            let v = v.trim();
            if v.is_empty() {
                return Err(bad(format!("`{k}` has no value")));
            }
            match k.trim() {
                "listen" => out.listen.push(check_endpoint(v).map_err(&bad)?),
                "connect" => out.connect.push(check_endpoint(v).map_err(&bad)?),
                "mode" => out.mode = v.parse().map_err(&bad)?,
                "multicast" => {
                    out.multicast = match v {
                        "on" | "true" | "1" => true,
                        "off" | "false" | "0" => false,
                        o => return Err(bad(format!("multicast `{o}` (on, off)"))),
                    }
                }
                "config" => out.config = Some(v.into()),
                o => {
                    return Err(bad(format!(
                        "unknown key `{o}` (listen, connect, mode, multicast, config)"
                    )));
                }
            }
        }
        out.check().map_err(bad)?;
        Ok(out)
    }

    /// A spec reaches nobody without an endpoint, a file, or multicast.
    pub fn check(&self) -> Result<(), String> {
        for e in self.listen.iter().chain(&self.connect) {
            check_endpoint(e)?;
        }
        if self.listen.is_empty()
            && self.connect.is_empty()
            && self.config.is_none()
            && !self.multicast
        {
            return Err(
                "give listen=ENDPOINT and/or connect=ENDPOINT (e.g. listen=tcp/0.0.0.0:7447)"
                    .into(),
            );
        }
        if self.mode == Mode::Client && self.connect.is_empty() && self.config.is_none() {
            return Err("a client needs connect=ENDPOINT".into());
        }
        Ok(())
    }

    /// The spec back as a `--zenoh` argument (for the launcher to hand to the bridge).
    pub fn to_arg(&self) -> String {
        let mut parts: Vec<String> = Vec::new();
        parts.extend(self.listen.iter().map(|e| format!("listen={e}")));
        parts.extend(self.connect.iter().map(|e| format!("connect={e}")));
        if self.mode != Mode::Peer {
            parts.push(format!("mode={}", self.mode.name()));
        }
        if self.multicast {
            parts.push("multicast=on".into());
        }
        if let Some(c) = &self.config {
            parts.push(format!("config={}", c.display()));
        }
        parts.join(",")
    }
}

/// `PROTOCOL/ADDRESS`, e.g. `tcp/10.200.0.1:7447`; Zenoh checks the rest when it opens.
fn check_endpoint(e: &str) -> Result<String, String> {
    match e.split_once('/') {
        Some((proto, addr)) if !proto.is_empty() && !addr.is_empty() => {
            if !proto.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') {
                return Err(format!("endpoint `{e}`: protocol `{proto}`"));
            }
            Ok(e.to_string())
        }
        _ => Err(format!(
            "endpoint `{e}` is not PROTOCOL/ADDRESS (e.g. tcp/0.0.0.0:7447)"
        )),
    }
}

/// `depthflow/<prefix>/<edge>`.
pub fn key(prefix: &str, edge: Edge) -> Result<String, RemoteError> {
    let ok = !prefix.is_empty()
        && prefix
            .split('/')
            .all(|p| !p.is_empty() && !p.contains(['*', '$', '?', '#']));
    if !ok {
        return Err(RemoteError::Prefix(prefix.to_string()));
    }
    Ok(format!("{KEY_ROOT}/{prefix}/{}", edge.name()))
}

/// Parses `detections,stats,clean_depth`.
pub fn parse_edges(list: &str) -> Result<Vec<Edge>, RemoteError> {
    let mut out = Vec::new();
    for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        let e = Edge::from_name(name).ok_or_else(|| RemoteError::Edge(name.to_string()))?;
        if !out.contains(&e) {
            out.push(e);
        }
    }
    Ok(out)
}

/// The attachment of every sample the bridge sends.
///
/// Latency across hosts: the capture time is on the sending host's monotonic clock, which
/// means nothing elsewhere; `sent_wall_ns - sent_mono_ns` turns it into the sender's wall
/// clock, and a receiver's wall clock does the rest. On one machine (network namespaces) the
/// figure is exact; across machines it is as good as their clock synchronisation (NTP, PTP).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BridgeStamp {
    /// `CLOCK_MONOTONIC` of the bridge's host when it sent the sample.
    pub sent_mono_ns: u64,
    /// Wall clock (ns since the Unix epoch) of the bridge's host at the same moment.
    pub sent_wall_ns: u64,
    /// Samples the bridge has sent on this key before this one (gaps are what the receiver
    /// missed: dropped by the bridge's latest-wins slot or lost on the way).
    pub index: u64,
    /// Samples the bridge's latest-wins slot has dropped on this key so far.
    pub dropped: u64,
}

const STAMP_MAGIC: [u8; 4] = *b"DFZ1";
pub const STAMP_LEN: usize = 36;

impl BridgeStamp {
    /// 36 bytes: `DFZ1`, then the four fields as little-endian u64.
    pub fn encode(&self) -> [u8; STAMP_LEN] {
        let mut b = [0u8; STAMP_LEN];
        b[..4].copy_from_slice(&STAMP_MAGIC);
        for (i, v) in [
            self.sent_mono_ns,
            self.sent_wall_ns,
            self.index,
            self.dropped,
        ]
        .into_iter()
        .enumerate()
        {
            b[4 + 8 * i..12 + 8 * i].copy_from_slice(&v.to_le_bytes());
        }
        b
    }

    pub fn decode(b: &[u8]) -> Result<BridgeStamp, RemoteError> {
        if b.len() != STAMP_LEN || b[..4] != STAMP_MAGIC {
            return Err(RemoteError::Stamp(format!(
                "{} bytes, expected {STAMP_LEN} starting `DFZ1`",
                b.len()
            )));
        }
        let f =
            |i: usize| u64::from_le_bytes(b[4 + 8 * i..12 + 8 * i].try_into().unwrap_or([0; 8]));
        Ok(BridgeStamp {
            sent_mono_ns: f(0),
            sent_wall_ns: f(1),
            index: f(2),
            dropped: f(3),
        })
    }

    /// A time on the sender's monotonic clock as the sender's wall clock.
    pub fn sender_wall_ns(&self, sender_mono_ns: u64) -> u64 {
        let offset = self.sent_wall_ns as i128 - self.sent_mono_ns as i128;
        (sender_mono_ns as i128 + offset).max(0) as u64
    }

    /// How long ago (at the receiver's wall clock `now_wall_ns`) the sender's monotonic
    /// `sender_mono_ns` was; 0 if the clocks disagree the other way.
    pub fn age_ns(&self, sender_mono_ns: u64, now_wall_ns: u64) -> u64 {
        now_wall_ns.saturating_sub(self.sender_wall_ns(sender_mono_ns))
    }
}

/// Counts what a receiver missed from the stamps' indexes (restarts of the bridge start the
/// count again).
#[derive(Debug, Clone, Default)]
pub struct GapCounter {
    last: Option<u64>,
    pub received: u64,
    pub missed: u64,
}

impl GapCounter {
    pub fn record(&mut self, index: u64) {
        self.received += 1;
        // An older or repeated index: the bridge restarted (or a duplicate); count from it.
        if let Some(l) = self.last
            && index > l
        {
            self.missed += index - l - 1;
        }
        self.last = Some(index);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_typos_are_errors() {
        let s = ZenohSpec::parse("listen=tcp/0.0.0.0:7447, connect=tcp/10.200.0.2:7447").unwrap();
        assert_eq!(s.listen, vec!["tcp/0.0.0.0:7447"]);
        assert_eq!(s.connect, vec!["tcp/10.200.0.2:7447"]);
        assert_eq!(s.mode, Mode::Peer);
        assert!(!s.multicast);
        assert_eq!(ZenohSpec::parse(&s.to_arg()).unwrap(), s);
        let c = ZenohSpec::parse("connect=tcp/127.0.0.1:7447,mode=client,multicast=on").unwrap();
        assert_eq!(ZenohSpec::parse(&c.to_arg()).unwrap(), c);
        for bad in [
            "",
            "listen",
            "listen=",
            "lisen=tcp/0.0.0.0:7447",
            "listen=0.0.0.0:7447",
            "connect=tcp/1.2.3.4:1,mode=server",
            "mode=client,listen=tcp/0.0.0.0:1",
            "listen=tcp/0.0.0.0:1,multicast=maybe",
        ] {
            assert!(ZenohSpec::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn keys_and_edges() {
        assert_eq!(
            key("depthflow", Edge::Detections).unwrap(),
            "depthflow/depthflow/detections"
        );
        assert_eq!(key("a/b", Edge::Stats).unwrap(), "depthflow/a/b/stats");
        for bad in ["", "a/*", "a//b", "/a", "x$y"] {
            assert!(key(bad, Edge::Stats).is_err(), "{bad}");
        }
        assert_eq!(
            parse_edges("detections, stats,detections,clean_depth").unwrap(),
            vec![Edge::Detections, Edge::Stats, Edge::CleanDepth]
        );
        assert!(parse_edges("detection").is_err());
    }

    #[test]
    fn stamps_round_trip_and_age() {
        let s = BridgeStamp {
            sent_mono_ns: 5_000,
            sent_wall_ns: 1_700_000_000_000_000_000,
            index: 9,
            dropped: 2,
        };
        let b = s.encode();
        assert_eq!(BridgeStamp::decode(&b).unwrap(), s);
        assert!(BridgeStamp::decode(&b[1..]).is_err());
        // Captured 1,000 ns before the send; received 500 ns after it.
        assert_eq!(s.age_ns(4_000, s.sent_wall_ns + 500), 1_500);
        let mut g = GapCounter::default();
        for i in [0, 1, 4, 5, 0, 1] {
            g.record(i);
        }
        assert_eq!((g.received, g.missed), (6, 2));
    }
}
