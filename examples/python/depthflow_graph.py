"""What shared/runtime does for a Rust stage, for a process of the graph written in Python.

A process that `depthflow up` starts (a swapped-in stage, a `[[node]]`) finds its arguments
in the environment variable DEPTHFLOW_STAGE_ARGS, one JSON object with the fields of the
runtime's `StageArgs` (prefix, replica, replicas, qos_in, qos_out, config as TOML text,
stats_interval_ms, iceoryx2_config, max_subscribers, wait_start, name). Started by hand, the
same fields are read from flags (`--prefix depthflow --replica 0 ...`).

This module opens the graph's services with the sizes the Rust stages use (an iceoryx2
service's sizes are fixed by whoever creates it, so every opener must ask for the same),
wakes on event services (no polling), filters replicas by sequence, validates what it reads,
stamps hops and publishes the contract's StageStats, so `depthflow up`, `top` and `stats`
see the process as they see a Rust stage.
"""

import argparse
import ctypes
import json
import math
import os
import sys
import time
import tomllib

import iceoryx2 as iox2

from depthflow_types import (
    EVENT_END_OF_STREAM,
    EVENT_PUBLISHER_CREATED,
    EVENT_START,
    FORMAT_VERSION,
    LATENCY_BUCKET_COUNT,
    LATENCY_BUCKETS_MS,
    MAX_HOPS,
    STATE_FINISHED,
    STATE_READY,
    STATE_RUNNING,
    STATE_STOPPED,
    HopStamp,
    LatencySummary,
    StageStats,
    set_fixed_str,
)

DEFAULT_ARGS = {
    "name": None,
    "prefix": "depthflow",
    "replica": 0,
    "replicas": 1,
    "qos_in": "lossless",
    "qos_out": "lossless",
    "config": "",
    "config_file": None,
    "stats_interval_ms": 1000,
    "iceoryx2_config": None,
    "max_subscribers": 8,
    "wait_start": False,
}

# shared/runtime/src/edge.rs, EdgeSizing
EDGE_MAX_PUBLISHERS = 8
EDGE_BUFFER = 4
EDGE_BORROWED = 4
STATS_MAX_PUBLISHERS = 64
STATS_MAX_SUBSCRIBERS = 8
STATS_BUFFER = 8
STATS_BORROWED = 2


def monotonic_ns() -> int:
    """CLOCK_MONOTONIC, the clock every stage stamps (time.monotonic_ns is it on Linux)."""
    return time.monotonic_ns()


def stage_args(description: str) -> dict:
    """The process's StageArgs: DEPTHFLOW_STAGE_ARGS when the launcher started it, else flags."""
    text = os.environ.get("DEPTHFLOW_STAGE_ARGS")
    if text:
        given = json.loads(text)
        unknown = sorted(set(given) - set(DEFAULT_ARGS))
        if unknown:
            sys.exit(f"DEPTHFLOW_STAGE_ARGS: unknown fields {unknown} (known: {sorted(DEFAULT_ARGS)})")
        return {**DEFAULT_ARGS, **given}
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--prefix", default=os.environ.get("DEPTHFLOW_PREFIX", "depthflow"), help="service name prefix of the graph")
    ap.add_argument("--name", default=None, help="name in the stats (default: the stage's)")
    ap.add_argument("--replica", type=int, default=0, help="this process's replica index")
    ap.add_argument("--replicas", type=int, default=1, help="replicas of this stage")
    ap.add_argument("--qos-in", choices=["lossless", "latest"], default="lossless", help="QoS of the input edge")
    ap.add_argument("--qos-out", choices=["lossless", "latest"], default="lossless", help="QoS of the output edge")
    ap.add_argument("--config", default="", help="configuration as inline TOML")
    ap.add_argument("--stats-interval-ms", type=int, default=1000, help="stats publication period")
    ap.add_argument("--iceoryx2-config", default=os.environ.get("DEPTHFLOW_ICEORYX2_CONFIG"), help="iceoryx2 configuration file")
    ap.add_argument("--max-subscribers", type=int, default=8, help="most subscribers per edge")
    ap.add_argument("--wait-start", action="store_true", help="sources: publish nothing until the launcher's start event")
    return {**DEFAULT_ARGS, **vars(ap.parse_args())}


