#!/usr/bin/env python3
"""Publishes depth images into a depthflow graph from Python, through the official iceoryx2 package.

The publisher beside subscribe_detections.py: it stands in for the ingest stage, so frames
from anywhere (your own camera driver, a simulator) can enter the graph. This one reads a
folder of depth images as `images:DIR` does (16-bit grey PNG, binary PGM, in natural order;
`?scale=` metres per count, default millimetres, `?fx=&fy=&cx=&cy=`, default Kinect v1):

    [[stage]]
    name = "ingest"
    command = ["python3", "{manifest_dir}/../../examples/python/publish_depth.py"]

    depthflow up MANIFEST --source images:DIR [--frames N] [--loop] [--rate HZ]

`up` hands it the source options in its configuration (keys source, frames, loop, rate,
realtime, depth_scale; first_sequence when it restarts the source). By hand:
`publish_depth.py --prefix P --config 'source = "images:DIR"'`.
Like the Rust source it waits at the launcher's start gate (`wait_start`), ends its stream
on the end-of-stream event (Ctrl-C to `up` drains the graph), publishes StageStats, reports
`finished` when the folder is done and stays up until SIGTERM. An unreadable file is
reported, counted as rejected and skipped.
"""

import ctypes
import os
import re
import sys
import time
from urllib.parse import parse_qsl

from depthflow_graph import STATE_FINISHED, Graph, config, monotonic_ns, stage_args
from depthflow_types import FORMAT_VERSION, STAGE_IDS, STATE_RUNNING, STATE_STOPPED, FrameHeader, set_fixed_str

DEFAULTS = {
    "source": "",
    "frames": None,
    "loop": False,
    "rate": None,
    "realtime": False,
    "depth_scale": None,
    # Set by the launcher when it restarts a killed source: go on from there.
    "first_sequence": 0,
}
KINECT = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5}


