"""A third simulated person, "the improviser", who pushes boxes by habit rather than by plan.

How this person works, per scene: habits are drawn once (from `ImproviserParams`) and then kept,
so two scenes look like two different people. For each goal the person invents the layout on the
spot and then works through the boxes one at a time:

- to-line: a line at any angle and place (off centre, shifted along itself), sometimes laid through
  where many boxes already stand; spacing from touching to about a box side; boxes ordered along
  the line by where they are, or in colour blocks.
- to-groups: one cluster per colour, a compact blob, a short row or an arc, placed near the colour's
  centroid, around one of its boxes (that "anchor" box is left where it is), or at spots spread
  around the arena (sometimes near the wall); each box takes the nearest free place of its cluster.
- to-wall: boxes already against the wall are left alone; the others go along their own outward
  radial (roughly), sideways along a tangent-ish curve, or to the nearest free spot of the wall.

The work order is a habit too (nearest box first, colour by colour, farthest first, or random).
A move is one continuous push or 2-4 strokes with the hands released and the person stepping back
and re-positioning in between; a push may pause with the hands kept on; short moves are sometimes
pulls (the person on the far side, walking backwards); sometimes the box overshoots and is pushed
back, or is left short/off its place and fixed later in the same goal. When a box's way or place is
blocked, the person (by habit) either moves the blocker aside or takes another place for the box.
Boxes turn a little while pushed, squaring up to the layout's orientation.

How this differs from a planner that matches boxes to slots and pushes each box in one continuous
straight move: there is no global box-to-slot matching (places are taken greedily in the person's
work order, or the layout is built around boxes already there), layouts are not centred or evenly
spread over a chord, and a box's motion is broken into strokes, pauses, pulls, overshoots and
later fixes, along curved paths, with the person's own speed, idling and order habits.

The scene is built as a sequence of activities (idle, walk, push stroke) sampled directly into
frames at `rate_hz`; box paths are checked for clearance against the other (standing) boxes and
the floor edge every 2 mm of travel, so no two boxes ever overlap and every corner stays inside
the floor. A goal that cannot be completed raises `PlanningError` (callers redraw with another
seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from pipeline.errors import ConfigError
from pipeline.records import COLORS
from recordings.block_scene import (
    GROUP_APART_SIDE,
    WALL_TOL_M,
    SceneBuilder,
    arc_table,
    clip_disc,
    draw_start_layout,
    goal_reached,
    is_number,
    quadratic_bezier,
    run_goals,
    simulate_built_scene,
    smoothstep,
    unit,
    wrap_angle,
)
from recordings.simulator import PlanningError
from recordings.truth import GoalSegment, SceneTruth, TruePush
from recordings.world import corner_radius, equivalent_angle, square_gap, wall_slot_xy

# --- geometry constants of the simulation ---------------------------------------------------------

CLEARANCE_M = 0.002  # smallest gap kept between a moving box and any other box
FLOOR_MARGIN_M = 0.0015  # a moving box's corners stay this far inside the floor edge
CHECK_STEP_M = 0.002  # path clearance is checked every this much travel
SLOT_GAP_MIN_M = 0.004  # smallest gap between neighbouring places of a layout
PERSON_REACH_R = 0.97  # the person's centre stays within this fraction of the floor radius
SQRT2 = math.sqrt(2.0)

ORDER_MODES = ("nearest", "color", "farthest", "random")
GROUP_SITE_MODES = ("centroid", "anchor", "spread")
CLUSTER_SHAPES = ("blob", "row", "arc")
WALL_MODES = ("radial", "tangent", "nearest")


@dataclass(frozen=True, slots=True)
class ImproviserParams:
    """Habit ranges of the improviser. A pair (lo, hi) is a range drawn uniformly: once per scene for
    the person's habits (speeds, idling, the `_prob` pairs, which give the scene's probability of a
    per-move or per-goal event, gaps in lines and groups), per event for the durations and sizes of
    single actions (grab, hold, regrip, overshoot, misplacement, wall margin and tangent, line offset,
    cluster spread, the pause after a goal); the mode tuples list the habits a scene may pick one of."""

    box_side_r: tuple[float, float] = (0.10, 0.16)  # nominal box side, arena radii (capped so a line fits)
    box_side_spread_frac: float = 0.03  # each box's side within +- this fraction of the nominal side
    start_gap_m: float = 0.02  # smallest gap between boxes in the start layout
    start_stand_s: tuple[float, float] = (1.0, 3.0)
    goal_pause_s: tuple[float, float] = (0.5, 3.0)  # pause after a finished layout
    idle_max_s: tuple[float, float] = (0.0, 3.0)  # per scene: longest idle pause between moves
    walk_speed_mps: tuple[float, float] = (0.5, 1.2)
    walk_accel_mps2: tuple[float, float] = (0.8, 2.0)
    push_speed_mps: tuple[float, float] = (0.1, 0.5)
    push_accel_mps2: tuple[float, float] = (0.2, 1.0)
    push_speed_jitter_frac: float = 0.2  # each stroke's speed within +- this of the scene's
    standoff_m: tuple[float, float] = (0.15, 0.3)  # person's centre behind the box's near face
    grab_s: tuple[float, float] = (0.1, 0.4)  # hands on the box before it starts moving
    hold_prob: tuple[float, float] = (0.0, 0.25)  # per stroke: a pause with the hands kept on
    hold_s: tuple[float, float] = (0.3, 2.0)
    stroke_prob: tuple[float, float] = (0.0, 0.6)  # per move: split into several strokes
    strokes_n: tuple[int, int] = (2, 4)
    stroke_min_m: float = 0.06  # a move splits into at most its length / this many strokes
    regrip_back_m: tuple[float, float] = (0.08, 0.25)  # step back between strokes
    regrip_pause_s: tuple[float, float] = (0.1, 0.8)
    pull_prob: tuple[float, float] = (0.0, 0.2)  # per move: a short pull instead of a push
    pull_max_m: float = 0.6  # longest pull
    overshoot_prob: tuple[float, float] = (0.0, 0.15)
    overshoot_side: tuple[float, float] = (0.3, 0.8)
    misplace_prob: tuple[float, float] = (0.0, 0.08)  # per box and goal: left off its place, fixed later
    misplace_side: tuple[float, float] = (0.5, 1.2)
    walk_turn_radps: float = 5.0  # how fast the person turns while walking
    push_turn_radps: float = 1.5  # how fast the person swings round a box on a bending path
    angle_residual_rad: float = 0.04  # box angle left off the layout's orientation (sd)
    angle_drift_rad: float = 0.1  # box turn while moved aside (sd)
    line_offset_r: tuple[float, float] = (0.0, 0.5)  # line's distance from the centre
    line_gap_side: tuple[float, float] = (0.03, 1.0)  # per scene: gap between neighbours on a line
    line_through_prob: tuple[float, float] = (0.0, 0.7)  # per goal: line laid through the densest boxes
    line_sorted_prob: tuple[float, float] = (0.0, 1.0)  # per goal: line in colour blocks
    group_gap_side: tuple[float, float] = (0.03, 0.8)  # per scene: gap between a cluster's boxes
    group_apart_side: tuple[float, float] = (1.6, 2.5)  # per scene: gap between clusters
    group_spread_r: tuple[float, float] = (0.3, 0.8)  # "spread" clusters' distance from the centre
    wall_margin_m: tuple[float, float] = (0.002, 0.015)  # per box: how far from the wall it ends
    wall_tangent_rad: tuple[float, float] = (0.15, 0.5)  # "tangent" habit: bearing change
    wall_radial_sd_rad: float = 0.05  # "radial" habit: aim scatter
    park_prob: tuple[float, float] = (0.0, 1.0)  # per block: move the blocker aside (else take another place)
    order_modes: tuple[str, ...] = ORDER_MODES
    group_site_modes: tuple[str, ...] = GROUP_SITE_MODES
    cluster_shapes: tuple[str, ...] = CLUSTER_SHAPES
    wall_modes: tuple[str, ...] = WALL_MODES
    max_moves_per_box: int = 8  # a goal needing more moves than this per box is given up

    def __post_init__(self) -> None:
        modes = {
            "order_modes": ORDER_MODES,
            "group_site_modes": GROUP_SITE_MODES,
            "cluster_shapes": CLUSTER_SHAPES,
            "wall_modes": WALL_MODES,
        }
        for f in fields(self):
            name, value = f.name, getattr(self, f.name)
            if name in modes:
                known = modes[name]
                if not isinstance(value, tuple) or not value or any(v not in known for v in value):
                    raise ConfigError(f"ImproviserParams.{name} must be a non-empty tuple of {known}, got {value!r}")
            elif isinstance(value, tuple):
                ok = len(value) == 2 and all(is_number(v) and math.isfinite(v) for v in value)
                if not ok or not 0.0 <= value[0] <= value[1]:
                    raise ConfigError(f"ImproviserParams.{name} must be a pair 0 <= lo <= hi, got {value!r}")
                if name.endswith("_prob") and value[1] > 1.0:
                    raise ConfigError(f"ImproviserParams.{name} is a probability range within [0, 1], got {value!r}")
            elif not (is_number(value) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"ImproviserParams.{name} must be a finite number >= 0, got {value!r}")
        positive = ("walk_speed_mps", "walk_accel_mps2", "push_speed_mps", "push_accel_mps2", "box_side_r")
        for name in positive:
            if getattr(self, name)[0] <= 0:
                raise ConfigError(f"ImproviserParams.{name} must be > 0, got {getattr(self, name)!r}")
        if not (0.03 <= self.box_side_r[0] and self.box_side_r[1] <= 0.2):
            raise ConfigError(f"ImproviserParams.box_side_r must lie within [0.03, 0.2], got {self.box_side_r!r}")
        if self.box_side_spread_frac > 0.1:
            raise ConfigError(f"ImproviserParams.box_side_spread_frac must be <= 0.1, got {self.box_side_spread_frac}")
        lo, hi = self.strokes_n
        if not (isinstance(lo, int) and isinstance(hi, int) and 2 <= lo <= hi <= 8):
            raise ConfigError(f"ImproviserParams.strokes_n must be integers 2 <= lo <= hi <= 8, got {self.strokes_n!r}")
        if self.line_offset_r[1] > 0.8 or self.group_spread_r[1] > 0.9:
            raise ConfigError("ImproviserParams.line_offset_r must be <= 0.8 and group_spread_r <= 0.9 arena radii")
        if self.push_speed_jitter_frac >= 1.0:
            raise ConfigError(f"ImproviserParams.push_speed_jitter_frac must be < 1, got {self.push_speed_jitter_frac}")
        if not isinstance(self.max_moves_per_box, int) or self.max_moves_per_box < 2:
            raise ConfigError(
                f"ImproviserParams.max_moves_per_box must be an integer >= 2, got {self.max_moves_per_box!r}"
            )
        for name in ("stroke_min_m", "walk_turn_radps", "push_turn_radps"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"ImproviserParams.{name} must be > 0, got {getattr(self, name)}")


# --- small helpers -------------------------------------------------------------------------------


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


class _Path:
    """A box's path: quadratic Bezier p0 -> p1 (control c), its angle turning a0 -> a1 smoothly."""

    def __init__(self, p0: np.ndarray, c: np.ndarray, p1: np.ndarray, a0: float, a1: float):
        self.pts = quadratic_bezier(p0, c, p1, 0.005)
        self.pts[0], self.pts[-1] = p0, p1
        self.cum = arc_table(self.pts)
        self.length = float(self.cum[-1])
        self.a0, self.a1 = float(a0), float(a1)
        self.p1 = np.array(p1, dtype=float)

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre (M,2), angle (M,) and direction of travel (M,) at arc lengths s."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        xy = np.stack([np.interp(s, self.cum, self.pts[:, 0]), np.interp(s, self.cum, self.pts[:, 1])], -1)
        frac = s / self.length if self.length > 0 else np.ones_like(s)
        ang = self.a0 + (self.a1 - self.a0) * smoothstep(frac)
        i = np.clip(np.searchsorted(self.cum, s), 1, len(self.pts) - 1)
        d = self.pts[i] - self.pts[i - 1]
        return xy, ang, np.arctan2(d[:, 1], d[:, 0])


