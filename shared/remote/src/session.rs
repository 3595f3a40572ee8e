//! Zenoh sessions and the edges on them (feature `zenoh`).

use crate::{BridgeStamp, Mode, RemoteError, ZenohSpec, key};
use depthflow_contract::Edge;
use std::time::Duration;
use zenoh::Wait;
use zenoh::handlers::RingChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

pub use zenoh::Session;

fn zerr(what: &str, e: impl std::fmt::Display) -> RemoteError {
    RemoteError::Spec {
        spec: what.to_string(),
        reason: e.to_string(),
    }
}

/// The Zenoh configuration a spec stands for: the file (if any), then the spec's endpoints,
/// mode and scouting on top. Connecting never fails the start: a peer that is not there yet
/// (or a cut link) is retried in the background.
pub fn config(spec: &ZenohSpec) -> Result<zenoh::Config, RemoteError> {
    let arg = spec.to_arg();
    let mut c = match &spec.config {
        Some(p) => {
            zenoh::Config::from_file(p).map_err(|e| zerr(&arg, format!("{}: {e}", p.display())))?
        }
        None => zenoh::Config::default(),
    };
    let json = |v: &[String]| {
        let quoted: Vec<String> = v.iter().map(|e| format!("{e:?}")).collect();
        format!("[{}]", quoted.join(","))
    };
    let mut set = |k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| zerr(&arg, format!("{k}: {e}")))
    };
    set("mode", format!("{:?}", spec.mode.name()))?;
    if !spec.listen.is_empty() || spec.config.is_none() {
        // Without listen endpoints a peer listens on nothing (Zenoh's default would be every
        // interface on a random port).
        set("listen/endpoints", json(&spec.listen))?;
    }
    if !spec.connect.is_empty() {
        set("connect/endpoints", json(&spec.connect))?;
        set("connect/exit_on_failure", "false".into())?;
        if spec.mode == Mode::Client {
            // A client retries its router for ever instead of failing at once.
            set("connect/timeout_ms", "-1".into())?;
        }
    }
    set("scouting/multicast/enabled", spec.multicast.to_string())?;
    Ok(c)
}

/// Opens a session.
pub fn open(spec: &ZenohSpec) -> Result<Session, RemoteError> {
    let c = config(spec)?;
    zenoh::open(c)
        .wait()
        .map_err(|e| zerr(&spec.to_arg(), format!("open a Zenoh session: {e}")))
}

/// Publishes one edge's samples: the contract's bytes, a [`BridgeStamp`] attached.
pub struct EdgePublisher {
    pub edge: Edge,
    pub key: String,
    publisher: Publisher<'static>,
}

impl EdgePublisher {
    /// Frames block when the network's queue is full (the bridge's sender thread waits, the
    /// stages never do, and the bridge counts what its latest-wins slot drops meanwhile);
    /// small samples go out at once rather than batched.
    pub fn declare(session: &Session, prefix: &str, edge: Edge) -> Result<Self, RemoteError> {
        let key = key(prefix, edge)?;
        let small = matches!(edge, Edge::Detections | Edge::Stats);
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .priority(if small {
                Priority::InteractiveHigh
            } else {
                Priority::Data
            })
            .express(small)
            .wait()
            .map_err(|e| zerr(&key, format!("declare publisher: {e}")))?;
        Ok(Self {
            edge,
            key,
            publisher,
        })
    }

    pub fn put(&self, bytes: Vec<u8>, stamp: &BridgeStamp) -> Result<(), RemoteError> {
        self.publisher
            .put(bytes)
            .attachment(stamp.encode().to_vec())
            .wait()
            .map_err(|e| zerr(&self.key, format!("put: {e}")))
    }
}

/// A received sample: the contract's bytes and the bridge's stamp (if it carried a valid one).
#[derive(Debug, Clone)]
pub struct RemoteSample {
    pub key: String,
    pub bytes: Vec<u8>,
    pub stamp: Option<BridgeStamp>,
}

impl RemoteSample {
    fn from_sample(s: &Sample) -> Self {
        RemoteSample {
            key: s.key_expr().as_str().to_string(),
            bytes: s.payload().to_bytes().into_owned(),
            stamp: s
                .attachment()
                .and_then(|a| BridgeStamp::decode(&a.to_bytes()).ok()),
        }
    }
}

/// Subscribes to one edge of a remote graph; keeps the newest `depth` samples (a slow reader
/// loses the oldest, never slows the sender).
pub struct EdgeSubscriber {
    pub edge: Edge,
    pub key: String,
    subscriber: Subscriber<RingChannelHandler<Sample>>,
}

impl EdgeSubscriber {
    pub fn declare(
        session: &Session,
        prefix: &str,
        edge: Edge,
        depth: usize,
    ) -> Result<Self, RemoteError> {
        let key = key(prefix, edge)?;
        let subscriber = session
            .declare_subscriber(key.clone())
            .with(zenoh::handlers::RingChannel::new(depth.max(1)))
            .wait()
            .map_err(|e| zerr(&key, format!("declare subscriber: {e}")))?;
        Ok(Self {
            edge,
            key,
            subscriber,
        })
    }

    /// The next sample within `timeout`, `None` if none came.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<RemoteSample>, RemoteError> {
        match self.subscriber.recv_timeout(timeout) {
            Ok(Some(s)) => Ok(Some(RemoteSample::from_sample(&s))),
            Ok(None) => Ok(None),
            Err(e) => Err(zerr(&self.key, format!("receive: {e}"))),
        }
    }

    /// A waiting sample, without blocking.
    pub fn try_recv(&self) -> Result<Option<RemoteSample>, RemoteError> {
        match self.subscriber.try_recv() {
            Ok(Some(s)) => Ok(Some(RemoteSample::from_sample(&s))),
            Ok(None) => Ok(None),
            Err(e) => Err(zerr(&self.key, format!("receive: {e}"))),
        }
    }
}
