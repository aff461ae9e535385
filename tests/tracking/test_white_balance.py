"""White balance on the floor: the gains, their table, and the detector under tinted light."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tracking.test_detection import assert_all_found_once, draw, spread_boxes
from tracking.arena import arena_from_override
from tracking.detection import BoxDetector, DetectionParams
from tracking.white_balance import balance, floor_gains, floor_median_bgr

ARENA = (320.0, 240.0, 200.0)
SIDE = 0.07 * 2 * ARENA[2]


def tinted(image: np.ndarray, gains_bgr: tuple[float, float, float]) -> np.ndarray:
    return np.clip(image.astype(np.float32) * np.float32(gains_bgr), 0, 255).astype(np.uint8)


def detector(**kw) -> BoxDetector:
    return BoxDetector(DetectionParams(**kw), arena_from_override(*ARENA, radius_m=1.5))


@pytest.mark.parametrize("floor", [(150, 210, 164), (200, 180, 140), (90, 60, 95)])
def test_gains_turn_the_floor_grey_at_its_own_level(floor):
    gains = floor_gains(np.array(floor, float), max_gain=1.5)
    balanced = gains * np.array(floor, float)
    assert np.allclose(balanced, balanced.mean(), atol=1e-9)
    assert balanced.mean() == pytest.approx(np.mean(floor))


def test_gains_are_limited_and_none_for_a_neutral_dark_or_empty_floor():
    gains = floor_gains(np.array([40.0, 200.0, 200.0]), max_gain=1.5)
    assert gains[0] == pytest.approx(1.5) and np.all(gains <= 1.5) and np.all(gains >= 1 / 1.5)
    assert floor_gains(np.array([180.0, 181.0, 182.0]), max_gain=1.5) is None
    assert floor_gains(np.array([5.0, 12.0, 6.0]), max_gain=1.5) is None
    assert floor_gains(np.array([0.0, 120.0, 120.0]), max_gain=1.5) is None
    assert floor_median_bgr(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint8)) is None


def test_balance_scales_each_channel_rounded_and_clipped():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    gains = np.array([0.8, 1.0, 1.3])
    scaled = img.astype(np.float64) * gains
    diff = balance(img, gains).astype(int) - np.clip(np.rint(scaled), 0, 255).astype(int)
    # Exact halves may round either way; every other level is the nearest one.
    half = np.isclose(scaled % 1.0, 0.5)
    assert np.all(np.abs(diff) <= 1) and np.all(diff[~half] == 0)


def test_floor_median_ignores_the_boxes_on_it():
    img = np.full((40, 40, 3), (150, 160, 170), np.uint8)
    img[5:12, 5:12] = (30, 30, 200)
    img[20:26, 20:26] = (40, 180, 40)
    assert np.array_equal(floor_median_bgr(img, np.ones((40, 40), np.uint8)), [150, 160, 170])


# A green light strong enough to put the floor on the green class's saturation gate.
GREEN_LIGHT = (0.85, 1.25, 0.85)


def test_green_light_is_balanced_out_and_every_box_found_once():
    boxes = spread_boxes(ARENA, SIDE, 3, seed=5)
    frame = tinted(draw((640, 480), ARENA, boxes, seed=5), GREEN_LIGHT)
    det = detector()
    dets = det.detect(frame, frame=0, t_ns=0)
    assert_all_found_once(dets, boxes, SIDE)
    # The gains undo the light and the drawn floor's own faint tint.
    undo = np.array(det.balance_gains_) * np.array(GREEN_LIGHT)
    own = floor_gains(np.array([170.0, 178.0, 186.0]), max_gain=1.5)
    assert np.allclose(undo / undo.mean(), own / own.mean(), atol=0.01), det.balance_gains_


def test_without_balance_the_green_lit_floor_reads_as_green():
    # What the balance is for: the same frame with it turned off gives green detections that
    # are no box (or loses the green boxes in one floor-wide blob).
    boxes = spread_boxes(ARENA, SIDE, 3, seed=5)
    frame = tinted(draw((640, 480), ARENA, boxes, seed=5), GREEN_LIGHT)
    det = detector(white_balance=False)
    dets = det.detect(frame, frame=0, t_ns=0)
    assert det.balance_gains_ is None
    greens = [d for d in dets if d.color == "green"]
    assert len(greens) != 3 or any(d.area_px > 2.0 * SIDE * SIDE for d in greens)


def test_neutral_floor_is_left_alone():
    boxes = spread_boxes(ARENA, SIDE, 2, seed=1)
    frame = draw((640, 480), ARENA, boxes, seed=1, floor_bgr=(178, 178, 178))
    on, off = detector(), detector(white_balance=False)
    a, b = on.detect(frame, frame=0, t_ns=0), off.detect(frame, frame=0, t_ns=0)
    assert on.floor_bgr_ is not None and on.balance_gains_ is None
    assert a == b
    assert_all_found_once(a, boxes, SIDE)


def test_a_black_first_frame_waits_for_a_lit_floor():
    boxes = spread_boxes(ARENA, SIDE, 2, seed=2)
    lit = tinted(draw((640, 480), ARENA, boxes, seed=2), GREEN_LIGHT)
    det = detector()
    assert det.detect(np.zeros_like(lit), frame=0, t_ns=0) == []
    assert det.floor_bgr_ is None and det.balance_gains_ is None
    assert_all_found_once(det.detect(lit, frame=1, t_ns=1), boxes, SIDE)
    assert det.balance_gains_ is not None


def test_balance_gain_limit_is_validated():
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match="max_balance_gain"):
        DetectionParams(max_balance_gain=0.5)
