"""Push detection: rest/moving hysteresis on each box's position.

A box is *at rest* while its smoothed positions over the last `min_rest_s` seconds of visible
time stay within `rest_radius_m` of their median (a fraction `rest_outlier_frac` of stray positions
is tolerated) and have not drifted: the medians of the window's first and last thirds lie within
`rest_radius_m` of each other. From rest it starts *moving* once its smoothed position leaves the
rest position by more than `move_dist_m`; it has been *pushed* once it is at rest again. The push
starts where the box rested and when its smoothed position was last near there, and ends where
it came to rest and when it first arrived there (the first of the positions that stay near the
new rest position). A push shorter than `min_push_dist_m` (start to end) is
jitter and yields no event, unless its smoothed positions took the box at least
`min_round_trip_m` (and `min_push_dist_m`) away and its arrival back came after that farthest
position, reached by motion seen (positions after a jump across a hidden spell do not count until
the box has been seen at rest on views all taken since: such a view may be another box's): a box
pushed out and back, with no rest long enough to split the two (the person walked over it at the
far end), was pushed, and a partial view of a box at rest shifts
its centroid by at most half a side. A far spell shorter than `max_excursion_s` (at most
`min_rest_s`) is still dated to the old rest (the arrival skips such excursions), so a quick
out-and-back without a pause stays jitter. The bound is below `min_rest_s` because a box can be
pushed past its place and pulled back in a couple of seconds (an overshoot): dated from before it,
such a push ends when the box first passed its place, seconds early.

Why positions rather than a speed threshold. Pushes that turn a box are slowed to a few
cm/s, and mid-push pauses last up to ~1.5 s. A speed threshold low enough for slow pushes
sits inside the speed noise, and every noisy sample above the rest speed restarts the rest
clock. Spread of positions over a rest window averages the noise over many samples: a box
at rest spreads by its detection noise only (a few mm to ~1 cm), a box pushed even at
0.03 m/s spreads by ~4 cm over a 2.5 s window. `min_rest_s` is longer than the longest
mid-push pause plus the time a starting or stopping box spends within `rest_radius_m` of
its stop, so a pause does not split a push; the end time is taken from the positions, so
this wait delays when a push is reported but not the end time reported.

Why a drift test beside the spread. A box creeping at speed v across the whole window spreads
by only v min_rest_s / 2 either side of the median, so the spread alone takes a push slowed to
2 cm/s, or a slow push around a short pause, for a rest: the push ends mid-way, is dropped as
shorter than `min_push_dist_m`, and the rest position moves on with the box. Such pushes come
from turning large boxes: a turn is rate-limited, and the box side, not the arena, sets how far
the centre moves meanwhile. The medians of a steady creep's first and last thirds lie 2/3 of its
length apart, so it passes for rest only below 1.5 `rest_radius_m` / `min_rest_s` (1.5 cm/s with
the defaults), where the box moves less than the rest radius per window. A still box's thirds
agree to its smoothed noise (a few mm), and each third keeps a majority of inliers when the
tolerated stray positions gather in it (`rest_outlier_frac` < 1/6). Limits: a window that holds
a pause with slow motion on both sides has ends dominated by the pause, so slow pushes with long
pauses can still split, and motion within `rest_radius_m` of the stop (the end of a slow push)
is rest by definition. The test only finds fewer rests, so pauses split pushes less and jitter
starts none.

Smoothed position and velocity come from the least-squares line through the visible
positions of the last `speed_window_s` seconds (`WindowSpeed`): the line passes through the
mean position at the mean time, so each estimate is attributed to that time.

Occlusion. Hidden samples (track.visible False) are ignored: they neither start nor end a
push, and rest time counts visible time, so a box hidden by the person never comes to rest
while hidden. One exception: a moving box that shows again where it hid (within
`rest_radius_m`, raw positions) after a spell of at most `hidden_rest_max_s` rested meanwhile,
and the spell counts toward `min_rest_s`, as if seen: the person who stops a box and walks over
it to push it on from another side hides it for a second or so, and a rest of 2.8 s with 1 s of it
hidden would otherwise not split two pushes. It still takes views after the spell to confirm the
rest; a box at rest is not credited (a box the tracker holds still under cover may be starting to
move there). Positions are kept for a span of visible time too: a person who stops a box
and then walks over it hides it for seconds, and the positions from before, which date the
arrival, must outlast that. A box that reappears more than `move_dist_m` from where it was last
seen, while at rest, was pushed while hidden: the push starts at its last visible time and
position. A box seen moving up to a hidden spell and first seen at rest just after it stopped
inside the spell: its arrival is dated where its last speed would have brought it to the rest
position, not at the first view (the person who stopped it stood over it), within the spell
(`arrival_across_hidden_s`). At the end of the stream no later positions can confirm a rest, so there a box's
last half speed window of raw positions may end its push, brief dropouts bridged
(`PushHysteresis.finish`).

Units. Thresholds are absolute (m, s): people push boxes at similar speeds whatever the
arena size, and the defaults sit between detection noise (a few mm to ~1 cm where a pixel
spans 1.25 cm or less) and push displacements. In coarser views a pixel of centroid jitter
exceeds the rest radius, so the radius has a floor in pixels (`PushParams.at_scale`).

Cost. The detector runs every frame on every box, live, in replays and over hours of
simulated trials, so the per-frame step avoids the median and quantile of the rest test
whenever a bound decides it (`RestWindow.check`), keeps running windows instead of
rebuilding arrays, and takes the velocity slope only when it is read. The shortcuts give
the verdicts, positions and times of the plain computation (`RestWindow.rest` with an
explicit `min_rest_s` is that computation). Windows of tens of samples are summed, sorted and
measured in plain floats, in numpy's summation order (`pairwise_sum`, `median`): at that size
numpy's call overhead dominates, and the floats come out the same.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from enum import Enum
from itertools import islice

import numpy as np

from pipeline.errors import ConfigError
from pipeline.records import NS_PER_S, ActivePush, PushEvent, Track
from pipeline.validation import check_at_most_s

# Move distance over rest radius where the rest radius is raised to its pixel floor: the defaults'
# ratio (4 cm over 2.5 cm); a box must leave its rest disc by well over the disc's own size.
MOVE_OVER_REST = 1.6
# A box first seen at rest after a hidden spell longer than this (s) arrived during the spell
# (`arrival_across_hidden_s`): a frame or two missed at 10 fps or more is no spell.
HIDDEN_ARRIVAL_GAP_S = 0.25


# Upper bounds (s) that no way of pushing comes near: a pause of a minute, a minute of smoothing, a
# box hidden for a minute and found on its spot. A larger value is a slip of units or digits.
MAX_WINDOWS_S = {"min_rest_s": 60.0, "speed_window_s": 60.0, "hidden_rest_max_s": 60.0, "max_excursion_s": 60.0}


@dataclass(frozen=True, slots=True)
class PushParams:
    """Stop hysteresis of push detection: a box moves when it leaves its rest position by
    move_dist_m, and its push ends when it then stays within rest_radius_m for min_rest_s."""

    move_dist_m: float = 0.04  # a box at rest starts moving when it is this far from where it rested
    rest_radius_m: float = 0.025  # ... and is at rest again while it stays within this of one place
    min_rest_s: float = 2.5  # ... for this long (a shorter pause does not end the push)
    rest_outlier_frac: float = 0.1  # positions of the rest window allowed outside rest_radius_m
    # A person walking past a box that has just stopped shifts the centroid of its visible part for a
    # second or so; a box pushed past its place and pulled back is away for longer (see the module).
    max_excursion_s: float = 1.5  # a far spell this short (and within min_rest_s) before a rest is no departure
    min_push_dist_m: float = 0.05  # a move shorter than this, start to end, is jitter, not a push ...
    min_round_trip_m: float = 0.2  # ... unless the box went this far from its start and came back; 0: never
    speed_window_s: float = 1.0  # positions are smoothed over this window before the tests
    rest_radius_px: float = 2.0  # floor of rest_radius_m in image pixels (move_dist_m follows it); 0: none
    # A box seen moving into a hidden spell and at rest right after it arrived inside the spell, where
    # its last speed brings it to the rest position (`arrival_across_hidden_s`).
    arrival_by_last_speed: bool = True  # date a push that ends hidden by the box's last speed; false: first view
    # The person who stopped a box and steps over it hides its rest: such a spell counts toward min_rest_s.
    # Bounded as a guard: pushing a box away and back onto its spot unseen takes two pushes and a walk.
    hidden_rest_max_s: float = 4.0  # a moving box hidden this long at most, seen again where it hid, rested; 0: never

    def __post_init__(self) -> None:
        for key in ("move_dist_m", "rest_radius_m", "min_rest_s", "min_push_dist_m", "speed_window_s"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"push.{key} must be a finite number > 0, got {value!r}")
        for key in ("rest_radius_px", "min_round_trip_m", "hidden_rest_max_s", "max_excursion_s"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"push.{key} must be a finite number >= 0, got {value!r}")
        check_at_most_s("push", self, MAX_WINDOWS_S)
        if not isinstance(self.arrival_by_last_speed, bool):
            raise ConfigError(f"push.arrival_by_last_speed must be true or false, got {self.arrival_by_last_speed!r}")
        f = self.rest_outlier_frac
        if not (isinstance(f, (int, float)) and 0.0 <= f < 0.5):
            raise ConfigError(f"push.rest_outlier_frac must be in [0, 0.5), got {f!r}")
        if self.rest_radius_m >= self.move_dist_m:
            raise ConfigError(
                f"push.rest_radius_m must be < move_dist_m ({self.move_dist_m}), got {self.rest_radius_m}"
            )

    @property
    def excursion_s(self) -> float:
        """The longest far spell the arrival skips (s): `max_excursion_s`, never past `min_rest_s`."""
        return min(self.max_excursion_s, self.min_rest_s)

    def at_scale(self, m_per_px: float | None) -> PushParams:
        """These parameters for a camera view of `m_per_px` metres per pixel (None: positions not
        from an image): the rest radius raised to `rest_radius_px` pixels, the move distance with it.

        In a coarse view (a 2 m arena at 320x240 spans ~70 px of radius, ~3 cm a pixel) a still box's
        centroid steps by a pixel as boundary pixels flip with noise and compression, and by more when
        the split of a blob of touching same-coloured boxes changes between frames (1.5 px measured);
        a rest radius below that never sees such a box at rest while anything moves nearby.
        The move distance is kept at least `MOVE_OVER_REST` raised radii: a fixed ratio, so a smaller
        metric `rest_radius_m` never makes a coarse view's move distance larger. `min_push_dist_m` is
        not raised: in such a view a push shorter than the move distance (9 cm at 2.8 cm a pixel)
        is not seen to start.
        """
        if not m_per_px or m_per_px <= 0 or self.rest_radius_px * m_per_px <= self.rest_radius_m:
            return self
        rest_m = self.rest_radius_px * m_per_px
        return replace(self, rest_radius_m=rest_m, move_dist_m=max(self.move_dist_m, MOVE_OVER_REST * rest_m))


@dataclass(frozen=True, slots=True)
class SpeedSample:
    """Windowed least-squares motion estimate, attributed to the window's mean time."""

    t_s: float
    xy_m: tuple[float, float]
    v_mps: tuple[float, float]

    @property
    def speed_mps(self) -> float:
        return math.hypot(*self.v_mps)


