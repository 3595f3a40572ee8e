#!/usr/bin/env python3
"""Write a ROS 2 bag (MCAP, CDR) of depth images with the official `mcap-ros2-support` writer.

It stands in for a bag recorded on a robot (`ros2 bag record -s mcap`): `sensor_msgs/msg/Image`
depth on `/camera/depth/image_raw` plus `sensor_msgs/msg/CameraInfo` on
`/camera/depth/camera_info`, zstd-compressed chunks (the writer's default). The depth is a
deterministic pattern, so a replay can be checked value by value:

    mm(x, y, i) = 0 if (x + 2*y + i) % 41 == 0 else 400 + (7*x + 3*y + 13*i) % 3600

`--encoding 16UC1` writes millimetres (uint16), `32FC1` metres (float32, NaN for no depth), the
two encodings depth drivers publish.

    pip install mcap mcap-ros2-support numpy
    python3 examples/python/write_ros2_bag.py --out bag.mcap --frames 10
    depthflow up --source mcap:bag.mcap --until preprocess --frames 10 --qos lossless
"""

import argparse

import numpy as np
from mcap_ros2.writer import Writer

SEP = "=" * 80 + "\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
TIME = "int32 sec\nuint32 nanosec\n"
IMAGE = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data\n"
)
CAMERA_INFO = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
    "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
    "uint32 binning_y\nRegionOfInterest roi\n"
)
ROI = "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"


def msgdef(main, *deps):
    """The concatenated ros2msg text rosbag2 stores: dependencies after `===` lines."""
    text = main
    for name, body in deps:
        text += "\n" + SEP + f"MSG: {name}\n" + body
    return text


def depth_mm(width, height, i):
    y, x = np.mgrid[0:height, 0:width]
    mm = 400 + (7 * x + 3 * y + 13 * i) % 3600
    mm[(x + 2 * y + i) % 41 == 0] = 0
    return mm.astype(np.uint16)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--encoding", choices=["16UC1", "32FC1"], default="16UC1")
    ap.add_argument("--topic", default="/camera/depth/image_raw")
    ap.add_argument("--fx", type=float, default=570.3)
    ap.add_argument("--hz", type=float, default=30.0)
    args = ap.parse_args()

    w, h = args.width, args.height
    fx = fy = args.fx
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    ns = args.topic.rsplit("/", 1)[0]
    with open(args.out, "wb") as f:
        writer = Writer(f)
        image_schema = writer.register_msgdef(
            "sensor_msgs/msg/Image",
            msgdef(IMAGE, ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)),
        )
        info_schema = writer.register_msgdef(
            "sensor_msgs/msg/CameraInfo",
            msgdef(
                CAMERA_INFO,
                ("std_msgs/Header", HEADER),
                ("builtin_interfaces/Time", TIME),
                ("sensor_msgs/RegionOfInterest", ROI),
            ),
        )
        t0 = 1_700_000_000 * 10**9
        for i in range(args.frames):
            t = t0 + int(i * 1e9 / args.hz)
            header = {
                "stamp": {"sec": t // 10**9, "nanosec": t % 10**9},
                "frame_id": "camera_depth_optical_frame",
            }
            mm = depth_mm(w, h, i)
            if args.encoding == "16UC1":
                data, step = mm.astype("<u2").tobytes(), 2 * w
            else:
                m = mm.astype(np.float32) / np.float32(1000.0)
                m[mm == 0] = np.nan
                data, step = m.astype("<f4").tobytes(), 4 * w
            info = {
                "header": header,
                "height": h,
                "width": w,
                "distortion_model": "plumb_bob",
                "d": [0.0] * 5,
                "k": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                "p": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
                "binning_x": 0,
                "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
            }
            writer.write_message(ns + "/camera_info", info_schema, info, log_time=t, publish_time=t)
            image = {
                "header": header,
                "height": h,
                "width": w,
                "encoding": args.encoding,
                "is_bigendian": 0,
                "step": step,
                "data": data,
            }
            writer.write_message(args.topic, image_schema, image, log_time=t, publish_time=t)
        writer.finish()


if __name__ == "__main__":
    main()