def config(args: dict, defaults: dict) -> dict:
    """The process's configuration table (TOML), unknown keys an error as in a Rust stage."""
    table = tomllib.loads(args.get("config") or "")
    unknown = sorted(set(table) - set(defaults))
    if unknown:
        sys.exit(f"configuration: unknown keys {unknown} (known: {sorted(defaults)})")
    return {**defaults, **table}


class Histogram:
    """Latencies in ns: log-spaced bins (1 % wide) for the percentiles, and the contract's
    fixed buckets (LATENCY_BUCKETS_MS) for Prometheus."""

    STEP = math.log(1.01)

    def __init__(self):
        self.bins = {}
        self.count = 0
        self.sum = 0
        self.max = 0
        self.buckets = [0] * LATENCY_BUCKET_COUNT

    def record(self, ns: int) -> None:
        ns = max(int(ns), 1)
        k = int(math.log(ns) / self.STEP)
        self.bins[k] = self.bins.get(k, 0) + 1
        self.count += 1
        self.sum += ns
        self.max = max(self.max, ns)
        ms = ns / 1e6
        i = next((i for i, b in enumerate(LATENCY_BUCKETS_MS) if ms <= b), len(LATENCY_BUCKETS_MS))
        self.buckets[i] += 1

    def _quantile(self, q: float) -> int:
        if self.count == 0:
            return 0
        want = math.ceil(q * self.count)
        seen = 0
        for k in sorted(self.bins):
            seen += self.bins[k]
            if seen >= want:
                return min(int(math.exp((k + 1) * self.STEP)), self.max)
        return self.max

    def summary(self) -> LatencySummary:
        s = LatencySummary()
        s.count, s.sum_ns, s.max_ns = self.count, self.sum, self.max
        s.p50_ns, s.p90_ns, s.p99_ns = self._quantile(0.5), self._quantile(0.9), self._quantile(0.99)
        for i, v in enumerate(self.buckets):
            s.buckets[i] = v
        return s


def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


class Input:
    """One input edge: subscriber, listener, replica filter, validation."""

    def __init__(self, graph, edge, payload_type, header_type, primary=True):
        self.graph, self.edge, self.primary = graph, edge, primary
        latest = graph.args["qos_in"] == "latest"
        pubsub, event = graph.open_edge(edge, payload_type, header_type, latest)
        buffer = 1 if latest else EDGE_BUFFER
        self.subscriber = pubsub.subscriber_builder().buffer_size(buffer).create()
        self.listener = event.listener_builder().create()
        self.element_size = ctypes.sizeof(payload_type)

    def receive(self):
        """Next sample for this replica, (sample, header, elements, received_ns), or None."""
        g = self.graph
        while True:
            sample = self.subscriber.receive()
            if sample is None:
                return None
            received_ns = monotonic_ns()
            header = sample.user_header().contents
            seq = header.frame.sequence if hasattr(header, "frame") else header.sequence
            if seq % g.args["replicas"] != g.args["replica"]:
                if self.primary:
                    g.stats.skipped += 1
                continue
            if self.primary:
                g.stats.frames_in += 1
            # The binding may report a slice's length in bytes (0.10.0 does for [u16]).
            n = sample.payload().len()
            return sample, header, n, received_ns


class Output:
    """One output edge: publisher and the notifier that wakes its subscribers."""

    def __init__(self, graph, edge, payload_type, header_type, initial_len):
        self.graph, self.edge = graph, edge
        latest = graph.args["qos_out"] == "latest"
        pubsub, event = graph.open_edge(edge, payload_type, header_type, latest)
        strategy = iox2.BackpressureStrategy.DiscardData if latest else iox2.BackpressureStrategy.RetryUntilDelivered
        self.publisher = (
            pubsub.publisher_builder()
            .initial_max_slice_len(max(initial_len, 1))
            .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
            .max_loaned_samples(2)
            .backpressure_strategy(strategy)
            .create()
        )
        self.notifier = event.notifier_builder().create()

    def send(self, frame, received_ns: int, n: int, fill) -> None:
        """Loans `n` elements, lets `fill(header, payload_slice)` write them, copies the frame
        header of `frame` with this hop stamped, sends and notifies."""
        g = self.graph
        sample = self.publisher.loan_slice_uninit(n)
        header = sample.user_header().contents
        target = header.frame if hasattr(header, "frame") else header
        ctypes.memmove(ctypes.addressof(target), ctypes.addressof(frame), ctypes.sizeof(frame))
        fill(header, sample.payload())
        sent_ns = monotonic_ns()
        push_hop(target, HopStamp(g.stage_id, g.args["replica"], 0, received_ns, sent_ns))
        sample.assume_init().send()
        self.notifier.notify()
        g.stats.frames_out += 1
        g.processing.record(sent_ns - received_ns)
        if target.capture_mono_ns > 0:
            g.end_to_end.record(sent_ns - target.capture_mono_ns)


