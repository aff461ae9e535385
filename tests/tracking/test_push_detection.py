"""PushDetector on synthetic speed profiles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from pipeline.errors import ConfigError
from pipeline.records import NS_PER_S, ActivePush, PushEvent, Track, s_to_ns
from tracking.push_detection import (
    HIDDEN_ARRIVAL_GAP_S,
    PushDetector,
    PushParams,
    RestCheck,
    RestWindow,
    WindowSpeed,
    detect_pushes_from_positions,
)

FPS = 15.0


def profile(segments: list[tuple[float, float]], *, fps: float = FPS, heading_rad: float = 0.3):
    """(T,) times and (T,1,2) positions of one box following (duration_s, speed_mps) segments."""
    total = sum(d for d, _ in segments)
    t = np.arange(0.0, total, 1.0 / fps)
    bounds = np.cumsum([0.0] + [d for d, _ in segments])
    speeds = np.array([s for _, s in segments])
    seg = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, len(segments) - 1)
    v = speeds[seg]
    dist = np.concatenate(([0.0], np.cumsum(v[:-1] / fps)))
    direction = np.array([np.cos(heading_rad), np.sin(heading_rad)])
    return t, (dist[:, None] * direction[None, :])[:, None, :]


def events_for(t, xy, visible=None, params=None):
    return detect_pushes_from_positions(t, [7], ["red"], xy, visible, params)


def test_simple_push_gives_one_event_with_start_and_end():
    t, xy = profile([(2.0, 0.0), (2.0, 0.3), (3.0, 0.0)])
    (ev,) = events_for(t, xy)
    assert ev.track_id == 7 and ev.color == "red"
    assert ev.t_start_ns / NS_PER_S == pytest.approx(2.0, abs=0.25)
    assert ev.t_end_ns / NS_PER_S == pytest.approx(4.0, abs=0.3)
    assert np.hypot(*ev.start_xy_m) < 0.05
    assert np.hypot(*ev.end_xy_m) == pytest.approx(0.6, abs=0.05)


def accel_profile(moves: list[tuple[float, float]], *, v_mps: float, a_mps2: float = 0.8, rest_s: float = 2.0,
                  fps: float = FPS):
    """(T,) times, (T,1,2) positions: rest, then moves of `length_m` (trapezoidal speed, accel
    `a_mps2`) each followed by `pause_s` still -> also the times each move ends."""
    t_parts, s_parts, ends = [np.arange(0.0, rest_s, 1.0 / fps)], [np.zeros(int(np.ceil(rest_s * fps)))], []
    t0, s0 = t_parts[0][-1] + 1.0 / fps, 0.0
    for length_m, pause_s in moves:
        t_acc = min(v_mps / a_mps2, np.sqrt(length_m / a_mps2))
        v_top = a_mps2 * t_acc
        dur = 2 * t_acc + (length_m - a_mps2 * t_acc**2) / v_top
        tau = np.arange(0.0, dur + pause_s, 1.0 / fps)
        s = np.where(tau < t_acc, 0.5 * a_mps2 * tau**2,
                     np.where(tau < dur - t_acc, 0.5 * a_mps2 * t_acc**2 + v_top * (tau - t_acc),
                              length_m - 0.5 * a_mps2 * np.clip(dur - tau, 0.0, None) ** 2))
        t_parts.append(t0 + tau)
        s_parts.append(s0 + np.minimum(s, length_m))
        ends.append(t0 + dur)
        t0, s0 = t0 + tau[-1] + 1.0 / fps, s0 + length_m
    t = np.concatenate(t_parts)
    s = np.concatenate(s_parts)[: t.shape[0]]
    return t, np.column_stack((s * np.cos(0.3), s * np.sin(0.3)))[:, None, :], ends


@pytest.mark.parametrize("v_mps", [0.2, 0.5])
@pytest.mark.parametrize("pause_s", [0.3, 0.8, 1.5])
def test_mid_push_pause_does_not_split_the_push(pause_s, v_mps):
    t, xy, ends = accel_profile([(0.4, pause_s), (0.4, 4.0)], v_mps=v_mps)
    (ev,) = events_for(t, xy)
    assert ev.t_start_ns / NS_PER_S == pytest.approx(2.0, abs=0.4)
    assert ev.t_end_ns / NS_PER_S == pytest.approx(ends[-1], abs=0.5)
    assert np.hypot(*ev.end_xy_m) == pytest.approx(0.8, abs=0.03)


@pytest.mark.parametrize("v_mps", [0.2, 0.5])
def test_a_rest_longer_than_min_rest_s_splits_the_push(v_mps):
    params = PushParams()
    gap_s = params.min_rest_s + 1.0
    t, xy, ends = accel_profile([(0.4, gap_s), (0.4, 4.0)], v_mps=v_mps)
    first, second = events_for(t, xy, params=params)
    assert first.t_end_ns / NS_PER_S == pytest.approx(ends[0], abs=0.5)
    assert second.t_end_ns / NS_PER_S == pytest.approx(ends[1], abs=0.5)
    assert first.t_end_ns < second.t_start_ns


@pytest.mark.parametrize("v_mps", [0.03, 0.06])
def test_slow_push_is_found(v_mps):
    # Pushes that turn a box are slowed to a few cm/s.
    params = PushParams()
    t, xy, ends = accel_profile([(0.15, 4.0)], v_mps=v_mps)
    (ev,) = events_for(t, xy, params=params)
    # The end is dated to the arrival within rest_radius_m of the stop: earlier by up to that
    # distance at the push speed.
    assert ends[0] - params.rest_radius_m / v_mps - 0.2 <= ev.t_end_ns / NS_PER_S <= ends[0] + 0.3


@pytest.mark.parametrize("length_m", [0.07, 0.2])
def test_slow_push_around_a_short_pause_is_one_push(length_m):
    # A push slowed to 3 cm/s by a turn, pausing 0.8 s midway: the rest window across the pause
    # spreads within rest_radius_m of its median, but its ends lie farther apart.
    params = PushParams()
    v_mps = 0.03
    t, xy, ends = accel_profile([(0.5 * length_m, 0.8), (0.5 * length_m, 4.0)], v_mps=v_mps)
    (ev,) = events_for(t, xy, params=params)
    assert np.hypot(*np.subtract(ev.end_xy_m, ev.start_xy_m)) == pytest.approx(length_m, abs=0.01)
    assert ends[-1] - params.rest_radius_m / v_mps - 0.2 <= ev.t_end_ns / NS_PER_S <= ends[-1] + 0.3


@pytest.mark.parametrize("v_mps, at_rest", [(0.0, True), (0.01, True), (0.018, False), (0.03, False)])
def test_a_steady_creep_is_at_rest_only_while_its_window_moves_less_than_the_radius(v_mps, at_rest):
    # Window ends (medians of its thirds) lie 2/3 v min_rest_s apart; the spread alone
    # (0.45 v min_rest_s) passes up to 2.2 cm/s.
    w = RestWindow(2.5, 0.025, 0.1, horizon_s=6.0, excursion_s=2.5)
    samples = []
    for k in range(90):
        t = k / 15.0
        sample = (v_mps * t, 0.0)
        w.add(t, sample, after_gap=False)
        samples.append((t, sample, False))
    ref = plain_rest_test(samples, 2.5, 0.025, 0.1)
    assert ref.spread_ok == (v_mps < 0.022)
    assert ref.drift_ok == at_rest
    assert (w.check() is not RestCheck.MOVED) == at_rest
    assert (w.rest() is not None) == at_rest == (w.rest(2.5) is not None)


def test_push_ending_just_before_the_last_frame_is_reported():
    params = PushParams()
    t, xy, ends = accel_profile([(0.5, 0.5 * params.min_rest_s)], v_mps=0.3)
    det = PushDetector(params)
    for f in range(t.shape[0]):
        assert det.update([Track(f, s_to_ns(t[f]), 1, "red", tuple(xy[f, 0]), (0.0, 0.0), True, 0.0)]) == []
    (ev,) = det.finish()
    assert ev.t_end_ns / NS_PER_S == pytest.approx(ends[0], abs=0.5)
    assert det.pushes == [ev] and det.finish() == []


@pytest.mark.parametrize("fps", [10.0, 15.0, 30.0])
def test_push_ending_a_fraction_of_a_second_before_the_last_frame_is_reported(fps):
    # 0.35 s still at the end (0.3 s between the first and last still frames at 10 fps): less
    # than the half speed window the end of a stream usually needs.
    params = PushParams()
    t, xy = profile([(2.0, 0.0), (2.0, 0.3), (0.35, 0.0)], fps=fps)
    (ev,) = events_for(t, xy, params=params)
    assert ev.t_end_ns / NS_PER_S == pytest.approx(4.0, abs=0.4)
    assert np.hypot(*np.subtract(ev.end_xy_m, xy[-1, 0])) < 0.01


@pytest.mark.parametrize("fps", [10.0, 15.0, 30.0])
@pytest.mark.parametrize("creep_mps", [0.07, 0.1])
def test_box_still_creeping_in_the_last_fraction_of_a_second_gives_no_push(fps, creep_mps):
    # The short tail test bounds a creep at about half the rest radius per quarter speed window
    # (1.25 cm in 0.25 s, 5 cm/s with the defaults): 1.4 and 2 times that is still a push under way.
    t, xy = profile([(2.0, 0.0), (2.0, 0.3), (0.35, creep_mps)], fps=fps)
    assert events_for(t, xy) == []


def flickering_stop_near_the_end(*, tail_s: float, tail_speed_mps: float, seed: int):
    """(T,) times, (T,1,2) positions and (T,1) visibility at 10 fps: rest, a 0.9 m push, then
    `tail_s` seconds at `tail_speed_mps` before the stream ends, with the noise of a box a few
    pixels wide; from the stop on every other frame is hidden (a person standing beside it)."""
    fps = 10.0
    t, xy = profile([(3.0, 0.0), (3.0, 0.3), (tail_s, tail_speed_mps)], fps=fps)
    xy = xy + np.random.default_rng(seed).normal(0.0, 0.005, xy.shape)
    vis = np.ones((t.shape[0], 1), dtype=bool)
    after_stop = np.flatnonzero(t >= 6.0)
    vis[after_stop[1::2], 0] = False
    return t, xy, vis


@pytest.mark.parametrize("seed", range(4))
def test_push_stopping_shortly_before_the_end_is_reported_though_the_box_flickers(seed):
    t, xy, vis = flickering_stop_near_the_end(tail_s=1.7, tail_speed_mps=0.0, seed=seed)
    (ev,) = events_for(t, xy, vis)
    assert ev.t_start_ns / NS_PER_S == pytest.approx(3.0, abs=0.4)
    assert ev.t_end_ns / NS_PER_S == pytest.approx(6.0, abs=0.6)
    assert np.hypot(*(np.array(ev.end_xy_m) - xy[-1, 0])) < 0.03


@pytest.mark.parametrize("seed", range(4))
def test_box_still_moving_at_the_end_gives_no_push_though_it_flickers(seed):
    # 0.1 m/s: 5 cm over the last half second, beyond the rest radius.
    t, xy, vis = flickering_stop_near_the_end(tail_s=1.7, tail_speed_mps=0.1, seed=seed)
    assert events_for(t, xy, vis) == []


@pytest.mark.parametrize("min_push_dist_m, n_events", [(0.2, 1), (0.4, 0)])
def test_displacement_below_min_push_dist_is_not_a_push(min_push_dist_m, n_events):
    t, xy = profile([(2.0, 0.0), (1.0, 0.3), (3.0, 0.0)])  # 0.3 m moved
    assert len(events_for(t, xy, params=PushParams(min_push_dist_m=min_push_dist_m))) == n_events


@pytest.mark.parametrize("arena_radius_m", [0.8, 1.5, 2.0])
def test_detection_jitter_at_rest_gives_no_push(arena_radius_m):
    rng = np.random.default_rng(int(arena_radius_m * 10))
    t = np.arange(0.0, 60.0, 1.0 / FPS)
    xy = rng.normal(0.0, 0.01 * arena_radius_m, (t.shape[0], 3, 2))
    # plus a small wobble: 2 cm at 1 Hz, as when the person brushes a box
    xy[:, 1, 0] += 0.02 * np.sin(2 * np.pi * t)
    events = detect_pushes_from_positions(t, [0, 1, 2], ["red", "green", "blue"], xy)
    assert events == []


def test_a_nudge_shorter_than_min_push_dist_gives_no_push():
    params = PushParams()
    nudge_m = 0.7 * params.min_push_dist_m
    t, xy = profile([(2.0, 0.0), (0.3, nudge_m / 0.3), (4.0, 0.0)])
    assert events_for(t, xy, params=params) == []


@pytest.mark.parametrize("arena_radius_m", [0.8, 1.5, 2.0])
@pytest.mark.parametrize("push_speed_mps", [0.2, 0.5])
def test_noisy_positions_still_give_one_push(arena_radius_m, push_speed_mps):
    rng = np.random.default_rng(int(100 * arena_radius_m + 10 * push_speed_mps))
    dur = 0.6 * arena_radius_m / push_speed_mps
    t, xy = profile([(3.0, 0.0), (dur, push_speed_mps), (4.0, 0.0)])
    truth_end = xy[-1, 0].copy()
    xy = xy + rng.normal(0.0, 0.01 * arena_radius_m, xy.shape)
    (ev,) = events_for(t, xy)
    assert ev.t_start_ns / NS_PER_S == pytest.approx(3.0, abs=0.4)
    assert ev.t_end_ns / NS_PER_S == pytest.approx(3.0 + dur, abs=0.5)
    assert np.hypot(*(np.array(ev.end_xy_m) - truth_end)) < 0.1 * arena_radius_m


def test_occlusion_during_rest_does_not_end_the_push_while_hidden():
    params = PushParams()
    t, xy = profile([(2.0, 0.0), (2.0, 0.3), (0.4, 0.0), (2.0, 0.0), (4.0, 0.0)])
    vis = np.ones((t.shape[0], 1), dtype=bool)
    hidden = (t >= 4.4) & (t < 6.4)
    vis[hidden, 0] = False
    det = PushDetector(params)
    finished_at = []
    for f in range(t.shape[0]):
        tr = Track(f, s_to_ns(t[f]), 3, "blue", tuple(xy[f, 0]), (0.0, 0.0), bool(vis[f, 0]), 0.0)
        if det.update([tr]):
            finished_at.append(t[f])
        if hidden[f]:
            assert [a.track_id for a in det.active()] == [3]
    assert len(finished_at) == 1
    # visible rest before hiding is < min_rest_s, so the push can only end after reappearing
    assert finished_at[0] > 6.4
    (ev,) = det.pushes
    assert ev.t_end_ns / NS_PER_S == pytest.approx(4.0, abs=0.3)


@pytest.mark.parametrize("hidden_s", [3.0, 6.0, 12.0])
def test_a_box_walked_over_right_after_it_stopped_ends_its_push_when_it_arrived(hidden_s):
    # The person stops the box, stands by it for a second, then walks over it: the hidden spell
    # must not push the positions that date the arrival out of the rest window.
    t, xy = profile([(2.0, 0.0), (2.0, 0.3), (1.0, 0.0), (hidden_s, 0.0), (4.0, 0.0)])
    vis = np.ones((t.shape[0], 1), dtype=bool)
    vis[(t >= 5.0) & (t < 5.0 + hidden_s), 0] = False
    (ev,) = events_for(t, xy, vis)
    assert ev.t_end_ns / NS_PER_S == pytest.approx(4.0, abs=0.3)
    assert np.hypot(*ev.end_xy_m) == pytest.approx(0.6, abs=0.02)


def stop_while_hidden(*, hidden_s: float, moving_hidden_s: float, settle_m: float = 0.0):
    """(T,) times, (T,1,2) positions, (T,1) visibility and the stop time of a box pushed at 0.2 m/s
    that the person hides `moving_hidden_s` before it stops and for `hidden_s` in all; its track,
    re-acquired after the spell, comes `settle_m` short of it over its first three frames."""
    t_stop = 2.0 + 3.0
    t, xy = profile([(2.0, 0.0), (3.0, 0.2), (hidden_s + 3.0, 0.0)])
    t_hide = t_stop - moving_hidden_s
    vis = np.ones((t.shape[0], 1), dtype=bool)
    vis[(t >= t_hide) & (t < t_hide + hidden_s), 0] = False
    back = np.flatnonzero(t >= t_hide + hidden_s)[:3]
    heading = np.array([np.cos(0.3), np.sin(0.3)])
    for n, f in enumerate(back):
        xy[f, 0] -= settle_m * (1.0 - n / 3.0) * heading
    return t, xy, vis, t_stop


@pytest.mark.parametrize("moving_hidden_s", [0.5, 1.5])
@pytest.mark.parametrize("settle_m", [0.0, 0.05])
def test_a_box_that_stops_while_hidden_ends_its_push_when_it_stopped(moving_hidden_s, settle_m):
    # The person stops the box and stays over it: dated by its first view after the spell, the
    # push would end 3 s late, when the person leaves.
    t, xy, vis, t_stop = stop_while_hidden(hidden_s=3.0 + moving_hidden_s, moving_hidden_s=moving_hidden_s,
                                           settle_m=settle_m)
    (ev,) = events_for(t, xy, vis)
    assert ev.t_end_ns / NS_PER_S == pytest.approx(t_stop, abs=0.25)
    assert np.hypot(*(np.array(ev.end_xy_m) - xy[-1, 0])) < 0.01


def test_arrival_by_last_speed_off_dates_the_arrival_at_the_first_view():
    # As logs made before the rule are replayed.
    t, xy, vis, t_stop = stop_while_hidden(hidden_s=4.0, moving_hidden_s=1.0)
    (ev,) = events_for(t, xy, vis, params=PushParams(arrival_by_last_speed=False))
    assert ev.t_end_ns / NS_PER_S == pytest.approx(t_stop + 3.0, abs=0.1)


def out_and_back(out_m: float, *, hidden_s: float):
    """(T,) times, (T,1,2) positions, (T,1) visibility and the time the box is back: a box at rest,
    pushed `out_m` out at 0.3 m/s, still for 0.5 s, hidden `hidden_s` (the person walks over it),
    seen still for 0.5 s, pushed back the same way and left at rest where it started."""
    leg_s = out_m / 0.3
    keys_t = np.cumsum([0.0, 2.0, leg_s, 1.0 + hidden_s, leg_s, 3.0])
    keys_d = np.array([0.0, 0.0, out_m, out_m, 0.0, 0.0])
    t = np.arange(0.0, keys_t[-1], 1.0 / FPS)
    d = np.interp(t, keys_t, keys_d)
    xy = (d[:, None] * np.array([np.cos(0.3), np.sin(0.3)])[None, :])[:, None, :]
    vis = np.ones((t.shape[0], 1), dtype=bool)
    t_far = keys_t[2] + 0.5
    vis[(t >= t_far) & (t < t_far + hidden_s), 0] = False
    return t, xy, vis, keys_t[4]


@pytest.mark.parametrize("hidden_s", [1.2, 4.5])
def test_a_box_pushed_out_and_back_without_a_visible_rest_is_one_push(hidden_s):
    # The box rests at the far end mostly while hidden: 2.2 s in all (< min_rest_s, spell included),
    # or 5.5 s with a spell longer than hidden_rest_max_s. The push is not split there, and it ends
    # where it started, yet it took the box 0.6 m away.
    t, xy, vis, t_back = out_and_back(0.6, hidden_s=hidden_s)
    (ev,) = events_for(t, xy, vis)
    assert np.hypot(*np.subtract(ev.end_xy_m, ev.start_xy_m)) < PushParams().min_push_dist_m
    assert ev.t_start_ns / NS_PER_S == pytest.approx(2.0, abs=0.3)
    assert ev.t_end_ns / NS_PER_S == pytest.approx(t_back, abs=0.4)
    assert events_for(t, xy, vis, params=PushParams(min_round_trip_m=0.0)) == []


def walked_over(hidden_s: float):
    """(T,) times, (T,1,2) positions, (T,1) visibility and the two stop times of a box pushed 0.6 m
    at 0.3 m/s, still for 1 s, hidden `hidden_s` (the person walks over it), still for 0.8 s in view,
    then pushed 0.6 m on and left at rest."""
    t, xy = profile([(2.0, 0.0), (2.0, 0.3), (1.8 + hidden_s, 0.0), (2.0, 0.3), (3.0, 0.0)])
    vis = np.ones((t.shape[0], 1), dtype=bool)
    vis[(t >= 5.0) & (t < 5.0 + hidden_s), 0] = False
    return t, xy, vis, (4.0, 7.8 + hidden_s)


@pytest.mark.parametrize("hidden_s", [1.0, 1.8, 3.5])
def test_a_rest_the_person_hides_by_walking_over_the_box_ends_the_push(hidden_s):
    # 1.8 s of the rest is in view, less than min_rest_s: counted without the spell, the two pushes
    # would be one of 1.2 m ending at the second stop.
    t, xy, vis, stops = walked_over(hidden_s)
    events = events_for(t, xy, vis)
    assert [round(e.t_end_ns / NS_PER_S, 1) for e in events] == pytest.approx(stops, abs=0.3)
    for ev in events:
        assert np.hypot(*np.subtract(ev.end_xy_m, ev.start_xy_m)) == pytest.approx(0.6, abs=0.05)
    (merged,) = events_for(t, xy, vis, params=PushParams(hidden_rest_max_s=0.0))
    assert merged.t_end_ns / NS_PER_S == pytest.approx(stops[1], abs=0.3)


def test_a_spell_longer_than_hidden_rest_max_s_is_no_rest_time():
    t, xy, vis, stops = walked_over(4.5)
    (ev,) = events_for(t, xy, vis)
    assert ev.t_end_ns / NS_PER_S == pytest.approx(stops[1], abs=0.3)
    assert len(events_for(t, xy, vis, params=PushParams(hidden_rest_max_s=5.0))) == 2


def test_a_short_out_and_back_wobble_is_still_jitter():
    # No rest at the far end long enough to split it (2.2 s, spell included), and too short a trip.
    t, xy, vis, _ = out_and_back(0.12, hidden_s=1.2)
    assert events_for(t, xy, vis) == []


def test_box_pushed_while_hidden_gives_a_push_from_its_last_visible_place():
    t, xy = profile([(3.0, 0.0), (2.0, 0.25), (4.0, 0.0)])
    vis = np.ones((t.shape[0], 1), dtype=bool)
    vis[(t >= 2.5) & (t < 5.5), 0] = False
    (ev,) = events_for(t, xy, vis)
    assert ev.t_start_ns / NS_PER_S == pytest.approx(2.5, abs=0.1)
    assert np.hypot(*(np.array(ev.end_xy_m) - xy[-1, 0])) < 0.05
    # Not seen moving before the spell: nothing says when in it the box stopped.
    assert ev.t_end_ns / NS_PER_S == pytest.approx(5.5, abs=0.1)


def test_active_push_is_reported_while_moving_and_cleared_after():
    t, xy = profile([(2.0, 0.0), (3.0, 0.3), (3.0, 0.0)])
    det = PushDetector()
    active_at = {}
    for f in range(t.shape[0]):
        det.update([Track(f, s_to_ns(t[f]), 0, "green", tuple(xy[f, 0]), (0.0, 0.0), True, 0.0)])
        active_at[round(t[f], 3)] = det.active()
    mid = active_at[min(active_at, key=lambda k: abs(k - 4.0))]
    assert len(mid) == 1 and mid[0].t_start_ns / NS_PER_S == pytest.approx(2.0, abs=0.25)
    assert mid[0].v_mps[0] > 0.2
    assert active_at[max(active_at)] == []
    assert len(det.pushes) == 1


def test_pushes_of_several_boxes_are_ordered_oldest_first():
    t, a = profile([(1.0, 0.0), (2.0, 0.3), (6.0, 0.0)])
    _, b = profile([(4.0, 0.0), (2.0, 0.3), (3.0, 0.0)])
    xy = np.concatenate((b, a), axis=1)
    events = detect_pushes_from_positions(t, [5, 9], ["red", "blue"], xy)
    assert [e.track_id for e in events] == [9, 5]
    assert events[0].t_end_ns < events[1].t_end_ns


def test_low_observation_rate_works():
    t, xy = profile([(3.0, 0.0), (3.0, 0.3), (5.0, 0.0)], fps=2.0)
    (ev,) = events_for(t, xy)
    assert ev.t_start_ns / NS_PER_S == pytest.approx(3.0, abs=0.6)


def test_window_speed_is_the_least_squares_slope_at_the_mean_time():
    ws = WindowSpeed(1.0)
    out = None
    for k in range(16):
        out = ws.add(k / 15.0, (0.2 * k / 15.0, -0.1 * k / 15.0))
    assert out is not None
    assert out.v_mps == pytest.approx((0.2, -0.1))
    assert out.t_s == pytest.approx(0.5)
    assert out.xy_m == pytest.approx((0.1, -0.05))


def test_detect_pushes_checks_shapes():
    with pytest.raises(ValueError, match="xy_m"):
        detect_pushes_from_positions(np.arange(5.0), [0, 1], ["red", "red"], np.zeros((5, 3, 2)))


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"rest_radius_m": 0.2, "move_dist_m": 0.1}, "rest_radius_m"),
        ({"min_rest_s": 0.0}, "min_rest_s"),
        ({"move_dist_m": -1.0}, "move_dist_m"),
        ({"rest_outlier_frac": 0.5}, "rest_outlier_frac"),
        ({"min_push_dist_m": float("nan")}, "min_push_dist_m"),
        ({"speed_window_s": 0.0}, "speed_window_s"),
        ({"min_round_trip_m": -0.1}, "min_round_trip_m"),
        ({"arrival_by_last_speed": 1}, "arrival_by_last_speed"),
    ],
)
def test_params_are_validated(kwargs, key):
    with pytest.raises(ConfigError, match=key):
        PushParams(**kwargs)


# --- the per-frame shortcuts against a plain computation -------------------------------------


class PlainPushes:
    """The push definition computed directly: every frame rebuilds the windows as arrays and
    takes their mean, least-squares slope, median and quantile (no bounds, no caches)."""

    def __init__(self, params: PushParams) -> None:
        self.p = params
        self.horizon_s = 2.0 * params.min_rest_s + params.speed_window_s
        self.boxes: dict[int, dict] = {}
        self.pushes: list = []

    def update(self, tracks: list[Track]) -> list:
        events = [e for e in (self._step(tr) for tr in tracks) if e is not None]
        events.sort(key=lambda e: (e.t_end_ns, e.track_id))
        self.pushes += events
        return events

    def finish(self) -> list:
        events = []
        for b in self.boxes.values():
            if b["moving"]:
                need_s = min(self.p.min_rest_s, 0.5 * self.p.speed_window_s)
                rest = self._rest(b, need_s)
                if rest is None:
                    rest = self._tail_rest(b, need_s)
                if rest is not None and (e := self._end(b, rest)) is not None:
                    events.append(e)
        events.sort(key=lambda e: (e.t_end_ns, e.track_id))
        self.pushes += events
        return events

    def active(self) -> list:
        out = []
        for tid, b in sorted(self.boxes.items()):
            if b["moving"]:
                t0, xy0 = b["start"]
                out.append(ActivePush(tid, b["color"], s_to_ns(t0), xy0, b["xy"], b["v"]))
        return out

    def _step(self, tr: Track):
        p = self.p
        b = self.boxes.setdefault(tr.track_id, dict(
            id=tr.track_id, color=tr.color, moving=False, speed=[], rest=[], raw=[], anchor=None, near_t=None,
            start=None, last=None, hidden=False, gap=False, gap_rest=False, xy=(0.0, 0.0), v=(0.0, 0.0),
            excursion=0.0, excursion_t=0.0, blind=False, unseen_jump=False, jump_t=0.0,
            raw_clock=[], raw_hidden=0.0, rest_clock=[], rest_hidden=0.0))
        t = tr.t_ns / NS_PER_S
        b["xy"] = tr.xy_m
        if not tr.visible:
            b["hidden"] = True
            return None
        if b["hidden"]:
            if b["last"] is not None:
                t_prev, xy_prev = b["last"]
                b["raw_hidden"] += max(t - t_prev, 0.0)
                jump = np.hypot(*np.subtract(tr.xy_m, xy_prev))
                # A moving box shown again where it hid, soon enough, rested meanwhile: every spell
                # since the last rest sample must be such for the gap to count as rest time.
                rested = b["moving"] and jump <= p.rest_radius_m and t - t_prev <= p.hidden_rest_max_s
                b["gap_rest"] = rested and (b["gap_rest"] or not b["gap"])
                if jump > p.move_dist_m:
                    if not b["moving"]:
                        b["moving"], b["start"] = True, (t_prev, b["anchor"] if b["anchor"] is not None else xy_prev)
                        b["excursion"] = b["excursion_t"] = 0.0
                    b["blind"] = b["unseen_jump"] = True
                    b["jump_t"] = t
                if t - t_prev > p.speed_window_s:
                    b["speed"] = []
            b["hidden"], b["gap"] = False, True
        b["last"] = (t, tr.xy_m)
        # The horizons count visible time: hidden spells are taken out of each sample's clock.
        b["raw"], b["raw_clock"] = drop_by_clock(b["raw"] + [(t, tr.xy_m)], b["raw_clock"] + [t - b["raw_hidden"]],
                                                 self.horizon_s)
        b["speed"] = drop_older(b["speed"] + [(t, tr.xy_m)], t - p.speed_window_s - 1e-9)
        ts = np.array([s[0] for s in b["speed"]])
        if len(ts) < 2 or ts[-1] - ts[0] < 0.5 * p.speed_window_s:
            return None
        xys = np.array([s[1] for s in b["speed"]])
        tm, xym = float(ts.mean()), xys.mean(axis=0)
        v = ((ts - tm)[:, None] * (xys - xym)).sum(axis=0) / float(((ts - tm) ** 2).sum())
        b["v"] = (float(v[0]), float(v[1]))
        sample = (float(xym[0]), float(xym[1]))
        if b["gap"] and b["rest"]:
            b["rest_hidden"] += max(tm - b["rest"][-1][0], 0.0)
        b["rest"], b["rest_clock"] = drop_by_clock(b["rest"] + [(tm, sample, b["gap"] and not b["gap_rest"])],
                                                   b["rest_clock"] + [tm - b["rest_hidden"]], self.horizon_s)
        b["gap"] = b["gap_rest"] = False
        rest = self._rest(b, p.min_rest_s)
        if b["moving"]:
            x0, y0 = b["start"][1]
            off = float(np.hypot(sample[0] - x0, sample[1] - y0))
            if off > b["excursion"] and not b["blind"]:
                b["excursion"], b["excursion_t"] = off, tm
            return self._end(b, rest) if rest is not None else None
        if rest is not None:
            b["anchor"] = rest[1]
            if b["unseen_jump"] and b["rest"][0][0] >= b["jump_t"]:
                b["unseen_jump"] = False
        if b["anchor"] is None:
            b["anchor"] = sample
        off = float(np.hypot(sample[0] - b["anchor"][0], sample[1] - b["anchor"][1]))
        if off <= p.rest_radius_m or b["near_t"] is None:
            b["near_t"] = tm
        if off > p.move_dist_m:
            b["moving"], b["start"] = True, (b["near_t"], b["anchor"])
            b["excursion"] = b["excursion_t"] = 0.0
            b["blind"] = b["unseen_jump"]
        return None

    def _rest(self, b: dict, min_rest_s: float):
        """(t_since_s, median xy) when the smoothed positions of the last min_rest_s visible
        seconds stay within the rest radius of their median (up to the outlier fraction) and
        their first and last thirds have not drifted apart by more than it."""
        test = plain_rest_test(b["rest"], min_rest_s, self.p.rest_radius_m, self.p.rest_outlier_frac)
        if test is None or not (test.spread_ok and test.drift_ok):
            return None
        t, k0, med = test.t, test.k0, test.med
        d = np.linalg.norm(test.xy - med, axis=1)
        k = settled(t[:k0], d[:k0] > self.p.rest_radius_m, self.p.excursion_s)
        k += int(np.argmax(d[k:] <= self.p.rest_radius_m))
        return float(t[k]), (float(med[0]), float(med[1]))

    def _tail_rest(self, b: dict, need_s: float):
        """The rest test on the raw positions, hidden spells up to need_s bridged; needs 3
        positions within need_s of the newest."""
        raw = b["raw"]
        if not raw or sum(r[0] >= raw[-1][0] - need_s - 1e-9 for r in raw) < 3:
            return None
        samples = [(t, xy, k > 0 and t - raw[k - 1][0] > need_s) for k, (t, xy) in enumerate(raw)]
        return self._rest({"rest": samples}, need_s)

    def _end(self, b: dict, rest):
        t0, xy0 = b["start"]
        t_since, xy = rest
        raw_t = np.array([r[0] for r in b["raw"]])
        raw_xy = np.array([r[1] for r in b["raw"]]).reshape(-1, 2)
        if len(raw_t) >= 3:
            raw_xy = np.concatenate((raw_xy[:1], np.median(np.stack((raw_xy[:-2], raw_xy[1:-1], raw_xy[2:])), axis=0),
                                     raw_xy[-1:]))
        far = np.linalg.norm(raw_xy - np.array(xy), axis=1) > self.p.rest_radius_m
        if len(far) and not far[-1]:
            k = settled(raw_t, far, self.p.excursion_s)
            t_arrival = self._across_hidden(b, k, xy) if self.p.arrival_by_last_speed else float(raw_t[k])
            t_since = min(t_since, t_arrival)
        b.update(moving=False, start=None, anchor=xy, near_t=None)
        reach = max(self.p.min_round_trip_m, self.p.min_push_dist_m)
        round_trip = self.p.min_round_trip_m > 0 and b["excursion"] >= reach and t_since > b["excursion_t"]
        if np.hypot(xy[0] - xy0[0], xy[1] - xy0[1]) < self.p.min_push_dist_m and not round_trip:
            return None
        return PushEvent(b["id"], b["color"], s_to_ns(t0), s_to_ns(max(t_since, t0)), xy0, xy)

    def _across_hidden(self, b: dict, k: int, rest_xy) -> float:
        """Raw position k dates the arrival, unless a hidden spell ended at most half a speed window
        before it: then the box's last speed before the spell, from its last place, to the rest."""
        raw_t = np.array([r[0] for r in b["raw"]])
        raw_xy = np.array([r[1] for r in b["raw"]]).reshape(-1, 2)
        half_w = 0.5 * self.p.speed_window_s
        spells = [i for i in range(1, k + 1)
                  if raw_t[i] - raw_t[i - 1] > HIDDEN_ARRIVAL_GAP_S and raw_t[k] - raw_t[i] <= half_w]
        if not spells:
            return float(raw_t[k])
        j = max(spells)
        t_prev = raw_t[j - 1]
        before = (np.arange(len(raw_t)) < j) & (raw_t >= t_prev - self.p.speed_window_s)
        if before.sum() < 2:
            return float(raw_t[k])
        vx = np.polyfit(raw_t[before], raw_xy[before, 0], 1)[0]
        vy = np.polyfit(raw_t[before], raw_xy[before, 1], 1)[0]
        speed = np.hypot(vx, vy)
        if speed <= 0.0:
            return float(raw_t[k])
        return float(min(raw_t[k], t_prev + np.hypot(*(np.array(rest_xy) - raw_xy[j - 1])) / speed))