def pairwise_sum(values: Sequence[float]) -> float:
    """Sum of the (n,) values in numpy's order (pairwise over blocks of 128, eight running sums
    within a block), so equal to `np.sum` bit for bit: the few-sample windows of the per-frame
    step are summed in plain floats without changing the results of the array computation."""
    return _pairwise(values, 0, len(values))


def _pairwise(a: Sequence[float], lo: int, n: int) -> float:
    if n < 8:
        total = -0.0
        for i in range(lo, lo + n):
            total += a[i]
        return total
    if n <= 128:
        r0, r1, r2, r3, r4, r5, r6, r7 = (a[i] for i in range(lo, lo + 8))
        i, stop = lo + 8, lo + n - n % 8
        while i < stop:
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
            i += 8
        total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        for j in range(i, lo + n):
            total += a[j]
        return total
    half = n // 2
    half -= half % 8
    return _pairwise(a, lo, half) + _pairwise(a, lo + half, n - half)


def median(values: list[float]) -> float:
    """numpy's median of the (n,) values, n >= 1: the middle one, or the mean of the two middle ones."""
    v = sorted(values)
    mid = len(v) // 2
    return v[mid] if len(v) % 2 else (v[mid - 1] + v[mid]) / 2.0


class TimeMeans:
    """Means of windows of times, shared by the boxes of one detector.

    Boxes seen in the same frames hold the same window of times, so its mean is taken once per
    frame. It stays numpy's mean (pairwise summation) rather than a running sum: reported times
    are rounded to the nanosecond from it, and a window of frame times often averages to exactly
    half a nanosecond, where the last bit decides the rounding.
    """

    def __init__(self, max_windows: int = 64) -> None:
        self._max_windows = max_windows
        self._by_window: dict[tuple[float, ...], float] = {}

    def mean(self, t_s: deque[float]) -> float:
        """Mean (s) of the (n,) times, n >= 1."""
        key = tuple(t_s)
        mean = self._by_window.get(key)
        if mean is None:
            if len(self._by_window) >= self._max_windows:
                self._by_window.clear()
            mean = self._by_window[key] = pairwise_sum(key) / len(key)
        return mean


