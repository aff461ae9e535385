"""Push detection: rest/moving hysteresis on each box's position.

A box is *at rest* while its smoothed positions over the last `min_rest_s` seconds of visible
time stay within `rest_radius_m` of their median (a fraction `rest_outlier_frac` of stray positions
is tolerated). From rest it starts *moving* once its smoothed position leaves the rest
position by more than `move_dist_m`; it has been *pushed* once it is at rest again. The push
starts where the box rested and when its smoothed position was last near there, and ends
where it came to rest and when it first arrived there (the first of the positions that stay
near the new rest position). A push shorter than `min_push_dist_m` (start to end) is
jitter and yields no event.

Why positions rather than a speed threshold. Pushes that turn a box are slowed to a few
cm/s, and mid-push pauses last up to ~1.5 s. A speed threshold low enough for slow pushes
sits inside the speed noise, and every noisy sample above the rest speed restarts the rest
clock. Spread of positions over a rest window averages the noise over many samples: a box
at rest spreads by its detection noise only (a few mm to ~1 cm), a box pushed even at
0.03 m/s spreads by ~4 cm over a 2.5 s window. `min_rest_s` is longer than the longest
mid-push pause plus the time a starting or stopping box spends within `rest_radius_m` of
its stop, so a pause does not split a push; the end time is taken from the positions, so
this wait delays when a push is reported but not the end time reported.

Smoothed position and velocity come from the least-squares line through the visible
positions of the last `speed_window_s` seconds (`WindowSpeed`): the line passes through the
mean position at the mean time, so each estimate is attributed to that time.

Occlusion. Hidden samples (track.visible False) are ignored: they neither start nor end a
push, and rest time counts visible time only, so a box hidden by the person never comes to
rest while hidden. A box that reappears more than `move_dist_m` from where it was last
seen, while at rest, was pushed while hidden: the push starts at its last visible time and
position.

Units. Thresholds are absolute (m, s): people push boxes at similar speeds whatever the
arena size, and the defaults sit between detection noise (at most ~1 cm for arenas of
0.8-2.0 m radius seen at 320x240 or more) and push displacements.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from pipeline.errors import ConfigError
from pipeline.records import NS_PER_S, ActivePush, PushEvent, Track


@dataclass(frozen=True, slots=True)
class PushParams:
    move_dist_m: float = 0.04
    rest_radius_m: float = 0.025
    min_rest_s: float = 2.5
    rest_outlier_frac: float = 0.1
    min_push_dist_m: float = 0.05
    speed_window_s: float = 1.0

    def __post_init__(self) -> None:
        for key in ("move_dist_m", "rest_radius_m", "min_rest_s", "min_push_dist_m", "speed_window_s"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"push.{key} must be a finite number > 0, got {value!r}")
        f = self.rest_outlier_frac
        if not (isinstance(f, (int, float)) and 0.0 <= f < 0.5):
            raise ConfigError(f"push.rest_outlier_frac must be in [0, 0.5), got {f!r}")
        if self.rest_radius_m >= self.move_dist_m:
            raise ConfigError(
                f"push.rest_radius_m must be < move_dist_m ({self.move_dist_m}), got {self.rest_radius_m}"
            )


@dataclass(frozen=True, slots=True)
class SpeedSample:
    """Windowed least-squares motion estimate, attributed to the window's mean time."""

    t_s: float
    xy_m: tuple[float, float]
    v_mps: tuple[float, float]

    @property
    def speed_mps(self) -> float:
        return math.hypot(*self.v_mps)


