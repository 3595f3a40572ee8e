use crate::clock::mono_ns;
use crate::stage::{StageProcess, termination_requested};
use anyhow::{Context, anyhow};
use depthflow_contract::{
    EVENT_END_OF_STREAM, EVENT_PUBLISHER_CREATED, EVENT_START, Edge, EdgeHeader, FrameHeader,
    HopStamp, Qos, StageStats, control_service_name,
};
use iceoryx2::port::BackpressureAction;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::port_name::PortName;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use std::cell::{Cell, RefCell};
use std::collections::BTreeSet;
use std::fmt::Debug;
use std::rc::Rc;
use std::time::{Duration, Instant};

type Ipc = ipc::Service;

/// Sizes of an edge's services. Every process opening an edge must use the same values (they
/// are properties of the iceoryx2 service), so they live here, not in each stage.
#[derive(Debug, Clone, Copy)]
pub struct EdgeSizing {
    /// Replicas of the publishing stage plus restarts that overlap a dying predecessor.
    pub max_publishers: usize,
    /// Replicas of the subscribing stage plus taps (`echo`, `record`, the launcher).
    pub max_subscribers: usize,
    /// Queue per connection. Lossless: room for a small burst; latest: the subscriber asks
    /// for 1 (only the newest waits).
    pub buffer: usize,
    /// Samples one subscriber may hold at once (the descriptor stage holds a frame while it
    /// waits for the matching segments).
    pub borrowed: usize,
}

impl EdgeSizing {
    pub fn for_edge(edge: Edge, max_subscribers: usize) -> EdgeSizing {
        match edge {
            Edge::Stats => EdgeSizing {
                max_publishers: 64,
                max_subscribers: 8,
                buffer: 8,
                borrowed: 2,
            },
            _ => EdgeSizing {
                max_publishers: 8,
                max_subscribers,
                buffer: 4,
                borrowed: 4,
            },
        }
    }
}

/// How long a process keeps retrying to open a service while a dead peer still holds a slot
/// or another process is creating it.
const OPEN_RETRY: Duration = Duration::from_secs(10);

fn retry<T, E: Debug>(
    what: &str,
    node: &Node<Ipc>,
    mut f: impl FnMut() -> Result<T, E>,
) -> anyhow::Result<T> {
    let start = std::time::Instant::now();
    let mut delay = Duration::from_millis(5);
    loop {
        match f() {
            Ok(v) => return Ok(v),
            Err(e) => {
                if start.elapsed() > OPEN_RETRY || termination_requested() {
                    return Err(anyhow!("{what}: {e:?}"));
                }
                tracing::debug!("{what}: {e:?}; cleaning up dead nodes and retrying");
                let _ = node.try_cleanup_dead_nodes();
                std::thread::sleep(delay);
                delay = (delay * 2).min(Duration::from_millis(200));
            }
        }
    }
}

fn service_name(prefix: &str, edge: Edge) -> anyhow::Result<ServiceName> {
    let name = edge.service_name(prefix);
    name.as_str()
        .try_into()
        .map_err(|e| anyhow!("service name `{name}`: {e:?}"))
}

pub(crate) type PubSub<T, H> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [T], H>;

/// Opens (or creates) the pub-sub service of a frame edge.
pub(crate) fn open_pubsub<T, H>(
    node: &Node<Ipc>,
    prefix: &str,
    edge: Edge,
    qos: Qos,
    sizing: EdgeSizing,
) -> anyhow::Result<PubSub<T, H>>
where
    T: Debug + ZeroCopySend + 'static,
    H: Debug + ZeroCopySend + Default + 'static,
{
    let name = service_name(prefix, edge)?;
    retry(
        &format!("open service {}", edge.service_name(prefix)),
        node,
        || {
            node.service_builder(&name)
                .publish_subscribe::<[T]>()
                .user_header::<H>()
                .enable_safe_overflow(qos == Qos::Latest)
                .history_size(0)
                .subscriber_max_buffer_size(sizing.buffer)
                .subscriber_max_borrowed_samples(sizing.borrowed)
                .max_publishers(sizing.max_publishers)
                .max_subscribers(sizing.max_subscribers)
                .max_nodes(sizing.max_publishers + sizing.max_subscribers + 4)
                .open_or_create()
        },
    )
}

