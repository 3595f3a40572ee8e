#!/usr/bin/env python3
"""Writes depth recordings with the independent `rosbags` package (pip install rosbags), for
the `rosbag:` source's tests: a ROS 1 bag (uncompressed, bz2 or lz4 chunks) or a ROS 2 bag
directory (sqlite3 or mcap storage, optionally split over several files).

Frame i holds depth_mm(x, y, i) below at 640 x 480, as 16UC1 millimetres or 32FC1 metres
(0 = no reading, written as NaN in 32FC1); header.stamp = 1700000000 s + i / 30 s. A colour
topic comes first (so the depth topic must be found, not taken first), and a CameraInfo in the
depth topic's namespace unless --no-camera-info.
"""

import argparse
import shutil
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

W, H = 640, 480
DEPTH = "/camera/depth/image_raw"
INFO = "/camera/depth/camera_info"
COLOUR = "/camera/rgb/image_color"
K = [580.5, 0.0, 318.75, 0.0, 581.25, 241.5, 0.0, 0.0, 1.0]


def depth_mm(i):
    y, x = np.mgrid[0:H, 0:W].astype(np.int64)
    d = 400 + (7 * x + 3 * y + 13 * i) % 3600
    d[(x + 2 * y + i) % 41 == 0] = 0
    return d.astype(np.uint16)


def messages(ts, ros1, args):
    Image = ts.types["sensor_msgs/msg/Image"]
    Info = ts.types["sensor_msgs/msg/CameraInfo"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Roi = ts.types["sensor_msgs/msg/RegionOfInterest"]

    def header(i):
        t = Time(sec=1_700_000_000 + i // 30, nanosec=(i % 30) * 33_333_333)
        extra = {"seq": i} if ros1 else {}
        return Header(stamp=t, frame_id="camera_depth_optical_frame", **extra)

    for i in range(args.frames):
        stamp_ns = (1_700_000_000 + i // 30) * 1_000_000_000 + (i % 30) * 33_333_333
        log = stamp_ns + 1_000_000
        if i % 3 == 0:
            rgb = np.full(4 * 4 * 3, i % 256, dtype=np.uint8)
            yield COLOUR, "sensor_msgs/msg/Image", log, Image(
                header=header(i), height=4, width=4, encoding="rgb8", is_bigendian=0, step=12, data=rgb
            )
        if i == 0 and not args.no_camera_info:
            # ROS 1 names the matrices D K R P, ROS 2 d k r p
            mats = {"D": np.zeros(5), "K": np.array(K), "R": np.eye(3).flatten(), "P": np.zeros(12)}
            mats = mats if ros1 else {n.lower(): v for n, v in mats.items()}
            yield INFO, "sensor_msgs/msg/CameraInfo", log, Info(
                header=header(i), height=H, width=W, distortion_model="plumb_bob", **mats,
                binning_x=0, binning_y=0,
                roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            )
        d = depth_mm(i)
        if args.encoding == "16UC1":
            data, step = d.astype("<u2").tobytes(), W * 2
        else:
            m = d.astype(np.float32) / 1000.0
            m[d == 0] = np.nan
            data, step = m.astype("<f4").tobytes(), W * 4
        yield DEPTH, "sensor_msgs/msg/Image", log, Image(
            header=header(i), height=H, width=W, encoding=args.encoding, is_bigendian=0,
            step=step, data=np.frombuffer(data, dtype=np.uint8),
        )


def write_ros1(args):
    from rosbags.rosbag1 import Writer

    ts = get_typestore(Stores.ROS1_NOETIC)
    out = Path(args.out)
    out.unlink(missing_ok=True)
    w = Writer(out)
    if args.compression != "none":
        w.set_compression(getattr(Writer.CompressionFormat, args.compression.upper()))
    with w:
        conns = {}
        for topic, kind, t, msg in messages(ts, True, args):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, kind, typestore=ts)
            w.write(conns[topic], t, ts.serialize_ros1(msg, kind))


def write_ros2(args):
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.SQLITE3 if args.storage == "sqlite3" else StoragePlugin.MCAP
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    msgs = list(messages(ts, False, args))
    # A split bag: rosbags writes one file per bag, so the parts are written as bags of
    # their own and joined under one metadata.yaml listing their files in order.
    parts = max(1, args.split)
    per = -(-len(msgs) // parts)
    dirs = []
    for p in range(parts):
        d = out if parts == 1 else out.parent / f"{out.name}.part{p}"
        shutil.rmtree(d, ignore_errors=True)
        with Writer(d, version=8, storage_plugin=plugin) as w:
            conns = {}
            for topic, kind, t, msg in msgs[p * per:(p + 1) * per]:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, kind, typestore=ts)
                w.write(conns[topic], t, ts.serialize_cdr(msg, kind))
        dirs.append(d)
    if parts > 1:
        from ruamel.yaml import YAML  # a dependency of rosbags

        yaml = YAML(typ="safe")
        out.mkdir()
        files = []
        meta = None
        for p, d in enumerate(dirs):
            m = yaml.load((d / "metadata.yaml").read_text())
            (f,) = m["rosbag2_bagfile_information"]["relative_file_paths"]
            name = f"{out.name}_{p}{Path(f).suffix}"
            shutil.move(str(d / f), str(out / name))
            files.append(name)
            meta = meta or m
            shutil.rmtree(d)
        meta["rosbag2_bagfile_information"]["relative_file_paths"] = files
        meta["rosbag2_bagfile_information"]["files"] = [{"path": f} for f in files]
        with open(out / "metadata.yaml", "w") as f:
            yaml.dump(meta, f)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--format", choices=["ros1", "ros2"], required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--encoding", choices=["16UC1", "32FC1"], default="16UC1")
    ap.add_argument("--compression", choices=["none", "bz2", "lz4"], default="none")
    ap.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3")
    ap.add_argument("--split", type=int, default=1)
    ap.add_argument("--no-camera-info", action="store_true")
    args = ap.parse_args()
    (write_ros1 if args.format == "ros1" else write_ros2)(args)


if __name__ == "__main__":
    main()
