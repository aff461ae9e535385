"""MCAP log of every pipeline stage: a streaming writer, a truncation-tolerant reader and a repairer.

Format `boxintent` log, `log_format_version` 1. One channel per stage, each with a schema:

    /camera/image        foxglove.CompressedImage  (protobuf)   JPEG bytes of the frame
    /camera/annotations  foxglove.ImageAnnotations (protobuf)   detection squares + centres, track ids
    /world               foxglove.SceneUpdate      (protobuf)   arena circle, tracked boxes as cubes
    /log                 foxglove.Log              (protobuf)   one line per finished push
    /config   /arena   /detections   /tracks   /pushes   /pushes/active   /features   /intent
                         boxintent.*               (jsonschema, JSON messages)  the project's records

Message `log_time` and `publish_time` are the video timestamps in integer nanoseconds; per-frame
messages carry the frame index in the MCAP `sequence` field. Per-frame records are one message
per frame holding a list. The Foxglove channels are derived views for viewers; the JSON channels
are the source of truth read back by `read_log`.

Chunks are closed every `max_chunk_frames` video frames (or `chunk_size` bytes, whichever comes
first) and the file is flushed, so a killed process loses at most that many frames; `read_log`
reads such a file up to its last complete chunk and `repair_log` rewrites it with an index.
"""

from __future__ import annotations

import dataclasses
import heapq
import importlib.util
import json
import math
import os
import statistics
import struct
import warnings
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from types import MappingProxyType
from typing import IO, Any

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from google.protobuf.descriptor import Descriptor, FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import Message as ProtoMessage
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, ChunkIndex, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

from pipeline.errors import ConfigError, InputError
from pipeline.records import (
    LABELS,
    ActivePush,
    ArenaCalibration,
    Detection,
    IntentEstimate,
    Observation,
    PushEvent,
    Track,
    ns_to_s,
)

LOG_FORMAT_VERSION = 1
MCAP_MAGIC = b"\x89MCAP0\r\n"

TOPIC_CONFIG = "/config"
TOPIC_ARENA = "/arena"
TOPIC_IMAGE = "/camera/image"
TOPIC_ANNOTATIONS = "/camera/annotations"
TOPIC_WORLD = "/world"
TOPIC_LOG = "/log"
TOPIC_DETECTIONS = "/detections"
TOPIC_TRACKS = "/tracks"
TOPIC_PUSHES = "/pushes"
TOPIC_ACTIVE = "/pushes/active"
TOPIC_FEATURES = "/features"
TOPIC_INTENT = "/intent"

COMPRESSIONS: tuple[str, ...] = ("zstd", "lz4", "none")

# Display colours (RGBA, 0..1) of the box colours; unknown colours are drawn grey.
_RGBA: Mapping[str, tuple[float, float, float, float]] = MappingProxyType(
    {"red": (0.9, 0.1, 0.1, 1.0), "green": (0.1, 0.75, 0.2, 1.0), "blue": (0.15, 0.3, 0.95, 1.0)}
)
_GREY = (0.6, 0.6, 0.6, 1.0)
_ARENA_SEGMENTS = 72
# Fallback drawn box side as a fraction of the arena radius, until a detection gives the real size.
_DEFAULT_BOX_SIDE_R = 0.06


class TruncatedLogWarning(UserWarning):
    """The log has no footer (the writer was killed): it was read up to its last complete chunk."""


@dataclass(frozen=True, slots=True)
class FeatureVector:
    """One `/features` message: the observation and the name of each of its D values."""

    observation: Observation
    names: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class LogMessage:
    """One decoded log message.

    `value` by topic: /config dict; /arena ArenaCalibration; /camera/image JPEG bytes;
    /detections list[Detection]; /tracks list[Track]; /pushes list[PushEvent];
    /pushes/active list[ActivePush]; /features FeatureVector; /intent IntentEstimate;
    Foxglove view topics their protobuf message; unknown JSON topics the decoded JSON.
    `frame` is the video frame index for per-frame topics, else None. `data` holds the
    message's bytes as stored, so that a record passed on unchanged need not be encoded again.
    """

    topic: str
    t_ns: int
    frame: int | None
    value: Any
    data: bytes = b""


# --- schemas --------------------------------------------------------------------------------------


def _xy(desc: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2, "description": desc}


def _obj(props: dict[str, Any], title: str) -> dict[str, Any]:
    return {"type": "object", "title": title, "properties": props, "required": list(props)}


def _json_schemas() -> dict[str, tuple[str, dict[str, Any]]]:
    """topic -> (schema name, JSON schema) of the project's record channels."""
    num, integer, string = {"type": "number"}, {"type": "integer"}, {"type": "string"}
    detection = _obj(
        {
            "color": string,
            "xy_px": _xy("image pixels, x right y down"),
            "xy_m": _xy("world metres"),
            "area_px": num,
        },
        "Detection",
    )
    track = _obj(
        {
            "track_id": integer,
            "color": string,
            "xy_m": _xy("world metres"),
            "v_mps": _xy("m/s"),
            "visible": {"type": "boolean"},
            "pos_std_m": num,
        },
        "Track",
    )
    push = _obj(
        {
            "track_id": integer,
            "color": string,
            "t_start_ns": integer,
            "t_end_ns": integer,
            "start_xy_m": _xy("world metres"),
            "end_xy_m": _xy("world metres"),
        },
        "PushEvent",
    )
    active = _obj(
        {
            "track_id": integer,
            "color": string,
            "t_start_ns": integer,
            "start_xy_m": _xy("world metres"),
            "xy_m": _xy("world metres"),
            "v_mps": _xy("m/s"),
        },
        "ActivePush",
    )
    lst = {"type": "array"}
    return {
        TOPIC_CONFIG: (
            "boxintent.Config",
            _obj(
                {
                    "log_format_version": integer,
                    "tool": string,
                    "tool_version": string,
                    "model": {},
                    "config": {"type": "object"},
                },
                "Config",
            ),
        ),
        TOPIC_ARENA: (
            "boxintent.ArenaCalibration",
            _obj({"cx_px": num, "cy_px": num, "r_px": num, "radius_m": num}, "ArenaCalibration"),
        ),
        TOPIC_DETECTIONS: (
            "boxintent.Detections",
            _obj({"frame": integer, "detections": {**lst, "items": detection}}, "Detections"),
        ),
        TOPIC_TRACKS: (
            "boxintent.Tracks",
            _obj({"frame": integer, "tracks": {**lst, "items": track}}, "Tracks"),
        ),
        TOPIC_PUSHES: ("boxintent.PushEvents", _obj({"pushes": {**lst, "items": push}}, "PushEvents")),
        TOPIC_ACTIVE: ("boxintent.ActivePushes", _obj({"active": {**lst, "items": active}}, "ActivePushes")),
        TOPIC_FEATURES: (
            "boxintent.Features",
            _obj({"values": {**lst, "items": num}, "names": {**lst, "items": string}}, "Features"),
        ),
        TOPIC_INTENT: (
            "boxintent.IntentEstimate",
            _obj(
                {"label": string, "p": {**lst, "items": num}, "labels": {**lst, "items": string}},
                "IntentEstimate",
            ),
        ),
    }


