"""A fourth simulated person, "the organizer", who plans a layout in regions and tidies it up.

How this person works, per scene: habits are drawn once (from `OrganizerParams`) and kept, so two
scenes look like two different people. Each goal begins with hesitation: the person stands and
looks from box to box for a few seconds, sometimes walking part of a lap round the arena first.
Then the layout is built region by region or colour by colour, in an order that leaves the early
pushes ambiguous:

- to-line: the line is laid either through the inner arena or along a chord close to the wall
  (early pushes toward it look like to-wall); it grows from the end nearest the person, each box
  added next to the last. Sometimes the person first gathers the far boxes roughly toward the
  middle of where the line will be (a heap that looks like to-groups) and only then lines them up.
- to-groups: one compact grid per colour, the grids either along a row across the arena (looks
  like to-line early), close to the wall (looks like to-wall), or spread round the centre; the
  person finishes one colour before starting the next, nearest group first.
- to-wall: either in colour runs (each colour side by side along one stretch of the wall, colour
  after colour, so the first boxes look like a group forming at the wall) or sweeping round the
  arena from the person's side, region by region; boxes already at the wall stay.

While working the person clears the way: a box standing near the way of the next push is often
shoved aside first (a push that does not serve the goal; the shoved box is brought to its place
later), and a box in the way or on the place is always moved. Boxes are often pushed face-on, a
diagonal move split into two straight legs along the box's faces (the box does not turn on the
first leg; the person walks round to the other face in between). Tempo changes within a goal:
fast pushes at first, slower ones as the layout fills, each final push ending in a slow creep into
place; pauses between moves are mostly short, now and then long. Layouts are loose or tight by
habit (a loose person leaves boxes off their exact places, within what the goal check accepts),
and after a layout is finished the person often touches it up: a few short, slow corrective
pushes of the boxes farthest off their exact places.

How this differs from the other three: the planner (`recordings.simulator`) matches boxes to slots
globally and pushes each box once, nearest first, with no hesitation or touch-ups; the nudger
(`recordings.nudger`) wanders before a goal, splits long pushes into nudges and fixes deliberately
misplaced boxes, with central lines and clusters placed 120 degrees apart; the improviser
(`recordings.improviser`) invents layouts where boxes stand and breaks moves into strokes, pulls
and overshoots. None of them stand and look before a goal, grow a line from one end or a layout
colour by colour along the wall, place groups in a row or at the wall, gather boxes before lining
them up, shove boxes aside that are near but not in the way, push face-on in L-shaped legs, slow
down as a layout fills with a creep at the end of each final push, or touch up a finished layout.
A shoved neighbour moving along with the pushed box (contact pushes) is not modelled: the truth
convention is that only the person's target box moves.

The scene is built as a sequence of activities (stand, look, walk, push) sampled directly into
frames at `rate_hz`. Box paths are sampled every 2 mm of travel and checked for clearance against
the other (standing) boxes and the floor edge at every sample, so no two boxes ever overlap and
every corner stays inside the floor. The goals are checked with `recordings.block_scene.goal_reached`
(its line, wall and group definitions fit this person's layouts); a goal that cannot be completed
raises `PlanningError` (callers redraw with another seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from itertools import permutations

import numpy as np

from pipeline.errors import ConfigError
from pipeline.records import COLORS
from recordings.block_scene import (
    GROUP_APART_SIDE,
    LINE_STEP_SIDE,
    WALL_TOL_M,
    SceneBuilder,
    arc_table,
    clip_disc,
    draw_start_layout,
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

CLEARANCE_M = 0.003  # smallest gap kept between a moving box and any other box
FLOOR_MARGIN_M = 0.0015  # a moving box's corners stay this far inside the floor edge
CHECK_STEP_M = 0.002  # box paths are sampled (and checked) every this much travel
SLOT_GAP_MIN_M = 0.005  # smallest gap between neighbouring places of a layout
PERSON_REACH_R = 0.97  # the person's centre stays within this fraction of the floor radius
MIN_PUSH_M = 0.005  # a move shorter than this is not made
MIN_PUSH_SPEED_MPS = 0.01  # a push never crawls slower than this (it must arrive)
LINE_STEP_MAX_SIDE = 2.0  # line neighbours' centres at most this many mean sides apart (the check allows 2.2)
GROUP_CELL_MAX_SIDE = 2.0  # a group's grid pitch at most this many mean sides (the check links up to 2.2)
SQRT2 = math.sqrt(2.0)

GROUP_SITES = ("row", "wall", "around")


@dataclass(frozen=True, slots=True)
class OrganizerParams:
    """Habit ranges of the organizer. A pair (lo, hi) is a range drawn uniformly: once per scene for
    the person's habits (speeds, the `_prob` pairs, which give the scene's probability of a per-move
    or per-goal event, looseness, gaps of lines, groups and wall runs), per event for the durations
    and sizes of single actions (hesitation, glances, pauses, grab and release, step back, wall
    margins, survey laps)."""

    box_side_r: tuple[float, float] = (0.10, 0.15)  # nominal box side, arena radii (capped so a line fits)
    box_side_spread_frac: float = 0.03  # each box's side within +- this fraction of the nominal side
    start_gap_side: float = 0.6  # smallest gap between boxes in the start layout, nominal sides
    start_stand_s: tuple[float, float] = (1.0, 3.0)
    hesitate_s: tuple[float, float] = (1.5, 6.0)  # standing and looking round before a goal's first push
    glance_s: tuple[float, float] = (0.4, 1.5)  # looking at one box while hesitating
    survey_prob: tuple[float, float] = (0.0, 0.5)  # per goal: walk part of a lap round the arena first
    survey_arc_rad: tuple[float, float] = (1.0, 3.0)
    survey_radius_r: tuple[float, float] = (0.7, 0.9)
    goal_pause_s: tuple[float, float] = (1.0, 3.0)  # pause after a finished layout (belongs to that goal)
    short_pause_s: tuple[float, float] = (0.1, 1.0)
    long_pause_s: tuple[float, float] = (2.5, 7.0)
    long_pause_prob: tuple[float, float] = (0.0, 0.25)  # per move: a long pause instead of a short one
    walk_speed_mps: tuple[float, float] = (0.5, 1.1)
    walk_accel_mps2: tuple[float, float] = (1.0, 2.0)
    turn_radps: float = 3.0  # how fast the person turns while standing or walking
    push_turn_radps: float = 1.5  # how fast the person swings round a box on a bending path
    push_fast_mps: tuple[float, float] = (0.35, 0.6)  # per scene: push speed at the start of a goal
    push_slow_mps: tuple[float, float] = (0.12, 0.25)  # per scene: push speed once the layout is nearly done
    creep_mps: tuple[float, float] = (0.03, 0.08)  # per scene: speed of the careful last bit and touch-ups
    dock_m: tuple[float, float] = (0.03, 0.12)  # per scene: the creep at the end of a final push
    push_accel_mps2: tuple[float, float] = (0.4, 1.2)
    standoff_m: tuple[float, float] = (0.15, 0.3)  # person's centre behind the box's near face
    grab_s: tuple[float, float] = (0.2, 0.6)  # hands on the box before it moves
    release_s: tuple[float, float] = (0.1, 0.4)  # hands still near the box after it stops
    step_back_m: tuple[float, float] = (0.08, 0.25)
    clear_prob: tuple[float, float] = (0.2, 0.7)  # per move: shove a box near the way aside first
    clear_reach_side: float = 0.8  # "near the way": within this many of its sides of the straight push
    legs_prob: tuple[float, float] = (0.0, 0.7)  # per move: a diagonal move in two face-on legs
    legs_min_rad: float = 0.3  # a move this far off every face normal may be split into legs
    slack_frac: tuple[float, float] = (0.0, 1.0)  # per scene: looseness, 0 exact places, 1 as loose as passes
    touchup_prob: tuple[float, float] = (0.2, 0.8)  # per goal: touch up the finished layout
    touchup_boxes: tuple[int, int] = (1, 3)
    touchup_min_m: float = 0.008  # a box nearer its exact place than this is not touched up
    line_gather_prob: tuple[float, float] = (0.0, 0.7)  # per goal: gather the far boxes before lining up
    line_wall_prob: tuple[float, float] = (0.0, 0.6)  # per goal: the line along a chord near the wall
    line_gap_side: tuple[float, float] = (0.05, 0.8)  # per scene: gap between line neighbours
    group_gap_side: tuple[float, float] = (0.05, 0.6)  # per scene: gap between a group's boxes
    group_apart_side: tuple[float, float] = (2.8, 3.6)  # per scene: centres of other colours this far apart
    group_site_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)  # row, wall, around
    wall_runs_prob: tuple[float, float] = (0.0, 1.0)  # per goal: the wall in colour runs (else a sweep)
    wall_gap_side: tuple[float, float] = (0.05, 0.8)  # per scene: gap between wall neighbours
    wall_margin_m: tuple[float, float] = (0.002, 0.01)  # per box: how far inside the floor edge it ends
    max_moves_per_box: int = 8  # a goal needing more moves than this per box is given up

    def __post_init__(self) -> None:
        for f in fields(self):
            name, value = f.name, getattr(self, f.name)
            if name == "group_site_weights":
                ok = isinstance(value, tuple) and len(value) == len(GROUP_SITES)
                if not ok or not all(is_number(v) and math.isfinite(v) and v >= 0 for v in value) or sum(value) <= 0:
                    raise ConfigError(
                        f"OrganizerParams.{name} must be {len(GROUP_SITES)} weights >= 0 (for {GROUP_SITES}) with a "
                        f"positive sum, got {value!r}"
                    )
            elif isinstance(value, tuple):
                ok = len(value) == 2 and all(is_number(v) and math.isfinite(v) for v in value)
                if not ok or not 0.0 <= value[0] <= value[1]:
                    raise ConfigError(f"OrganizerParams.{name} must be a pair 0 <= lo <= hi, got {value!r}")
                if (name.endswith("_prob") or name == "slack_frac") and value[1] > 1.0:
                    raise ConfigError(f"OrganizerParams.{name} is a fraction range within [0, 1], got {value!r}")
            elif not (is_number(value) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"OrganizerParams.{name} must be a finite number >= 0, got {value!r}")
        # glance_s too: the hesitation loop looks from box to box until its time is used up.
        positive = ("walk_speed_mps", "walk_accel_mps2", "push_fast_mps", "push_slow_mps", "creep_mps",
                    "push_accel_mps2", "box_side_r", "glance_s")
        for name in positive:
            if getattr(self, name)[0] <= 0:
                raise ConfigError(f"OrganizerParams.{name} must be > 0, got {getattr(self, name)!r}")
        if not (0.03 <= self.box_side_r[0] and self.box_side_r[1] <= 0.2):
            raise ConfigError(f"OrganizerParams.box_side_r must lie within [0.03, 0.2], got {self.box_side_r!r}")
        if self.box_side_spread_frac > 0.1:
            raise ConfigError(f"OrganizerParams.box_side_spread_frac must be <= 0.1, got {self.box_side_spread_frac}")
        if not 0.1 <= self.start_gap_side <= 2.0:
            raise ConfigError(f"OrganizerParams.start_gap_side must be in [0.1, 2], got {self.start_gap_side}")
        if self.group_apart_side[0] < GROUP_APART_SIDE + 0.1:
            raise ConfigError(
                f"OrganizerParams.group_apart_side must start at >= {GROUP_APART_SIDE + 0.1} (the groups check "
                f"asks for {GROUP_APART_SIDE}), got {self.group_apart_side!r}"
            )
        if self.wall_margin_m[1] > 0.5 * WALL_TOL_M:
            raise ConfigError(
                f"OrganizerParams.wall_margin_m must be <= {0.5 * WALL_TOL_M}, got {self.wall_margin_m!r}"
            )
        if self.survey_radius_r[1] > PERSON_REACH_R:
            raise ConfigError(
                f"OrganizerParams.survey_radius_r must be <= {PERSON_REACH_R}, got {self.survey_radius_r!r}"
            )
        lo, hi = self.touchup_boxes
        if not (isinstance(lo, int) and isinstance(hi, int) and 1 <= lo <= hi <= 5):
            raise ConfigError(
                f"OrganizerParams.touchup_boxes must be integers 1 <= lo <= hi <= 5, got {self.touchup_boxes!r}"
            )
        if not isinstance(self.max_moves_per_box, int) or self.max_moves_per_box < 2:
            raise ConfigError(
                f"OrganizerParams.max_moves_per_box must be an integer >= 2, got {self.max_moves_per_box!r}"
            )
        for name in ("turn_radps", "push_turn_radps", "clear_reach_side"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"OrganizerParams.{name} must be > 0, got {getattr(self, name)}")
        if self.legs_min_rad >= math.pi / 4:
            raise ConfigError(f"OrganizerParams.legs_min_rad must be < pi/4, got {self.legs_min_rad}")


# --- small helpers -------------------------------------------------------------------------------


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points q (M,2) from the segment a-b: -> (M,)."""
    d = b - a
    t = np.clip((q - a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * d - q, axis=1)


class _BoxPath:
    """A box's travel along the quadratic Bezier p0 -> p1 (control c), sampled every <= CHECK_STEP_M:
    centres `xy` (K,2) at arc lengths `s` (K,), angles `ang` (K,) turning a0 -> a1 over the first
    `turn_frac` of the way (so the box slides in square), travel directions `heading` (K,)."""

    def __init__(self, p0: np.ndarray, c: np.ndarray, p1: np.ndarray, a0: float, a1: float, turn_frac: float = 0.8):
        p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
        pts = quadratic_bezier(p0, np.asarray(c, dtype=float), p1, 0.25 * CHECK_STEP_M)
        cum = arc_table(pts)
        self.length = float(cum[-1])
        self.s = np.linspace(0.0, self.length, max(2, math.ceil(self.length / CHECK_STEP_M) + 1))
        self.xy = np.stack([np.interp(self.s, cum, pts[:, 0]), np.interp(self.s, cum, pts[:, 1])], -1)
        self.xy[0], self.xy[-1] = p0, p1
        self.a1 = float(a1)
        frac = self.s / max(turn_frac * self.length, 1e-12)
        self.ang = a0 + (self.a1 - a0) * smoothstep(frac)
        d = np.gradient(self.xy, axis=0)
        self.heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre (M,2), angle (M,) and travel direction (M,) at arc lengths s (M,)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        xy = np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], -1)
        return xy, np.interp(s, self.s, self.ang), np.interp(s, self.s, self.heading)


