use crate::args::StageArgs;
use crate::clock::mono_ns;
use crate::edge::{Input, Output, SourceControl, open_stats_publisher};
use crate::stats::{LatencyHistogram, process_cpu_ns, process_rss_bytes};
use anyhow::{Context, anyhow};
use depthflow_contract::{
    Edge, EdgeHeader, FORMAT_VERSION, STATE_FINISHED, STATE_READY, STATE_RUNNING, STATE_STOPPED,
    StageId, StageStats,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::waitset::{WaitSetRunError, WaitSetRunResult};
use std::fmt::Debug;
use std::rc::Rc;
use std::time::Duration;

type Ipc = ipc::Service;

/// How many SIGINT/SIGTERM have arrived (iceoryx2's node installs the handler). iceoryx2's
/// flag is consumed by whoever reads it first (`Node::wait`, a WaitSet, these functions), so
/// every sighting is counted here and every later caller sees it too. The launcher counts: a
/// second Ctrl-C stops at once what the first asked to drain.
static TERMINATIONS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

/// Number of termination requests seen so far.
pub fn termination_count() -> u32 {
    use std::sync::atomic::Ordering::Relaxed;
    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
        TERMINATIONS.fetch_add(1, Relaxed);
    }
    TERMINATIONS.load(Relaxed)
}

/// SIGINT or SIGTERM has arrived.
pub fn termination_requested() -> bool {
    termination_count() > 0
}

/// Records a termination that iceoryx2 reported (and consumed) itself.
pub fn note_termination() {
    TERMINATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
}

/// Notes a WaitSet run that ended on SIGINT/SIGTERM.
pub fn note_waitset_result(result: &Result<WaitSetRunResult, WaitSetRunError>) {
    if matches!(
        result,
        Ok(WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt)
    ) {
        note_termination();
    }
}

/// `Node::wait` that keeps the termination flag: false once SIGINT/SIGTERM has arrived.
pub fn node_wait(node: &Node<Ipc>, d: Duration) -> bool {
    if termination_requested() {
        return false;
    }
    match node.wait(d) {
        Ok(()) => !termination_requested(),
        Err(_) => {
            note_termination();
            false
        }
    }
}

/// One stage process: its node, its counters and histograms, its stats publisher. The
/// [`crate::Stage`] trait's runner and any program built on the runtime (a bridge, a tool)
/// use it.
pub struct StageProcess {
    id: StageId,
    name: String,
    args: StageArgs,
    node: Node<Ipc>,
    /// Shared with the outputs, which publish heartbeats while a send waits.
    stats_publisher: Rc<Publisher<Ipc, StageStats, ()>>,
    stats: StageStats,
    started_ns: u64,
    last_published_ns: u64,
    processing: LatencyHistogram,
    pub(crate) queueing: LatencyHistogram,
    end_to_end: LatencyHistogram,
    state: u32,
    /// A source's control listener (start, end of stream); None for other stages.
    control: Option<SourceControl>,
}

impl StageProcess {
    /// Creates the node (cleaning up after dead peers first) and the stats publisher.
    pub fn new(id: StageId, args: &StageArgs) -> anyhow::Result<StageProcess> {
        Self::named(id, args.name.as_deref().unwrap_or(id.name()), args)
    }