def _proto_topics() -> dict[str, type[ProtoMessage]]:
    return {
        TOPIC_IMAGE: CompressedImage,
        TOPIC_ANNOTATIONS: ImageAnnotations,
        TOPIC_WORLD: SceneUpdate,
        TOPIC_LOG: Log,
    }


def file_descriptor_set(descriptor: Descriptor) -> bytes:
    """Serialised FileDescriptorSet holding `descriptor`'s file and all its imports, dependencies first."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(descriptor.file)
    return fds.SerializeToString()


def _json_default(obj: Any) -> Any:
    """JSON fallback for values stages commonly hand over: numpy scalars/arrays, paths, dataclasses."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    raise TypeError(f"cannot write {type(obj).__name__} to the MCAP log as JSON")


def _default_compression() -> str:
    for name, module in (("zstd", "zstandard"), ("lz4", "lz4")):
        if importlib.util.find_spec(module) is not None:
            return name
    return "none"


def _tool_version() -> str:
    try:
        return version("boxintent")
    except PackageNotFoundError:
        return "unknown"


def _color(name: str, alpha: float = 1.0) -> Color:
    r, g, b, _ = _RGBA.get(name, _GREY)
    return Color(r=r, g=g, b=b, a=alpha)


# --- Foxglove views in protobuf wire format ---------------------------------------------------
#
# The per-frame views (image annotations, 3D scene) hold a dozen small messages per frame;
# building them with the generated classes costs more than everything else the log writes.
# The parts that never change (colours, primitive settings) are serialised once by the
# generated classes; the per-frame numbers are written as wire-format fields next to them.
# Concatenated serialisations parse as one message with all their fields (protobuf's merge
# rule), so field order inside a message does not matter to readers.

_POINT2 = struct.Struct("<BdBd")  # Point2: x = 1, y = 2 (doubles, wire type 1)
_VECTOR3 = struct.Struct("<BdBdBd")  # Vector3 / Point3: x = 1, y = 2, z = 3
# PointsAnnotation.points (field 3) of a square's four corners, then of one centre point.
_CORNERS = struct.Struct("<" + "BBBdBd" * 4)
_CENTRE = struct.Struct("<BBBdBd")
_POINT_FIELD = (0x1A, _POINT2.size, 0x09)
_WIRE_LEN = 2


def _varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative int."""
    if value < 0x80:
        return bytes((value,))
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _head(number: int, length: int) -> bytes:
    """Tag and length of a length-delimited field (sub-message or string) `number`."""
    tag = number << 3 | _WIRE_LEN
    if tag < 0x80 and length < 0x80:
        return bytes((tag, length))
    return _varint(tag) + _varint(length)


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited field `number` holding `payload`."""
    return _head(number, len(payload)) + payload


def _point2(x: float, y: float) -> bytes:
    return _POINT2.pack(0x09, x, 0x11, y)


def _xyz(x: float, y: float, z: float) -> bytes:
    return _VECTOR3.pack(0x09, x, 0x11, y, 0x19, z)


