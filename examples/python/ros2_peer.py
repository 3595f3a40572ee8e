#!/usr/bin/env python3
"""A ROS 2 peer of depthflow in plain Eclipse Cyclone DDS (`pip install cyclonedds`), no ROS
installation: it can play depth frames into a `ros2:` source as a camera driver would, and it
listens to what depthflow's bridge publishes, printing one JSON line per message.

    # listen only (like `ros2 topic echo` on the four topics), 30 s:
    python3 ros2_peer.py --timeout 30
    # play raw frames into `depthflow up --source ros2:/camera/depth/image_raw --ros2`:
    python3 ros2_peer.py --publish FRAMES_DIR --expect 12

FRAMES_DIR holds `frames.json` (a list of {"file", "width", "height", "fx", "fy", "cx", "cy"})
and the raw depth files it names (little-endian uint16 millimetres, row-major). Each frame is
sent as `sensor_msgs/msg/Image` (16UC1 as it is, or 32FC1 metres with `--encoding 32FC1`;
`mixed` alternates) with its `sensor_msgs/msg/CameraInfo`, both stamped with the wall clock.

The DDS domain is ROS_DOMAIN_ID (default 0), as for ROS 2 nodes. Which interfaces Cyclone
uses is its own configuration (CYCLONEDDS_URI).

Output lines (stdout), JSON: {"kind": "published", "stamp": [sec, nanosec], "index": i},
{"kind": "detections" | "detections_2d", "stamp", "frame_id", "detections": [...]},
{"kind": "depth", "stamp", "frame_id", "width", "height", "encoding", "step", "matches": bool},
{"kind": "camera_info", "stamp", "frame_id", "width", "height", "k"}, and at the end
{"kind": "done", "counts": {...}}. `matches` says whether the depth image's pixels equal
those of the frame published with the same stamp (`null` for a frame this peer did not send).
"""

import argparse
import json
import os
import struct
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import ros2_msgs as m  # noqa: E402
from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


def emit(obj):
    print(json.dumps(obj), flush=True)


def stamp_of(h):
    return [h.stamp.sec, h.stamp.nanosec]


def hypotheses(results):
    return [
        {
            "class_id": r.hypothesis.class_id,
            "score": r.hypothesis.score,
            "position": [r.pose.pose.position.x, r.pose.pose.position.y, r.pose.pose.position.z],
        }
        for r in results
    ]


def det3(d):
    b = d.bbox
    return {
        "results": hypotheses(d.results),
        "center": [b.center.position.x, b.center.position.y, b.center.position.z],
        "orientation": [
            b.center.orientation.x,
            b.center.orientation.y,
            b.center.orientation.z,
            b.center.orientation.w,
        ],
        "size": [b.size.x, b.size.y, b.size.z],
        "id": d.id,
        "stamp": stamp_of(d.header),
    }


def det2(d):
    b = d.bbox
    return {
        "results": hypotheses(d.results),
        "center": [b.center.position.x, b.center.position.y],
        "theta": b.center.theta,
        "size": [b.size_x, b.size_y],
        "id": d.id,
        "stamp": stamp_of(d.header),
    }


def load_frames(folder):
    with open(os.path.join(folder, "frames.json")) as f:
        meta = json.load(f)
    frames = []
    for e in meta:
        with open(os.path.join(folder, e["file"]), "rb") as f:
            data = f.read()
        if len(data) != 2 * e["width"] * e["height"]:
            sys.exit(f"{e['file']}: {len(data)} bytes for {e['width']}x{e['height']}")
        frames.append((e, data))
    return frames


def image_msg(e, mm, encoding, stamp, frame_id):
    w, h = e["width"], e["height"]
    header = m.Header(stamp=stamp, frame_id=frame_id)
    if encoding == "16UC1":
        return m.Image(header, h, w, "16UC1", 0, 2 * w, mm)
    counts = struct.unpack(f"<{w * h}H", mm)
    metres = [c / 1000.0 if c else float("nan") for c in counts]
    return m.Image(header, h, w, "32FC1", 0, 4 * w, struct.pack(f"<{w * h}f", *metres))


