"""Format of the boxintent MCAP log: topic names, schemas and the Foxglove views' wire encoding.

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

This module holds what the writer (`pipeline.mcap_log`) and the reader (`pipeline.mcap_read`)
share: the topic names, the JSON schemas and protobuf descriptors registered for the channels,
the chunk compressions and tool version both record, and the Foxglove view messages serialised
directly in protobuf wire format.
"""

from __future__ import annotations

import importlib.util
import struct
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from types import MappingProxyType
from typing import Any

from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from google.protobuf.descriptor import Descriptor, FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import Message as ProtoMessage
from google.protobuf.timestamp_pb2 import Timestamp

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


# --- schemas --------------------------------------------------------------------------------------


def _xy(desc: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2, "description": desc}


def _obj(props: dict[str, Any], title: str) -> dict[str, Any]:
    return {"type": "object", "title": title, "properties": props, "required": list(props)}


def json_schemas() -> dict[str, tuple[str, dict[str, Any]]]:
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
    # Optional: only partial views of one box carry it (`pipeline.records.PartialView`).
    detection["properties"]["partial"] = _obj(
        {
            "hull_m": {
                "type": "array",
                "items": _xy("world metres"),
                "description": "convex hull of the visible pixel centres",
            },
            "max_extent_m": {"type": "number", "description": "a whole box's extent along its own axes"},
        },
        "PartialView",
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
    features = _obj({"values": {**lst, "items": num}, "names": {**lst, "items": string}}, "Features")
    # Optional: not in logs written before it was logged. 0: no box was in view.
    features["properties"]["n_boxes"] = {**integer, "description": "boxes the features were computed from"}
    intent = _obj({"label": string, "p": {**lst, "items": num}, "labels": {**lst, "items": string}}, "IntentEstimate")
    # Optional, written only when false: a belief without evidence (no box in view).
    intent["properties"]["observed"] = {"type": "boolean", "description": "false: no box was in view"}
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
            features,
        ),
        TOPIC_INTENT: ("boxintent.IntentEstimate", intent),
    }


def proto_topics() -> dict[str, type[ProtoMessage]]:
    """topic -> Foxglove protobuf message class of the view channels."""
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


def default_compression() -> str:
    """The chunk compression to write: zstd, else lz4, whichever module is installed, else none."""
    for name, module in (("zstd", "zstandard"), ("lz4", "lz4")):
        if importlib.util.find_spec(module) is not None:
            return name
    return "none"


def package_version() -> str:
    """boxintent's installed version, recorded in each log ("unknown" when run from a plain checkout)."""
    try:
        return version("boxintent")
    except PackageNotFoundError:
        return "unknown"


def proto_color(name: str, alpha: float = 1.0) -> Color:
    """Foxglove Color of a box colour name (grey when unknown), alpha 0-1."""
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


class ViewWire:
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
            rgba = _field(3, proto_color(color, 1.0 if visible else 0.35).SerializeToString())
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
    return PointsAnnotation(type=kind, thickness=thickness, outline_color=proto_color(color)).SerializeToString()


def _text_annotation_const(color: str) -> bytes:
    msg = TextAnnotation(font_size=14.0, text_color=proto_color(color))
    msg.background_color.a = 0.6
    return msg.SerializeToString()


def _scene_text_const() -> bytes:
    msg = TextPrimitive(billboard=True, font_size=14.0, scale_invariant=True, color=proto_color("", 1.0))
    return msg.SerializeToString()
