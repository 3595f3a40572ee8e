"""Decodes a depthflow bag with the official mcap / mcap_ros2 readers and prints one JSON
line per message, for tests/python_interop.rs.

Usage: read_our_bag.py BAG.mcap
"""
import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        cdr_topics = [c.topic for c in summary.channels.values() if c.message_encoding == "cdr"]
        for schema, channel, message, msg in reader.iter_decoded_messages(topics=cdr_topics):
            out = {
                "topic": channel.topic,
                "schema": schema.name,
                "log_time": message.log_time,
                "sec": msg.header.stamp.sec,
                "nanosec": msg.header.stamp.nanosec,
                "frame_id": msg.header.frame_id,
                "width": msg.width,
                "height": msg.height,
            }
            if schema.name == "sensor_msgs/msg/Image":
                data = bytes(msg.data)
                out.update(encoding=msg.encoding, step=msg.step, is_bigendian=msg.is_bigendian,
                           data_len=len(data),
                           first_pixels=[int.from_bytes(data[2 * k:2 * k + 2], "little") for k in range(4)])
            else:
                out.update(distortion_model=msg.distortion_model, k=list(msg.k), d=list(msg.d),
                           p=list(msg.p), r=list(msg.r))
            print(json.dumps(out))
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                body = json.loads(message.data)
                print(json.dumps({"topic": channel.topic, "schema": schema.name,
                                  "schema_encoding": schema.encoding, "log_time": message.log_time,
                                  "body": body}))


if __name__ == "__main__":
    main(sys.argv[1])
