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
- What the boxes do now: the goals complete at the latest completion onset (a goal is finished when
  its last box arrives), whether a push started after it (the person is on another goal, so not
  those), and where the boxes pushed since then are (at the wall, grouped by colour). A short push
  that leaves those goals complete tidies the finished layout and moves the onset to its end. With
  `fade_done` the goals of that onset (and "not those") weigh the share of boxes not pushed since
  it: a layout the tests missed (the next goal's, finished unseen) does not leave the goal before
  it "just left" for the goal after. Per-episode
  consistency fractions and the completion flags themselves were dropped from the vector: on-line
  (leave-one-scene-out) they delayed the switch to the next goal without adding accuracy.

Completion tests, in arena radii (the thresholds are the study's, see `models.features`):
to-wall: every box within eps_wall of the wall; to-line: every box within eps_line of the
total-least-squares line of all boxes (N >= 3); to-groups: every colour's boxes connected by
same-colour neighbours at most eps_group apart, each box's nearest other colour GROUP_SEPARATION
times farther than its nearest like box, or, for people who leave gaps in their groups, connected by
neighbours up to eps_loose_group apart with the other colours `loose_separation` times farther
(`even_separation` times when the layout's like neighbours are evenly spaced).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from itertools import compress
from operator import mul

from pipeline.records import LABELS, PushEvent, SceneSnapshot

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
    # From the current positions (not push events), so a completion is seen when the last box arrives:
    *(f"e_done_{g}" for g in GOALS),  # the goals complete at the latest completion onset (an onset: some
    # goal became complete; which goals are complete now is kept inside, see `GoalEvidence.complete_now`)
    "e_started",  # a push started after that onset: the person is on a new goal
    *(f"e_gone_{g}" for g in GOALS),  # e_done_g and e_started: the new goal is not g
    "e_since_wall",  # boxes pushed since that onset: fraction now at the wall
    "e_since_grouped",  # ... fraction beside a like box with no unlike box nearly as close
    "e_since_count",  # ... their number / all boxes
    "e_since_any",  # 1 when any box was pushed since that onset
)
_N_SINCE = 11  # the current-position entries, last in the vector
# Completion is re-tested only once some box has moved this far (arena radii) since the last test:
# the tests' thresholds are 0.09 r and more, and resting boxes jitter by about a millimetre.
_RETEST_MOVE_R = 0.005

_NO_BOX_DIST_R = 2.0  # an arena diameter: farther than any two boxes can be
_TINY = 1e-12


@dataclass(frozen=True, slots=True)
class Thresholds:
    """The completion and closeness thresholds, arena radii (`loose_separation` a ratio)."""

    eps_group_r: float
    eps_wall_r: float
    eps_line_r: float
    # The loose tier of the grouping test: like neighbours up to eps_loose_group_r apart count as
    # grouped when the nearest other colour is `loose_separation` times farther. At or below
    # eps_group_r it adds nothing (off).
    eps_loose_group_r: float = 0.0
    loose_separation: float = 3.0
    # In an evenly spaced layout, where every box's nearest like box is within `even_spread` times the
    # median such distance, a loose link needs only `even_separation` (0: off; see `_scene_limits`).
    even_separation: float = 0.0
    even_spread: float = 1.25

    @property
    def group_link_r(self) -> float:
        """The longest same-colour link either tier of the grouping test admits."""
        return max(self.eps_group_r, self.eps_loose_group_r)


# --- pure geometry ----------------------------------------------------------------------------------


def wall_dist(x: float, y: float) -> float:
    """Distance of a point (arena radii) to the wall, 0 outside the arena."""
    return max(1.0 - math.hypot(x, y), 0.0)


def _scatter(xs: Sequence[float], ys: Sequence[float]) -> tuple[float, float, float, float, float]:
    """Points (N >= 1) -> (centroid x, y, Sxx, Syy, Sxy) of their scatter about the centroid."""
    n = len(xs)
    mx = sum(xs) / n
    my = sum(ys) / n
    dxs = [x - mx for x in xs]
    dys = [y - my for y in ys]
    return mx, my, sum(map(mul, dxs, dxs)), sum(map(mul, dys, dys)), sum(map(mul, dxs, dys))


def line_fit(xs: Sequence[float], ys: Sequence[float]) -> tuple[float, float, float, float]:
    """Points (N >= 1) -> total-least-squares line (centroid x, y, unit normal x, y).

    The line runs along the principal axis of the scatter, at theta = atan2(2 Sxy, Sxx - Syy) / 2.
    """
    mx, my, sxx, syy, sxy = _scatter(xs, ys)
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    return mx, my, -math.sin(theta), math.cos(theta)


Scatter = tuple[float, float, float, float, float]  # (centroid x, y, Sxx, Syy, Sxy), as `_scatter` returns it


def _may_be_on_line(xs: Sequence[float], ys: Sequence[float], eps_r: float, scatter: Scatter | None = None) -> bool:
    """False when no line has every point (N >= 1) within eps_r: the total-least-squares line has the
    least mean squared distance of all lines, so a line holding every point within eps_r needs that
    mean (the scatter's smaller eigenvalue / N) to be at most eps_r^2. `scatter`: the points'
    `_scatter`, when the caller has it."""
    _, _, sxx, syy, sxy = scatter if scatter is not None else _scatter(xs, ys)
    lam_min = 0.5 * (sxx + syy - math.hypot(sxx - syy, 2.0 * sxy))
    return lam_min <= len(xs) * eps_r * eps_r * (1.0 + 1e-9)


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
        count = inside.count(True)
        best = max(best, count)
        if count < 2 or count == len(px):
            break
        px = list(compress(xs, inside))
        py = list(compress(ys, inside))
    return best / n


# A box of a finished colour group has its own colour's nearest box about one box side away and the
# other colours' at least about three sides (groups are set apart); on a line both sit one slot
# away. Requiring the nearest unlike box to be this much farther than the nearest like one tells
# the two apart without an absolute distance.
GROUP_SEPARATION = 1.5


GroupLimits = tuple[float, float, float, float, float]


def _group_limits(th: Thresholds) -> GroupLimits:
    """The grouping test's squared limits: (tight link, tight ratio, loose link, loose ratio, longest link)."""
    return (
        th.eps_group_r * th.eps_group_r,
        GROUP_SEPARATION * GROUP_SEPARATION,
        th.eps_loose_group_r * th.eps_loose_group_r,
        th.loose_separation * th.loose_separation,
        th.group_link_r * th.group_link_r,
    )


def _scene_limits(limits: GroupLimits, th: Thresholds, near: Sequence[tuple[float, float]]) -> GroupLimits:
    """`limits` for one layout: the loose tier's ratio lowered to `th.even_separation` when the
    layout is evenly spaced (each box's nearest like box within `th.even_spread` x the median of
    those distances). A person who leaves gaps in their groups leaves them alike, while a box still
    on its way into a tight group stands out from the group's own spacing; the lower ratio admits
    the first and not the second. `near` as `_nearest_d2` gives it."""
    if th.even_separation <= 0.0:
        return limits
    like = sorted(d2 for d2, _ in near if d2 < math.inf)
    if not like or like[-1] > th.even_spread * th.even_spread * like[len(like) // 2]:
        return limits
    return limits[0], limits[1], limits[2], th.even_separation * th.even_separation, limits[4]


def _separated(like_d2: float, unlike_d2: float, limits: GroupLimits) -> bool:
    """A box with squared distances `like_d2` / `unlike_d2` to its nearest like / unlike box has the
    other colours far enough: GROUP_SEPARATION times its like neighbour, or `loose_separation` times
    when that neighbour is past the tight link but within the loose one."""
    e2, s2, e2_loose, s2_loose, _ = limits
    return unlike_d2 >= (s2_loose if e2 < like_d2 <= e2_loose else s2) * like_d2


def _grouped(like_d2: float, unlike_d2: float, limits: GroupLimits) -> bool:
    """The box sits in a colour group: a like neighbour within either link, and `_separated`."""
    return like_d2 <= limits[4] and _separated(like_d2, unlike_d2, limits)


def _clusters(
    xs: Sequence[float],
    ys: Sequence[float],
    members: Sequence[int],
    e2: float,
    loose: tuple[float, float, Sequence[tuple[float, float]]] | None = None,
) -> Iterator[list[int]]:
    """One colour's boxes (indices, ascending) -> its clusters (single linkage, neighbours with squared
    distance <= e2), lazily, in the order of their lowest box; each grown from that box, so a box is
    measured against the cluster only until it joins.

    `loose` = (e2_loose, s2_loose, near) also links neighbours up to e2_loose apart whose nearest boxes
    of another colour (`near`, as `_nearest_d2` gives them) are both s2_loose x that squared distance
    away, so no other colour sits in the gap."""
    e2_loose, s2_loose, near = loose if loose is not None and loose[0] > e2 else (e2, 0.0, ())
    outside = list(members)
    while outside:
        cluster = outside[:1]
        frontier = outside[:1]
        outside = outside[1:]
        while frontier and outside:
            i = frontier.pop()
            xi, yi = xs[i], ys[i]
            still_out = []
            for j in outside:
                dx, dy = xi - xs[j], yi - ys[j]
                d2 = dx * dx + dy * dy
                if d2 <= e2 or (d2 <= e2_loose and min(near[i][1], near[j][1]) >= s2_loose * d2):
                    frontier.append(j)
                    cluster.append(j)
                else:
                    still_out.append(j)
            outside = still_out
        yield cluster


def _by_colour(cs: Sequence[int]) -> dict[int, list[int]]:
    """Colour indices (N,) -> each present colour's box indices, ascending."""
    members: dict[int, list[int]] = {}
    for i, c in enumerate(cs):
        members.setdefault(c, []).append(i)
    return members


def group_fraction(
    xs: Sequence[float],
    ys: Sequence[float],
    cs: Sequence[int],
    th: Thresholds,
    near: Sequence[tuple[float, float]] | None = None,
) -> float:
    """Fraction of boxes that are grouped: in their colour's largest same-colour cluster (`_clusters`
    with the grouping test's links; of equally large ones, the one with the lowest box) and `_separated`.

    1.0 exactly when every colour forms one connected cluster set apart from the others (a colour
    with one box counts as one cluster). `near` (N,) optionally gives each box's squared distances
    to its nearest like- and unlike-coloured box (inf if none), as `_nearest_d2` returns them.
    """
    n = len(xs)
    if n == 0:
        return 0.0
    if near is None:
        near = _nearest_d2(xs, ys, cs)
    limits = _scene_limits(_group_limits(th), th, near)
    loose = (limits[2], limits[3], near)
    good = 0
    for members in _by_colour(cs).values():
        largest: list[int] = []
        for cluster in _clusters(xs, ys, members, limits[0], loose):
            if len(cluster) > len(largest):
                largest = cluster
        for i in largest:
            like_d2, unlike_d2 = near[i]
            if like_d2 < math.inf and not _separated(like_d2, unlike_d2, limits):
                continue
            good += 1
    return good / n


def completion(
    xs: Sequence[float],
    ys: Sequence[float],
    cs: Sequence[int],
    th: Thresholds,
    near: Sequence[tuple[float, float]] | None = None,
) -> list[float]:
    """Per goal (GOALS order) the fraction of boxes that satisfy it, (3,) in [0, 1]; `near` as in
    `group_fraction`."""
    n = len(xs)
    if n == 0:
        return [0.0, 0.0, 0.0]
    wall = sum(1 for x, y in zip(xs, ys, strict=True) if wall_dist(x, y) <= th.eps_wall_r) / n
    return [line_fraction(xs, ys, th.eps_line_r), wall, group_fraction(xs, ys, cs, th, near)]


def complete_goals(frac: Sequence[float]) -> list[float]:
    """Completion fractions -> 1.0 for each goal every box satisfies, else 0.0."""
    return [1.0 if f >= 1.0 - 1e-9 else 0.0 for f in frac]


def _colours_connected(
    xs: Sequence[float],
    ys: Sequence[float],
    cs: Sequence[int],
    limits: GroupLimits,
    near: Sequence[tuple[float, float]] | None,
) -> bool:
    """True when every colour's boxes form one cluster of `_clusters` with the grouping test's links;
    `near` as in `group_fraction` (measured here when the loose tier needs it and it is None)."""
    e2, _, e2_loose, s2_loose, _ = limits
    loose = None
    if e2_loose > e2:
        loose = (e2_loose, s2_loose, near if near is not None else _nearest_d2(xs, ys, cs))
    return all(len(next(_clusters(xs, ys, m, e2, loose))) == len(m) for m in _by_colour(cs).values())


def complete_flags(
    xs: Sequence[float],
    ys: Sequence[float],
    cs: Sequence[int],
    th: Thresholds,
    near: Sequence[tuple[float, float]] | None = None,
    scatter: Scatter | None = None,
) -> list[float]:
    """`complete_goals(completion(...))` without the fractions, (3,) of 0.0 / 1.0.

    Each test stops at its first failing box, so a configuration far from every goal (the usual
    case while a goal is under way) costs about one pass over the boxes. `near` (N,) optionally
    gives each box's squared distances to its nearest like- and unlike-coloured box (inf if none),
    `scatter` the boxes' `_scatter`.
    """
    n = len(xs)
    if n == 0:
        return [0.0, 0.0, 0.0]
    eps_w = th.eps_wall_r
    wall = 1.0 if all(wall_dist(x, y) <= eps_w for x, y in zip(xs, ys, strict=True)) else 0.0
    eps_l = th.eps_line_r
    on_line = n >= 3 and _may_be_on_line(xs, ys, eps_l, scatter) and line_fraction(xs, ys, eps_l) >= 1.0 - 1e-9
    line = 1.0 if on_line else 0.0
    # group_fraction == 1: every box of a colour with more boxes is `_grouped`, and each colour is one
    # cluster (a box linked into its cluster has a like neighbour within a link). Without `near`, each
    # box's row is measured only when the test reaches it: the test usually fails within the first
    # few boxes.
    if near is None and th.even_separation > 0.0:  # the layout's spacing needs every box's row
        near = _nearest_d2(xs, ys, cs)
    rows = near if near is not None else (_nearest_d2_of(i, xs, ys, cs) for i in range(n))
    limits = _group_limits(th) if near is None else _scene_limits(_group_limits(th), th, near)
    groups = 1.0
    for like_d2, unlike_d2 in rows:
        if like_d2 < math.inf and not _grouped(like_d2, unlike_d2, limits):
            groups = 0.0
            break
    if groups and not _colours_connected(xs, ys, cs, limits, near):
        groups = 0.0
    return [line, wall, groups]


def _nearest_d2(xs: Sequence[float], ys: Sequence[float], cs: Sequence[int]) -> list[tuple[float, float]]:
    """Per box (N,) the squared distances to its nearest like- and unlike-coloured box (inf if none)."""
    return _nearest_d2_arg(xs, ys, cs)[0]


def _nearest_d2_arg(
    xs: Sequence[float], ys: Sequence[float], cs: Sequence[int]
) -> tuple[list[tuple[float, float]], list[tuple[int, int]]]:
    """`_nearest_d2` and, per box, the indices of those nearest boxes (-1 if none).

    Each pair is measured once for both its boxes. A box's candidates are met in ascending index
    order (the pairs (j, i) with j < i first, then (i, j)), so on a tie the lowest index wins.
    """
    n = len(xs)
    inf = math.inf
    like = [inf] * n
    unlike = [inf] * n
    like_j = [-1] * n
    unlike_j = [-1] * n
    for i in range(n):
        xi, yi, ci = xs[i], ys[i], cs[i]
        for j in range(i + 1, n):
            dx, dy = xi - xs[j], yi - ys[j]
            d2 = dx * dx + dy * dy
            if ci == cs[j]:
                if d2 < like[i]:
                    like[i], like_j[i] = d2, j
                if d2 < like[j]:
                    like[j], like_j[j] = d2, i
            else:
                if d2 < unlike[i]:
                    unlike[i], unlike_j[i] = d2, j
                if d2 < unlike[j]:
                    unlike[j], unlike_j[j] = d2, i
    return list(zip(like, unlike, strict=True)), list(zip(like_j, unlike_j, strict=True))


def _nearest_d2_of(i: int, xs: Sequence[float], ys: Sequence[float], cs: Sequence[int]) -> tuple[float, float]:
    """Box i's entry of `_nearest_d2`, measured from its row alone."""
    xi, yi, ci = xs[i], ys[i], cs[i]
    like = unlike = math.inf
    for j in range(len(xs)):
        if j == i:
            continue
        dx, dy = xi - xs[j], yi - ys[j]
        d2 = dx * dx + dy * dy
        if cs[j] == ci:
            if d2 < like:
                like = d2
        elif d2 < unlike:
            unlike = d2
    return like, unlike


def _nearest_like(x: float, y: float, skip: int, xs, ys, members: Sequence[int]) -> float:
    """Distance from (x, y) to the nearest of the boxes `members` (box `skip` left out), _NO_BOX_DIST_R if none."""
    like = _NO_BOX_DIST_R
    hypot = math.hypot
    for i in members:
        if i != skip:
            d = hypot(xs[i] - x, ys[i] - y)
            if d < like:
                like = d
    return like


# --- the stateful block -----------------------------------------------------------------------------


class _Neighbours:
    """Each box's squared distance to its nearest like- and unlike-coloured box, kept across steps.

    Between steps usually one box moves (the one being pushed), so only the pairs with a moved box
    are re-measured: a box's row is rescanned when it moved or its nearest box did, else the moved
    boxes' new distances are merged into its minimum. When many boxes moved (tracked positions
    jitter in every frame) every pair is measured once for both its boxes instead, which costs
    less than rescanning each row. Same values as `_nearest_d2`.
    """

    def __init__(self) -> None:
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.cs: list[int] = []
        self.near: list[tuple[float, float]] = []
        self._arg: list[tuple[int, int]] = []
        self.moved = True  # whether the last update saw any change
        self.moved_boxes: list[int] | None = None  # the boxes it saw move, None for a new box set

    def _row(self, i: int) -> None:
        xs, ys, cs = self.xs, self.ys, self.cs
        xi, yi, ci = xs[i], ys[i], cs[i]
        like = unlike = math.inf
        lj = uj = -1
        for j in range(len(xs)):
            if j == i:
                continue
            dx, dy = xi - xs[j], yi - ys[j]
            d2 = dx * dx + dy * dy
            if cs[j] == ci:
                if d2 < like:
                    like, lj = d2, j
            elif d2 < unlike:
                unlike, uj = d2, j
        self.near[i] = (like, unlike)
        self._arg[i] = (lj, uj)

    def update(self, xs: Sequence[float], ys: Sequence[float], cs: Sequence[int]) -> list[tuple[float, float]]:
        """Boxes (N,) -> per box (squared like distance, squared unlike distance), inf if none."""
        n = len(xs)
        if xs == self.xs and ys == self.ys and cs == self.cs:
            self.moved, self.moved_boxes = False, []
            return self.near
        same = n == len(self.xs) and list(cs) == self.cs
        moved = [i for i in range(n) if xs[i] != self.xs[i] or ys[i] != self.ys[i]] if same else []
        self.moved = not same or bool(moved)
        self.moved_boxes = moved if same else None
        if not self.moved:
            return self.near
        self.xs, self.ys = list(xs), list(ys)
        if not same or 3 * len(moved) > n:
            self.cs = list(cs)
            self.near, self._arg = _nearest_d2_arg(xs, ys, cs)
            return self.near
        is_moved = set(moved)
        for i in range(n):
            lj, uj = self._arg[i]
            if i in is_moved or lj in is_moved or uj in is_moved:
                self._row(i)
                continue
            like, unlike = self.near[i]
            xi, yi, ci = xs[i], ys[i], cs[i]
            for j in moved:
                dx, dy = xi - xs[j], yi - ys[j]
                d2 = dx * dx + dy * dy
                if cs[j] == ci:
                    if d2 < like:
                        like, lj = d2, j
                elif d2 < unlike:
                    unlike, uj = d2, j
            self.near[i] = (like, unlike)
            self._arg[i] = (lj, uj)
        return self.near

    def others_still(self, k: int) -> bool:
        """Whether the last update saw no box move but (perhaps) box k."""
        return self.moved_boxes is not None and all(i == k for i in self.moved_boxes)


def _moved_since(
    xs: Sequence[float], ys: Sequence[float], prev: tuple[list[float], list[float]] | None, tol: float
) -> bool:
    """Whether the boxes (N,) differ in number from `prev` or some box moved more than tol in x or y."""
    if prev is None or len(prev[0]) != len(xs):
        return True
    for a, b in zip(xs, prev[0], strict=True):
        if abs(a - b) > tol:
            return True
    return any(abs(a - b) > tol for a, b in zip(ys, prev[1], strict=True))


def _capped(d2: float) -> float:
    """A squared nearest-box distance -> the distance, at most _NO_BOX_DIST_R."""
    return math.sqrt(d2) if d2 < _NO_BOX_DIST_R * _NO_BOX_DIST_R else _NO_BOX_DIST_R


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

    def __init__(self, thresholds: Thresholds, *, fade_done: bool) -> None:
        self.th = thresholds
        self.fade_done = fade_done
        self._group_limits = _group_limits(thresholds)
        self._limits: GroupLimits = self._group_limits  # `_scene_limits` of the rows `_limits_near`
        self._limits_near: list[tuple[float, float]] | None = None
        # How far the grouping test of `_since` looks (a separation times its link): past the capped
        # distance it must use the capped distances.
        reach = GROUP_SEPARATION * thresholds.eps_group_r
        if thresholds.eps_loose_group_r > thresholds.eps_group_r:
            reach = max(reach, thresholds.loose_separation * thresholds.eps_loose_group_r)
        self._group_reach_r = reach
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
        self._tidied_upto = 0  # finished pushes looked at by `_renew_after_tidying`
        self._nb = _Neighbours()
        self._ids: tuple[int, ...] | None = None
        self._index: dict[int, int] = {}
        self._finished: tuple | None = None
        self._active_key: list | None = None
        self._pushes: list = []
        self._pushes_version = 0
        self._since_key: tuple | None = None
        self._since_boxes: list[int] = []
        self._episode_key: tuple | None = None
        self._episode: list[int] = []
        self._memo_key: tuple | None = None
        self._memo: list[float] = []
        self._start_key: tuple | None = None
        self._like_start = 0.0
        self._line_key: tuple | None = None
        self._line: tuple[float, float, float, float] | None = None
        self._near: list[tuple[float, float]] = []
        self._scatter_now: Scatter | None = None
        self._flags_now: list[float] | None = None

    @property
    def complete_now(self) -> list[float]:
        """(3,) 1.0 for each goal the boxes satisfied at the last completion test, in GOALS order."""
        return list(self._now)

    def step(
        self,
        snapshot: SceneSnapshot,
        xs: Sequence[float],
        ys: Sequence[float],
        cs: Sequence[int],
        scatter: Scatter | None = None,
        by_colour: Sequence[Sequence[int]] | None = None,
    ) -> list[float]:
        """Evidence (len(EVIDENCE_NAMES),) from one snapshot; xs, ys (N,) the boxes in arena radii,
        cs (N,) colour indices, in the snapshot's track order; `scatter` optionally the boxes'
        (centroid x, y, Sxx, Syy, Sxy) about their centroid and `by_colour` each colour index's box
        indices, ascending, when the caller has computed them."""
        if self._last_t is not None and snapshot.t_ns <= self._last_t:
            self.reset()
        self._last_t = snapshot.t_ns
        self._scatter_now = scatter
        self._flags_now = None
        scale = 1.0 / snapshot.arena_radius_m
        ids = snapshot.track_ids
        if ids != self._ids:
            self._ids = ids
            self._index = {tid: i for i, tid in enumerate(ids)}
        index = self._index
        active = sorted(snapshot.active, key=lambda a: a.t_start_ns)
        active_key = [(a.track_id, a.t_start_ns, a.start_xy_m) for a in active]
        self._near = self._nb.update(xs, ys, cs)
        # Finished pushes only grow and an active push keeps its start: an unchanged push list
        # (the usual case) has no new records to make.
        if snapshot.pushes != self._finished or active_key != self._active_key:
            pushes = [(e.track_id, e.t_start_ns, e.start_xy_m) for e in snapshot.pushes]
            pushes += active_key
            pushes.sort(key=lambda p: p[1])
            self._finished, self._active_key, self._pushes = snapshot.pushes, active_key, pushes
            self._pushes_version += 1
            self._record_new(pushes, xs, ys, cs, index, scale)
        pushes = self._pushes
        # Nothing moved and no push began or ended: every entry is as at the last step.
        memo_key = (self._pushes_version, ids, scale)
        if not self._nb.moved and memo_key == self._memo_key:
            return list(self._memo)
        self._confirm(xs, ys, cs)

        out = [0.0] * len(EVIDENCE_NAMES)
        self._memo_key, self._memo = memo_key, out
        out[0:3] = self._rest(snapshot, xs, ys, cs)
        out[3:6] = self._left_goal
        if self._left_index >= 0:
            out[6] = 1.0 / (1.0 + len(self._records) - 1 - self._left_index)
        out[-_N_SINCE:] = self._since(snapshot.t_ns, pushes, xs, ys, cs, index, snapshot.pushes, scale)
        if not pushes:
            self._start_key = self._line_key = None  # the boxes may move before the tail runs again
            return out
        tid, t0, start = pushes[-1]
        rec = self._records[self._keys[(tid, t0)]]
        out[7:10] = rec.left
        out[10] = 1.0 if active and (active[-1].track_id, active[-1].t_start_ns) == (tid, t0) else 0.0
        k = index.get(tid, -1)
        if k < 0:
            self._start_key = self._line_key = None
            return out
        x, y, c = xs[k], ys[k], cs[k]
        sx, sy = start[0] * scale, start[1] * scale
        th = self.th
        w_now = wall_dist(x, y)
        out[11] = wall_dist(sx, sy) - w_now
        like_d2, unlike_d2 = self._near[k]
        like, unlike = _capped(like_d2), _capped(unlike_d2)
        start_key = (k, sx, sy)
        if start_key != self._start_key or not self._nb.others_still(k):
            like_boxes = (by_colour if by_colour is not None else _by_colour(cs))[c]
            self._start_key, self._like_start = start_key, _nearest_like(sx, sy, k, xs, ys, like_boxes)
        like_start = self._like_start
        out[12] = like_start - like if like < _NO_BOX_DIST_R else 0.0
        out[13] = 1.0 if w_now <= th.eps_wall_r else 0.0
        out[14] = 1.0 if like <= th.eps_group_r else 0.0
        out[15] = 1.0 if unlike <= th.eps_group_r else 0.0
        boxes = self._episode_boxes(index)
        line_key = (k, self._episode_key)
        if line_key != self._line_key or not self._nb.others_still(k):
            others = [i for i in boxes if i != k]
            fit = line_fit([xs[i] for i in others], [ys[i] for i in others]) if len(others) >= 2 else None
            self._line_key, self._line = line_key, fit
        if self._line is not None:
            mx, my, nx, ny = self._line
            d = abs((x - mx) * nx + (y - my) * ny)
            out[16] = 1.0 if d <= th.eps_line_r else 0.0
            out[17] = d
        out[18] = min(like, 1.0)
        out[19] = min(unlike, 1.0)
        return out

    # -- internals -------------------------------------------------------------------------------

    def _renew_after_tidying(self, finished: Sequence[PushEvent], pushes, scale: float) -> None:
        """When a push has finished since the last look: if every push begun after the latest completion
        onset (`pushes`, finished or in progress) has finished, each moving its box no farther than
        `eps_group_r`, and every goal of that onset is still complete, those pushes tidied the finished
        layout (boxes nudged against the wall, into their group, onto the line). The person has not
        begun another goal, so the onset moves to their end and they are not counted since. One of them
        still in progress defers the decision to its end; one that moved its box farther is the next
        goal's, and so are the others with it."""
        if len(finished) <= self._tidied_upto:
            return
        self._tidied_upto = len(finished)
        done_t = self._done_t
        if done_t is None or not all(n >= d for n, d in zip(self._now, self._done, strict=True)):
            return
        n_since = sum(1 for _, t0, _ in pushes if t0 > done_t)
        since = [e for e in finished if e.t_start_ns > done_t]
        if not since or len(since) < n_since:
            return  # nothing since, or a push still under way
        reach2 = (self.th.eps_group_r / scale) ** 2  # in metres, as the events are
        for e in since:
            dx, dy = e.end_xy_m[0] - e.start_xy_m[0], e.end_xy_m[1] - e.start_xy_m[1]
            if dx * dx + dy * dy > reach2:
                return
        self._done_t = max(e.t_end_ns for e in since)
        self._started = 0.0

    def _since(
        self, t_ns: int, pushes, xs, ys, cs, index: dict[int, int], finished: Sequence[PushEvent], scale: float
    ) -> list[float]:
        """The current-position entries: completion now, the latest completion onset, and the boxes
        pushed since (a goal is finished when its last box arrives; the next push starts another; a push
        that only tidies the finished layout is not a new goal's, `_renew_after_tidying`)."""
        th = self.th
        if self._nb.moved and _moved_since(xs, ys, self._now_xy, _RETEST_MOVE_R):
            now = self._complete_flags_now(xs, ys, cs)
            if any(now) and now != self._now:  # an onset: some goal became complete
                self._done = now
                self._done_t = t_ns
                self._started = 0.0
            self._now = now
            self._now_xy = (list(xs), list(ys))
        self._renew_after_tidying(finished, pushes, scale)
        key = (self._pushes_version, self._done_t, self._ids)
        if key != self._since_key:
            since: list[int] = []
            if self._done_t is not None:
                for tid, t0, _ in pushes:
                    k = index.get(tid)
                    if t0 > self._done_t and k is not None and k not in since:
                        since.append(k)
            else:
                since = list(dict.fromkeys(k for tid, _, _ in pushes if (k := index.get(tid)) is not None))
            self._since_key, self._since_boxes = key, since
        since = self._since_boxes
        if since:
            self._started = 1.0
        if not since:
            return [*self._done, self._started, *[d * self._started for d in self._done], 0.0, 0.0, 0.0, 0.0]
        # A completion seen long ago says less about the goal now, once the person has moved the
        # boxes again; most of all when a later goal finished unseen (its layout missed by the
        # tests), which would otherwise leave its predecessor's goal "just left" for the goal after.
        fade = 1.0 - len(since) / max(len(xs), 1) if self.fade_done else 1.0
        done = [d * fade for d in self._done]
        out = [*done, self._started, *[d * self._started for d in done]]
        wall = grouped = 0
        near = self._near
        # In squared distances: wall_dist <= eps_wall  <=>  |p| >= 1 - eps_wall. The capped distances
        # of the grouping test matter only when a separation times its link reaches the cap.
        r2_in = max(1.0 - th.eps_wall_r, 0.0) ** 2
        if self._nb.moved or self._limits_near is not near:
            self._limits_near, self._limits = near, _scene_limits(self._group_limits, th, near)
        limits = self._limits
        if self._group_reach_r < _NO_BOX_DIST_R:
            for k in since:
                x, y = xs[k], ys[k]
                wall += x * x + y * y >= r2_in
                like_d2, unlike_d2 = near[k]
                grouped += _grouped(like_d2, unlike_d2, limits)
        else:
            for k in since:
                wall += wall_dist(xs[k], ys[k]) <= th.eps_wall_r
                like, unlike = _capped(near[k][0]), _capped(near[k][1])
                grouped += _grouped(like * like, unlike * unlike, limits)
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
            was = complete_flags(bx, by, cs, self.th)
            tid, t0, _ = pushes[j]
            self._keys[(tid, t0)] = len(self._records)
            self._records.append(_PushRecord(tid, t0, was, [0.0, 0.0, 0.0], any(was)))

    def _confirm(self, xs, ys, cs) -> None:
        """Settle the latest push's broken goals against the current configuration."""
        if not self._records or not self._records[-1].open:
            return
        rec = self._records[-1]
        now = self._complete_flags_now(xs, ys, cs)
        broken = [1.0 if w and not c else 0.0 for w, c in zip(rec.was_complete, now, strict=True)]
        if any(broken):
            rec.left = broken
            rec.open = False
            self._episode_from = len(self._records) - 1
            self._left_goal = broken
            self._left_index = len(self._records) - 1

    def _complete_flags_now(self, xs, ys, cs) -> list[float]:
        """`complete_flags` of this step's positions, tested at most once per step."""
        if self._flags_now is None:
            self._flags_now = complete_flags(xs, ys, cs, self.th, self._near, self._scatter_now)
        return self._flags_now

    def _episode_boxes(self, index: dict[int, int]) -> list[int]:
        """Box indices pushed in the current episode, in first-push order."""
        key = (len(self._records), self._episode_from, self._ids)
        if key != self._episode_key:
            seen: dict[int, None] = {}
            for rec in self._records[self._episode_from :]:
                k = index.get(rec.track_id)
                if k is not None:
                    seen.setdefault(k, None)
            self._episode_key, self._episode = key, list(seen)
        return self._episode

    def _rest(self, snapshot, xs, ys, cs) -> list[float]:
        """Completion fractions (3,), recomputed only when a push starts or ends or the track set
        changes: between pushes nothing moves, and during a push the values of its start are kept
        (the box in flight says where it goes through the e_push_* entries)."""
        key = (len(snapshot.pushes), len(self._records), self._episode_from, snapshot.track_ids)
        if key != self._rest_key:
            self._rest_key = key
            self._rest_values = completion(xs, ys, cs, self.th, self._near)
        return self._rest_values
