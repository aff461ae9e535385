"""Simulated person pushing boxes toward a sequence of goals, sampled into a `SceneTruth`.

The behaviour model, per goal: draw the goal's slot layout (`recordings.world`), then repeat
until every box is in place: pick a box (the nearest ones first, with some whim), plan a clear
push path for it (straight, slightly curved, or a detour), walk to the side of the box opposite
the push direction, push it (accelerating, sometimes pausing with the hands on it, turning it a
little), then pause before the next box. A box already in place is skipped; when no box has a
clear path the person first nudges a blocker aside, as a push of its own. When the goal is
complete the person pauses and starts on a different goal, picked at random.

The scene is planned as a list of timed activities (idle, walk, push), each a closed-form
function of time, and only then sampled at `rate_hz`, so geometry never depends on the rate.
Collision safety: every planned push pose is checked against every other box with the
separating-axis gap, at arc-length spacing fine enough that no pose between checks can
lose the required clearance; hence boxes never overlap in any frame at any rate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from math import comb

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from pipeline.errors import ConfigError
from pipeline.records import COLORS, LABELS
from recordings.truth import BoxSpec, GoalSegment, SceneTruth, TruePush
from recordings.world import (
    Arena,
    Targets,
    angle_error,
    corner_radius,
    goal_targets,
    max_line_side_m,
    random_start_poses,
    square_gap,
)

ARENA_RADIUS_RANGE_M = (0.8, 2.0)
BOXES_PER_COLOR_RANGE = (2, 5)


@dataclass(frozen=True, slots=True)
class SimParams:
    """Behaviour and world parameters of the simulation (seconds, metres, radians).

    `box_side_diam` is the box side as a fraction of the arena diameter; a scene draws one
    nominal side in that range (capped so that all boxes fit on one chord) and each box varies
    from it by up to `box_side_spread` (fraction). `slot_gap_side` is the gap left between
    neighbouring slots (and kept while passing other boxes, halved) in nominal box sides;
    `group_gap_side` the gap between neighbours of a colour group.
    """

    walk_speed_mps: tuple[float, float] = (0.6, 1.2)
    walk_accel_mps2: float = 1.5
    push_speed_mps: tuple[float, float] = (0.2, 0.5)
    push_accel_mps2: float = 0.8
    pause_prob: float = 0.25  # chance that a push pauses once midway
    pause_s: tuple[float, float] = (0.3, 1.5)
    between_boxes_pause_s: tuple[float, float] = (0.2, 1.2)
    between_goals_pause_s: tuple[float, float] = (1.0, 3.0)
    start_pause_s: tuple[float, float] = (0.5, 1.5)
    box_side_diam: tuple[float, float] = (0.05, 0.09)
    box_side_spread: float = 0.05
    slot_gap_side: float = 0.04
    group_gap_side: float = 0.04
    start_min_gap_side: float = 0.6  # free space between boxes at the start, in nominal sides
    curve_prob: float = 0.4  # chance that a clear push still follows a slight curve
    curve_dev_frac: float = 0.06  # largest sideways bulge of such a curve, fraction of its length
    push_turn_max_rad: float = 0.12  # amplitude of the box's wobble while pushed
    hand_reach_m: float = 0.3  # person's centre to the box face while pushing
    in_place_tol_side: float = 0.15  # a box this close to its slot (in its sides) is skipped
    in_place_tol_rad: float = 0.15
    choice_noise: float = 0.35  # log-normal whim on the distance when picking the next box
    max_turn_rate_rad_s: float = 2.5  # a push that turns its box hard slows down (even below push_speed_mps)

    def __post_init__(self) -> None:
        intervals = {
            "walk_speed_mps": (0.05, 3.0),
            "push_speed_mps": (0.02, 2.0),
            "pause_s": (0.0, 30.0),
            "between_boxes_pause_s": (0.0, 30.0),
            "between_goals_pause_s": (0.0, 60.0),
            "start_pause_s": (0.0, 60.0),
            "box_side_diam": (0.02, 0.15),
        }
        for key, (lo, hi) in intervals.items():
            pair = getattr(self, key)
            if (
                not isinstance(pair, tuple)
                or len(pair) != 2
                or not (lo <= pair[0] <= pair[1] <= hi)
            ):
                raise ConfigError(f"sim.{key} must be a pair (min, max) with {lo} <= min <= max <= {hi}, got {pair!r}")
        scalars = {
            "walk_accel_mps2": (0.1, 20.0),
            "push_accel_mps2": (0.05, 20.0),
            "pause_prob": (0.0, 1.0),
            "box_side_spread": (0.0, 0.2),
            "slot_gap_side": (0.005, 0.5),
            "group_gap_side": (0.005, 1.0),
            "start_min_gap_side": (0.05, 3.0),
            "curve_prob": (0.0, 1.0),
            "curve_dev_frac": (0.0, 0.3),
            "push_turn_max_rad": (0.0, 0.5),
            "hand_reach_m": (0.0, 1.0),
            "in_place_tol_side": (0.0, 1.0),
            "in_place_tol_rad": (0.0, 0.7),
            "choice_noise": (0.0, 2.0),
            "max_turn_rate_rad_s": (0.1, 10.0),
        }
        for key, (lo, hi) in scalars.items():
            v = getattr(self, key)
            if not isinstance(v, int | float) or not (lo <= v <= hi):
                raise ConfigError(f"sim.{key} must be in [{lo}, {hi}], got {v!r}")

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


# --- validation of scene arguments -------------------------------------------------------------


def box_counts(boxes_per_color: int | tuple[int, int, int]) -> tuple[int, int, int]:
    """Normalise and check the per-colour box counts (R, G, B), each in 2..5."""
    if isinstance(boxes_per_color, bool):
        raise ConfigError(f"boxes_per_color must be an integer or three integers, got {boxes_per_color!r}")
    lo, hi = BOXES_PER_COLOR_RANGE
    if isinstance(boxes_per_color, int | np.integer):
        if not lo <= boxes_per_color <= hi:
            raise ConfigError(f"boxes_per_color: the count of each colour must be in {lo}..{hi}, got {boxes_per_color}")
        counts = (int(boxes_per_color),) * 3
    else:
        counts = tuple(int(c) for c in boxes_per_color)
        if len(counts) != 3:
            raise ConfigError(f"boxes_per_color needs one count or three (R,G,B), got {boxes_per_color!r}")
    for color, c in zip(COLORS, counts, strict=True):
        if not lo <= c <= hi:
            raise ConfigError(f"boxes_per_color: {color} count must be in {lo}..{hi}, got {c}")
    return counts  # type: ignore[return-value]


def check_scene_args(*, goals: int, rate_hz: float, arena_radius_m: float) -> None:
    if not isinstance(goals, int | np.integer) or goals < 1:
        raise ConfigError(f"goals must be an integer >= 1, got {goals!r}")
    if not (isinstance(rate_hz, int | float) and 1.0 <= rate_hz <= 240.0):
        raise ConfigError(f"rate_hz must be in [1, 240], got {rate_hz!r}")
    lo, hi = ARENA_RADIUS_RANGE_M
    if not (isinstance(arena_radius_m, int | float) and lo <= arena_radius_m <= hi):
        raise ConfigError(f"arena_radius_m must be in [{lo}, {hi}] metres, got {arena_radius_m!r}")


# --- motion primitives -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Path:
    """A planar curve sampled uniformly in arc length: `xy` (K,2) metres at `s` (K,) metres."""

    xy: np.ndarray
    s: np.ndarray
    heading: np.ndarray  # (K,) unwrapped tangent direction, radians

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def at(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points and tangent headings at arc lengths (M,) -> (M,2), (M,)."""
        s_m = np.clip(np.asarray(s_m, dtype=float), 0.0, self.length_m)
        x = np.interp(s_m, self.s, self.xy[:, 0])
        y = np.interp(s_m, self.s, self.xy[:, 1])
        return np.column_stack([x, y]), np.interp(s_m, self.s, self.heading)