pub(crate) fn open_event(
    node: &Node<Ipc>,
    prefix: &str,
    edge: Edge,
    sizing: EdgeSizing,
) -> anyhow::Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>> {
    let name = service_name(prefix, edge)?;
    retry(
        &format!("open event {}", edge.service_name(prefix)),
        node,
        || {
            node.service_builder(&name)
                .event()
                .notifier_created_event(EventId::new(EVENT_PUBLISHER_CREATED))
                .max_notifiers(sizing.max_publishers + 2)
                .max_listeners(sizing.max_subscribers + 2)
                .max_nodes(sizing.max_publishers + sizing.max_subscribers + 4)
                .open_or_create()
        },
    )
}

/// A validated sample this replica is responsible for, with the time it was taken.
pub struct Received<T: Debug + ZeroCopySend + 'static, H: EdgeHeader> {
    pub sample: Sample<Ipc, [T], H>,
    pub received_ns: u64,
}

impl<T: Debug + ZeroCopySend + 'static, H: EdgeHeader> Received<T, H> {
    pub fn header(&self) -> &H {
        self.sample.user_header()
    }
    pub fn frame(&self) -> &FrameHeader {
        self.sample.user_header().frame()
    }
    pub fn payload(&self) -> &[T] {
        self.sample.payload()
    }
}

/// Queue of a lossless side input (the descriptor's clean depth): with the join's two frames
/// ahead of the newest pair it still keeps the primary input's queue fed.
const SIDE_INPUT_BUFFER: usize = 2;

/// One input edge: subscriber, listener, replica filter, validation, drop detection.
pub struct Input<T: Debug + ZeroCopySend + 'static, H: EdgeHeader> {
    edge: Edge,
    subscriber: Subscriber<Ipc, [T], H>,
    listener: Listener<Ipc>,
    qos: Qos,
    /// Counted in `frames_in` (false for a side input joined to a primary one).
    primary: bool,
    replica: u64,
    replicas: u64,
    /// Highest sequence seen (for gap counting on `latest` edges).
    highest: std::cell::Cell<Option<u64>>,
}

impl<T: Debug + ZeroCopySend + 'static, H: EdgeHeader + Default> Input<T, H> {
    pub(crate) fn open(stage: &StageProcess, edge: Edge, primary: bool) -> anyhow::Result<Self> {
        let args = stage.args();
        let sizing = EdgeSizing::for_edge(edge, args.max_subscribers);
        let pubsub = open_pubsub::<T, H>(stage.node(), &args.prefix, edge, args.qos_in, sizing)?;
        let event = open_event(stage.node(), &args.prefix, edge, sizing)?;
        // A side input's samples wait in the join for their partners anyway; a short queue
        // keeps fewer frames in the joining process, which a kill of it loses.
        let buffer = if args.qos_in == Qos::Latest {
            1
        } else if primary {
            sizing.buffer
        } else {
            SIDE_INPUT_BUFFER.min(sizing.buffer)
        };
        // Named after the stage replica: a lossless publisher holds its frames while a named
        // consumer is missing (killed, restarting) instead of sending them to no one. Taps
        // (echo, record, the launcher) stay unnamed and are not waited for.
        let port = consumer_port_name(stage.name(), args.replica)?;
        let subscriber = retry("create subscriber", stage.node(), || {
            pubsub
                .subscriber_builder()
                .buffer_size(buffer)
                .name(&port)
                .create()
        })?;
        let listener = retry("create listener", stage.node(), || {
            event.listener_builder().create()
        })?;
        Ok(Self {
            edge,
            subscriber,
            listener,
            qos: args.qos_in,
            primary,
            replica: args.replica as u64,
            replicas: args.replicas.max(1) as u64,
            highest: std::cell::Cell::new(None),
        })
    }
}

