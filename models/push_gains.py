"""Block G: what each recent push did toward each goal, per distance pushed.

A push moves one box from s to e while the others stand. Each goal drives a distance of that box
toward zero, and the block holds how much of that distance the push removed:

- wall: the box's distance to the wall;
- like: its distance to the nearest box of its colour (groups);
- unlike: its distance to the nearest box of another colour (a line or a wall of mixed colours
  brings other colours together, groups keep them apart);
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

from pipeline.records import COLORS, SceneSnapshot

GAIN_KINDS: tuple[str, ...] = ("wall", "like", "line", "unlike")
GAIN_NAMES: tuple[str, ...] = tuple(f"gain_{scope}_{kind}" for scope in ("last", "recent") for kind in GAIN_KINDS)

# The latest push alone flips with every push; three say what the person has lately been doing
# while still following a change of goal within two pushes.
RECENT_PUSHES = 3
# The line entry's reference: the boxes of this many latest finished pushes (the study's f7 looks at
# the last 3-4 pushed boxes; one more, as the measured push's own box is left out of it).
LINE_REFERENCE_PUSHES = 5
MIN_PUSH_R = 1e-3  # arena radii
_TINY = 1e-12
_COLOR_INDEX = {c: i for i, c in enumerate(COLORS)}


def wall_distance(x: float, y: float) -> float:
    """Distance (arena radii) from a point inside the unit disk to its edge, 0 outside."""
    h = math.hypot(x, y)
    return 1.0 - h if h < 1.0 else 0.0


def spread_ratio(xs: Sequence[float], ys: Sequence[float]) -> float:
    """sqrt(minor / major) spread of points (N >= 2): 0 when they lie on a line, 1 for a round
    cloud (or all points equal)."""
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = syy = sxy = 0.0
    for x, y in zip(xs, ys, strict=True):
        dx, dy = x - mx, y - my
        sxx += dx * dx
        syy += dy * dy
        sxy += dx * dy
    half_trace = 0.5 * (sxx + syy)
    disc = math.sqrt(max(half_trace * half_trace - (sxx * syy - sxy * sxy), 0.0))
    major, minor = half_trace + disc, max(half_trace - disc, 0.0)
    return math.sqrt(minor / major) if major > _TINY else 1.0


def _nearest(x: float, y: float, xs: Sequence[float], ys: Sequence[float], members: Sequence[int]) -> float | None:
    best = None
    for i in members:
        d = math.hypot(xs[i] - x, ys[i] - y)
        if best is None or d < best:
            best = d
    return best


def push_gain(
    start: tuple[float, float],
    end: tuple[float, float],
    color: int,
    xs: Sequence[float],
    ys: Sequence[float],
    cs: Sequence[int],
    others: Sequence[int],
    line_reference: Sequence[int],
) -> tuple[float, list[float]] | None:
    """(length, gains (len(GAIN_KINDS),)) of one push from `start` to `end` (arena radii) of a box
    of colour index `color`, against the boxes `others` (indices into xs, ys, cs; the pushed box
    left out) and the boxes `line_reference` for the line entry (at least 2 for it to count);
    None for a push shorter than MIN_PUSH_R."""
    sx, sy = start
    ex, ey = end
    length = math.hypot(ex - sx, ey - sy)
    if length < MIN_PUSH_R:
        return None
    like = [i for i in others if cs[i] == color]
    unlike = [i for i in others if cs[i] != color]
    gains = [(wall_distance(sx, sy) - wall_distance(ex, ey)) / length, 0.0, 0.0, 0.0]
    if like:
        gains[1] = (_nearest(sx, sy, xs, ys, like) - _nearest(ex, ey, xs, ys, like)) / length
    if len(line_reference) >= 2:
        rx = [xs[i] for i in line_reference]
        ry = [ys[i] for i in line_reference]
        gains[2] = spread_ratio([*rx, sx], [*ry, sy]) - spread_ratio([*rx, ex], [*ry, ey])
    if unlike:
        gains[3] = (_nearest(sx, sy, xs, ys, unlike) - _nearest(ex, ey, xs, ys, unlike)) / length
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
                [i for i in range(n) if i != k],
                [i for i in latest_boxes if i != k],
            )
            if gain is not None:
                recent.append(gain)
        if recent:
            total = sum(length for length, _ in recent)
            mean = [sum(length * g[j] for length, g in recent) / total for j in range(len(GAIN_KINDS))]
            out = [*recent[-1][1], *mean]
        else:
            out = [0.0] * len(GAIN_NAMES)
        self._key, self._out = key, out
        return list(out)
