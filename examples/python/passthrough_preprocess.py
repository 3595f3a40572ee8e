#!/usr/bin/env python3
"""A preprocess stage in Python: raw depth in, the same depth out, through the official iceoryx2 package.

It is what the default graph's preprocess does (hole_fill = "none", cutoff = 1.0: depth
passes through unchanged), written as a process of its own to show that any program that
speaks the contract can stand in for a stage. deploy/pipelines/python-preprocess.toml swaps
it in:

    [[stage]]
    name = "preprocess"
    command = ["python3", "{manifest_dir}/../../examples/python/passthrough_preprocess.py"]

    depthflow up deploy/pipelines/python-preprocess.toml

Started by `depthflow up`, it reads its arguments from DEPTHFLOW_STAGE_ARGS; by hand, from
flags (`--prefix P --replica I --replicas N ...`, see --help). Like a Rust stage it wakes on
the raw_depth event service, takes the frames of its replica (sequence modulo replicas),
validates each header and payload (a bad sample is reported, counted as rejected and
skipped), copies the depth into a loaned clean_depth sample, stamps its hop and publishes
StageStats, so `depthflow up`, `top` and `stats` see it as a stage. SIGINT/SIGTERM end it
after the frame in hand (exit 0).
"""

import ctypes
import sys

from depthflow_graph import Graph, config, stage_args
from depthflow_types import STAGE_IDS, FrameHeader, validate_frame


def main() -> int:
    args = stage_args(__doc__.splitlines()[0])
    config(args, {})  # no keys: a key given is a typo, an error
    g = Graph(args, STAGE_IDS["preprocess"], "preprocess")
    # Subscribe before publishing: `up` takes the first stats sample as "ready", and a
    # stage must be connected to its input by then.
    inp = g.input("raw_depth", ctypes.c_uint16, FrameHeader)
    out = g.output("clean_depth", ctypes.c_uint16, FrameHeader, 640 * 480)

    def on_input() -> None:
        while (got := inp.receive()) is not None:
            sample, h, n, received_ns = got
            pixels = h.width * h.height
            # iceoryx2 0.10.0's binding reports a [u16] slice's length in bytes.
            why = validate_frame(h, n // 2, pixels)
            if why:
                g.reject(f"frame {h.sequence} ({h.stem_str()}): {why}")
                continue
            g.record_queueing(h, received_ns)
            src = sample.payload().as_ptr()
            out.send(h, received_ns, pixels, lambda _h, dst: ctypes.memmove(dst.as_ptr(), src, 2 * pixels))
            del sample

    return g.run([inp], on_input)


if __name__ == "__main__":
    sys.exit(main())