class _ViewWire:
    """Serialised Foxglove view messages; constant parts cached per colour, per frame parts per frame.

    Each method returns the bytes of one field of its parent message (`ImageAnnotations.points`,
    `ImageAnnotations.texts`, `SceneUpdate.entities`), equal on parsing to the message the
    generated classes build from the same values.
    """

    def __init__(self) -> None:
        self._const: dict[tuple, Any] = {}
        # Parts that depend on the frame's time (and drawn box side); cleared when either changes.
        self._frame_key: tuple[int, float] | None = None
        self._frame: dict[tuple, bytes] = {}

    def _for_frame(self, t_ns: int, side: float = 0.0) -> dict[tuple, bytes]:
        if self._frame_key != (t_ns, side):
            self._frame_key = (t_ns, side)
            self._frame = {}
        return self._frame

    def _stamp_field(self, parts: dict[tuple, bytes], t_ns: int) -> bytes:
        """Field 1 (timestamp) holding `t_ns` as a Timestamp."""
        data = parts.get(("stamp",))
        if data is None:
            ts = Timestamp()
            ts.FromNanoseconds(t_ns)
            data = parts[("stamp",)] = _field(1, ts.SerializeToString())
        return data

    def _constant(self, key: tuple, build) -> bytes:
        data = self._const.get(key)
        if data is None:
            data = self._const[key] = build()
        return data

    def detection_points(self, t_ns: int, color: str, x: float, y: float, half_side: float) -> bytes:
        """Two `ImageAnnotations.points` fields: the square outline of a blob and its centre (px)."""
        parts = self._for_frame(t_ns)
        heads = parts.get(("points", color))
        if heads is None:
            stamp = self._stamp_field(parts, t_ns)
            square = stamp + self._constant(
                ("square", color), lambda: _points_const(PointsAnnotation.LINE_LOOP, 2.0, color)
            )
            centre = stamp + self._constant(
                ("centre", color), lambda: _points_const(PointsAnnotation.POINTS, 4.0, color)
            )
            heads = parts[("points", color)] = (
                _head(2, len(square) + _CORNERS.size) + square,
                _head(2, len(centre) + _CENTRE.size) + centre,
            )
        x0, x1, y0, y1 = x - half_side, x + half_side, y - half_side, y + half_side
        f = _POINT_FIELD
        corners = _CORNERS.pack(*f, x0, 0x11, y0, *f, x1, 0x11, y0, *f, x1, 0x11, y1, *f, x0, 0x11, y1)
        return heads[0] + corners + heads[1] + _CENTRE.pack(*f, x, 0x11, y)

    def track_text(self, t_ns: int, color: str, text: str, x: float, y: float) -> bytes:
        """One `ImageAnnotations.texts` field: a track id drawn at pixel (x, y)."""
        parts = self._for_frame(t_ns)
        head = parts.get(("text", color))
        if head is None:
            head = parts[("text", color)] = self._stamp_field(parts, t_ns) + self._constant(
                ("text", color), lambda: _text_annotation_const(color)
            ) + _head(2, _POINT2.size)
        body = head + _point2(x, y) + _field(3, text.encode())
        return _head(3, len(body)) + body

    def track_entity(
        self, t_ns: int, entity_id: str, color: str, visible: bool, label: str, x: float, y: float, side: float
    ) -> bytes:
        """One `SceneUpdate.entities` field: a tracked box as a cube of side `side` (m) with its id above.

        The SceneEntity holds timestamp (1), frame_id (2), id (3), one CubePrimitive (8: pose,
        size, colour) and one TextPrimitive (13: pose, settings, text).
        """
        parts = self._for_frame(t_ns, side)
        cube = parts.get(("cube", color, visible))
        if cube is None:
            upright = self._constant(("upright",), lambda: _field(2, Quaternion(w=1.0).SerializeToString()))
            rgba = _field(3, _color(color, 1.0 if visible else 0.35).SerializeToString())
            tail = upright + _field(2, _xyz(side, side, side)) + rgba  # pose.orientation, size, color
            pose_len = len(_head(1, _VECTOR3.size)) + _VECTOR3.size + len(upright)
            cube_len = len(_head(1, pose_len)) + pose_len + len(tail) - len(upright)
            cube = parts[("cube", color, visible)] = (
                _head(8, cube_len) + _head(1, pose_len) + _head(1, _VECTOR3.size),
                tail,
            )
        text = parts.get(("label",))
        if text is None:
            upright = self._constant(("upright",), lambda: _field(2, Quaternion(w=1.0).SerializeToString()))
            settings = self._constant(("label",), _scene_text_const)
            pose_len = len(_head(1, _VECTOR3.size)) + _VECTOR3.size + len(upright)
            text = parts[("label",)] = (_head(1, pose_len) + _head(1, _VECTOR3.size), upright + settings)
        head = parts.get(("entity",))
        if head is None:
            head = parts[("entity",)] = self._stamp_field(parts, t_ns) + _field(2, b"world")
        names = self._constant(
            ("names", entity_id, label), lambda: (_field(3, entity_id.encode()), _field(6, label.encode()))
        )
        label_msg = text[0] + _xyz(x, y, side) + text[1] + names[1]
        body = head + names[0] + cube[0] + _xyz(x, y, side / 2) + cube[1] + _field(13, label_msg)
        return _head(2, len(body)) + body


def _points_const(kind: int, thickness: float, color: str) -> bytes:
    return PointsAnnotation(type=kind, thickness=thickness, outline_color=_color(color)).SerializeToString()


def _text_annotation_const(color: str) -> bytes:
    msg = TextAnnotation(font_size=14.0, text_color=_color(color))
    msg.background_color.a = 0.6
    return msg.SerializeToString()


def _scene_text_const() -> bytes:
    msg = TextPrimitive(billboard=True, font_size=14.0, scale_invariant=True, color=_color("", 1.0))
    return msg.SerializeToString()


# --- per-frame JSON records -------------------------------------------------------------------------
#
# The per-frame records are encoded with one %-format per record instead of building dicts for
# the JSON encoder: the bytes are those `json.JSONEncoder(separators=(",", ":"))` writes for the
# same dict (a finite float's JSON text is its repr). A record the format cannot spell exactly
# (a non-finite number, a non-int id) goes through the encoder instead.

_DETECTION_JSON = '{"color":%s,"xy_px":[%r,%r],"xy_m":[%r,%r],"area_px":%r}'
_TRACK_JSON = '{"track_id":%d,"color":%s,"xy_m":[%r,%r],"v_mps":[%r,%r],"visible":%s,"pos_std_m":%r}'


def _records_json(key: str, frame: int, records: list, template: str, fields, legacy) -> bytes:
    """`{"frame": frame, key: [record, ...]}` as JSON bytes, each record `template % fields(record)`."""
    try:
        if type(frame) is not int:
            raise TypeError
        body = ",".join([template % fields(r) for r in records])
    except (TypeError, ValueError):
        return legacy(frame, records)
    # repr spells non-finite floats nan / inf (JSON's NaN / Infinity); a colour name holding
    # these letters only costs the slow path.
    if "nan" in body or "inf" in body:
        return legacy(frame, records)
    return f'{{"frame":{frame},"{key}":[{body}]}}'.encode()


# --- writer ---------------------------------------------------------------------------------------


