"""The depthflow contract (shared/contract/src/*.rs) as ctypes structures.

Field order, types and type names must match the Rust `#[repr(C)]` definitions exactly:
iceoryx2 compares type name, size and alignment when a process opens a service.
"""

import ctypes

FORMAT_VERSION = 3
MAX_SEGMENTS = 64
MAX_HOPS = 8
STEM_LEN = 64
CLASS_NAME_LEN = 32
STAGE_NAME_LEN = 32
LATENCY_BUCKET_COUNT = 16
STAGES = {1: "ingest", 2: "preprocess", 3: "segment", 4: "descriptor", 5: "reduce", 6: "classify"}


def _name(raw) -> str:
    return bytes(raw).split(b"\0", 1)[0].decode("utf-8", "replace")


class HopStamp(ctypes.Structure):
    _fields_ = [
        ("stage", ctypes.c_uint16),
        ("replica", ctypes.c_uint16),
        ("reserved", ctypes.c_uint32),
        ("received_ns", ctypes.c_uint64),
        ("sent_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "depthflow::HopStamp"


class FrameHeader(ctypes.Structure):
    _fields_ = [
        ("version", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("source_id", ctypes.c_uint64),
        ("capture_mono_ns", ctypes.c_uint64),
        ("capture_wall_ns", ctypes.c_uint64),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("fx", ctypes.c_double),
        ("fy", ctypes.c_double),
        ("cx", ctypes.c_double),
        ("cy", ctypes.c_double),
        ("depth_unit_m", ctypes.c_double),
        ("hop_count", ctypes.c_uint32),
        ("device_stamp", ctypes.c_uint32),
        ("hops", HopStamp * MAX_HOPS),
        ("stem", ctypes.c_uint8 * STEM_LEN),
    ]

    @staticmethod
    def type_name() -> str:
        return "depthflow::FrameHeader"

    def stem_str(self) -> str:
        return _name(self.stem)

    def valid_hops(self):
        return list(self.hops)[: min(self.hop_count, MAX_HOPS)]


class PixelBox(ctypes.Structure):
    _fields_ = [
        ("x0", ctypes.c_uint32),
        ("y0", ctypes.c_uint32),
        ("x1", ctypes.c_uint32),
        ("y1", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "depthflow::PixelBox"


class Detection(ctypes.Structure):
    _fields_ = [
        ("label", ctypes.c_uint32),
        ("class_id", ctypes.c_int32),
        ("score", ctypes.c_float),
        ("margin", ctypes.c_float),
        ("bbox", PixelBox),
        ("centroid", ctypes.c_float * 3),
        ("extent", ctypes.c_float * 3),
        ("novelty", ctypes.c_float),
        ("best_class", ctypes.c_int32),
        ("raw_score", ctypes.c_float),
        ("class_name", ctypes.c_uint8 * CLASS_NAME_LEN),
    ]

    @staticmethod
    def type_name() -> str:
        return "depthflow::Detection"

    def name(self) -> str:
        return _name(self.class_name) if self.class_id >= 0 else "unknown"


class DetectionsHeader(ctypes.Structure):
    _fields_ = [
        ("frame", FrameHeader),
        ("count", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "depthflow::DetectionsHeader"
