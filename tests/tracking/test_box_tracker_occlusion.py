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
        bound = float(occlusion_shift_sides(np.array([a]))[0])
        assert shift <= bound + 2.0 / n
        worst_gap = min(worst_gap, bound - shift)
    assert worst_gap < 0.01
    assert float(occlusion_shift_sides(np.array([1.0]))[0]) == pytest.approx(0.0, abs=1e-9)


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
