//! Relays: nodes that carry edges of the graph somewhere else (the Zenoh bridge, the Foxglove
//! server) without ever slowing the stages.
//!
//! [`run_relay`] reads the named edges through taps on the stage's thread and leaves each
//! sample's bytes (the contract's [`wire`] form) in an [`Outbox`]; a second thread hands them
//! to the relay's `send`. The reader never waits for the network: it copies a sample out of shared memory (releasing
//! it at once, so a lossless edge's publisher is never held up), offers the bytes here and
//! goes back to the edges. Each edge has a slot of a fixed depth (1 for frame edges: only the
//! newest frame is worth sending; more for the stats edge, whose samples come from many
//! stages at once); a full slot drops its oldest entry, and the drop is counted. The sender
//! takes entries round-robin across the slots, so a busy edge does not starve a quiet one.

use crate::clock::mono_ns;
use crate::edge::{Tap, open_stats_subscriber};
use crate::stage::StageProcess;
use anyhow::anyhow;
use depthflow_contract::{
    Detection, DetectionsHeader, Edge, EdgeHeader, FrameHeader, GroundTruthHeader, Qos,
    SegmentsHeader, StageStats, VectorsHeader, wire,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

type Ipc = ipc::Service;

/// One entry waiting to be sent.
#[derive(Debug, Clone, PartialEq)]
pub struct Pending {
    pub bytes: Vec<u8>,
    /// When the reader took the sample (`CLOCK_MONOTONIC`).
    pub received_ns: u64,
}

#[derive(Debug, Default)]
struct Slot {
    depth: usize,
    queue: VecDeque<Pending>,
    offered: u64,
    dropped: u64,
}

#[derive(Debug, Default)]
struct Inner {
    slots: Vec<Slot>,
    next: usize,
    closed: bool,
}

/// Counts of one slot.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SlotCounts {
    pub offered: u64,
    pub dropped: u64,
}

#[derive(Debug)]
pub struct Outbox {
    inner: Mutex<Inner>,
    ready: Condvar,
}

