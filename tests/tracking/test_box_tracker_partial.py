"""Partial views of still boxes: the visible part's centroid is biased, the box has not moved."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import ConfigError
from tests.tracking.test_box_tracker import SIDE_M, detections, run
from tracking.box_tracker import BoxTracker, TrackerParams, occlusion_shift_sides


@pytest.mark.parametrize("visible", [0.1, 0.3, 0.5, 0.7, 0.9])
def test_occlusion_shift_bound_is_the_largest_centroid_offset_of_a_visible_part(visible):
    # Brute force over straight cuts of a unit square at every angle: the visible part beyond
    # the cut has the most off-centre centroid of all parts of its area.
    g = (np.arange(300) + 0.5) / 300 - 0.5
    pts = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])
    best = 0.0
    for th in np.linspace(0.0, np.pi / 4, 31):
        s = pts @ np.array([np.cos(th), np.sin(th)])
        part = pts[s >= np.quantile(s, 1.0 - visible)]
        best = max(best, float(np.hypot(*part.mean(axis=0))))
    assert occlusion_shift_sides(np.array([visible]))[0] == pytest.approx(best, abs=0.01)


def still_box_partly_hidden(shift_sides: float, visible: float):
    """One box still at (0.3, -0.2) for 6 s at 15 fps; from 2 s to 4.5 s only `visible` of it
    shows, its centroid `shift_sides` box sides off toward +x."""
    t = np.arange(0, 6.0, 1 / 15)
    xy = np.tile([[0.3, -0.2]], (len(t), 1, 1))
    frac = np.ones((len(t), 1))
    shift = np.zeros((len(t), 1, 2))
    hidden = (t >= 2.0) & (t < 4.5)
    frac[hidden] = visible
    shift[hidden, 0, 0] = shift_sides * SIDE_M
    return t, xy, frac, shift, hidden


@pytest.mark.parametrize("visible, shift_sides", [(0.45, 0.25), (0.7, 0.14)])
def test_still_box_seen_in_part_stays_put_and_visible(visible, shift_sides):
    t, xy, frac, shift, hidden = still_box_partly_hidden(shift_sides, visible)
    dets = detections(t, ["red"], xy, visible_frac=frac, shift_m=shift, noise_m=0.002)
    tracks = run(BoxTracker(TrackerParams(counts_per_color={"red": 1}, box_side_m=SIDE_M)), t, dets)
    err = np.array([np.hypot(*(np.array(f[0].xy_m) - xy[k, 0])) for k, f in enumerate(tracks)])
    assert all(f[0].visible for f in tracks)
    # Without the hold the track walks most of the biased shift (0.25 side = 37 mm).
    assert err[hidden].max() < 0.006
    speed = np.array([np.hypot(*f[0].v_mps) for f in tracks])
    assert speed[hidden].max() < 0.02


def test_box_moving_under_partial_cover_is_followed():
    # A still box, then pushed 0.4 m in 2 s while only 60 % of it shows (hands on it).
    t = np.arange(0, 6.0, 1 / 15)
    x = 0.3 + 0.4 * np.clip((t - 2.0) / 2.0, 0.0, 1.0)
    xy = np.stack([x, np.full_like(x, -0.2)], axis=1)[:, None, :]
    frac = np.where((t >= 2.0) & (t < 4.0), 0.6, 1.0)[:, None]
    dets = detections(t, ["red"], xy, visible_frac=frac, noise_m=0.002)
    tracks = run(BoxTracker(TrackerParams(counts_per_color={"red": 1}, box_side_m=SIDE_M)), t, dets)
    err = np.array([np.hypot(*(np.array(f[0].xy_m) - xy[k, 0])) for k, f in enumerate(tracks)])
    moving = (t >= 2.5) & (t < 4.0)
    # Lags by at most about the occlusion bound plus its margin while pushed, then catches up.
    assert err[moving].max() < 0.5 * SIDE_M
    assert err[t >= 5.0].max() < 0.006


@pytest.mark.parametrize("key, value", [("partial_area_frac", 0.0), ("partial_area_frac", 1.5),
                                        ("partial_margin_sides", -0.1)])
def test_partial_view_settings_are_validated(key, value):
    with pytest.raises(ConfigError, match=key):
        TrackerParams(**{key: value})