def _bernstein(t: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
    """Bezier curve of control points (M,2) at parameters t (K,) -> (K,2)."""
    deg = len(ctrl) - 1
    t = t[:, None]
    basis = np.stack([comb(deg, k) * t[:, 0] ** k * (1 - t[:, 0]) ** (deg - k) for k in range(deg + 1)], -1)
    return basis @ ctrl


def _bezier_path(ctrl: np.ndarray, spacing_m: float) -> _Path:
    """Bezier curve through control points (M,2), resampled every <= spacing_m of arc length."""
    ctrl = np.asarray(ctrl, dtype=float)
    rough = float(np.linalg.norm(np.diff(ctrl, axis=0), axis=1).sum())
    n_fine = int(min(max(16, 3 * rough / spacing_m), 200_000))
    t = np.linspace(0.0, 1.0, n_fine)
    pts = _bernstein(t, ctrl)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(cum[-1])
    k = max(2, int(np.ceil(length / spacing_m)) + 1)
    s = np.linspace(0.0, length, k)
    xy = np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])
    # Tangent from the curve's derivative (a Bezier of the control differences), not the samples.
    d = _bernstein(np.interp(s, cum, t), (len(ctrl) - 1) * np.diff(ctrl, axis=0))
    chord = ctrl[-1] - ctrl[0]
    fallback = chord if np.linalg.norm(chord) > 1e-12 else np.array([1.0, 0.0])
    d[np.linalg.norm(d, axis=1) < 1e-12] = fallback
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return _Path(xy, s, heading)