class WindowSpeed:
    """Least-squares velocity over the visible positions of the last `window_s` seconds.

    `push` is the per-frame step: it leaves the estimate's time and mean position in `t_s`,
    `x_m`, `y_m` and defers the slope to `velocity()`, which boxes at rest never need.
    """

    def __init__(self, window_s: float, *, time_means: TimeMeans | None = None) -> None:
        self.window_s = window_s
        self._means = time_means if time_means is not None else TimeMeans()
        self._t: deque[float] = deque()
        self._x: deque[float] = deque()
        self._y: deque[float] = deque()
        self._slope_due = False  # the window holds the last estimate's samples; its slope is not taken yet
        self._v: tuple[float, float] = (0.0, 0.0)
        self.t_s = 0.0
        self.x_m = 0.0
        self.y_m = 0.0

    def clear(self) -> None:
        self._take_slope()
        self._t.clear()
        self._x.clear()
        self._y.clear()

    def add(self, t_s: float, xy_m: tuple[float, float]) -> SpeedSample | None:
        """Add a visible position; return the estimate once the window spans half its length."""
        if not self.push(t_s, xy_m[0], xy_m[1]):
            return None
        return SpeedSample(self.t_s, (self.x_m, self.y_m), self.velocity())

    def push(self, t_s: float, x_m: float, y_m: float) -> bool:
        """Add a visible position; True when a new estimate (`t_s`, `x_m`, `y_m`, `velocity()`) is ready."""
        t, x, y = self._t, self._x, self._y
        cut_s = t_s - self.window_s - 1e-9
        t.append(t_s)
        x.append(x_m)
        y.append(y_m)
        gone: list[tuple[float, float, float]] = []  # evicted (t, x, y), kept while the last slope is due
        while t[0] < cut_s:
            sample = (t.popleft(), x.popleft(), y.popleft())
            if self._slope_due:
                gone.append(sample)
        n = len(t)
        if n < 2 or t[-1] - t[0] < 0.5 * self.window_s:
            if self._slope_due:
                # The window changed without a new estimate: the last one's slope stays readable,
                # taken over its own samples (those evicted now and all but the newest).
                kept = range(n - 1)
                self._set_slope([*(g[0] for g in gone), *(t[i] for i in kept)],
                                [*(g[1] for g in gone), *(x[i] for i in kept)],
                                [*(g[2] for g in gone), *(y[i] for i in kept)])
            return False
        self.t_s = self._means.mean(t)
        # Sequential sums: bit for bit numpy's mean over axis 0 of the (n,2) positions.
        self.x_m = sum(self._x) / n
        self.y_m = sum(self._y) / n
        self._slope_due = True
        return True

    def velocity(self) -> tuple[float, float]:
        """Velocity (m/s) of the last estimate; (0, 0) before the first."""
        self._take_slope()
        return self._v

    def _take_slope(self) -> None:
        if self._slope_due:
            self._set_slope(self._t, self._x, self._y)

    def _set_slope(self, t_s: Iterable[float], x_m: Iterable[float], y_m: Iterable[float]) -> None:
        """The last estimate's velocity from its window's samples: (n,) times, x and y each."""
        self._slope_due = False
        t_mean, x_mean, y_mean = self.t_s, self.x_m, self.y_m
        # slope = sum(tc * (xy - mean)) / sum(tc^2)   (ordinary least squares); the numerators
        # summed in order and the denominator pairwise, as numpy sums the (n,2) and (n,) arrays.
        sx = sy = 0.0
        tc2 = []
        for t, x, y in zip(t_s, x_m, y_m, strict=True):
            tc = t - t_mean
            sx += tc * (x - x_mean)
            sy += tc * (y - y_mean)
            tc2.append(tc * tc)
        den = pairwise_sum(tc2)
        self._v = (sx / den, sy / den)


@dataclass(frozen=True, slots=True)
class Rest:
    """A box found at rest: where (median position) and since when (first position near it)."""

    t_since_s: float
    xy_m: tuple[float, float]


class RestCheck(Enum):
    """Verdict of `RestWindow.check`."""

    MOVED = "moved"  # not at rest over the last min_rest_s of visible time
    AT_REST = "at rest"
    AT_REST_NEAR = "at rest, newest near"  # at rest, and the newest position within radius_m of the rest position


