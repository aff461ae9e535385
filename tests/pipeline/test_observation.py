import numpy as np
import pytest

from pipeline.errors import ConfigError
from pipeline.observation import ObservationClock, established_pushes, make_snapshot
from pipeline.records import NS_PER_S, ActivePush, Track


@pytest.mark.parametrize("fps", [10.0, 15.0, 24.0, 29.97, 30.0])
def test_observations_are_on_line_and_every_half_second(fps):
    clock = ObservationClock(2.0)
    frame_times = [int(round(k * NS_PER_S / fps)) for k in range(int(fps * 7))]
    emitted = []  # (observation time, time of the latest frame it could use)
    last_seen = None
    for t in frame_times:
        for tau in clock.due_before(t):
            emitted.append((tau, last_seen))
        last_seen = t
    for tau in clock.due_until(frame_times[-1]):
        emitted.append((tau, last_seen))
    taus = [tau for tau, _ in emitted]
    assert taus == [int(round(k * NS_PER_S / 2)) for k in range(len(taus))]
    assert taus[-1] <= frame_times[-1] < taus[-1] + NS_PER_S / 2
    for tau, seen in emitted:
        assert seen is not None and seen <= tau  # never uses a frame after its own time


def test_clock_rejects_bad_rate():
    with pytest.raises(ConfigError, match="rate_hz"):
        ObservationClock(0.0)


def test_snapshot_shapes_with_and_without_tracks():
    empty = make_snapshot(0, [], [], [], arena_radius_m=1.5)
    assert empty.xy_m.shape == (0, 2) and empty.v_mps.shape == (0, 2)
    tracks = [Track(3, 10, i, "red", (0.1 * i, -0.2), (0.0, 0.3), True, 0.01) for i in range(4)]
    snap = make_snapshot(10, tracks, [], [], arena_radius_m=1.5)
    assert snap.track_ids == (0, 1, 2, 3)
    np.testing.assert_allclose(snap.xy_m[:, 0], [0.0, 0.1, 0.2, 0.3])


@pytest.mark.parametrize(("moved_m", "kept"), [(0.0, False), (0.049, False), (0.05, True), (0.3, True)])
def test_pushes_in_progress_reach_the_features_once_they_are_long_enough(moved_m, kept):
    start = (0.4, -0.2)
    push = ActivePush(3, "red", NS_PER_S, start, (start[0] + 0.6 * moved_m, start[1] - 0.8 * moved_m), (0.1, 0.0))
    assert (established_pushes([push], 0.05) == [push]) is kept
