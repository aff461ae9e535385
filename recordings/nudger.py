"""A second simulated person, the "nudger", pushing boxes toward a sequence of goals.

Before each goal the person wanders idly for a leg or two, then works box by box (usually the
nearest box whose slot is free): walks behind it, detouring around it rather than through it,
and pushes it along a curved path picked from a fan of arcs for its clearance from the other
boxes. A long push is often split into 2-3 nudges, the hands released and the person stepping
back and walking behind the box again between them; a push may pause midway with the hands
kept on. Now and then a box is misplaced (stopped short or off to one side) and corrected once
all the others are in place. A box sitting in another's slot is first moved aside into open
floor. Layouts: a compact line near the centre with boxes in their order along it, one
hexagonal cluster per colour, wall slots spread out by angle around each box's own bearing.
A goal ends with a check of the layout.

How it differs from `recordings.simulator`'s person: that one plans each push as one
continuous move (Hungarian-matched slots, straight or slightly bent paths, grid detours),
never splits a push, never misplaces a box, pauses between boxes but does not wander, and
spreads its lines over the whole chord. This module was written independently of it (ported
from a stand-alone script written from the task's description only), so that a model trained
on both persons does not learn one person's habits as if they were the goals' signature.

Unlike `recordings.simulator`, the person is stepped frame by frame at `rate_hz` (speeds,
turn rates and pauses in seconds), so another rate gives another, equally valid scene.
Every push pose is checked against every other box with the separating-axis gap on a path
sampled densely enough that no frame between checked poses can overlap.

Truth conventions (as `recordings.simulator`): a push runs from the last frame its box is
still at its start to the first frame it is at its end; a mid-push pause stays inside the
push, nudges are pushes of their own. A goal starts the frame after the previous goal's last
push ends (its idle wander belongs to it); `t_first_move_s` is its first push's start.
`NudgerParams.finished_goal_tail_s` moves each goal change later by a drawn pause, never past the
next goal's first push: `recordings.simulator` counts the pause after a finished layout to the
finished goal, and training on both persons wants one convention (`models.training`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from scipy.optimize import linear_sum_assignment

from pipeline.errors import ConfigError
from pipeline.records import COLORS, LABELS
from recordings.simulator import PlanningError, box_counts, check_scene_args
from recordings.truth import BoxSpec, GoalSegment, SceneTruth, TruePush
from recordings.world import WALL_THICKNESS_R, corner_radius, equivalent_angle, square_gap


@dataclass(frozen=True, slots=True)
class NudgerParams:
    """Habits and constants of the nudger (metres, seconds, radians; `_r` in arena radii).

    A pair is a range a value is drawn from uniformly: per scene for the person's habits
    (walk speed, the push speed range, the pause / nudge / misplace probabilities), per
    action otherwise. Distances in `person_scale` units (`body_offset_m`, `step_back_m`) are
    scaled by the person's size, 0.75-1.2 from the box size and the arena.
    """

    box_side_r: tuple[float, float] = (0.10, 0.16)  # nominal box side, drawn per scene
    box_side_spread: float = 0.04  # each box varies from the nominal side by up to this fraction
    walk_speed_mps: tuple[float, float] = (0.8, 1.3)
    walk_speed_jitter: float = 0.2  # each walk at the scene's speed times 1 +- this
    wander_speed_frac: tuple[float, float] = (0.4, 0.9)  # idle wander, fraction of the walk speed
    wander_legs: tuple[int, int] = (1, 2)
    wander_stand_s: tuple[float, float] = (0.3, 2.0)
    wander_radius_r: tuple[float, float] = (math.sqrt(0.05), math.sqrt(0.6))  # spots uniform over that ring
    start_stand_s: tuple[float, float] = (1.0, 3.0)
    push_speed_min_mps: tuple[float, float] = (0.2, 0.3)  # slowest push speed's lower end at R 0.8 m / 2 m
    push_speed_min_width_mps: float = 0.1
    push_speed_max_mps: tuple[float, float] = (0.45, 0.6)
    push_accel_mps2: tuple[float, float] = (0.6, 1.5)
    push_speed_wobble: float = 0.1
    push_speed_wobble_hz: tuple[float, float] = (0.5, 1.5)
    push_lateral_sd_m: float = 0.01  # person off the push line, per push
    pause_prob: tuple[float, float] = (0.2, 0.4)
    pause_min_path_m: float = 0.3
    pause_s: tuple[float, float] = (0.3, 1.5)
    nudge_prob: tuple[float, float] = (0.12, 0.25)
    nudge_min_path_m: float = 0.35
    nudge_cut_frac: tuple[float, float] = (0.25, 0.8)
    misplace_prob: tuple[float, float] = (0.15, 0.3)
    misplace_min_path_m: float = 0.3
    misplace_m: tuple[float, float] = (0.08, 0.15)
    misplace_turn_rad: float = 0.8  # sideways error within +- this of "short" (not on the wall)
    nearest_first_prob: float = 0.65
    box_turn_sd_rad: float = 0.4  # turn of a box pushed with no required orientation
    line_angle_sd_rad: float = 0.15
    wall_bearing_sd_rad: float = 0.15
    hands_on_s: tuple[float, float] = (0.15, 0.4)
    release_s: tuple[float, float] = (0.1, 0.3)
    after_push_s: tuple[float, float] = (0.1, 0.6)
    step_back_m: tuple[float, float] = (0.1, 0.25)  # times person_scale
    step_back_speed_mps: float = 0.6
    body_offset_m: float = 0.30  # person's centre to the pushed face, times person_scale
    turn_rate_rad_s: float = 5.0
    face_turn_rate_rad_s: float = 6.0
    push_turn_rate_rad_s: float = 3.0
    face_turn_max_s: float = 0.6
    stand_sway_sd_rad: float = 0.05  # heading jitter per frame while standing
    arc_bulge_max: float = 0.6  # sideways offset of a push arc's control point, fraction of its chord
    arc_count: int = 17
    in_place_m: float = 0.03  # a box this close to its slot is left alone
    wall_tol_m: float = 0.02  # the wall check's slack
    wall_margin_m: float = 0.004  # a wall slot's corners this far inside the floor edge
    line_radius_r: float = 0.82
    line_offset_r: float = 0.15
    line_spacing_side: tuple[float, float] = (1.15, 1.8)  # centre spacing on the line, in max sides
    wall_spacing_side: float = 1.6
    group_spacing_side: float = 1.45
    clearance_side: float = 0.03  # gap kept between boxes during pushes, in nominal sides
    end_hold_s: float = 1.5  # the scene ends this long after the last goal is reached
    # Seconds after a goal's last push that still count to it, drawn per goal change (capped at the
    # next goal's first push; the person's motion is the same either way). (0, 0): a goal ends
    # with its last push, as in the script this person was ported from.
    finished_goal_tail_s: tuple[float, float] = (0.0, 0.0)
    max_steps_per_goal: int = 200  # boxes placed or moved aside
    # A box moved aside this often within one goal means the blockers are being shuffled in a loop
    # (a crowded cluster can trade the same boxes back and forth): the goal is given up at once
    # rather than after max_steps_per_goal pushes.
    max_asides_per_box: int = 6

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                if len(v) != 2 or not all(isinstance(x, int | float) for x in v) or not 0 <= v[0] <= v[1]:
                    raise ConfigError(f"nudger.{f.name} must be a pair (min, max) with 0 <= min <= max, got {v!r}")
            elif not isinstance(v, int | float) or v < 0:
                raise ConfigError(f"nudger.{f.name} must be a number >= 0, got {v!r}")
        for key in ("nearest_first_prob", "pause_prob", "nudge_prob", "misplace_prob"):
            v = getattr(self, key)
            if max(np.atleast_1d(v)) > 1.0:
                raise ConfigError(f"nudger.{key} must be a probability, got {v!r}")


# --- geometry ---------------------------------------------------------------------------------


def _rot(v: np.ndarray, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _polar(r: float, a: float) -> np.ndarray:
    return np.array([r * math.cos(a), r * math.sin(a)])


def max_line_side_m(radius_m: float, n_boxes: int, p: NudgerParams) -> float:
    """Largest box side for which n boxes fit on the compact line at its tightest spacing,
    on the shortest chord the line planner may draw (offset `line_offset_r` from the centre)."""
    chord_half = radius_m * math.sqrt(p.line_radius_r**2 - p.line_offset_r**2)
    return chord_half / ((n_boxes - 1) * p.line_spacing_side[0] / 2 + 1)


def max_group_side_m(radius_m: float, counts: tuple[int, int, int], p: NudgerParams) -> float:
    """Largest box side for which three hexagonal clusters fit apart (by the groups check) at the
    smallest cluster radius the group planner may draw."""
    nmax = max(counts)
    ring = 0.5 if nmax == 2 else 1.0  # cluster reach beyond its centre, in slot spacings
    # centres at >= 0.85 (0.84 R - s - ring * sp), sqrt(3) of that apart; the clusters' facing
    # edges (<= ring * sp + s out) must stay 1.6 s apart, a margin over the check's 1.4 s.
    sp = p.group_spacing_side
    return 0.85 * 0.84 * math.sqrt(3) * radius_m / (0.85 * math.sqrt(3) * (1 + ring * sp) + 2 * (ring * sp + 1) + 1.6)


def draw_box_sides(
    rng: np.random.Generator, radius_m: float, counts: tuple[int, int, int], p: NudgerParams
) -> np.ndarray:
    """Box sides (N,): a nominal side per scene, capped so every layout fits, each box +- spread."""
    n = sum(counts)
    cap = min(max_line_side_m(radius_m, n, p), max_group_side_m(radius_m, counts, p)) / (1 + p.box_side_spread)
    hi = min(p.box_side_r[1] * radius_m, cap)
    lo = min(p.box_side_r[0] * radius_m, hi)
    nominal = rng.uniform(lo, hi)
    return nominal * (1 + rng.uniform(-p.box_side_spread, p.box_side_spread, n))


# --- goal checks (positions only) -------------------------------------------------------------


def is_line(xy: np.ndarray, side_m: np.ndarray, radius_m: float) -> bool:
    """All centres within half the smallest side of one straight line, centred near the middle."""
    c = xy.mean(axis=0)
    _, _, vt = np.linalg.svd(xy - c)
    return bool(np.abs((xy - c) @ vt[1]).max() < 0.5 * side_m.min() and np.linalg.norm(c) < 0.5 * radius_m)


def is_wall(xy: np.ndarray, side_m: np.ndarray, radius_m: float, tol_m: float = 0.02) -> bool:
    """Every box's outer face (along its bearing) within `tol_m` of the floor edge."""
    return bool(np.all(np.linalg.norm(xy, axis=1) + side_m / 2 > radius_m - tol_m))