class RestWindow:
    """Recent visible positions of one box and the at-rest test over `min_rest_s` of visible time.

    Positions are kept for `horizon_s` seconds of visible time: the gap across a hidden spell
    counts neither as rest time (unless `add` is told the box rested meanwhile) nor toward the
    horizon, so a box that stopped, was then walked over, and shows again keeps the positions that
    date its arrival.

    The test (`rest`) takes the median of the window's n positions and the `1 - outlier_frac`
    quantile of their distances d to it, and the drift between the medians of its first and last
    p = max(1, floor(n / 3)) positions (`window_drift_m`). `check` gives the same verdict and
    mostly skips all three, using a = n - 1 - floor((1 - outlier_frac)(n - 1)), the number of
    distances above the quantile's lower neighbour:

    - At rest for sure. All but m positions lie within core = radius_m / (1 + sqrt 2) of a
      reference point c (the last median computed). When those inliers are the majority, the
      coordinate-wise median lies in the square of half-side core about c, so every inlier lies
      within core + sqrt(2) core = radius_m of it; with m < a (or m = 0) both neighbours of the
      quantile are inliers. When the first and last p positions are all inliers, the medians of
      those thirds lie within core of c too (in the plane the coordinate-wise median lies in the
      convex hull of its points, and so in any disc that holds them), so the drift is at most
      2 core < radius_m.
    - Moved for sure. At rest, at most a distances exceed radius_m, so one of the oldest a + 1
      and one of the newest a + 1 positions lie within radius_m of the median: within
      2 radius_m of each other. If the oldest are all farther than that from the newest, the
      box moved.
    """

    def __init__(
        self, min_rest_s: float, radius_m: float, outlier_frac: float, horizon_s: float, *, excursion_s: float
    ) -> None:
        self.min_rest_s = min_rest_s
        self.excursion_s = excursion_s  # far spells this short before the rest window are no departure
        self.radius_m = radius_m
        self.outlier_frac = outlier_frac
        self.horizon_s = horizon_s
        self._t: deque[float] = deque()
        self._x: deque[float] = deque()
        self._y: deque[float] = deque()
        self._dt: deque[float] = deque()  # visible time since the previous sample (0 across a hidden spell)
        # Visible clock of each sample: its time less the hidden spells before it. Wall time exactly
        # while nothing was hidden, so an unbroken stream keeps the wall-time cut to the last bit.
        self._clock: deque[float] = deque()
        self._hidden_s = 0.0
        self._first = 0  # absolute index of the oldest kept sample
        self._backward = -1  # absolute index of the newest sample dated before its predecessor
        # The rest window's start: the newest sample k0 with min_rest_s of visible time after it,
        # once there is one (absolute index; None: to be found from the oldest sample).
        self._k0: int | None = None
        self._visible_after_k0_s = 0.0  # visible time from sample k0 to the newest
        # The at-rest bound: samples farther than core from the reference point.
        self._core_m = radius_m / (1.0 + math.sqrt(2.0)) * (1.0 - 1e-9)
        self._core2_m2 = self._core_m * self._core_m
        self._ref: tuple[float, float] | None = None
        self._far: deque[int] = deque()  # absolute indices
        # The window last found at rest, [start, end) absolute; its median once computed.
        self._rest_span: tuple[int, int] | None = None
        self._rest_xy: tuple[float, float] | None = None

    def add(self, t_s: float, xy_m: tuple[float, float], *, after_gap: bool, gap_is_rest: bool = False) -> None:
        """Add a position; `after_gap`: a hidden spell precedes it, which counts as rest time only with
        `gap_is_rest` (the horizon counts visible time either way)."""
        x, y = xy_m
        t, dts = self._t, self._dt
        index = self._first + len(t)
        dt = 0.0 if (after_gap and not gap_is_rest) or not t else t_s - t[-1]
        if after_gap and t:
            self._hidden_s += max(t_s - t[-1], 0.0)
        clock = t_s - self._hidden_s
        if dt < 0.0:
            self._backward = index
            self._k0 = None
        self._visible_after_k0_s += dt
        t.append(t_s)
        self._x.append(x)
        self._y.append(y)
        dts.append(dt)
        self._clock.append(clock)
        ref = self._ref
        if ref is not None:
            dx, dy = x - ref[0], y - ref[1]
            if dx * dx + dy * dy > self._core2_m2:
                self._far.append(index)
        cut_s = clock - self.horizon_s - 1e-9
        while self._clock[0] < cut_s:
            if self._rest_span is not None and self._rest_span[0] == self._first:
                self.rest_xy_m()  # its first sample is about to go
            if self._k0 == self._first:
                self._k0 += 1
                self._visible_after_k0_s -= dts[1]
            t.popleft()
            self._x.popleft()
            self._y.popleft()
            dts.popleft()
            self._clock.popleft()
            self._first += 1

    def rest(self, min_rest_s: float | None = None) -> Rest | None:
        """The rest the box is in now, or None when it moved within the last `min_rest_s` visible
        seconds (default: the window's own `min_rest_s`)."""
        if min_rest_s is not None or not self._bounds_apply():
            return self._plain_rest(self.min_rest_s if min_rest_s is None else min_rest_s)
        if len(self._t) < 3:
            return None
        k0 = self._rest_start()
        if k0 is None or self._surely_moved(k0):
            return None
        return self._exact_rest(k0, arrival=True)

    def check(self) -> RestCheck:
        """Whether `rest()` would find the box at rest, computing its median only when no bound decides."""
        if not self._bounds_apply():
            rest = self._plain_rest(self.min_rest_s)
            if rest is None:
                return RestCheck.MOVED
            self._rest_span, self._rest_xy = None, rest.xy_m
            return RestCheck.AT_REST
        if len(self._t) < 3:
            return RestCheck.MOVED
        k0 = self._rest_start()
        if k0 is None:
            return RestCheck.MOVED
        end = self._first + len(self._t)
        if self._ref is not None:
            while self._far and self._far[0] < k0:
                self._far.popleft()
            far, n = self._far, end - k0
            m = len(far)
            if m == 0 or (m < self._beyond_quantile(n) and 2 * m < n and far[0] >= k0 + _third(n)
                          and far[-1] < end - _third(n)):
                # The newest position is an inlier: within core of c, so within radius_m of the median.
                self._rest_span, self._rest_xy = (k0, end), None
                return RestCheck.AT_REST_NEAR
        if self._surely_moved(k0):
            return RestCheck.MOVED
        return RestCheck.MOVED if self._exact_rest(k0, arrival=False) is None else RestCheck.AT_REST

    @property
    def oldest_t_s(self) -> float | None:
        """Time (s) of the oldest position kept (None when empty)."""
        return self._t[0] if self._t else None

    def rest_xy_m(self) -> tuple[float, float]:
        """Median position (m) of the window last found at rest by `check` or `rest`."""
        if self._rest_xy is None:
            assert self._rest_span is not None, "no window found at rest yet"
            start, end = (k - self._first for k in self._rest_span)
            self._rest_span = None
            self._rest_xy = (median(list(islice(self._x, start, end))), median(list(islice(self._y, start, end))))
        return self._rest_xy

    # -- internals -----------------------------------------------------------------------------

    def _bounds_apply(self) -> bool:
        """The monotone window start and the bounds need time to run forward inside the window."""
        return self._backward <= self._first

    def _rest_start(self) -> int | None:
        """Absolute index of the newest sample with at least min_rest_s of visible time after it."""
        first, dt = self._first, self._dt
        need_s = self.min_rest_s - 1e-9
        k = self._k0
        if k is None:
            k = self._k0 = first
            self._visible_after_k0_s = sum(islice(dt, 1, None))
        if self._visible_after_k0_s < need_s:
            return None
        # Visible time after a sample only grows as samples arrive, so the start only moves forward.
        # A running sum of the steps after it (rather than a clock since the first sample) keeps
        # the rounding at that of a few seconds, however long the stream.
        end = first + len(dt)
        while k + 1 < end and self._visible_after_k0_s - dt[k + 1 - first] >= need_s:
            self._visible_after_k0_s -= dt[k + 1 - first]
            k += 1
        self._k0 = k
        return k

    def _beyond_quantile(self, n: int) -> int:
        """a: how many of n distances lie above the quantile's lower neighbour (numpy's 'linear' index)."""
        return n - 1 - math.floor((n - 1) * (1.0 - self.outlier_frac))

    def _surely_moved(self, k0: int) -> bool:
        first, end = self._first, self._first + len(self._t)
        a = self._beyond_quantile(end - k0)
        if 2 * (a + 1) > end - k0:
            return False
        x, y = self._x, self._y
        px, py = x[-1], y[-1]
        newest_spread2 = 0.0
        for j in range(end - 1 - a - first, end - 1 - first):
            newest_spread2 = max(newest_spread2, (x[j] - px) ** 2 + (y[j] - py) ** 2)
        oldest_gap2 = math.inf
        for j in range(k0 - first, k0 + a + 1 - first):
            oldest_gap2 = min(oldest_gap2, (x[j] - px) ** 2 + (y[j] - py) ** 2)
        return math.sqrt(oldest_gap2) - math.sqrt(newest_spread2) > 2.0 * self.radius_m * (1.0 + 1e-9)

    def _exact_rest(self, k0: int, *, arrival: bool) -> Rest | None:
        """The rest test on the window from absolute index k0, as `_plain_rest` computes it.

        Without `arrival`, t_since_s is left NaN. Re-centres the at-rest bound on the median.
        """
        # Plain floats: the window holds tens of positions, too few for numpy's call overhead to pay.
        k = k0 - self._first
        xs, ys = list(self._x), list(self._y)  # (n,) each
        wx, wy = xs[k:], ys[k:]
        mx, my = median(wx), median(wy)
        d_win = [math.sqrt((x - mx) * (x - mx) + (y - my) * (y - my)) for x, y in zip(wx, wy, strict=True)]
        if not self._quantile_within(d_win) or _drift_m(wx, wy) > self.radius_m:
            return None
        med_xy = (mx, my)
        core_m = self._core_m
        self._ref = med_xy
        self._far = deque(k0 + i for i, d in enumerate(d_win) if d > core_m)
        self._rest_span, self._rest_xy = None, med_xy
        if not arrival:
            return Rest(math.nan, med_xy)
        d = [math.sqrt((x - mx) * (x - mx) + (y - my) * (y - my)) for x, y in zip(xs[:k], ys[:k], strict=True)]
        t = list(self._t)
        return Rest(t[_arrival_index(d + d_win, k, self.radius_m, t, self.excursion_s)], med_xy)

    def _quantile_within(self, d: list[float]) -> bool:
        """quantile(d, 1 - outlier_frac) <= radius_m, d (n,); counts decide unless a neighbour is at the radius."""
        n = len(d)
        lo = math.floor((n - 1) * (1.0 - self.outlier_frac))
        inner_m, outer_m = self.radius_m * (1.0 - 1e-9), self.radius_m * (1.0 + 1e-9)
        if sum(1 for v in d if v <= inner_m) >= min(lo + 2, n):
            return True
        if sum(1 for v in d if v <= outer_m) <= lo:
            return False
        return float(np.quantile(np.asarray(d), 1.0 - self.outlier_frac)) <= self.radius_m

    def _plain_rest(self, min_rest_s: float) -> Rest | None:
        """The rest test computed directly over the whole window."""
        n = len(self._t)
        if n < 3:
            return None
        t = np.fromiter(self._t, dtype=float, count=n)  # (n,)
        dt = np.fromiter(islice(self._dt, 1, None), dtype=float, count=n - 1)  # t[k+1] - t[k], 0 across a gap
        visible_s = np.concatenate((np.cumsum(dt[::-1])[::-1], [0.0]))  # (n,) visible time from sample k to now
        first = np.flatnonzero(visible_s >= min_rest_s - 1e-9)
        if len(first) == 0:
            return None
        k0 = int(first[-1])
        xy = np.column_stack(
            (np.fromiter(self._x, dtype=float, count=n), np.fromiter(self._y, dtype=float, count=n))
        )  # (n,2)
        med = np.median(xy[k0:], axis=0)
        d = np.linalg.norm(xy - med, axis=1)  # (n,)
        if float(np.quantile(d[k0:], 1.0 - self.outlier_frac)) > self.radius_m:
            return None
        if window_drift_m(xy[k0:]) > self.radius_m:
            return None
        arrival = _arrival_index(d, k0, self.radius_m, t, self.excursion_s)
        return Rest(float(t[arrival]), (float(med[0]), float(med[1])))