    /// Like [`StageProcess::new`] with a custom name in the stats (e.g. a tool or external stage).
    pub fn named(id: StageId, name: &str, args: &StageArgs) -> anyhow::Result<StageProcess> {
        if args.replicas == 0 || args.replica >= args.replicas {
            return Err(anyhow!(
                "replica {} of {} is out of range",
                args.replica,
                args.replicas
            ));
        }
        let node = create_node(&format!("{name}-{}", args.replica), args)?;
        let state = node.blocking_cleanup_dead_nodes(Duration::from_millis(500));
        if state.cleanups > 0 {
            tracing::info!(
                "removed the resources of {} dead node(s) left by a killed process",
                state.cleanups
            );
        }
        let stats_publisher = Rc::new(open_stats_publisher(&node, &args.prefix)?);
        let mut stats = StageStats {
            stage: id as u16,
            replica: args.replica,
            replicas: args.replicas as u32,
            pid: std::process::id(),
            ..Default::default()
        };
        stats.set_name(name);
        Ok(StageProcess {
            id,
            name: name.to_string(),
            args: args.clone(),
            node,
            stats_publisher,
            stats,
            started_ns: mono_ns(),
            last_published_ns: 0,
            processing: LatencyHistogram::new(),
            queueing: LatencyHistogram::new(),
            end_to_end: LatencyHistogram::new(),
            state: STATE_READY,
            control: None,
        })
    }