def is_groups(xy: np.ndarray, side_m: np.ndarray, colors: list[str]) -> bool:
    """One compact cluster per colour, clusters apart, each box nearer its own cluster's centre."""
    cols = np.array(colors)
    smax = side_m.max()
    cents = {}
    for c in COLORS:
        idx = np.flatnonzero(cols == c)
        cen = xy[idx].mean(axis=0)
        if np.linalg.norm(xy[idx] - cen, axis=1).max() > 2.2 * smax:
            return False
        cents[c] = cen
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    if np.any(d[cols[:, None] != cols[None]] < 1.4 * smax):
        return False
    for i, ci in enumerate(cols):
        own = np.linalg.norm(xy[i] - cents[ci])
        if any(np.linalg.norm(xy[i] - cents[c]) < own + 0.6 * smax for c in COLORS if c != ci):
            return False
    return True


def goal_reached(label: str, xy: np.ndarray, side_m: np.ndarray, colors: list[str], radius_m: float) -> bool:
    if label == "to-line":
        return is_line(xy, side_m, radius_m)
    if label == "to-wall":
        return is_wall(xy, side_m, radius_m)
    return is_groups(xy, side_m, colors)


# --- the person -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Arc:
    """A push path sampled densely in arc length: `xy` (K,2) at `s` (K,), box angle `ang` (K,)."""

    xy: np.ndarray
    s: np.ndarray
    ang: np.ndarray

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def at(self, s_m: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Point, unit tangent and box angle at arc length s_m."""
        j = int(np.clip(np.searchsorted(self.s, s_m), 1, len(self.s) - 1))
        d = self.xy[j] - self.xy[j - 1]
        tan = d / max(float(np.linalg.norm(d)), 1e-12)
        xy = np.array([np.interp(s_m, self.s, self.xy[:, 0]), np.interp(s_m, self.s, self.xy[:, 1])])
        return xy, tan, float(np.interp(s_m, self.s, self.ang))


class _Nudger:
    """State of one scene: the boxes, the person, and the frames recorded so far."""

    def __init__(self, rng: np.random.Generator, p: NudgerParams, radius_m: float, rate_hz: float,
                 counts: tuple[int, int, int]) -> None:
        self.rng, self.p, self.R = rng, p, radius_m
        self.dt = 1.0 / rate_hz
        self.colors = [c for c, k in zip(COLORS, counts, strict=True) for _ in range(k)]
        self.n = len(self.colors)
        self.side = draw_box_sides(rng, radius_m, counts, p)
        nominal = float(self.side.mean())
        self.clear_m = p.clearance_side * nominal
        # Gap and corner radius change at most ~1.5x as fast as the pose along the path: this
        # spacing keeps every pose between checked ones clear of boxes and wall.
        self.step_m = min(self.clear_m / 2, 0.5 * p.wall_margin_m)
        self.scale = float(np.clip(0.5 * nominal / 0.25 + 0.5 * radius_m / 1.5, 0.75, 1.2))
        self.body_offset_m = p.body_offset_m * self.scale
        # Habits of this person for the whole scene.
        self.walk_v = rng.uniform(*p.walk_speed_mps)
        lo_a, lo_b = p.push_speed_min_mps
        lo = lo_a + (lo_b - lo_a) * float(np.clip((radius_m - 0.8) / 1.2, 0, 1))
        self.push_v = (rng.uniform(lo, lo + p.push_speed_min_width_mps), rng.uniform(*p.push_speed_max_mps))
        self.pause_prob = rng.uniform(*p.pause_prob)
        self.nudge_prob = rng.uniform(*p.nudge_prob)
        self.misplace_prob = rng.uniform(*p.misplace_prob)
        self.xy = self._initial_boxes()
        self.ang = rng.uniform(-math.pi, math.pi, self.n)
        self.person = _polar(0.7 * radius_m, rng.uniform(-math.pi, math.pi))
        self.heading = rng.uniform(-math.pi, math.pi)
        self.target = -1
        self.pushing = False
        self.frames: list[tuple[np.ndarray, np.ndarray, np.ndarray, float, int, bool]] = []
        self.pushes: list[tuple[int, int, int, np.ndarray, np.ndarray]] = []  # box, frame0, frame1, xy0, xy1

    def _initial_boxes(self) -> np.ndarray:
        """Scattered start positions, well apart and matching no goal yet."""
        rng, R = self.rng, self.R
        for _ in range(200):
            pts: list[np.ndarray] = []
            for i in range(self.n):
                for _ in range(500):
                    q = _polar(R * math.sqrt(rng.uniform(0.02, 0.62)), rng.uniform(-math.pi, math.pi))
                    if all(np.linalg.norm(q - pj) > 1.9 * max(self.side[i], self.side[j]) for j, pj in enumerate(pts)):
                        pts.append(q)
                        break
                else:
                    break
            if len(pts) == self.n:
                xy = np.array(pts)
                if not any(goal_reached(lb, xy, self.side, self.colors, R) for lb in LABELS):
                    return xy
        raise PlanningError("cannot scatter the boxes at the start")

    # ---- frames ----

    @property
    def frame(self) -> int:
        return len(self.frames)

    def record(self) -> None:
        self.frames.append((self.xy.copy(), self.ang.copy(), self.person.copy(), self.heading, self.target,
                            self.pushing))

    def turn_to(self, a: float, rate: float) -> None:
        m = rate * self.dt
        self.heading = _wrap(self.heading + max(-m, min(m, _wrap(a - self.heading))))

    def stand(self, duration_s: float) -> None:
        for _ in range(max(1, int(round(duration_s / self.dt)))):
            self.turn_to(self.heading + self.rng.normal(0, self.p.stand_sway_sd_rad), self.p.turn_rate_rad_s)
            self.record()

    def _on_floor(self, q: np.ndarray) -> np.ndarray:
        r = float(np.linalg.norm(q))
        return q * (self.R / r) if r > self.R else q

    def walk_to(self, q: np.ndarray, v: float | None = None, backwards: bool = False) -> None:
        j = self.p.walk_speed_jitter
        v = self.walk_v * self.rng.uniform(1 - j, 1 + j) if v is None else v
        q = self._on_floor(np.asarray(q, dtype=float))
        while True:
            d = q - self.person
            length = float(np.linalg.norm(d))
            if length < 1e-3:
                break
            self.person = self.person + d / length * min(length, v * self.dt)
            if not backwards:
                self.turn_to(math.atan2(d[1], d[0]), self.p.turn_rate_rad_s)
            self.record()

    def walk_around_box(self, q: np.ndarray, i: int) -> None:
        """Walk to q, by a waypoint beside box i when the straight way would cross it."""
        b = self.xy[i]
        d = q - self.person
        length2 = float(d @ d)
        if length2 > 1e-12:
            t = float(np.clip((b - self.person) @ d / length2, 0, 1))
            off = self.person + t * d - b
            clear = 0.75 * self.side[i] + 0.22 * self.scale
            if np.linalg.norm(off) < clear and 0.05 < t < 0.95:
                if np.linalg.norm(off) < 1e-6:
                    off = np.array([-d[1], d[0]])
                self.walk_to(b + off / np.linalg.norm(off) * clear * 1.3)
        self.walk_to(q)

    # ---- push paths ----

    def _arc(self, a: np.ndarray, b: np.ndarray, bulge: float, a0: float, a1: float) -> _Arc:
        """Quadratic Bezier from a to b bulging sideways by `bulge` chords; the box turns from a0 to
        a1 early in the push (fraction^0.8) so it arrives square."""
        d = b - a
        chord = float(np.linalg.norm(d))
        c = (a + b) / 2 + np.array([-d[1], d[0]]) * bulge
        u = np.linspace(0, 1, max(16, int(3 * chord * (1 + abs(bulge)) / self.step_m)))[:, None]
        pts = (1 - u) ** 2 * a + 2 * (1 - u) * u * c + u**2 * b
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        s = np.linspace(0, cum[-1], max(2, int(np.ceil(cum[-1] / self.step_m)) + 1))
        xy = np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])
        frac = s / max(cum[-1], 1e-12)
        return _Arc(xy, s, a0 + (a1 - a0) * frac**0.8)

    def _arc_is_clear(self, i: int, arc: _Arc) -> bool:
        """Box i along `arc` keeps `clear_m` from every other box and half the wall slots' margin
        from the floor edge (their corners sit at the full margin)."""
        if self.R - corner_radius(arc.xy, arc.ang, self.side[i]).max() < 0.5 * self.p.wall_margin_m:
            return False
        others = np.array([j for j in range(self.n) if j != i], dtype=int)
        d = np.linalg.norm(arc.xy[:, None] - self.xy[others][None], axis=-1)
        ks, js = np.nonzero(d < (self.side[i] + self.side[others]) / math.sqrt(2) + 2 * self.clear_m)
        if not len(ks):
            return True
        oj = others[js]
        gap = square_gap(arc.xy[ks], arc.ang[ks], self.side[i], self.xy[oj], self.ang[oj], self.side[oj])
        return bool(gap.min() >= self.clear_m)

    def choose_arc(self, i: int, goal: np.ndarray, a1: float) -> _Arc | None:
        """The arc with the most room (capped: beyond a few cm any will do), gently curved
        preferred, a little whim; None when every arc hits a box or the wall."""
        a = self.xy[i].copy()
        best, best_score = None, -math.inf
        bulges = np.linspace(-self.p.arc_bulge_max, self.p.arc_bulge_max, self.p.arc_count)
        for bulge in self.rng.permutation(bulges):
            arc = self._arc(a, goal, float(bulge), float(self.ang[i]), a1)
            if not self._arc_is_clear(i, arc):
                continue
            others = [j for j in range(self.n) if j != i]
            dd = np.linalg.norm(arc.xy[::8, None] - self.xy[others][None], axis=2)
            room = float((dd - 0.75 * (self.side[i] + self.side[others])[None]).min())
            score = min(room, 0.05) - 0.02 * abs(bulge) + self.rng.uniform(0, 0.01)
            if score > best_score:
                best, best_score = arc, score
        return best

    # ---- pushing ----

    def end_angle(self, i: int, final_angle: float | None) -> float:
        if final_angle is None:
            return float(self.ang[i] + self.rng.normal(0, self.p.box_turn_sd_rad))
        return float(equivalent_angle(self.ang[i], final_angle))

    def push(self, i: int, goal: np.ndarray, final_angle: float | None = None, *, allow_pause: bool = True,
             allow_nudge: bool = True) -> bool:
        """Push box i to `goal` along a clear arc, a long one maybe in 2-3 nudges; when no arc is
        clear, in two pushes by a spot in front of the goal. False when neither is clear."""
        rng, p = self.rng, self.p
        goal = np.asarray(goal, dtype=float)
        a1 = self.end_angle(i, final_angle)
        arc = self.choose_arc(i, goal, a1)
        arcs = [arc] if arc is not None else self._staged_arcs(i, goal, a1)
        if not arcs:
            return False
        for k, arc in enumerate(arcs):
            total = arc.length_m
            if total < 0.01:
                continue
            pieces = 1
            if allow_nudge and k == 0 and total > p.nudge_min_path_m and rng.random() < self.nudge_prob:
                pieces = int(rng.integers(2, 4))
            cuts = np.sort(rng.uniform(*p.nudge_cut_frac, pieces - 1)) * total
            bounds = [0.0, *cuts, total]
            for s0, s1 in zip(bounds[:-1], bounds[1:], strict=True):
                self._push_piece(i, arc, s0, s1, allow_pause)
        self.target = -1
        return True

    def _staged_arcs(self, i: int, goal: np.ndarray, a1: float) -> list[_Arc]:
        """Two arcs for box i: to a spot a side or two in front of `goal` (turning it there), then
        straight in; the nearest such spot first. [] when none is clear.

        The script this was ported from pushed through other boxes when no arc was clear; a tight
        slot (between neighbours on a line or in a cluster) can only be entered straight."""
        a = self.xy[i].copy()
        spots = [goal + _polar(k * self.side[i], a1 + m * math.pi / 4) for k in (1.2, 2.0) for m in range(8)]
        spots.sort(key=lambda q: float(np.linalg.norm(q - a) + np.linalg.norm(goal - q)))
        for q in spots[:8]:
            last = self._arc(q, goal, 0.0, a1, a1)
            if not self._arc_is_clear(i, last):
                continue
            first = self.choose_arc(i, q, a1)
            if first is not None:
                return [first, last]
        return []

    def _behind(self, i: int, tan: np.ndarray) -> np.ndarray:
        return self.xy[i] - tan * (self.side[i] / 2 + self.body_offset_m)

    def _push_piece(self, i: int, arc: _Arc, s0: float, s1: float, allow_pause: bool) -> None:
        """One hand contact: get behind the box, hands on, push from s0 to s1 (maybe pausing), let go."""
        rng, p = self.rng, self.p
        _, tan, _ = arc.at(s0 + 1e-4)
        self.target = i
        self.walk_around_box(self._behind(i, tan) + rng.normal(0, 0.01, 2), i)
        facing = math.atan2(tan[1], tan[0])
        for _ in range(int(p.face_turn_max_s / self.dt)):
            self.turn_to(facing, p.face_turn_rate_rad_s)
            self.record()
            if abs(_wrap(facing - self.heading)) < 0.05:
                break
        self.pushing = True
        self.stand(rng.uniform(*p.hands_on_s))
        vmax = rng.uniform(*self.push_v)
        acc = rng.uniform(*p.push_accel_mps2)
        pause_at, pause_s = None, 0.0
        if allow_pause and s1 - s0 > p.pause_min_path_m and rng.random() < self.pause_prob:
            pause_at = s0 + (s1 - s0) * rng.uniform(0.3, 0.7)
            pause_s = rng.uniform(*p.pause_s)
        lateral = rng.normal(0, p.push_lateral_sd_m)
        wobble_hz = rng.uniform(*p.push_speed_wobble_hz)
        frame0, xy0 = self.frame - 1, self.xy[i].copy()
        s, v = s0, 0.0
        while s < s1 - 1e-4:
            stop_at = pause_at if pause_at is not None else s1
            v_brake = math.sqrt(max(0.0, 2 * acc * (stop_at - s)))
            wobble = 1 + p.push_speed_wobble * math.sin(self.frame * self.dt * 2 * math.pi * wobble_hz)
            v = min(vmax * wobble, v + acc * self.dt, max(v_brake, 0.02))
            s = min(s + v * self.dt, stop_at)
            self.xy[i], tan, self.ang[i] = arc.at(s)
            self.person = self._on_floor(self._behind(i, tan) + np.array([-tan[1], tan[0]]) * lateral)
            self.turn_to(math.atan2(tan[1], tan[0]), p.push_turn_rate_rad_s)
            self.record()
            if pause_at is not None and s >= pause_at - 1e-9:
                pause_at, v = None, 0.0
                self.stand(pause_s)  # hands stay on: still one push
        self.pushes.append((i, frame0, self.frame - 1, xy0, self.xy[i].copy()))
        self.stand(rng.uniform(*p.release_s))
        self.pushing = False
        self.walk_to(self.person - tan * rng.uniform(*p.step_back_m) * self.scale, v=p.step_back_speed_mps,
                     backwards=True)
        self.stand(rng.uniform(*p.after_push_s))

    # ---- goal layouts ----

    def line_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """A compact line across the middle, boxes kept in their order along it: (N,2), angles (N,)."""
        R, n, rng, p = self.R, self.n, self.rng, self.p
        smax = self.side.max()
        tight, loose = p.line_spacing_side
        best = None
        for _ in range(24):
            th = rng.uniform(0, math.pi)
            u = np.array([math.cos(th), math.sin(th)])
            c = rng.uniform(-p.line_offset_r, p.line_offset_r) * R
            half = math.sqrt((p.line_radius_r * R) ** 2 - c**2) - smax
            half_used = min(half, (n - 1) * loose * smax / 2)
            if half_used < (n - 1) * tight * smax / 2:
                continue
            order = np.argsort(self.xy @ u)
            ts = np.linspace(-half_used, half_used, n) + rng.uniform(-1, 1) * (half - half_used)
            slots = np.empty((n, 2))
            slots[order] = np.array([-u[1], u[0]]) * c + u[None] * ts[:, None]
            cost = float(np.linalg.norm(slots - self.xy, axis=1).sum())
            if best is None or cost < best[0]:
                best = (cost, slots, th, order)
        if best is None:
            raise PlanningError("to-line: the line does not fit")
        _, slots, th, order = best
        pairs = np.array([order[:-1], order[1:]])  # neighbours along the line
        return slots, th + self._skew_that_fits(slots, np.full(n, th), rng.normal(0, p.line_angle_sd_rad, n), pairs)

    def _skew_that_fits(self, slots: np.ndarray, base: np.ndarray, skew: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        """The boxes' skew from `base` (N,), shrunk until the slot pairs (2,M) clear each other:
        in a tight layout the person squares the boxes up more (the original script let them
        overlap there)."""
        a, b, s = pairs[0], pairs[1], self.side
        for _ in range(12):
            ang = base + skew
            if square_gap(slots[a], ang[a], s[a], slots[b], ang[b], s[b]).min() >= 2 * self.clear_m:
                return skew
            skew = skew * 0.7
        return np.zeros_like(skew)

    def wall_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """Slots against the wall near each box's own bearing, pushed apart until they do not touch."""
        n, p = self.n, self.p
        rc = np.sqrt(self.R**2 - self.side**2 / 4) - self.side / 2 - p.wall_margin_m
        phi = np.arctan2(self.xy[:, 1], self.xy[:, 0]) + self.rng.normal(0, p.wall_bearing_sd_rad, n)
        gap = p.wall_spacing_side * self.side.max() / rc.min()
        order = np.argsort(phi)
        ph = phi[order].copy()
        for _ in range(200):
            moved = False
            for k in range(n):
                nxt = ph[(k + 1) % n] + (2 * math.pi if k == n - 1 else 0)
                if nxt - ph[k] < gap:
                    d = (gap - (nxt - ph[k])) / 2 + 1e-4
                    ph[k] -= d
                    ph[(k + 1) % n] += d
                    moved = True
            if not moved:
                break
        else:
            raise PlanningError("to-wall: the wall slots do not spread apart")
        phi[order] = ph
        return np.column_stack([rc * np.cos(phi), rc * np.sin(phi)]), phi

    def group_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """One hexagonal cluster per colour, the clusters 120 degrees apart: (N,2), angles (N,).

        The boxes of a cluster are squared to its lattice (the original script left them at any
        angle, which leaves no room to push a box in between its neighbours without touching them)."""
        R, n, rng, p = self.R, self.n, self.rng, self.p
        smax = self.side.max()
        sp = p.group_spacing_side * smax
        hexes = np.array([[0.0, 0.0]] + [_polar(sp, k * math.pi / 3) for k in range(6)])
        cols = np.array(self.colors)
        members = [np.flatnonzero(cols == c) for c in COLORS]
        nmax = max(len(m) for m in members)
        best = None
        for _ in range(12):
            base = rng.uniform(-math.pi, math.pi)
            rad = rng.uniform(0.85, 1.0) * (0.84 * R - smax - (0.5 * sp if nmax == 2 else sp))
            centres = [_polar(rad, base + k * 2 * math.pi / 3 + rng.normal(0, 0.1)) for k in range(3)]
            for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
                slots, facing = np.zeros((n, 2)), np.zeros(n)
                cost = 0.0
                for ci, idx in enumerate(members):
                    turn = rng.uniform(0, math.pi / 3)
                    cluster = np.array([_rot(h, turn) for h in hexes[: len(idx)]])
                    cluster += centres[perm[ci]] - cluster.mean(axis=0)
                    dist = np.linalg.norm(self.xy[idx][:, None] - cluster[None], axis=-1)
                    rows, which = linear_sum_assignment(dist)
                    slots[idx[rows]] = cluster[which]
                    facing[idx] = turn
                    cost += float(dist[rows, which].sum())
                too_far = np.linalg.norm(slots, axis=1).max() > 0.85 * R - smax
                if too_far or not is_groups(slots, self.side, self.colors):
                    continue
                if best is None or cost < best[0]:
                    best = (cost, slots, facing)
        if best is None:
            raise PlanningError("to-groups: the clusters do not fit")
        _, slots, facing = best
        pairs = np.array([(a, b) for idx in members for a in idx for b in idx if a < b]).T
        return slots, facing + self._skew_that_fits(slots, facing, rng.normal(0, p.line_angle_sd_rad, n), pairs)

    # ---- goals ----

    def wander(self) -> None:
        p = self.p
        for _ in range(int(self.rng.integers(p.wander_legs[0], p.wander_legs[1] + 1))):
            r_lo, r_hi = p.wander_radius_r
            q = _polar(self.R * math.sqrt(self.rng.uniform(r_lo**2, r_hi**2)), self.rng.uniform(-math.pi, math.pi))
            self.walk_to(q, v=self.walk_v * self.rng.uniform(*p.wander_speed_frac))
            self.stand(self.rng.uniform(*p.wander_stand_s))

    def _slot_blockers(self, i: int, slot: np.ndarray, angle: float | None) -> list[int]:
        """Boxes overlapping box i's slot, worst first (a slot of no set angle counts its circumcircle)."""
        others = np.array([j for j in range(self.n) if j != i], dtype=int)
        if angle is None:
            gap = np.linalg.norm(self.xy[others] - slot, axis=1) - (
                self.side[i] / math.sqrt(2) + self.side[others] / math.sqrt(2))
        else:
            gap = square_gap(slot, angle, self.side[i], self.xy[others], self.ang[others], self.side[others])
        bad = np.flatnonzero(gap < self.clear_m)
        return [int(others[k]) for k in bad[np.argsort(gap[bad])]]

    def _path_blockers(self, i: int, goal: np.ndarray, a1: float) -> list[int]:
        """Boxes the straight push of box i to `goal` would hit, nearest along the way first."""
        arc = self._arc(self.xy[i], goal, 0.0, float(self.ang[i]), a1)
        hits = []
        for j in range(self.n):
            if j == i:
                continue
            gap = square_gap(arc.xy, arc.ang, self.side[i], self.xy[j], self.ang[j], self.side[j])
            bad = np.flatnonzero(gap < self.clear_m)
            if len(bad):
                hits.append((int(bad[0]), j))
        return [j for _, j in sorted(hits)]

    def move_aside(self, j: int, slots: np.ndarray) -> bool:
        """Push box j out of the way: into the most open floor, else a side or two off its spot."""
        rng = self.rng
        far = [_polar(self.R * math.sqrt(rng.uniform(0.02, 0.55)), rng.uniform(-math.pi, math.pi)) for _ in range(200)]
        near = [self.xy[j] + _polar(k * self.side[j], a) for k in (1.5, 2.5)
                for a in rng.uniform(0, 2 * math.pi) + np.arange(8) * math.pi / 4]

        def room(q: np.ndarray) -> float:
            return min(np.linalg.norm(np.delete(self.xy, j, axis=0) - q, axis=1).min(),
                       np.linalg.norm(slots - q, axis=1).min())

        far.sort(key=room, reverse=True)
        near.sort(key=room, reverse=True)
        return any(self.push(j, q) for q in far[:4] + near[:8])

    def _clear_way(self, order: list[int], slots: np.ndarray, angles: np.ndarray) -> tuple[int, int] | None:
        """Move aside one box blocking the straight way of a box in `order`: (that box, the moved one)."""
        for i in order:
            for blocker in self._path_blockers(i, slots[i], float(equivalent_angle(self.ang[i], angles[i])))[:2]:
                if self.move_aside(blocker, slots):
                    return i, blocker
        return None

    def run_goal(self, label: str) -> None:
        rng, p = self.rng, self.p
        self.wander()
        slots, angles = {"to-line": self.line_slots, "to-wall": self.wall_slots, "to-groups": self.group_slots}[label]()

        def angle_of(i: int) -> float:
            return float(angles[i])

        def at_wall(i: int) -> bool:
            return bool(np.linalg.norm(self.xy[i]) + self.side[i] / 2 > self.R - p.wall_tol_m)

        pending = [i for i in range(self.n)
                   if np.linalg.norm(slots[i] - self.xy[i]) > p.in_place_m or (label == "to-wall" and not at_wall(i))]
        to_correct: list[int] = []
        correcting = False
        asides = [0] * self.n

        def moved_aside(j: int) -> None:
            asides[j] += 1
            if asides[j] > p.max_asides_per_box:
                raise PlanningError(f"{label}: box {j} moved aside {asides[j]} times, the blockers go round in a loop")
            if j not in pending:
                pending.append(j)

        for _ in range(p.max_steps_per_goal):
            if not pending:
                if not to_correct:
                    break
                pending, to_correct, correcting = to_correct, [], True
            free = [i for i in pending if not self._slot_blockers(i, slots[i], angle_of(i))]
            if not free:
                # Every open slot is taken by some box: move one such box aside first.
                i = pending[0]
                blocker = self._slot_blockers(i, slots[i], angle_of(i))[0]
                if not self.move_aside(blocker, slots):
                    raise PlanningError(f"{label}: cannot move box {blocker} out of box {i}'s slot")
                moved_aside(blocker)
                continue
            near_first = rng.random() < p.nearest_first_prob
            by_whim = [free[k] for k in rng.permutation(len(free))]
            nearest = sorted(free, key=lambda j: float(np.linalg.norm(self.xy[j] - self.person)))
            order = nearest if near_first else by_whim
            for i in order:  # a box with no clear arc now waits for the others
                goal = None if correcting else self._maybe_misplaced(i, slots, label)
                if goal is not None and self.push(i, goal, angle_of(i)):
                    to_correct.append(i)
                    break
                if self.push(i, slots[i], angle_of(i), allow_nudge=not correcting):
                    break
            else:
                # No free box has a clear arc: move a box in the way of one, then push that one at once
                # (the nearest-first habit would otherwise refill the gap first).
                freed = self._clear_way(order[:3], slots, angles)
                if freed is None:
                    raise PlanningError(f"{label}: no clear push for any of boxes {order[:3]}")
                i, moved = freed
                moved_aside(moved)
                if not self.push(i, slots[i], angle_of(i), allow_nudge=not correcting):
                    continue
            pending.remove(i)
        else:
            raise PlanningError(f"{label}: not reached within {p.max_steps_per_goal} pushes")
        if not goal_reached(label, self.xy, self.side, self.colors, self.R):
            raise PlanningError(f"{label}: layout check failed after its pushes")

    def _maybe_misplaced(self, i: int, slots: np.ndarray, label: str) -> np.ndarray | None:
        """A wrong spot for box i (short of its slot, or off sideways) by habit, else None."""
        rng, p = self.rng, self.p
        if rng.random() >= self.misplace_prob or self.n <= 2:
            return None
        d = slots[i] - self.xy[i]
        length = float(np.linalg.norm(d))
        if length <= p.misplace_min_path_m:
            return None
        err = -d / length * rng.uniform(*p.misplace_m)
        goal = slots[i] + (err if label == "to-wall" else _rot(err, rng.uniform(-p.misplace_turn_rad,
                                                                                 p.misplace_turn_rad)))
        need = 0.6 * (self.side[i] + self.side) + 0.02
        others = np.arange(self.n) != i
        if np.any((np.linalg.norm(self.xy - goal, axis=1) <= need)[others]) or np.any(
                (np.linalg.norm(slots - goal, axis=1) <= need)[others]):
            return None
        return goal

    # ---- truth ----

    def truth(self, seed: int, rate_hz: float, segments: list[tuple[str, int, int, int]]) -> SceneTruth:
        """Frames up to `end_hold_s` after the last goal; segments are (label, frame0, first_move, frame1)."""
        n_frames = segments[-1][3] + int(round(self.p.end_hold_s * rate_hz))
        while self.frame < n_frames:
            self.stand(self.dt)
        frames = self.frames[:n_frames]
        t = np.arange(n_frames) / rate_hz
        starts = np.array([0] + [seg[3] for seg in segments[:-1]])
        ends = [*starts[1:] / rate_hz, float(t[-1])]
        goal_index = np.searchsorted(starts, np.arange(n_frames), side="right") - 1
        return SceneTruth(
            seed=int(seed),
            rate_hz=float(rate_hz),
            arena_radius_m=float(self.R),
            wall_thickness_m=float(WALL_THICKNESS_R * self.R),
            boxes=[BoxSpec(i, c, float(s)) for i, (c, s) in enumerate(zip(self.colors, self.side, strict=True))],
            t_s=t,
            box_xy_m=np.array([f[0] for f in frames]),
            box_angle_rad=np.array([f[1] for f in frames]),
            person_xy_m=np.array([f[2] for f in frames]),
            person_heading_rad=np.array([f[3] for f in frames]),
            person_target_box=np.array([f[4] for f in frames], dtype=int),
            pushing=np.array([f[5] for f in frames], dtype=bool),
            goal_index=goal_index.astype(int),
            goal_segments=[
                GoalSegment(label, float(k0 / rate_hz), float(t1), float(k_move / rate_hz))
                for (label, _, k_move, _), k0, t1 in zip(segments, starts, ends, strict=True)
            ],
            pushes=[
                TruePush(i, k0 / rate_hz, k1 / rate_hz, tuple(map(float, a)), tuple(map(float, b)))
                for i, k0, k1, a, b in self.pushes
            ],
        )


# --- public API -------------------------------------------------------------------------------


def simulate_nudger_scene(
    *,
    seed: int,
    goals: int = 4,
    rate_hz: float = 10.0,
    boxes_per_color: int | tuple[int, int, int] = 3,
    arena_radius_m: float = 1.5,
    params: NudgerParams | None = None,
) -> SceneTruth:
    """Simulate the nudger through `goals` consecutive goals; same arguments, same truth.

    The first goal is random, each next one differs from the one before. Raises ConfigError
    on arguments out of range and PlanningError when a goal cannot be laid out or reached
    (rare; callers redraw with another seed).
    """
    check_scene_args(goals=goals, rate_hz=rate_hz, arena_radius_m=arena_radius_m)
    counts = box_counts(boxes_per_color)
    p = params if params is not None else NudgerParams()
    if not isinstance(p, NudgerParams):
        raise ConfigError(f"params must be NudgerParams, got {type(p).__name__}")
    rng = np.random.default_rng(seed)
    sim = _Nudger(rng, p, float(arena_radius_m), float(rate_hz), counts)
    sim.stand(rng.uniform(*p.start_stand_s))
    segments: list[tuple[str, int, int, int]] = []
    label = None
    for _ in range(goals):
        label = [lb for lb in LABELS if lb != label][int(rng.integers(2 if label else 3))]
        frame0, n_pushes = sim.frame, len(sim.pushes)
        sim.run_goal(label)
        done = sim.pushes[n_pushes:]
        # The frame after the goal's last push ends is the next goal's first.
        first_move, end = (done[0][1], done[-1][2] + 1) if done else (frame0, sim.frame)
        segments.append((label, frame0, first_move, end))
    return sim.truth(seed, float(rate_hz), _with_tails(segments, p.finished_goal_tail_s, seed, float(rate_hz)))


_TAIL_STREAM = 1  # the tails' draws: a stream of their own, so the scene is the same with or without them


def _with_tails(
    segments: list[tuple[str, int, int, int]], tail_s: tuple[float, float], seed: int, rate_hz: float
) -> list[tuple[str, int, int, int]]:
    """Segments (label, frame0, first_move, end) with each end but the last moved `tail_s` later
    (drawn), at most to the next goal's first push."""
    if tail_s[1] <= 0.0:
        return segments
    rng = np.random.default_rng((int(seed), _TAIL_STREAM))
    out = list(segments)
    for k in range(len(out) - 1):
        label, frame0, first_move, end = out[k]
        next_first_move = out[k + 1][2]
        end = max(end, min(end + int(round(rng.uniform(*tail_s) * rate_hz)), next_first_move))
        out[k] = (label, frame0, first_move, end)
    return out