class McapLogger:
    """Streams every stage's records to one MCAP file while the pipeline runs.

    Lifecycle: `start()`, any number of `log_*` calls with non-decreasing video times, `finish()`;
    or use it as a context manager. Times `t_ns` are video time in integer nanoseconds.

    `views` adds the Foxglove image annotations and 3D scene; they are drawn for the frames
    whose index is a multiple of `views_every_frames` (1: every frame). They are derived views
    for viewers: the JSON channels, written for every frame, alone are enough to replay the run.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = 64 * 1024,
        compression: str | None = None,
        max_chunk_frames: int = 4,
        views: bool = True,
        views_every_frames: int = 1,
        arena: ArenaCalibration | None = None,
    ) -> None:
        compression = _default_compression() if compression is None else compression
        if compression not in COMPRESSIONS:
            raise ConfigError(f"mcap compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
        module = {"zstd": "zstandard", "lz4": "lz4"}.get(compression)
        if module is not None and importlib.util.find_spec(module) is None:
            raise ConfigError(f"mcap compression {compression!r} needs the {module} package, which is missing")
        if not 1024 <= chunk_size <= 64 * 1024 * 1024:
            raise ConfigError(f"mcap chunk_size must be in [1024, 67108864] bytes, got {chunk_size}")
        if max_chunk_frames < 1:
            raise ConfigError(f"mcap max_chunk_frames must be >= 1, got {max_chunk_frames}")
        if isinstance(views_every_frames, bool) or not isinstance(views_every_frames, int) or views_every_frames < 1:
            raise ConfigError(f"mcap views_every_frames must be an int >= 1, got {views_every_frames!r}")
        self.path = Path(path)
        self.chunk_size = chunk_size
        self.compression = compression
        self.max_chunk_frames = max_chunk_frames
        self.views = views
        self.views_every_frames = views_every_frames
        self._arena = arena
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._encoder = json.JSONEncoder(
            separators=(",", ":"), default=_json_default, ensure_ascii=False, check_circular=False
        )
        self._chunk_t_ns: int | None = None
        self._chunk_frames = 0
        # Serialised ImageAnnotations fields of the frame at `_ann_t_ns`, written when time moves on.
        self._ann: list[bytes] | None = None
        self._wire = _ViewWire()
        self._ann_t_ns = 0
        self._ann_frame = 0
        # Detection squares of a drawn frame wait for that frame's tracks, so that one message holds
        # both: while the tracker learns the box counts, tracks come seconds after their detections.
        self._detection_views: dict[int, tuple[int, list[bytes]]] = {}
        self._box_side_m: float | None = None
        self._world_ids: set[str] = set()
        # JSON spelling of each colour name seen (a str key of the record encoders' format strings).
        self._quoted: dict[str, str] = {}
        self.message_count = 0

    # lifecycle

    def start(self) -> McapLogger:
        if self._writer is not None:
            raise RuntimeError("McapLogger.start() called twice")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 (closed in finish)
        except OSError as exc:
            raise InputError(f"cannot write MCAP log {self.path}: {exc.strerror}") from None
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=kind[self.compression])
        self._writer.start(profile="", library=f"boxintent {_tool_version()}")
        for topic, (name, schema) in _json_schemas().items():
            sid = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        for topic, cls in _proto_topics().items():
            sid = self._writer.register_schema(
                cls.DESCRIPTOR.full_name, "protobuf", file_descriptor_set(cls.DESCRIPTOR)
            )
            self._channels[topic] = self._writer.register_channel(topic, "protobuf", sid)
        if self._arena is not None:
            self.log_arena(0, self._arena)
        return self

    def finish(self) -> None:
        """Write the pending annotations, the summary and the index, and close the file."""
        if self._writer is None:
            return
        for frame, (t_ns, parts) in sorted(self._detection_views.items()):  # frames that got no tracks
            self._annotations(t_ns, frame).extend(parts)
        self._detection_views.clear()
        self._emit_annotations()
        self._writer.finish()
        assert self._file is not None
        self._file.close()
        self._writer = None
        self._file = None

    def __enter__(self) -> McapLogger:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.finish()

    # low level

    def _add(self, topic: str, t_ns: int, data: bytes, frame: int = 0) -> None:
        writer = self._writer
        if writer is None:
            raise RuntimeError("McapLogger: call start() before logging")
        if self._ann is not None and t_ns != self._ann_t_ns:
            self._emit_annotations()
        if t_ns != self._chunk_t_ns:
            # A new video frame: close the chunk every max_chunk_frames frames so a kill loses little.
            self._chunk_t_ns = t_ns
            self._chunk_frames += 1
            if self._chunk_frames > self.max_chunk_frames:
                writer.flush()
                self._chunk_frames = 1
        writer.add_message(self._channels[topic], log_time=t_ns, data=data, publish_time=t_ns, sequence=frame)
        self.message_count += 1

    def _json(self, topic: str, t_ns: int, obj: Any, frame: int = 0) -> None:
        self._add(topic, t_ns, self._encoder.encode(obj).encode(), frame)

    def _annotations(self, t_ns: int, frame: int) -> list[bytes]:
        if self._ann is None or self._ann_t_ns != t_ns:
            self._emit_annotations()
            self._ann = []
            self._ann_t_ns = t_ns
            self._ann_frame = frame
        return self._ann

    def _emit_annotations(self) -> None:
        ann, self._ann = self._ann, None
        if ann is not None:
            self._add(TOPIC_ANNOTATIONS, self._ann_t_ns, b"".join(ann), self._ann_frame)

    # per-frame record encoding: one format string per record (see `_records_json`)

    def _quote(self, name: str) -> str:
        quoted = self._quoted.get(name)
        if quoted is None:
            quoted = self._quoted[name] = self._encoder.encode(name)
        return quoted

    def _detection_fields(self, d: Detection) -> tuple:
        (x, y), (xm, ym) = d.xy_px, d.xy_m
        return (self._quote(d.color), float(x), float(y), float(xm), float(ym), float(d.area_px))

    def _track_fields(self, t: Track) -> tuple:
        (x, y), (vx, vy) = t.xy_m, t.v_mps
        if type(t.track_id) is not int and not isinstance(t.track_id, np.integer):
            raise TypeError("track_id")  # %d would truncate it
        visible = "true" if t.visible else "false"
        return (t.track_id, self._quote(t.color), float(x), float(y), float(vx), float(vy), visible, float(t.pos_std_m))

    def _legacy_detections(self, frame: int, dets: list[Detection]) -> bytes:
        items = [{"color": d.color, "xy_px": d.xy_px, "xy_m": d.xy_m, "area_px": d.area_px} for d in dets]
        return self._encoder.encode({"frame": frame, "detections": items}).encode()

    def _legacy_tracks(self, frame: int, trs: list[Track]) -> bytes:
        items = [
            {"track_id": t.track_id, "color": t.color, "xy_m": t.xy_m, "v_mps": t.v_mps, "visible": t.visible,
             "pos_std_m": t.pos_std_m}
            for t in trs
        ]
        return self._encoder.encode({"frame": frame, "tracks": items}).encode()

    # records

    def log_config(self, config: Mapping[str, Any], *, model: Any = None, t_ns: int = 0) -> None:
        """The run's full effective configuration (JSON-able dict), model identity and tool version."""
        self._json(
            TOPIC_CONFIG,
            t_ns,
            {
                "log_format_version": LOG_FORMAT_VERSION,
                "tool": "boxintent",
                "tool_version": _tool_version(),
                "model": model,
                "config": dict(config),
            },
        )

    def log_arena(self, t_ns: int, arena: ArenaCalibration) -> None:
        self._arena = arena
        self._json(
            TOPIC_ARENA,
            t_ns,
            {"cx_px": arena.cx_px, "cy_px": arena.cy_px, "r_px": arena.r_px, "radius_m": arena.radius_m},
        )
        if not self.views:
            return
        update = SceneUpdate()
        entity = update.entities.add(frame_id="world", id="arena")
        entity.timestamp.FromNanoseconds(t_ns)
        line = entity.lines.add(type=LinePrimitive.LINE_LOOP, thickness=0.02, color=_color("", 1.0))
        line.pose.orientation.w = 1.0
        for a in np.linspace(0.0, 2.0 * math.pi, _ARENA_SEGMENTS, endpoint=False):
            line.points.add(x=arena.radius_m * math.cos(a), y=arena.radius_m * math.sin(a), z=0.0)
        self._add(TOPIC_WORLD, t_ns, update.SerializeToString())

    def log_image(self, t_ns: int, jpeg_bytes: bytes, frame: int) -> None:
        """One video frame as JPEG bytes (never raw pixels), in a chunk of its own.

        A reader of the record channels (a replay) then skips the images' chunks unread instead
        of decompressing every JPEG along with the records around it.
        """
        msg = CompressedImage(frame_id="camera", data=bytes(jpeg_bytes), format="jpeg")
        msg.timestamp.FromNanoseconds(t_ns)
        if self._writer is None:
            raise RuntimeError("McapLogger: call start() before logging")
        if self._ann is not None and t_ns != self._ann_t_ns:
            self._emit_annotations()
        self._writer.flush()
        self._add(TOPIC_IMAGE, t_ns, msg.SerializeToString(), frame)
        self._writer.flush()
        # The rest of this frame starts the next chunk.
        self._chunk_frames = 1

    def log_detections(
        self, t_ns: int, frame: int, detections: Iterable[Detection], *, encoded: bytes | None = None
    ) -> None:
        """All detections of one frame (their own `frame`/`t_ns` are replaced by the arguments on read).

        `encoded`: the /detections message of these detections as another log stored it (`LogMessage.data`),
        written as it is instead of encoding them again.
        """
        dets = list(detections)
        if encoded:
            self._add(TOPIC_DETECTIONS, t_ns, encoded, frame)
        else:
            data = _records_json(
                "detections", frame, dets, _DETECTION_JSON, self._detection_fields, self._legacy_detections
            )
            self._add(TOPIC_DETECTIONS, t_ns, data, frame)
        if not self.views or frame % self.views_every_frames:
            return
        ann: list[bytes] = []
        self._detection_views[frame] = (t_ns, ann)
        sides: list[float] = []
        wire = self._wire
        for d in dets:
            h = 0.5 * math.sqrt(max(float(d.area_px), 0.0))
            sides.append(2.0 * h)
            ann.append(wire.detection_points(t_ns, d.color, float(d.xy_px[0]), float(d.xy_px[1]), h))
        if sides and self._arena is not None:
            self._box_side_m = statistics.median(sides) * self._arena.m_per_px

    def log_tracks(self, t_ns: int, frame: int, tracks: Iterable[Track]) -> None:
        """All track states after one frame's update."""
        trs = list(tracks)
        data = _records_json("tracks", frame, trs, _TRACK_JSON, self._track_fields, self._legacy_tracks)
        self._add(TOPIC_TRACKS, t_ns, data, frame)
        waiting = self._detection_views.pop(frame, None)
        if waiting is not None:
            self._annotations(t_ns, frame).extend(waiting[1])
        if not self.views or not trs or frame % self.views_every_frames:
            return
        arena = self._arena
        wire = self._wire
        if arena is not None:
            ann = self._annotations(t_ns, frame)
            # ArenaCalibration.world_to_px, per track on plain floats
            scale = 1.0 / arena.m_per_px
            for t in trs:
                px = arena.cx_px + float(t.xy_m[0]) * scale
                py = arena.cy_px - float(t.xy_m[1]) * scale
                ann.append(wire.track_text(t_ns, t.color, str(t.track_id), px + 6.0, py - 6.0))
        side = self._box_side_m or _DEFAULT_BOX_SIDE_R * (arena.radius_m if arena is not None else 1.0)
        parts = []
        ids = set()
        for t in trs:
            eid = f"track/{t.track_id}"
            ids.add(eid)
            parts.append(
                wire.track_entity(
                    t_ns, eid, t.color, bool(t.visible), str(t.track_id), float(t.xy_m[0]), float(t.xy_m[1]), side
                )
            )
        gone = sorted(self._world_ids - ids)
        if gone:
            deletions = SceneUpdate()
            for eid in gone:
                deletion = deletions.deletions.add(type=SceneEntityDeletion.MATCHING_ID, id=eid)
                deletion.timestamp.FromNanoseconds(t_ns)
            parts.insert(0, deletions.SerializeToString())
        self._world_ids = ids
        self._add(TOPIC_WORLD, t_ns, b"".join(parts), frame)

    def log_pushes(self, t_ns: int, pushes: Iterable[PushEvent]) -> None:
        """Pushes that finished at `t_ns`; an empty list writes nothing."""
        events = list(pushes)
        if not events:
            return
        self._json(
            TOPIC_PUSHES,
            t_ns,
            {
                "pushes": [
                    {
                        "track_id": p.track_id,
                        "color": p.color,
                        "t_start_ns": p.t_start_ns,
                        "t_end_ns": p.t_end_ns,
                        "start_xy_m": p.start_xy_m,
                        "end_xy_m": p.end_xy_m,
                    }
                    for p in events
                ]
            },
        )
        for p in events:
            dist_m = math.hypot(p.end_xy_m[0] - p.start_xy_m[0], p.end_xy_m[1] - p.start_xy_m[1])
            (x0, y0), (x1, y1) = p.start_xy_m, p.end_xy_m
            text = (
                f"push: track {p.track_id} ({p.color}) "
                f"{ns_to_s(p.t_start_ns):.2f}-{ns_to_s(p.t_end_ns):.2f} s, "
                f"({x0:.2f}, {y0:.2f}) -> ({x1:.2f}, {y1:.2f}) m, {dist_m:.2f} m"
            )
            msg = Log(level=Log.INFO, name="pushes", message=text)
            msg.timestamp.FromNanoseconds(t_ns)
            self._add(TOPIC_LOG, t_ns, msg.SerializeToString())

    def log_active(self, t_ns: int, active: Iterable[ActivePush]) -> None:
        """Pushes in progress at `t_ns` (written every call, an empty list meaning none)."""
        active = list(active)
        if not active:
            # Most frames: the encoder's bytes for {"active": []}, spelled once.
            self._add(TOPIC_ACTIVE, t_ns, b'{"active":[]}')
            return
        self._json(
            TOPIC_ACTIVE,
            t_ns,
            {
                "active": [
                    {
                        "track_id": a.track_id,
                        "color": a.color,
                        "t_start_ns": a.t_start_ns,
                        "start_xy_m": a.start_xy_m,
                        "xy_m": a.xy_m,
                        "v_mps": a.v_mps,
                    }
                    for a in active
                ]
            },
        )

    def log_features(self, t_ns: int, observation: Observation, names: Iterable[str]) -> None:
        """One (D,) feature vector and its D names."""
        values = np.asarray(observation.values, dtype=float).reshape(-1)
        names = list(names)
        if len(names) != values.size:
            raise ValueError(f"log_features: {values.size} values but {len(names)} names")
        self._json(TOPIC_FEATURES, t_ns, {"values": values.tolist(), "names": names})

    def log_intent(self, t_ns: int, estimate: IntentEstimate) -> None:
        self._json(TOPIC_INTENT, t_ns, {"label": estimate.label, "p": list(estimate.p), "labels": LABELS})