    pub fn id(&self) -> StageId {
        self.id
    }
    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn args(&self) -> &StageArgs {
        &self.args
    }
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }
    /// The counters (frames in/out, dropped, rejected, skipped).
    pub fn stats_mut(&mut self) -> &mut StageStats {
        &mut self.stats
    }
    pub fn stats(&self) -> &StageStats {
        &self.stats
    }

    /// The stage's typed configuration from `--config-file` / `--config`.
    pub fn config<T: serde::de::DeserializeOwned>(&self) -> anyhow::Result<T> {
        self.args.stage_config()
    }

    /// The primary input: its frames are counted in `frames_in` and split among replicas.
    pub fn input<T, H>(&self, edge: Edge) -> anyhow::Result<Input<T, H>>
    where
        T: Debug + ZeroCopySend + 'static,
        H: EdgeHeader + Default,
    {
        Input::open(self, edge, true).with_context(|| format!("input {}", edge.name()))
    }

    /// A second input joined to the primary one by sequence (not counted in `frames_in`).
    pub fn side_input<T, H>(&self, edge: Edge) -> anyhow::Result<Input<T, H>>
    where
        T: Debug + ZeroCopySend + 'static,
        H: EdgeHeader + Default,
    {
        Input::open(self, edge, false).with_context(|| format!("input {}", edge.name()))
    }

    /// The output edge; `initial_len` elements is the expected payload size (it grows by
    /// powers of two if a frame needs more).
    pub fn output<T, H>(&self, edge: Edge, initial_len: usize) -> anyhow::Result<Output<T, H>>
    where
        T: Debug + ZeroCopySend + Default + Copy + 'static,
        H: EdgeHeader + Default,
    {
        Output::open(self, edge, initial_len).with_context(|| format!("output {}", edge.name()))
    }

    pub(crate) fn record_sent(&mut self, received_ns: u64, sent_ns: u64, capture_ns: u64) {
        self.stats.frames_out += 1;
        self.processing.record(sent_ns.saturating_sub(received_ns));
        if capture_ns > 0 {
            self.end_to_end.record(sent_ns.saturating_sub(capture_ns));
        }
    }

    /// Records a processed frame that produced no output sample (e.g. a sink).
    pub fn record_consumed(&mut self, received_ns: u64, capture_ns: u64) {
        self.record_sent(received_ns, mono_ns(), capture_ns);
    }

    /// A heartbeat source for an output of this stage (see [`crate::edge`]).
    pub(crate) fn heartbeat(&self) -> crate::edge::Heartbeat {
        crate::edge::Heartbeat::new(
            self.stats_publisher.clone(),
            self.started_ns,
            self.stats_interval(),
        )
    }

    /// Publishes the stats if an interval has passed since the last time: a stage busy with
    /// a full input queue (it never waits, so the loop's timer never fires) still reports.
    pub fn maybe_publish_stats(&mut self) {
        if mono_ns().saturating_sub(self.last_published_ns)
            >= self.stats_interval().as_nanos() as u64
        {
            self.publish_stats();
        }
    }

    /// Publishes the counters as they are now, without recomputing the latency summaries
    /// (they stay as the last [`StageProcess::publish_stats`] left them): cheap enough for every
    /// frame of a source, whose exact count tells the launcher, should the source die,
    /// where its replacement goes on.
    pub fn publish_counters(&mut self) {
        let now = mono_ns();
        let mut s = self.stats;
        s.version = FORMAT_VERSION;
        s.state = self.state;
        s.mono_ns = now;
        s.uptime_ns = now.saturating_sub(self.started_ns);
        if let Err(e) = self.stats_publisher.send_copy(s) {
            tracing::debug!("stats not sent: {e:?}");
        }
    }

    /// Records a frame whose output left the graph at `sent_ns` (a bridge's publication on
    /// another transport, done by a thread of its own): counted in `frames_out`, with its
    /// processing (received to sent) and end-to-end (capture to sent) times.
    pub fn record_output(&mut self, received_ns: u64, sent_ns: u64, capture_ns: u64) {
        self.record_sent(received_ns, sent_ns, capture_ns);
    }

    /// Publishes the current stats sample (also called by the loop once per interval).
    pub fn publish_stats(&mut self) {
        let now = mono_ns();
        self.last_published_ns = now;
        self.stats.version = FORMAT_VERSION;
        self.stats.state = self.state;
        self.stats.mono_ns = now;
        self.stats.uptime_ns = now.saturating_sub(self.started_ns);
        self.stats.processing = self.processing.summary();
        self.stats.queueing = self.queueing.summary();
        self.stats.end_to_end = self.end_to_end.summary();
        self.stats.cpu_ns = process_cpu_ns();
        self.stats.rss_bytes = process_rss_bytes();
        if let Err(e) = self.stats_publisher.send_copy(self.stats) {
            tracing::debug!("stats not sent: {e:?}");
        }
    }

    /// Marks a finite source as exhausted (ingest).
    pub fn set_finished(&mut self) {
        self.state = STATE_FINISHED;
        self.publish_stats();
    }

    fn stats_interval(&self) -> Duration {
        Duration::from_millis(self.args.stats_interval_ms.max(10))
    }

    /// The event loop of a stage with inputs: waits on the inputs' listeners and the stats
    /// timer, calls `on_input` after every wake-up (it should drain its inputs), and returns
    /// after SIGINT/SIGTERM once the call in progress has finished.
    pub fn run(
        &mut self,
        listeners: &[&Listener<Ipc>],
        mut on_input: impl FnMut(&mut StageProcess) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        let waitset = WaitSetBuilder::new()
            .create::<Ipc>()
            .map_err(|e| anyhow!("waitset: {e:?}"))?;
        let mut guards = Vec::with_capacity(listeners.len());
        for l in listeners {
            guards.push(
                waitset
                    .attach_notification(*l)
                    .map_err(|e| anyhow!("attach listener: {e:?}"))?,
            );
        }
        let tick = waitset
            .attach_interval(self.stats_interval())
            .map_err(|e| anyhow!("attach interval: {e:?}"))?;
        self.state = STATE_RUNNING;
        self.publish_stats();
        tracing::info!(stage = %self.name, replica = self.args.replica, "ready");
        // Samples may have arrived before the listeners were attached.
        on_input(self)?;
        let mut failure = None;
        let result = waitset.wait_and_process(|id| {
            if id.has_event_from(&tick) {
                self.publish_stats();
            }
            for l in listeners {
                let _ = l.try_wait(|_| {});
            }
            match on_input(self) {
                // A signal seen inside the callback (e.g. by the backpressure handler) is no
                // longer visible to the WaitSet: stop here.
                Ok(()) if termination_requested() => CallbackProgression::Stop,
                Ok(()) => CallbackProgression::Continue,
                Err(e) => {
                    failure = Some(e);
                    CallbackProgression::Stop
                }
            }
        });
        note_waitset_result(&result);
        drop(guards);
        self.state = STATE_STOPPED;
        self.publish_stats();
        if let Some(e) = failure {
            return Err(e);
        }
        result.map_err(|e| anyhow!("waitset: {e:?}"))?;
        tracing::info!(stage = %self.name, replica = self.args.replica, "stopped");
        Ok(())
    }

    /// The loop of a source stage (ingest): `produce` publishes one frame per call and
    /// returns false when the source is exhausted. Stats go out once per interval. After the
    /// end the process stays up (reporting `finished`) until SIGINT/SIGTERM, so the frames it
    /// published stay readable and the launcher sees its final counts. The launcher's end of
    /// stream event ends the stream the same way (it drains the graph on Ctrl-C).
    pub fn run_source(
        &mut self,
        mut produce: impl FnMut(&mut StageProcess) -> anyhow::Result<bool>,
    ) -> anyhow::Result<()> {
        // Always listened to, not only with --wait-start: a restarted source must hear the
        // end of the stream too.
        let mut control = SourceControl::open(&self.node, &self.args.prefix)?;
        self.state = STATE_RUNNING;
        self.publish_stats();
        tracing::info!(stage = %self.name, "ready");
        let started = if self.args.wait_start {
            control.wait_start()?
        } else {
            true
        };
        self.control = Some(control);
        let interval = self.stats_interval();
        let mut last = std::time::Instant::now();
        let mut more = true;
        while more && started {
            if !node_wait(&self.node, Duration::ZERO) || self.end_requested() {
                break;
            }
            more = produce(self)?;
            if last.elapsed() >= interval {
                self.publish_stats();
                last = std::time::Instant::now();
            } else {
                self.publish_counters();
            }
        }
        let ended = self.end_requested();
        if (!more || ended) && !termination_requested() {
            tracing::info!(
                stage = %self.name,
                frames = self.stats.frames_out,
                rejected = self.stats.rejected,
                "{}",
                if ended { "end of stream requested" } else { "source exhausted" }
            );
            self.set_finished();
            while node_wait(&self.node, interval) {
                self.publish_stats();
            }
        }
        self.state = STATE_STOPPED;
        self.publish_stats();
        Ok(())
    }

    fn end_requested(&mut self) -> bool {
        self.control.as_mut().is_some_and(|c| c.end_requested())
    }

    /// Sleeps up to `d`, waking early on SIGINT/SIGTERM or a source's end of stream (returns
    /// false then).
    pub fn sleep(&mut self, d: Duration) -> bool {
        // Slices keep a slow pace (or a recording's long gap) from holding up the end, and
        // the stats (the launcher's sign of life) going out.
        let until = std::time::Instant::now() + d;
        loop {
            self.maybe_publish_stats();
            if self.end_requested() {
                return false;
            }
            let left = until.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return true;
            }
            if !node_wait(&self.node, left.min(Duration::from_millis(50))) {
                return false;
            }
        }
    }
}

/// A node named after the process, with the iceoryx2 config from `--iceoryx2-config`.
pub(crate) fn create_node(name: &str, args: &StageArgs) -> anyhow::Result<Node<Ipc>> {
    let node_name: NodeName = name
        .try_into()
        .map_err(|e| anyhow!("node name `{name}`: {e:?}"))?;
    let mut builder = NodeBuilder::new().name(&node_name);
    let config;
    if let Some(path) = &args.iceoryx2_config {
        let p = path.to_string_lossy();
        let file =
            FilePath::new(p.as_bytes()).map_err(|e| anyhow!("iceoryx2 config path {p}: {e:?}"))?;
        config = Config::from_file(&file).map_err(|e| anyhow!("iceoryx2 config {p}: {e:?}"))?;
        // WaitSets and node listings use the global config: make it the same file.
        let _ = Config::setup_global_config_from_file(&file);
        builder = builder.config(&config);
    }
    builder
        .create::<Ipc>()
        .map_err(|e| anyhow!("create node {name}: {e:?}"))
}
