"""rerun visualisation of a run: camera image with detections and track ids, top-down world view,
intent probabilities over time and the push event log.

Entity layout (the blueprint shows all four panels at once):

    camera/image                 EncodedImage (JPEG)
    camera/detections            Boxes2D, pixels, one per detection, in the box colour
    camera/tracks                Points2D labelled with track ids (world -> pixels via the arena)
    camera/pushed                Boxes2D around the box being pushed now
    world/arena                  LineStrips2D, the arena's floor edge (static)
    world/boxes                  Boxes2D of the tracked boxes; world/trails LineStrips2D of their recent path
    world/pushes                 LineStrips2D start -> end of every finished push; world/pushed the active one
    intent/p/{to-line,to-wall,to-groups}   Scalars; intent/label TextDocument
    events                       TextLog, one line per finished push

Timelines: `frame` (sequence) and `video_time` (duration since the video's start). rerun's 2D views
draw y downward, so the world view is logged with y negated: up in the view is +y in the world.
"""

from __future__ import annotations

import itertools
import math
import threading
import uuid
import warnings
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pipeline.errors import ConfigError, InputError
from pipeline.records import (
    LABELS,
    ActivePush,
    ArenaCalibration,
    Detection,
    IntentEstimate,
    PushEvent,
    Track,
    ns_to_s,
)
from pipeline.rerun_viewer import FLUSH_TIMEOUT_S, ensure_viewer

TIMELINE_FRAME = "frame"
TIMELINE_VIDEO = "video_time"

_RGB: Mapping[str, tuple[int, int, int]] = MappingProxyType(
    {"red": (230, 40, 40), "green": (40, 190, 60), "blue": (40, 80, 240)}
)
_GREY = (150, 150, 150)
_HIGHLIGHT = (255, 220, 0)
_LABEL_RGB: Mapping[str, tuple[int, int, int]] = MappingProxyType(
    {"to-line": (230, 120, 30), "to-wall": (120, 60, 200), "to-groups": (20, 160, 160)}
)
_ARENA_SEGMENTS = 128
# Fallback drawn box side as a fraction of the arena radius, until a detection gives the real size.
_DEFAULT_BOX_SIDE_R = 0.06


def _rgb(color: str) -> tuple[int, int, int]:
    return _RGB.get(color, _GREY)