class WindowSpeed:
    """Least-squares velocity over the visible positions of the last `window_s` seconds."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._t: deque[float] = deque()
        self._xy: deque[tuple[float, float]] = deque()

    def clear(self) -> None:
        self._t.clear()
        self._xy.clear()

    def add(self, t_s: float, xy_m: tuple[float, float]) -> SpeedSample | None:
        """Add a visible position; return the estimate once the window spans half its length."""
        self._t.append(t_s)
        self._xy.append(xy_m)
        while self._t and self._t[0] < t_s - self.window_s - 1e-9:
            self._t.popleft()
            self._xy.popleft()
        if len(self._t) < 2 or self._t[-1] - self._t[0] < 0.5 * self.window_s:
            return None
        t = np.fromiter(self._t, dtype=float)  # (n,)
        xy = np.array(self._xy, dtype=float)  # (n,2)
        t_mean = float(t.mean())
        xy_mean = xy.mean(axis=0)
        tc = t - t_mean
        # slope = sum(tc * (xy - mean)) / sum(tc^2)   (ordinary least squares)
        v = (tc[:, None] * (xy - xy_mean)).sum(axis=0) / float((tc**2).sum())
        return SpeedSample(t_mean, (float(xy_mean[0]), float(xy_mean[1])), (float(v[0]), float(v[1])))


@dataclass(frozen=True, slots=True)
class Rest:
    """A box found at rest: where (median position) and since when (first position near it)."""

    t_since_s: float
    xy_m: tuple[float, float]


class RestWindow:
    """Recent visible positions of one box and the at-rest test over `min_rest_s` of visible time.

    Positions are kept for `horizon_s` seconds of wall time; the gap across a hidden spell
    does not count as rest time.
    """

    def __init__(self, min_rest_s: float, radius_m: float, outlier_frac: float, horizon_s: float) -> None:
        self.min_rest_s = min_rest_s
        self.radius_m = radius_m
        self.outlier_frac = outlier_frac
        self.horizon_s = horizon_s
        self._t: deque[float] = deque()
        self._xy: deque[tuple[float, float]] = deque()
        self._after_gap: deque[bool] = deque()  # True: a hidden spell lies between this and the previous

    def add(self, t_s: float, xy_m: tuple[float, float], *, after_gap: bool) -> None:
        self._t.append(t_s)
        self._xy.append(xy_m)
        self._after_gap.append(after_gap)
        while self._t[0] < t_s - self.horizon_s - 1e-9:
            self._t.popleft()
            self._xy.popleft()
            self._after_gap.popleft()

    def rest(self, min_rest_s: float | None = None) -> Rest | None:
        """The rest the box is in now, or None when it moved within the last `min_rest_s` visible
        seconds (default: the window's own `min_rest_s`)."""
        min_rest_s = self.min_rest_s if min_rest_s is None else min_rest_s
        n = len(self._t)
        if n < 3:
            return None
        t = np.fromiter(self._t, dtype=float)  # (n,)
        dt = np.diff(t)
        dt[np.fromiter(self._after_gap, dtype=bool)[1:]] = 0.0
        visible_s = np.concatenate((np.cumsum(dt[::-1])[::-1], [0.0]))  # (n,) visible time from sample k to now
        first = np.flatnonzero(visible_s >= min_rest_s - 1e-9)
        if len(first) == 0:
            return None
        k0 = int(first[-1])
        xy = np.array(self._xy, dtype=float)  # (n,2)
        med = np.median(xy[k0:], axis=0)
        d = np.linalg.norm(xy - med, axis=1)  # (n,)
        if float(np.quantile(d[k0:], 1.0 - self.outlier_frac)) > self.radius_m:
            return None
        # Arrival: just after the last position, before the rest window, that lay outside the radius.
        # The tolerated outliers may include the tail of the arrival at the window's start: skip
        # that run too, so the end is not dated early by up to outlier_frac * min_rest_s.
        far = np.flatnonzero(d[:k0] > self.radius_m)
        k_arrive = int(far[-1]) + 1 if len(far) else 0
        k_arrive += int(np.argmax(d[k_arrive:] <= self.radius_m))
        return Rest(float(t[k_arrive]), (float(med[0]), float(med[1])))


def raw_arrival_s(t_s: np.ndarray, xy_m: np.ndarray, rest_xy_m: tuple[float, float], radius_m: float) -> float | None:
    """Time of the first raw position after which the box stays within `radius_m` of `rest_xy_m`.

    t_s (n,), xy_m (n,2) visible positions, oldest first. A median of three neighbours stands
    for each position, so one stray detection does not postpone the arrival. None if the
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
    k = int(np.flatnonzero(far)[-1]) + 1 if far.any() else 0
    return float(t_s[k])


def _ns(t_s: float) -> int:
    return int(round(t_s * NS_PER_S))


class PushHysteresis:
    """The rest/moving state machine of one track."""

    def __init__(self, track_id: int, color: str, params: PushParams) -> None:
        self.track_id = track_id
        self.color = color
        self.params = params
        self.moving = False
        self._speed = WindowSpeed(params.speed_window_s)
        self._window = RestWindow(params.min_rest_s, params.rest_radius_m, params.rest_outlier_frac,
                                  horizon_s=2.0 * params.min_rest_s + params.speed_window_s)
        self._anchor: tuple[float, float] | None = None  # where the box rests (before a push starts)
        self._near_anchor_t: float | None = None  # last time the smoothed position was near it
        self._start: tuple[float, tuple[float, float]] | None = None
        self._last_visible: tuple[float, tuple[float, float]] | None = None
        self._raw: deque[tuple[float, tuple[float, float]]] = deque()  # visible (t_s, xy_m)
        self._hidden = False
        self._gap_pending = False
        self.xy_m: tuple[float, float] = (0.0, 0.0)
        self.v_mps: tuple[float, float] = (0.0, 0.0)

    def update(self, track: Track) -> PushEvent | None:
        """Feed this track's state for one frame; return a push that ended now, if any."""
        p = self.params
        t_s = track.t_ns / NS_PER_S
        self.xy_m = track.xy_m
        if not track.visible:
            self._hidden = True
            return None
        if self._hidden:
            self._gap_pending = True
            self._hidden = False
            if self._last_visible is not None:
                t_prev, xy_prev = self._last_visible
                jump = math.hypot(track.xy_m[0] - xy_prev[0], track.xy_m[1] - xy_prev[1])
                if jump > p.move_dist_m and not self.moving:
                    self._begin(t_prev, self._anchor if self._anchor is not None else xy_prev)
                if t_s - t_prev > p.speed_window_s:
                    self._speed.clear()
        self._last_visible = (t_s, track.xy_m)
        self._raw.append((t_s, track.xy_m))
        while self._raw[0][0] < t_s - self._window.horizon_s - 1e-9:
            self._raw.popleft()
        sample = self._speed.add(t_s, track.xy_m)
        if sample is None:
            return None
        self.v_mps = sample.v_mps
        # The rest test runs on the smoothed positions: raw detections of a still box scatter by
        # up to ~1 cm, their window means by a few mm.
        self._window.add(sample.t_s, sample.xy_m, after_gap=self._gap_pending)
        self._gap_pending = False
        rest = self._window.rest()
        if self.moving:
            return self._finish(rest) if rest is not None else None
        if rest is not None:
            self._anchor = rest.xy_m
        if self._anchor is None:
            self._anchor = sample.xy_m
        off = math.hypot(sample.xy_m[0] - self._anchor[0], sample.xy_m[1] - self._anchor[1])
        if off <= p.rest_radius_m or self._near_anchor_t is None:
            self._near_anchor_t = sample.t_s
        if off > p.move_dist_m:
            self._begin(self._near_anchor_t, self._anchor)
        return None

    def finish(self) -> PushEvent | None:
        """End of stream: a moving box that has been still for at least half a speed window ends
        its push now (the stream stopped before the full rest time could pass)."""
        if not self.moving:
            return None
        rest = self._window.rest(min(self.params.min_rest_s, 0.5 * self.params.speed_window_s))
        return self._finish(rest) if rest is not None else None

    def _begin(self, t_s: float, xy_m: tuple[float, float]) -> None:
        self.moving = True
        self._start = (t_s, xy_m)

    def _finish(self, rest: Rest) -> PushEvent | None:
        assert self._start is not None
        t0, xy0 = self._start
        # The smoothed positions date the arrival well under detection noise; right before a
        # hidden spell their window is one-sided and lags, where the raw positions still date it.
        raw_t = np.fromiter((r[0] for r in self._raw), dtype=float, count=len(self._raw))
        raw_xy = np.array([r[1] for r in self._raw], dtype=float).reshape(-1, 2)
        t_raw = raw_arrival_s(raw_t, raw_xy, rest.xy_m, self.params.rest_radius_m)
        t_end = rest.t_since_s if t_raw is None else min(rest.t_since_s, t_raw)
        self.moving = False
        self._start = None
        self._anchor = rest.xy_m
        self._near_anchor_t = None
        if math.hypot(rest.xy_m[0] - xy0[0], rest.xy_m[1] - xy0[1]) < self.params.min_push_dist_m:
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

    def update(self, tracks: list[Track]) -> list[PushEvent]:
        """Feed one frame's tracks (visible or coasted); return the pushes that ended this frame."""
        events = []
        for track in tracks:
            det = self._per_track.get(track.track_id)
            if det is None:
                det = self._per_track[track.track_id] = PushHysteresis(track.track_id, track.color, self.params)
            event = det.update(track)
            if event is not None:
                events.append(event)
        events.sort(key=lambda e: (e.t_end_ns, e.track_id))
        self._pushes.extend(events)
        return events

    def finish(self) -> list[PushEvent]:
        """End of stream: the pushes of boxes that stopped shortly before the last frame (too
        recently for `min_rest_s` to pass). Call once, after the last `update`."""
        events = [e for e in (d.finish() for d in self._per_track.values()) if e is not None]
        events.sort(key=lambda e: (e.t_end_ns, e.track_id))
        self._pushes.extend(events)
        return events

    @property
    def pushes(self) -> list[PushEvent]:
        """Finished pushes, oldest first."""
        return list(self._pushes)

    def active(self) -> list[ActivePush]:
        """Pushes in progress (box moving, or still for less than min_rest_s), by track id."""
        out = [a for a in (d.active() for d in self._per_track.values()) if a is not None]
        return sorted(out, key=lambda a: a.track_id)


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
    v = np.gradient(xy_m, t_s, axis=0) if T > 1 else np.zeros_like(xy_m)
    detector = PushDetector(params)
    for f in range(T):
        t_ns = _ns(float(t_s[f]))
        detector.update(
            [
                Track(
                    frame=f,
                    t_ns=t_ns,
                    track_id=int(ids[i]),
                    color=str(colors[i]),
                    xy_m=(float(xy_m[f, i, 0]), float(xy_m[f, i, 1])),
                    v_mps=(float(v[f, i, 0]), float(v[f, i, 1])),
                    visible=bool(vis[f, i]),
                    pos_std_m=0.0,
                )
                for i in range(N)
            ]
        )
    detector.finish()
    return detector.pushes