# --- reading --------------------------------------------------------------------------------------


class _Decoders(DecoderFactory):
    """JSON messages -> Python objects; Foxglove protobuf messages -> their generated classes."""

    def __init__(self) -> None:
        self._proto = {cls.DESCRIPTOR.full_name: cls for cls in _proto_topics().values()}

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        if message_encoding == "json":
            return json.loads
        if message_encoding == "protobuf" and schema is not None and schema.name in self._proto:
            return self._proto[schema.name].FromString
        return None


def _pair(v: Any) -> tuple[float, float]:
    return (v[0], v[1])


def _to_record(topic: str, t_ns: int, frame: int, obj: Any) -> tuple[int | None, Any]:
    """Decoded message -> (frame or None, project record(s)) for the topics this module writes."""
    if topic == TOPIC_DETECTIONS:
        f = obj["frame"]
        return f, [
            Detection(f, t_ns, d["color"], _pair(d["xy_px"]), _pair(d["xy_m"]), d["area_px"]) for d in obj["detections"]
        ]
    if topic == TOPIC_TRACKS:
        f = obj["frame"]
        return f, [
            Track(
                f,
                t_ns,
                d["track_id"],
                d["color"],
                _pair(d["xy_m"]),
                _pair(d["v_mps"]),
                d["visible"],
                d["pos_std_m"],
            )
            for d in obj["tracks"]
        ]
    if topic == TOPIC_IMAGE:
        return frame, obj.data
    if topic in (TOPIC_ANNOTATIONS, TOPIC_WORLD):
        return frame, obj
    if topic == TOPIC_PUSHES:
        return None, [
            PushEvent(
                d["track_id"],
                d["color"],
                d["t_start_ns"],
                d["t_end_ns"],
                _pair(d["start_xy_m"]),
                _pair(d["end_xy_m"]),
            )
            for d in obj["pushes"]
        ]
    if topic == TOPIC_ACTIVE:
        return None, [
            ActivePush(
                d["track_id"],
                d["color"],
                d["t_start_ns"],
                _pair(d["start_xy_m"]),
                _pair(d["xy_m"]),
                _pair(d["v_mps"]),
            )
            for d in obj["active"]
        ]
    if topic == TOPIC_FEATURES:
        return None, FeatureVector(Observation(t_ns, np.asarray(obj["values"], dtype=float)), tuple(obj["names"]))
    if topic == TOPIC_INTENT:
        p = obj["p"]
        return None, IntentEstimate(t_ns, obj["label"], (p[0], p[1], p[2]))
    if topic == TOPIC_ARENA:
        return None, ArenaCalibration(obj["cx_px"], obj["cy_px"], obj["r_px"], obj["radius_m"])
    return None, obj


