"""Push detection: stop hysteresis on each box's speed.

A box starts *moving* once its speed stays above `move_speed_mps` for `min_move_s`; it has
been *pushed* once it then stays below `rest_speed_mps` for `min_rest_s` (a shorter pause
does not end the push). The push starts where and when the speed first exceeded the move
speed and ends where and when the rest period began. A push shorter than
`min_push_dist_m` (start to end) is jitter and yields no event.

Speed. The Kalman velocity of a track lags a start or stop by the filter's time constant
and is damped artificially while a box is hidden, so it is not used. Instead each sample
is the least-squares line through the visible positions of the last `speed_window_s`
seconds: its slope is the velocity and the line passes through the mean position at the
mean time, so the estimate is attributed to that time (a centred finite difference, no
lag in the reported times, only a delay of about half a window in reporting them).

Occlusion. Hidden samples (track.visible False) are ignored: they neither start nor end a
push, and rest time does not accumulate while a box is hidden. A box that reappears more
than `min_push_dist_m` from where it was last seen was pushed while hidden: if it was at
rest, a push starts at its last visible time and position; if it was pausing mid-push,
the pause is over.

Units. Thresholds are absolute (m/s, m): people push boxes at similar speeds whatever the
arena size, and the defaults sit between detection noise (about 1% of an arena radius of
0.8-2.0 m, i.e. speed noise of at most ~0.02 m/s over a 1 s window) and push speeds of
0.2-0.5 m/s.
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
    move_speed_mps: float = 0.12
    rest_speed_mps: float = 0.06
    min_move_s: float = 0.3
    min_rest_s: float = 1.0
    min_push_dist_m: float = 0.1
    speed_window_s: float = 1.0

    def __post_init__(self) -> None:
        for key in ("move_speed_mps", "rest_speed_mps", "min_move_s", "min_rest_s", "min_push_dist_m",
                    "speed_window_s"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"push.{key} must be a finite number > 0, got {value!r}")
        if self.rest_speed_mps >= self.move_speed_mps:
            raise ConfigError(
                f"push.rest_speed_mps must be < move_speed_mps ({self.move_speed_mps}), "
                f"got {self.rest_speed_mps}"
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

    def settled_since(self, radius_m: float) -> tuple[float, tuple[float, float]] | None:
        """Earliest window point after which every point lies within `radius_m` of the last one."""
        if not self._t:
            return None
        xy = np.array(self._xy, dtype=float)  # (n,2)
        far = np.flatnonzero(np.linalg.norm(xy - xy[-1], axis=1) > radius_m)
        k = int(far[-1]) + 1 if len(far) else 0
        return self._t[k], self._xy[k]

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
        self._move_since: SpeedSample | None = None
        self._start: tuple[float, tuple[float, float]] | None = None
        self._rest_since: SpeedSample | None = None
        self._rest_s = 0.0
        self._last_rest_t: float | None = None
        self._last_visible: tuple[float, tuple[float, float]] | None = None
        self._hidden = False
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
            self._hidden = False
            self._last_rest_t = None  # hidden time is not rest time
            if self._last_visible is not None:
                t_prev, xy_prev = self._last_visible
                jump = math.hypot(track.xy_m[0] - xy_prev[0], track.xy_m[1] - xy_prev[1])
                if jump >= p.min_push_dist_m:
                    if self.moving:
                        self._rest_since = None  # it moved while hidden: the pause is over
                    else:
                        self._begin(t_prev, xy_prev)
                elif self.moving and self._rest_since is None:
                    # Back where it vanished: it had stopped by then. The window lags, so
                    # recover when it settled from the positions seen just before hiding;
                    # only that visible time counts as rest.
                    settled = self._speed.settled_since(p.rest_speed_mps * p.speed_window_s)
                    if settled is not None:
                        self._rest_since = SpeedSample(settled[0], settled[1], (0.0, 0.0))
                        self._rest_s = t_prev - settled[0]
                if t_s - t_prev > p.speed_window_s:
                    self._speed.clear()
        self._last_visible = (t_s, track.xy_m)
        sample = self._speed.add(t_s, track.xy_m)
        if sample is None:
            return None
        self.v_mps = sample.v_mps
        speed = sample.speed_mps
        if not self.moving:
            if speed > p.move_speed_mps:
                if self._move_since is None:
                    self._move_since = sample
                if sample.t_s - self._move_since.t_s >= p.min_move_s:
                    self._begin(self._move_since.t_s, self._move_since.xy_m)
            else:
                self._move_since = None
            return None
        if speed >= p.rest_speed_mps:
            self._rest_since = None  # a pause shorter than min_rest_s does not end the push
            return None
        if self._rest_since is None:
            self._rest_since = sample
            self._rest_s = 0.0
        elif self._last_rest_t is not None:
            self._rest_s += sample.t_s - self._last_rest_t
        self._last_rest_t = sample.t_s
        if self._rest_s < p.min_rest_s:
            return None
        return self._finish()

    def _begin(self, t_s: float, xy_m: tuple[float, float]) -> None:
        self.moving = True
        self._start = (t_s, xy_m)
        self._rest_since = None
        self._move_since = None

    def _finish(self) -> PushEvent | None:
        assert self._start is not None and self._rest_since is not None
        (t0, xy0), end = self._start, self._rest_since
        self.moving = False
        self._start = None
        self._rest_since = None
        self._move_since = None
        if math.hypot(end.xy_m[0] - xy0[0], end.xy_m[1] - xy0[1]) < self.params.min_push_dist_m:
            return None
        return PushEvent(
            track_id=self.track_id,
            color=self.color,
            t_start_ns=_ns(t0),
            t_end_ns=_ns(end.t_s),
            start_xy_m=xy0,
            end_xy_m=end.xy_m,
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

    @property
    def pushes(self) -> list[PushEvent]:
        """Finished pushes, oldest first."""
        return list(self._pushes)

    def active(self) -> list[ActivePush]:
        """Pushes in progress (box moving, or paused for less than min_rest_s), by track id."""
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
    None (all visible). Returns the finished pushes, oldest first; a push still in
    progress at the last frame is not reported. Used so that training data built from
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
    return detector.pushes
