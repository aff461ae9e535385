"""Small typed records exchanged between pipeline stages.

Units and formats live in the field names: `_m` metres, `_px` pixels, `_ns` integer
nanoseconds of video time, `_mps` metres per second. World frame: origin at the arena
centre, x toward the image's right, y toward the image's top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LABELS: tuple[str, ...] = ("to-line", "to-wall", "to-groups")
COLORS: tuple[str, ...] = ("red", "green", "blue")

NS_PER_S = 1_000_000_000


def s_to_ns(t_s: float) -> int:
    return int(round(t_s * NS_PER_S))


def ns_to_s(t_ns: int) -> float:
    return t_ns / NS_PER_S


@dataclass(frozen=True, slots=True)
class ArenaCalibration:
    """Where the arena floor's edge (floor meets wall) lies in the image, and its size in metres."""

    cx_px: float
    cy_px: float
    r_px: float
    radius_m: float

    @property
    def m_per_px(self) -> float:
        return self.radius_m / self.r_px

    def px_to_world(self, xy_px: np.ndarray) -> np.ndarray:
        """(N,2) pixel coordinates (x right, y down) -> (N,2) world metres (x right, y up)."""
        xy_px = np.asarray(xy_px, dtype=float).reshape(-1, 2)
        scale = self.m_per_px
        return np.column_stack(((xy_px[:, 0] - self.cx_px) * scale, (self.cy_px - xy_px[:, 1]) * scale))

    def world_to_px(self, xy_m: np.ndarray) -> np.ndarray:
        """(N,2) world metres -> (N,2) pixel coordinates."""
        xy_m = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        scale = 1.0 / self.m_per_px
        return np.column_stack((self.cx_px + xy_m[:, 0] * scale, self.cy_px - xy_m[:, 1] * scale))


@dataclass(frozen=True, slots=True)
class PartialView:
    """What shows of one box partly hidden (by the person, mostly): the convex hull of its visible
    pixels' centres in the world frame, and the largest extent a whole box's pixel centres span
    along its own axes, measured the same way (its side; `tracking.partial_view`)."""

    hull_m: tuple[tuple[float, float], ...]
    max_extent_m: float


@dataclass(frozen=True, slots=True)
class Detection:
    """One colour blob judged to be one box, in one frame. `partial`: the blob's shape when it is
    a partial view of one box (None for whole boxes and the parts of split blobs)."""

    frame: int
    t_ns: int
    color: str
    xy_px: tuple[float, float]
    xy_m: tuple[float, float]
    area_px: float
    partial: PartialView | None = None


@dataclass(frozen=True, slots=True)
class Track:
    """A persistent box identity's state after the frame's update (or prediction when occluded)."""

    frame: int
    t_ns: int
    track_id: int
    color: str
    xy_m: tuple[float, float]
    v_mps: tuple[float, float]
    visible: bool
    pos_std_m: float


@dataclass(frozen=True, slots=True)
class PushEvent:
    """A finished push: the box moved, then came to rest."""

    track_id: int
    color: str
    t_start_ns: int
    t_end_ns: int
    start_xy_m: tuple[float, float]
    end_xy_m: tuple[float, float]


@dataclass(frozen=True, slots=True)
class ActivePush:
    """A push in progress: the box is moving (or paused for less than the rest time)."""

    track_id: int
    color: str
    t_start_ns: int
    start_xy_m: tuple[float, float]
    xy_m: tuple[float, float]
    v_mps: tuple[float, float]


@dataclass(frozen=True, slots=True)
class SceneSnapshot:
    """What the intent features see at one observation time: every box, finished and active pushes.

    `pushes` is ordered oldest first, so `pushes[-1]` is the study's B_p (most recent).
    """

    t_ns: int
    track_ids: tuple[int, ...]
    colors: tuple[str, ...]
    xy_m: np.ndarray  # (N, 2)
    v_mps: np.ndarray  # (N, 2)
    pushes: tuple[PushEvent, ...]
    active: tuple[ActivePush, ...]
    arena_radius_m: float


@dataclass(frozen=True, slots=True)
class Observation:
    """One feature vector at the observation rate, and how many boxes it was computed from (None: not
    known, as in logs written before the count was logged). Without boxes there is nothing to observe:
    the decoder carries its belief over such an observation instead of weighing its values."""

    t_ns: int
    values: np.ndarray  # (D,)
    n_boxes: int | None = None


@dataclass(frozen=True, slots=True)
class IntentEstimate:
    """On-line belief over the goals at one observation: p(y_t | x_1..t)."""

    t_ns: int
    label: str
    p: tuple[float, float, float]  # in LABELS order
    observed: bool = True  # False: no box was in view, so p is the chain's prediction without evidence