def _corruption_errors() -> tuple[type[BaseException], ...]:
    from google.protobuf.message import DecodeError

    return (*_truncation_errors(), DecodeError, KeyError, TypeError, IndexError, OverflowError, RuntimeError)


def _truncation_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [McapError, struct.error, EOFError, ValueError, UnicodeDecodeError]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:
        pass
    return tuple(errors)


@dataclass(slots=True)
class _Scan:
    """Sequential scan of a possibly truncated MCAP file; `truncated` is set when the stream ends early."""

    path: Path
    truncated: bool = False

    def records(self) -> Iterator[Any]:
        errors = _truncation_errors()
        with open(self.path, "rb") as f:
            it = StreamReader(f, skip_magic=False).records
            while True:
                try:
                    record = next(it)
                except StopIteration:
                    return
                except errors:
                    self.truncated = True
                    return
                yield record


def checked_log_path(path: str | Path) -> Path:
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected an MCAP log (e.g. {p / 'run.mcap'})")
    if not p.is_file():
        raise InputError(f"no such MCAP log: {p}")
    try:
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror})") from None
    if head != MCAP_MAGIC:
        raise InputError(f"not an MCAP file (bad magic bytes): {p}")
    return p


def _complete_summary(path: Path) -> tuple[bool, Summary | None]:
    """(complete, summary): complete when the file ends in a footer and magic and its summary
    section reads, i.e. the writer finished it; summary None when a finished file has none."""
    with open(path, "rb") as f:
        try:
            f.seek(-len(MCAP_MAGIC), os.SEEK_END)
        except OSError:
            return False, None
        if f.read() != MCAP_MAGIC:
            return False, None
        f.seek(0)
        try:
            return True, make_reader(f).get_summary()
        except (*_truncation_errors(), OSError):  # OSError: shorter than a footer
            return False, None


def _is_complete(path: Path) -> bool:
    """True when the file ends in a footer and magic, i.e. it was finished and has a readable summary."""
    return _complete_summary(path)[0]


def _check_config(path: Path, config: Mapping[str, Any] | None) -> None:
    if config is None:
        return
    got = config.get("log_format_version")
    if got != LOG_FORMAT_VERSION:
        raise InputError(
            f"{path}: log_format_version {got!r} is not supported (this tool reads version {LOG_FORMAT_VERSION})"
        )


