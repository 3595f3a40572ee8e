"""Writes a ROS 2 MCAP bag with the official mcap_ros2 writer, for the Rust replay test.

Usage: write_ros2_bag.py OUT.mcap

Pixel values follow formulas that tests/python_interop.rs repeats, so the Rust side checks
every pixel exactly:
  /camera/depth/image_raw    16UC1 LE, 3 frames, v = (x*7 + y*13 + i*101) % 5000 + 300 mm
  /camera/depth/camera_info  sensor_msgs/CameraInfo, fx=570.3 fy=570.4 cx=319.5 cy=239.5
  /camera/metric/image       32FC1 metres, 2 frames, same v / 1000, with pixels 0..4 of row 0 =
                             NaN, +inf, -1.0, 0.0, 70.0 (all expected to replay as 0)
  /camera/be/image           16UC1 big-endian, 1 frame, same v (i = 0)
  /camera/padded/image       16UC1 LE with step = 2*width + 6 (row padding), 1 frame (i = 0)
Stamps: header.stamp = (1700000000 + i, 123456789 + i), log_time = stamp + 1000 ns.
"""
import math
import struct
import sys

from mcap_ros2.writer import Writer

SEP = "=" * 80 + "\n"
HEADER = """# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
"""
TIME = """# This message communicates ROS Time defined here:
# https://design.ros2.org/articles/clock_and_time.html

# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 10e9).
uint32 nanosec
"""
IMAGE = """# This message contains an uncompressed image
# (0, 0) is at top-left corner of image

std_msgs/Header header # Header timestamp should be acquisition time of image

uint32 height                # image height, that is, number of rows
uint32 width                 # image width, that is, number of columns

string encoding       # Encoding of pixels -- channel meaning, ordering, size

uint8 is_bigendian    # is this data bigendian?
uint32 step           # Full row length in bytes
uint8[] data          # actual matrix data, size is (step * rows)
"""
CAMERA_INFO = """std_msgs/Header header
uint32 height
uint32 width
string distortion_model
float64[] d
float64[9]  k # 3x3 row-major matrix
float64[9]  r # 3x3 row-major matrix
float64[12] p # 3x4 row-major matrix
uint32 binning_x
uint32 binning_y
RegionOfInterest roi
"""
ROI = """uint32 x_offset
uint32 y_offset
uint32 height
uint32 width
bool do_rectify
"""

IMAGE_DEF = IMAGE + SEP + "MSG: std_msgs/Header\n" + HEADER + SEP + "MSG: builtin_interfaces/Time\n" + TIME
CAMERA_INFO_DEF = (
    CAMERA_INFO
    + SEP + "MSG: sensor_msgs/RegionOfInterest\n" + ROI
    + SEP + "MSG: std_msgs/Header\n" + HEADER
    + SEP + "MSG: builtin_interfaces/Time\n" + TIME
)

W, H = 32, 24


def value(x, y, i):
    return (x * 7 + y * 13 + i * 101) % 5000 + 300


def stamp(i):
    return {"sec": 1700000000 + i, "nanosec": 123456789 + i}


def stamp_ns(i):
    return (1700000000 + i) * 1_000_000_000 + 123456789 + i


def image(i, encoding, big, step, pixel_bytes):
    return {
        "header": {"stamp": stamp(i), "frame_id": "camera_depth_optical_frame"},
        "height": H,
        "width": W,
        "encoding": encoding,
        "is_bigendian": 1 if big else 0,
        "step": step,
        "data": pixel_bytes,
    }


def u16_rows(i, fmt, pad):
    out = bytearray()
    for y in range(H):
        for x in range(W):
            out += struct.pack(fmt, value(x, y, i))
        out += b"\xab" * pad
    return bytes(out)


def f32_rows(i):
    special = [math.nan, math.inf, -1.0, 0.0, 70.0]
    out = bytearray()
    for y in range(H):
        for x in range(W):
            if y == 0 and x < len(special):
                v = special[x]
            else:
                v = value(x, y, i) / 1000.0
            out += struct.pack("<f", v)
    return bytes(out)


def main(path):
    with open(path, "wb") as f:
        w = Writer(f)
        img = w.register_msgdef("sensor_msgs/msg/Image", IMAGE_DEF)
        cam = w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO_DEF)
        seq = 0
        for i in range(3):
            t = stamp_ns(i)
            w.write_message("/camera/depth/image_raw", img,
                            image(i, "16UC1", False, 2 * W, u16_rows(i, "<H", 0)),
                            log_time=t + 1000, publish_time=t, sequence=seq)
            seq += 1
            if i == 0:
                info = {
                    "header": {"stamp": stamp(i), "frame_id": "camera_depth_optical_frame"},
                    "height": H, "width": W, "distortion_model": "plumb_bob",
                    "d": [0.0] * 5,
                    "k": [570.3, 0.0, 319.5, 0.0, 570.4, 239.5, 0.0, 0.0, 1.0],
                    "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    "p": [570.3, 0.0, 319.5, 0.0, 0.0, 570.4, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0],
                    "binning_x": 0, "binning_y": 0,
                    "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
                }
                w.write_message("/camera/depth/camera_info", cam, info,
                                log_time=t + 1000, publish_time=t, sequence=seq)
                seq += 1
            if i < 2:
                w.write_message("/camera/metric/image", img,
                                image(i, "32FC1", False, 4 * W, f32_rows(i)),
                                log_time=t + 1000, publish_time=t, sequence=seq)
                seq += 1
        t = stamp_ns(0)
        w.write_message("/camera/be/image", img, image(0, "16UC1", True, 2 * W, u16_rows(0, ">H", 0)),
                        log_time=t + 1000, publish_time=t, sequence=seq)
        w.write_message("/camera/padded/image", img,
                        image(0, "16UC1", False, 2 * W + 6, u16_rows(0, "<H", 6)),
                        log_time=t + 1000, publish_time=t, sequence=seq + 1)
        w.finish()


if __name__ == "__main__":
    main(sys.argv[1])