@dataclass
class PlainRestTest:
    t: np.ndarray  # (n,) times of all kept samples
    xy: np.ndarray  # (n,2)
    k0: int  # the rest window's first sample
    med: np.ndarray  # (2,) median of the window
    spread_ok: bool  # quantile of distances to the median within the radius
    drift_ok: bool  # medians of the window's first and last thirds within the radius of each other


def plain_rest_test(samples: list[tuple], min_rest_s: float, radius_m: float, outlier_frac: float):
    """The rest test over (t_s, (x, y), after_gap) samples, oldest first; None before the window
    spans min_rest_s of visible time or holds 3 samples."""
    if len(samples) < 3:
        return None
    t = np.array([r[0] for r in samples])
    xy = np.array([r[1] for r in samples])
    dt = np.where([r[2] for r in samples][1:], 0.0, np.diff(t))
    visible_after = np.append(np.cumsum(dt[::-1])[::-1], 0.0)
    k0s = np.flatnonzero(visible_after >= min_rest_s - 1e-9)
    if len(k0s) == 0:
        return None
    k0 = int(k0s[-1])
    window = xy[k0:]
    med = np.median(window, axis=0)
    spread_ok = bool(np.quantile(np.linalg.norm(window - med, axis=1), 1.0 - outlier_frac) <= radius_m)
    third = max(1, len(window) // 3)
    drift = np.linalg.norm(np.median(window[len(window) - third:], axis=0) - np.median(window[:third], axis=0))
    return PlainRestTest(t, xy, k0, med, spread_ok, bool(drift <= radius_m))


def settled(t: np.ndarray, far: np.ndarray, max_excursion_s: float) -> int:
    """Start of the trailing near run, extended back over each far run that has near runs on both
    sides and lasts at most max_excursion_s (last near sample before to first near one after);
    len(far) when far runs to the end."""
    runs = []  # [is_far, first, last]
    for k, f in enumerate(far.tolist()):
        if runs and runs[-1][0] == f:
            runs[-1][2] = k
        else:
            runs.append([f, k, k])
    if not runs:
        return 0
    if runs[-1][0]:
        return len(far)
    i = len(runs) - 1
    while i >= 2 and t[runs[i][1]] - t[runs[i - 2][2]] <= max_excursion_s:
        i -= 2
    return runs[i][1]


def drop_by_clock(samples: list[tuple], clocks: list[float], horizon_s: float) -> tuple[list[tuple], list[float]]:
    """Drop samples from the oldest while their visible clock lies more than horizon_s before the newest's."""
    k = 0
    while clocks[k] < clocks[-1] - horizon_s - 1e-9:
        k += 1
    return samples[k:], clocks[k:]


def drop_older(samples: list[tuple], cut_s: float) -> list[tuple]:
    """Drop samples from the oldest while they are dated before cut_s (arrival order, as
    timestamps may step back)."""
    k = 0
    while samples[k][0] < cut_s:
        k += 1
    return samples[k:]


def random_trial(rng: np.random.Generator, n_boxes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T,) times in ns, (T,N,2) positions in m and (T,N) visibility of boxes that rest, are
    pushed (slowly or fast, with pauses, some out and back), jitter, hide for short or long spells, at a random
    frame rate with irregular, sometimes repeated or backward timestamps."""
    fps = float(rng.choice([4.0, 10.0, 15.0, 30.0]))
    T = int(fps * rng.uniform(25.0, 45.0))
    dt = np.full(T, 1.0 / fps) * rng.uniform(0.7, 1.3, T)
    dt[rng.random(T) < 0.02] = 0.0
    dt[rng.random(T) < 0.01] *= -1.0
    t_ns = np.round(np.cumsum(dt) * NS_PER_S).astype(np.int64)
    xy = np.zeros((T, n_boxes, 2))
    vis = np.ones((T, n_boxes), dtype=bool)
    for i in range(n_boxes):
        pos, k = rng.uniform(-1.0, 1.0, 2), 0
        while k < T:
            n = int(rng.uniform(0.3, 5.0) * fps) + 1
            kind = rng.random()
            if kind < 0.65:
                speed, heading = rng.choice([0.02, 0.05, 0.2, 0.5]), rng.uniform(0.0, 2 * np.pi)
                steps = speed / fps * np.array([np.cos(heading), np.sin(heading)])
                path = pos + np.arange(1, n + 1)[:, None] * steps
                if kind >= 0.5:  # out, a pause of up to 2 s, and back the same way (a round trip)
                    pause = np.repeat(path[-1:], int(rng.uniform(0.0, 2.0) * fps), axis=0)
                    path = np.concatenate((path, pause, path[-2::-1], pos[None]))
            else:
                path = np.repeat(pos[None], n, axis=0)
            xy[k: k + len(path), i] = path[: T - k]
            pos, k = path[-1], k + len(path)
        xy[:, i] += rng.normal(0.0, rng.choice([0.0, 0.002, 0.008, 0.015]), (T, 2))
        for _ in range(int(rng.integers(0, 4))):
            k0 = int(rng.integers(T))
            vis[k0: k0 + int(rng.choice([0.2, 1.5, 8.0]) * fps), i] = False
    return t_ns, xy, vis


@pytest.mark.parametrize("seed", range(12))
def test_detector_matches_the_plain_computation_on_random_trials(seed):
    rng = np.random.default_rng(seed)
    params = [PushParams(), PushParams(rest_outlier_frac=0.0), PushParams(min_rest_s=1.2, speed_window_s=0.6),
              PushParams(rest_outlier_frac=0.3, rest_radius_m=0.01, move_dist_m=0.02)][seed % 4]
    t_ns, xy, vis = random_trial(rng, n_boxes=3)
    fast, plain = PushDetector(params), PlainPushes(params)
    for f in range(t_ns.shape[0]):
        tracks = [Track(f, int(t_ns[f]), 10 + i, "red", (float(xy[f, i, 0]), float(xy[f, i, 1])), (0.0, 0.0),
                        bool(vis[f, i]), 0.0) for i in range(xy.shape[1])]
        assert_same(fast.update(tracks), plain.update(tracks))
        assert_same(fast.active(), plain.active())
    assert_same(fast.finish(), plain.finish())
    assert_same(fast.pushes, plain.pushes)


def assert_same(got: list, want: list) -> None:
    """Same records: integers, ids and colours equal, floats within 1e-12."""
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert type(g) is type(w)
        for name in g.__dataclass_fields__:
            a, b = getattr(g, name), getattr(w, name)
            if isinstance(a, tuple):
                assert a == pytest.approx(b, abs=1e-12, rel=0), name
            else:
                assert a == b, name


@pytest.mark.parametrize("outlier_frac", [0.0, 0.1, 0.3])
def test_rest_window_check_and_rest_agree_with_the_plain_test(outlier_frac):
    # Three windows fed alike: `check` and `rest()` (bounds) against `rest(min_rest_s)` (computed directly).
    rng = np.random.default_rng(int(outlier_frac * 10))
    windows = [RestWindow(2.5, 0.025, outlier_frac, horizon_s=6.0, excursion_s=2.5) for _ in range(3)]
    checked, rested, plain = windows
    xy, t, verdicts, samples, drift_decided = np.zeros(2), 0.0, set(), [], 0
    clocks, hidden_s = [], 0.0
    for k in range(2400):
        # still, moving, still, pushed, still, creeping (spread within the radius, drift beyond), still
        # and creeping slower (both within), per 1/15 s
        phase = (k // 60) % 8
        step_m = {1: 0.012, 3: 0.03, 5: 0.0012, 7: 0.0006}.get(phase, 0.0)
        xy = xy + step_m * np.array([1.0, 0.4])
        t += 1.0 / 15.0
        gap = rng.random() < 0.01
        if gap and rng.random() < 0.5:
            t += rng.uniform(0.5, 4.0)  # a hidden spell of seconds: it does not count toward the horizon
        sample = tuple(xy + rng.normal(0.0, 0.002, 2) * (1 + 4 * (rng.random() < 0.05)))
        for w in windows:
            w.add(t, sample, after_gap=gap)
        if gap and samples:
            hidden_s += t - samples[-1][0]
        samples, clocks = drop_by_clock(samples + [(t, sample, gap)], clocks + [t - hidden_s], 6.0)
        ref = plain_rest_test(samples, 2.5, 0.025, outlier_frac)
        drift_decided += ref is not None and ref.spread_ok and not ref.drift_ok
        want = plain.rest(2.5)
        assert (want is not None) == (ref is not None and ref.spread_ok and ref.drift_ok)
        verdict = checked.check()
        verdicts.add(verdict)
        assert (verdict is not RestCheck.MOVED) == (want is not None)
        got = rested.rest()
        assert (got is None) == (want is None)
        if want is not None:
            assert checked.rest_xy_m() == pytest.approx(want.xy_m, abs=1e-12, rel=0)
            assert got.xy_m == pytest.approx(want.xy_m, abs=1e-12, rel=0) and got.t_since_s == want.t_since_s
    assert verdicts == set(RestCheck)
    assert drift_decided > 20


def test_still_box_is_found_at_rest_without_its_median():
    # AT_REST_NEAR: the bound decided, no median taken.
    w = RestWindow(2.5, 0.025, 0.1, horizon_s=6.0, excursion_s=2.5)
    rng = np.random.default_rng(3)
    verdicts = []
    for k in range(300):
        w.add(k / 15.0, tuple(rng.normal(0.5, 0.002, 2)), after_gap=False)
        verdicts.append(w.check())
    assert verdicts[:37] == [RestCheck.MOVED] * 37  # under min_rest_s of samples
    assert verdicts[-200:].count(RestCheck.AT_REST_NEAR) >= 190


def test_window_speed_keeps_the_last_velocity_when_its_window_changes_without_an_estimate():
    ws = WindowSpeed(1.0)
    for k in range(16):
        assert ws.push(k / 15.0, 0.3 * k / 15.0, 0.0) == (k / 15.0 >= 0.5)
    assert ws.velocity() == pytest.approx((0.3, 0.0))
    assert not ws.push(3.0, 5.0, 5.0)  # everything older evicted: no estimate
    assert ws.velocity() == pytest.approx((0.3, 0.0))
    ws.clear()
    assert ws.velocity() == pytest.approx((0.3, 0.0))


@pytest.mark.parametrize("excursion_s, shift_m", [(0.6, 0.07), (1.2, 0.05)])
def test_disturbed_positions_after_a_stop_do_not_postpone_the_end(excursion_s, shift_m):
    """A box pushed 0.5 m stops; a second later the person walks past and the centroid of its
    visible part is pulled `shift_m` aside for `excursion_s`, then settles back on the spot. The
    push ends when the box stopped, not after the disturbance."""
    fps = 15.0
    t = np.arange(int(16 * fps)) / fps
    x = np.clip((t - 2.0) * 0.25, 0.0, 0.5)  # moves 2.0-4.0 s
    xy = np.stack((x, np.zeros_like(x)), axis=1)
    off = (t >= 5.0) & (t < 5.0 + excursion_s)
    xy[off, 1] += shift_m
    pushes = detect_pushes_from_positions(t, [1], ["red"], xy[:, None, :])
    assert len(pushes) == 1
    assert pushes[0].t_end_ns / NS_PER_S == pytest.approx(4.0, abs=0.5)


@pytest.mark.parametrize("back_s", [2.2, 2.5])
def test_a_push_past_its_place_and_pulled_back_ends_when_the_box_settles(back_s):
    """A box pushed 0.5 m overshoots its place by 8 cm and is pulled back onto it, `back_s` after it
    first passed it (1.7-2 s outside the rest radius, longer than `max_excursion_s`): it was moving all
    that time, so the push ends after the pull-back. Dated from the first pass of its place (an
    excursion skipped as a centroid shift), it would end that much early."""
    fps = 15.0
    t = np.arange(int(16 * fps)) / fps
    x = np.clip((t - 2.0) * 0.25, 0.0, 0.58)  # 2.0-4.32 s, passing its place (0.5) at 4.0 s
    back = (t > 4.32) & (t <= 4.0 + back_s)
    x[back] = 0.58 - 0.08 * (t[back] - 4.32) / (back_s - 0.32)
    x[t > 4.0 + back_s] = 0.5
    xy = np.stack((x, np.zeros_like(x)), axis=1)
    pushes = detect_pushes_from_positions(t, [1], ["red"], xy[:, None, :])
    assert len(pushes) == 1
    # An arrival is the first position within the rest radius that stays there: on the way back.
    arrived_s = t[np.flatnonzero(np.abs(x - 0.5) > PushParams().rest_radius_m)[-1] + 1]
    assert arrived_s > 5.0
    assert pushes[0].t_end_ns / NS_PER_S == pytest.approx(arrived_s, abs=0.3)
    # Tolerating excursions as long as a rest (the bound before), the end is the first pass (3.9 s).
    old = detect_pushes_from_positions(
        t, [1], ["red"], xy[:, None, :], params=PushParams(max_excursion_s=PushParams().min_rest_s)
    )
    assert old[0].t_end_ns / NS_PER_S < arrived_s - 1.0


def test_excursion_bound_is_validated_and_capped_by_the_rest():
    assert PushParams(max_excursion_s=4.0).excursion_s == PushParams().min_rest_s
    assert PushParams(max_excursion_s=0.0).excursion_s == 0.0
    for bad in (-1.0, float("nan"), 61.0):
        with pytest.raises(ConfigError, match="max_excursion_s"):
            PushParams(max_excursion_s=bad)


def test_a_box_that_moves_away_and_stays_is_a_second_push():
    fps = 15.0
    t = np.arange(int(20 * fps)) / fps
    x = np.clip((t - 2.0) * 0.25, 0.0, 0.5) + np.clip((t - 8.0) * 0.1, 0.0, 0.1)  # 2-4 s, then 8-9 s
    xy = np.stack((x, np.zeros_like(x)), axis=1)
    pushes = detect_pushes_from_positions(t, [1], ["red"], xy[:, None, :])
    assert [round(p.t_end_ns / NS_PER_S) for p in pushes] == [4, 9]


# --- the rest radius in coarse camera views ------------------------------------------------------


def test_rest_radius_has_a_floor_in_pixels_and_the_move_distance_keeps_its_ratio():
    p = PushParams()
    assert p.at_scale(None) is p and p.at_scale(0.005) is p  # 2 px = 1 cm: below the metric radius
    coarse = p.at_scale(0.028)  # a 2 m arena seen 72 px wide in radius
    assert coarse.rest_radius_m == pytest.approx(2.0 * 0.028)
    assert coarse.move_dist_m / coarse.rest_radius_m == pytest.approx(p.move_dist_m / p.rest_radius_m)
    # A smaller metric rest radius must not make the coarse view's move distance larger.
    tighter = PushParams(rest_radius_m=0.015).at_scale(0.028)
    assert tighter.rest_radius_m == coarse.rest_radius_m and tighter.move_dist_m <= coarse.move_dist_m
    assert PushParams(move_dist_m=0.12).at_scale(0.028).move_dist_m == 0.12
    assert PushParams(rest_radius_px=0.0).at_scale(0.028).rest_radius_m == p.rest_radius_m
    with pytest.raises(ConfigError, match="rest_radius_px"):
        PushParams(rest_radius_px=-1.0)


def test_a_box_whose_centroid_steps_between_pixels_ends_its_push_when_it_arrives_in_a_coarse_view():
    # 2.8 cm a pixel: the split of a blob of touching boxes puts the centroid 1.5 px one way or the
    # other for a second at a time while the box stands still, on top of half a pixel of noise.
    m_per_px = 0.028
    ends, metric_ends = [], []
    for seed in range(6):
        t, xy = profile([(2.0, 0.0), (2.0, 0.3), (12.0, 0.0)])
        rng = np.random.default_rng(seed)
        flips = np.repeat(rng.integers(0, 2, size=t.shape[0] // 15 + 1), 15)[: t.shape[0]]
        xy[:, 0, 0] += np.where((flips == 1) & (t >= 4.0), 1.5 * m_per_px, 0.0)
        xy += rng.normal(0.0, 0.5 * m_per_px, xy.shape)
        (ev,) = events_for(t, xy, params=PushParams().at_scale(m_per_px))
        ends.append(ev.t_end_ns / NS_PER_S)
        (ev,) = events_for(t, xy, params=PushParams())
        metric_ends.append(ev.t_end_ns / NS_PER_S)
    assert np.abs(np.array(ends) - 4.0).max() <= 0.4
    assert np.mean(metric_ends) - np.mean(ends) > 0.4  # the metric radius alone waits the steps out


def test_downstream_stages_detect_pushes_at_the_camera_views_scale():
    from pipeline.config import PipelineConfig
    from pipeline.downstream import DownstreamStages

    config = PipelineConfig.defaults()
    coarse = DownstreamStages(config, arena_radius_m=2.0, m_per_px=0.028)
    assert coarse.push_detector.params == config.push.at_scale(0.028)
    assert DownstreamStages(config, arena_radius_m=2.0).push_detector.params == config.push


def test_a_box_pushed_while_hidden_is_one_push_not_also_a_round_trip_back_to_its_old_rest():
    # At rest, hidden 1.5 s while pushed 0.6 m, then at rest there: the first views after the spell
    # are outvoted by the rest window's older ones, and the push begun there ends at once at the old
    # rest; it must not pass for a round trip (its far position comes after that arrival).
    t = np.arange(0.0, 20.0, 1.0 / FPS)
    xy = np.zeros((t.size, 1, 2))
    xy[t >= 6.75, 0, 0] = 0.6
    vis = np.ones((t.size, 1), dtype=bool)
    vis[(t >= 6.0) & (t < 7.5), 0] = False
    (ev,) = events_for(t, xy, vis)
    assert np.hypot(*np.subtract(ev.end_xy_m, ev.start_xy_m)) > 0.5


def test_a_round_trip_must_also_reach_min_push_dist():
    # min_round_trip_m below min_push_dist_m does not admit a trip shorter than a push must be.
    t, xy, vis, _ = out_and_back(0.3, hidden_s=1.2)
    assert len(events_for(t, xy, vis, params=PushParams(min_round_trip_m=0.1))) == 1
    assert events_for(t, xy, vis, params=PushParams(min_round_trip_m=0.1, min_push_dist_m=0.4)) == []


def test_a_track_seen_on_another_box_between_two_hidden_spells_is_no_round_trip():
    # A still box, hidden 2 s; its track then shows 1 s on another box 0.5 m away, is hidden 2 s
    # more and is back on its own: unseen motion, so no round trip.
    t = np.arange(0.0, 20.0, 1.0 / FPS)
    xy = np.zeros((t.size, 1, 2))
    xy[(t >= 8.0) & (t < 9.0), 0, 0] = 0.5
    vis = np.ones((t.size, 1), dtype=bool)
    vis[(t >= 6.0) & (t < 8.0), 0] = False
    vis[(t >= 9.0) & (t < 11.0), 0] = False
    assert events_for(t, xy, vis) == []