@dataclass(frozen=True, slots=True)
class _Habits:
    """One scene's habits, drawn from ImproviserParams."""

    order_mode: str
    group_site_mode: str
    shape_weights: np.ndarray
    wall_mode: str
    wall_tangent_sign: float
    idle_max_s: float
    walk_speed_mps: float
    walk_accel_mps2: float
    push_speed_mps: float
    push_accel_mps2: float
    standoff_m: float
    hold_prob: float
    stroke_prob: float
    pull_prob: float
    overshoot_prob: float
    misplace_prob: float
    line_gap_side: float
    line_through_prob: float
    line_sorted_prob: float
    group_gap_side: float
    group_apart_side: float
    park_prob: float


class _Builder(SceneBuilder):
    def __init__(self, rng: np.random.Generator, p: ImproviserParams, rate_hz: float, radius_m: float, counts):
        self.rng, self.p, self.rate, self.R = rng, p, float(rate_hz), float(radius_m)
        self.colors = [c for c, k in zip(COLORS, counts, strict=True) for _ in range(k)]
        self.col = np.array([COLORS.index(c) for c in self.colors])
        self.n = len(self.colors)
        self.hab = self._draw_habits()
        self.side = self._draw_sides()
        self.h = 0.5 * self.side
        self.xy, self.ang = draw_start_layout(rng, self.side, self.R, p.start_gap_m, self._reached)
        self.pxy = clip_disc(rng.uniform(-0.7, 0.7, 2) * self.R, 0.7 * self.R)
        self.phead = float(rng.uniform(-np.pi, np.pi))
        self.blocks: list[tuple[np.ndarray, ...]] = []
        self.k = 0  # frames emitted so far
        self.pushes: list[TruePush] = []

    # --- habits and the start ----------------------------------------------------------------

    def _draw_habits(self) -> _Habits:
        p, rng = self.p, self.rng
        shapes = np.array([1.0 if s in p.cluster_shapes else 0.0 for s in CLUSTER_SHAPES])
        shapes = shapes * rng.uniform(0.2, 1.0, len(CLUSTER_SHAPES))
        return _Habits(
            order_mode=str(rng.choice(p.order_modes)),
            group_site_mode=str(rng.choice(p.group_site_modes)),
            shape_weights=shapes / shapes.sum(),
            wall_mode=str(rng.choice(p.wall_modes)),
            wall_tangent_sign=float(rng.choice([-1.0, 1.0])),
            idle_max_s=self._u(p.idle_max_s),
            walk_speed_mps=self._u(p.walk_speed_mps),
            walk_accel_mps2=self._u(p.walk_accel_mps2),
            push_speed_mps=self._u(p.push_speed_mps),
            push_accel_mps2=self._u(p.push_accel_mps2),
            standoff_m=self._u(p.standoff_m),
            hold_prob=self._u(p.hold_prob),
            stroke_prob=self._u(p.stroke_prob),
            pull_prob=self._u(p.pull_prob),
            overshoot_prob=self._u(p.overshoot_prob),
            misplace_prob=self._u(p.misplace_prob),
            line_gap_side=self._u(p.line_gap_side),
            line_through_prob=self._u(p.line_through_prob),
            line_sorted_prob=self._u(p.line_sorted_prob),
            group_gap_side=self._u(p.group_gap_side),
            group_apart_side=self._u(p.group_apart_side),
            park_prob=self._u(p.park_prob),
        )

    def _draw_sides(self) -> np.ndarray:
        nominal = self._u(self.p.box_side_r) * self.R
        cap = 1.9 * self.R / (1.05 * self.n + 1.0)  # all boxes fit, nearly touching, on a diameter
        nominal = min(nominal, cap)
        spread = self.p.box_side_spread_frac
        return nominal * (1.0 + self.rng.uniform(-spread, spread, self.n))

    # --- frames --------------------------------------------------------------------------------

    def _idle(self, duration_s: float, target: int = -1, *, allow_empty: bool = False) -> None:
        if allow_empty and duration_s * self.rate < 0.5:
            return
        m = self._nframes(duration_s)
        self._emit(np.repeat(self.pxy[None], m, 0), np.full(m, self.phead), target, False)

    def _profile(self, length_m: float, v_mps: float, a_mps2: float) -> np.ndarray:
        """Distance travelled at each frame of a trapezoid-speed move; the last equals length_m."""
        t_acc = v_mps / a_mps2
        d_acc = 0.5 * a_mps2 * t_acc**2
        if 2 * d_acc >= length_m:
            t_acc = math.sqrt(length_m / a_mps2)
            v_mps, d_acc, flat = a_mps2 * t_acc, 0.5 * length_m, 0.0
        else:
            flat = (length_m - 2 * d_acc) / v_mps
        total = 2 * t_acc + flat
        m = max(1, math.ceil(total * self.rate))
        tau = total * np.arange(1, m + 1) / m
        s = np.where(
            tau < t_acc,
            0.5 * a_mps2 * tau**2,
            np.where(tau < t_acc + flat, d_acc + v_mps * (tau - t_acc), length_m - 0.5 * a_mps2 * (total - tau) ** 2),
        )
        s = np.clip(s, 0.0, length_m)
        s[-1] = length_m
        return s

    def _walk(self, dest: np.ndarray, face_rad: float, target: int, *, around: int | None = None,
              backwards: bool = False) -> None:
        """Walk to `dest`, ending facing `face_rad`; around a box if the straight way crosses it."""
        p0 = self.pxy.copy()
        dest = np.asarray(dest, dtype=float)
        d = dest - p0
        length = float(np.linalg.norm(d))
        if length < 0.03:
            m = self._nframes(0.3 + 0.5 * abs(float(wrap_angle(face_rad - self.phead))) / np.pi)
            w = smoothstep(np.arange(1, m + 1) / m)
            xy = p0 + w[:, None] * d
            head = self.phead + w * wrap_angle(face_rad - self.phead)
            self._emit(xy, head, target, False)
            return
        mid = 0.5 * (p0 + dest)
        nrm = np.array([-d[1], d[0]]) / length
        ctrl = mid + nrm * self.rng.normal(0.0, 0.12) * length
        if around is not None:
            c = self.xy[around]
            t = np.clip(np.dot(c - p0, d) / length**2, 0.0, 1.0)
            clear = self.h[around] * SQRT2 + 0.25
            if np.linalg.norm(p0 + t * d - c) < clear:
                sign = 1.0 if np.dot(mid - c, nrm) >= 0 else -1.0
                ctrl = c + sign * nrm * 2.0 * clear
        pts = quadratic_bezier(p0, ctrl, dest, 0.01)
        cum = arc_table(pts)
        s = self._profile(float(cum[-1]), self.hab.walk_speed_mps, self.hab.walk_accel_mps2)
        xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], -1)
        xy = clip_disc(xy, PERSON_REACH_R * self.R)
        xy[-1] = dest
        if backwards:
            head = np.full(len(s), face_rad)
        else:
            i = np.clip(np.searchsorted(cum, s), 1, len(pts) - 1)
            tang = pts[i] - pts[i - 1]
            travel = np.arctan2(tang[:, 1], tang[:, 0])
            u = np.arange(1, len(s) + 1) / len(s)
            want = travel + smoothstep((u - 0.7) / 0.3) * wrap_angle(face_rad - travel)
            head = np.empty(len(s))
            step, h = self.p.walk_turn_radps / self.rate, self.phead
            for i in range(len(s)):
                h += float(np.clip(wrap_angle(want[i] - h), -step, step))
                head[i] = h
        self._emit(xy, head, target, False)

    # --- moving one box ------------------------------------------------------------------------

    def _stance(self, b: int, xy: np.ndarray, tangent: np.ndarray, pull: bool) -> np.ndarray:
        u = np.stack([np.cos(tangent), np.sin(tangent)], -1)
        off = (self.h[b] + self.hab.standoff_m) * u
        return clip_disc(xy + off if pull else xy - off, PERSON_REACH_R * self.R)

    def _clear(self, b: int, path: _Path) -> bool:
        """Whether box b can travel `path` with the other boxes where they are now (a coarse pass
        first, so that most blocked paths are refused cheaply)."""
        return self._clear_at(b, path, 5 * CHECK_STEP_M) and self._clear_at(b, path, CHECK_STEP_M)

    def _clear_at(self, b: int, path: _Path, step_m: float) -> bool:
        m = max(2, math.ceil(path.length / step_m) + 1)
        s = np.linspace(0.0, path.length, m)[::-1]  # end first: a blocked place fails fast
        xy, ang, _ = path.at(s)
        edge = self.R - FLOOR_MARGIN_M
        near = np.linalg.norm(xy, axis=1) + self.h[b] * SQRT2 > edge
        if near.any() and corner_radius(xy[near], ang[near], self.side[b]).max() > edge:
            return False
        others = np.flatnonzero(np.arange(self.n) != b)
        oxy = self.xy[others]
        reach = (self.h[b] + self.h[others]) * SQRT2 + CLEARANCE_M
        dist = np.linalg.norm(xy[:, None, :] - oxy[None], axis=-1)
        i, j = np.nonzero(dist < reach[None])
        if len(i) == 0:
            return True
        o = others[j]
        gap = square_gap(xy[i], ang[i], self.side[b], self.xy[o], self.ang[o], self.side[o])
        return bool(gap.min() >= CLEARANCE_M)

    def _blockers(self, b: int, goal_xy: np.ndarray, goal_ang: float) -> list[int]:
        """Boxes in the way of a straight push of b to its place, those on the place first."""
        a1 = float(equivalent_angle(self.ang[b], goal_ang))
        path = _Path(self.xy[b], 0.5 * (self.xy[b] + goal_xy), goal_xy, self.ang[b], a1)
        m = max(2, math.ceil(path.length / 0.005) + 1)
        xy, ang, _ = path.at(np.linspace(0.0, path.length, m)[::-1])
        others = np.flatnonzero(np.arange(self.n) != b)
        gap = square_gap(xy[:, None], ang[:, None], self.side[b], self.xy[others][None], self.ang[others][None],
                         self.side[others][None])  # (m, N-1)
        hit = gap < CLEARANCE_M + 0.01
        first = np.where(hit.any(axis=0), hit.argmax(axis=0), m)
        order = np.argsort(first, kind="stable")
        return [int(others[j]) for j in order if first[j] < m]

    def _find_path(self, b: int, goal_xy: np.ndarray, goal_ang: float, *, exact_angle: bool = False,
                   prefer_ctrl: np.ndarray | None = None) -> _Path | None:
        p0 = self.xy[b]
        d = goal_xy - p0
        length = float(np.linalg.norm(d))
        if length < 1e-6:
            return None
        a1 = float(equivalent_angle(self.ang[b], goal_ang))
        if not exact_angle:  # squared up roughly, if that leaves the place clear
            rough = a1 + self.rng.normal(0.0, self.p.angle_residual_rad)
            if self._clear(b, _Path(goal_xy, goal_xy, goal_xy, rough, rough)):
                a1 = rough
        if not self._clear(b, _Path(goal_xy, goal_xy, goal_xy, a1, a1)):
            return None
        mid = 0.5 * (p0 + goal_xy)
        nrm = np.array([-d[1], d[0]]) / length
        ctrls = [] if prefer_ctrl is None else [prefer_ctrl]
        bend = self.rng.normal(0.0, 0.08) * length  # a slightly curved push, the person's way
        ctrls += [mid + bend * nrm, mid]
        # slide in along one of the place's own axes (the way into a row or a gap), facing ones first
        axes = [unit(a1 + q * np.pi / 2) for q in range(4)]
        axes.sort(key=lambda u: -float(u @ (p0 - goal_xy)))
        reach = max(0.5 * length, 2.0 * float(self.side[b]))
        ctrls += [goal_xy + reach * u for u in axes[:3]]
        ctrls += [mid + f * length * nrm for f in (0.35, -0.35, 0.7, -0.7, 1.1, -1.1)]
        for c in ctrls:
            path = _Path(p0, clip_disc(c, 0.9 * self.R), goal_xy, self.ang[b], a1)
            if self._clear(b, path):
                return path
        return None

    def _pull_ok(self, b: int, path: _Path) -> bool:
        xy, _, tan = path.at(np.linspace(0.0, path.length, 12))
        u = np.stack([np.cos(tan), np.sin(tan)], -1)
        person = xy + (self.h[b] + self.hab.standoff_m) * u
        return bool(np.linalg.norm(person, axis=1).max() < 0.92 * self.R)

    def _execute(self, b: int, path: _Path, *, allow_strokes: bool = True) -> None:
        """Walk to box b and move it along `path`: one push, several strokes, or a pull."""
        p, hab, rng = self.p, self.hab, self.rng
        length = path.length
        pull = length <= p.pull_max_m and rng.random() < hab.pull_prob and self._pull_ok(b, path)
        k = 1
        if not pull and allow_strokes and rng.random() < hab.stroke_prob:
            k = min(int(rng.integers(p.strokes_n[0], p.strokes_n[1] + 1)), int(length / p.stroke_min_m))
            k = max(k, 1)
        if k > 1:
            w = rng.dirichlet(np.full(k, 4.0))
            bounds = np.concatenate([[0.0], np.cumsum(w)]) * length
            bounds[-1] = length
        else:
            bounds = np.array([0.0, length])
        for i in range(k):
            xy0, _, tan0 = path.at(np.array([bounds[i]]))
            stance = self._stance(b, xy0, tan0, pull)[0]
            face = float(tan0[0] + (np.pi if pull else 0.0))
            if i == 0:
                self._walk(stance, face, b, around=b)
            else:
                back = clip_disc(self.pxy - unit(self.phead) * self._u(p.regrip_back_m), PERSON_REACH_R * self.R)
                self._walk(back, self.phead, b, backwards=True)
                self._idle(self._u(p.regrip_pause_s), b)
                self._walk(stance, face, b)
            self._stroke(b, path, bounds[i], bounds[i + 1], pull)

    def _stroke(self, b: int, path: _Path, s0: float, s1: float, pull: bool) -> None:
        p, hab, rng = self.p, self.hab, self.rng
        facing = float(path.at(np.array([s0]))[2][0])  # the way the box goes; the person stands behind (ahead)
        face = facing + (np.pi if pull else 0.0)
        m = self._nframes(self._u(p.grab_s))
        turn = self.phead + smoothstep(np.arange(1, m + 1) / m) * wrap_angle(face - self.phead)
        self._emit(np.repeat(self.pxy[None], m, 0), turn, b, True)
        k_start = self.k - 1
        start = tuple(float(v) for v in self.xy[b])
        pieces = [(s0, s1)]
        hold = rng.random() < hab.hold_prob and s1 - s0 > 0.05
        if hold:
            sh = s0 + rng.uniform(0.3, 0.7) * (s1 - s0)
            pieces = [(s0, sh), (sh, s1)]
        jitter = p.push_speed_jitter_frac
        v = hab.push_speed_mps * rng.uniform(1.0 - jitter, 1.0 + jitter)
        for n_piece, (a, z) in enumerate(pieces):
            if n_piece:
                m = self._nframes(self._u(p.hold_s))
                self._emit(np.repeat(self.pxy[None], m, 0), np.full(m, self.phead), b, True)
            s = a + self._profile(z - a, v, hab.push_accel_mps2)
            s[-1] = z
            xy, ang, tan = path.at(s)
            if z >= path.length:
                xy[-1], ang[-1] = path.p1, path.a1
            # the person walks round the box only so fast where the path bends
            step = p.push_turn_radps / self.rate
            for i in range(len(tan)):
                facing += float(np.clip(wrap_angle(tan[i] - facing), -step, step))
                tan[i] = facing
            person = self._stance(b, xy, tan, pull)
            head = tan + (np.pi if pull else 0.0)
            self._emit(person, head, b, True, box=b, bxy=xy, bang=ang)
        self.pushes.append(TruePush(b, k_start / self.rate, (self.k - 1) / self.rate, start,
                                    tuple(float(v) for v in self.xy[b])))

    def _pause_between(self) -> None:
        self._idle(self.rng.uniform(0.2, 1.0) * self.hab.idle_max_s, allow_empty=True)

    # --- layouts ---------------------------------------------------------------------------------

    def _rank(self, boxes: list[int], perm: np.ndarray, color_order: np.ndarray) -> list[int]:
        ids = np.array(boxes, dtype=int)
        d = np.linalg.norm(self.xy[ids] - self.pxy, axis=1)
        mode = self.hab.order_mode
        if mode == "nearest":
            key = np.argsort(d, kind="stable")
        elif mode == "farthest":
            key = np.argsort(-d, kind="stable")
        elif mode == "color":
            key = np.lexsort((d, color_order[self.col[ids]]))
        else:
            key = np.argsort(perm[ids], kind="stable")
        return [int(v) for v in ids[key]]

    def _line_targets(self) -> tuple[np.ndarray, np.ndarray]:
        rng, hab, R = self.rng, self.hab, self.R
        n, side = self.n, self.side
        h_max = float(self.h.max())
        gap = max(SLOT_GAP_MIN_M, hab.line_gap_side * float(side.mean()) * rng.uniform(0.8, 1.2))
        sorted_colors = rng.random() < hab.line_sorted_prob
        through = rng.random() < hab.line_through_prob
        color_rank = rng.permutation(len(COLORS))
        edge = R - 2 * SLOT_GAP_MIN_M
        # the widest gap at which the boxes still fit on a diameter, with some room to spare
        longest = 2.0 * (math.sqrt(edge**2 - h_max**2) - h_max) - float(side.sum()) + h_max
        gap_fit = max(SLOT_GAP_MIN_M, 0.75 * longest / max(n - 1, 1))
        gap = min(gap, rng.uniform(0.7, 1.0) * gap_fit)
        for attempt in range(80):
            if attempt and attempt % 20 == 0:
                gap = max(SLOT_GAP_MIN_M, 0.6 * gap)
            if through and attempt < 40:
                dist = np.linalg.norm(self.xy[:, None] - self.xy[None], axis=-1)
                counts = (dist < 0.35 * R).sum(axis=1) + rng.uniform(0, 0.5, n)
                nb = self.xy[dist[int(np.argmax(counts))] < 0.35 * R]
                centre = nb.mean(axis=0) * (0.85 ** (attempt % 20))
                if len(nb) >= 2:
                    _, _, vt = np.linalg.svd(nb - nb.mean(axis=0), full_matrices=False)
                    theta = math.atan2(vt[0, 1], vt[0, 0]) + rng.normal(0.0, 0.2)
                else:
                    theta = rng.uniform(0.0, np.pi)
                u, nrm = unit(theta), unit(theta + np.pi / 2)
                tc, off = float(centre @ u), float(centre @ nrm)
            else:
                theta = rng.uniform(0.0, np.pi)
                u, nrm = unit(theta), unit(theta + np.pi / 2)
                off = self._u(self.p.line_offset_r) * R * rng.choice([-1.0, 1.0]) * (0.8 ** (attempt // 5))
                tc = None
            proj = self.xy @ u
            order = np.lexsort((proj, color_rank[self.col])) if sorted_colors else np.argsort(proj)
            pitch = 0.5 * (side[order][:-1] + side[order][1:]) + gap
            t = np.concatenate([[0.0], np.cumsum(pitch)])
            t -= 0.5 * t[-1]
            if tc is None:
                inner = edge**2 - (abs(off) + h_max) ** 2
                if inner <= 0:
                    continue
                room = math.sqrt(inner) - h_max - t[-1]
                if room < 0:
                    continue
                tc = rng.uniform(-room, room)
            xy = np.zeros((n, 2))
            xy[order] = (t + tc)[:, None] * u + off * nrm
            ang = np.full(n, theta)
            if corner_radius(xy, ang, side).max() <= edge:
                return xy, ang
        raise PlanningError("no line fits the arena")

    def _shape(self, shape: str, m: int, pitch: float, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Local places (m,2) and angles (m,) of one cluster, centred on the origin."""
        if shape == "row" or m == 1:
            offs = np.stack([(np.arange(m) - 0.5 * (m - 1)) * pitch, np.zeros(m)], -1)
            return offs, np.zeros(m)
        if shape == "arc":
            rho = pitch * self.rng.uniform(1.5, 3.0) * max(1.0, m / 3.0)
            step = 2.0 * math.asin(min(1.0, pitch / (2.0 * (rho - 0.5 * s))))
            beta = (np.arange(m) - 0.5 * (m - 1)) * step
            offs = np.stack([rho * np.sin(beta), rho * np.cos(beta) - rho], -1)
            offs -= offs.mean(axis=0)
            ang = -beta
            i, j = np.triu_indices(m, 1)
            if square_gap(offs[i], ang[i], s, offs[j], ang[j], s).min() >= SLOT_GAP_MIN_M:
                return offs, ang
            return self._shape("row", m, pitch, s)
        cols = int(math.ceil(math.sqrt(m)))
        rows = int(math.ceil(m / cols))
        stagger = self.rng.random() < 0.5
        out = []
        for r in range(rows):
            count = cols if r < rows - 1 else m - cols * (rows - 1)
            shift = 0.5 * pitch if stagger and r % 2 else 0.0
            for j in range(count):
                out.append(((j - 0.5 * (count - 1)) * pitch + shift, r * pitch))
        offs = np.asarray(out, dtype=float)
        return offs - offs.mean(axis=0), np.zeros(m)

    def _group_targets(self) -> tuple[np.ndarray, np.ndarray, set[int]]:
        rng, hab, R = self.rng, self.hab, self.R
        s_mean, s_max = float(self.side.mean()), float(self.side.max())
        present = [c for c in range(len(COLORS)) if np.any(self.col == c)]
        gap = max(SLOT_GAP_MIN_M, hab.group_gap_side * s_mean * rng.uniform(0.8, 1.2))
        apart = max(hab.group_apart_side * s_max, GROUP_APART_SIDE * s_mean - s_max + SLOT_GAP_MIN_M)
        edge = R - 2 * SLOT_GAP_MIN_M
        for attempt in range(120):
            mode = hab.group_site_mode if attempt < 60 else "spread"
            if attempt and attempt % 30 == 0:
                gap = max(SLOT_GAP_MIN_M, 0.6 * gap)
            weights = hab.shape_weights if attempt < 90 else np.array([1.0, 0.0, 0.0])
            xy, ang = np.zeros((self.n, 2)), np.zeros(self.n)
            anchors: set[int] = set()
            sites = None
            if mode == "spread":
                phi0 = rng.uniform(0.0, 2 * np.pi)
                rho = self._u(self.p.group_spread_r) * R
                k = len(present)
                bearings = phi0 + 2 * np.pi * np.arange(k) / k + rng.uniform(-0.3, 0.3, k)
                spots = rho * np.stack([np.cos(bearings), np.sin(bearings)], -1)
                cents = np.array([self.xy[self.col == c].mean(axis=0) for c in present])
                best, sites = np.inf, None
                for perm in ([0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]):
                    perm = [q for q in perm if q < len(present)]
                    if len(perm) != len(present):
                        continue
                    cost = np.linalg.norm(spots[perm] - cents, axis=1).sum()
                    if cost < best:
                        best, sites = cost, spots[perm]
            ok = True
            for ci, c in enumerate(present):
                members = np.flatnonzero(self.col == c)
                m = len(members)
                s_c = float(self.side[members].max())
                shape = str(rng.choice(CLUSTER_SHAPES, p=weights))
                offs, oang = self._shape(shape, m, s_c + gap, s_c)
                cent = self.xy[members].mean(axis=0)
                anchor, cell = -1, -1
                if mode == "anchor":
                    near = np.argsort(np.linalg.norm(self.xy[members] - cent, axis=1))
                    anchor = int(members[near[min(attempt // 20, m - 1)]])
                    cell = int(rng.integers(m))
                    theta = float(self.ang[anchor] - oang[cell] + rng.integers(4) * np.pi / 2)
                    site = self.xy[anchor] - _rot(theta) @ offs[cell]
                elif mode == "centroid":
                    site = cent + rng.normal(0.0, 0.06 * R * (1 + attempt / 10), 2)
                    theta = rng.uniform(0.0, np.pi / 2)
                else:
                    site = sites[ci]
                    theta = rng.uniform(0.0, np.pi / 2)
                slot_xy = site + offs @ _rot(theta).T
                slot_ang = theta + oang
                if mode != "anchor":  # slide the cluster inwards until it fits
                    for _ in range(4):
                        excess = corner_radius(slot_xy, slot_ang, np.full(m, s_c)).max() - edge
                        r_site = float(np.linalg.norm(site))
                        if excess <= 0 or r_site < 1e-9:
                            break
                        shift = site / r_site * min(r_site, 1.1 * excess + 0.002)
                        site, slot_xy = site - shift, slot_xy - shift
                free = list(range(m))
                if anchor >= 0:
                    xy[anchor], ang[anchor] = slot_xy[cell], slot_ang[cell]
                    anchors.add(anchor)
                    free.remove(cell)
                rest = [int(b) for b in members if b != anchor]
                rest.sort(key=lambda b: float(np.linalg.norm(self.xy[b] - site)))
                for b in rest:
                    k = min(free, key=lambda q: float(np.linalg.norm(slot_xy[q] - self.xy[b])))
                    free.remove(k)
                    xy[b], ang[b] = slot_xy[k], slot_ang[k]
                if corner_radius(xy[members], ang[members], self.side[members]).max() > edge:
                    ok = False
                    break
            if not ok:
                continue
            i, j = np.triu_indices(self.n, 1)
            cross = self.col[i] != self.col[j]
            gaps = square_gap(xy[i], ang[i], self.side[i], xy[j], ang[j], self.side[j])
            if gaps[cross].min() < apart or gaps[~cross].min() < SLOT_GAP_MIN_M:
                continue
            if not goal_reached("to-groups", xy, self.side, self.colors, R, angle_rad=ang):
                continue
            return xy, ang, anchors
        raise PlanningError("no colour clusters fit the arena")

    def _wall_slot(self, b: int, phi_pref: float, obstacles: list[int], claimed: dict[int, tuple]) -> tuple | None:
        """The wall place nearest bearing phi_pref for box b that is clear of `obstacles` (boxes
        where they stand) and of places already `claimed`."""
        margin = self._u(self.p.wall_margin_m)
        steps = np.arange(0, 160)
        offs = 0.02 * ((steps + 1) // 2) * np.where(steps % 2, 1.0, -1.0)
        phi = phi_pref + offs
        cand = wall_slot_xy(phi, np.full(len(phi), self.side[b]), self.R, margin)
        oxy = [self.xy[o] for o in obstacles] + [v[0] for v in claimed.values()]
        oang = [self.ang[o] for o in obstacles] + [v[1] for v in claimed.values()]
        oside = [self.side[o] for o in obstacles] + [self.side[q] for q in claimed]
        if not oxy:
            return cand[0], float(phi[0])
        gap = square_gap(cand[:, None], phi[:, None], self.side[b], np.array(oxy)[None], np.array(oang)[None],
                         np.array(oside)[None]).min(axis=1)
        good = np.flatnonzero(gap >= max(SLOT_GAP_MIN_M, 0.05 * self.side[b]))
        if len(good) == 0:
            return None
        return cand[good[0]], float(phi[good[0]])

    def _wall_pref(self, b: int) -> float:
        phi = math.atan2(self.xy[b, 1], self.xy[b, 0])
        mode = self.hab.wall_mode
        if mode == "radial":
            return phi + self.rng.normal(0.0, self.p.wall_radial_sd_rad)
        if mode == "tangent":
            return phi + self.hab.wall_tangent_sign * self._u(self.p.wall_tangent_rad)
        return phi

    def _wall_targets(self, order: list[int]) -> tuple[np.ndarray, np.ndarray, set[int]]:
        on = set(np.flatnonzero(corner_radius(self.xy, self.ang, self.side) >= self.R - 0.5 * WALL_TOL_M).tolist())
        xy, ang = self.xy.copy(), self.ang.copy()
        claimed: dict[int, tuple] = {}
        for b in order:
            if b in on:
                continue
            slot = self._wall_slot(b, self._wall_pref(b), sorted(on), claimed)
            if slot is None:
                raise PlanningError("the wall is full")
            claimed[b] = (slot[0], slot[1])
            xy[b], ang[b] = slot
        return xy, ang, on

    # --- one goal ----------------------------------------------------------------------------------

    def goal(self, label: str) -> None:
        rng, hab, n = self.rng, self.hab, self.n
        perm = rng.permutation(n)
        color_order = rng.permutation(len(COLORS))
        if label == "to-wall":
            tgt_xy, tgt_ang, done = self._wall_targets(self._rank(list(range(n)), perm, color_order))
        elif label == "to-line":
            tgt_xy, tgt_ang = self._line_targets()
            done = set()
        else:
            tgt_xy, tgt_ang, done = self._group_targets()
        pending = [b for b in range(n) if b not in done]
        deferred: dict[int, int] = {}  # misplaced box -> the move after which it is fixed
        asleep: dict[int, int] = {}  # box moved aside -> the box it made way for (left until that one is in)
        misplaced: set[int] = set()
        swaps = 0
        moves = 0
        focus = -1  # the blocked box the person is making way for
        cap = self.p.max_moves_per_box * n + 10
        while pending:
            moves += 1
            if moves > cap:
                raise PlanningError(f"{label}: gave up after {cap} moves")
            if focus not in pending:
                focus = -1
            ranked = self._rank(pending, perm, color_order)
            ranked.sort(key=lambda b: b != focus)
            awake = [
                b for b in ranked if b == focus or (deferred.get(b, 0) <= moves and asleep.get(b, -1) not in pending)
            ]
            moved = False
            for b in awake or ranked:
                if self._place(b, label, tgt_xy, tgt_ang, pending, misplaced, deferred, moves):
                    moved = True
                    break
            if moved:
                self._pause_between()
                continue
            b = focus if focus >= 0 else (awake or ranked)[0]
            focus = b
            asleep.pop(b, None)
            blockers = self._blockers(b, tgt_xy[b], float(tgt_ang[b]))
            if swaps < n and rng.random() >= hab.park_prob:
                swaps += 1
                if self._other_place(b, label, tgt_xy, tgt_ang, pending, blockers):
                    continue
            parked = self._park_one(b, blockers, tgt_xy, tgt_ang, pending)
            if parked < 0:  # the blockers are hemmed in themselves: clear any box near the way
                near = np.linalg.norm(self.xy - 0.5 * (self.xy[b] + tgt_xy[b]), axis=1)
                rest = [int(o) for o in np.argsort(near) if o != b and o not in blockers]
                parked = self._park_one(b, rest, tgt_xy, tgt_ang, pending)
            if parked < 0:
                raise PlanningError(f"{label}: box {b} is stuck")
            asleep[parked] = b
            self._pause_between()
        if not self._reached(label):
            raise PlanningError(f"{label}: layout finished but the goal check fails")

    def _place(self, b, label, tgt_xy, tgt_ang, pending, misplaced, deferred, moves) -> bool:
        """Try to move box b to its place (or, by whim, off it, to be fixed later); True if moved."""
        rng, hab = self.rng, self.hab
        goal_xy, goal_ang = tgt_xy[b], float(tgt_ang[b])
        prefer = None
        if label == "to-wall" and hab.wall_mode == "tangent":
            phi = math.atan2(goal_xy[1], goal_xy[0])
            prefer = float(np.linalg.norm(self.xy[b])) * unit(phi)
        if b not in misplaced and rng.random() < hab.misplace_prob:
            misplaced.add(b)
            off = self._u(self.p.misplace_side) * self.side[b]
            if label == "to-wall":
                miss = goal_xy - off * goal_xy / np.linalg.norm(goal_xy)
            else:
                miss = goal_xy + off * unit(rng.uniform(0.0, 2 * np.pi))
            if self._spot_free(b, miss, goal_ang, tgt_xy, tgt_ang, pending):
                path = self._find_path(b, miss, goal_ang)
                if path is not None:
                    self._execute(b, path)
                    deferred[b] = moves + 2
                    return True
        path = self._find_path(b, goal_xy, goal_ang, exact_angle=label == "to-wall", prefer_ctrl=prefer)
        if path is None:
            return False
        if label != "to-wall" and rng.random() < hab.overshoot_prob:
            _, _, tan = path.at(np.array([path.length]))
            over = goal_xy + self._u(self.p.overshoot_side) * self.side[b] * unit(float(tan[0]))
            ctrl = path.pts[len(path.pts) // 2] * 2 - 0.5 * (path.pts[0] + path.pts[-1])  # same bend
            p_over = _Path(self.xy[b], ctrl, over, self.ang[b], path.a1)
            if self._clear(b, p_over):
                saved = self.xy[b].copy(), float(self.ang[b])
                self.xy[b], self.ang[b] = over, path.a1
                back = _Path(over, 0.5 * (over + goal_xy), goal_xy, path.a1, path.a1)
                back_ok = self._clear(b, back)
                self.xy[b], self.ang[b] = saved
                if back_ok:
                    self._execute(b, p_over)
                    self._pause_between()
                    self._execute(b, back, allow_strokes=False)
                    pending.remove(b)
                    return True
        self._execute(b, path)
        pending.remove(b)
        return True

    def _spot_free(self, b, xy, ang, tgt_xy, tgt_ang, pending, margin_side: float = 0.3) -> bool:
        """Whether box b could rest at (xy, ang) without crowding others or anyone's place."""
        if corner_radius(xy[None], np.array([ang]), self.side[b:b + 1])[0] > self.R - 4 * SLOT_GAP_MIN_M:
            return False
        others = [o for o in range(self.n) if o != b]
        g = square_gap(xy, ang, self.side[b], self.xy[others], self.ang[others], self.side[others])
        if g.min() < margin_side * self.side[b]:
            return False
        places = [o for o in pending if o != b]
        if places:
            g = square_gap(xy, ang, self.side[b], tgt_xy[places], tgt_ang[places], self.side[places])
            if g.min() < margin_side * self.side[b]:
                return False
        return True

    def _other_place(self, b, label, tgt_xy, tgt_ang, pending, blockers) -> bool:
        """Give box b another place: a free wall spot, or swap places with a like box."""
        if label == "to-wall":
            obstacles = [o for o in range(self.n) if o != b and (o not in pending or o in blockers)]
            claimed = {o: (tgt_xy[o], tgt_ang[o]) for o in pending if o != b}
            slot = self._wall_slot(b, self._wall_pref(b), obstacles, claimed)
            if slot is None:
                return False
            tgt_xy[b], tgt_ang[b] = slot
            return True
        sortable = label == "to-line"
        for c in pending:
            if c == b or (not sortable and self.col[c] != self.col[b]):
                continue
            if sortable and self.col[c] != self.col[b] and not self._line_unsorted(tgt_xy):
                continue
            if self._blockers(c, tgt_xy[b], float(tgt_ang[b])) and self._blockers(b, tgt_xy[c], float(tgt_ang[c])):
                continue
            tgt_xy[[b, c]] = tgt_xy[[c, b]]
            tgt_ang[[b, c]] = tgt_ang[[c, b]]
            return True
        return False

    def _line_unsorted(self, tgt_xy) -> bool:
        """Whether the line's places are not in colour blocks (then any two boxes may swap)."""
        centred = tgt_xy - tgt_xy.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        cols = self.col[np.argsort(centred @ vt[0])]
        return int((np.diff(cols) != 0).sum()) >= len(set(cols.tolist()))

    def _park_one(self, b, blockers, tgt_xy, tgt_ang, pending) -> int:
        """Move one of `blockers` aside, out of box b's way and off everyone's place; -> the box moved
        (-1 if none could be)."""
        rng = self.rng
        p0, p1 = self.xy[b], tgt_xy[b]
        for o in blockers[:6]:
            cand = rng.uniform(-self.R, self.R, (200, 2))
            cand = cand[np.linalg.norm(cand, axis=1) < self.R - self.h[o] * SQRT2 - 0.01]
            d = p1 - p0
            t = np.clip((cand - p0) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
            off_way = np.linalg.norm(p0 + t[:, None] * d - cand, axis=1) > (self.h[b] + self.h[o]) * SQRT2 + 0.02
            cand = cand[off_way]
            cand = cand[np.argsort(np.linalg.norm(cand - self.xy[o], axis=1))]
            tries = 0
            for q in cand:
                a = float(self.ang[o] + rng.normal(0.0, self.p.angle_drift_rad))
                if not self._spot_free(o, q, a, tgt_xy, tgt_ang, pending + [b], margin_side=0.25):
                    continue
                path = self._find_path(o, q, a, exact_angle=True)
                tries += 1
                if path is not None:
                    self._execute(o, path)
                    if o not in pending:
                        pending.append(o)
                    return o
                if tries >= 8:
                    break
        return -1

    # --- the scene -----------------------------------------------------------------------------

    def run(self, goals: int) -> tuple[list[GoalSegment], np.ndarray]:
        m = self._nframes(self._u(self.p.start_stand_s))
        self._emit(np.repeat(self.pxy[None], m, 0), np.full(m, self.phead), -1, False)
        return run_goals(self, goals, lambda: self._idle(self._u(self.p.goal_pause_s)))


def simulate_improviser_scene(
    *,
    seed: int,
    goals: int = 4,
    rate_hz: float = 10.0,
    boxes_per_color: int | tuple[int, int, int] = 3,
    arena_radius_m: float = 1.5,
    params: ImproviserParams | None = None,
) -> SceneTruth:
    """Simulate the improviser working through `goals` goals; same arguments, same truth."""
    return simulate_built_scene(
        _Builder, ImproviserParams, seed=seed, goals=goals, rate_hz=rate_hz, boxes_per_color=boxes_per_color,
        arena_radius_m=arena_radius_m, params=params,
    )