def _straight(p0: np.ndarray, p1: np.ndarray, a0: float, a1: float) -> _BoxPath:
    return _BoxPath(p0, 0.5 * (np.asarray(p0) + np.asarray(p1)), p1, a0, a1)


@dataclass(frozen=True, slots=True)
class _Habits:
    """One scene's habits, drawn from OrganizerParams."""

    walk_speed_mps: float
    walk_accel_mps2: float
    push_fast_mps: float
    push_slow_mps: float
    creep_mps: float
    dock_m: float
    push_accel_mps2: float
    standoff_m: float
    long_pause_prob: float
    survey_prob: float
    clear_prob: float
    legs_prob: float
    slack_frac: float
    touchup_prob: float
    line_gather_prob: float
    line_wall_prob: float
    line_gap_side: float
    group_gap_side: float
    group_apart_side: float
    group_site_weights: np.ndarray
    wall_runs_prob: float
    wall_gap_side: float


@dataclass(slots=True)
class _Layout:
    """A goal's places: where the person means each box to end (`xy` (N,2), `ang` (N,), loose by habit),
    the exact places a touch-up aims at (`exact_xy`, `exact_ang`), the work order, and for to-line an
    optional first stop per box (the gathering heap)."""

    xy: np.ndarray
    ang: np.ndarray
    exact_xy: np.ndarray
    exact_ang: np.ndarray
    order: list[int]
    stops: dict[int, tuple[np.ndarray, float]]


