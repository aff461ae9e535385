"""The perception suites' condition lists and scene descriptions."""

from __future__ import annotations

import pytest

from recordings.render import RenderParams
from tools.eval_perception import (
    ENVELOPE_SEED_BASE,
    RANDOM_SEED_BASE,
    SEED_BASE,
    SUITES,
    Condition,
    _describe,
    _edge_hue_renderer,
    _render_params,
    _sim_params,
    envelope_conditions,
    random_conditions,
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
    n_envelope = len(SUITES["envelope"][0]())
    assert SEED_BASE + 10 * n_default <= ENVELOPE_SEED_BASE
    assert ENVELOPE_SEED_BASE + 10 * n_envelope <= RANDOM_SEED_BASE


def test_random_suite_is_reproducible_and_a_longer_list_extends_a_shorter_one():
    assert random_conditions(6) == random_conditions(6)
    assert random_conditions(10)[:6] == random_conditions(6)


def test_random_conditions_stay_inside_the_recording_envelope():
    from recordings.simulator import SimParams

    conditions = random_conditions(40)
    for c in conditions:
        params, sim = _render_params(c), _sim_params(c)
        assert isinstance(sim, SimParams)
        assert 320 <= c.size[0] <= 1920 and 240 <= c.size[1] <= 1080 and 10.0 <= c.fps <= 30.0
        assert all(2 <= n <= 5 for n in c.counts)
        assert 0.3 <= params.arena_radius_frac_h <= 0.5
        # The floor circle is in the frame.
        w_over_h = c.size[0] / c.size[1]
        ox, oy = params.arena_center_offset_frac
        assert abs(ox) + params.arena_radius_frac_h <= w_over_h / 2 + 1e-9
        assert abs(oy) + params.arena_radius_frac_h <= 0.5 + 1e-9
        assert params.sat_range[0] >= 0.5 and params.val_range[0] >= 0.4 and params.hue_jitter_deg <= 10.0
        assert params.light_gradient <= 0.25 and params.noise_std <= 8.0
        floor_sat = (max(params.floor_bgr) - min(params.floor_bgr)) / max(params.floor_bgr)
        assert floor_sat <= 0.25  # unsaturated
        assert params.light_bgr == (1.0, 1.0, 1.0)
    # The draws cover the envelope rather than sitting at one corner of it.
    assert len({c.size for c in conditions}) >= 6
    assert {c.video_suffix for c in conditions} == {".mp4", ".avi"}
    assert {c.render["arms"] for c in conditions} == {"skin", "sleeve"}
    walls = [sum(c.render["wall_bgr"]) > sum(c.render["floor_bgr"]) for c in conditions]
    assert any(walls) and not all(walls)


def test_description_of_a_scene_records_how_the_person_behaves():
    plain = _describe(Condition("x"), 1)
    assert "sim" not in plain
    slow = _describe(Condition("x", sim={"push_speed_mps": (0.1, 0.2)}), 1)
    assert slow["sim"] == {"push_speed_mps": [0.1, 0.2]}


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


def test_a_conditions_person_reaches_the_simulator(monkeypatch, tmp_path):
    import recordings.simulator
    from tools.eval_perception import ensure_scene

    seen = {}

    def fake_simulate(**kw):
        seen.update(kw)
        raise RuntimeError("stop before rendering")

    monkeypatch.setattr(recordings.simulator, "simulate_scene", fake_simulate)
    cond = Condition("x", sim={"push_speed_mps": (0.1, 0.2), "pause_prob": 0.4})
    with pytest.raises(RuntimeError, match="stop before rendering"):
        ensure_scene(tmp_path / "scene", cond, 1)
    assert seen["params"].push_speed_mps == (0.1, 0.2) and seen["params"].pause_prob == 0.4


def test_draws_extends_the_random_suite_and_rejects_nonsense(capsys, tmp_path):
    from tools.eval_perception import main

    assert main([str(tmp_path), "--suite", "random", "--draws", "0"]) == 2
    assert "--draws must be >= 1" in capsys.readouterr().err
    assert main([str(tmp_path), "--suite", "random", "--draws", "20", "--only", "random_19", "random_99"]) == 2
    assert "random_99" in capsys.readouterr().err  # random_19 exists with 20 draws, random_99 does not