impl<T: Debug + ZeroCopySend + 'static, H: EdgeHeader> Input<T, H> {
    pub fn edge(&self) -> Edge {
        self.edge
    }

    /// The listener to attach to the stage's WaitSet.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Next sample for this replica, validated. Samples of other replicas are released,
    /// invalid ones are logged, counted as rejected and released; `None` when the queue is
    /// empty.
    pub fn receive(&self, stage: &mut StageProcess) -> anyhow::Result<Option<Received<T, H>>> {
        stage.maybe_publish_stats();
        loop {
            let sample = match self.subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => return Ok(None),
                Err(e) => return Err(anyhow!("receive on {}: {e:?}", self.edge.name())),
            };
            let received_ns = mono_ns();
            let header = *sample.user_header();
            let seq = header.frame().sequence;
            if seq % self.replicas != self.replica {
                if self.primary {
                    stage.stats_mut().skipped += 1;
                }
                continue;
            }
            if self.primary {
                stage.stats_mut().frames_in += 1;
                if self.qos == Qos::Latest {
                    self.count_gap(stage, seq);
                }
            }
            if let Err(e) = header.validate(sample.payload().len()) {
                tracing::warn!(
                    edge = self.edge.name(),
                    sequence = seq,
                    stem = %header.frame().stem(),
                    "rejected sample: {e}"
                );
                stage.stats_mut().rejected += 1;
                continue;
            }
            if self.primary
                && let Some(sent) = header.frame().last_sent_ns()
            {
                stage.queueing.record(received_ns.saturating_sub(sent));
            }
            return Ok(Some(Received {
                sample,
                received_ns,
            }));
        }
    }

    /// Sequence gaps on a `latest` edge are frames overwritten before this replica took them;
    /// a late arrival (replicas upstream reorder) takes back a gap counted too early.
    fn count_gap(&self, stage: &mut StageProcess, seq: u64) {
        let step = self.replicas;
        match self.highest.get() {
            None => self.highest.set(Some(seq)),
            Some(h) if seq > h => {
                stage.stats_mut().dropped += ((seq - h) / step).saturating_sub(1);
                self.highest.set(Some(seq));
            }
            Some(_) => {
                let s = stage.stats_mut();
                s.dropped = s.dropped.saturating_sub(1);
            }
        }
    }

    /// Drains the listener so the next wait blocks until a new notification.
    pub fn drain_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }
}

/// One output edge: publisher and the notifier that wakes subscribers.
pub struct Output<T: Debug + ZeroCopySend + 'static, H: EdgeHeader> {
    edge: Edge,
    qos: Qos,
    service: PubSub<T, H>,
    publisher: Publisher<Ipc, [T], H>,
    notifier: Notifier<Ipc>,
    /// Samples a lossless edge could not deliver to every subscriber (see `send_impl`).
    undelivered: Cell<u64>,
    /// Named consumers seen on this edge (see [`Output::hold_for_consumers`]).
    consumers: RefCell<BTreeSet<String>>,
    heartbeat: Rc<Heartbeat>,
}

