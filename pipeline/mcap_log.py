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
import importlib.util
import json
import math
import os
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
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor import Descriptor, FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import Message as ProtoMessage
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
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
    `frame` is the video frame index for per-frame topics, else None.
    """

    topic: str
    t_ns: int
    frame: int | None
    value: Any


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


# --- writer ---------------------------------------------------------------------------------------


class McapLogger:
    """Streams every stage's records to one MCAP file while the pipeline runs.

    Lifecycle: `start()`, any number of `log_*` calls with non-decreasing video times, `finish()`;
    or use it as a context manager. Times `t_ns` are video time in integer nanoseconds.

    `views` adds the Foxglove image annotations and 3D scene (costs time per frame; the JSON
    channels alone are enough to replay the run).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = 64 * 1024,
        compression: str | None = None,
        max_chunk_frames: int = 4,
        views: bool = True,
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
        self.path = Path(path)
        self.chunk_size = chunk_size
        self.compression = compression
        self.max_chunk_frames = max_chunk_frames
        self.views = views
        self._arena = arena
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._encoder = json.JSONEncoder(
            separators=(",", ":"), default=_json_default, ensure_ascii=False, check_circular=False
        )
        self._chunk_t_ns: int | None = None
        self._chunk_frames = 0
        self._ann: ImageAnnotations | None = None
        self._ann_t_ns = 0
        self._ann_frame = 0
        self._box_side_m: float | None = None
        self._world_ids: set[str] = set()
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

    def _annotations(self, t_ns: int, frame: int) -> ImageAnnotations:
        if self._ann is None or self._ann_t_ns != t_ns:
            self._emit_annotations()
            self._ann = ImageAnnotations()
            self._ann_t_ns = t_ns
            self._ann_frame = frame
        return self._ann

    def _emit_annotations(self) -> None:
        ann, self._ann = self._ann, None
        if ann is not None:
            self._add(TOPIC_ANNOTATIONS, self._ann_t_ns, ann.SerializeToString(), self._ann_frame)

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
        """One video frame as JPEG bytes (never raw pixels)."""
        msg = CompressedImage(frame_id="camera", data=bytes(jpeg_bytes), format="jpeg")
        msg.timestamp.FromNanoseconds(t_ns)
        self._add(TOPIC_IMAGE, t_ns, msg.SerializeToString(), frame)

    def log_detections(self, t_ns: int, frame: int, detections: Iterable[Detection]) -> None:
        """All detections of one frame (their own `frame`/`t_ns` are replaced by the arguments on read)."""
        dets = list(detections)
        self._json(
            TOPIC_DETECTIONS,
            t_ns,
            {
                "frame": frame,
                "detections": [
                    {"color": d.color, "xy_px": d.xy_px, "xy_m": d.xy_m, "area_px": d.area_px} for d in dets
                ],
            },
            frame,
        )
        if not self.views:
            return
        ann = self._annotations(t_ns, frame)
        sides: list[float] = []
        for d in dets:
            x, y = float(d.xy_px[0]), float(d.xy_px[1])
            h = 0.5 * math.sqrt(max(float(d.area_px), 0.0))
            sides.append(2.0 * h)
            outline = _color(d.color)
            pa = ann.points.add(type=PointsAnnotation.LINE_LOOP, thickness=2.0, outline_color=outline)
            pa.timestamp.FromNanoseconds(t_ns)
            pa.points.extend(
                [
                    Point2(x=x - h, y=y - h),
                    Point2(x=x + h, y=y - h),
                    Point2(x=x + h, y=y + h),
                    Point2(x=x - h, y=y + h),
                ]
            )
            centre = ann.points.add(type=PointsAnnotation.POINTS, thickness=4.0, outline_color=outline)
            centre.timestamp.FromNanoseconds(t_ns)
            centre.points.add(x=x, y=y)
        if sides and self._arena is not None:
            self._box_side_m = float(np.median(sides)) * self._arena.m_per_px

    def log_tracks(self, t_ns: int, frame: int, tracks: Iterable[Track]) -> None:
        """All track states after one frame's update."""
        trs = list(tracks)
        self._json(
            TOPIC_TRACKS,
            t_ns,
            {
                "frame": frame,
                "tracks": [
                    {
                        "track_id": t.track_id,
                        "color": t.color,
                        "xy_m": t.xy_m,
                        "v_mps": t.v_mps,
                        "visible": t.visible,
                        "pos_std_m": t.pos_std_m,
                    }
                    for t in trs
                ],
            },
            frame,
        )
        if not self.views or not trs:
            return
        arena = self._arena
        if arena is not None:
            ann = self._annotations(t_ns, frame)
            xy_px = arena.world_to_px(np.array([t.xy_m for t in trs], dtype=float))
            for t, (px, py) in zip(trs, xy_px, strict=True):
                text = ann.texts.add(text=str(t.track_id), font_size=14.0, text_color=_color(t.color))
                text.timestamp.FromNanoseconds(t_ns)
                text.position.x, text.position.y = float(px) + 6.0, float(py) - 6.0
                text.background_color.a = 0.6
        side = self._box_side_m or _DEFAULT_BOX_SIDE_R * (arena.radius_m if arena is not None else 1.0)
        update = SceneUpdate()
        ids = set()
        for t in trs:
            eid = f"track/{t.track_id}"
            ids.add(eid)
            entity = update.entities.add(frame_id="world", id=eid, frame_locked=False)
            entity.timestamp.FromNanoseconds(t_ns)
            cube = entity.cubes.add(color=_color(t.color, 1.0 if t.visible else 0.35))
            cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = t.xy_m[0], t.xy_m[1], side / 2
            cube.pose.orientation.w = 1.0
            cube.size.x = cube.size.y = cube.size.z = side
            label = entity.texts.add(
                text=str(t.track_id),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=_color("", 1.0),
            )
            label.pose.position.x, label.pose.position.y, label.pose.position.z = t.xy_m[0], t.xy_m[1], side
            label.pose.orientation.w = 1.0
        for gone in sorted(self._world_ids - ids):
            deletion = update.deletions.add(type=SceneEntityDeletion.MATCHING_ID, id=gone)
            deletion.timestamp.FromNanoseconds(t_ns)
        self._world_ids = ids
        self._add(TOPIC_WORLD, t_ns, update.SerializeToString(), frame)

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