def make_blueprint() -> rrb.Blueprint:
    """Camera + world views on top; intent probabilities, current label and push events below."""
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(origin="camera", name="camera"),
                rrb.Spatial2DView(origin="world", name="world (top-down, metres)"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="intent/p", name="p(goal)"),
                rrb.Vertical(
                    rrb.TextDocumentView(origin="intent/label", name="current goal"),
                    rrb.TextLogView(origin="events", name="push events"),
                    row_shares=[1, 3],
                ),
                column_shares=[3, 2],
            ),
            row_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RerunSink:
    """Logs a run's records to a rerun recording (its own `rr.RecordingStream`, not the global one).

    Exactly one of `spawn` (live viewer) or `rrd_path` (save a .rrd file). Call `set_time` once per
    frame before that frame's `log_*` calls, and `close()` at the end (flushes, finishes the file).
    `trail_len` is the number of past positions drawn behind each box in the world view.
    """

    def __init__(
        self,
        *,
        app_id: str = "boxintent",
        spawn: bool = False,
        rrd_path: str | Path | None = None,
        arena: ArenaCalibration | None = None,
        trail_len: int = 30,
    ) -> None:
        if spawn == (rrd_path is not None):
            raise ConfigError("rerun sink needs exactly one of spawn=True or rrd_path")
        if trail_len < 0:
            raise ConfigError(f"rerun trail_len must be >= 0 positions, got {trail_len}")
        viewer_url = ensure_viewer() if spawn else None
        self.trail_len = trail_len
        self._spawned = spawn
        self.rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4())
        blueprint = make_blueprint()
        if viewer_url is not None:
            self.rec.connect_grpc(viewer_url)
        else:
            assert rrd_path is not None
            Path(rrd_path).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(rrd_path)
        self.rec.send_blueprint(blueprint)
        self._arena: ArenaCalibration | None = None
        self._box_side_px: float | None = None
        self._trails: dict[int, deque[tuple[float, float]]] = {}
        self._positions: dict[int, tuple[float, float]] = {}
        self._push_lines: list[np.ndarray] = []
        self._push_colors: list[tuple[int, int, int]] = []
        self._closed = False
        for label in LABELS:
            self.rec.log(f"intent/p/{label}", rr.SeriesLines(colors=[_LABEL_RGB[label]], names=[label]), static=True)
        if arena is not None:
            self.set_arena(arena)

    # --- time and static context ---------------------------------------------------------------

    def set_time(self, frame: int, t_ns: int) -> None:
        """Set both timelines for the following log calls: frame index and video time (ns)."""
        self.rec.set_time(TIMELINE_FRAME, sequence=int(frame))
        self.rec.set_time(TIMELINE_VIDEO, duration=np.timedelta64(int(t_ns), "ns"))

    def set_arena(self, arena: ArenaCalibration) -> None:
        """The arena circle in both views (static: it holds for the whole run)."""
        self._arena = arena
        a = np.linspace(0.0, 2.0 * math.pi, _ARENA_SEGMENTS + 1)
        circle_m = np.column_stack((arena.radius_m * np.cos(a), arena.radius_m * np.sin(a)))
        self.rec.log(
            "world/arena",
            rr.LineStrips2D([self._world(circle_m)], colors=[_GREY], radii=rr.Radius.ui_points(1.5)),
            static=True,
        )
        self.rec.log(
            "camera/arena",
            rr.LineStrips2D([arena.world_to_px(circle_m)], colors=[_GREY], radii=rr.Radius.ui_points(1.0)),
            static=True,
        )

    @staticmethod
    def _world(xy_m: np.ndarray) -> np.ndarray:
        """(N,2) world metres (y up) -> (N,2) rerun 2D coordinates (y down)."""
        xy = np.asarray(xy_m, dtype=float).reshape(-1, 2).copy()
        xy[:, 1] *= -1.0
        return xy

    def _side_m(self) -> float:
        arena = self._arena
        if arena is None:
            return _DEFAULT_BOX_SIDE_R
        if self._box_side_px is not None:
            return self._box_side_px * arena.m_per_px
        return _DEFAULT_BOX_SIDE_R * arena.radius_m

    # --- per frame -------------------------------------------------------------------------------

    def log_image(self, jpeg_bytes: bytes) -> None:
        """The frame as JPEG bytes (never raw pixels: keeps recordings small)."""
        self.rec.log("camera/image", rr.EncodedImage(contents=bytes(jpeg_bytes), media_type="image/jpeg"))

    def log_detections(self, detections: Sequence[Detection], arena: ArenaCalibration | None = None) -> None:
        """Detections as squares of their blob area around their centres, in image pixels."""
        if arena is not None and arena != self._arena:
            self.set_arena(arena)
        if not detections:
            self.rec.log("camera/detections", rr.Clear(recursive=False))
            return
        centers = np.array([d.xy_px for d in detections], dtype=float)
        half = 0.5 * np.sqrt(np.maximum(np.array([d.area_px for d in detections], dtype=float), 0.0))
        self._box_side_px = float(np.median(2.0 * half))
        self.rec.log(
            "camera/detections",
            rr.Boxes2D(
                centers=centers,
                half_sizes=np.column_stack((half, half)),
                colors=[_rgb(d.color) for d in detections],
                radii=rr.Radius.ui_points(1.0),
            ),
        )

    def log_tracks(self, tracks: Sequence[Track]) -> None:
        """Track ids on the image, boxes and short trails in the world view."""
        ids = [t.track_id for t in tracks]
        for tid in list(self._trails):
            if tid not in ids:
                del self._trails[tid]
        self._positions = {t.track_id: (float(t.xy_m[0]), float(t.xy_m[1])) for t in tracks}
        if not tracks:
            for path in ("camera/tracks", "world/boxes", "world/trails"):
                self.rec.log(path, rr.Clear(recursive=False))
            return
        xy_m = np.array([t.xy_m for t in tracks], dtype=float)
        colors = [_rgb(t.color) if t.visible else tuple(c // 2 for c in _rgb(t.color)) for t in tracks]
        labels = [str(t.track_id) if t.visible else f"{t.track_id}?" for t in tracks]
        if self._arena is not None:
            self.rec.log(
                "camera/tracks",
                rr.Points2D(
                    self._arena.world_to_px(xy_m),
                    colors=colors,
                    labels=labels,
                    radii=rr.Radius.ui_points(3.0),
                    show_labels=True,
                ),
            )
        half = 0.5 * self._side_m()
        self.rec.log(
            "world/boxes",
            rr.Boxes2D(
                centers=self._world(xy_m),
                half_sizes=[[half, half]] * len(tracks),
                colors=colors,
                labels=labels,
                show_labels=True,
            ),
        )
        strips, strip_colors = [], []
        for t in tracks:
            trail = self._trails.setdefault(t.track_id, deque(maxlen=max(self.trail_len, 1)))
            trail.append((float(t.xy_m[0]), float(t.xy_m[1])))
            if self.trail_len and len(trail) > 1:
                strips.append(self._world(np.array(trail)))
                strip_colors.append(_rgb(t.color))
        if strips:
            self.rec.log("world/trails", rr.LineStrips2D(strips, colors=strip_colors, radii=rr.Radius.ui_points(1.0)))

    def log_pushes(self, pushes: Iterable[PushEvent] = (), active: Iterable[ActivePush] = ()) -> None:
        """Finished pushes (added to the history lines and the event log) and the pushes in progress."""
        for p in pushes:
            self._push_lines.append(self._world(np.array([p.start_xy_m, p.end_xy_m], dtype=float)))
            self._push_colors.append(_rgb(p.color))
            dist_m = math.dist(p.start_xy_m, p.end_xy_m)
            self.rec.log(
                "events",
                rr.TextLog(
                    f"push: track {p.track_id} ({p.color}) {ns_to_s(p.t_start_ns):.2f}-{ns_to_s(p.t_end_ns):.2f} s, "
                    f"{dist_m:.2f} m to ({p.end_xy_m[0]:.2f}, {p.end_xy_m[1]:.2f})",
                    level=rr.TextLogLevel.INFO,
                ),
            )
            self.rec.log(
                "world/pushes",
                rr.LineStrips2D(self._push_lines, colors=self._push_colors, radii=rr.Radius.ui_points(2.0)),
            )
        act = list(active)
        if not act:
            for path in ("world/pushed", "camera/pushed"):
                self.rec.log(path, rr.Clear(recursive=False))
            return
        xy_m = np.array([self._positions.get(a.track_id, a.xy_m) for a in act], dtype=float)
        labels = [f"pushing {a.track_id}" for a in act]
        half_m = 0.75 * self._side_m()
        self.rec.log(
            "world/pushed",
            rr.Boxes2D(
                centers=self._world(xy_m),
                half_sizes=[[half_m, half_m]] * len(act),
                colors=[_HIGHLIGHT],
                labels=labels,
                radii=rr.Radius.ui_points(3.0),
            ),
        )
        if self._arena is not None:
            half_px = half_m / self._arena.m_per_px
            self.rec.log(
                "camera/pushed",
                rr.Boxes2D(
                    centers=self._arena.world_to_px(xy_m),
                    half_sizes=[[half_px, half_px]] * len(act),
                    colors=[_HIGHLIGHT],
                    labels=labels,
                    radii=rr.Radius.ui_points(2.5),
                ),
            )

    def log_intent(self, estimate: IntentEstimate) -> None:
        """p(goal) as three scalar series and the current label, at the time set last."""
        for label, p in zip(LABELS, estimate.p, strict=True):
            self.rec.log(f"intent/p/{label}", rr.Scalars(float(p)))
        self.rec.log("intent/label", rr.TextDocument(f"**{estimate.label}**", media_type="text/markdown"))

    def log_intents(self, estimates: Sequence[IntentEstimate], frames: Sequence[int] | None = None) -> None:
        """Many estimates at once, column-wise (`rr.send_columns`): e.g. a whole replay.

        `frames` (same length) places them on the frame timeline too; else only on video time.
        """
        if not estimates:
            return
        t = np.array([e.t_ns for e in estimates], dtype="timedelta64[ns]")
        indexes = [rr.TimeColumn(TIMELINE_VIDEO, duration=t)]
        if frames is not None:
            if len(frames) != len(estimates):
                raise ValueError(f"log_intents: {len(estimates)} estimates but {len(frames)} frames")
            indexes.append(rr.TimeColumn(TIMELINE_FRAME, sequence=np.asarray(frames, dtype=np.int64)))
        p = np.array([e.p for e in estimates], dtype=float)  # (T, 3)
        for k, label in enumerate(LABELS):
            self.rec.send_columns(f"intent/p/{label}", indexes=indexes, columns=rr.Scalars.columns(scalars=p[:, k]))
        self.rec.send_columns(
            "intent/label",
            indexes=indexes,
            columns=rr.TextDocument.columns(
                text=[f"**{e.label}**" for e in estimates], media_type=["text/markdown"] * len(estimates)
            ),
        )

    def close(self) -> None:
        """Flush everything and close the sink (finishes the .rrd file)."""
        if self._closed:
            return
        self._closed = True
        if not self._spawned:
            self.rec.flush()
            self.rec.disconnect()
            return
        # A viewer window closed (or frozen) during the run takes no more data: the run's end neither
        # waits for it nor fails with it (its files are written apart from the viewer). Disconnecting
        # waits for what is still queued without a bound, so it runs aside, given the same time.
        problem: list[str] = []

        def let_go() -> None:
            try:
                self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
            except RuntimeError as exc:
                problem.append(str(exc))
            finally:
                self.rec.disconnect()

        worker = threading.Thread(target=let_go, name="rerun-disconnect", daemon=True)
        worker.start()
        worker.join(2.0 * FLUSH_TIMEOUT_S)
        if worker.is_alive():
            problem.append(f"it took none of the last data in {2.0 * FLUSH_TIMEOUT_S:g} s")
            # rerun's own exit handler would wait on that connection too, and keep the process alive.
            rr.unregister_shutdown()
        if problem:
            warnings.warn(f"the rerun viewer stopped taking data during the run ({problem[0]})", stacklevel=2)

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def replay_log_to_rerun(
    mcap_path: str | Path, *, rrd_path: str | Path | None = None, spawn: bool = False, force: bool = False
) -> int:
    """Replay a boxintent MCAP log into rerun with the `RerunSink` mapping; returns messages replayed.

    rerun's own MCAP loader shows the images and text logs but not the annotations or the
    project's records, hence this replay. Intent estimates are sent column-wise at the end.
    """
    from pipeline.mcap_format import (
        TOPIC_ACTIVE,
        TOPIC_ARENA,
        TOPIC_DETECTIONS,
        TOPIC_IMAGE,
        TOPIC_INTENT,
        TOPIC_PUSHES,
        TOPIC_TRACKS,
    )
    from pipeline.mcap_read import read_log

    messages = iter(read_log(mcap_path))  # raises InputError before a viewer or file is opened
    first = next(messages, None)
    if first is None:
        raise InputError(f"{mcap_path}: the log holds no messages to view")
    messages = itertools.chain([first], messages)
    if rrd_path is not None:
        from pipeline.outputs import prepare_out_file

        prepare_out_file(Path(rrd_path), force=force, inputs=(Path(mcap_path),), flag="--rrd")
    sink = RerunSink(spawn=spawn, rrd_path=rrd_path)
    count = 0
    frame = 0
    intents: list[IntentEstimate] = []
    intent_frames: list[int] = []
    try:
        for m in messages:
            if m.frame is not None:
                frame = m.frame
            if m.topic == TOPIC_INTENT:
                intents.append(m.value)
                intent_frames.append(frame)
                count += 1
                continue
            sink.set_time(frame, m.t_ns)
            if m.topic == TOPIC_ARENA:
                sink.set_arena(m.value)
            elif m.topic == TOPIC_IMAGE:
                sink.log_image(m.value)
            elif m.topic == TOPIC_DETECTIONS:
                sink.log_detections(m.value)
            elif m.topic == TOPIC_TRACKS:
                sink.log_tracks(m.value)
            elif m.topic == TOPIC_PUSHES:
                sink.log_pushes(pushes=m.value)
            elif m.topic == TOPIC_ACTIVE:
                sink.log_pushes(active=m.value)
            else:
                continue
            count += 1
        sink.log_intents(intents, frames=intent_frames)
    finally:
        sink.close()
    if count == 0:
        raise InputError(f"{mcap_path}: the log holds no frames or records to view (cut before the first frame?)")
    return count
