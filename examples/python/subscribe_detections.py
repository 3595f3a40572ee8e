#!/usr/bin/env python3
"""Prints the detections of a running depthflow graph, through the official iceoryx2 package.

    pip install iceoryx2==0.10.0
    python3 examples/python/subscribe_detections.py [--prefix depthflow] [--count N]

Wakes on the detections edge's event service (no polling), reads each sample in place and
prints per frame: class, score, box, 3-D centroid, and the end-to-end latency (capture to
arrival here, from the frame header's monotonic stamps).
"""

import argparse
import ctypes
import sys
import time

import iceoryx2 as iox2

from depthflow_types import Detection, DetectionsHeader, STAGES


def monotonic_ns() -> int:
    # The stages stamp CLOCK_MONOTONIC; Python's time.monotonic_ns is the same clock on Linux.
    return time.monotonic_ns()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", default="depthflow")
    ap.add_argument("--count", type=int, default=0, help="exit after this many frames (0: run until Ctrl-C)")
    ap.add_argument("--timeout", type=float, default=60.0, help="give up after this many seconds without the service")
    args = ap.parse_args()

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    name = iox2.ServiceName.new(f"{args.prefix}/detections")

    deadline = time.monotonic() + args.timeout
    while True:
        try:
            service = (
                node.service_builder(name)
                .publish_subscribe(iox2.Slice[Detection])
                .user_header(DetectionsHeader)
                .open()
            )
            event = node.service_builder(name).event().open()
            break
        except Exception as e:  # the graph may not be up yet
            if time.monotonic() > deadline:
                print(f"no depthflow graph with prefix {args.prefix!r}: {e}", file=sys.stderr)
                return 1
            time.sleep(0.2)

    subscriber = service.subscriber_builder().create()
    listener = event.listener_builder().create()
    print(f"subscribed to {args.prefix}/detections", flush=True)

    frames = 0
    try:
        while args.count == 0 or frames < args.count:
            listener.timed_wait(iox2.Duration.from_millis(500))
            while True:
                sample = subscriber.receive()
                if sample is None:
                    break
                header = sample.user_header().contents
                frame = header.frame
                # The binding may report the slice length in bytes; the header's count is
                # authoritative (bounded by the contract's MAX_SEGMENTS).
                n = min(header.count, 64)
                payload = sample.payload()
                base = ctypes.cast(payload.data_ptr, ctypes.POINTER(Detection))
                dets = []
                for i in range(n):
                    d = base[i]
                    x0, y0, x1, y1 = d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1
                    c = d.centroid
                    dets.append(f"{d.name()} {d.score:.2f} box ({x0},{y0})-({x1},{y1}) at ({c[0]:.2f},{c[1]:.2f},{c[2]:.2f}) m")
                latency_ms = (monotonic_ns() - frame.capture_mono_ns) / 1e6
                hops = ", ".join(
                    f"{STAGES.get(h.stage, h.stage)} {(h.sent_ns - h.received_ns) / 1e6:.2f}"
                    for h in frame.valid_hops()
                )
                print(
                    f"frame {frame.sequence} {frame.stem_str()}: {len(dets)} objects, "
                    f"latency {latency_ms:.2f} ms [{hops}] " + "; ".join(dets),
                    flush=True,
                )
                frames += 1
    except (KeyboardInterrupt, iox2.ListenerWaitError):
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