def _open_checked(path: str | Path) -> Path:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such MCAP log: {p}")
    with open(p, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise InputError(f"not an MCAP file (bad magic bytes): {p}")
    return p


def _is_complete(path: Path) -> bool:
    """True when the file ends in a footer and magic, i.e. it was finished and has a readable summary."""
    with open(path, "rb") as f:
        try:
            f.seek(-len(MCAP_MAGIC), os.SEEK_END)
        except OSError:
            return False
        if f.read() != MCAP_MAGIC:
            return False
        f.seek(0)
        try:
            make_reader(f).get_summary()
        except (*_truncation_errors(), OSError):  # OSError: shorter than a footer
            return False
    return True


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


def _read_config_indexed(path: Path) -> dict[str, Any] | None:
    with open(path, "rb") as f:
        for _, _, _, obj in make_reader(f, decoder_factories=[_Decoders()]).iter_decoded_messages(
            topics=[TOPIC_CONFIG], log_time_order=False
        ):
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
    p = _open_checked(path)
    wanted = None if topics is None else set(topics)
    require = tuple(require)
    if _is_complete(p):
        try:
            with open(p, "rb") as f:
                summary = make_reader(f).get_summary()
            present = {c.topic for c in summary.channels.values()} if summary else set()
            config = _read_config_indexed(p)
        except _corruption_errors() as exc:
            raise InputError(
                f"{p}: corrupted log ({type(exc).__name__}); `boxintent mcap-repair` may recover it"
            ) from None
        _check_channels(p, present, require, truncated=False)
        _check_config(p, config)
        return _iter_indexed(p, wanted, start_ns, end_ns)
    present, config, _ = _header_scan(p)
    _check_channels(p, present, require, truncated=True)
    _check_config(p, config)
    return _iter_truncated(p, wanted, start_ns, end_ns)


def _iter_indexed(p: Path, wanted: set[str] | None, start_ns: int | None, end_ns: int | None) -> Iterator[LogMessage]:
    count = 0
    with open(p, "rb") as f:
        reader = make_reader(f, decoder_factories=[_Decoders()])
        messages = reader.iter_decoded_messages(
            topics=None if wanted is None else sorted(wanted), starting_at=start_ns, ending_before=end_ns
        )
        while True:
            # A log with an intact footer can still hold damaged chunks or messages: every decoder's
            # own error (compression, protobuf, JSON, a missing field) is the user's corrupt file.
            try:
                item = next(messages, None)
                if item is None:
                    return
                _, channel, message, obj = item
                frame, value = _to_record(channel.topic, message.log_time, message.sequence, obj)
            except _corruption_errors() as exc:
                raise InputError(
                    f"{p}: corrupted log after {count} messages ({type(exc).__name__}); "
                    "`boxintent mcap-repair` may recover the intact part"
                ) from None
            count += 1
            yield LogMessage(channel.topic, message.log_time, frame, value)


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
            yield LogMessage(channel.topic, t, frame, value)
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
    p = _open_checked(src)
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
    p = _open_checked(path)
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
        config = _read_config_indexed(p) if TOPIC_CONFIG in channels else None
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
