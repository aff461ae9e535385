"""BoxTracker on a box at rest beside the person: partial views must not drag it."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import ConfigError
from pipeline.records import Detection, s_to_ns
from tracking.box_tracker import BoxTracker, TrackerParams, occlusion_shift_sides

SIDE_M = 0.15
M_PER_PX = 0.0075
FULL_AREA_PX = (SIDE_M / M_PER_PX) ** 2
FPS = 15.0


def stream(xy_m: np.ndarray, visible_frac: np.ndarray, shift_m: np.ndarray, *, noise_m: float, seed: int = 0):
    """(T,2) box centres, (T,) visible area fractions and (T,2) centroid biases of the visible
    part -> per-frame lists of one red detection, plus a still green box far off."""
    rng = np.random.default_rng(seed)
    out = []
    for f in range(len(xy_m)):
        t_ns = s_to_ns(f / FPS)
        dets = []
        for color, centre, frac, bias in (
            ("red", xy_m[f], visible_frac[f], shift_m[f]),
            ("green", np.array([-0.6, -0.4]), 1.0, np.zeros(2)),
        ):
            z = centre + bias + rng.normal(0.0, noise_m, 2)
            dets.append(
                Detection(
                    frame=f, t_ns=t_ns, color=color, xy_px=(float(z[0] / M_PER_PX), float(z[1] / M_PER_PX)),
                    xy_m=(float(z[0]), float(z[1])), area_px=float(FULL_AREA_PX * frac * rng.uniform(0.97, 1.03)),
                )
            )
        out.append(dets)
    return out


def run(frames) -> np.ndarray:
    """Per-frame detections -> (T,2) red track positions."""
    tracker = BoxTracker(TrackerParams(counts_per_color={"red": 1, "green": 1}, box_side_m=SIDE_M))
    xy = []
    for f, dets in enumerate(frames):
        (red,) = [tr for tr in tracker.update(dets, frame=f, t_ns=s_to_ns(f / FPS)) if tr.color == "red"]
        xy.append(red.xy_m)
    return np.array(xy)


def pushed_then_watched(*, push_m: float, after_s: float, noise_m: float = 0.002):
    """A red box pushed along +x under partial cover (the person behind it, -x), left at rest
    while the person stays beside it and shifts their stance, then seen whole again.

    Returns (T,2) true centres, (T,) visible fractions, (T,2) centroid biases and the frame
    the push ends.
    """
    t_rest, t_push = 2.0, 2.0
    t = np.arange(0.0, t_rest + t_push + after_s + 1.0, 1.0 / FPS)
    x = 0.1 + push_m * np.clip((t - t_rest) / t_push, 0.0, 1.0)
    xy = np.stack([x, np.full_like(x, 0.2)], axis=1)
    frac = np.where((t >= t_rest) & (t < t_rest + t_push + after_s), 0.6, 1.0)
    # The hidden part faces the person: the visible part's centroid is biased away from them,
    # by an amount that drifts (within what 40 % hidden explains) as they move their body.
    drift = np.clip((t - t_rest - t_push) / after_s, 0.0, 1.0)
    bias_x = np.where(frac < 1.0, SIDE_M * (0.08 + 0.12 * drift), 0.0)
    bias_y = np.where(frac < 1.0, SIDE_M * 0.08 * drift, 0.0)
    end = int(np.searchsorted(t, t_rest + t_push))
    return xy, frac, np.stack([bias_x, bias_y], axis=1), end, t


def test_box_at_rest_beside_the_person_is_not_dragged_by_its_partial_centroid():
    xy, frac, bias, end, t = pushed_then_watched(push_m=0.3, after_s=4.0)
    got = run(stream(xy, frac, bias, noise_m=0.002))
    settled = end + int(1.5 * FPS)  # the filter has taken up the stop and the hold the box
    covered = np.flatnonzero(frac < 1.0)
    spell = covered[covered >= settled]
    # The bias drifts by 0.12 side (18 mm) along x and 0.08 side along y over the spell.
    wander = np.hypot(*(got[spell] - got[spell[0]]).T).max()
    assert wander < 0.1 * (0.12 * SIDE_M)
    # Seen whole again, the track returns to the box (whatever it did under cover).
    last = np.hypot(*(got[-1] - xy[-1]))
    assert last < 0.01


def test_box_pushed_under_partial_cover_is_followed():
    """A hold must not keep a box that the person pushes while it is partly hidden."""
    xy, frac, bias, end, t = pushed_then_watched(push_m=0.3, after_s=3.0)
    # The same box, at rest first under partial cover, then pushed on while still covered.
    t0 = 2.0
    start = int(np.searchsorted(t, t0 + 2.0 + 1.5))
    moved = xy.copy()
    moved[start:, 0] += np.clip((t[start:] - t[start]) / 1.0, 0.0, 1.0) * 0.2
    got = run(stream(moved, frac, bias, noise_m=0.002))
    k = int(np.searchsorted(t, t[start] + 1.2))  # just after the second push, still covered
    assert frac[k] < 1.0
    assert abs(got[k, 0] - (moved[k, 0] + bias[k, 0])) < 0.03
    assert np.hypot(*(got[-1] - moved[-1])) < 0.01


def test_occlusion_shift_bound_covers_every_straight_cut():
    """Cut a pixelated unit square along many lines: the visible side's centroid never lies
    farther from the centre than the bound for its area (and the bound is reached)."""
    n = 200
    c = (np.arange(n) + 0.5) / n - 0.5
    gx, gy = np.meshgrid(c, c)
    rng = np.random.default_rng(1)
    worst_gap = np.inf
    for _ in range(400):
        ang = rng.uniform(0.0, 2 * np.pi)
        off = rng.uniform(-0.7, 0.7)
        keep = gx * np.cos(ang) + gy * np.sin(ang) <= off
        a = keep.mean()
        if a < 0.05:
            continue
        shift = np.hypot(gx[keep].mean(), gy[keep].mean())
        bound = occlusion_shift_sides(a)
        assert shift <= bound + 2.0 / n
        worst_gap = min(worst_gap, bound - shift)
    assert worst_gap < 0.01
    assert occlusion_shift_sides(1.0) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    "key, value",
    [("partial_area_frac", 0.0), ("partial_area_frac", 1.5), ("hold_still_s", 0.0), ("hold_release_s", -1.0),
     ("hold_speed_sides_per_s", 0.0), ("partial_margin_sides", -0.1)],
)
def test_hold_settings_are_checked(key, value):
    with pytest.raises(ConfigError, match=key):
        TrackerParams(**{key: value})


def test_box_at_rest_that_the_person_walks_over_stays_where_it_was_seen_whole():
    """Seen whole at rest, then partly and wholly hidden by the person passing over it: the
    partial views (biased up to 0.2 side, within what half a box hidden explains) and the
    coast in between must not move the track off where the box was seen whole."""
    t = np.arange(0.0, 9.0, 1.0 / FPS)
    xy = np.tile([0.3, -0.2], (len(t), 1))
    over = (t >= 3.0) & (t < 8.0)
    frac = np.where(over, 0.5, 1.0)
    frac[(t >= 4.0) & (t < 4.6)] = 0.0  # wholly hidden
    ramp = np.clip((t - 3.0) / 1.0, 0.0, 1.0)
    bias = np.stack([SIDE_M * 0.2 * ramp, -SIDE_M * 0.1 * ramp], axis=1) * over[:, None]
    frames = stream(xy, np.maximum(frac, 1e-3), bias, noise_m=0.002)
    frames = [[d for d in dets if not (d.color == "red" and f < 1e-2)] for dets, f in zip(frames, frac, strict=True)]
    got = run(frames)
    late = np.flatnonzero((t >= 5.0) & (t < 8.0))
    err = np.hypot(*(got[late] - xy[late]).T)
    assert err.max() < 0.05 * SIDE_M


def pushed_into_a_box_while_hidden(*, speed_mps: float, hidden_from_gap_sides: float, offset_sides: float = 0.0):
    """A red box pushed along +x at `speed_mps` into a still blue box (face to face, centres one side
    apart at the end), hidden from when `hidden_from_gap_sides` sides of floor are left between them
    until 2 s after it stopped; the blue box stays in view. `offset_sides`: the red box's path lies
    that far beside the blue box's centre. -> (per-frame detections, (T,) true red x, (T,) red
    visible, blue x)."""
    blue_x, y = 0.5, 0.2
    stop_x = blue_x - SIDE_M
    start_x = stop_x - 0.6
    t_start = 1.0
    t_stop = t_start + (stop_x - start_x) / speed_mps
    t = np.arange(0.0, t_stop + 4.0, 1.0 / FPS)
    x = np.clip(start_x + speed_mps * (t - t_start), start_x, stop_x)
    hidden = (x >= stop_x - hidden_from_gap_sides * SIDE_M) & (t < t_stop + 2.0)
    frames = []
    for f in range(len(t)):
        t_ns = s_to_ns(t[f])
        dets = [Detection(frame=f, t_ns=t_ns, color="blue", xy_px=(blue_x / M_PER_PX, y / M_PER_PX), xy_m=(blue_x, y),
                          area_px=FULL_AREA_PX)]
        if not hidden[f]:
            ry = y + offset_sides * SIDE_M
            dets.append(Detection(frame=f, t_ns=t_ns, color="red", xy_px=(x[f] / M_PER_PX, ry / M_PER_PX),
                                  xy_m=(float(x[f]), ry), area_px=FULL_AREA_PX))
        frames.append(dets)
    return frames, x, ~hidden, blue_x


def red_track_x(frames, **kw) -> np.ndarray:
    tracker = BoxTracker(TrackerParams(counts_per_color={"red": 1, "blue": 1}, box_side_m=SIDE_M, **kw))
    out = []
    for f, dets in enumerate(frames):
        (red,) = [tr for tr in tracker.update(dets, frame=f, t_ns=dets[0].t_ns) if tr.color == "red"]
        out.append(red.xy_m[0])
    return np.array(out)


@pytest.mark.parametrize("speed_mps", [0.3, 0.5])
def test_a_box_hidden_as_it_is_pushed_into_another_stops_against_it(speed_mps):
    """Coasting on, the hidden red box would pass through the blue one (half a second's decay of its
    speed, 1-1.7 sides); boxes are solid, so its coast ends one side short of the blue box's centre."""
    frames, x, seen, blue_x = pushed_into_a_box_while_hidden(speed_mps=speed_mps, hidden_from_gap_sides=0.5)
    got = red_track_x(frames)
    coast = red_track_x(frames, coast_contact_sides=0.0)
    hidden = ~seen & (np.arange(len(x)) > np.argmax(~seen))
    assert np.max(coast[hidden]) > blue_x - 0.5 * SIDE_M  # the plain coast runs into the blue box
    assert np.max(got[hidden]) <= blue_x - SIDE_M + 1e-9
    assert np.abs(got[hidden][-5:] - x[hidden][-5:]).max() < 0.15 * SIDE_M


def test_a_hidden_box_passing_beside_another_coasts_on():
    frames, _, _, _ = pushed_into_a_box_while_hidden(speed_mps=0.4, hidden_from_gap_sides=0.5, offset_sides=1.05)
    np.testing.assert_array_equal(red_track_x(frames), red_track_x(frames, coast_contact_sides=0.0))