class _Organizer(SceneBuilder):
    def __init__(self, rng: np.random.Generator, p: OrganizerParams, rate_hz: float, radius_m: float, counts):
        self.rng, self.p, self.rate, self.R = rng, p, float(rate_hz), float(radius_m)
        self.colors = [c for c, k in zip(COLORS, counts, strict=True) for _ in range(k)]
        self.col = np.array([COLORS.index(c) for c in self.colors])
        self.n = len(self.colors)
        self.hab = self._draw_habits()
        self.side = self._draw_sides()
        self.h = 0.5 * self.side
        self.s_mean = float(self.side.mean())
        self.xy, self.ang = draw_start_layout(rng, self.side, self.R, p.start_gap_side * self.s_mean, self._reached)
        self.pxy = clip_disc(rng.uniform(-0.6, 0.6, 2) * self.R, 0.6 * self.R)
        self.phead = float(rng.uniform(-np.pi, np.pi))
        self.blocks: list[tuple[np.ndarray, ...]] = []
        self.k = 0  # frames emitted so far
        self.pushes: list[TruePush] = []

    # --- habits and the start ----------------------------------------------------------------------

    def _draw_habits(self) -> _Habits:
        p = self.p
        weights = np.asarray(p.group_site_weights, dtype=float)
        return _Habits(
            walk_speed_mps=self._u(p.walk_speed_mps),
            walk_accel_mps2=self._u(p.walk_accel_mps2),
            push_fast_mps=self._u(p.push_fast_mps),
            push_slow_mps=self._u(p.push_slow_mps),
            creep_mps=self._u(p.creep_mps),
            dock_m=self._u(p.dock_m),
            push_accel_mps2=self._u(p.push_accel_mps2),
            standoff_m=self._u(p.standoff_m),
            long_pause_prob=self._u(p.long_pause_prob),
            survey_prob=self._u(p.survey_prob),
            clear_prob=self._u(p.clear_prob),
            legs_prob=self._u(p.legs_prob),
            slack_frac=self._u(p.slack_frac),
            touchup_prob=self._u(p.touchup_prob),
            line_gather_prob=self._u(p.line_gather_prob),
            line_wall_prob=self._u(p.line_wall_prob),
            line_gap_side=self._u(p.line_gap_side),
            group_gap_side=self._u(p.group_gap_side),
            group_apart_side=self._u(p.group_apart_side),
            group_site_weights=weights / weights.sum(),
            wall_runs_prob=self._u(p.wall_runs_prob),
            wall_gap_side=self._u(p.wall_gap_side),
        )

    def _draw_sides(self) -> np.ndarray:
        nominal = self._u(self.p.box_side_r) * self.R
        cap = 1.8 * self.R / (1.05 * self.n + 1.0)  # all boxes fit, nearly touching, on a diameter
        spread = self.p.box_side_spread_frac
        return min(nominal, cap) * (1.0 + self.rng.uniform(-spread, spread, self.n))

    # --- frames ------------------------------------------------------------------------------------

    def _stand(self, duration_s: float, target: int = -1, pushing: bool = False) -> None:
        m = self._nframes(duration_s)
        self._emit(np.repeat(self.pxy[None], m, 0), np.full(m, self.phead), target, pushing)

    def _turn_to(self, face_rad: float, target: int = -1, pushing: bool = False) -> None:
        """Turn on the spot to `face_rad` at the turning rate (no frames if already facing it)."""
        delta = float(wrap_angle(face_rad - self.phead))
        m = math.ceil(abs(delta) / (self.p.turn_radps / self.rate))
        if m == 0:
            return
        head = self.phead + delta * smoothstep(np.arange(1, m + 1) / m)
        self._emit(np.repeat(self.pxy[None], m, 0), head, target, pushing)

    def _trapezoid(self, length_m: float, v_mps: float, a_mps2: float) -> np.ndarray:
        """Distance covered at each frame of a rest-to-rest move; the last equals length_m."""
        t_acc = v_mps / a_mps2
        if v_mps * t_acc >= length_m:
            t_acc = math.sqrt(length_m / a_mps2)
            v_mps, flat = a_mps2 * t_acc, 0.0
        else:
            flat = (length_m - v_mps * t_acc) / v_mps
        total = 2 * t_acc + flat
        m = max(1, math.ceil(total * self.rate))
        tau = total * np.arange(1, m + 1) / m
        d_acc = 0.5 * a_mps2 * t_acc**2
        s = np.where(tau < t_acc, 0.5 * a_mps2 * tau**2,
                     np.where(tau < t_acc + flat, d_acc + v_mps * (tau - t_acc),
                              length_m - 0.5 * a_mps2 * (total - tau) ** 2))
        s = np.clip(s, 0.0, length_m)
        s[-1] = length_m
        return s

    def _walk_along(self, pts: np.ndarray, target: int, *, backwards: bool = False) -> None:
        """Walk the polyline `pts` (M,2) from the person's place, facing the way (or keeping the
        heading, stepping backwards)."""
        cum = arc_table(pts)
        if cum[-1] < 1e-3:
            return
        s = self._trapezoid(float(cum[-1]), self.hab.walk_speed_mps, self.hab.walk_accel_mps2)
        xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], -1)
        xy = clip_disc(xy, PERSON_REACH_R * self.R)
        if backwards:
            head = np.full(len(s), self.phead)
        else:
            prev = np.vstack([self.pxy[None], xy[:-1]])
            step = xy - prev
            travel = np.arctan2(step[:, 1], step[:, 0])
            head = np.empty(len(s))
            h, turn = self.phead, self.p.turn_radps * 2.0 / self.rate
            for i in range(len(s)):
                if np.linalg.norm(step[i]) > 1e-9:
                    h += float(np.clip(wrap_angle(travel[i] - h), -turn, turn))
                head[i] = h
        self._emit(xy, head, target, False)

    def _walk(self, dest: np.ndarray, target: int, *, face: float | None = None, around: int | None = None) -> None:
        """Walk to `dest` (round box `around` if the straight way crosses it), then turn to `face`."""
        p0, dest = self.pxy.copy(), np.asarray(dest, dtype=float)
        d = dest - p0
        length = float(np.linalg.norm(d))
        if length >= 0.02:
            ctrl = 0.5 * (p0 + dest)
            if around is not None:
                c = self.xy[around]
                clear = self.h[around] * SQRT2 + 0.2
                if _segment_distance(c[None], p0, dest)[0] < clear:
                    nrm = np.array([-d[1], d[0]]) / length
                    sign = 1.0 if float((ctrl - c) @ nrm) >= 0 else -1.0
                    ctrl = c + sign * nrm * 2.0 * clear
            self._walk_along(quadratic_bezier(p0, clip_disc(ctrl, PERSON_REACH_R * self.R), dest, 0.01), target)
        if face is not None:
            self._turn_to(face, target)

    # --- hesitation ----------------------------------------------------------------------------------

    def _hesitate(self) -> None:
        """Maybe walk part of a lap round the arena, then stand and look from box to box."""
        rng, p = self.rng, self.p
        if rng.random() < self.hab.survey_prob:
            r = self._u(p.survey_radius_r) * self.R
            phi0 = math.atan2(self.pxy[1], self.pxy[0])
            arc = phi0 + rng.choice([-1.0, 1.0]) * self._u(p.survey_arc_rad) * np.linspace(0.0, 1.0, 60)
            lap = r * np.stack([np.cos(arc), np.sin(arc)], -1)
            self._walk_along(np.vstack([self.pxy[None], lap]), -1)
        left = self._u(p.hesitate_s)
        while left > 0:
            b = int(rng.integers(self.n))
            to = self.xy[b] - self.pxy
            self._turn_to(math.atan2(to[1], to[0]))
            glance = min(left, self._u(p.glance_s))
            self._stand(glance)
            left -= glance

    def _pause(self) -> None:
        long = self.rng.random() < self.hab.long_pause_prob
        self._stand(self._u(self.p.long_pause_s if long else self.p.short_pause_s))

    # --- clearance -------------------------------------------------------------------------------------

    def _clear(self, b: int, path: _BoxPath) -> bool:
        """Whether box b can travel `path` with the other boxes where they stand now."""
        xy, ang = path.xy, path.ang
        edge = self.R - FLOOR_MARGIN_M
        near = np.linalg.norm(xy, axis=1) + self.h[b] * SQRT2 > edge
        if near.any() and corner_radius(xy[near], ang[near], self.side[b]).max() > edge:
            return False
        others = np.flatnonzero(np.arange(self.n) != b)
        reach = (self.h[b] + self.h[others]) * SQRT2 + CLEARANCE_M
        dist = np.linalg.norm(xy[:, None, :] - self.xy[others][None], axis=-1)
        i, j = np.nonzero(dist < reach[None])
        if len(i) == 0:
            return True
        o = others[j]
        return bool(square_gap(xy[i], ang[i], self.side[b], self.xy[o], self.ang[o], self.side[o]).min() >= CLEARANCE_M)

    def _spot_free(self, b: int, xy: np.ndarray, ang: float, places: list[tuple[np.ndarray, float, float]]) -> bool:
        """Whether box b could rest at (xy, ang) with room round it: off the others and off `places`
        (centre, angle, side) that other boxes are meant to take."""
        margin = 0.25 * self.side[b]
        if corner_radius(xy[None], np.array([ang]), self.side[b:b + 1])[0] > self.R - 4 * SLOT_GAP_MIN_M:
            return False
        others = np.flatnonzero(np.arange(self.n) != b)
        if square_gap(xy, ang, self.side[b], self.xy[others], self.ang[others], self.side[others]).min() < margin:
            return False
        if places:
            pxy = np.array([q[0] for q in places])
            pang = np.array([q[1] for q in places])
            pside = np.array([q[2] for q in places])
            if square_gap(xy, ang, self.side[b], pxy, pang, pside).min() < margin:
                return False
        return True

    def _blockers(self, b: int, dest: np.ndarray, dest_ang: float) -> list[int]:
        """Boxes on box b's place or in the way of its straight push there, the place's first."""
        path = _straight(self.xy[b], dest, float(self.ang[b]), float(equivalent_angle(self.ang[b], dest_ang)))
        xy, ang = path.xy[::-3], path.ang[::-3]  # end first
        others = np.flatnonzero(np.arange(self.n) != b)
        gap = square_gap(xy[:, None], ang[:, None], self.side[b], self.xy[others][None], self.ang[others][None],
                         self.side[others][None])  # (m, N-1)
        hit = gap < CLEARANCE_M + 0.01
        first = np.where(hit.any(axis=0), hit.argmax(axis=0), len(xy))
        order = np.argsort(first, kind="stable")
        return [int(others[j]) for j in order if first[j] < len(xy)]

    # --- routes ---------------------------------------------------------------------------------------

    def _route(self, b: int, dest: np.ndarray, dest_ang: float, *, legs: bool) -> list[_BoxPath] | None:
        """Clear push paths (one, or two with a stop between) taking box b to (dest, dest_ang), or None.

        Face-on legs first when wanted, then straight, bent, sliding in along one of the place's axes,
        and last two pushes by a stop in front of the place (the way into a tight place)."""
        p0 = self.xy[b].copy()
        a0 = float(self.ang[b])
        a1 = float(equivalent_angle(a0, dest_ang))
        d = dest - p0
        length = float(np.linalg.norm(d))
        if length < MIN_PUSH_M:
            return None
        if legs:
            split = self._legs(b, dest, a1)
            if split is not None:
                return split
        nrm = np.array([-d[1], d[0]]) / length
        mid = 0.5 * (p0 + dest)
        ctrls = [mid]
        ctrls += [mid + f * length * nrm for f in (0.25, -0.25, 0.5, -0.5)]
        axes = sorted((unit(a1 + q * np.pi / 2) for q in range(4)), key=lambda u: -float(u @ (p0 - dest)))
        reach = max(0.5 * length, 2.0 * float(self.side[b]))
        ctrls += [dest + reach * u for u in axes[:3]]
        for c in ctrls:
            path = _BoxPath(p0, clip_disc(c, 0.9 * self.R), dest, a0, a1)
            if self._clear(b, path):
                return [path]
        for k in (1.5, 2.5):
            for u in axes[:3]:
                stop = dest + k * float(self.side[b]) * u
                last = _straight(stop, dest, a1, a1)
                if not self._clear(b, last):
                    continue
                for c in (0.5 * (p0 + stop), 0.5 * (p0 + stop) + 0.4 * (stop - p0) @ np.array([[0, 1], [-1, 0]])):
                    first = _BoxPath(p0, clip_disc(c, 0.9 * self.R), stop, a0, a1)
                    if first.length >= MIN_PUSH_M and self._clear(b, first):
                        return [first, last]
        return None

    def _legs(self, b: int, dest: np.ndarray, a1: float) -> list[_BoxPath] | None:
        """A diagonal move as two face-on pushes: along the box face normal nearest the way (the box
        not turning), then along the other (squaring it up), either order; None if not diagonal
        enough or not clear."""
        p0, a0 = self.xy[b].copy(), float(self.ang[b])
        d = dest - p0
        if np.linalg.norm(d) < 2.5 * self.side[b]:
            return None
        normals = [unit(a0 + q * np.pi / 2) for q in range(2)]
        along = [float(d @ e) for e in normals]
        off = math.atan2(min(abs(v) for v in along), max(abs(v) for v in along))
        if off < self.p.legs_min_rad:
            return None
        for first in sorted(range(2), key=lambda q: -abs(along[q])):
            corner = p0 + along[first] * normals[first]
            leg1, leg2 = _straight(p0, corner, a0, a0), _straight(corner, dest, a0, a1)
            if min(leg1.length, leg2.length) >= MIN_PUSH_M and self._clear(b, leg1) and self._clear(b, leg2):
                return [leg1, leg2]
        return None

    # --- pushing ---------------------------------------------------------------------------------------

    def _stance(self, b: int, xy: np.ndarray, heading: np.ndarray) -> np.ndarray:
        u = np.stack([np.cos(heading), np.sin(heading)], -1)
        return clip_disc(xy - (self.h[b] + self.hab.standoff_m) * u, PERSON_REACH_R * self.R)

    def _speed_profile(self, length_m: float, cruise_mps: float, dock_m: float) -> np.ndarray:
        """Distance covered at each frame of a push: accelerate, cruise, brake; with `dock_m` > 0 the
        last dock_m at the creep speed. The last value equals length_m."""
        hab, dt = self.hab, 1.0 / self.rate
        creep = min(hab.creep_mps, cruise_mps)
        end_v = creep if dock_m > 0 else MIN_PUSH_SPEED_MPS
        s, v, out = 0.0, 0.0, []
        while s < length_m - 1e-9:
            remaining = length_m - s
            cap = creep if remaining <= dock_m else cruise_mps
            brake = math.sqrt(end_v**2 + 2 * hab.push_accel_mps2 * max(remaining - dock_m, 0.0))
            v = max(min(v + hab.push_accel_mps2 * dt, cap, brake), MIN_PUSH_SPEED_MPS)
            s = min(length_m, s + v * dt)
            out.append(s)
        out[-1] = length_m
        return np.asarray(out)

    def _push(self, b: int, path: _BoxPath, cruise_mps: float, dock_m: float = 0.0) -> None:
        """Walk behind box b, hands on, push it along `path` (the person swinging round the box only so
        fast where it bends), let go and step back."""
        p, rng = self.p, self.rng
        h0 = float(path.heading[0])
        self._walk(self._stance(b, path.xy[0], np.array(h0)), b, face=h0, around=b)
        self._stand(self._u(p.grab_s), b, pushing=True)
        k_start = self.k - 1
        start = tuple(float(v) for v in self.xy[b])
        s = self._speed_profile(path.length, cruise_mps, min(dock_m, 0.5 * path.length))
        xy, ang, tan = path.at(s)
        xy[-1], ang[-1] = path.xy[-1], path.a1
        facing, step = self.phead, p.push_turn_radps / self.rate
        for i in range(len(tan)):
            facing += float(np.clip(wrap_angle(tan[i] - facing), -step, step))
            tan[i] = facing
        self._emit(self._stance(b, xy, tan), tan, b, True, box=b, bxy=xy, bang=ang)
        self.pushes.append(TruePush(b, k_start / self.rate, (self.k - 1) / self.rate, start,
                                    tuple(float(v) for v in self.xy[b])))
        self._stand(self._u(p.release_s), b)
        back = clip_disc(self.pxy - unit(self.phead) * self._u(p.step_back_m), PERSON_REACH_R * self.R)
        self._walk_along(np.vstack([self.pxy[None], back[None]]), -1, backwards=True)
        if rng.random() < 0.5:  # a glance at the layout before the next box
            self._stand(self._u(p.short_pause_s))

    def _move(self, b: int, paths: list[_BoxPath], cruise_mps: float, *, final: bool) -> None:
        """Push box b along one or two paths; a final move creeps into place at its end."""
        for k, path in enumerate(paths):
            last = k == len(paths) - 1
            self._push(b, path, cruise_mps, self.hab.dock_m if final and last else 0.0)

    def _shove_aside(self, o: int, way_from: np.ndarray, way_to: np.ndarray, mover: int,
                     places: list[tuple[np.ndarray, float, float]]) -> bool:
        """Push box o off the way from `way_from` to `way_to` (the way of box `mover`), into free floor
        off `places`; False if no such spot can be reached."""
        rng = self.rng
        d = way_to - way_from
        length = max(float(np.linalg.norm(d)), 1e-9)
        nrm = np.array([-d[1], d[0]]) / length
        sign = 1.0 if float((self.xy[o] - way_from) @ nrm) >= 0 else -1.0
        away = math.atan2(sign * nrm[1], sign * nrm[0])
        dirs = [away + t for t in (0.0, 0.4, -0.4, 0.8, -0.8)] + [away + np.pi + t for t in (0.0, 0.5, -0.5)]
        dirs += list(rng.uniform(-np.pi, np.pi, 6))
        need = (self.h[mover] + self.h[o]) * SQRT2 + 0.01
        a = float(self.ang[o] + rng.normal(0.0, 0.1))
        tries = 0
        for k in (1.2, 1.8, 2.5, 3.5, 5.0):
            for phi in dirs:
                q = self.xy[o] + k * float(self.side[o]) * unit(phi)
                if _segment_distance(q[None], way_from, way_to)[0] < need or not self._spot_free(o, q, a, places):
                    continue
                route = self._route(o, q, a, legs=False)
                tries += 1
                if route is not None and len(route) == 1:
                    self._move(o, route, self.hab.push_fast_mps, final=False)
                    return True
                if tries >= 10:
                    return False
        return False

    # --- layouts -----------------------------------------------------------------------------------------

    def _line_layout(self) -> _Layout:
        rng, hab, R, n = self.rng, self.hab, self.R, self.n
        s_max, h_max = float(self.side.max()), float(self.h.max())
        edge = R - 4 * SLOT_GAP_MIN_M
        gap = hab.line_gap_side * self.s_mean * rng.uniform(0.8, 1.2)
        gap = float(np.clip(gap, SLOT_GAP_MIN_M, LINE_STEP_MAX_SIDE * self.s_mean - s_max))
        near_wall = rng.random() < hab.line_wall_prob
        for attempt in range(60):
            if attempt and attempt % 15 == 0:
                gap = max(SLOT_GAP_MIN_M, 0.6 * gap)
            t = np.arange(n) * (s_max + gap)
            t -= 0.5 * t[-1]
            inner = edge**2 - (t[-1] + h_max) ** 2
            if inner <= 0:
                continue
            d_fit = math.sqrt(inner) - h_max
            if d_fit <= 0:
                continue
            off = rng.uniform(0.75, 1.0) * d_fit if near_wall else rng.uniform(0.0, min(0.4 * R, d_fit))
            off *= rng.choice([-1.0, 1.0])
            room = math.sqrt(max(edge**2 - (abs(off) + h_max) ** 2, 0.0)) - h_max - t[-1]
            if room < 0:
                continue
            theta = rng.uniform(0.0, np.pi)
            u, nrm = unit(theta), unit(theta + np.pi / 2)
            slots = (t + rng.uniform(-room, room))[:, None] * u + off * nrm
            if np.linalg.norm(slots[0] - self.pxy) > np.linalg.norm(slots[-1] - self.pxy):
                slots = slots[::-1]  # the line grows from the end nearest the person
            free = list(range(n))
            order = []
            for q in slots:  # each slot in turn takes the nearest box not yet given one
                b = min(free, key=lambda i: float(np.linalg.norm(self.xy[i] - q)))
                free.remove(b)
                order.append(b)
            exact_xy = np.zeros((n, 2))
            exact_xy[order] = slots
            exact_ang = equivalent_angle(self.ang, np.full(n, theta))
            if corner_radius(exact_xy, exact_ang, self.side).max() > edge or not self._reached(
                    "to-line", exact_xy, exact_ang):
                continue
            xy, ang = self._loosen("to-line", exact_xy, exact_ang, theta)
            stops = self._gather_stops(xy, ang, theta) if rng.random() < hab.line_gather_prob else {}
            return _Layout(xy, ang, exact_xy, exact_ang, order, stops)
        raise PlanningError("no line fits the arena")

    def _gather_stops(self, xy: np.ndarray, ang: np.ndarray, theta: float) -> dict[int, tuple[np.ndarray, float]]:
        """First stops for the far boxes: a rough heap round the middle of the line-to-be, on each
        box's own side of it, off every place of the line."""
        rng, R = self.rng, self.R
        centre = xy.mean(axis=0)
        nrm = unit(theta + np.pi / 2)
        places = [(xy[i], float(ang[i]), float(self.side[i])) for i in range(self.n)]
        stops: dict[int, tuple[np.ndarray, float]] = {}
        far = np.argsort(-np.linalg.norm(self.xy - centre, axis=1))
        for b in far:
            if np.linalg.norm(self.xy[b] - centre) < 0.4 * R:
                break
            sign = 1.0 if float((self.xy[b] - centre) @ nrm) >= 0 else -1.0
            for _ in range(6):
                aside = sign * rng.uniform(1.5, 4.0) * self.side[b] * nrm
                q = centre + rng.uniform(0.3, 0.7) * (xy[b] - centre) + aside
                a = float(self.ang[b] + rng.normal(0.0, 0.2))
                taken = [(v[0], v[1], float(self.side[c])) for c, v in stops.items()]
                if self._spot_free(b, q, a, places + taken):
                    stops[int(b)] = (q, a)
                    break
        return stops

    def _cluster_cells(self, m: int, pitch: float, elongated: bool) -> np.ndarray:
        """Local grid places (m,2) of one group, centred: compact, or two rows long along x."""
        cols = math.ceil(m / 2) if elongated else math.ceil(math.sqrt(m))
        rows = math.ceil(m / cols)
        out = []
        for r in range(rows):
            count = cols if r < rows - 1 else m - cols * (rows - 1)
            out += [((j - 0.5 * (count - 1)) * pitch, r * pitch) for j in range(count)]
        cells = np.asarray(out, dtype=float)
        return cells - cells.mean(axis=0)

    def _group_layout(self) -> _Layout:
        rng, hab, R, n = self.rng, self.hab, self.R, self.n
        edge = R - 4 * SLOT_GAP_MIN_M
        members = [np.flatnonzero(self.col == c) for c in range(len(COLORS))]
        gap = float(np.clip(hab.group_gap_side * self.s_mean * rng.uniform(0.8, 1.2), SLOT_GAP_MIN_M,
                            GROUP_CELL_MAX_SIDE * self.s_mean - float(self.side.max())))
        apart = hab.group_apart_side * self.s_mean
        site_mode = str(rng.choice(GROUP_SITES, p=hab.group_site_weights))
        cents = np.array([self.xy[m].mean(axis=0) for m in members])
        for attempt in range(90):
            mode = site_mode if attempt < 60 else "around"
            if attempt and attempt % 20 == 0:
                gap = max(SLOT_GAP_MIN_M, 0.6 * gap)
                apart = max(GROUP_APART_SIDE + 0.1, 0.9 * apart / self.s_mean) * self.s_mean
            theta = rng.uniform(0.0, np.pi)
            rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
            cells = [self._cluster_cells(len(m), float(self.side[m].max()) + gap, mode == "row") @ rot.T
                     for m in members]
            if mode == "row":
                u = unit(theta)
                reach = [float(np.abs(c @ u).max()) for c in cells]
                ranks = np.argsort(cents @ u)  # colours along the row as they lie along it
                t = [0.0]
                for a, b in zip(ranks[:-1], ranks[1:], strict=True):
                    t.append(t[-1] + reach[a] + reach[b] + apart * rng.uniform(1.0, 1.15))
                t = np.asarray(t) - 0.5 * t[-1] + rng.uniform(-0.15, 0.15) * R
                sites = np.zeros((len(members), 2))
                sites[ranks] = t[:, None] * u + rng.uniform(-0.3, 0.3) * R * unit(theta + np.pi / 2)
            else:
                bearings = rng.uniform(0.0, 2 * np.pi) + 2 * np.pi * np.arange(len(members)) / len(members)
                bearings = bearings + rng.uniform(-0.25, 0.25, len(members))
                if mode == "wall":
                    radius = max(float(np.linalg.norm(c, axis=1).max()) for c in cells) + float(self.h.max()) * SQRT2
                    rho = np.full(len(members), edge - radius - rng.uniform(0.2, 0.8) * self.s_mean)
                else:
                    rho = rng.uniform(0.3, 0.6, len(members)) * R
                spots = rho[:, None] * np.stack([np.cos(bearings), np.sin(bearings)], -1)
                best = min(permutations(range(len(members))),
                           key=lambda perm: float(np.linalg.norm(spots[list(perm)] - cents, axis=1).sum()))
                sites = spots[list(best)]
            exact_xy = np.zeros((n, 2))
            for m, c, site in zip(members, cells, sites, strict=True):
                free = list(m)
                for q in site + c:  # each place takes the nearest box of its colour not yet given one
                    b = min(free, key=lambda i: float(np.linalg.norm(self.xy[i] - q)))
                    free.remove(b)
                    exact_xy[b] = q
            exact_ang = equivalent_angle(self.ang, np.full(n, theta))
            if corner_radius(exact_xy, exact_ang, self.side).max() > edge:
                continue
            cross = self.col[:, None] != self.col[None]
            dist = np.linalg.norm(exact_xy[:, None] - exact_xy[None], axis=-1)
            if dist[cross].min() < (GROUP_APART_SIDE + 0.1) * self.s_mean or not self._reached(
                    "to-groups", exact_xy, exact_ang):
                continue
            xy, ang = self._loosen("to-groups", exact_xy, exact_ang, theta)
            # colour by colour, the group nearest the person first; a group from its wall side inwards,
            # so that its open side stays free for the last boxes
            by_group = np.argsort(np.linalg.norm(sites - self.pxy, axis=1))
            order = [int(b) for g in by_group
                     for b in sorted(members[g], key=lambda i: -float(np.linalg.norm(exact_xy[i])))]
            return _Layout(xy, ang, exact_xy, exact_ang, order, {})
        raise PlanningError("no colour groups fit the arena")

    def _wall_layout(self) -> _Layout:
        rng, hab, R, n = self.rng, self.hab, self.R, self.n
        on_wall = corner_radius(self.xy, self.ang, self.side) >= R - 0.5 * WALL_TOL_M
        bearing = np.arctan2(self.xy[:, 1], self.xy[:, 0])
        turn = float(rng.choice([-1.0, 1.0]))
        start = math.atan2(self.pxy[1], self.pxy[0])
        ahead = np.mod(turn * (bearing - start), 2 * np.pi)  # how far round from the person each box is
        runs = rng.random() < hab.wall_runs_prob
        if runs:
            mean = np.array([math.atan2(np.sin(bearing[self.col == c]).sum(), np.cos(bearing[self.col == c]).sum())
                             for c in range(len(COLORS))])
            colour_ahead = np.mod(turn * (mean - start), 2 * np.pi)
            order = [int(b) for b in np.lexsort((ahead, colour_ahead[self.col]))]
        else:
            order = [int(b) for b in np.argsort(ahead)]
        xy, ang = self.xy.copy(), self.ang.copy()
        exact_xy, exact_ang = self.xy.copy(), self.ang.copy()
        claimed = [b for b in range(n) if on_wall[b]]
        gap = max(SLOT_GAP_MIN_M, hab.wall_gap_side * self.s_mean)
        prev: tuple[int, float] | None = None
        for b in order:
            if on_wall[b]:
                continue
            if runs and prev is not None and self.col[prev[0]] == self.col[b]:
                pref, both_ways = prev[1], False  # the run goes on round the wall
            elif runs:
                pref, both_ways = math.atan2(np.sin(bearing[self.col == self.col[b]]).sum(),
                                             np.cos(bearing[self.col == self.col[b]]).sum()), False
            else:
                pref, both_ways = float(bearing[b]), True
            slot = self._wall_slot(b, pref, turn, both_ways, claimed, exact_xy, exact_ang, gap)
            if slot is None:
                slot = self._wall_slot(b, pref, turn, True, claimed, exact_xy, exact_ang, SLOT_GAP_MIN_M)
            if slot is None:
                raise PlanningError("the wall is full")
            exact_xy[b], exact_ang[b], phi = slot
            claimed.append(b)
            prev = (b, phi)
        if not self._reached("to-wall", exact_xy, exact_ang):
            raise PlanningError("the wall places fail the wall check")
        xy, ang = self._loosen("to-wall", exact_xy, exact_ang, 0.0, keep=on_wall)
        order = [b for b in order if not on_wall[b]]
        return _Layout(xy, ang, exact_xy, exact_ang, order, {})

    def _wall_slot(self, b, pref, turn, both_ways, claimed, exact_xy, exact_ang, gap):
        """The wall place for box b nearest bearing `pref` (only onward in direction `turn` unless
        `both_ways`) at least `gap` from the places already `claimed`; (xy, angle, bearing) or None."""
        k = np.arange(0, 630)
        if both_ways:
            steps = 0.01 * ((k + 1) // 2) * np.where(k % 2, 1.0, -1.0)
        else:
            steps = 0.01 * turn * k
        phi = pref + steps
        margin = self._u(self.p.wall_margin_m)
        cand = wall_slot_xy(phi, np.full(len(phi), self.side[b]), self.R, margin)
        cand_ang = equivalent_angle(np.full(len(phi), self.ang[b]), phi)
        if claimed:
            c = np.array(claimed)
            g = square_gap(cand[:, None], cand_ang[:, None], self.side[b], exact_xy[c][None], exact_ang[c][None],
                           self.side[c][None]).min(axis=1)
            good = np.flatnonzero(g >= gap)
        else:
            good = np.arange(len(phi))
        if len(good) == 0:
            return None
        i = int(good[0])
        return cand[i], float(cand_ang[i]), float(phi[i])

    def _loosen(self, label: str, exact_xy: np.ndarray, exact_ang: np.ndarray, theta: float,
                keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Where a loose person leaves the boxes: off their exact places by the scene's looseness, halved
        until the goal check accepts them (wall places only ever come inwards); boxes in `keep` stay."""
        rng, n = self.rng, self.n
        frac = self.hab.slack_frac
        s = self.side
        edge = self.R - FLOOR_MARGIN_M - 0.0005  # a wall place may sit this close to the floor edge
        if label == "to-line":  # room along the line: neighbours must not touch, nor drift too far apart
            u, nrm = unit(theta), unit(theta + np.pi / 2)
            step = np.diff(np.sort(exact_xy @ u))
            room = min(float(step.min()) - float(s.max()) - SLOT_GAP_MIN_M,
                       LINE_STEP_SIDE * self.s_mean - float(step.max()) - SLOT_GAP_MIN_M)
            along_max = np.minimum(0.2 * s, 0.5 * max(room, 0.0))
        elif label == "to-wall":  # room inwards: the farthest corner stays near enough the wall
            to_edge = self.R - corner_radius(exact_xy, exact_ang, s)
            inward_max = np.maximum(WALL_TOL_M - to_edge - 0.004, 0.0)
        for _ in range(8):
            if frac < 0.02:
                break
            if label == "to-line":
                off = rng.uniform(-1.0, 1.0, (n, 1)) * along_max[:, None] * u
                off += rng.uniform(-0.12, 0.12, (n, 1)) * s[:, None] * nrm
                xy = exact_xy + frac * off
                ang = exact_ang + frac * rng.normal(0.0, 0.08, n)
            elif label == "to-groups":
                phi = rng.uniform(0.0, 2 * np.pi, n)
                dist = frac * rng.uniform(0.0, 0.25, n) * s
                xy = exact_xy + dist[:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
                ang = exact_ang + frac * rng.normal(0.0, 0.08, n)
            else:
                r = np.linalg.norm(exact_xy, axis=1, keepdims=True)
                inward = frac * rng.uniform(0.3, 1.0, n) * inward_max
                xy = exact_xy * (1.0 - inward[:, None] / np.maximum(r, 1e-9))
                ang = exact_ang + frac * rng.normal(0.0, 0.02, n)
            if keep is not None:
                xy[keep], ang[keep] = exact_xy[keep], exact_ang[keep]
            i, j = np.triu_indices(n, 1)
            if (corner_radius(xy, ang, s).max() <= edge
                    and square_gap(xy[i], ang[i], s[i], xy[j], ang[j], s[j]).min() >= SLOT_GAP_MIN_M
                    and self._reached(label, xy, ang)):
                return xy, ang
            frac *= 0.5
        return exact_xy.copy(), exact_ang.copy()

    # --- one goal --------------------------------------------------------------------------------------

    def goal(self, label: str) -> None:
        """Hesitate, lay out the goal, maybe gather (to-line), place the boxes in the work order
        (clearing the way as needed, slower as the layout fills), check it, maybe touch it up."""
        rng, hab, n = self.rng, self.hab, self.n
        self._hesitate()
        layout = {"to-line": self._line_layout, "to-wall": self._wall_layout, "to-groups": self._group_layout}[label]()
        for b, (q, a) in layout.stops.items():  # the rough gathering, fast, best effort
            route = self._route(b, q, a, legs=False)
            if route is not None and self._spot_free(b, q, a, self._places(layout, [c for c in range(n) if c != b])):
                self._move(b, route, hab.push_fast_mps, final=False)
                self._pause()
        pending = [b for b in layout.order if not self._in_place(b, layout)]
        # A box shoved aside for another waits until that one is in (else it would go straight back
        # into the way); the box the way was made for is pushed next.
        asleep: dict[int, int] = {}
        focus = -1
        cap = self.p.max_moves_per_box * n + 10
        moves = 0
        while pending:
            moves += 1
            if moves > cap:
                raise PlanningError(f"{label}: gave up after {cap} moves")
            progress = 1.0 - len(pending) / n
            cruise = hab.push_fast_mps + (hab.push_slow_mps - hab.push_fast_mps) * progress
            awake = [c for c in pending if c != focus and asleep.get(c, -1) not in pending]
            ranked = ([focus] if focus in pending else []) + awake
            ranked = ranked or list(pending)
            b = ranked[0]
            if rng.random() < hab.clear_prob:
                shoved = self._clear_near_way(b, layout, pending)
                if shoved >= 0:
                    asleep[shoved] = b
            moved = False
            for c in ranked[:4]:  # the next box, unless its way is blocked
                route = self._route(c, layout.xy[c], float(layout.ang[c]), legs=rng.random() < hab.legs_prob)
                if route is not None:
                    self._move(c, route, cruise, final=True)
                    pending.remove(c)
                    moved = True
                    break
            if not moved:
                freed = self._make_way(ranked, pending, layout)
                if freed is None:
                    raise PlanningError(f"{label}: box {b} is stuck")
                focus, shoved = freed
                asleep[shoved] = focus
            self._pause()
        if not self._reached(label):
            raise PlanningError(f"{label}: layout finished but the goal check fails")
        if rng.random() < hab.touchup_prob:
            self._touch_up(label, layout)

    def _places(self, layout: _Layout, boxes: list[int]) -> list[tuple[np.ndarray, float, float]]:
        return [(layout.xy[c], float(layout.ang[c]), float(self.side[c])) for c in boxes]

    def _in_place(self, b: int, layout: _Layout) -> bool:
        near = np.linalg.norm(self.xy[b] - layout.xy[b]) < MIN_PUSH_M
        return bool(near and abs(float(wrap_angle(self.ang[b] - equivalent_angle(self.ang[b], layout.ang[b])))) < 0.02)

    def _clear_near_way(self, b: int, layout: _Layout, pending: list[int]) -> int:
        """Shove aside a not yet placed box standing near box b's straight way to its place (or on it);
        -> the box shoved, -1 if none."""
        p0, p1 = self.xy[b], layout.xy[b]
        cand = [o for o in pending if o != b]
        if not cand:
            return -1
        dist = _segment_distance(self.xy[cand], p0, p1) - (self.h[b] + self.h[cand]) * SQRT2
        near = [o for o, d in zip(cand, dist, strict=True) if d < self.p.clear_reach_side * self.side[o]]
        if not near:
            return -1
        o = min(near, key=lambda i: float(np.linalg.norm(self.xy[i] - p0)))
        return o if self._shove_aside(o, p0, p1, b, self._places(layout, [c for c in pending if c != o])) else -1

    def _make_way(self, ranked: list[int], pending: list[int], layout: _Layout) -> tuple[int, int] | None:
        """Move one box off the place or the way of one of the first `ranked` boxes: -> (that box, the
        box moved), None if none can be. A placed box moved is pending again."""
        for strict in (True, False):  # at a pinch onto a place still to be filled (cleared again later)
            for b in ranked[:4]:
                for o in self._blockers(b, layout.xy[b], float(layout.ang[b]))[:4]:
                    places = self._places(layout, [c for c in pending if c != o] + [b] if strict else [b])
                    if self._shove_aside(o, self.xy[b], layout.xy[b], b, places):
                        if o not in pending:
                            pending.append(o)
                        return b, o
        return None

    def _touch_up(self, label: str, layout: _Layout) -> None:
        """Short, slow pushes of the boxes farthest off their exact places, each kept only if the goal
        still holds after it."""
        p = self.p
        off = np.linalg.norm(self.xy - layout.exact_xy, axis=1)
        worst = [int(b) for b in np.argsort(-off) if off[b] >= p.touchup_min_m]
        budget = int(self.rng.integers(p.touchup_boxes[0], p.touchup_boxes[1] + 1))
        for b in worst[:budget]:
            xy, ang = self.xy.copy(), self.ang.copy()
            xy[b], ang[b] = layout.exact_xy[b], float(equivalent_angle(self.ang[b], layout.exact_ang[b]))
            if not self._reached(label, xy, ang):
                continue
            path = _straight(self.xy[b], xy[b], float(self.ang[b]), float(ang[b]))
            if self._clear(b, path):
                self._push(b, path, self.hab.creep_mps)

    # --- the scene ---------------------------------------------------------------------------------------

    def run(self, goals: int) -> tuple[list[GoalSegment], np.ndarray]:
        self._stand(self._u(self.p.start_stand_s))
        return run_goals(self, goals, lambda: self._stand(self._u(self.p.goal_pause_s)))


def simulate_organizer_scene(
    *,
    seed: int,
    goals: int = 4,
    rate_hz: float = 10.0,
    boxes_per_color: int | tuple[int, int, int] = 3,
    arena_radius_m: float = 1.5,
    params: OrganizerParams | None = None,
) -> SceneTruth:
    """Simulate the organizer working through `goals` goals; same arguments, same truth.

    The first goal is random, each next one differs from the one before. Raises ConfigError on
    arguments out of range and PlanningError when a goal cannot be laid out or reached (rare;
    callers redraw with another seed)."""
    return simulate_built_scene(
        _Organizer, OrganizerParams, seed=seed, goals=goals, rate_hz=rate_hz, boxes_per_color=boxes_per_color,
        arena_radius_m=arena_radius_m, params=params,
    )