def _chaikin(way: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Corner cutting (Chaikin) of a polyline (M,2), endpoints kept: -> smoother polyline."""
    pts = np.asarray(way, dtype=float)
    for _ in range(iterations):
        q = 0.75 * pts[:-1] + 0.25 * pts[1:]
        r = 0.25 * pts[:-1] + 0.75 * pts[1:]
        inner = np.empty((2 * (len(pts) - 1), 2))
        inner[0::2], inner[1::2] = q, r
        pts = np.vstack([pts[:1], inner[1:-1], pts[-1:]])
    return pts


def _smooth_path(way: np.ndarray, spacing_m: float) -> _Path:
    """Rounded polyline through waypoints (M,2), resampled every <= spacing_m of arc length."""
    pts = _chaikin(way)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12])
    pts = pts[keep]
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    length = float(cum[-1])
    k = max(2, int(np.ceil(length / spacing_m)) + 1)
    s = np.linspace(0.0, length, k)
    xy = np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])
    d = np.gradient(xy, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return _Path(xy, s, heading)


def _simplify(pts: np.ndarray, visible) -> np.ndarray:
    """String pulling: keep only the waypoints needed for straight visible legs, (M,2) -> (K,2)."""
    out = [0]
    while out[-1] < len(pts) - 1:
        a = out[-1]
        nxt = a + 1
        for b in range(len(pts) - 1, a + 1, -1):
            if visible(pts[a], pts[b]):
                nxt = b
                break
        out.append(nxt)
    return pts[out]


def _trapezoid_duration(length_m: float, v_mps: float, a_mps2: float) -> float:
    if length_m <= 0:
        return 0.0
    if length_m >= v_mps**2 / a_mps2:
        return length_m / v_mps + v_mps / a_mps2
    return 2.0 * np.sqrt(length_m / a_mps2)


def _trapezoid_s(tau_s: np.ndarray, length_m: float, v_mps: float, a_mps2: float) -> np.ndarray:
    """Distance covered at time tau by a rest-to-rest move: accelerate, cruise, brake (all at a)."""
    v = min(v_mps, np.sqrt(length_m * a_mps2))
    t_acc = v / a_mps2
    total = _trapezoid_duration(length_m, v_mps, a_mps2)
    tau = np.clip(tau_s, 0.0, total)
    s_acc = 0.5 * a_mps2 * t_acc**2
    return np.where(
        tau < t_acc,
        0.5 * a_mps2 * tau**2,
        np.where(tau < total - t_acc, s_acc + v * (tau - t_acc), length_m - 0.5 * a_mps2 * (total - tau) ** 2),
    )


@dataclass(frozen=True, slots=True)
class _Profile:
    """Arc length against time for moves separated by pauses.

    `pieces`: (tau0_s, duration_s, s0_m, length_m, v_mps, a_mps2); length 0 is a pause.
    """

    pieces: tuple[tuple[float, float, float, float, float, float], ...]

    @property
    def duration_s(self) -> float:
        tau0, dur, *_ = self.pieces[-1]
        return tau0 + dur

    @staticmethod
    def build(lengths_m: list[float], pauses_s: list[float], v_mps: float, a_mps2: float) -> _Profile:
        """Moves of `lengths_m` with `pauses_s[i]` after move i (len(pauses) == len(lengths) - 1)."""
        pieces = []
        tau = 0.0
        s0 = 0.0
        for i, length in enumerate(lengths_m):
            dur = _trapezoid_duration(length, v_mps, a_mps2)
            pieces.append((tau, dur, s0, length, v_mps, a_mps2))
            tau += dur
            s0 += length
            if i < len(pauses_s):
                pieces.append((tau, pauses_s[i], s0, 0.0, 0.0, 1.0))
                tau += pauses_s[i]
        return _Profile(tuple(pieces))

    def s_at(self, tau_s: np.ndarray) -> np.ndarray:
        tau_s = np.asarray(tau_s, dtype=float)
        out = np.zeros_like(tau_s)
        for tau0, _dur, s0, length, v, a in self.pieces:
            mask = tau_s >= tau0
            if length > 0:
                out[mask] = s0 + _trapezoid_s(tau_s[mask] - tau0, length, v, a)
            else:
                out[mask] = s0
        return out


@dataclass(frozen=True, slots=True)
class _Turn:
    """Box angle along a push as a function of arc length s (metres).

    Held at `a0` for the first `hold0_m` (a box touching others must leave square), eased to
    `a1` with a sin-enveloped wobble in between, held at `a1` over the last `hold1_m` (so it
    slides square into a tight slot).
    """

    a0: float
    a1: float
    length_m: float
    hold0_m: float
    hold1_m: float
    amp_rad: float
    cycles: float
    phase: float

    def angle(self, s_m: np.ndarray) -> np.ndarray:
        span = max(self.length_m - self.hold0_m - self.hold1_m, 1e-9)
        u = np.clip((np.asarray(s_m, dtype=float) - self.hold0_m) / span, 0.0, 1.0)
        ease = u * u * (3 - 2 * u)  # smoothstep
        wobble = self.amp_rad * np.sin(np.pi * u) * np.sin(2 * np.pi * self.cycles * u + self.phase)
        return self.a0 + (self.a1 - self.a0) * ease + wobble


@dataclass(frozen=True, slots=True)
class _Idle:
    t0_s: float
    duration_s: float
    xy_m: tuple[float, float]
    heading_rad: float

    def person(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.tile(np.asarray(self.xy_m), (len(t_s), 1)), np.full(len(t_s), self.heading_rad)


@dataclass(frozen=True, slots=True)
class _Walk:
    t0_s: float
    duration_s: float
    box: int
    path: _Path
    profile: _Profile
    end_heading_rad: float
    turn_m: float  # over the last turn_m of the walk the heading turns to end_heading_rad

    def person(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.profile.s_at(t_s - self.t0_s)
        xy, heading = self.path.at(s)
        w = np.clip((s - (self.path.length_m - self.turn_m)) / max(self.turn_m, 1e-9), 0.0, 1.0)
        path_end_heading = self.path.heading[-1]
        target = self.end_heading_rad + 2 * np.pi * np.round((path_end_heading - self.end_heading_rad) / (2 * np.pi))
        return xy, heading + w * (target - path_end_heading)


@dataclass(frozen=True, slots=True)
class _Push:
    t0_s: float
    duration_s: float
    box: int
    path: _Path
    profile: _Profile
    turn: _Turn
    offset_m: float  # person's centre behind the box centre
    radius_m: float  # person kept on the floor

    def box_pose(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.profile.s_at(t_s - self.t0_s)
        xy, _ = self.path.at(s)
        return xy, self.turn.angle(s)

    def person(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.profile.s_at(t_s - self.t0_s)
        xy, heading = self.path.at(s)
        p = xy - self.offset_m * np.column_stack([np.cos(heading), np.sin(heading)])
        return _clip_to_disc(p, self.radius_m), heading


def _clip_to_disc(xy: np.ndarray, radius_m: float) -> np.ndarray:
    r = np.linalg.norm(xy, axis=-1, keepdims=True)
    return np.where(r > radius_m, xy * (radius_m / np.maximum(r, 1e-12)), xy)


# --- scene planning ----------------------------------------------------------------------------


class PlanningError(RuntimeError):
    """The push planner found no way forward (a bug; scenes are built to be solvable)."""


class _SceneBuilder:
    """Mutable planning state of one scene; produces activities, pushes and goal segments."""

    def __init__(self, rng: np.random.Generator, p: SimParams, arena: Arena, counts: tuple[int, int, int]) -> None:
        self.rng = rng
        self.p = p
        self.arena = arena
        self.colors = [c for c, k in zip(COLORS, counts, strict=True) for _ in range(k)]
        n = len(self.colors)
        diam = 2.0 * arena.radius_m
        lo, hi = (f * diam for f in p.box_side_diam)
        cap = max_line_side_m(arena.radius_m, n, 2.0 * p.slot_gap_side, p.box_side_spread)
        nominal = rng.uniform(lo, max(lo, min(hi, cap)))
        self.side = np.clip(nominal * (1 + rng.uniform(-p.box_side_spread, p.box_side_spread, n)), lo, hi)
        self.side = np.minimum(self.side, nominal * (1 + p.box_side_spread))
        self.nominal_m = float(nominal)
        self.gap_m = p.slot_gap_side * nominal
        self.group_gap_m = p.group_gap_side * nominal
        self.clear_m = 0.5 * self.gap_m
        self.wall_clear_m = 0.25 * self.gap_m
        # The separating-axis gap changes at most ~1.5x as fast as the pose along the path, so
        # checks this dense keep every intermediate pose above clear_m / 2 > 0.
        self.spacing_m = self.gap_m / 6.0
        self.xy, self.ang = random_start_poses(rng, arena, self.side, p.start_min_gap_side * nominal)
        self.xy0, self.ang0 = self.xy.copy(), self.ang.copy()
        r = rng.uniform(0.5, 0.85) * arena.radius_m
        phi = rng.uniform(0, 2 * np.pi)
        self.person_xy = np.array([r * np.cos(phi), r * np.sin(phi)])
        self.person_heading = float(phi + np.pi)
        self.t = 0.0
        self.activities: list[_Idle | _Walk | _Push] = []
        self.pushes: list[TruePush] = []
        self.segments: list[tuple[str, float, float]] = []  # label, t_start, t_first_move

    # ---- activities ----

    def idle(self, duration_s: float) -> None:
        if duration_s <= 0:
            return
        self.activities.append(_Idle(self.t, duration_s, tuple(self.person_xy), self.person_heading))
        self.t += duration_s

    def walk_to(self, goal_xy: np.ndarray, end_heading: float, box: int) -> None:
        start = self.person_xy
        d = goal_xy - start
        length = float(np.linalg.norm(d))
        if length < 1e-3:
            self.person_heading = end_heading
            return
        # Step around the target box rather than through it: bend toward the side the person is on.
        c = 0.5 * (start + goal_xy)
        b = self.xy[box]
        u = d / length
        t_proj = float(np.dot(b - start, u))
        lateral = float(u[0] * (b - start)[1] - u[1] * (b - start)[0])
        clearance = 0.75 * self.side[box] + 0.5 * self.p.hand_reach_m
        if 0 < t_proj < length and abs(lateral) < clearance:
            n = np.array([-u[1], u[0]])
            side = -1.0 if lateral >= 0 else 1.0
            via = b + n * side * clearance * 1.2
            c = 2 * via - 0.5 * (start + goal_xy)  # Bezier through `via` at its midpoint
        c = _clip_to_disc(c[None], self.arena.radius_m)[0]
        path = _bezier_path(np.array([start, c, goal_xy]), max(self.spacing_m, 0.005))
        v = self.rng.uniform(*self.p.walk_speed_mps)
        prof = _Profile.build([path.length_m], [], v, self.p.walk_accel_mps2)
        turn_m = min(0.4, 0.5 * path.length_m)
        walk = _Walk(self.t, prof.duration_s, box, path, prof, end_heading, turn_m)
        self.activities.append(walk)
        self.t += prof.duration_s
        self.person_xy = goal_xy.copy()
        self.person_heading = end_heading

    def push(self, i: int, path: _Path, turn: _Turn) -> None:
        """Walk behind box i, push it along `path`, record the push."""
        offset = 0.5 * self.side[i] + self.p.hand_reach_m
        h0 = float(path.heading[0])
        behind = path.xy[0] - offset * np.array([np.cos(h0), np.sin(h0)])
        behind = _clip_to_disc(behind[None], self.arena.radius_m)[0]
        self.walk_to(behind, h0, i)
        v = self.rng.uniform(*self.p.push_speed_mps)
        length = path.length_m
        # Turning a box quickly takes effort: slow down so the turn rate stays bounded.
        dtheta_ds = np.abs(np.gradient(turn.angle(path.s), path.s)).max() if len(path.s) > 2 else 0.0
        if dtheta_ds > 0:
            v = min(v, self.p.max_turn_rate_rad_s / dtheta_ds)
        if self.rng.uniform() < self.p.pause_prob:
            f = self.rng.uniform(0.25, 0.75)
            prof = _Profile.build([f * length, (1 - f) * length], [self.rng.uniform(*self.p.pause_s)], v,
                                  self.p.push_accel_mps2)
        else:
            prof = _Profile.build([length], [], v, self.p.push_accel_mps2)
        act = _Push(self.t, prof.duration_s, i, path, prof, turn, offset, self.arena.radius_m)
        self.activities.append(act)
        start = tuple(float(v) for v in path.xy[0])
        end = tuple(float(v) for v in path.xy[-1])
        self.pushes.append(TruePush(i, self.t, self.t + prof.duration_s, start, end))
        if len(self.segments) and np.isnan(self.segments[-1][2]):
            label, t_start, _ = self.segments[-1]
            self.segments[-1] = (label, t_start, self.t)
        self.t += prof.duration_s
        self.xy[i] = path.xy[-1]
        self.ang[i] = float(turn.angle(np.array([length]))[0])
        p_xy, p_heading = act.person(np.array([self.t]))
        self.person_xy = p_xy[0]
        self.person_heading = float(p_heading[0])

    # ---- geometry checks ----

    def _clear(self, i: int, xy: np.ndarray, ang: np.ndarray, ignore: tuple[int, ...] = ()) -> bool:
        """True when box i at poses (K,2),(K,) stays inside the floor and clear of other boxes."""
        if corner_radius(xy, ang, self.side[i]).max() > self.arena.radius_m - self.wall_clear_m:
            return False
        others = np.array([j for j in range(len(self.side)) if j != i and j not in ignore], dtype=int)
        if not len(others):
            return True
        d = np.linalg.norm(xy[:, None, :] - self.xy[others][None], axis=-1)  # (K,M)
        reach = (self.side[i] + self.side[others]) / np.sqrt(2.0) + self.clear_m
        ks, js = np.nonzero(d < reach[None])
        if not len(ks):
            return True
        oj = others[js]
        gap = square_gap(xy[ks], ang[ks], self.side[i], self.xy[oj], self.ang[oj], self.side[oj])
        return bool(gap.min() >= self.clear_m)

    def _in_place(self, i: int, tg: Targets) -> bool:
        if np.linalg.norm(self.xy[i] - tg.xy_m[i]) > self.p.in_place_tol_side * self.side[i]:
            return False
        if angle_error(self.ang[i], tg.angle_rad[i]) > self.p.in_place_tol_rad:
            return False
        # A slightly-off box must still leave every other slot free.
        others = np.array([j for j in range(len(self.side)) if j != i])
        gap = square_gap(self.xy[i], self.ang[i], self.side[i], tg.xy_m[others], tg.angle_rad[others],
                         self.side[others])
        return bool(gap.min() >= self.clear_m)

    def _turn(self, i: int, a1: float, length: float) -> _Turn:
        s = self.side[i]
        hold0, hold1 = min(0.7 * s, 0.25 * length), min(1.3 * s, 0.6 * length)
        # A short push wobbles less: the wobble's amplitude grows with the distance it has.
        scale = min(1.0, (length - hold0 - hold1) / (3.0 * s))
        return _Turn(
            a0=float(self.ang[i]),
            a1=float(a1),
            length_m=length,
            hold0_m=hold0,
            hold1_m=hold1,
            amp_rad=float(self.rng.uniform(-1, 1) * self.p.push_turn_max_rad * max(scale, 0.0)),
            cycles=float(self.rng.uniform(0.5, 1.0)),
            phase=float(self.rng.uniform(0, 2 * np.pi)),
        )

    def _controls(self, i: int, p1: np.ndarray, goal_ang: float, detours: bool) -> list[np.ndarray]:
        """Cubic Bezier control polygons (4,2) for pushing box i to p1, the preferred one first.

        Cheap detours: bulge sideways, leave along one of the box's face normals, or arrive
        along one of the slot's (so a box can back out of a tight spot and slide square into one).
        """
        p0 = self.xy[i].copy()
        d = p1 - p0
        length = float(np.linalg.norm(d))
        u = d / length if length > 1e-9 else np.array([1.0, 0.0])
        n = np.array([-u[1], u[0]])
        bulge = 0.0
        if self.rng.uniform() < self.p.curve_prob:
            # A cubic with both inner controls offset by b bulges by 0.75 b.
            bulge = self.rng.uniform(-1, 1) * self.p.curve_dev_frac * length / 0.75
        first = np.array([p0, p0 + d / 3 + n * bulge, p0 + 2 * d / 3 + n * bulge, p1])
        if not detours:
            return [first]
        reach = 2.0 * self.side[i]
        out = []
        for a in goal_ang + np.arange(4) * np.pi / 2:
            out.append(np.array([p0, p0 + d / 3, p1 + reach * np.array([np.cos(a), np.sin(a)]), p1]))
        for a in self.ang[i] + np.arange(4) * np.pi / 2:
            out.append(np.array([p0, p0 + reach * np.array([np.cos(a), np.sin(a)]), p1 - d / 3, p1]))
        for k in (0.3, 0.7):
            for sg in (1.0, -1.0):
                off = n * sg * k * length / 0.75
                out.append(np.array([p0, p0 + d / 3 + off, p0 + 2 * d / 3 + off, p1]))
        out.sort(key=lambda c: float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()))
        return [first] + out

    def _grid_routes(self, i: int, p1: np.ndarray, goal_ang: float) -> list[np.ndarray]:
        """Waypoint polylines (M,2) for box i around all other boxes, shortest first.

        Shortest paths on a grid of half-side cells whose free cells keep box i's circumcircle
        off the wall and off every other box's circumcircle (conservative for any rotation).
        The route starts by backing out along a face normal and ends by sliding in along a
        slot face normal, the moves a tight spot allows.
        """
        r = self.arena.radius_m
        h = 0.5 * self.nominal_m
        ax = np.arange(-r, r + h, h)
        gx, gy = np.meshgrid(ax, ax, indexing="ij")
        cells = np.column_stack([gx.ravel(), gy.ravel()])
        ci = self.side[i] / np.sqrt(2.0)
        free = np.linalg.norm(cells, axis=1) <= r - ci - self.wall_clear_m
        others = np.array([j for j in range(len(self.side)) if j != i], dtype=int)
        if len(others):
            d = np.linalg.norm(cells[:, None] - self.xy[others][None], axis=-1)
            free &= np.all(d >= ci + self.side[others] / np.sqrt(2.0) + self.clear_m, axis=1)
        m = len(ax)
        idx = np.arange(m * m).reshape(m, m)
        rows, cols, wts = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            a = idx[max(0, -di) : m - max(0, di), max(0, -dj) : m - max(0, dj)].ravel()
            b = idx[max(0, di) : m + min(0, di) or None, max(0, dj) : m + min(0, dj) or None].ravel()
            ok = free[a] & free[b]
            rows.append(a[ok])
            cols.append(b[ok])
            wts.append(np.full(int(ok.sum()), h * np.hypot(di, dj)))
        graph = csr_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(m * m,) * 2)

        def cell_of(p: np.ndarray) -> int:
            k = np.round((p + r) / h).astype(int)
            if np.any(k < 0) or np.any(k >= m) or not free[idx[k[0], k[1]]]:
                return -1
            return int(idx[k[0], k[1]])

        p0 = self.xy[i]
        s_i = self.side[i]
        toward = np.arctan2(*(p1 - p0)[::-1])
        exit_dirs = np.concatenate([self.ang[i] + np.arange(4) * np.pi / 2, np.arange(8) * np.pi / 4, [toward]])
        exits = [p0 + k * s_i * np.array([np.cos(a), np.sin(a)]) for k in (1.0, 2.0, 3.0) for a in exit_dirs]
        entries = [p1 + k * s_i * np.array([np.cos(a), np.sin(a)])
                   for k in (1.5, 2.5) for a in goal_ang + np.arange(4) * np.pi / 2]
        exit_cells = np.array([cell_of(e) for e in exits])
        entry_cells = np.array([cell_of(e) for e in entries])
        src = np.flatnonzero(exit_cells >= 0)
        dst = np.flatnonzero(entry_cells >= 0)
        if not len(src) or not len(dst):
            return []
        src_cells = np.unique(exit_cells[src])
        dist, pred = dijkstra(graph, directed=False, indices=src_cells, return_predecessors=True)
        candidates = []
        for k in src:
            row = int(np.searchsorted(src_cells, exit_cells[k]))
            for q in dst:
                c = entry_cells[q]
                if np.isfinite(dist[row, c]):
                    total = np.linalg.norm(exits[k] - p0) + dist[row, c] + np.linalg.norm(p1 - entries[q])
                    candidates.append((float(total), int(k), int(q), row))
        candidates.sort()
        routes = []
        for total, k, q, row in candidates[:6]:
            chain = [int(entry_cells[q])]
            while chain[-1] != exit_cells[k]:
                chain.append(int(pred[row, chain[-1]]))
            pts = cells[chain[::-1]]
            pts = _simplify(pts, lambda a, b: self._grid_visible(a, b, free, r, h, m, idx))
            way = np.vstack([p0, exits[k], pts[1:-1], entries[q], p1])
            routes.append((total, way))
        routes.sort(key=lambda t: t[0])
        return [w for _, w in routes]

    @staticmethod
    def _grid_visible(a: np.ndarray, b: np.ndarray, free: np.ndarray, r: float, h: float, m: int,
                      idx: np.ndarray) -> bool:
        n = int(np.ceil(np.linalg.norm(b - a) / (0.25 * h))) + 2
        pts = a + np.linspace(0, 1, n)[:, None] * (b - a)
        k = np.clip(np.round((pts + r) / h).astype(int), 0, m - 1)
        return bool(free[idx[k[:, 0], k[:, 1]]].all())

    def plan(self, i: int, goal_xy: np.ndarray, goal_ang: float, *, detours: bool = True) -> tuple[_Path, _Turn] | None:
        """A clear push of box i to the pose (goal_xy, goal_ang), or None."""
        p1 = np.asarray(goal_xy, dtype=float)
        for ctrl in self._controls(i, p1, goal_ang, detours):
            path = _bezier_path(ctrl, self.spacing_m)
            if path.length_m < 1e-6:
                continue
            turn = self._turn(i, goal_ang, path.length_m)
            if self._clear(i, path.xy, turn.angle(path.s)):
                return path, turn
        if not detours:
            return None
        for way in self._grid_routes(i, p1, goal_ang):
            path = _smooth_path(way, self.spacing_m)
            turn = self._turn(i, goal_ang, path.length_m)
            # In a tight squeeze the person keeps the box from turning.
            for t in (turn, replace(turn, amp_rad=0.0)):
                if self._clear(i, path.xy, t.angle(path.s)):
                    return path, t
        return None

    def _blockers(self, i: int, tg: Targets) -> list[int]:
        """Boxes in the way of box i's straight push to its slot, nearest contact first."""
        p0, p1 = self.xy[i], tg.xy_m[i]
        path = _bezier_path(np.array([p0, p1]), self.spacing_m)
        turn = self._turn(i, tg.angle_rad[i], max(path.length_m, 1e-6))
        ang = turn.angle(path.s)
        hits = []
        for j in range(len(self.side)):
            if j == i:
                continue
            gap = square_gap(path.xy, ang, self.side[i], self.xy[j], self.ang[j], self.side[j])
            bad = np.flatnonzero(gap < self.clear_m)
            if len(bad):
                hits.append((int(bad[0]), j))
        return [j for _, j in sorted(hits)]

    def nudge(self, i: int, tg: Targets) -> bool:
        """Push one box that blocks box i's way a little aside; False when none can be moved."""
        direction = tg.xy_m[i] - self.xy[i]
        norm = np.linalg.norm(direction)
        u = direction / norm if norm > 1e-9 else np.array([1.0, 0.0])
        for o in self._blockers(i, tg):
            s = self.side[o]
            dirs = [np.array([-u[1], u[0]]), np.array([u[1], -u[0]])]
            dirs += [np.array([np.cos(a), np.sin(a)]) for a in self.ang[o] + np.arange(4) * np.pi / 2]
            radial = -self.xy[o] / max(float(np.linalg.norm(self.xy[o])), 1e-9)
            dirs.append(radial)
            others = np.array([j for j in range(len(self.side)) if j != o])
            for strict in (True, False):
                for k in (1.3, 2.0, 3.0):
                    for e in dirs:
                        dest = self.xy[o] + k * s * e
                        if strict:
                            gap = square_gap(dest, self.ang[o], s, tg.xy_m[others], tg.angle_rad[others],
                                             self.side[others])
                            if gap.min() < self.clear_m:
                                continue
                        plan = self.plan(o, dest, float(self.ang[o]), detours=False)
                        if plan is not None:
                            self.push(o, *plan)
                            self.idle(self.rng.uniform(*self.p.between_boxes_pause_s))
                            return True
        return False

    def _clear_way(self, order: list[int], tg: Targets, max_nudges: int = 4) -> tuple[int, tuple] | None:
        """Nudge blockers aside for the first box in `order` that this frees; then push that box next.

        Committing to the freed box matters: left alone, the greedy choice would refill the
        nudged box's slot and block the same box again.
        """
        for i in order:
            for _ in range(max_nudges):
                if not self.nudge(i, tg):
                    break
                plan = self.plan(i, tg.xy_m[i], float(tg.angle_rad[i]))
                if plan is not None:
                    return i, plan
        return None

    # ---- goals ----

    def _draw_targets(self, label: str) -> Targets:
        n = len(self.side)
        for _ in range(20):
            tg = goal_targets(
                label, self.rng, self.arena, self.xy, self.ang, self.side, self.colors, self.gap_m, self.group_gap_m
            )
            if any(not self._in_place(i, tg) for i in range(n)):
                break
        return tg

    def run_goal(self, label: str, *, max_redraws: int = 6) -> None:
        n = len(self.side)
        tg = self._draw_targets(label)
        self.segments.append((label, self.t if self.segments else 0.0, float("nan")))
        first = True
        redraws = 0
        for _ in range(12 * n + 20):
            todo = [i for i in range(n) if not self._in_place(i, tg)]
            if not todo:
                break
            score = np.array([np.linalg.norm(self.xy[i] - self.person_xy) for i in todo])
            score *= np.exp(self.p.choice_noise * self.rng.standard_normal(len(todo)))
            order = [todo[k] for k in np.argsort(score, kind="stable")]
            chosen = None
            for i in order:
                plan = self.plan(i, tg.xy_m[i], float(tg.angle_rad[i]))
                if plan is not None:
                    chosen = (i, plan)
                    break
            if not first and chosen is not None:
                self.idle(self.rng.uniform(*self.p.between_boxes_pause_s))
            first = False
            if chosen is None:
                chosen = self._clear_way(order, tg)
                if chosen is None:
                    # Deadlocked layout: the person settles on another arrangement of the same goal.
                    redraws += 1
                    if redraws > max_redraws:
                        raise PlanningError(f"{label}: no box can be moved")
                    tg = self._draw_targets(label)
                    continue
            self.push(chosen[0], *chosen[1])
        else:
            raise PlanningError(f"{label}: goal not reached within the push budget")
        self.idle(self.rng.uniform(*self.p.between_goals_pause_s))

    # ---- sampling ----

    def sample(self, seed: int, rate_hz: float) -> SceneTruth:
        n = len(self.side)
        n_frames = int(np.floor(self.t * rate_hz + 1e-9)) + 1
        t = np.arange(n_frames) / rate_hz
        box_xy = np.broadcast_to(self.xy0, (n_frames, n, 2)).copy()
        box_ang = np.broadcast_to(self.ang0, (n_frames, n)).copy()
        person_xy = np.zeros((n_frames, 2))
        heading = np.zeros(n_frames)
        target = np.full(n_frames, -1, dtype=int)
        pushing = np.zeros(n_frames, dtype=bool)
        for act in self.activities:
            k0 = int(np.searchsorted(t, act.t0_s, side="left"))
            k1 = int(np.searchsorted(t, act.t0_s + act.duration_s, side="left"))
            if isinstance(act, _Push):
                xy, ang = act.box_pose(t[k0:])
                box_xy[k0:, act.box] = xy
                box_ang[k0:, act.box] = ang
            if k1 <= k0:
                continue
            p_xy, p_h = act.person(t[k0:k1])
            person_xy[k0:k1] = p_xy
            heading[k0:k1] = p_h
            if isinstance(act, _Walk | _Push):
                target[k0:k1] = act.box
            pushing[k0:k1] = isinstance(act, _Push)
        last = self.activities[-1]
        k_end = int(np.searchsorted(t, last.t0_s + last.duration_s, side="left"))
        person_xy[k_end:] = self.person_xy
        heading[k_end:] = self.person_heading
        heading = np.angle(np.exp(1j * heading))
        starts = np.array([s[1] for s in self.segments])
        goal_index = np.searchsorted(starts, t, side="right") - 1
        ends = list(starts[1:]) + [self.t]
        segments = [
            GoalSegment(label, float(t0), float(t1), float(t_move) if not np.isnan(t_move) else float(t0))
            for (label, t0, t_move), t1 in zip(self.segments, ends, strict=True)
        ]
        return SceneTruth(
            seed=int(seed),
            rate_hz=float(rate_hz),
            arena_radius_m=float(self.arena.radius_m),
            wall_thickness_m=float(self.arena.wall_thickness_m),
            boxes=[BoxSpec(i, c, float(s)) for i, (c, s) in enumerate(zip(self.colors, self.side, strict=True))],
            t_s=t,
            box_xy_m=box_xy,
            box_angle_rad=box_ang,
            person_xy_m=person_xy,
            person_heading_rad=heading,
            person_target_box=target,
            pushing=pushing,
            goal_index=goal_index.astype(int),
            goal_segments=segments,
            pushes=list(self.pushes),
        )


# --- public API --------------------------------------------------------------------------------


def simulate_scene(
    *,
    seed: int,
    goals: int = 9,
    rate_hz: float = 10.0,
    boxes_per_color: int | tuple[int, int, int] = 4,
    arena_radius_m: float = 1.5,
    params: SimParams | None = None,
    on_goal: Callable[[], object] | None = None,
) -> SceneTruth:
    """Simulate one scene of `goals` consecutive goals; same arguments, same truth.

    Returns per-frame arrays at `rate_hz` (frame k at t = k / rate_hz, T frames) and the goal
    segments and pushes; `video` is None. Raises ConfigError on arguments out of range.
    `on_goal`, when given, is called after each goal is simulated (a progress display).
    """
    check_scene_args(goals=goals, rate_hz=rate_hz, arena_radius_m=arena_radius_m)
    counts = box_counts(boxes_per_color)
    p = params if params is not None else SimParams()
    rng = np.random.default_rng(seed)
    builder = _SceneBuilder(rng, p, Arena(float(arena_radius_m)), counts)
    builder.idle(rng.uniform(*p.start_pause_s))
    label = LABELS[int(rng.integers(len(LABELS)))]
    for g in range(goals):
        if g:
            others = [lb for lb in LABELS if lb != label]
            label = others[int(rng.integers(len(others)))]
        builder.run_goal(label)
        if on_goal is not None:
            on_goal()
    return builder.sample(seed, float(rate_hz))


def trial_seed(seed: int, trial: int) -> int:
    """Seed of trial `trial` in a dataset seeded `seed`: seed * 1000 + trial."""
    return int(seed) * 1000 + int(trial)


def position_trials(
    *,
    trials: int = 9,
    seed: int = 0,
    goals: int = 9,
    rate_hz: float = 10.0,
    boxes_per_color: int | tuple[int, int, int] = 4,
    arena_radius_m: float = 1.5,
    params: SimParams | None = None,
) -> list[SceneTruth]:
    """`trials` in-memory scenes (no rendering); trial i uses seed `trial_seed(seed, i)`."""
    if not isinstance(trials, int | np.integer) or trials < 1:
        raise ConfigError(f"trials must be an integer >= 1, got {trials!r}")
    return [
        simulate_scene(
            seed=trial_seed(seed, i),
            goals=goals,
            rate_hz=rate_hz,
            boxes_per_color=boxes_per_color,
            arena_radius_m=arena_radius_m,
            params=params,
        )
        for i in range(trials)
    ]
