"""What the simulated persons that build a scene as a sequence of activity blocks share.

`recordings.improviser` and `recordings.organizer` sample each activity (stand, walk, push) straight
into frames at the scene's rate and record them as blocks; this module holds the geometry helpers
they both use, the goal checks that are both persons' idea of "done" (`goal_reached`), the draw of a
start layout, the block recorder (`FrameBlocks`, and `SceneBuilder` with the draws and goal tests on
top), the goal loop's bookkeeping (`run_goals`), the assembly of the blocks into a `SceneTruth`
(`blocks_truth`) and a scene from end to end (`simulate_built_scene`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from pipeline.errors import ConfigError
from pipeline.records import LABELS
from recordings.simulator import PlanningError, box_counts, check_scene_args
from recordings.truth import BoxSpec, GoalSegment, SceneTruth
from recordings.world import WALL_THICKNESS_R, corner_radius, square_gap


def is_number(v: object) -> bool:
    """An int or a float, not a bool (the persons' params validation)."""
    return isinstance(v, int | float) and not isinstance(v, bool)


# --- goal checks (the persons' own idea of "done") -----------------------------------------------

WALL_TOL_M = 0.03  # to-wall: every box's farthest corner within this of the floor edge
LINE_RESIDUAL_SIDE = 0.25  # to-line: centres within this many box sides of one straight line
LINE_STEP_SIDE = 2.2  # to-line: neighbours along the line at most this many box sides apart (centres)
GROUP_LINK_SIDE = 2.2  # to-groups: a colour's boxes chained by centre distances up to this
GROUP_APART_SIDE = 2.5  # to-groups: boxes of different colours at least this far apart (centres)
_SQRT2 = math.sqrt(2.0)


def goal_reached(
    label: str,
    xy_m: np.ndarray,
    side_m: np.ndarray,
    colors: list[str],
    radius_m: float,
    angle_rad: np.ndarray | None = None,
) -> bool:
    """Whether boxes at centres `xy_m` (N,2) with sides `side_m` (N,) satisfy goal `label`.

    to-line: every centre within LINE_RESIDUAL_SIDE box sides of the best-fit line, neighbours along
    it at most LINE_STEP_SIDE sides apart. to-groups: each colour's boxes chained by centre distances
    <= GROUP_LINK_SIDE sides, different colours >= GROUP_APART_SIDE sides apart. to-wall: every
    box's farthest corner within WALL_TOL_M of the floor edge (with `angle_rad`; without it, the
    bound for the most favourable angle: centre + side/sqrt(2) reaches that far).
    """
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    side = np.broadcast_to(np.asarray(side_m, dtype=float), xy.shape[:1])
    s = float(side.mean())
    if label == "to-line":
        centred = xy - xy.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        along, across = centred @ vt[0], centred @ vt[1]
        if np.abs(across).max() > LINE_RESIDUAL_SIDE * s:
            return False
        return bool(np.diff(np.sort(along)).max() <= LINE_STEP_SIDE * s) if len(xy) > 1 else True
    if label == "to-wall":
        if angle_rad is None:
            reach = np.linalg.norm(xy, axis=1) + side / _SQRT2
        else:
            reach = corner_radius(xy, np.asarray(angle_rad, dtype=float), side)
        return bool(reach.min() >= radius_m - WALL_TOL_M)
    if label == "to-groups":
        cols = np.asarray(colors)
        dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
        same = cols[:, None] == cols[None]
        if np.any(dist[~same] < GROUP_APART_SIDE * s):
            return False
        for c in set(colors):
            idx = np.flatnonzero(cols == c)
            link = dist[np.ix_(idx, idx)] <= GROUP_LINK_SIDE * s
            reached = np.zeros(len(idx), dtype=bool)
            reached[0] = True
            for _ in range(len(idx)):
                reached = reached | link[reached].any(axis=0)
            if not reached.all():
                return False
        return True
    raise ValueError(f"unknown goal {label!r}; expected one of {LABELS}")


# --- geometry --------------------------------------------------------------------------------------


def wrap_angle(a):
    """Angles (rad) wrapped into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


def clip_disc(xy: np.ndarray, radius: float) -> np.ndarray:
    """Points (..., 2) pulled onto the disc of `radius` where they lie outside it."""
    xy = np.array(xy, dtype=float)
    r = np.linalg.norm(xy, axis=-1, keepdims=True)
    return xy * np.where(r > radius, radius / np.maximum(r, 1e-12), 1.0)


def quadratic_bezier(p0: np.ndarray, c: np.ndarray, p1: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points (M,2) of the quadratic Bezier p0 -> p1 with control c, about `spacing_m` apart or closer."""
    est = float(np.linalg.norm(c - p0) + np.linalg.norm(p1 - c))
    t = np.linspace(0.0, 1.0, max(8, int(est / spacing_m) + 2))[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * c + t**2 * p1


def arc_table(pts: np.ndarray) -> np.ndarray:
    """Distance along the polyline `pts` (M,2) at each of its points, (M,)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])


def scene_start(seed: int, params, params_type: type):
    """(rng, params) of a scene: the generator of `seed` (an integer >= 0) and `params`, an instance of
    `params_type` (None: its defaults); ConfigError otherwise."""
    if params is None:
        params = params_type()
    elif not isinstance(params, params_type):
        raise ConfigError(f"params must be an {params_type.__name__}, got {type(params).__name__}")
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    return np.random.default_rng(int(seed)), params


# --- the start and the frames ----------------------------------------------------------------------


def draw_start_layout(
    rng: np.random.Generator,
    side: np.ndarray,
    radius_m: float,
    gap_m: float,
    reached: Callable[[str, np.ndarray, np.ndarray], bool],
) -> tuple[np.ndarray, np.ndarray]:
    """Box centres (N,2) and angles (N,) drawn uniformly on the floor of `radius_m`, every box `gap_m`
    from the floor edge and from the others, in a layout that reaches no goal (`reached(label, xy,
    ang)`); PlanningError when 50 draws of up to 5000 tries each fail."""
    n = len(side)
    for _ in range(50):
        xy, ang = np.zeros((n, 2)), np.zeros(n)
        placed = 0
        for _ in range(5000):
            if placed == n:
                break
            q = rng.uniform(-radius_m, radius_m, 2)
            a = float(rng.uniform(0.0, np.pi / 2))
            s = side[placed]
            if corner_radius(q[None], np.array([a]), np.array([s]))[0] > radius_m - gap_m:
                continue
            if placed and square_gap(q, a, s, xy[:placed], ang[:placed], side[:placed]).min() < gap_m:
                continue
            xy[placed], ang[placed] = q, a
            placed += 1
        if placed == n and not any(reached(lab, xy, ang) for lab in LABELS):
            return xy, ang
    raise PlanningError("could not draw a start layout")


class FrameBlocks:
    """The frames recorded so far, as blocks. A builder that mixes this in holds `rate` (Hz), `xy`
    (N,2) and `ang` (N,) the boxes' poses now, `pxy` (2,) and `phead` the person's, `blocks` (list)
    and `k` (frames recorded)."""

    rate: float
    xy: np.ndarray
    ang: np.ndarray
    pxy: np.ndarray
    phead: float
    blocks: list[tuple[np.ndarray, ...]]
    k: int

    def _nframes(self, duration_s: float) -> int:
        return max(1, int(round(duration_s * self.rate)))

    def _emit(self, pxy, phead, target: int, pushing: bool, box: int | None = None, bxy=None, bang=None) -> None:
        """Record frames of the person at `pxy` (M,2) heading `phead` (M,), at box `target` (-1 none),
        hands on it when `pushing`; `box`, if given, moves along `bxy` (M,2) turning through `bang` (M,)."""
        m = len(pxy)
        xy = np.repeat(self.xy[None], m, axis=0)
        ang = np.repeat(self.ang[None], m, axis=0)
        if box is not None:
            xy[:, box], ang[:, box] = bxy, bang
            self.xy[box], self.ang[box] = bxy[-1], bang[-1]
        self.blocks.append((xy, ang, np.asarray(pxy, float), np.asarray(phead, float),
                            np.full(m, target, dtype=int), np.full(m, pushing, dtype=bool)))
        self.pxy = np.array(pxy[-1], dtype=float)
        self.phead = float(phead[-1])
        self.k += m


class SceneBuilder(FrameBlocks):
    """`FrameBlocks` with what both persons' builders draw and test by: `rng` (numpy Generator), the
    boxes' `side` (N,) and `colors`, and `R` the floor radius (m)."""

    rng: np.random.Generator
    side: np.ndarray
    colors: list[str]
    R: float

    def _u(self, pair) -> float:
        return float(self.rng.uniform(pair[0], pair[1]))

    def _reached(self, label: str, xy: np.ndarray | None = None, ang: np.ndarray | None = None) -> bool:
        """`goal_reached` by the boxes now, or at poses `xy` (N,2), `ang` (N,)."""
        xy = self.xy if xy is None else xy
        ang = self.ang if ang is None else ang
        return goal_reached(label, xy, self.side, self.colors, self.R, angle_rad=ang)


def run_goals(builder, goals: int, pause: Callable[[], None]) -> tuple[list[GoalSegment], np.ndarray]:
    """Work through `goals` goals, each drawn among those not reached and not the previous one:
    `builder.goal(label)` then `pause()` (the pause after a finished layout belongs to its goal).
    The builder holds `rng`, `rate`, `k`, `pushes` and `_reached(label)`. Returns the goal segments
    and each frame's goal index (k,)."""
    starts, labels, first = [], [], []
    prev = None
    for _ in range(goals):
        options = [lab for lab in LABELS if lab != prev and not builder._reached(lab)]
        if not options:
            raise PlanningError("every other goal is already reached")
        label = str(builder.rng.choice(options))
        starts.append(0 if not starts else builder.k)
        labels.append(label)
        n_push = len(builder.pushes)
        builder.goal(label)
        if len(builder.pushes) == n_push:
            raise PlanningError(f"{label}: no box was moved")
        first.append(builder.pushes[n_push].t_start_s)
        pause()
        prev = label
    ends = starts[1:] + [builder.k]
    segs = [GoalSegment(lab, a / builder.rate, z / builder.rate, f)
            for lab, a, z, f in zip(labels, starts, ends, first, strict=True)]
    index = np.zeros(builder.k, dtype=int)
    for g, (a, z) in enumerate(zip(starts, ends, strict=True)):
        index[a:z] = g
    return segs, index


def blocks_truth(
    builder, *, seed: int, rate_hz: float, arena_radius_m: float, segments: list[GoalSegment], goal_index: np.ndarray
) -> SceneTruth:
    """The scene a builder (`FrameBlocks` with `colors`, `side` (N,) and `pushes`) recorded."""
    boxes = [BoxSpec(i, c, float(s)) for i, (c, s) in enumerate(zip(builder.colors, builder.side, strict=True))]
    xy, ang, pxy, head, target, pushing = (np.concatenate(parts) for parts in zip(*builder.blocks, strict=True))
    return SceneTruth(
        seed=int(seed),
        rate_hz=float(rate_hz),
        arena_radius_m=float(arena_radius_m),
        wall_thickness_m=WALL_THICKNESS_R * float(arena_radius_m),
        boxes=boxes,
        t_s=np.arange(builder.k) / float(rate_hz),
        box_xy_m=xy,
        box_angle_rad=ang,
        person_xy_m=pxy,
        person_heading_rad=np.asarray(wrap_angle(head), dtype=float),
        person_target_box=target,
        pushing=pushing,
        goal_index=goal_index,
        goal_segments=segments,
        pushes=builder.pushes,
    )


def simulate_built_scene(
    builder_type: type,
    params_type: type,
    *,
    seed: int,
    goals: int,
    rate_hz: float,
    boxes_per_color: int | tuple[int, int, int],
    arena_radius_m: float,
    params,
) -> SceneTruth:
    """A scene of a person whose builder (`builder_type(rng, params, rate_hz, radius_m, counts)`, with a
    `run(goals)`) records activity blocks: the arguments checked, the builder run, its truth assembled.
    `params` an instance of `params_type` (None: its defaults)."""
    check_scene_args(goals=goals, rate_hz=rate_hz, arena_radius_m=arena_radius_m)
    counts = box_counts(boxes_per_color)
    rng, params = scene_start(seed, params, params_type)
    builder = builder_type(rng, params, float(rate_hz), float(arena_radius_m), counts)
    segments, goal_index = builder.run(int(goals))
    return blocks_truth(
        builder, seed=int(seed), rate_hz=rate_hz, arena_radius_m=arena_radius_m, segments=segments,
        goal_index=goal_index,
    )