def camera_info_msg(e, stamp, frame_id):
    fx, fy, cx, cy = e["fx"], e["fy"], e["cx"], e["cy"]
    return m.CameraInfo(
        header=m.Header(stamp=stamp, frame_id=frame_id),
        height=e["height"],
        width=e["width"],
        distortion_model="plumb_bob",
        d=[0.0] * 5,
        k=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


def matched(entity, kind):
    if kind == "writer":
        return entity.get_publication_matched_status().current_count
    return entity.get_subscription_matched_status().current_count


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID") or 0))
    ap.add_argument("--prefix", default="/depthflow", help="namespace of the bridge's topics")
    ap.add_argument("--publish", help="folder of frames to play into a ros2: source")
    ap.add_argument("--image-topic", default="/camera/depth/image_raw")
    ap.add_argument("--encoding", default="16UC1", choices=["16UC1", "32FC1", "mixed"])
    ap.add_argument("--rate", type=float, default=4.0, help="frames per second played")
    ap.add_argument("--frame-id", default="camera_depth_optical_frame")
    ap.add_argument("--expect", type=int, help="stop after this many detection messages")
    ap.add_argument("--timeout", type=float, default=60.0)
    args = ap.parse_args()

    dp = DomainParticipant(args.domain)
    # Keep everything: the peer checks what arrives, every message of it.
    keep = Qos(Policy.Reliability.Reliable(duration(seconds=5)), Policy.History.KeepAll)
    ns = args.prefix.rstrip("/")
    readers = {
        "detections": DataReader(dp, Topic(dp, f"rt{ns}/detections", m.Detection3DArray), qos=keep),
        "detections_2d": DataReader(
            dp, Topic(dp, f"rt{ns}/detections_2d", m.Detection2DArray), qos=keep
        ),
        "depth": DataReader(dp, Topic(dp, f"rt{ns}/depth", m.Image), qos=keep),
        "camera_info": DataReader(dp, Topic(dp, f"rt{ns}/camera_info", m.CameraInfo), qos=keep),
    }
    frames = load_frames(args.publish) if args.publish else []
    writers = []
    if frames:
        info_topic = args.image_topic.rsplit("/", 1)[0] + "/camera_info"
        img_w = DataWriter(dp, Topic(dp, "rt" + args.image_topic, m.Image), qos=keep)
        info_w = DataWriter(dp, Topic(dp, "rt" + info_topic, m.CameraInfo), qos=keep)
        writers = [img_w, info_w]

    start = time.time()

    def left():
        return args.timeout - (time.time() - start)

    # Discovery: publish only once the source reads our topics and the bridge's topics reach
    # our readers, so nothing is sent into the void.
    while True:
        ready = all(matched(w, "writer") > 0 for w in writers) and all(
            matched(r, "reader") > 0 for r in readers.values()
        )
        if ready:
            break
        if left() <= 0:
            waiting = [n for n, r in readers.items() if matched(r, "reader") == 0]
            waiting += ["image reader" for w in writers if matched(w, "writer") == 0]
            emit({"kind": "error", "reason": f"no match within the timeout: {waiting}"})
            return 2
        time.sleep(0.05)

    sent = {}  # stamp -> raw mm bytes
    counts = {k: 0 for k in readers}
    next_pub = time.time()
    index = 0
    while left() > 0:
        if index < len(frames) and time.time() >= next_pub:
            e, mm = frames[index]
            enc = args.encoding
            if enc == "mixed":
                enc = "16UC1" if index % 2 == 0 else "32FC1"
            ns_now = time.time_ns()
            stamp = m.Time(sec=ns_now // 1_000_000_000, nanosec=ns_now % 1_000_000_000)
            info_w.write(camera_info_msg(e, stamp, args.frame_id))
            img_w.write(image_msg(e, mm, enc, stamp, args.frame_id))
            sent[(stamp.sec, stamp.nanosec)] = mm
            emit({"kind": "published", "stamp": [stamp.sec, stamp.nanosec], "index": index,
                  "encoding": enc})
            index += 1
            next_pub += 1.0 / args.rate
        for kind, r in readers.items():
            for s in r.take(N=64):
                if not hasattr(s, "header"):
                    continue  # a writer went away (an InvalidSample)
                counts[kind] += 1
                out = {"kind": kind, "stamp": stamp_of(s.header), "frame_id": s.header.frame_id}
                if kind == "detections":
                    out["detections"] = [det3(d) for d in s.detections]
                elif kind == "detections_2d":
                    out["detections"] = [det2(d) for d in s.detections]
                elif kind == "depth":
                    mine = sent.get((s.header.stamp.sec, s.header.stamp.nanosec))
                    out.update(width=s.width, height=s.height, encoding=s.encoding, step=s.step,
                               is_bigendian=s.is_bigendian,
                               matches=None if mine is None else bytes(s.data) == mine)
                else:
                    out.update(width=s.width, height=s.height, k=list(s.k),
                               distortion_model=s.distortion_model)
                emit(out)
        if args.expect is not None and index >= len(frames) and min(
            counts["detections"], counts["detections_2d"]
        ) >= args.expect:
            break
        time.sleep(0.01)
    emit({"kind": "done", "counts": counts, "published": index})
    # Let reliable acknowledgements finish before the writers go away.
    time.sleep(0.2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
