"""Ground truth of a synthetic scene, saved beside its video as `truth.json`.

Format `boxintent-truth`, version 1: a single JSON document (chosen over MCAP because it
is readable by eye and by any language's standard library, and a scene's ground truth is
small). Per-frame arrays are stored column-wise; positions are metres in the world frame
(origin arena centre, x right, y up), angles radians counter-clockwise.

    {
      "format": "boxintent-truth", "version": 1,
      "seed": int, "rate_hz": float, "arena_radius_m": float, "wall_thickness_m": float,
      "boxes": [{"id": int, "color": "red"|"green"|"blue", "side_m": float}, ...],   # N boxes
      "t_s": [T floats],
      "box_xy_m": [T][N][2], "box_angle_rad": [T][N],
      "person_xy_m": [T][2], "person_heading_rad": [T], "person_target_box": [T ints, -1 none],
      "pushing": [T bools]   # true while the person's hands are on the target box
      "goal_index": [T ints]  # index into goal_segments
      "goal_segments": [{"label", "t_start_s", "t_end_s", "t_first_move_s"}, ...],
      "pushes": [{"box_id", "t_start_s", "t_end_s", "start_xy_m", "end_xy_m"}, ...],
      "video": null | {"file": str, "width": int, "height": int, "fps": float,
                       "arena_px": [cx, cy, r]}   # r: floor edge radius in pixels
    }
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, refuse_special_file
from pipeline.outputs import written_whole
from pipeline.records import COLORS, LABELS

FORMAT = "boxintent-truth"
VERSION = 1
DECIMALS = 5


@dataclass(frozen=True, slots=True)
class BoxSpec:
    id: int
    color: str
    side_m: float


@dataclass(frozen=True, slots=True)
class GoalSegment:
    label: str
    t_start_s: float
    t_end_s: float
    t_first_move_s: float  # first moment a box moves for this goal (earliest physical evidence)


@dataclass(frozen=True, slots=True)
class TruePush:
    box_id: int
    t_start_s: float
    t_end_s: float
    start_xy_m: tuple[float, float]
    end_xy_m: tuple[float, float]


@dataclass(frozen=True, slots=True)
class VideoInfo:
    file: str
    width: int
    height: int
    fps: float
    arena_px: tuple[float, float, float]


@dataclass(slots=True)
class SceneTruth:
    seed: int
    rate_hz: float
    arena_radius_m: float
    wall_thickness_m: float
    boxes: list[BoxSpec]
    t_s: np.ndarray  # (T,)
    box_xy_m: np.ndarray  # (T, N, 2)
    box_angle_rad: np.ndarray  # (T, N)
    person_xy_m: np.ndarray  # (T, 2)
    person_heading_rad: np.ndarray  # (T,)
    person_target_box: np.ndarray  # (T,) int, -1 when none
    pushing: np.ndarray  # (T,) bool
    goal_index: np.ndarray  # (T,) int
    goal_segments: list[GoalSegment]
    pushes: list[TruePush]
    video: VideoInfo | None = field(default=None)

    @property
    def n_frames(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def colors(self) -> list[str]:
        return [b.color for b in self.boxes]

    def labels(self) -> np.ndarray:
        """(T,) goal label index into LABELS for every frame."""
        seg_label = np.array([LABELS.index(g.label) for g in self.goal_segments], dtype=int)
        return seg_label[self.goal_index]

    def to_json_dict(self) -> dict:
        def r(a: np.ndarray) -> list:
            return np.round(np.asarray(a, dtype=float), DECIMALS).tolist()

        return {
            "format": FORMAT,
            "version": VERSION,
            "seed": int(self.seed),
            "rate_hz": float(self.rate_hz),
            "arena_radius_m": float(self.arena_radius_m),
            "wall_thickness_m": float(self.wall_thickness_m),
            "boxes": [{"id": b.id, "color": b.color, "side_m": round(b.side_m, DECIMALS)} for b in self.boxes],
            "t_s": r(self.t_s),
            "box_xy_m": r(self.box_xy_m),
            "box_angle_rad": r(self.box_angle_rad),
            "person_xy_m": r(self.person_xy_m),
            "person_heading_rad": r(self.person_heading_rad),
            "person_target_box": [int(v) for v in self.person_target_box],
            "pushing": [bool(v) for v in self.pushing],
            "goal_index": [int(v) for v in self.goal_index],
            "goal_segments": [
                {
                    "label": g.label,
                    "t_start_s": round(g.t_start_s, DECIMALS),
                    "t_end_s": round(g.t_end_s, DECIMALS),
                    "t_first_move_s": round(g.t_first_move_s, DECIMALS),
                }
                for g in self.goal_segments
            ],
            "pushes": [
                {
                    "box_id": p.box_id,
                    "t_start_s": round(p.t_start_s, DECIMALS),
                    "t_end_s": round(p.t_end_s, DECIMALS),
                    "start_xy_m": [round(v, DECIMALS) for v in p.start_xy_m],
                    "end_xy_m": [round(v, DECIMALS) for v in p.end_xy_m],
                }
                for p in self.pushes
            ],
            "video": None
            if self.video is None
            else {
                "file": self.video.file,
                "width": self.video.width,
                "height": self.video.height,
                "fps": self.video.fps,
                "arena_px": [round(v, 3) for v in self.video.arena_px],
            },
        }


def save_truth(truth: SceneTruth, path: Path) -> None:
    """Write `truth` as JSON; same truth, same bytes. Written beside `path` and renamed into place, so
    that a failed write (a full disk) leaves no cut-off truth behind."""
    text = json.dumps(truth.to_json_dict(), separators=(",", ":"), sort_keys=True)
    with written_whole(Path(path)) as partial:
        partial.write_text(text + "\n")


def _video_file(value: object) -> str:
    """The `video.file` of a truth document; "" when it names none (null), so that no file called
    "None" is looked for."""
    return "" if value is None else str(value)


class MalformedTruthField(ValueError):
    """A field of a truth document is missing or unreadable; the message names where, e.g.
    `goal_segments[2] has no 't_start_s'`."""


def _named(where: str, make, value):
    """make(value), with a missing or unreadable field reported at `where` in the document."""
    try:
        return make(value)
    except KeyError as exc:
        raise MalformedTruthField(f"{where} has no {exc.args[0]!r}") from None
    except (TypeError, ValueError, IndexError, OverflowError) as exc:
        raise MalformedTruthField(f"{where}: {exc}") from None


def _each(doc: dict, key: str, make) -> list:
    """make(item) for every item of the list doc[key] (objects), a bad item named by its index."""
    items = doc[key]
    if not isinstance(items, list):
        raise MalformedTruthField(f"{key} is not a list")
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise MalformedTruthField(f"{key}[{i}] is not an object with fields")
    return [_named(f"{key}[{i}]", make, item) for i, item in enumerate(items)]


def _field(doc: dict, key: str, make):
    """make(doc[key]) for a top-level field, an unreadable value named by its key."""
    return _named(key, make, doc[key])


def load_truth(path: Path) -> SceneTruth:
    """Read a `truth.json`; a malformed or foreign file raises InputError naming the problem."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory, expected a truth.json (e.g. {path / 'truth.json'})")
    refuse_special_file(path, "a truth.json")
    if not path.is_file():
        raise InputError(f"{path}: ground truth file not found")
    try:
        doc = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a JSON ground truth file ({exc})") from None
    try:
        return truth_from_dict(doc)
    except MalformedTruthField as exc:
        raise InputError(f"{path}: malformed ground truth: {exc}") from None
    except KeyError as exc:  # the lists' items and `video` say where: this key is a top-level one
        raise InputError(f"{path}: malformed ground truth: no {exc.args[0]!r} at the top level") from None
    except (TypeError, ValueError, IndexError, OverflowError) as exc:
        raise InputError(f"{path}: malformed ground truth ({type(exc).__name__}: {exc})") from None