def _check_channels(path: Path, topics: set[str], require: Iterable[str], truncated: bool) -> None:
    if not topics and truncated:
        return
    if TOPIC_CONFIG not in topics:
        raise InputError(f"{path}: not a boxintent log (no {TOPIC_CONFIG} channel)")
    missing = [t for t in require if t not in topics]
    if missing:
        raise InputError(f"{path}: log has no {', '.join(missing)} channel, needed here")


def _header_scan(path: Path) -> tuple[set[str], dict[str, Any] | None, bool]:
    """Channels declared before the first message, and the config if the first message is /config."""
    scan = _Scan(path)
    channels: dict[int, str] = {}
    config = None
    for record in scan.records():
        if isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, Message):
            if channels.get(record.channel_id) == TOPIC_CONFIG:
                config = json.loads(record.data)
            break
    return set(channels.values()), config, scan.truncated


def _read_config_indexed(path: Path, summary: Summary | None = None) -> dict[str, Any] | None:
    if summary is None:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    if summary is None:
        return None
    for _, _, _, obj, _ in _indexed_messages(path, summary, {TOPIC_CONFIG}, None, None):
        return obj
    return None


def read_log(
    path: str | Path,
    *,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    require: Iterable[str] = (),
) -> Iterator[LogMessage]:
    """Decoded messages of a boxintent MCAP log with `start_ns <= t_ns < end_ns`, in log-time order.

    The file is checked at once (missing file, not MCAP, no `/config` channel, a channel in
    `require` missing, other `log_format_version` -> InputError); messages are read lazily. A file
    without a footer (writer killed) is read in file order up to its last complete chunk, with a
    `TruncatedLogWarning`.
    """
    p = checked_log_path(path)
    wanted = None if topics is None else set(topics)
    require = tuple(require)
    complete, summary = _complete_summary(p)
    if complete:
        try:
            present = {c.topic for c in summary.channels.values()} if summary else set()
            config = _read_config_indexed(p, summary) if summary else None
        except _corruption_errors() as exc:
            raise InputError(
                f"{p}: corrupted log ({type(exc).__name__}); `boxintent mcap-repair` may recover it"
            ) from None
        _check_channels(p, present, require, truncated=False)
        _check_config(p, config)
        assert summary is not None  # _check_channels found the /config channel in it
        return _iter_indexed(p, summary, wanted, start_ns, end_ns)
    present, config, _ = _header_scan(p)
    _check_channels(p, present, require, truncated=True)
    _check_config(p, config)
    return _iter_truncated(p, wanted, start_ns, end_ns)


def _iter_indexed(
    p: Path, summary: Summary, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
) -> Iterator[LogMessage]:
    count = 0
    messages = _indexed_messages(p, summary, wanted, start_ns, end_ns)
    while True:
        # A log with an intact footer can still hold damaged chunks or messages: every decoder's
        # own error (compression, protobuf, JSON, a missing field) is the user's corrupt file.
        try:
            item = next(messages, None)
            if item is None:
                return
            topic, log_time, sequence, obj, data = item
            frame, value = _to_record(topic, log_time, sequence, obj)
        except _corruption_errors() as exc:
            raise InputError(
                f"{p}: corrupted log after {count} messages ({type(exc).__name__}); "
                "`boxintent mcap-repair` may recover the intact part"
            ) from None
        count += 1
        yield LogMessage(topic, log_time, frame, value, data)


# Record layouts of the MCAP format (little-endian): every record is opcode u8, length u64,
# body; a Chunk body starts with start/end time u64, uncompressed size u64, CRC u32 and the
# compression name (u32 length + UTF-8), then its records (u64 length + bytes); a Message
# body is channel id u16, sequence u32, log time u64, publish time u64, then the data.
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_RECORD_HEAD = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQII")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_U64 = struct.Struct("<Q")


def _indexed_messages(
    p: Path, summary: Summary, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
) -> Iterator[tuple[str, int, int, Any, bytes]]:
    """(topic, log time, sequence, decoded message, message bytes) of a finished log, in log-time order.

    The order of the mcap library's indexed reader (ties by chunk, then position in the
    chunk), reading only the chunks that hold a wanted channel and decoding only the wanted
    messages; the chunk records are parsed here as the per-message cost of the library's
    record objects dominates reading a run back.
    """
    if not summary.chunk_indexes:
        yield from _library_messages(p, wanted, start_ns, end_ns)
        return
    decoders = _Decoders()
    channels: dict[int, tuple[str, Any]] = {}
    for cid, ch in summary.channels.items():
        if wanted is None or ch.topic in wanted:
            schema = summary.schemas.get(ch.schema_id) if ch.schema_id else None
            channels[cid] = (ch.topic, decoders.decoder_for(ch.message_encoding, schema))
    chunks = [
        ci
        for ci in summary.chunk_indexes
        if not (start_ns is not None and ci.message_end_time < start_ns)
        and not (end_ns is not None and ci.message_start_time >= end_ns)
        and (not ci.message_index_offsets or any(cid in channels for cid in ci.message_index_offsets))
    ]
    # One heap of chunks (keyed by their first message time) and of the messages of the chunks
    # opened so far: a chunk is opened before any message later than its start is handed out.
    heap: list[tuple[int, int, int, Any]] = [
        (ci.message_start_time, ci.chunk_start_offset, -1, i) for i, ci in enumerate(chunks)
    ]
    heapq.heapify(heap)
    with open(p, "rb") as f:
        while heap:
            log_time, offset, position, item = heapq.heappop(heap)
            if position < 0:
                for message in _chunk_messages(f, chunks[item], channels, start_ns, end_ns):
                    heapq.heappush(heap, (message[0], offset, message[1], message))
                continue
            _, _, cid, sequence, data = item
            topic, decode = channels[cid]
            yield topic, log_time, sequence, decode(data) if decode is not None else data, data


