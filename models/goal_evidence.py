"""Goal evidence (the E block): what the person's pushes say about the goal, kept between pushes.

Three kinds of evidence, all causal (they use the snapshots up to now only):

- Which goal was just finished. A new goal starts only when the previous one is complete, and it is
  never the same goal. So a push that starts while the boxes satisfy goal g ("left g") is strong
  evidence against g, from the very first push of the new goal. The configuration a push started
  from is rebuilt exactly from the current positions by moving the boxes of that push and of every
  later push back to where those pushes started (boxes move only while pushed).
- What the latest push did (the push in progress, else the last finished one, so the evidence
  persists while the person walks to the next box): its gain toward the wall, toward the nearest
  like-coloured box, whether it now rests by the wall, by a like-coloured box, by a box of another
  colour, and how far it is from the line through the other boxes placed since the last goal change.
- How consistent the current episode is (the boxes pushed since the last "left a complete
  configuration" event, i.e. the boxes placed for the current goal): the fraction of them at the
  wall, beside a like-coloured box, beside a box of another colour, on one line.

Completion tests, in arena radii (the thresholds are the study's, see `models.features`):
to-wall: every box within eps_wall of the wall; to-line: every box within eps_line of the
total-least-squares line of all boxes (N >= 3); to-groups: every colour's boxes connected by
same-colour neighbours at most eps_group apart.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import chain

from pipeline.records import LABELS, SceneSnapshot

GOALS: tuple[str, ...] = LABELS  # ("to-line", "to-wall", "to-groups")
_LINE, _WALL, _GROUPS = 0, 1, 2

EVIDENCE_NAMES: tuple[str, ...] = (
    *(f"e_frac_{g}" for g in GOALS),  # completion fraction of the configuration at rest
    *(f"e_left_{g}" for g in GOALS),  # the last push that left a complete configuration left goal g
    "e_left_recency",  # 1 / (1 + pushes since that push); 0 before any
    *(f"e_push_left_{g}" for g in GOALS),  # the latest push started from a complete configuration of g
    "e_push_active",  # the latest push is still in progress
    "e_push_wall_gain_r",  # wall distance at its start minus now
    "e_push_like_gain_r",  # distance to the nearest like-coloured box at its start minus now
    "e_push_at_wall",  # now within eps_wall of the wall
    "e_push_by_like",  # now within eps_group of a like-coloured box
    "e_push_by_unlike",  # now within eps_group of a box of another colour
    "e_push_on_line",  # now within eps_line of the line through the other episode boxes (>= 2 of them)
    "e_push_line_dist_r",  # distance to that line (0 when there is none)
    "e_push_like_dist_r",  # now: distance to the nearest like-coloured box (capped at 1)
    "e_push_unlike_dist_r",  # now: distance to the nearest box of another colour (capped at 1)
    "e_ep_count",  # episode boxes / all boxes
    "e_ep_wall",  # fraction of episode boxes at the wall
    "e_ep_like",  # ... beside a like-coloured box
    "e_ep_unlike",  # ... beside a box of another colour
    "e_ep_line",  # ... within eps_line of the episode boxes' line (>= 3 of them, else 0)
    "e_ep_like_dist_r",  # mean distance of episode boxes to their nearest like-coloured box (capped at 1)
    "e_ep_unlike_dist_r",  # ... to their nearest box of another colour (capped at 1)
    # From the current positions (not push events), so a completion is seen when the last box arrives:
    *(f"e_now_{g}" for g in GOALS),  # goal g is complete now
    *(f"e_done_{g}" for g in GOALS),  # the goals complete at the latest completion onset
    "e_started",  # a push started after that onset: the person is on a new goal
    *(f"e_gone_{g}" for g in GOALS),  # e_done_g and e_started: the new goal is not g
    "e_since_wall",  # boxes pushed since that onset: fraction now at the wall
    "e_since_grouped",  # ... fraction beside a like box with no unlike box nearly as close
    "e_since_count",  # ... their number / all boxes
    "e_since_any",  # 1 when any box was pushed since that onset
)
_N_EP = 7  # episode entries, just before the _N_NOW current-position entries
_N_NOW = 14
# Completion is re-tested only once some box has moved this far (arena radii) since the last test:
# the tests' thresholds are 0.09 r and more, and resting boxes jitter by about a millimetre.
_RETEST_MOVE_R = 0.005

_NO_BOX_DIST_R = 2.0  # an arena diameter: farther than any two boxes can be
_TINY = 1e-12


@dataclass(frozen=True, slots=True)
class Thresholds:
    """The completion and closeness thresholds, arena radii."""

    eps_group_r: float
    eps_wall_r: float
    eps_line_r: float


# --- pure geometry ----------------------------------------------------------------------------------


def wall_dist(x: float, y: float) -> float:
    """Distance of a point (arena radii) to the wall, 0 outside the arena."""
    return max(1.0 - math.hypot(x, y), 0.0)


def line_fit(xs: Sequence[float], ys: Sequence[float]) -> tuple[float, float, float, float]:
    """Points (N >= 1) -> total-least-squares line (centroid x, y, unit normal x, y).

    The line runs along the principal axis of the scatter, at theta = atan2(2 Sxy, Sxx - Syy) / 2.
    """
    n = len(xs)
    mx = sum(xs) / n
    my = sum(ys) / n
    sxx = syy = sxy = 0.0
    for x, y in zip(xs, ys, strict=True):
        dx, dy = x - mx, y - my
        sxx += dx * dx
        syy += dy * dy
        sxy += dx * dy
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    return mx, my, -math.sin(theta), math.cos(theta)


def line_fraction(xs: Sequence[float], ys: Sequence[float], eps_r: float) -> float:
    """Fraction of N >= 3 points within eps_r of a line fitted to them robustly (0 for N < 3).

    A plain total-least-squares fit is pulled off the line by one box elsewhere (the box being
    placed last), so the fit is repeated on the points within eps_r of the previous fit (twice; the
    inliers of a line never leave it), keeping the best count.
    """
    n = len(xs)
    if n < 3:
        return 0.0
    best = 0
    px, py = xs, ys
    for _ in range(3):
        mx, my, nx, ny = line_fit(px, py)
        inside = [abs((x - mx) * nx + (y - my) * ny) <= eps_r for x, y in zip(xs, ys, strict=True)]
        count = sum(inside)
        best = max(best, count)
        if count < 2 or count == len(px):
            break
        px = [x for x, k in zip(xs, inside, strict=True) if k]
        py = [y for y, k in zip(ys, inside, strict=True) if k]
    return best / n


# A box of a finished colour group has its own colour's nearest box about one box side away and the
# other colours' at least about three sides (groups are set apart); on a line both sit one slot
# away. Requiring the nearest unlike box to be this much farther than the nearest like one tells
# the two apart without an absolute distance.
GROUP_SEPARATION = 1.5


def group_fraction(xs: Sequence[float], ys: Sequence[float], cs: Sequence[int], eps_r: float) -> float:
    """Fraction of boxes that are grouped: in their colour's largest same-colour cluster (neighbours
    <= eps_r apart) and with no box of another colour within GROUP_SEPARATION x their nearest like box.

    1.0 exactly when every colour forms one connected cluster set apart from the others (a colour
    with one box counts as one cluster).
    """
    n = len(xs)
    if n == 0:
        return 0.0
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    e2 = eps_r * eps_r
    like_d2 = [math.inf] * n
    unlike_d2 = [math.inf] * n
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = xs[i] - xs[j], ys[i] - ys[j]
            d2 = dx * dx + dy * dy
            if cs[i] == cs[j]:
                like_d2[i] = min(like_d2[i], d2)
                like_d2[j] = min(like_d2[j], d2)
                if d2 <= e2:
                    parent[root(i)] = root(j)
            else:
                unlike_d2[i] = min(unlike_d2[i], d2)
                unlike_d2[j] = min(unlike_d2[j], d2)
    sizes: dict[int, int] = {}
    roots = [root(i) for i in range(n)]
    for r in roots:
        sizes[r] = sizes.get(r, 0) + 1
    largest: dict[int, int] = {}
    for r, size in sizes.items():
        if size > sizes.get(largest.get(cs[r], -1), 0):
            largest[cs[r]] = r
    s2 = GROUP_SEPARATION * GROUP_SEPARATION
    good = 0
    for i in range(n):
        if roots[i] != largest[cs[i]]:
            continue
        if like_d2[i] < math.inf and unlike_d2[i] < s2 * like_d2[i]:
            continue
        good += 1
    return good / n


def completion(xs: Sequence[float], ys: Sequence[float], cs: Sequence[int], th: Thresholds) -> list[float]:
    """Per goal (GOALS order) the fraction of boxes that satisfy it, (3,) in [0, 1]."""
    n = len(xs)
    if n == 0:
        return [0.0, 0.0, 0.0]
    wall = sum(1 for x, y in zip(xs, ys, strict=True) if wall_dist(x, y) <= th.eps_wall_r) / n
    return [line_fraction(xs, ys, th.eps_line_r), wall, group_fraction(xs, ys, cs, th.eps_group_r)]


def complete_goals(frac: Sequence[float]) -> list[float]:
    """Completion fractions -> 1.0 for each goal every box satisfies, else 0.0."""
    return [1.0 if f >= 1.0 - 1e-9 else 0.0 for f in frac]


def _nearest(x: float, y: float, skip: int, xs, ys, cs, c: int) -> tuple[float, float]:
    """Distances from (x, y) to the nearest box of colour c and of another colour (box `skip` left out)."""
    like = unlike = _NO_BOX_DIST_R
    for i, (bx, by, bc) in enumerate(zip(xs, ys, cs, strict=True)):
        if i == skip:
            continue
        d = math.hypot(bx - x, by - y)
        if bc == c:
            if d < like:
                like = d
        elif d < unlike:
            unlike = d
    return like, unlike


# --- the stateful block -----------------------------------------------------------------------------


@dataclass(slots=True)
class _PushRecord:
    """A push as seen by the block.

    was_complete (3,): the goals complete when it started; left (3,): those it broke (the push took a
    box out of a finished configuration, i.e. the person started on another goal). A push that starts
    from a finished configuration but keeps it finished (a last small adjustment) leaves nothing.
    """

    track_id: int
    t_start_ns: int
    was_complete: list[float]
    left: list[float]
    open: bool  # was_complete has goals not yet broken, and the push is still the latest


class GoalEvidence:
    """The E block, one `step` per observation in time order (a time not after the last resets).

    State: one record per push seen so far (which complete goals it left), and the start of the
    current episode. A push's record is made the first time it shows up, as the push in progress
    or as a finished push, from that snapshot (see the module docstring).
    """

    def __init__(self, thresholds: Thresholds) -> None:
        self.th = thresholds
        self.reset()

    def reset(self) -> None:
        self._records: list[_PushRecord] = []
        self._keys: dict[tuple[int, int], int] = {}
        self._last_t: int | None = None
        self._episode_from = 0  # index into _records of the first push of the current episode
        self._left_goal: list[float] = [0.0, 0.0, 0.0]
        self._left_index = -1
        self._rest_key: tuple | None = None
        self._rest_values: list[float] = []
        self._now_xy: tuple[list[float], list[float]] | None = None
        self._now: list[float] = [0.0, 0.0, 0.0]
        self._done: list[float] = [0.0, 0.0, 0.0]
        self._done_t: int | None = None
        self._started = 0.0

    def step(
        self,
        snapshot: SceneSnapshot,
        xs: Sequence[float],
        ys: Sequence[float],
        cs: Sequence[int],
    ) -> list[float]:
        """Evidence (len(EVIDENCE_NAMES),) from one snapshot; xs, ys (N,) the boxes in arena radii,
        cs (N,) colour indices, in the snapshot's track order."""
        if self._last_t is not None and snapshot.t_ns <= self._last_t:
            self.reset()
        self._last_t = snapshot.t_ns
        scale = 1.0 / snapshot.arena_radius_m
        ids = snapshot.track_ids
        index = {tid: i for i, tid in enumerate(ids)}
        pushes = [(e.track_id, e.t_start_ns, e.start_xy_m) for e in snapshot.pushes]
        active = sorted(snapshot.active, key=lambda a: a.t_start_ns)
        pushes += [(a.track_id, a.t_start_ns, a.start_xy_m) for a in active]
        pushes.sort(key=lambda p: p[1])
        self._record_new(pushes, xs, ys, cs, index, scale)
        self._confirm(xs, ys, cs)

        n = len(xs)
        out = [0.0] * len(EVIDENCE_NAMES)
        out[0:3], ep_values = self._rest(snapshot, xs, ys, cs, index, n)
        out[3:6] = self._left_goal
        if self._left_index >= 0:
            out[6] = 1.0 / (1.0 + len(self._records) - 1 - self._left_index)
        out[-_N_EP - _N_NOW : -_N_NOW] = ep_values
        out[-_N_NOW:] = self._since(snapshot.t_ns, pushes, xs, ys, cs, index)
        if not pushes:
            return out
        tid, t0, start = pushes[-1]
        rec = self._records[self._keys[(tid, t0)]]
        out[7:10] = rec.left
        out[10] = 1.0 if active and (active[-1].track_id, active[-1].t_start_ns) == (tid, t0) else 0.0
        k = index.get(tid, -1)
        if k < 0:
            return out
        x, y, c = xs[k], ys[k], cs[k]
        sx, sy = start[0] * scale, start[1] * scale
        th = self.th
        w_now = wall_dist(x, y)
        out[11] = wall_dist(sx, sy) - w_now
        like, unlike = _nearest(x, y, k, xs, ys, cs, c)
        like_start, _ = _nearest(sx, sy, k, xs, ys, cs, c)
        out[12] = like_start - like if like < _NO_BOX_DIST_R else 0.0
        out[13] = 1.0 if w_now <= th.eps_wall_r else 0.0
        out[14] = 1.0 if like <= th.eps_group_r else 0.0
        out[15] = 1.0 if unlike <= th.eps_group_r else 0.0
        others = [i for i in self._episode_boxes(index) if i != k]
        if len(others) >= 2:
            mx, my, nx, ny = line_fit([xs[i] for i in others], [ys[i] for i in others])
            d = abs((x - mx) * nx + (y - my) * ny)
            out[16] = 1.0 if d <= th.eps_line_r else 0.0
            out[17] = d
        out[18] = min(like, 1.0)
        out[19] = min(unlike, 1.0)
        return out

    # -- internals -------------------------------------------------------------------------------

    def _since(self, t_ns: int, pushes, xs, ys, cs, index: dict[int, int]) -> list[float]:
        """The current-position entries: completion now, the latest completion onset, and the boxes
        pushed since (a goal is finished when its last box arrives; the next push starts another)."""
        th = self.th
        prev = self._now_xy
        if prev is None or len(prev[0]) != len(xs) or any(
            abs(a - b) > _RETEST_MOVE_R for a, b in zip(chain(xs, ys), chain(*prev), strict=True)
        ):
            now = complete_goals(completion(xs, ys, cs, th))
            if any(now) and now != self._now:  # an onset: some goal became complete
                self._done = now
                self._done_t = t_ns
                self._started = 0.0
            self._now = now
            self._now_xy = (list(xs), list(ys))
        since: list[int] = []
        if self._done_t is not None:
            for tid, t0, _ in pushes:
                k = index.get(tid)
                if t0 > self._done_t and k is not None and k not in since:
                    since.append(k)
        else:
            since = list(dict.fromkeys(k for tid, _, _ in pushes if (k := index.get(tid)) is not None))
        if since:
            self._started = 1.0
        out = [*self._now, *self._done, self._started, *(d * self._started for d in self._done)]
        if not since:
            return out + [0.0, 0.0, 0.0, 0.0]
        wall = grouped = 0
        for k in since:
            wall += wall_dist(xs[k], ys[k]) <= th.eps_wall_r
            like, unlike = _nearest(xs[k], ys[k], k, xs, ys, cs, cs[k])
            grouped += like <= th.eps_group_r and unlike > GROUP_SEPARATION * like
        m = len(since)
        return out + [wall / m, grouped / m, m / max(len(xs), 1), 1.0]

    def _record_new(self, pushes, xs, ys, cs, index, scale) -> None:
        """Make records for pushes not seen before, oldest first, rebuilding their start configuration."""
        new = [j for j, (tid, t0, _) in enumerate(pushes) if (tid, t0) not in self._keys]
        if new and self._records:
            self._records[-1].open = False  # a newer push: whatever the last one broke is settled
        for j in new:
            # The configuration when push j started: every box of push j and later back at the start
            # of its earliest such push.
            bx, by = list(xs), list(ys)
            for tid, _, start in reversed(pushes[j:]):
                k = index.get(tid)
                if k is not None:
                    bx[k], by[k] = start[0] * scale, start[1] * scale
            was = complete_goals(completion(bx, by, cs, self.th))
            tid, t0, _ = pushes[j]
            self._keys[(tid, t0)] = len(self._records)
            self._records.append(_PushRecord(tid, t0, was, [0.0, 0.0, 0.0], any(was)))

    def _confirm(self, xs, ys, cs) -> None:
        """Settle the latest push's broken goals against the current configuration."""
        if not self._records or not self._records[-1].open:
            return
        rec = self._records[-1]
        now = complete_goals(completion(xs, ys, cs, self.th))
        broken = [1.0 if w and not c else 0.0 for w, c in zip(rec.was_complete, now, strict=True)]
        if any(broken):
            rec.left = broken
            rec.open = False
            self._episode_from = len(self._records) - 1
            self._left_goal = broken
            self._left_index = len(self._records) - 1

    def _episode_boxes(self, index: dict[int, int]) -> list[int]:
        """Box indices pushed in the current episode, in first-push order."""
        seen: dict[int, None] = {}
        for rec in self._records[self._episode_from :]:
            k = index.get(rec.track_id)
            if k is not None:
                seen.setdefault(k, None)
        return list(seen)

    def _rest(self, snapshot, xs, ys, cs, index, n) -> tuple[list[float], list[float]]:
        """Completion fractions and episode consistency, recomputed only when a push starts or ends or
        the track set changes: between pushes nothing moves, and during a push the values of its
        start are kept (the box in flight says where it goes through the e_push_* entries)."""
        key = (len(snapshot.pushes), len(self._records), self._episode_from, snapshot.track_ids)
        if key == self._rest_key:
            return self._rest_values[:3], self._rest_values[3:]
        frac = completion(xs, ys, cs, self.th)
        ep = [0.0] * _N_EP
        boxes = self._episode_boxes(index)
        if boxes and n:
            th = self.th
            ep[0] = len(boxes) / n
            at_wall = by_like = by_unlike = 0
            like_sum = unlike_sum = 0.0
            for k in boxes:
                if wall_dist(xs[k], ys[k]) <= th.eps_wall_r:
                    at_wall += 1
                like, unlike = _nearest(xs[k], ys[k], k, xs, ys, cs, cs[k])
                by_like += like <= th.eps_group_r
                by_unlike += unlike <= th.eps_group_r
                like_sum += min(like, 1.0)
                unlike_sum += min(unlike, 1.0)
            m = len(boxes)
            ep[1], ep[2], ep[3] = at_wall / m, by_like / m, by_unlike / m
            ep[4] = line_fraction([xs[k] for k in boxes], [ys[k] for k in boxes], th.eps_line_r)
            ep[5], ep[6] = like_sum / m, unlike_sum / m
        self._rest_key = key
        self._rest_values = frac + ep
        return frac, ep

