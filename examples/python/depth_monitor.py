#!/usr/bin/env python3
"""A node of the graph in Python: watches a depth edge and publishes per-frame depth statistics.

A `[[node]]` reads any edge and may publish services of its own; `depthflow up` starts,
supervises (restarts, stops) and reports it like a stage:

    [[node]]
    name = "depth-monitor"
    command = ["python3", "{manifest_dir}/../../examples/python/depth_monitor.py"]
    reads = ["clean_depth"]
    publishes = ["depth_stats"]
    [node.config]
    edge = "clean_depth"

For each frame it publishes on `<prefix>/depth_stats` one sample: the frame's header (with
this node's hop stamped) and four f64 values: the fraction of pixels with depth, and the
nearest, farthest and mean depth in metres over those pixels (0 when there are none). A
blinded or unplugged sensor shows at once. Configuration keys: `edge` (raw_depth or
clean_depth), `service` (default depth_stats). It reads latest-wins: on a lossless edge it
still takes part in backpressure, so it keeps up by taking only the newest waiting frame.
"""

import ctypes
import sys

import iceoryx2 as iox2
import numpy as np

from depthflow_graph import Graph, config, monotonic_ns, push_hop, stage_args
from depthflow_types import STAGE_EXTERNAL, FrameHeader, HopStamp, validate_frame

DEFAULTS = {"edge": "clean_depth", "service": "depth_stats"}
VALUES = 4


def main() -> int:
    args = stage_args(__doc__.splitlines()[0])
    cfg = config(args, DEFAULTS)
    if cfg["edge"] not in ("raw_depth", "clean_depth"):
        raise SystemExit(f"edge `{cfg['edge']}`: a depth edge (raw_depth, clean_depth)")
    g = Graph(args, STAGE_EXTERNAL, "depth-monitor")
    inp = g.input(cfg["edge"], ctypes.c_uint16, FrameHeader)
    service = (
        g.node.service_builder(iox2.ServiceName.new(f"{args['prefix']}/{cfg['service']}"))
        .publish_subscribe(iox2.Slice[ctypes.c_double])
        .user_header(FrameHeader)
        .history_size(0)
        .open_or_create()
    )
    event = g.node.service_builder(iox2.ServiceName.new(f"{args['prefix']}/{cfg['service']}")).event().open_or_create()
    publisher = service.publisher_builder().initial_max_slice_len(VALUES).create()
    notifier = event.notifier_builder().create()

    def on_input() -> None:
        newest = None
        while (got := inp.receive()) is not None:
            if newest is not None:
                g.stats.dropped += 1  # latest wins: an older waiting frame is released unread
            newest = got
        if newest is None:
            return
        sample, h, n, received_ns = newest
        pixels = h.width * h.height
        why = validate_frame(h, n // 2, pixels)  # the 0.10.0 binding reports bytes
        if why:
            g.reject(f"frame {h.sequence} ({h.stem_str()}): {why}")
            return
        depth = np.ctypeslib.as_array(ctypes.cast(sample.payload().as_ptr(), ctypes.POINTER(ctypes.c_uint16)), (pixels,))
        valid = depth[depth > 0]
        if valid.size:
            m = valid.astype(np.float64) * h.depth_unit_m
            values = (valid.size / pixels, float(m.min()), float(m.max()), float(m.mean()))
        else:
            values = (0.0, 0.0, 0.0, 0.0)
        out = publisher.loan_slice_uninit(VALUES)
        header = out.user_header().contents
        ctypes.memmove(ctypes.addressof(header), ctypes.addressof(h), ctypes.sizeof(FrameHeader))
        del sample
        payload = (ctypes.c_double * VALUES).from_address(out.payload().as_ptr())
        for i, v in enumerate(values):
            payload[i] = v
        sent_ns = monotonic_ns()
        push_hop(header, HopStamp(STAGE_EXTERNAL, 0, 0, received_ns, sent_ns))
        out.assume_init().send()
        notifier.notify()
        g.stats.frames_out += 1
        g.processing.record(sent_ns - received_ns)

    return g.run([inp], on_input)


if __name__ == "__main__":
    sys.exit(main())