def fnv1a(text: str) -> int:
    """shared/ingest's source_id: FNV-1a (64 bit) of the spec text."""
    h = 0xCBF29CE484222325
    for b in text.encode():
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def natural_key(name: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def depth_stem(path: str) -> str:
    stem = os.path.splitext(os.path.basename(path))[0]
    for suffix in ("_depthcrop", "_depth", "-depth"):
        if stem.endswith(suffix) and len(stem) > len(suffix):
            return stem[: -len(suffix)]
    return stem


def read_pgm(path: str):
    with open(path, "rb") as f:
        data = f.read()
    fields, pos = [], 0
    while len(fields) < 4:  # magic, width, height, maxval; comments start with '#'
        m = re.compile(rb"\s*(#[^\n]*\n\s*)*(\S+)").match(data, pos)
        if not m:
            raise ValueError("truncated PGM header")
        fields.append(m.group(2))
        pos = m.end()
    if fields[0] != b"P5":
        raise ValueError("not a binary PGM (P5)")
    w, h, maxval = (int(v) for v in fields[1:])
    pos += 1  # one whitespace byte ends the header
    wide = maxval > 255
    need = w * h * (2 if wide else 1)
    if len(data) - pos < need:
        raise ValueError(f"{len(data) - pos} bytes of pixels, {w}x{h} needs {need}")
    import array

    if wide:
        a = array.array("H", data[pos : pos + need])
        if sys.byteorder == "little":
            a.byteswap()  # PGM stores 16-bit values big-endian
    else:
        a = array.array("H", memoryview(data)[pos : pos + need].tolist())
    return w, h, a.tobytes()


def read_png(path: str):
    try:
        from PIL import Image
    except ImportError as e:
        raise ValueError("reading PNG needs Pillow (pip install pillow)") from e
    import numpy as np

    with Image.open(path) as img:
        if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
            raise ValueError(f"not a 16-bit grey PNG (mode {img.mode})")
        a = np.asarray(img).astype("<u2")
        return img.width, img.height, a.tobytes()


def open_images(spec: str):
    """(files, unit, intrinsics) of an `images:PATH[?...]` spec."""
    if not spec.startswith("images:"):
        raise SystemExit(f"source `{spec}`: this example reads `images:DIR` sources only")
    path, _, query = spec[len("images:") :].partition("?")
    opts = dict(parse_qsl(query, keep_blank_values=True))
    unknown = sorted(set(opts) - {"scale", "fx", "fy", "cx", "cy"})
    if unknown:
        raise SystemExit(f"source `{spec}`: unknown options {unknown} (scale, fx, fy, cx, cy)")
    k = {key: float(opts.get(key, v)) for key, v in KINECT.items()}
    unit = float(opts.get("scale", 0.001))
    if os.path.isdir(path):
        names = sorted(os.listdir(path), key=natural_key)
        files = [os.path.join(path, n) for n in names if n.lower().endswith((".png", ".pgm"))]
    elif os.path.isfile(path):
        files = [path]
    else:
        raise SystemExit(f"source `{spec}`: no such file or directory")
    if not files:
        raise SystemExit(f"source `{spec}`: no PNG or PGM depth images")
    return files, unit, k


def main() -> int:
    args = stage_args(__doc__.splitlines()[0])
    cfg = config(args, DEFAULTS)
    if cfg["realtime"]:
        raise SystemExit("realtime pacing needs time stamps, which image folders do not have")
    files, unit, k = open_images(cfg["source"])
    if cfg["depth_scale"] is not None:
        unit = float(cfg["depth_scale"])
    period = 0.0 if cfg["rate"] in (None, "max") else 1.0 / float(cfg["rate"])
    g = Graph(args, STAGE_IDS["ingest"], "ingest")
    control = g.control()  # before "ready", so the start event cannot be missed
    out = g.output("raw_depth", ctypes.c_uint16, FrameHeader, 640 * 480)
    g.state = STATE_RUNNING
    g.publish_stats()
    print("ingest (python): ready", file=sys.stderr, flush=True)
    if args["wait_start"] and not control.wait_start(g):
        return 0
    source_id = fnv1a(cfg["source"])
    # A restarted source goes on after its predecessor's last sequence, and from the same
    # position in the folder (modulo its length when looping), as the Rust source does.
    sequence = int(cfg["first_sequence"])
    skip = sequence % len(files) if cfg["loop"] else sequence
    last_stats, next_at = time.monotonic(), time.monotonic()
    interval = max(args["stats_interval_ms"], 10) / 1000
    while cfg["frames"] is None or sequence < cfg["frames"]:
        control.poll()
        if control.ended or not g.wait(0):
            break
        todo, skip = files[skip:], 0
        for path in todo:
            if (cfg["frames"] is not None and sequence >= cfg["frames"]) or control.ended:
                break
            t0 = monotonic_ns()
            try:
                w, h, pixels = read_png(path) if path.lower().endswith(".png") else read_pgm(path)
            except (OSError, ValueError) as e:
                g.reject(f"{path}: {e}")
                continue
            read_ns = monotonic_ns() - t0
            if period > 0:  # pacing is idle time, not work: the frame is captured when released
                if not g.wait(next_at - time.monotonic()):
                    return finish(g, 0)
                next_at = max(next_at + period, time.monotonic())
            captured = monotonic_ns() - read_ns
            frame = FrameHeader()
            frame.version, frame.sequence, frame.source_id = FORMAT_VERSION, sequence, source_id
            frame.capture_mono_ns, frame.capture_wall_ns = captured, time.time_ns()
            frame.width, frame.height, frame.depth_unit_m = w, h, unit
            frame.fx, frame.fy, frame.cx, frame.cy = k["fx"], k["fy"], k["cx"], k["cy"]
            set_fixed_str(frame.stem, depth_stem(path))
            out.send(frame, captured, w * h, lambda _h, dst: ctypes.memmove(dst.as_ptr(), pixels, 2 * w * h))
            sequence += 1
            if time.monotonic() - last_stats >= interval:
                g.publish_stats()
                last_stats = time.monotonic()
            control.poll()
        if not cfg["loop"]:
            break
    why = "end of stream requested" if control.ended else "source exhausted"
    print(f"ingest (python): {why} after {sequence} frames", file=sys.stderr, flush=True)
    g.state = STATE_FINISHED
    g.publish_stats()
    while g.wait(interval):  # stay up, as the Rust source does, until SIGTERM
        g.publish_stats()
    return finish(g, 0)


def finish(g: Graph, code: int) -> int:
    g.state = STATE_STOPPED
    g.publish_stats()
    return code


if __name__ == "__main__":
    sys.exit(main())