def _third(n: int) -> int:
    """Positions in each end part of a rest window of n positions (the drift test)."""
    return max(1, n // 3)


def window_drift_m(xy_m: np.ndarray) -> float:
    """Net displacement (m) across a window of positions: the distance between the coordinate-wise
    medians of its first and last max(1, n // 3) positions; xy_m (n,2), oldest first, n >= 1."""
    return _drift_m(xy_m[:, 0].tolist(), xy_m[:, 1].tolist())


def _drift_m(x_m: list[float], y_m: list[float]) -> float:
    """`window_drift_m` of the positions with coordinates x_m (n,), y_m (n,)."""
    p = _third(len(x_m))
    return math.hypot(median(x_m[-p:]) - median(x_m[:p]), median(y_m[-p:]) - median(y_m[:p]))


def _arrival_index(d: Sequence[float], k0: int, radius_m: float, t_s: Sequence[float], max_excursion_s: float) -> int:
    """Index of the arrival at rest: d (n,) distances to the rest position, k0 the rest window's
    start, t_s (n,) the samples' times (s)."""
    # Arrival: just after the last position, before the rest window, that lay outside the radius.
    # The tolerated outliers may include the tail of the arrival at the window's start: skip
    # that run too, so the end is not dated early by up to outlier_frac * min_rest_s.
    k_arrive = _settled_index(t_s[:k0], [v > radius_m for v in d[:k0]], max_excursion_s)
    return next((k for k in range(k_arrive, len(d)) if d[k] <= radius_m), k_arrive)


def _settled_index(t_s: Sequence[float], far: Sequence[bool], max_excursion_s: float) -> int:
    """First index after which the positions stay near, brief excursions excepted.

    t_s (n,) times, far (n,) bool: the position lies outside the rest radius. A far run that
    starts and ends near the rest position within `max_excursion_s` (from the last near sample
    before it to the first near one after it) is not a departure: a person walking past a box
    that has just stopped shifts the centroid of its visible part for a second or so, and a box
    cannot be pushed away and back onto the same spot that fast. The run of near samples before
    such an excursion belongs to the rest.
    """
    n = len(far)
    k = _after_last_far(far, n)
    while 0 < k < n:
        start = k - 1  # first sample of the far run that ends at k
        while start > 0 and far[start - 1]:
            start -= 1
        if start == 0 or t_s[k] - t_s[start - 1] > max_excursion_s:
            break
        k = _after_last_far(far, start)
    return k


def _after_last_far(far: Sequence[bool], stop: int) -> int:
    """Index just after the last True of far[:stop], 0 if none."""
    k = stop
    while k > 0 and not far[k - 1]:
        k -= 1
    return k


def raw_arrival_index(
    t_s: np.ndarray,
    xy_m: np.ndarray,
    rest_xy_m: tuple[float, float],
    radius_m: float,
    *,
    max_excursion_s: float = 0.0,
) -> int | None:
    """Index of the first raw position after which the box stays within `radius_m` of `rest_xy_m`.

    t_s (n,), xy_m (n,2) visible positions, oldest first. A median of three neighbours stands
    for each position, so one stray detection does not postpone the arrival, and departures
    that come back within `max_excursion_s` do not either (`_settled_index`). None if the
    newest position is not near the rest position.
    """
    n = t_s.shape[0]
    if n == 0:
        return None
    if n >= 3:
        stack = np.stack((xy_m[:-2], xy_m[1:-1], xy_m[2:]))  # (3, n-2, 2)
        xy_m = np.concatenate((xy_m[:1], np.median(stack, axis=0), xy_m[-1:]))
    far = np.linalg.norm(xy_m - np.asarray(rest_xy_m), axis=1) > radius_m
    if far[-1]:
        return None
    return _settled_index(t_s.tolist(), far.tolist(), max_excursion_s)


def arrival_across_hidden_s(
    t_s: np.ndarray, xy_m: np.ndarray, k: int, rest_xy_m: tuple[float, float], window_s: float
) -> float:
    """When a box first seen at rest at visible position k (t_s (n,), xy_m (n,2), oldest first)
    arrived, if it was hidden just before (a spell longer than `HIDDEN_ARRIVAL_GAP_S` ending at
    most half of `window_s` before position k: a track re-acquired after a long coast takes a few
    frames to settle on its box): it went on from where it was last seen, at the speed it had
    then (the least-squares speed of the visible positions of the last `window_s` seconds before
    the spell), until it reached the rest position `rest_xy_m`. The arrival lies inside the spell
    or at position k; t_s[k] when no such spell precedes it, or when the box was not seen moving.

    A person who stops a box and stays at it, or walks on over it, hides it for seconds: dated by
    its first view after that, the push would end when the person left, not when the box stopped.
    """
    t_k = float(t_s[k])
    j = k
    while j > 0 and t_k - t_s[j - 1] <= 0.5 * window_s and t_s[j] - t_s[j - 1] <= HIDDEN_ARRIVAL_GAP_S:
        j -= 1
    if j <= 0 or t_s[j] - t_s[j - 1] <= HIDDEN_ARRIVAL_GAP_S or t_k - t_s[j] > 0.5 * window_s:
        return t_k
    t_prev = float(t_s[j - 1])
    sel = slice(int(np.searchsorted(t_s[:j], t_prev - window_s, side="left")), j)
    t, xy = t_s[sel], xy_m[sel]
    if len(t) < 2:
        return t_k
    dt = t - t.mean()
    denom = float(dt @ dt)
    if denom <= 0.0:
        return t_k
    v = dt @ (xy - xy.mean(axis=0)) / denom  # (2,) m/s
    speed = math.hypot(float(v[0]), float(v[1]))
    dist = math.hypot(rest_xy_m[0] - float(xy_m[j - 1, 0]), rest_xy_m[1] - float(xy_m[j - 1, 1]))
    if speed <= 0.0:
        return t_k
    return min(t_k, t_prev + dist / speed)


def _ns(t_s: float) -> int:
    return int(round(t_s * NS_PER_S))


class PushHysteresis:
    """The rest/moving state machine of one track."""

    def __init__(self, track_id: int, color: str, params: PushParams, *, time_means: TimeMeans | None = None) -> None:
        self.track_id = track_id
        self.color = color
        self.params = params
        self.moving = False
        self._speed = WindowSpeed(params.speed_window_s, time_means=time_means)
        self._window = RestWindow(params.min_rest_s, params.rest_radius_m, params.rest_outlier_frac,
                                  horizon_s=2.0 * params.min_rest_s + params.speed_window_s,
                                  excursion_s=params.excursion_s)
        self._anchor: tuple[float, float] | None = None  # where the box rests (before a push starts)
        self._anchor_in_window = False  # the anchor is the rest window's median, computed when read
        self._near_anchor_t: float | None = None  # last time the smoothed position was near it
        self._start: tuple[float, tuple[float, float]] | None = None
        self._excursion_m = 0.0  # farthest smoothed position from the start during this push ...
        self._excursion_t = 0.0  # ... and its time (s)
        self._excursion_blind = False  # the push does not count its excursion (an unseen jump)
        self._unseen_jump = False  # the box jumped across a hidden spell and was not seen at rest since
        self._jump_t = 0.0  # ... at this time (s)
        self._last_visible: tuple[float, tuple[float, float]] | None = None
        self._raw: deque[tuple[float, tuple[float, float]]] = deque()  # visible (t_s, xy_m)
        self._raw_clock: deque[float] = deque()  # their times less the hidden spells before them
        self._raw_hidden_s = 0.0
        self._hidden = False
        self._gap_pending = False
        self._gap_is_rest = False  # the pending gap counts as rest time (`hidden_rest_max_s`)
        self.xy_m: tuple[float, float] = (0.0, 0.0)

    @property
    def v_mps(self) -> tuple[float, float]:
        """Smoothed velocity (m/s) at the last estimate."""
        return self._speed.velocity()

    def update(self, track: Track) -> PushEvent | None:
        """Feed this track's state for one frame; return a push that ended now, if any."""
        return self.step(track.t_ns, track.xy_m, track.visible)

    def step(self, t_ns: int, xy_m: tuple[float, float], visible: bool) -> PushEvent | None:
        """`update` from the track's time (ns), position (m) and visibility."""
        p = self.params
        t_s = t_ns / NS_PER_S
        self.xy_m = xy_m
        if not visible:
            self._hidden = True
            return None
        if self._hidden:
            self._hidden = False
            if self._last_visible is not None:
                t_prev, xy_prev = self._last_visible
                self._raw_hidden_s += max(t_s - t_prev, 0.0)
                jump = math.hypot(xy_m[0] - xy_prev[0], xy_m[1] - xy_prev[1])
                # Only a moving box: one at rest that shows where it hid may be starting to move under
                # cover (the tracker holds a covered box still), and its rest needs no credit.
                rested = self.moving and jump <= p.rest_radius_m and t_s - t_prev <= p.hidden_rest_max_s
                self._gap_is_rest = rested and (self._gap_is_rest or not self._gap_pending)
                if jump > p.move_dist_m:
                    if not self.moving:
                        anchor = self._anchor_xy()
                        self._begin(t_prev, anchor if anchor is not None else xy_prev)
                    # Unseen motion: where the track shows up may be another box's view, not a trip,
                    # until the box is seen at rest again.
                    self._unseen_jump = self._excursion_blind = True
                    self._jump_t = t_s
                if t_s - t_prev > p.speed_window_s:
                    self._speed.clear()
            self._gap_pending = True
        self._last_visible = (t_s, xy_m)
        raw, raw_clock = self._raw, self._raw_clock
        raw.append(self._last_visible)
        clock = t_s - self._raw_hidden_s
        raw_clock.append(clock)
        cut_s = clock - self._window.horizon_s - 1e-9  # visible time, as the rest window's
        while raw_clock[0] < cut_s:
            raw.popleft()
            raw_clock.popleft()
        speed = self._speed
        if not speed.push(t_s, xy_m[0], xy_m[1]):
            return None
        xy_s = (speed.x_m, speed.y_m)
        # The rest test runs on the smoothed positions: raw detections of a still box scatter by
        # up to ~1 cm, their window means by a few mm.
        self._window.add(speed.t_s, xy_s, after_gap=self._gap_pending, gap_is_rest=self._gap_is_rest)
        self._gap_pending = self._gap_is_rest = False
        if self.moving:
            x0, y0 = self._start[1]
            off = math.hypot(xy_s[0] - x0, xy_s[1] - y0)
            if off > self._excursion_m and not self._excursion_blind:
                self._excursion_m, self._excursion_t = off, speed.t_s
            rest = self._window.rest()
            return self._finish(rest) if rest is not None else None
        check = self._window.check()
        if check is not RestCheck.MOVED:
            self._anchor, self._anchor_in_window = None, True
            oldest = self._window.oldest_t_s
            if self._unseen_jump and oldest is not None and oldest >= self._jump_t:
                self._unseen_jump = False  # at rest on views all taken since the jump
        elif self._anchor is None and not self._anchor_in_window:
            self._anchor = xy_s
        if check is RestCheck.AT_REST_NEAR:
            near, far = True, False  # within rest_radius_m, which is < move_dist_m
        else:
            ax, ay = self._anchor_xy()
            off = math.hypot(xy_s[0] - ax, xy_s[1] - ay)
            near, far = off <= p.rest_radius_m, off > p.move_dist_m
        if near or self._near_anchor_t is None:
            self._near_anchor_t = speed.t_s
        if far:
            self._begin(self._near_anchor_t, self._anchor_xy())
        return None

    def finish(self) -> PushEvent | None:
        """End of stream: a moving box that has been still for at least min(min_rest_s, half a
        speed window) ends its push now (the stream stopped before the full rest time could pass).
        The smoothed positions decide first; failing them, the raw ones of the tail (`_tail_rest`).

        A recording may stop a fraction of a second after the last push, too soon for that. Its
        raw tail over half that time then also ends the push, with the rest radius halved with
        the time: the same bound on a creeping box's speed, so a box still pushed slowly at the
        end is not taken for one at rest."""
        if not self.moving:
            return None
        p = self.params
        need_s = min(p.min_rest_s, 0.5 * p.speed_window_s)
        rest = self._window.rest(need_s)
        if rest is None:
            rest = self._tail_rest(need_s)
        if rest is None:
            rest = self._tail_rest(0.5 * need_s, radius_m=0.5 * p.rest_radius_m)
        return self._finish(rest) if rest is not None else None

    def _tail_rest(self, need_s: float, radius_m: float | None = None) -> Rest | None:
        """The rest test on the raw visible positions of the stream's last `need_s` seconds, within
        `radius_m` (default `rest_radius_m`).

        The smoothed positions fall short at the end of a stream in two ways. Each is dated at
        its window's mean time, so they stop half a speed window before the last frame and their
        last `need_s` seconds span ~1.5 speed windows of raw positions; and a hidden frame voids
        the step across it, so a box that flickers (a person standing beside it, a box a few
        pixels wide) gathers no rest time at all. Here dropouts shorter than `need_s` are bridged: the
        per-frame rule counts visible time only so that later positions confirm a rest, and
        none will come; positions on both sides of a dropout shorter than `need_s` agree to
        within `rest_radius_m` only if the box stayed. At least three positions are needed, so
        the median outvotes one stray detection.
        """
        raw = self._raw
        if not raw:
            return None
        t_last = raw[-1][0]
        if sum(1 for t_s, _ in raw if t_s >= t_last - need_s - 1e-9) < 3:
            return None
        p = self.params
        radius_m = p.rest_radius_m if radius_m is None else radius_m
        window = RestWindow(p.min_rest_s, radius_m, p.rest_outlier_frac, horizon_s=math.inf, excursion_s=p.excursion_s)
        t_prev = raw[0][0]
        for t_s, xy_m in raw:
            window.add(t_s, xy_m, after_gap=t_s - t_prev > need_s)
            t_prev = t_s
        return window.rest(need_s)

    def _anchor_xy(self) -> tuple[float, float] | None:
        if self._anchor_in_window:
            self._anchor, self._anchor_in_window = self._window.rest_xy_m(), False
        return self._anchor

    def _begin(self, t_s: float, xy_m: tuple[float, float]) -> None:
        self.moving = True
        self._start = (t_s, xy_m)
        self._excursion_m = self._excursion_t = 0.0
        self._excursion_blind = self._unseen_jump

    def _finish(self, rest: Rest) -> PushEvent | None:
        assert self._start is not None
        t0, xy0 = self._start
        # The smoothed positions date the arrival well under detection noise; right before a
        # hidden spell their window is one-sided and lags, where the raw positions still date it.
        raw_t = np.fromiter((r[0] for r in self._raw), dtype=float, count=len(self._raw))
        raw_xy = np.array([r[1] for r in self._raw], dtype=float).reshape(-1, 2)
        k_raw = raw_arrival_index(raw_t, raw_xy, rest.xy_m, self.params.rest_radius_m,
                                  max_excursion_s=self.params.excursion_s)
        t_end = rest.t_since_s
        if k_raw is not None:
            t_raw = (arrival_across_hidden_s(raw_t, raw_xy, k_raw, rest.xy_m, self.params.speed_window_s)
                     if self.params.arrival_by_last_speed else float(raw_t[k_raw]))
            t_end = min(t_end, t_raw)
        self.moving = False
        self._start = None
        self._anchor, self._anchor_in_window = rest.xy_m, False
        self._near_anchor_t = None
        p = self.params
        # Out and back: far enough to be no partial view, never nearer than a push must go, and back
        # after it was far (a rest dated before the far position is the old one, its newest views
        # outvoted: a box seen once elsewhere after a hidden spell, as it is being pushed away).
        round_trip = (p.min_round_trip_m > 0 and self._excursion_m >= max(p.min_round_trip_m, p.min_push_dist_m)
                      and t_end > self._excursion_t)
        if math.hypot(rest.xy_m[0] - xy0[0], rest.xy_m[1] - xy0[1]) < p.min_push_dist_m and not round_trip:
            return None
        return PushEvent(
            track_id=self.track_id,
            color=self.color,
            t_start_ns=_ns(t0),
            t_end_ns=_ns(max(t_end, t0)),
            start_xy_m=xy0,
            end_xy_m=rest.xy_m,
        )

    def active(self) -> ActivePush | None:
        if not self.moving or self._start is None:
            return None
        return ActivePush(
            track_id=self.track_id,
            color=self.color,
            t_start_ns=_ns(self._start[0]),
            start_xy_m=self._start[1],
            xy_m=self.xy_m,
            v_mps=self.v_mps,
        )


class PushDetector:
    """Push events from tracks; one `update` per frame with that frame's tracks.

    `pushes` keeps every finished push (they are small), in the order they finished.
    """

    def __init__(self, params: PushParams | None = None) -> None:
        self.params = params if params is not None else PushParams()
        self._per_track: dict[int, PushHysteresis] = {}
        self._pushes: list[PushEvent] = []
        self._time_means = TimeMeans()

    def update(self, tracks: list[Track]) -> list[PushEvent]:
        """Feed one frame's tracks (visible or coasted); return the pushes that ended this frame."""
        events = []
        for track in tracks:
            det = self._per_track.get(track.track_id)
            if det is None:
                det = self._track(track.track_id, track.color)
            event = det.step(track.t_ns, track.xy_m, track.visible)
            if event is not None:
                events.append(event)
        return self._record(events)

    def finish(self) -> list[PushEvent]:
        """End of stream: the pushes of boxes that stopped shortly before the last frame (too
        recently for `min_rest_s` to pass). Call once, after the last `update`."""
        return self._record([e for e in (d.finish() for d in self._per_track.values()) if e is not None])

    @property
    def pushes(self) -> list[PushEvent]:
        """Finished pushes, oldest first."""
        return list(self._pushes)

    def active(self) -> list[ActivePush]:
        """Pushes in progress (box moving, or still for less than min_rest_s), by track id."""
        out = [a for a in (d.active() for d in self._per_track.values() if d.moving) if a is not None]
        return sorted(out, key=lambda a: a.track_id) if len(out) > 1 else out

    def _track(self, track_id: int, color: str) -> PushHysteresis:
        det = self._per_track.get(track_id)
        if det is None:
            det = self._per_track[track_id] = PushHysteresis(track_id, color, self.params, time_means=self._time_means)
        return det

    def _record(self, events: list[PushEvent]) -> list[PushEvent]:
        if events:
            events.sort(key=lambda e: (e.t_end_ns, e.track_id))
            self._pushes.extend(events)
        return events


def detect_pushes_from_positions(
    t_s: np.ndarray,
    ids: list[int] | np.ndarray,
    colors: list[str],
    xy_m: np.ndarray,
    visible: np.ndarray | None = None,
    params: PushParams | None = None,
) -> list[PushEvent]:
    """Run `PushDetector` over known trajectories (e.g. simulated ground truth).

    t_s (T,) seconds, ids (N,), colors (N,), xy_m (T,N,2) metres, visible (T,N) bool or
    None (all visible). Returns the finished pushes, oldest first, including those of
    boxes that came to rest just before the last frame (`PushDetector.finish`); a box still
    moving at the last frame gives no push. Used so that training data built from
    positions and the video pipeline share one push definition.
    """
    t_s = np.asarray(t_s, dtype=float).reshape(-1)
    xy_m = np.asarray(xy_m, dtype=float)
    T = t_s.shape[0]
    N = len(ids)
    if xy_m.shape != (T, N, 2) or len(colors) != N:
        raise ValueError(f"xy_m must be (T,N,2) = ({T},{N},2) with N colours, got {xy_m.shape}, {len(colors)}")
    vis = np.ones((T, N), dtype=bool) if visible is None else np.asarray(visible, dtype=bool).reshape(T, N)
    detector = PushDetector(params)
    boxes = [detector._track(int(ids[i]), str(colors[i])) for i in range(N)]
    # Python floats and bools up front: the per-frame step is scalar code.
    for t, xy_row, vis_row in zip(t_s.tolist(), xy_m.tolist(), vis.tolist(), strict=True):
        t_ns = _ns(t)
        events = []
        for box, xy, seen in zip(boxes, xy_row, vis_row, strict=True):
            event = box.step(t_ns, (xy[0], xy[1]), seen)
            if event is not None:
                events.append(event)
        detector._record(events)
    detector.finish()
    return detector.pushes
