"""When observations are taken and what state they see.

Observations come every `1 / rate_hz` seconds of video time, at t = 0, 1/rate, 2/rate, ...
An observation at time t uses the latest frame whose time is <= t, so it is on-line: it never
sees a frame after its own time. That is why an observation is emitted just *before* the first
frame later than it is processed (one frame of latency), and the rest at the end of the stream.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import ConfigError
from pipeline.records import NS_PER_S, ActivePush, PushEvent, SceneSnapshot, Track


class ObservationClock:
    """Hands out observation times (integer ns) in order, each exactly once."""

    def __init__(self, rate_hz: float) -> None:
        if not 0.1 <= rate_hz <= 30.0:
            raise ConfigError(f"features.rate_hz must be in [0.1, 30], got {rate_hz}")
        self.rate_hz = rate_hz
        self._next_k = 0

    def time_ns(self, k: int) -> int:
        return int(round(k * NS_PER_S / self.rate_hz))

    def due_before(self, t_ns: int) -> list[int]:
        """Observation times strictly before a frame at `t_ns` that were not handed out yet."""
        out = []
        while self.time_ns(self._next_k) < t_ns:
            out.append(self.time_ns(self._next_k))
            self._next_k += 1
        return out

    def due_until(self, t_ns: int) -> list[int]:
        """Observation times <= `t_ns` (the last frame's time) not handed out yet: end of stream."""
        out = []
        while self.time_ns(self._next_k) <= t_ns:
            out.append(self.time_ns(self._next_k))
            self._next_k += 1
        return out


def make_snapshot(
    t_ns: int,
    tracks: list[Track],
    pushes: list[PushEvent],
    active: list[ActivePush],
    *,
    arena_radius_m: float,
) -> SceneSnapshot:
    """Freeze the tracker's and push detector's current state into the features' input record."""
    xy = np.array([t.xy_m for t in tracks], dtype=float).reshape(-1, 2)
    v = np.array([t.v_mps for t in tracks], dtype=float).reshape(-1, 2)
    return SceneSnapshot(
        t_ns=t_ns,
        track_ids=tuple(t.track_id for t in tracks),
        colors=tuple(t.color for t in tracks),
        xy_m=xy,
        v_mps=v,
        pushes=tuple(pushes),
        active=tuple(active),
        arena_radius_m=arena_radius_m,
    )


def established_pushes(active: list[ActivePush], min_dist_m: float) -> list[ActivePush]:
    """The pushes in progress whose box is at least `min_dist_m` from where the push started.

    A finished push shorter than the push detector's `min_push_dist_m` is jitter (but for a round
    trip, `PushParams.min_round_trip_m`); the features see a push in progress only while its box
    is that far from the start, so a box jostled by the person walking past is not taken for the
    latest push while it wobbles (a round trip's return leg drops out near its start, and comes
    back as a finished push).
    """
    d2 = min_dist_m * min_dist_m
    return [a for a in active if (a.xy_m[0] - a.start_xy_m[0]) ** 2 + (a.xy_m[1] - a.start_xy_m[1]) ** 2 >= d2]
