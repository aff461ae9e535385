"""Block G: what each recent push did toward each goal, per distance pushed.

A push moves one box from s to e while the others stand. A goal drives a distance of that box
toward zero, and the block holds how much of each distance the push removed:

- wall: the box's distance to the wall;
- like: its distance to the nearest box of its colour (groups);
- unlike: its distance to the nearest box of another colour (no goal's own distance, but a line
  or a wall of mixed colours brings other colours together where groups keep them apart);
- line: how far the box and the boxes of the latest finished pushes are from one line, as the
  square root of the minor over the major spread of their scatter (0 on a line, 1 a round cloud).
  A box that joins a cluster comes closer to any line drawn through the cluster, so the distance
  to a fitted line would read as a line goal; the spread ratio does not shrink when a box joins a
  cluster.

The three distances change by at most the distance pushed (each is 1-Lipschitz in the box's
position), so gain / |e - s| lies in [-1, 1]: a per-distance efficiency, the same for a long
stroke or a short nudge, a large arena or a small one, large boxes or small. The line entry, a
difference of two ratios, lies in [-1, 1] as it is.

Entries: the latest push (the push in progress with the latest start, else the last finished
one) and the mean over the last `RECENT_PUSHES` pushes weighted by their lengths, so a nudge
counts for less than a full push. Every push is measured against the boxes where they stand now
(a push's worth is judged by the layout it helps build, as later pushes complete it). Pushes
shorter than `MIN_PUSH_R` are left out: they have no direction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from models.goal_evidence import wall_dist
from pipeline.records import COLORS, SceneSnapshot

GAIN_KINDS: tuple[str, ...] = ("wall", "like", "line", "unlike")
GAIN_NAMES: tuple[str, ...] = tuple(f"gain_{scope}_{kind}" for scope in ("last", "recent") for kind in GAIN_KINDS)

# The latest push alone says less than it with the mean of the last three (README, push gains).
RECENT_PUSHES = 3
# The line entry's reference: the boxes of this many latest finished pushes (the study's f7 looks at
# the last 3-4 pushed boxes; one more, as the measured push's own box may be among them).
LINE_REFERENCE_PUSHES = 5
MIN_PUSH_R = 1e-3  # arena radii
_TINY = 1e-12
_COLOR_INDEX = {c: i for i, c in enumerate(COLORS)}


Moments = tuple[int, float, float, float, float, float]  # n, sum x, sum y, sum xx, sum yy, sum xy


def moments(xs: Sequence[float], ys: Sequence[float], members: Sequence[int]) -> Moments:
    """Raw moments of the points `members` of xs, ys."""
    sx = sy = sxx = syy = sxy = 0.0
    for i in members:
        x, y = xs[i], ys[i]
        sx += x
        sy += y
        sxx += x * x
        syy += y * y
        sxy += x * y
    return len(members), sx, sy, sxx, syy, sxy


def with_point(m: Moments, x: float, y: float, sign: int = 1) -> Moments:
    """The moments with the point (x, y) added (sign 1) or taken out (sign -1)."""
    n, sx, sy, sxx, syy, sxy = m
    return n + sign, sx + sign * x, sy + sign * y, sxx + sign * x * x, syy + sign * y * y, sxy + sign * x * y


def spread_ratio(m: Moments) -> float:
    """sqrt(minor / major) spread of the points of raw moments `m` (n >= 2): 0 when they lie on a
    line, 1 for a round cloud (or all points equal). Points within the arena (|p| <= ~1), so the
    raw moments lose nothing that matters."""
    n, sx, sy, sxx, syy, sxy = m
    cxx, cyy, cxy = sxx - sx * sx / n, syy - sy * sy / n, sxy - sx * sy / n
    half_trace = 0.5 * (cxx + cyy)
    disc = math.sqrt(max(half_trace * half_trace - (cxx * cyy - cxy * cxy), 0.0))
    major, minor = half_trace + disc, max(half_trace - disc, 0.0)
    return math.sqrt(minor / major) if major > _TINY else 1.0


def push_gain(
    start: tuple[float, float],
    end: tuple[float, float],
    color: int,
    xs: Sequence[float],
    ys: Sequence[float],
    cs: Sequence[int],
    line_reference: Moments | None,
    *,
    skip: int = -1,
    n: int | None = None,
) -> tuple[float, list[float]] | None:
    """(length, gains (len(GAIN_KINDS),)) of one push from `start` to `end` (arena radii) of a box
    of colour index `color`, against the first `n` boxes (default all) of xs, ys, cs but box `skip`
    (the pushed box, when it is among them), and the boxes of moments `line_reference` for the line
    entry (at least 2 for it to count); None for a push shorter than MIN_PUSH_R."""
    sx, sy = start
    ex, ey = end
    length = math.hypot(ex - sx, ey - sy)
    if length < MIN_PUSH_R:
        return None
    # Squared distances to the nearest like and unlike box from both ends, in one pass.
    inf = math.inf
    like_s = like_e = unlike_s = unlike_e = inf
    whole = n is None or n == len(xs)
    boxes = zip(xs, ys, cs, strict=True) if whole else zip(xs[:n], ys[:n], cs[:n], strict=True)
    for i, (x, y, c) in enumerate(boxes):
        if i == skip:
            continue
        ax, ay, bx, by = x - sx, y - sy, x - ex, y - ey
        d_s, d_e = ax * ax + ay * ay, bx * bx + by * by
        if c == color:
            if d_s < like_s:
                like_s = d_s
            if d_e < like_e:
                like_e = d_e
        else:
            if d_s < unlike_s:
                unlike_s = d_s
            if d_e < unlike_e:
                unlike_e = d_e
    gains = [(wall_dist(sx, sy) - wall_dist(ex, ey)) / length, 0.0, 0.0, 0.0]
    if like_s < inf:
        gains[1] = (math.sqrt(like_s) - math.sqrt(like_e)) / length
    if line_reference is not None and line_reference[0] >= 2:
        gains[2] = spread_ratio(with_point(line_reference, sx, sy)) - spread_ratio(with_point(line_reference, ex, ey))
    if unlike_s < inf:
        gains[3] = (math.sqrt(unlike_s) - math.sqrt(unlike_e)) / length
    return length, gains


class PushGains:
    """The G block, one `step` per observation. Stateless but for a memo of the last step's output."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._key: tuple | None = None
        self._out: list[float] = []

    def step(self, snapshot: SceneSnapshot, xs: Sequence[float], ys: Sequence[float], cs: Sequence[int]) -> list[float]:
        """Gains (len(GAIN_NAMES),) from one snapshot; xs, ys (N,) its boxes in arena radii, cs (N,)
        their colour indices, in the snapshot's track order (entries past its tracks are ignored)."""
        n = len(snapshot.track_ids)
        finished = snapshot.pushes
        latest = finished[-LINE_REFERENCE_PUSHES:]
        key = (xs[:n], ys[:n], snapshot.track_ids, latest, snapshot.active, snapshot.arena_radius_m)
        if key == self._key:
            return list(self._out)
        scale = 1.0 / snapshot.arena_radius_m
        index = {tid: i for i, tid in enumerate(snapshot.track_ids)}
        latest_boxes = list(dict.fromkeys(index[e.track_id] for e in latest if e.track_id in index))
        reference = moments(xs, ys, latest_boxes)
        pushes = [(e.t_start_ns, e.track_id, e.color, e.start_xy_m, e.end_xy_m) for e in finished[-RECENT_PUSHES:]]
        pushes += [(a.t_start_ns, a.track_id, a.color, a.start_xy_m, a.xy_m) for a in snapshot.active]
        pushes.sort(key=lambda q: q[0])
        recent = []
        for _, track_id, color, start_m, end_m in pushes[-RECENT_PUSHES:]:
            k = index.get(track_id, -1)
            gain = push_gain(
                (start_m[0] * scale, start_m[1] * scale),
                (end_m[0] * scale, end_m[1] * scale),
                _COLOR_INDEX[color],
                xs,
                ys,
                cs,
                with_point(reference, xs[k], ys[k], -1) if k in latest_boxes else reference,
                skip=k,
                n=n,
            )
            if gain is not None:
                recent.append(gain)
        if recent:
            total = 0.0
            mean = [0.0] * len(GAIN_KINDS)
            for length, g in recent:
                total += length
                for j, v in enumerate(g):
                    mean[j] += length * v
            out = [*recent[-1][1], *(v / total for v in mean)]
        else:
            out = [0.0] * len(GAIN_NAMES)
        self._key, self._out = key, out
        return list(out)