impl Outbox {
    /// One slot per entry of `depths` (each at least 1).
    pub fn new(depths: &[usize]) -> Self {
        let slots = depths
            .iter()
            .map(|&d| Slot {
                depth: d.max(1),
                ..Default::default()
            })
            .collect();
        Outbox {
            inner: Mutex::new(Inner {
                slots,
                next: 0,
                closed: false,
            }),
            ready: Condvar::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panicking holder leaves plain counters behind: still usable.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Leaves `p` in `slot`, dropping (and counting) the slot's oldest entry when it is full.
    /// Never blocks on the sender.
    pub fn offer(&self, slot: usize, p: Pending) {
        let mut g = self.lock();
        let Some(s) = g.slots.get_mut(slot) else {
            return;
        };
        s.offered += 1;
        if s.queue.len() >= s.depth {
            s.queue.pop_front();
            s.dropped += 1;
        }
        s.queue.push_back(p);
        drop(g);
        self.ready.notify_one();
    }

    /// The next entry, round-robin across slots, waiting up to `timeout`; `None` on timeout
    /// or once closed and empty.
    pub fn take(&self, timeout: Duration) -> Option<(usize, Pending)> {
        let deadline = std::time::Instant::now() + timeout;
        let mut g = self.lock();
        loop {
            let n = g.slots.len();
            for k in 0..n {
                let i = (g.next + k) % n;
                if let Some(p) = g.slots[i].queue.pop_front() {
                    g.next = (i + 1) % n;
                    return Some((i, p));
                }
            }
            if g.closed {
                return None;
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return None;
            }
            g = self
                .ready
                .wait_timeout(g, left)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// No more offers: `take` returns what is left, then `None`.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    pub fn is_closed(&self) -> bool {
        self.lock().closed
    }

    pub fn counts(&self, slot: usize) -> SlotCounts {
        let g = self.lock();
        g.slots
            .get(slot)
            .map(|s| SlotCounts {
                offered: s.offered,
                dropped: s.dropped,
            })
            .unwrap_or_default()
    }

    /// Dropped entries over every slot.
    pub fn dropped(&self) -> u64 {
        self.lock().slots.iter().map(|s| s.dropped).sum()
    }
}

/// Depth of an edge's slot: the stats edge carries one sample per stage replica each second,
/// all at about the same moment; frame edges keep only the newest frame.
pub fn slot_depth(edge: Edge) -> usize {
    if edge == Edge::Stats { 64 } else { 1 }
}

/// A frame edge's tap that hands out each sample as the contract's bytes.
pub trait BytesTap {
    fn listener(&self) -> &Listener<Ipc>;
    /// The next sample's bytes, an invalid sample's reason, or `None` when the queue is empty.
    fn next(&self) -> anyhow::Result<Option<Result<Vec<u8>, String>>>;
}

impl<T, H> BytesTap for Tap<T, H>
where
    T: std::fmt::Debug + ZeroCopySend + wire::Pod + 'static,
    H: EdgeHeader + Default + wire::Pod,
{
    fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
    fn next(&self) -> anyhow::Result<Option<Result<Vec<u8>, String>>> {
        Ok(self
            .receive()?
            .map(|r| r.map(|s| wire::encode(s.user_header(), s.payload()))))
    }
}

/// One edge read as bytes: a tap on a frame edge, or the stats service (which has no event
/// service: it is read whenever the node wakes, and at least once per stats interval).
pub enum EdgeReader {
    Frames(Box<dyn BytesTap>),
    Stats(Subscriber<Ipc, StageStats, ()>),
}

impl EdgeReader {
    /// A tap with the edge's QoS (a property of the iceoryx2 service: it must be the QoS the
    /// graph runs the edge with).
    pub fn open(stage: &StageProcess, edge: Edge, qos: Qos) -> anyhow::Result<EdgeReader> {
        let node = stage.node();
        let prefix = &stage.args().prefix;
        let n = stage.args().max_subscribers;
        fn boxed<T, H>(t: Tap<T, H>) -> EdgeReader
        where
            T: std::fmt::Debug + ZeroCopySend + wire::Pod + 'static,
            H: EdgeHeader + Default + wire::Pod,
        {
            EdgeReader::Frames(Box::new(t))
        }
        Ok(match edge {
            Edge::RawDepth | Edge::CleanDepth => {
                boxed(Tap::<u16, FrameHeader>::open(node, prefix, edge, qos, n)?)
            }
            Edge::Segments => boxed(Tap::<u16, SegmentsHeader>::open(
                node, prefix, edge, qos, n,
            )?),
            Edge::Descriptors | Edge::Embeddings => {
                boxed(Tap::<f32, VectorsHeader>::open(node, prefix, edge, qos, n)?)
            }
            Edge::Detections => boxed(Tap::<Detection, DetectionsHeader>::open(
                node, prefix, edge, qos, n,
            )?),
            Edge::GroundTruth => boxed(Tap::<u16, GroundTruthHeader>::open(
                node, prefix, edge, qos, n,
            )?),
            Edge::Stats => EdgeReader::Stats(open_stats_subscriber(node, prefix)?),
        })
    }

    pub fn listener(&self) -> Option<&Listener<Ipc>> {
        match self {
            EdgeReader::Frames(t) => Some(t.listener()),
            EdgeReader::Stats(_) => None,
        }
    }

    /// Every waiting sample: its bytes, or why it was not valid.
    pub fn drain(&self, mut each: impl FnMut(Result<Vec<u8>, String>)) -> anyhow::Result<()> {
        match self {
            EdgeReader::Frames(t) => {
                while let Some(r) = t.next()? {
                    each(r);
                }
            }
            EdgeReader::Stats(sub) => loop {
                let s = match sub.receive() {
                    Ok(Some(s)) => *s.payload(),
                    Ok(None) => break,
                    Err(e) => return Err(anyhow!("receive stats: {e:?}")),
                };
                each(
                    s.validate()
                        .map(|()| wire::encode_stats(&s))
                        .map_err(|e| format!("stats sample of pid {}: {e}", s.pid)),
                );
            },
        }
        Ok(())
    }
}

/// `--edges detections,stats,clean_depth=latest`: the edges a relay reads, each with the QoS
/// the graph runs it with (`default` where none is given). Names are checked; repeats are
/// errors.
pub fn parse_edge_list(list: &str, default: Qos) -> anyhow::Result<Vec<(Edge, Qos)>> {
    let mut out: Vec<(Edge, Qos)> = Vec::new();
    for item in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (name, qos) = match item.split_once('=') {
            Some((n, q)) => (
                n.trim(),
                q.trim()
                    .parse::<Qos>()
                    .map_err(|e| anyhow!("--edges `{item}`: {e}"))?,
            ),
            None => (item, default),
        };
        let edge = Edge::from_name(name).ok_or_else(|| {
            anyhow!(
                "--edges: unknown edge `{name}` (raw_depth, clean_depth, segments, descriptors, \
                 embeddings, detections, ground_truth, stats)"
            )
        })?;
        if out.iter().any(|(e, _)| *e == edge) {
            return Err(anyhow!("--edges names `{name}` twice"));
        }
        out.push((edge, qos));
    }
    if out.is_empty() {
        return Err(anyhow!("--edges names no edge"));
    }
    Ok(out)
}

/// What the sender knows about the entry it sends.
#[derive(Debug, Clone, Copy)]
pub struct SendInfo {
    pub slot: usize,
    pub edge: Edge,
    /// Entries of this slot sent before this one.
    pub index: u64,
    /// Entries of this slot the outbox has dropped so far.
    pub dropped: u64,
}

/// Runs a relay node: reads `edges` (each with the QoS the graph runs it with) on the stage's
/// thread, and calls `send` on a thread of its own for each entry the outbox hands out. The
/// stage's stats count samples read (`frames_in`), sent (`frames_out`), dropped by the outbox
/// or failed in `send` (`dropped`) and invalid (`rejected`). Returns after SIGINT/SIGTERM;
/// what is still in the outbox then gets up to `linger` to go out.
pub fn run_relay(
    stage: &mut StageProcess,
    edges: &[(Edge, Qos)],
    linger: Duration,
    mut send: impl FnMut(SendInfo, Pending) -> Result<(), String> + Send + 'static,
) -> anyhow::Result<()> {
    let readers = edges
        .iter()
        .map(|(e, q)| {
            EdgeReader::open(stage, *e, *q).map_err(|err| anyhow!("edge {}: {err:#}", e.name()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let depths: Vec<usize> = edges.iter().map(|(e, _)| slot_depth(*e)).collect();
    let outbox = Arc::new(Outbox::new(&depths));
    let sent = Arc::new(AtomicU64::new(0));
    let failed = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let slot_edges: Vec<Edge> = edges.iter().map(|(e, _)| *e).collect();
    let sender = {
        let (outbox, sent, failed, done) =
            (outbox.clone(), sent.clone(), failed.clone(), done.clone());
        std::thread::Builder::new()
            .name("relay-send".into())
            .spawn(move || {
                let mut index = vec![0u64; slot_edges.len()];
                loop {
                    let Some((slot, p)) = outbox.take(Duration::from_millis(200)) else {
                        if outbox.is_closed() {
                            break;
                        }
                        continue;
                    };
                    let info = SendInfo {
                        slot,
                        edge: slot_edges[slot],
                        index: index[slot],
                        dropped: outbox.counts(slot).dropped,
                    };
                    index[slot] += 1;
                    match send(info, p) {
                        Ok(()) => {
                            sent.fetch_add(1, Relaxed);
                        }
                        Err(e) => {
                            if failed.fetch_add(1, Relaxed) % 100 == 0 {
                                tracing::warn!("{} not relayed: {e}", info.edge.name());
                            }
                        }
                    }
                }
                done.store(true, Relaxed);
            })?
    };
    let listeners: Vec<&Listener<Ipc>> = readers.iter().filter_map(|r| r.listener()).collect();
    let result = stage.run(&listeners, |stage| {
        for (slot, r) in readers.iter().enumerate() {
            r.drain(|item| match item {
                Ok(bytes) => {
                    stage.stats_mut().frames_in += 1;
                    outbox.offer(
                        slot,
                        Pending {
                            bytes,
                            received_ns: mono_ns(),
                        },
                    );
                }
                Err(e) => {
                    tracing::warn!("not relayed: {e}");
                    stage.stats_mut().rejected += 1;
                }
            })?;
        }
        let st = stage.stats_mut();
        st.frames_out = sent.load(Relaxed);
        st.dropped = outbox.dropped() + failed.load(Relaxed);
        Ok(())
    });
    outbox.close();
    let deadline = std::time::Instant::now() + linger;
    while !done.load(Relaxed) && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    if done.load(Relaxed) {
        let _ = sender.join();
    } else {
        tracing::warn!("the last samples did not go out within {linger:?}; leaving them");
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(b: u8) -> Pending {
        Pending {
            bytes: vec![b],
            received_ns: b as u64,
        }
    }

    #[test]
    fn a_full_slot_keeps_the_newest_and_counts_the_rest() {
        let o = Outbox::new(&[1, 3]);
        for b in 0..5 {
            o.offer(0, p(b));
        }
        assert_eq!(
            o.counts(0),
            SlotCounts {
                offered: 5,
                dropped: 4
            }
        );
        assert_eq!(o.take(Duration::ZERO), Some((0, p(4))));
        assert_eq!(o.take(Duration::ZERO), None);
        for b in 0..3 {
            o.offer(1, p(b));
        }
        assert_eq!(o.counts(1).dropped, 0);
        assert_eq!(o.dropped(), 4);
    }

    #[test]
    fn slots_take_turns_and_close_drains() {
        let o = Outbox::new(&[4, 4]);
        o.offer(0, p(1));
        o.offer(0, p(2));
        o.offer(1, p(10));
        let order: Vec<(usize, u8)> = std::iter::from_fn(|| o.take(Duration::ZERO))
            .map(|(i, p)| (i, p.bytes[0]))
            .collect();
        assert_eq!(order, vec![(0, 1), (1, 10), (0, 2)]);
        o.offer(1, p(3));
        o.close();
        assert_eq!(o.take(Duration::from_secs(5)), Some((1, p(3))));
        assert_eq!(o.take(Duration::from_secs(5)), None);
    }

    #[test]
    fn edge_lists_parse_with_their_qos() {
        assert_eq!(
            parse_edge_list("detections, stats,clean_depth=latest", Qos::Lossless).unwrap(),
            vec![
                (Edge::Detections, Qos::Lossless),
                (Edge::Stats, Qos::Lossless),
                (Edge::CleanDepth, Qos::Latest)
            ]
        );
        for bad in ["", "detection", "stats,stats", "segments=fast"] {
            assert!(parse_edge_list(bad, Qos::Lossless).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_waiting_sender_wakes_on_an_offer() {
        let o = std::sync::Arc::new(Outbox::new(&[1]));
        let o2 = o.clone();
        let t = std::thread::spawn(move || o2.take(Duration::from_secs(10)));
        std::thread::sleep(Duration::from_millis(50));
        o.offer(0, p(7));
        assert_eq!(t.join().unwrap(), Some((0, p(7))));
    }
}