def truth_from_dict(doc: dict) -> SceneTruth:
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"format is not {FORMAT!r}")
    if doc.get("version") != VERSION:
        raise ValueError(f"version {doc.get('version')!r} is not supported (expected {VERSION})")
    boxes = _each(doc, "boxes", lambda b: BoxSpec(int(b["id"]), str(b["color"]), float(b["side_m"])))
    for b in boxes:
        if b.color not in COLORS:
            raise ValueError(f"box {b.id} has unknown colour {b.color!r}")
    n = len(boxes)
    t_s = _field(doc, "t_s", lambda v: np.asarray(v, dtype=float).reshape(-1))
    T = t_s.shape[0]

    def per_frame(key: str, dtype, *shape: int) -> np.ndarray:
        return _field(doc, key, lambda v: np.asarray(v, dtype=dtype).reshape(T, *shape))

    box_xy = per_frame("box_xy_m", float, n, 2)
    box_angle = per_frame("box_angle_rad", float, n)
    person_xy = per_frame("person_xy_m", float, 2)
    heading = per_frame("person_heading_rad", float)
    target = per_frame("person_target_box", int)
    pushing = per_frame("pushing", bool)
    goal_index = per_frame("goal_index", int)
    segments = _each(
        doc,
        "goal_segments",
        lambda g: GoalSegment(str(g["label"]), float(g["t_start_s"]), float(g["t_end_s"]), float(g["t_first_move_s"])),
    )
    for g in segments:
        if g.label not in LABELS:
            raise ValueError(f"goal label {g.label!r} not in {LABELS}")
    if T and (goal_index.min() < 0 or goal_index.max() >= len(segments)):
        raise ValueError("goal_index points outside goal_segments")
    pushes = _each(
        doc,
        "pushes",
        lambda p: TruePush(
            int(p["box_id"]),
            float(p["t_start_s"]),
            float(p["t_end_s"]),
            (float(p["start_xy_m"][0]), float(p["start_xy_m"][1])),
            (float(p["end_xy_m"][0]), float(p["end_xy_m"][1])),
        ),
    )
    v = doc.get("video")
    video = (
        None
        if v is None
        else _named(
            "video",
            lambda v: VideoInfo(
                _video_file(v["file"]), int(v["width"]), int(v["height"]), float(v["fps"]),
                tuple(float(a) for a in v["arena_px"]),
            ),
            v,
        )
    )
    return SceneTruth(
        seed=_field(doc, "seed", int),
        rate_hz=_field(doc, "rate_hz", float),
        arena_radius_m=_field(doc, "arena_radius_m", float),
        wall_thickness_m=_field(doc, "wall_thickness_m", float),
        boxes=boxes,
        t_s=t_s,
        box_xy_m=box_xy,
        box_angle_rad=box_angle,
        person_xy_m=person_xy,
        person_heading_rad=heading,
        person_target_box=target,
        pushing=pushing,
        goal_index=goal_index,
        goal_segments=segments,
        pushes=pushes,
        video=video,
    )