def push_hop(frame, hop: HopStamp) -> None:
    """FrameHeader::push_hop: appends, or when full drops the oldest non-source stamp."""
    n = min(frame.hop_count, MAX_HOPS)
    if n < MAX_HOPS:
        frame.hops[n] = hop
        frame.hop_count = n + 1
    else:
        for i in range(1, MAX_HOPS - 1):
            frame.hops[i] = frame.hops[i + 1]
        frame.hops[MAX_HOPS - 1] = hop
        frame.hop_count = MAX_HOPS


class Graph:
    """A process of the graph: node, stats publisher, edges, the event loop."""

    def __init__(self, args: dict, stage_id: int, default_name: str):
        self.args = args
        self.stage_id = stage_id
        self.name = args.get("name") or default_name
        iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
        builder = iox2.NodeBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
        if args.get("iceoryx2_config"):
            cfg = iox2.config.from_file(iox2.FilePath.new(args["iceoryx2_config"]))
            builder = builder.config(cfg)
        node_name = f"{self.name}-{args['replica']}-py"
        self.node = builder.name(iox2.NodeName.new(node_name)).create(iox2.ServiceType.Ipc)
        self.node.try_cleanup_dead_nodes()
        stats_service = (
            self.node.service_builder(iox2.ServiceName.new(f"{args['prefix']}/stats"))
            .publish_subscribe(StageStats)
            .enable_safe_overflow(True)
            .history_size(0)
            .subscriber_max_buffer_size(STATS_BUFFER)
            .subscriber_max_borrowed_samples(STATS_BORROWED)
            .max_publishers(STATS_MAX_PUBLISHERS)
            .max_subscribers(STATS_MAX_SUBSCRIBERS)
            .max_nodes(STATS_MAX_PUBLISHERS + STATS_MAX_SUBSCRIBERS + 4)
            .open_or_create()
        )
        self.stats_publisher = (
            stats_service.publisher_builder().backpressure_strategy(iox2.BackpressureStrategy.DiscardData).create()
        )
        self.stats = StageStats()
        self.stats.version = FORMAT_VERSION
        self.stats.stage = stage_id
        self.stats.replica = args["replica"]
        self.stats.replicas = args["replicas"]
        self.stats.pid = os.getpid()
        set_fixed_str(self.stats.name, self.name)
        self.state = STATE_READY
        self.started_ns = monotonic_ns()
        self.processing = Histogram()
        self.queueing = Histogram()
        self.end_to_end = Histogram()

    def open_edge(self, edge: str, payload_type, header_type, latest: bool):
        """The pub-sub and event services of `<prefix>/<edge>`, sized as the Rust stages size them."""
        name = iox2.ServiceName.new(f"{self.args['prefix']}/{edge}")
        max_sub = self.args["max_subscribers"]
        pubsub = (
            self.node.service_builder(name)
            .publish_subscribe(iox2.Slice[payload_type])
            .user_header(header_type)
            .enable_safe_overflow(latest)
            .history_size(0)
            .subscriber_max_buffer_size(EDGE_BUFFER)
            .subscriber_max_borrowed_samples(EDGE_BORROWED)
            .max_publishers(EDGE_MAX_PUBLISHERS)
            .max_subscribers(max_sub)
            .max_nodes(EDGE_MAX_PUBLISHERS + max_sub + 4)
            .open_or_create()
        )
        event = (
            self.node.service_builder(name)
            .event()
            .notifier_created_event(iox2.EventId.new(EVENT_PUBLISHER_CREATED))
            .max_notifiers(EDGE_MAX_PUBLISHERS + 2)
            .max_listeners(max_sub + 2)
            .max_nodes(EDGE_MAX_PUBLISHERS + max_sub + 4)
            .open_or_create()
        )
        return pubsub, event

    def input(self, edge, payload_type, header_type) -> Input:
        return Input(self, edge, payload_type, header_type)

    def output(self, edge, payload_type, header_type, initial_len) -> Output:
        return Output(self, edge, payload_type, header_type, initial_len)

    def reject(self, what: str) -> None:
        print(f"{self.name}: rejected {what}", file=sys.stderr, flush=True)
        self.stats.rejected += 1

    def publish_stats(self) -> None:
        now = monotonic_ns()
        s = self.stats
        s.state = self.state
        s.mono_ns = now
        s.uptime_ns = now - self.started_ns
        s.processing = self.processing.summary()
        s.queueing = self.queueing.summary()
        s.end_to_end = self.end_to_end.summary()
        s.cpu_ns = time.process_time_ns()
        s.rss_bytes = _rss_bytes()
        self.stats_publisher.send_copy(s)

    def record_queueing(self, frame, received_ns: int) -> None:
        hops = frame.valid_hops()
        if hops:
            self.queueing.record(received_ns - hops[-1].sent_ns)

    def run(self, inputs, on_input) -> int:
        """Waits on the inputs' listeners and the stats timer, calls `on_input()` after every
        wake-up (it drains the inputs), returns 0 after SIGINT/SIGTERM."""
        waitset = (
            iox2.WaitSetBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
            .create(iox2.ServiceType.Ipc)
        )
        guards = [waitset.attach_notification(i.listener) for i in inputs]
        tick = waitset.attach_interval(iox2.Duration.from_millis(max(self.args["stats_interval_ms"], 10)))
        tick_id = iox2.WaitSetAttachmentId.from_guard(tick)
        self.state = STATE_RUNNING
        self.publish_stats()
        print(f"{self.name} replica {self.args['replica']}: ready", file=sys.stderr, flush=True)
        on_input()  # samples may have arrived before the listeners were attached
        try:
            while True:
                fired, result = waitset.wait_and_process()
                if result in (iox2.WaitSetRunResult.TerminationRequest, iox2.WaitSetRunResult.Interrupt):
                    break
                if tick_id in fired:
                    self.publish_stats()
                for i in inputs:
                    i.listener.try_wait()
                on_input()
        finally:
            del guards
            self.state = STATE_STOPPED
            self.publish_stats()
        return 0

    def control(self):
        """A source's listener on `<prefix>/control` (the launcher's start and end of stream)."""
        event = (
            self.node.service_builder(iox2.ServiceName.new(f"{self.args['prefix']}/control"))
            .event()
            .max_notifiers(8)
            .max_listeners(16)
            .max_nodes(24)
            .open_or_create()
        )
        return Control(event.listener_builder().create())

    def wait(self, seconds: float) -> bool:
        """Sleeps; False once SIGINT/SIGTERM has arrived."""
        try:
            self.node.wait(iox2.Duration.from_secs_f64(max(seconds, 0.0)))
            return True
        except iox2.NodeWaitFailure:
            return False