def _chunk_messages(
    f: IO[bytes], ci: ChunkIndex, channels: Mapping[int, Any], start_ns: int | None, end_ns: int | None
) -> list[tuple[int, int, int, int, bytes]]:
    """(log time, position, channel id, sequence, data) of the chunk's messages on `channels`."""
    f.seek(ci.chunk_start_offset)
    raw = f.read(ci.chunk_length)
    op, _ = _RECORD_HEAD.unpack_from(raw, 0)
    if op != _OP_CHUNK:
        raise McapError(f"expected a chunk at offset {ci.chunk_start_offset}, found opcode {op}")
    _, _, size, _, name_len = _CHUNK_HEAD.unpack_from(raw, _RECORD_HEAD.size)
    o = _RECORD_HEAD.size + _CHUNK_HEAD.size
    compression = raw[o : o + name_len].decode()
    o += name_len
    (data_len,) = _U64.unpack_from(raw, o)
    data = raw[o + _U64.size : o + _U64.size + data_len]
    if len(data) != data_len:
        raise EOFError(f"chunk at offset {ci.chunk_start_offset} is cut short")
    buf = _decompress(compression, data, size)
    out = []
    o, n = 0, len(buf)
    while o < n:
        op, length = _RECORD_HEAD.unpack_from(buf, o)
        body = o + _RECORD_HEAD.size
        end = body + length
        if end > n:
            raise EOFError(f"record in the chunk at offset {ci.chunk_start_offset} is cut short")
        if op == _OP_MESSAGE:
            cid, sequence, log_time, _ = _MESSAGE_HEAD.unpack_from(buf, body)
            if (
                cid in channels
                and (start_ns is None or log_time >= start_ns)
                and (end_ns is None or log_time < end_ns)
            ):
                out.append((log_time, o, cid, sequence, buf[body + _MESSAGE_HEAD.size : end]))
        o = end
    return out


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    if compression == "":
        return data
    raise McapError(f"unsupported chunk compression {compression!r}")


def _library_messages(
    p: Path, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
) -> Iterator[tuple[str, int, int, Any, bytes]]:
    """`_indexed_messages` through the mcap library, for finished files without chunk indexes."""
    with open(p, "rb") as f:
        reader = make_reader(f, decoder_factories=[_Decoders()])
        for _, channel, message, obj in reader.iter_decoded_messages(
            topics=None if wanted is None else sorted(wanted), starting_at=start_ns, ending_before=end_ns
        ):
            yield channel.topic, message.log_time, message.sequence, obj, message.data


def _iter_truncated(p: Path, wanted: set[str] | None, start_ns: int | None, end_ns: int | None) -> Iterator[LogMessage]:
    decoders = _Decoders()
    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[Channel, Any]] = {}
    scan = _Scan(p)
    for record in scan.records():
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            decode = decoders.decoder_for(record.message_encoding, schemas.get(record.schema_id))
            channels[record.id] = (record, decode)
        elif isinstance(record, Message) and record.channel_id in channels:
            channel, decode = channels[record.channel_id]
            t = record.log_time
            if (
                (wanted is not None and channel.topic not in wanted)
                or (start_ns is not None and t < start_ns)
                or (end_ns is not None and t >= end_ns)
            ):
                continue
            obj = decode(record.data) if decode is not None else record.data
            frame, value = _to_record(channel.topic, t, record.sequence, obj)
            yield LogMessage(channel.topic, t, frame, value, record.data)
    if scan.truncated:
        warnings.warn(
            TruncatedLogWarning(f"{p}: log is truncated (no footer); read up to its last complete chunk"),
            stacklevel=2,
        )


def repair_log(src: str | Path, dst: str | Path) -> int:
    """Rewrite a (possibly truncated) log as a finished, indexed MCAP at `dst`; returns the message count.

    Every complete chunk of `src` is kept, with its schemas, channels and message times; `dst` may
    equal `src` (written to a temporary file, then renamed).
    """
    p = checked_log_path(src)
    out = Path(dst)
    tmp = out.with_name(out.name + ".repair-tmp")
    compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    count = 0
    with open(tmp, "wb") as f:
        writer = Writer(f, compression=compression[_default_compression()])
        writer.start(profile="", library=f"boxintent {_tool_version()} (repaired)")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for record in _Scan(p).records():
            if isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channel_ids:
                channel_ids[record.id] = writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    schema_ids.get(record.schema_id, 0),
                    record.metadata,
                )
            elif isinstance(record, Message) and record.channel_id in channel_ids:
                writer.add_message(
                    channel_ids[record.channel_id],
                    log_time=record.log_time,
                    data=record.data,
                    publish_time=record.publish_time,
                    sequence=record.sequence,
                )
                count += 1
        writer.finish()
    os.replace(tmp, out)
    return count


def log_info(path: str | Path) -> dict[str, Any]:
    """Summary of a log: channels with schema and message counts, time span, truncated flag, config."""
    p = checked_log_path(path)
    channels: dict[str, dict[str, Any]] = {}
    truncated = not _is_complete(p)
    start = end = None
    total = 0
    config = None
    if not truncated:
        with open(p, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is not None:
            stats = summary.statistics
            for c in summary.channels.values():
                s = summary.schemas.get(c.schema_id)
                channels[c.topic] = {
                    "message_encoding": c.message_encoding,
                    "schema": s.name if s else "",
                    "schema_encoding": s.encoding if s else "",
                    "count": stats.channel_message_counts.get(c.id, 0) if stats else None,
                }
            if stats is not None and stats.message_count:
                total, start, end = stats.message_count, stats.message_start_time, stats.message_end_time
        config = _read_config_indexed(p, summary) if TOPIC_CONFIG in channels else None
    else:
        schemas: dict[int, Schema] = {}
        by_id: dict[int, str] = {}
        for record in _Scan(p).records():
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                s = schemas.get(record.schema_id)
                by_id[record.id] = record.topic
                channels[record.topic] = {
                    "message_encoding": record.message_encoding,
                    "schema": s.name if s else "",
                    "schema_encoding": s.encoding if s else "",
                    "count": 0,
                }
            elif isinstance(record, Message) and record.channel_id in by_id:
                topic = by_id[record.channel_id]
                channels[topic]["count"] += 1
                total += 1
                t = record.log_time
                start = t if start is None else min(start, t)
                end = t if end is None else max(end, t)
                if topic == TOPIC_CONFIG and config is None:
                    config = json.loads(record.data)
    return {
        "path": str(p),
        "truncated": truncated,
        "message_count": total,
        "channels": channels,
        "start_ns": start,
        "end_ns": end,
        "duration_s": ns_to_s(end - start) if start is not None and end is not None else 0.0,
        "config": config,
    }
