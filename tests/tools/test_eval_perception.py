"""The perception suites' condition lists and scene descriptions."""

from __future__ import annotations

import pytest

from recordings.render import RenderParams
from tools.eval_perception import (
    ENVELOPE_SEED_BASE,
    SEED_BASE,
    SUITES,
    Condition,
    _describe,
    _edge_hue_renderer,
    _render_params,
    envelope_conditions,
)


@pytest.mark.parametrize("suite", sorted(SUITES))
def test_every_condition_is_a_valid_render_setting_with_a_unique_name(suite):
    make, _ = SUITES[suite]
    conditions = make()
    assert len({c.name for c in conditions}) == len(conditions)
    for c in conditions:
        assert isinstance(_render_params(c), RenderParams)
        assert c.video_suffix in (".mp4", ".avi")


def test_suites_use_disjoint_seeds():
    n_default = len(SUITES["default"][0]())
    assert SEED_BASE + 10 * n_default <= ENVELOPE_SEED_BASE


def test_description_leaves_out_new_fields_at_their_defaults():
    plain = _describe(Condition("x"), 1)
    assert "video_suffix" not in plain and "hue_at_edge" not in plain
    edge = _describe(Condition("x", video_suffix=".avi", hue_at_edge=True), 1)
    assert edge["video_suffix"] == ".avi" and edge["hue_at_edge"] is True


def test_edge_hue_renderer_puts_every_box_at_the_jitter_edge():
    import colorsys

    from recordings.simulator import simulate_scene

    truth = simulate_scene(seed=3, goals=1, rate_hz=10.0, boxes_per_color=(2, 2, 2))
    cond = next(c for c in envelope_conditions() if c.hue_at_edge and c.size == (640, 480))
    renderer = _edge_hue_renderer(truth, size=(640, 480), params=_render_params(cond), seed=5)
    nominal = {"red": 0.0, "green": 120.0, "blue": 240.0}
    for box, (b, g, r) in zip(truth.boxes, renderer.box_bgr, strict=True):
        h, _, _ = colorsys.rgb_to_hsv(r / 255, g / 255, b / 255)
        off = (360.0 * h - nominal[box.color] + 180.0) % 360.0 - 180.0
        assert abs(abs(off) - cond.render["hue_jitter_deg"]) < 1.0