def event_value(e) -> int:
    """The id of an event as an int: `timed_wait` gives EventActivations (`.id`), whose
    EventId has `as_value` as a property in the 0.10 binding (a method in others)."""
    for obj in (getattr(e, "id", None), e):
        v = getattr(obj, "as_value", None)
        if v is not None:
            return v() if callable(v) else v
        if isinstance(obj, int):
            return obj
    raise TypeError(f"not an event: {e!r}")


class Control:
    """The start gate and end of stream of a source, as shared/runtime's SourceControl."""

    def __init__(self, listener):
        self.listener = listener
        self.started = False
        self.ended = False

    def _take(self, events) -> None:
        for e in events:
            v = event_value(e)
            self.started |= v == EVENT_START
            self.ended |= v == EVENT_END_OF_STREAM

    def poll(self) -> None:
        self._take(self.listener.try_wait())

    def wait_start(self, graph: Graph) -> bool:
        while not (self.started or self.ended):
            self._take(self.listener.timed_wait(iox2.Duration.from_millis(100)))
            if not graph.wait(0):
                return False
        return self.started and not self.ended


__all__ = [
    "Graph",
    "Input",
    "Output",
    "Control",
    "Histogram",
    "STATE_FINISHED",
    "config",
    "monotonic_ns",
    "push_hop",
    "stage_args",
]
