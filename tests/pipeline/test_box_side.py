"""The box side measured before a run, and the detector sized from it (`pipeline.process.scene_detector`).

Frames are drawn (`tests.tracking.test_detection.draw`) and served as a still video: each case is one
layout that a side must explain before it replaces the detector's prior (5-9 % of the floor diameter).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path
from types import SimpleNamespace

import pytest

import pipeline.process as process
from pipeline.config import PipelineConfig
from pipeline.errors import ConfigError
from pipeline.records import ArenaCalibration
from tests.tracking.test_detection import draw
from tracking.detection import BoxDetector

ARENA = ArenaCalibration(cx_px=320.0, cy_px=240.0, r_px=200.0, radius_m=1.5)  # 400 px floor diameter
PLACES = {"red": (-100, -60), "green": (0, 80), "blue": (100, -60)}


def _pairs_apart(side_px: float) -> list[tuple]:
    """Two boxes of each colour, a box side apart."""
    return [(c, 320 + x + dx, 240 + y + dy, side_px, ang)
            for c, (x, y) in PLACES.items() for dx, dy, ang in ((-side_px, 0, 0.0), (side_px, 10, 20.0))]


def _touching_pairs(side_px: float) -> list[tuple]:
    return [(c, 320 + x + dx, 240 + y, side_px, 0.0) for c, (x, y) in PLACES.items() for dx in (0, side_px)]


def _blocks_2x2(side_px: float) -> list[tuple]:
    return [(c, 320 + x + dx, 240 + y + dy, side_px, 0.0)
            for c, (x, y) in PLACES.items() for dx in (0, side_px) for dy in (0, side_px)]


def _run(monkeypatch, boxes: list[tuple], config: PipelineConfig | None = None):
    """(detections per frame of the sized detector, of the configured one, side px, warnings)."""
    img = draw((640, 480), (320, 240, 200), boxes, seed=1)

    def frames(info, max_frames=None, **_):
        for i in range(max_frames or 50):
            yield SimpleNamespace(image_bgr=img, index=i, t_ns=i * 66_000_000)

    monkeypatch.setattr(process, "read_frames", frames)
    config = config or PipelineConfig.defaults()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        detector, side_m = process.scene_detector(SimpleNamespace(path=Path("drawn.mp4"), fps=15.0), ARENA, config)
    configured = BoxDetector(config.detection, ARENA)
    for _ in range(3):  # past the learning of the first frames
        found, plain = detector.detect(img, frame=0, t_ns=0), configured.detect(img, frame=0, t_ns=0)
    side_px = None if side_m is None else side_m / ARENA.m_per_px
    return len(found), len(plain), side_px, [str(w.message) for w in caught]


@pytest.mark.parametrize("side_px", [11.0, 48.0])  # 2.75 % and 12 % of the floor diameter
def test_boxes_outside_the_prior_are_measured_and_each_found_once(monkeypatch, side_px):
    found, plain, measured, said = _run(monkeypatch, _pairs_apart(side_px))
    assert found == 6 and plain != 6  # the prior drops the small ones, splits the large ones
    assert measured == pytest.approx(side_px, rel=0.15)
    assert any("drawn.mp4: the boxes' side" in m and "outside detection.box_side_min_d" in m for m in said)


def _ring_of_six(side_px: float) -> list[tuple]:
    """Two boxes of each colour, apart, on a ring around the centre."""
    colors = ("red", "green", "blue") * 2
    return [(c, 320 + 110 * math.cos(k * math.pi / 3), 240 + 110 * math.sin(k * math.pi / 3), side_px, 15.0 * k)
            for k, c in enumerate(colors)]


def test_boxes_twice_the_prior_side_are_not_taken_for_2x2_blocks(monkeypatch):
    # 13 % of the floor diameter: each box holds about four of the prior's boxes, a 2x2 block, so the
    # prior too explains the frame, but with eight boxes of each colour against two.
    found, plain, measured, said = _run(monkeypatch, _ring_of_six(52.0))
    assert found == 6 and plain > 6
    assert measured == pytest.approx(52.0, rel=0.15)
    assert any("outside detection.box_side_min_d" in m for m in said)


def test_a_scrap_does_not_become_the_box_side(monkeypatch):
    # Large boxes and one small square of a box colour: the small look's side would split every box.
    boxes = [*_pairs_apart(48.0), ("red", 320, 120, 12.0, 10.0)]
    found, _, measured, _ = _run(monkeypatch, boxes)
    assert found == 6 and measured == pytest.approx(48.0, rel=0.15)


@pytest.mark.parametrize("layout", [_touching_pairs, _blocks_2x2])
def test_a_prior_that_explains_the_blobs_is_kept(monkeypatch, layout):
    # No box is whole (pairs, 2x2 blocks, as after to-groups): nothing to learn, but the prior
    # splits them, and a block must not be taken for one large box.
    found, plain, measured, said = _run(monkeypatch, [*layout(28.0), ("red", 320, 120, 12.0, 10.0)])
    assert measured is None and found == plain
    assert not any("outside detection.box_side_min_d" in m for m in said)


def test_a_given_side_outside_the_prior_sizes_the_detector(monkeypatch):
    config = PipelineConfig.defaults()
    for side_m, boxes in ((0.2, _pairs_apart(27.0)), (0.36, _pairs_apart(48.0))):  # 6.7 % and 12 %
        given = config.replace(tracking=dataclasses.replace(config.tracking, box_side_m=side_m))
        found, _, measured, _ = _run(monkeypatch, boxes, given)
        assert measured == pytest.approx(side_m / ARENA.m_per_px) and found == 6


def test_a_given_side_too_large_for_the_arena_is_refused_naming_key_and_radius(monkeypatch):
    config = PipelineConfig.defaults()
    for side_m in (100.0, 0.76):  # a unit slip; just above half the 1.5 m radius
        given = config.replace(tracking=dataclasses.replace(config.tracking, box_side_m=side_m))
        with pytest.raises(ConfigError, match=r"tracking\.box_side_m .* radius 1\.5 m.*\(0\.75 m\)"):
            _run(monkeypatch, _pairs_apart(27.0), given)
    at_limit = config.replace(tracking=dataclasses.replace(config.tracking, box_side_m=0.75))
    _run(monkeypatch, _pairs_apart(27.0), at_limit)  # accepted, and detecting does not fail


@pytest.mark.parametrize("side_m", [0.75, 3.0, 100.0])
def test_a_detector_sized_for_boxes_as_large_as_the_frame_still_detects(side_m):
    # Beyond what a user may give, too: the frame must never be reduced to nothing.
    img = draw((320, 240), (160, 120, 100), _pairs_apart(27.0), seed=1)
    arena = ArenaCalibration(cx_px=160.0, cy_px=120.0, r_px=100.0, radius_m=1.5)
    detector = BoxDetector(PipelineConfig.defaults().detection, arena, box_side_m=side_m)
    for k in range(3):
        assert isinstance(detector.detect(img, frame=k, t_ns=k), list)
