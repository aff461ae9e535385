"""Streaming writer of the boxintent MCAP log: `McapLogger` and the per-frame JSON record encoding.

`McapLogger` registers the channels and schemas of `pipeline.mcap_format` and writes every
stage's records while the pipeline runs: the JSON record channels, the source of truth, and
the Foxglove views derived from them for viewers.

Chunks are closed every `max_chunk_frames` video frames (or `chunk_size` bytes, whichever comes
first) and the file is flushed, so a killed process loses at most that many frames; the reader
(`pipeline.mcap_read`) reads such a file up to its last complete chunk and `repair_log` rewrites
it with an index.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import statistics
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.writer import CompressionType, Writer

from pipeline.errors import ConfigError, InputError
from pipeline.mcap_format import (
    COMPRESSIONS,
    LOG_FORMAT_VERSION,
    TOPIC_ACTIVE,
    TOPIC_ANNOTATIONS,
    TOPIC_ARENA,
    TOPIC_CONFIG,
    TOPIC_DETECTIONS,
    TOPIC_FEATURES,
    TOPIC_IMAGE,
    TOPIC_INTENT,
    TOPIC_LOG,
    TOPIC_PUSHES,
    TOPIC_TRACKS,
    TOPIC_WORLD,
    ViewWire,
    default_compression,
    file_descriptor_set,
    json_schemas,
    package_version,
    proto_color,
    proto_topics,
)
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

# Points of the drawn arena circle.
_ARENA_SEGMENTS = 72
# Fallback drawn box side as a fraction of the arena radius, until a detection gives the real size.
_DEFAULT_BOX_SIDE_R = 0.06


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
        compression = default_compression() if compression is None else compression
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
        self._wire = ViewWire()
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
        self._writer.start(profile="", library=f"boxintent {package_version()}")
        for topic, (name, schema) in json_schemas().items():
            sid = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        for topic, cls in proto_topics().items():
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

    def _detection_text(self, d: Detection) -> tuple[str]:
        (x, y), (xm, ym) = d.xy_px, d.xy_m
        text = _DETECTION_JSON % (self._quote(d.color), float(x), float(y), float(xm), float(ym), float(d.area_px))
        view = d.partial
        if view is None:
            return (text,)
        hull = ",".join([f"[{float(hx)!r},{float(hy)!r}]" for hx, hy in view.hull_m])
        return (f'{text[:-1]},"partial":{{"hull_m":[{hull}],"max_extent_m":{float(view.max_extent_m)!r}}}}}',)

    def _track_fields(self, t: Track) -> tuple:
        (x, y), (vx, vy) = t.xy_m, t.v_mps
        if type(t.track_id) is not int and not isinstance(t.track_id, np.integer):
            raise TypeError("track_id")  # %d would truncate it
        visible = "true" if t.visible else "false"
        return (t.track_id, self._quote(t.color), float(x), float(y), float(vx), float(vy), visible, float(t.pos_std_m))

    def _legacy_detections(self, frame: int, dets: list[Detection]) -> bytes:
        items = [
            {"color": d.color, "xy_px": d.xy_px, "xy_m": d.xy_m, "area_px": d.area_px}
            | ({} if d.partial is None else {"partial": dataclasses.asdict(d.partial)})
            for d in dets
        ]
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
                "tool_version": package_version(),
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
        line = entity.lines.add(type=LinePrimitive.LINE_LOOP, thickness=0.02, color=proto_color("", 1.0))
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
                "detections", frame, dets, "%s", self._detection_text, self._legacy_detections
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
        record: dict = {"values": values.tolist(), "names": names}
        if observation.n_boxes is not None:
            record["n_boxes"] = int(observation.n_boxes)
        self._json(TOPIC_FEATURES, t_ns, record)

    def log_intent(self, t_ns: int, estimate: IntentEstimate) -> None:
        record = {"label": estimate.label, "p": list(estimate.p), "labels": LABELS}
        if not estimate.observed:
            record["observed"] = False
        self._json(TOPIC_INTENT, t_ns, record)
