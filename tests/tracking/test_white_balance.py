"""White balance on the floor: the gains, their table, and the detector under tinted light."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tracking.test_detection import assert_all_found_once, draw, spread_boxes
from tracking.arena import arena_from_override
from tracking.detection import BALANCE_MAX_FRAMES, BoxDetector, DetectionParams
from tracking.white_balance import balance, floor_gains, floor_median_bgr, gains_limited

ARENA = (320.0, 240.0, 200.0)
SIDE = 0.07 * 2 * ARENA[2]


def tinted(image: np.ndarray, gains_bgr: tuple[float, float, float]) -> np.ndarray:
    return np.clip(image.astype(np.float32) * np.float32(gains_bgr), 0, 255).astype(np.uint8)


def detector(**kw) -> BoxDetector:
    return BoxDetector(DetectionParams(**kw), arena_from_override(*ARENA, radius_m=1.5))


FAMILY = {"floor_hue_deg": 35.0, "floor_max_saturation": 0.3}


def gains(floor, max_gain=1.5):
    return floor_gains(np.array(floor, float), max_gain=max_gain, **FAMILY)


def hsv_of(bgr) -> tuple[float, float]:
    """(hue degrees, saturation) of a BGR colour (floats)."""
    import colorsys

    h, s, _ = colorsys.rgb_to_hsv(bgr[2] / 255, bgr[1] / 255, bgr[0] / 255)
    return 360.0 * h, s


@pytest.mark.parametrize(
    "floor",
    [(150, 210, 164), (190, 156, 201), (202, 182, 152), (127, 169, 232), (90, 60, 95), (121, 182, 250)],
    ids=["green-lit", "magenta-lit", "cool-lit", "tungsten-lit", "dark purple", "beige under tungsten"],
)
def test_gains_bring_a_tinted_floor_into_the_white_lit_family_at_its_own_level(floor):
    g = gains(floor)
    balanced = g * np.array(floor, float)
    assert balanced.mean() == pytest.approx(np.mean(floor), rel=0.02)
    hue, sat = hsv_of(balanced)
    assert sat <= 0.3 + 1e-6 and (sat < 0.02 or abs(hue - 35.0) < 1.0), (hue, sat)
    assert gains(balanced) is None  # balancing twice changes nothing


@pytest.mark.parametrize("floor", [(180, 181, 182), (176, 182, 186), (168, 196, 214), (150, 180, 200)],
                         ids=["grey", "bluish grey", "beige", "saturated beige"])
def test_grey_and_beige_floors_are_taken_as_white_lit(floor):
    assert gains(floor) is None


def test_a_tungsten_lit_floor_keeps_what_a_beige_floor_could_explain():
    balanced = gains((127, 169, 232)) * np.array([127, 169, 232])
    hue, sat = hsv_of(balanced)
    assert sat == pytest.approx(0.3, abs=0.01) and hue == pytest.approx(35.0, abs=1.0)


def test_gains_are_limited_and_none_for_a_dark_or_empty_floor():
    g = gains((40.0, 200.0, 200.0))
    assert g[0] == pytest.approx(1.5) and np.all(g <= 1.5) and np.all(g >= 1 / 1.5)
    assert gains((5.0, 12.0, 6.0)) is None
    assert gains((0.0, 120.0, 120.0)) is None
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
    # The gains bring the floor back near its drawn (white-lit) colour.
    balanced = np.array(det.balance_gains_) * np.array(det.floor_bgr_)
    drawn = np.array([170.0, 178.0, 186.0]) * balanced.mean() / 178.0
    assert np.allclose(balanced, drawn, rtol=0.05), (det.balance_gains_, det.floor_bgr_)
    assert gains(balanced) is None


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
    assert_all_found_once(a, boxes, SIDE)
    assert_all_found_once(b, boxes, SIDE)


def test_a_black_first_frame_waits_for_a_lit_floor():
    boxes = spread_boxes(ARENA, SIDE, 2, seed=2)
    lit = tinted(draw((640, 480), ARENA, boxes, seed=2), GREEN_LIGHT)
    det = detector()
    assert det.detect(np.zeros_like(lit), frame=0, t_ns=0) == []
    assert det.floor_bgr_ is None and det.balance_gains_ is None
    assert_all_found_once(det.detect(lit, frame=1, t_ns=1), boxes, SIDE)
    assert det.balance_gains_ is not None


def test_the_census_balances_as_detect_does_and_a_detector_gives_up_on_a_dark_video():
    boxes = spread_boxes(ARENA, SIDE, 2, seed=2)
    lit = tinted(draw((640, 480), ARENA, boxes, seed=2), GREEN_LIGHT)
    census_first, detect_first = detector(), detector()
    census = census_first.blob_census(lit)
    detect_first.detect(lit, frame=0, t_ns=0)
    assert census_first.balance_gains_ == detect_first.balance_gains_ is not None
    assert sorted(c for c, _, _ in census) == sorted(b[0] for b in boxes)
    dark = detector()
    # An underexposed scene, not a uniform frame: those before the first scene are a lead-in, not counted.
    underexposed = (lit * 0.1).astype(np.uint8)
    for k in range(BALANCE_MAX_FRAMES):
        dark.detect(underexposed, frame=k, t_ns=k)
    dark.detect(lit, frame=BALANCE_MAX_FRAMES, t_ns=BALANCE_MAX_FRAMES)
    assert dark.floor_bgr_ is None and dark.balance_gains_ is None


def test_gains_at_their_limit_are_flagged():
    assert gains_limited((1.5, 0.8, 1.1), max_gain=1.5)
    assert gains_limited((1.2, 1 / 1.5, 1.1), max_gain=1.5)
    assert not gains_limited((1.49, 0.8, 1.1), max_gain=1.5)


def test_balance_gain_limit_is_validated():
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match="max_balance_gain"):
        DetectionParams(max_balance_gain=0.5)
