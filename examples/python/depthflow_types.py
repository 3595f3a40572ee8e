"""The depthflow contract (shared/contract/src/*.rs) as ctypes structures.

Field order, types and type names must match the Rust `#[repr(C)]` definitions exactly:
iceoryx2 compares type name, size and alignment when a process opens a service.
"""

import ctypes

# shared/contract/src/lib.rs
FORMAT_VERSION = 3
MAX_DIMENSION = 8192
MAX_SEGMENTS = 64
MAX_HOPS = 8
STEM_LEN = 64
CLASS_NAME_LEN = 32
STAGE_NAME_LEN = 32
LATENCY_BUCKET_COUNT = 16
STAGES = {1: "ingest", 2: "preprocess", 3: "segment", 4: "descriptor", 5: "reduce", 6: "classify"}
STAGE_IDS = {name: i for i, name in STAGES.items()}
STAGE_EXTERNAL = 100
# shared/contract/src/frame.rs: event ids on an edge's event service and on `<prefix>/control`.
EVENT_SAMPLE = 0
EVENT_PUBLISHER_CREATED = 1
EVENT_START = 1
EVENT_END_OF_STREAM = 2
# shared/contract/src/stats.rs
STATE_READY, STATE_RUNNING, STATE_FINISHED, STATE_STOPPED, STATE_BLOCKED = 1, 2, 3, 4, 5
LATENCY_BUCKETS_MS = [0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 33.0, 50.0, 100.0, 250.0, 500.0, 1000.0, 5000.0]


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


class LatencySummary(ctypes.Structure):
    _fields_ = [
        ("count", ctypes.c_uint64),
        ("p50_ns", ctypes.c_uint64),
        ("p90_ns", ctypes.c_uint64),
        ("p99_ns", ctypes.c_uint64),
        ("max_ns", ctypes.c_uint64),
        ("sum_ns", ctypes.c_uint64),
        ("buckets", ctypes.c_uint64 * LATENCY_BUCKET_COUNT),
    ]

    @staticmethod
    def type_name() -> str:
        return "depthflow::LatencySummary"


class StageStats(ctypes.Structure):
    """What every stage replica publishes on `<prefix>/stats` (payload, no user header)."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("stage", ctypes.c_uint16),
        ("replica", ctypes.c_uint16),
        ("replicas", ctypes.c_uint32),
        ("pid", ctypes.c_uint32),
        ("state", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("name", ctypes.c_uint8 * STAGE_NAME_LEN),
        ("mono_ns", ctypes.c_uint64),
        ("uptime_ns", ctypes.c_uint64),
        ("frames_in", ctypes.c_uint64),
        ("frames_out", ctypes.c_uint64),
        ("dropped", ctypes.c_uint64),
        ("rejected", ctypes.c_uint64),
        ("skipped", ctypes.c_uint64),
        ("processing", LatencySummary),
        ("queueing", LatencySummary),
        ("end_to_end", LatencySummary),
        ("cpu_ns", ctypes.c_uint64),
        ("rss_bytes", ctypes.c_uint64),
        ("objects_out", ctypes.c_uint64),
        ("objects_set_aside", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "depthflow::StageStats"

    def name_str(self) -> str:
        return _name(self.name)


def set_fixed_str(dst, s: str) -> None:
    """Writes `s` NUL padded into a fixed `c_uint8` array, truncated at a UTF-8 boundary."""
    raw = s.encode("utf-8")[: len(dst)]
    while raw:
        try:
            raw.decode("utf-8")
            break
        except UnicodeDecodeError:
            raw = raw[:-1]
    ctypes.memset(ctypes.addressof(dst), 0, len(dst))
    ctypes.memmove(ctypes.addressof(dst), raw, len(raw))


def validate_frame(h: FrameHeader, elements: int, expected: int) -> str:
    """The contract's checks of a frame header (`FrameHeader::validate` and the payload
    length); returns why the sample is not trusted, or "" when it is."""
    if h.version != FORMAT_VERSION:
        return f"format version {h.version} (this client speaks {FORMAT_VERSION})"
    if not (0 < h.width <= MAX_DIMENSION and 0 < h.height <= MAX_DIMENSION):
        return f"frame size {h.width}x{h.height} is out of range"
    if h.hop_count > MAX_HOPS:
        return f"hop count {h.hop_count} exceeds {MAX_HOPS}"
    finite = lambda v: v == v and abs(v) != float("inf")  # noqa: E731
    if not (finite(h.depth_unit_m) and h.depth_unit_m > 0):
        return f"depth unit {h.depth_unit_m} is not a positive finite number"
    if not all(finite(v) for v in (h.fx, h.fy, h.cx, h.cy)) or h.fx <= 0 or h.fy <= 0:
        return f"intrinsics fx={h.fx} fy={h.fy} cx={h.cx} cy={h.cy} are not usable"
    if elements != expected:
        return f"payload has {elements} elements, the header implies {expected}"
    return ""
