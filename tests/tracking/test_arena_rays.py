"""Floor-edge rays that cross boxes, start inside them, or pass through the floor's shade
between a light wall and a dark surround."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from tests.tracking.test_arena import SHIFT, assert_close, draw_arena
from tracking.arena import ArenaParams, _run_lengths, calibrate_arena


def with_boxes(img: np.ndarray, circle: tuple[float, float, float], *, n: int, at_r: float, side_r: float,
               seed: int) -> np.ndarray:
    """Draw `n` coloured squares of side `side_r * r` centred `at_r * r` from the centre, evenly
    spread in angle and turned at random."""
    rng = np.random.default_rng(seed)
    cx, cy, r = circle
    colours = [(40, 40, 200), (40, 170, 40), (200, 60, 30)]
    out = img.copy()
    half = 0.5 * side_r * r
    for k in range(n):
        a = 2 * math.pi * k / n
        c = np.array([cx + at_r * r * math.cos(a), cy + at_r * r * math.sin(a)])
        t = rng.uniform(0, math.pi / 2)
        rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        corners = c + (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half) @ rot.T
        cv2.fillConvexPoly(out, np.round(corners * (1 << SHIFT)).astype(np.int32), colours[k % 3], cv2.LINE_AA, SHIFT)
    return out


@pytest.mark.parametrize("n, at_r, side_r", [(10, 0.8, 0.14), (12, 0.75, 0.12), (9, 0.72, 0.14)])
def test_rays_crossing_boxes_still_find_the_floor_edge(n, at_r, side_r):
    # A small off-centre arena with a ring of boxes: a third of the rays cross a box, whose near
    # side is the first colour step on the ray; with those rays lost the circle fails the
    # inlier test, though floor continues behind every box.
    circle = (230.0, 96.0, 0.32 * 240)
    img = with_boxes(draw_arena((320, 240), circle, seed=3), circle, n=n, at_r=at_r, side_r=side_r, seed=1)
    cal = calibrate_arena([img], radius_m=1.5)
    assert_close(cal, circle, tol_r=0.01)


def test_light_wall_before_a_dark_surround_is_not_mistaken_for_floor():
    # The blurred step from the light wall to the dark surround passes through the floor's grey.
    circle = (320.0, 240.0, 190.0)
    img = draw_arena((640, 480), circle, floor_bgr=(150, 152, 154), wall_bgr=(225, 228, 230),
                     outside_bgr=(60, 60, 60), wall_r=0.04, noise_std=3.0, gradient=0.1)
    img = cv2.GaussianBlur(img, (0, 0), 1.2)
    cal = calibrate_arena([img], radius_m=1.5)
    assert_close(cal, circle, tol_r=0.01)


def test_run_lengths_count_consecutive_flags_from_each_position():
    flags = np.array([[1, 1, 0, 1, 0, 0, 1, 1, 1], [0, 0, 0, 0, 0, 0, 0, 0, 1]], bool)
    want = np.array([[2, 1, 0, 1, 0, 0, 3, 2, 1], [0, 0, 0, 0, 0, 0, 0, 0, 1]])
    np.testing.assert_array_equal(_run_lengths(flags), want)


@pytest.mark.parametrize("key, value", [("wall_run_r", -0.1), ("wall_run_r", 0.5), ("wall_gap_px", -1.0)])
def test_edge_run_settings_are_validated(key, value):
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match=key):
        ArenaParams(**{key: value})