impl<T, H> Output<T, H>
where
    T: Debug + ZeroCopySend + Default + Copy + 'static,
    H: EdgeHeader + Default,
{
    pub(crate) fn open(
        stage: &StageProcess,
        edge: Edge,
        initial_len: usize,
    ) -> anyhow::Result<Self> {
        let args = stage.args();
        let sizing = EdgeSizing::for_edge(edge, args.max_subscribers);
        let qos = args.qos_out;
        let pubsub = open_pubsub::<T, H>(stage.node(), &args.prefix, edge, qos, sizing)?;
        let event = open_event(stage.node(), &args.prefix, edge, sizing)?;
        let publisher = retry("create publisher", stage.node(), || {
            let b = pubsub
                .publisher_builder()
                .initial_max_slice_len(initial_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_samples(2);
            match qos {
                Qos::Latest => b.backpressure_strategy(BackpressureStrategy::DiscardData),
                Qos::Lossless => b
                    .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                    .set_backpressure_handler(lossless_backpressure),
            }
            .create()
        })?;
        let notifier = retry("create notifier", stage.node(), || {
            event.notifier_builder().create()
        })?;
        Ok(Self {
            edge,
            qos,
            service: pubsub,
            publisher,
            notifier,
            undelivered: Cell::new(0),
            consumers: RefCell::new(BTreeSet::new()),
            heartbeat: Rc::new(stage.heartbeat()),
        })
    }

    pub fn edge(&self) -> Edge {
        self.edge
    }

    /// Loans `len` elements, lets `fill` write header and payload in place, stamps the hop
    /// and sends. The header starts as a copy of `upstream`'s frame header (with this hop
    /// appended); `fill` may change the rest of `H`. If `fill` fails, nothing is sent and the
    /// frame is counted as rejected (the error is logged with the frame's name).
    pub fn send_with<E: std::fmt::Display>(
        &self,
        stage: &mut StageProcess,
        upstream: &FrameHeader,
        received_ns: u64,
        len: usize,
        fill: impl FnOnce(&mut H, &mut [T]) -> Result<(), E>,
    ) -> anyhow::Result<bool> {
        let hop = HopStamp {
            stage: stage.id() as u16,
            replica: stage.args().replica,
            reserved: 0,
            received_ns,
            sent_ns: 0,
        };
        let before = self.undelivered.get();
        self.heartbeat.stats.set(*stage.stats());
        match self.send_impl(upstream, len, Some(hop), fill)? {
            Ok(sent_ns) => {
                stage.record_sent(received_ns, sent_ns, upstream.capture_mono_ns);
                stage.stats_mut().dropped += self.undelivered.get() - before;
                Ok(true)
            }
            Err(e) => {
                tracing::warn!(
                    edge = self.edge.name(),
                    sequence = upstream.sequence,
                    stem = %upstream.stem(),
                    "frame not processed: {e}"
                );
                stage.stats_mut().rejected += 1;
                Ok(false)
            }
        }
    }

    /// Sends on a side service (ground truth): no hop stamp, not counted in the stats.
    pub fn send_untracked(
        &self,
        upstream: &FrameHeader,
        len: usize,
        fill: impl FnOnce(&mut H, &mut [T]),
    ) -> anyhow::Result<()> {
        self.send_impl(upstream, len, None, |h, p| {
            fill(h, p);
            Ok::<(), std::convert::Infallible>(())
        })?
        .map(|_| ())
        .map_err(|e| anyhow!("{e}"))
    }

    fn send_impl<E>(
        &self,
        upstream: &FrameHeader,
        len: usize,
        hop: Option<HopStamp>,
        fill: impl FnOnce(&mut H, &mut [T]) -> Result<(), E>,
    ) -> anyhow::Result<Result<u64, E>> {
        // While this send waits (a full queue, a missing consumer) the stage still reports.
        let _beating = HeartbeatScope::enter(self.heartbeat.clone());
        self.hold_for_consumers();
        let mut sample = self
            .publisher
            .loan_slice(len)
            .map_err(|e| anyhow!("loan {} elements on {}: {e:?}", len, self.edge.name()))?;
        // The header is small and Copy: fill a copy, then store it (the payload is written
        // in place).
        let mut header = *sample.user_header();
        *header.frame_mut() = *upstream;
        if let Err(e) = fill(&mut header, sample.payload_mut()) {
            return Ok(Err(e));
        }
        let sent_ns = mono_ns();
        if let Some(mut hop) = hop {
            hop.sent_ns = sent_ns;
            header.frame_mut().push_hop(hop);
        }
        *sample.user_header_mut() = header;
        let subscribers = self.service.dynamic_config().number_of_subscribers();
        let recipients = match sample.send() {
            Ok(n) => n,
            // SIGINT/SIGTERM arriving while the send waits for room interrupts iceoryx2's
            // sleep (EINTR), which it reports as an internal error: the frame may have reached
            // only some consumers, and the stage is stopping anyway. Before this, the stop of
            // a graph with full queues (after kills, say) failed with `send on clean_depth:
            // InternalError`, the stage exited 1 and `up` called the stop unclean.
            Err(e) if termination_requested() => {
                tracing::debug!(
                    edge = self.edge.name(),
                    "send interrupted by the stop: {e:?}"
                );
                let _ = self.notifier.notify();
                return Ok(Ok(sent_ns));
            }
            Err(e) => return Err(anyhow!("send on {}: {e:?}", self.edge.name())),
        };
        // iceoryx2 skips a subscriber whose queue is full while it has not yet connected to
        // this publisher (it has not looked at its queue since the publisher appeared), even
        // with backpressure. The start gate and the publisher-created event make that rare;
        // when it happens anyway, it is said and counted, never silent.
        if self.qos == Qos::Lossless && recipients < subscribers {
            self.undelivered.set(self.undelivered.get() + 1);
            tracing::warn!(
                edge = self.edge.name(),
                sequence = upstream.sequence,
                recipients,
                subscribers,
                "lossless edge: sample not delivered to every subscriber"
            );
        }
        let _ = self.notifier.notify();
        Ok(Ok(sent_ns))
    }

    /// The iceoryx2 publisher (e.g. to look at its connections).
    pub fn publisher(&self) -> &Publisher<Ipc, [T], H> {
        &self.publisher
    }

    /// The names of the consumers (stage inputs) subscribed now.
    fn named_consumers(&self) -> BTreeSet<String> {
        let mut names = BTreeSet::new();
        self.service.dynamic_config().list_subscribers(|d| {
            if !d.subscriber_name.is_empty() {
                names.insert(d.subscriber_name.as_str().to_string());
            }
            CallbackProgression::Continue
        });
        names
    }

    /// Lossless edges: while a consumer seen before is missing (its process was killed and
    /// is being restarted), wait for it instead of sending frames that nobody would get. The
    /// launcher restarts it within a second or so; after [`CONSUMER_HOLD`] the consumer is
    /// given up (said, and the stream goes on without it).
    fn hold_for_consumers(&self) {
        if self.qos != Qos::Lossless {
            return;
        }
        let mut since: Option<Instant> = None;
        loop {
            let present = self.named_consumers();
            let missing: Vec<String> = {
                let mut seen = self.consumers.borrow_mut();
                seen.extend(present.iter().cloned());
                seen.difference(&present).cloned().collect()
            };
            if missing.is_empty() || termination_requested() {
                if since.is_some() && missing.is_empty() {
                    tracing::info!(edge = self.edge.name(), "consumers back; sending again");
                }
                return;
            }
            let start = *since.get_or_insert_with(|| {
                tracing::warn!(
                    edge = self.edge.name(),
                    ?missing,
                    "a consumer went away: holding the frames until it is back (lossless)"
                );
                Instant::now()
            });
            if start.elapsed() > CONSUMER_HOLD {
                tracing::warn!(
                    edge = self.edge.name(),
                    ?missing,
                    "the consumer did not come back within {CONSUMER_HOLD:?}; going on without it"
                );
                let mut seen = self.consumers.borrow_mut();
                for m in &missing {
                    seen.remove(m);
                }
                return;
            }
            self.heartbeat.beat();
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

/// How long a lossless publisher waits for a consumer that went away.
const CONSUMER_HOLD: Duration = Duration::from_secs(30);

/// The subscriber port name of a stage replica's inputs.
fn consumer_port_name(stage: &str, replica: u16) -> anyhow::Result<PortName> {
    let name = format!("{stage}-{replica}");
    PortName::new(&name).map_err(|e| anyhow!("port name `{name}`: {e:?}"))
}

/// The stats a stage publishes while one of its sends waits: its counters as they were when
/// the send began, state [`STATE_BLOCKED`](depthflow_contract::STATE_BLOCKED), once per stats
/// interval. (iceoryx2 calls the backpressure handler, a `Send` function, on the sending
/// thread; it reaches this through [`HeartbeatScope`].)
pub(crate) struct Heartbeat {
    publisher: Rc<Publisher<Ipc, StageStats, ()>>,
    pub(crate) stats: Cell<StageStats>,
    started_ns: u64,
    interval_ns: u64,
    last_ns: Cell<u64>,
}

impl Heartbeat {
    pub(crate) fn new(
        publisher: Rc<Publisher<Ipc, StageStats, ()>>,
        started_ns: u64,
        interval: Duration,
    ) -> Heartbeat {
        Heartbeat {
            publisher,
            stats: Cell::new(StageStats::default()),
            started_ns,
            interval_ns: interval.as_nanos() as u64,
            last_ns: Cell::new(mono_ns()),
        }
    }

    /// Publishes a blocked-state sample if an interval has passed since the last one.
    pub(crate) fn beat(&self) {
        let now = mono_ns();
        if now.saturating_sub(self.last_ns.get()) < self.interval_ns {
            return;
        }
        self.last_ns.set(now);
        let mut s = self.stats.get();
        if s.pid == 0 {
            return;
        }
        s.version = depthflow_contract::FORMAT_VERSION;
        s.state = depthflow_contract::STATE_BLOCKED;
        s.mono_ns = now;
        s.uptime_ns = now.saturating_sub(self.started_ns);
        s.cpu_ns = crate::stats::process_cpu_ns();
        s.rss_bytes = crate::stats::process_rss_bytes();
        let _ = self.publisher.send_copy(s);
    }
}

thread_local! {
    static BEATING: RefCell<Option<Rc<Heartbeat>>> = const { RefCell::new(None) };
}

/// Makes `heartbeat` the one the backpressure handler beats while this scope lives.
struct HeartbeatScope(Option<Rc<Heartbeat>>);

impl HeartbeatScope {
    fn enter(heartbeat: Rc<Heartbeat>) -> HeartbeatScope {
        HeartbeatScope(BEATING.with(|b| b.replace(Some(heartbeat))))
    }
}

impl Drop for HeartbeatScope {
    fn drop(&mut self) {
        let prev = self.0.take();
        BEATING.with(|b| *b.borrow_mut() = prev);
    }
}

fn beat_current() {
    BEATING.with(|b| {
        if let Some(h) = b.borrow().as_ref() {
            h.beat();
        }
    });
}

/// Lossless edges retry until the subscriber has room. While blocked, the handler sleeps
/// briefly (no busy spin), gives up on SIGINT/SIGTERM, and once a second removes dead nodes:
/// a subscriber killed with a full queue would otherwise block its publisher forever. After a
/// cleanup that found a dead node, the sample is discarded for the blocking receiver (the
/// dead one, or, rarely, a live one that happened to be slow at that moment).
fn lossless_backpressure(info: &iceoryx2::port::BackpressureInfo) -> BackpressureAction {
    if termination_requested() {
        return BackpressureAction::DiscardData;
    }
    beat_current();
    let blocked = info.elapsed_time;
    if blocked > Duration::from_secs(1)
        && info.retries.is_multiple_of(50)
        && cleanup_dead_nodes() > 0
    {
        tracing::warn!("a peer died while it held a full queue; skipping it");
        return BackpressureAction::DiscardData;
    }
    let pause = if blocked < Duration::from_millis(1) {
        Duration::from_micros(20)
    } else {
        Duration::from_micros(500)
    };
    std::thread::sleep(pause);
    BackpressureAction::Retry
}

/// Removes the resources of dead nodes; returns how many were removed.
pub(crate) fn cleanup_dead_nodes() -> usize {
    let mut removed = 0;
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

type StatsService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, StageStats, ()>;

/// The stats service: latest-only (a stale stats sample is worth nothing), many publishers.
fn open_stats_service(node: &Node<Ipc>, prefix: &str) -> anyhow::Result<StatsService> {
    let name = service_name(prefix, Edge::Stats)?;
    let s = EdgeSizing::for_edge(Edge::Stats, 8);
    retry("open stats service", node, || {
        node.service_builder(&name)
            .publish_subscribe::<StageStats>()
            .enable_safe_overflow(true)
            .history_size(0)
            .subscriber_max_buffer_size(s.buffer)
            .subscriber_max_borrowed_samples(s.borrowed)
            .max_publishers(s.max_publishers)
            .max_subscribers(s.max_subscribers)
            .max_nodes(s.max_publishers + s.max_subscribers + 4)
            .open_or_create()
    })
}

/// A subscriber to the stats service, for the launcher, `top`, `stats` and tests.
pub fn open_stats_subscriber(
    node: &Node<Ipc>,
    prefix: &str,
) -> anyhow::Result<Subscriber<Ipc, StageStats, ()>> {
    let service = open_stats_service(node, prefix)?;
    retry("create stats subscriber", node, || {
        service.subscriber_builder().create()
    })
    .context("stats subscriber")
}

pub(crate) fn open_stats_publisher(
    node: &Node<Ipc>,
    prefix: &str,
) -> anyhow::Result<Publisher<Ipc, StageStats, ()>> {
    let service = open_stats_service(node, prefix)?;
    retry("create stats publisher", node, || {
        service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
    })
}

/// A sample from a [`Tap`]: valid, or why not.
pub type TapSample<T, H> = Result<Sample<Ipc, [T], H>, String>;

/// A subscriber and listener on an edge for a process that is not a stage (the launcher's
/// sink, `echo`, `record`): same service sizing and QoS as the stages use.
pub struct Tap<T: Debug + ZeroCopySend + 'static, H: EdgeHeader> {
    pub edge: Edge,
    pub subscriber: Subscriber<Ipc, [T], H>,
    pub listener: Listener<Ipc>,
}

impl<T: Debug + ZeroCopySend + 'static, H: EdgeHeader + Default> Tap<T, H> {
    pub fn open(
        node: &Node<Ipc>,
        prefix: &str,
        edge: Edge,
        qos: Qos,
        max_subscribers: usize,
    ) -> anyhow::Result<Self> {
        let sizing = EdgeSizing::for_edge(edge, max_subscribers);
        let pubsub = open_pubsub::<T, H>(node, prefix, edge, qos, sizing)?;
        let event = open_event(node, prefix, edge, sizing)?;
        let buffer = if qos == Qos::Latest { 1 } else { sizing.buffer };
        let subscriber = retry("create subscriber", node, || {
            pubsub.subscriber_builder().buffer_size(buffer).create()
        })?;
        let listener = retry("create listener", node, || {
            event.listener_builder().create()
        })?;
        Ok(Self {
            edge,
            subscriber,
            listener,
        })
    }

    /// Next sample, validated; invalid ones are returned as errors (the caller counts them).
    pub fn receive(&self) -> anyhow::Result<Option<TapSample<T, H>>> {
        let _ = self.listener.try_wait(|_| {});
        match self.subscriber.receive() {
            Ok(Some(s)) => {
                let h = *s.user_header();
                Ok(Some(match h.validate(s.payload().len()) {
                    Ok(()) => Ok(s),
                    Err(e) => Err(format!(
                        "{} sample {} ({}): {e}",
                        self.edge.name(),
                        h.frame().sequence,
                        h.frame().stem()
                    )),
                }))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(anyhow!("receive on {}: {e:?}", self.edge.name())),
        }
    }
}

/// Creates a node for a tool process (launcher, echo, record), cleaning up dead nodes.
pub fn tool_node(
    name: &str,
    iceoryx2_config: Option<&std::path::Path>,
) -> anyhow::Result<Node<Ipc>> {
    let args = crate::StageArgs {
        iceoryx2_config: iceoryx2_config.map(|p| p.to_path_buf()),
        ..Default::default()
    };
    let node = crate::stage::create_node(name, &args)?;
    let _ = node.blocking_cleanup_dead_nodes(Duration::from_millis(500));
    Ok(node)
}

/// The iceoryx2 services named `<prefix>/...`, listed with the given iceoryx2 configuration
/// (the global one without): what a graph of that prefix left behind once it has stopped.
pub fn services_with_prefix(
    prefix: &str,
    iceoryx2_config: Option<&std::path::Path>,
) -> anyhow::Result<Vec<String>> {
    use iceoryx2::prelude::*;
    let config = match iceoryx2_config {
        Some(path) => {
            let p = path.to_string_lossy();
            let file = FilePath::new(p.as_bytes())
                .map_err(|e| anyhow::anyhow!("iceoryx2 config path {p}: {e:?}"))?;
            Config::from_file(&file).map_err(|e| anyhow::anyhow!("iceoryx2 config {p}: {e:?}"))?
        }
        None => Config::global_config().clone(),
    };
    let want = format!("{prefix}/");
    let mut names = vec![];
    ipc::Service::list(&config, |s| {
        let n = s.static_details.name().to_string();
        if n.starts_with(&want) {
            names.push(n);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("list iceoryx2 services: {e:?}"))?;
    Ok(names)
}

type ControlService = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

fn open_control(node: &Node<Ipc>, prefix: &str) -> anyhow::Result<ControlService> {
    let name = control_service_name(prefix);
    let service_name: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| anyhow!("service name `{name}`: {e:?}"))?;
    retry(&format!("open event {name}"), node, || {
        node.service_builder(&service_name)
            .event()
            .max_notifiers(8)
            .max_listeners(16)
            .max_nodes(24)
            .open_or_create()
    })
}

/// A source's end of the control service: created before the source reports ready, so the
/// launcher's start event (sent after it has seen every stage ready) cannot be missed, and
/// kept for the whole run to hear the end of the stream.
pub struct SourceControl {
    _service: ControlService,
    listener: Listener<Ipc>,
    started: bool,
    ended: bool,
}

impl SourceControl {
    pub fn open(node: &Node<Ipc>, prefix: &str) -> anyhow::Result<Self> {
        let service = open_control(node, prefix)?;
        let listener = retry("create control listener", node, || {
            service.listener_builder().create()
        })?;
        Ok(Self {
            _service: service,
            listener,
            started: false,
            ended: false,
        })
    }

    /// Blocks until the start event; false on SIGINT/SIGTERM or the end of the stream.
    pub fn wait_start(&mut self) -> anyhow::Result<bool> {
        loop {
            if termination_requested() || self.ended {
                return Ok(false);
            }
            if self.started {
                return Ok(true);
            }
            let (started, ended) = (&mut self.started, &mut self.ended);
            self.listener
                .timed_wait(
                    |a| {
                        *started |= a.id.as_value() == EVENT_START;
                        *ended |= a.id.as_value() == EVENT_END_OF_STREAM;
                    },
                    Duration::from_millis(100),
                )
                .map_err(|e| anyhow!("wait for the start event: {e:?}"))?;
        }
    }

    /// True once the launcher has asked the source to end its stream (does not block).
    pub fn end_requested(&mut self) -> bool {
        if !self.ended {
            let ended = &mut self.ended;
            // A failed look is not an end: the source goes on, and the launcher falls back to
            // stopping the stages without draining.
            let _ = self
                .listener
                .try_wait(|a| *ended |= a.id.as_value() == EVENT_END_OF_STREAM);
        }
        self.ended
    }
}

/// Opens the start gate of every source waiting on `prefix` (the launcher calls this once
/// all stages and its own tap are up).
pub fn open_start_gate(node: &Node<Ipc>, prefix: &str) -> anyhow::Result<()> {
    notify_control(node, prefix, EVENT_START)
}

fn notify_control(node: &Node<Ipc>, prefix: &str, event: usize) -> anyhow::Result<()> {
    let service = open_control(node, prefix)?;
    let notifier = retry("create control notifier", node, || {
        service.notifier_builder().create()
    })?;
    notifier
        .notify_with_custom_event_id(EventId::new(event))
        .map_err(|e| anyhow!("send control event {event}: {e:?}"))?;
    Ok(())
}

/// Asks every source on `prefix` to end its stream (see [`EVENT_END_OF_STREAM`]).
pub fn send_end_of_stream(node: &Node<Ipc>, prefix: &str) -> anyhow::Result<()> {
    notify_control(node, prefix, EVENT_END_OF_STREAM)
}
