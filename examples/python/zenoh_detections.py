#!/usr/bin/env python3
"""Prints the detections of a depthflow graph on another host, through its Zenoh bridge.

    pip install eclipse-zenoh
    depthflow up --zenoh listen=tcp/0.0.0.0:7447            # on the robot
    python3 examples/python/zenoh_detections.py --connect tcp/ROBOT:7447 [--count N]

Each Zenoh sample's payload is the contract's bytes, exactly as in shared memory: the
DetectionsHeader, then `count` Detection structs (the ctypes mirrors of depthflow_types.py).
They are checked as the Rust side checks them (format version, sizes, counts, boxes inside the
frame). The attachment is the bridge's stamp (`DFZ1`, then little-endian u64s: sent monotonic
ns, sent wall ns, index on this key, dropped so far), which turns the capture time, stamped on
the robot's monotonic clock, into its wall clock: the latency printed is capture to arrival
here (exact on one machine; across machines as good as their clock synchronisation).
"""

import argparse
import ctypes
import struct
import sys
import time

import zenoh

from depthflow_types import FORMAT_VERSION, Detection, DetectionsHeader, MAX_SEGMENTS, STAGES

STAMP = struct.Struct("<4sQQQQ")


def decode(payload: bytes):
    """(header, [Detection]) or raises ValueError naming what is wrong."""
    hsize, dsize = ctypes.sizeof(DetectionsHeader), ctypes.sizeof(Detection)
    if len(payload) < hsize:
        raise ValueError(f"{len(payload)} bytes, shorter than the {hsize}-byte header")
    header = DetectionsHeader.from_buffer_copy(payload, 0)
    frame = header.frame
    if frame.version != FORMAT_VERSION:
        raise ValueError(f"format version {frame.version} (this client speaks {FORMAT_VERSION})")
    if not (0 < frame.width <= 8192 and 0 < frame.height <= 8192):
        raise ValueError(f"frame size {frame.width}x{frame.height}")
    if header.count > MAX_SEGMENTS or len(payload) != hsize + header.count * dsize:
        raise ValueError(f"{len(payload)} bytes for {header.count} detections")
    dets = [Detection.from_buffer_copy(payload, hsize + i * dsize) for i in range(header.count)]
    for i, d in enumerate(dets):
        b = d.bbox
        if not (b.x0 <= b.x1 <= frame.width and b.y0 <= b.y1 <= frame.height):
            raise ValueError(f"detection {i}: box outside the frame")
    return header, dets


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", action="append", required=True, help="the bridge's endpoint, e.g. tcp/10.0.0.2:7447")
    ap.add_argument("--prefix", default="depthflow")
    ap.add_argument("--count", type=int, default=0, help="exit after this many frames (0: run until Ctrl-C)")
    ap.add_argument("--timeout", type=float, default=0.0, help="give up after this many seconds without a frame (0: never)")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", str(args.connect).replace("'", '"'))
    conf.insert_json5("listen/endpoints", "[]")
    # Multicast scouting off, as on the Rust side: the endpoints say where the peer is.
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/exit_on_failure", "false")
    key = f"depthflow/{args.prefix}/detections"

    frames, missed, last_index = 0, 0, None
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(key)
        print(f"subscribed to {key} at {', '.join(args.connect)}", flush=True)
        started = time.monotonic()
        while args.count == 0 or frames < args.count:
            sample = sub.try_recv()
            if sample is None:
                if args.timeout and time.monotonic() - started > args.timeout:
                    print(f"no detections within {args.timeout} s", file=sys.stderr)
                    return 1
                time.sleep(0.005)
                continue
            now_wall = time.time_ns()
            try:
                header, dets = decode(sample.payload.to_bytes())
            except ValueError as e:
                print(f"invalid sample on {sample.key_expr}: {e}", flush=True)
                continue
            frame = header.frame
            latency = ""
            if sample.attachment is not None:
                raw = sample.attachment.to_bytes()
                if len(raw) == STAMP.size and raw[:4] == b"DFZ1":
                    _, sent_mono, sent_wall, index, _dropped = STAMP.unpack(raw)
                    if last_index is not None and index > last_index + 1:
                        missed += index - last_index - 1
                    last_index = index
                    capture_wall = frame.capture_mono_ns + (sent_wall - sent_mono)
                    latency = f" latency {(now_wall - capture_wall) / 1e6:.2f} ms (network {(now_wall - sent_wall) / 1e6:.2f} ms)"
            hops = ", ".join(
                f"{STAGES.get(h.stage, h.stage)} {(h.sent_ns - h.received_ns) / 1e6:.2f}" for h in frame.valid_hops()
            )
            names = "; ".join(
                f"{d.name()} {d.score:.2f} box ({d.bbox.x0},{d.bbox.y0})-({d.bbox.x1},{d.bbox.y1})" for d in dets
            )
            print(
                f"frame {frame.sequence} {frame.stem_str()}: {len(dets)} objects,{latency} [{hops}] missed {missed} {names}",
                flush=True,
            )
            frames += 1
            started = time.monotonic()
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(0)
