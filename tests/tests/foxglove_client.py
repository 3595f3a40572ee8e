#!/usr/bin/env python3
"""A minimal Foxglove WebSocket client (the protocol the Foxglove app speaks), for the test of
`depthflow up --foxglove ADDR`: connects, prints the advertised channels, subscribes to all,
and decodes the messages (protobuf wire format by hand, JSON as JSON) until it has seen a
depth image, an annotation with boxes, a label image and a latency message, or the time is up.
Prints one JSON document.

    pip install websocket-client
    python3 foxglove_client.py ws://127.0.0.1:8765 [--timeout 60]
"""

import argparse
import json
import struct
import sys
import time

import websocket


def fields(buf: bytes):
    """(field number, wire type, value) of a protobuf message, top level."""
    i = 0
    while i < len(buf):
        key, i = varint(buf, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = varint(buf, i)
        elif wt == 1:
            v, i = buf[i : i + 8], i + 8
        elif wt == 2:
            n, i = varint(buf, i)
            v, i = buf[i : i + n], i + n
        elif wt == 5:
            v, i = struct.unpack_from("<I", buf, i)[0], i + 4
        else:
            raise ValueError(f"wire type {wt}")
        yield num, wt, v


def varint(buf, i):
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7


def raw_image(buf):
    out = {}
    for num, _, v in fields(buf):
        if num == 2:
            out["width"] = v
        elif num == 3:
            out["height"] = v
        elif num == 4:
            out["encoding"] = v.decode()
        elif num == 5:
            out["step"] = v
        elif num == 6:
            out["data_len"] = len(v)
            out["nonzero"] = sum(1 for b in v[::97] if b)
        elif num == 7:
            out["frame_id"] = v.decode()
    return out


def annotations(buf):
    boxes, texts = [], []
    for num, _, v in fields(buf):
        if num == 2:  # PointsAnnotation
            pts = [p for n, _, p in fields(v) if n == 3]
            boxes.append(len(pts))
        elif num == 3:  # TextAnnotation
            texts += [t.decode() for n, _, t in fields(v) if n == 3]
    return {"boxes": boxes, "texts": texts}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("--timeout", type=float, default=60)
    args = ap.parse_args()
    deadline = time.monotonic() + args.timeout
    while True:
        try:
            ws = websocket.create_connection(args.url, subprotocols=["foxglove.sdk.v1"], timeout=5)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    result = {"subprotocol": ws.getsubprotocol(), "channels": {}, "server": None}
    by_sub = {}
    want = {"/depthflow/depth", "/depthflow/depth/annotations", "/depthflow/labels", "/depthflow/latency"}
    got = {}
    while time.monotonic() < deadline and not want <= set(got):
        try:
            msg = ws.recv()
        except websocket.WebSocketTimeoutException:
            continue
        except (websocket.WebSocketConnectionClosedException, OSError):
            result["closed_early"] = True
            break
        if isinstance(msg, str):
            m = json.loads(msg)
            if m.get("op") == "serverInfo":
                result["server"] = m.get("name")
            elif m.get("op") == "advertise":
                subs = []
                for ch in m["channels"]:
                    result["channels"][ch["topic"]] = {
                        "schemaName": ch.get("schemaName"),
                        "encoding": ch.get("encoding"),
                    }
                    sid = len(by_sub) + 1
                    by_sub[sid] = ch
                    subs.append({"id": sid, "channelId": ch["id"]})
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            continue
        if not msg or msg[0] != 1:
            continue
        sid, stamp = struct.unpack_from("<IQ", msg, 1)
        payload = msg[13:]
        ch = by_sub.get(sid)
        if ch is None:
            continue
        topic = ch["topic"]
        if topic in got:
            continue
        if ch.get("schemaName") == "foxglove.RawImage":
            got[topic] = raw_image(payload)
        elif ch.get("schemaName") == "foxglove.ImageAnnotations":
            a = annotations(payload)
            if not a["boxes"]:
                continue  # a frame without objects: wait for one with boxes
            got[topic] = a
        elif ch.get("encoding") == "json":
            got[topic] = json.loads(payload)
        got[topic]["log_time_ns"] = stamp
    try:
        ws.close()
    except OSError:
        pass
    result["messages"] = got
    print(json.dumps(result, indent=1))
    return 0 if want <= set(got) else 1


if __name__ == "__main__":
    sys.exit(main())
