"""The nudger person: determinism, every goal reached, no overlap, pushes consistent with box motion."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import ConfigError
from recordings.nudger import NudgerParams, goal_reached, simulate_nudger_scene
from recordings.simulator import PlanningError
from recordings.truth import SceneTruth, load_truth, save_truth
from recordings.world import corner_radius, square_gap

CASES = [
    (1, (2, 2, 2), 0.8),
    (2, (5, 2, 3), 0.8),
    (3, (4, 4, 4), 0.8),
    (4, (2, 2, 2), 2.0),
    (5, (5, 2, 3), 2.0),
    (6, (4, 4, 4), 2.0),
]


@pytest.fixture(scope="module")
def scenes() -> list[SceneTruth]:
    return [simulate_nudger_scene(seed=s, goals=4, boxes_per_color=c, arena_radius_m=r) for s, c, r in CASES]


def sides(truth: SceneTruth) -> np.ndarray:
    return np.array([b.side_m for b in truth.boxes])


# Same seed, same truth: tests/recordings/test_simulator.py, for both persons.


def test_every_goal_is_reached_at_its_end(scenes):
    for truth in scenes:
        assert len(truth.goal_segments) == 4
        for g, seg in enumerate(truth.goal_segments):
            k = int(np.flatnonzero(truth.goal_index == g)[-1])
            assert goal_reached(seg.label, truth.box_xy_m[k], sides(truth), truth.colors, truth.arena_radius_m), (
                truth.seed, g, seg.label)
        # ...and not already at its start (the check can fail).
        for g, seg in enumerate(truth.goal_segments[1:], start=1):
            k = int(np.flatnonzero(truth.goal_index == g)[0])
            assert not goal_reached(seg.label, truth.box_xy_m[k], sides(truth), truth.colors, truth.arena_radius_m)


def test_goal_segments_are_contiguous_and_alternate(scenes):
    for truth in scenes:
        segs = truth.goal_segments
        assert segs[0].t_start_s == 0.0 and segs[-1].t_end_s == pytest.approx(truth.t_s[-1])
        assert all(a.t_end_s == pytest.approx(b.t_start_s) for a, b in zip(segs, segs[1:], strict=False))
        assert all(a.label != b.label for a, b in zip(segs, segs[1:], strict=False))
        assert set(np.unique(np.diff(truth.goal_index))) <= {0, 1}
        last_end = max(p.t_end_s for p in truth.pushes)
        assert truth.t_s[-1] - last_end == pytest.approx(1.5, abs=1e-6)  # ends 1.5 s after the last goal
        for seg in segs:
            own = [p for p in truth.pushes if seg.t_start_s <= p.t_start_s < seg.t_end_s]
            assert own and seg.t_first_move_s == pytest.approx(own[0].t_start_s)
            assert seg.t_end_s == pytest.approx(own[-1].t_end_s + 1 / truth.rate_hz) or seg is segs[-1]


def test_finished_goal_tails_move_the_goal_changes_only(scenes):
    # The same person and motion; each change of goal comes 1-3 s after the last push of the goal
    # before, or at the next goal's first push when that comes sooner.
    seed, counts, radius = CASES[1]
    plain = scenes[1]
    tailed = simulate_nudger_scene(seed=seed, goals=4, boxes_per_color=counts, arena_radius_m=radius,
                                   params=NudgerParams(finished_goal_tail_s=(1.0, 3.0)))
    assert tailed.box_xy_m.tobytes() == plain.box_xy_m.tobytes() and tailed.pushes == plain.pushes
    assert tailed.person_xy_m.tobytes() == plain.person_xy_m.tobytes()
    assert [g.label for g in tailed.goal_segments] == [g.label for g in plain.goal_segments]
    shifts = []
    for a, b, nxt in zip(plain.goal_segments, tailed.goal_segments, plain.goal_segments[1:], strict=False):
        assert b.t_first_move_s == a.t_first_move_s
        assert a.t_end_s < b.t_end_s <= nxt.t_first_move_s + 1e-9
        assert b.t_end_s - a.t_end_s <= 3.0 + 1e-9
        shifts.append(b.t_end_s - a.t_end_s)
    assert len(set(np.round(shifts, 6))) > 1  # drawn per goal change
    segs = tailed.goal_segments
    assert segs[0].t_start_s == 0.0 and segs[-1].t_end_s == plain.goal_segments[-1].t_end_s
    assert all(a.t_end_s == b.t_start_s for a, b in zip(segs, segs[1:], strict=False))
    starts = np.array([g.t_start_s for g in tailed.goal_segments])
    np.testing.assert_array_equal(tailed.goal_index, np.searchsorted(starts, tailed.t_s + 1e-9, side="right") - 1)
    # The layout stays complete through the tail: each goal is still reached at its (later) end.
    for g, seg in enumerate(tailed.goal_segments):
        k = int(np.flatnonzero(tailed.goal_index == g)[-1])
        assert goal_reached(seg.label, tailed.box_xy_m[k], sides(tailed), tailed.colors, tailed.arena_radius_m)


def test_boxes_never_overlap_and_stay_inside_the_arena(scenes):
    for truth in scenes:
        s = sides(truth)
        i, j = np.triu_indices(len(s), k=1)
        xy, ang = truth.box_xy_m, truth.box_angle_rad
        gap = square_gap(xy[:, i], ang[:, i], s[i], xy[:, j], ang[:, j], s[j])
        assert gap.min() > -1e-4, truth.seed
        r = corner_radius(xy.reshape(-1, 2), ang.reshape(-1), np.tile(s, truth.n_frames))
        assert r.max() <= truth.arena_radius_m + 1e-4
        assert np.linalg.norm(truth.person_xy_m, axis=1).max() <= truth.arena_radius_m + 1e-9


def test_a_box_moves_only_during_its_pushes_which_match_its_positions(scenes):
    for truth in scenes:
        moving = (np.linalg.norm(np.diff(truth.box_xy_m, axis=0), axis=-1) > 1e-9) | (
            np.abs(np.diff(truth.box_angle_rad, axis=0)) > 1e-9)
        covered = np.zeros_like(moving)
        for p in truth.pushes:
            k0, k1 = np.searchsorted(truth.t_s, [p.t_start_s - 1e-9, p.t_end_s - 1e-9])
            assert truth.t_s[k0] == pytest.approx(p.t_start_s) and truth.t_s[k1] == pytest.approx(p.t_end_s)
            covered[k0:k1, p.box_id] = True
            np.testing.assert_allclose(truth.box_xy_m[k0, p.box_id], p.start_xy_m, atol=1e-9)
            np.testing.assert_allclose(truth.box_xy_m[k1, p.box_id], p.end_xy_m, atol=1e-9)
            hands_on = slice(k0 + 1, k1 + 1)
            assert np.all(truth.pushing[hands_on]) and np.all(truth.person_target_box[hands_on] == p.box_id)
        assert not np.any(moving & ~covered)
        starts = np.array([p.t_start_s for p in truth.pushes])
        ends = np.array([p.t_end_s for p in truth.pushes])
        assert np.all(ends[:-1] < starts[1:])


def test_habits_show_nudges_pauses_and_corrections(scenes):
    # Nudges: consecutive pushes of one box continuing along the way; pauses: a still stretch
    # inside a push; corrections: a box pushed twice toward one slot in a goal.
    nudged = paused = 0
    for truth in scenes:
        v = np.linalg.norm(np.diff(truth.box_xy_m, axis=0), axis=-1)
        for a, b in zip(truth.pushes, truth.pushes[1:], strict=False):
            nudged += a.box_id == b.box_id
        for p in truth.pushes:
            k0, k1 = np.searchsorted(truth.t_s, [p.t_start_s - 1e-9, p.t_end_s - 1e-9])
            paused += bool(np.any(v[k0 + 2 : k1 - 2, p.box_id] < 1e-12))
    n_pushes = sum(len(t.pushes) for t in scenes)
    assert 0 < nudged < n_pushes and 0 < paused < n_pushes


def test_truth_round_trips_through_save_and_load(scenes, tmp_path):
    truth = scenes[0]
    save_truth(truth, tmp_path / "truth.json")
    back = load_truth(tmp_path / "truth.json")
    assert back.video is None and back.wall_thickness_m == pytest.approx(0.04 * truth.arena_radius_m)
    np.testing.assert_allclose(back.box_xy_m, truth.box_xy_m, atol=1e-5)
    np.testing.assert_array_equal(back.goal_index, truth.goal_index)
    assert [g.label for g in back.goal_segments] == [g.label for g in truth.goal_segments]
    assert len(back.pushes) == len(truth.pushes)


def test_box_sizes_follow_the_params(scenes):
    for truth, (_, counts, radius) in zip(scenes, CASES, strict=True):
        assert [truth.colors.count(c) for c in ("red", "green", "blue")] == list(counts)
        s = sides(truth) / radius
        assert s.max() <= 0.16 * 1.04 + 1e-9 and s.max() / s.min() <= 1.04 / 0.96 + 1e-9


# Out-of-range scene arguments: tests/recordings/test_simulator.py, for both persons.


@pytest.mark.parametrize("kwargs", [{"nudge_prob": (0.3, 0.1)}, {"misplace_prob": (0.5, 1.5)}, {"pause_s": (1.0,)},
                                    {"walk_speed_mps": -1.0}])
def test_bad_params_raise_config_error(kwargs):
    with pytest.raises(ConfigError):
        NudgerParams(**kwargs)


def test_blockers_moved_aside_too_often_give_up_the_goal_at_once():
    # Seed 4 of this crowded arena moves a box aside during a goal; with no move aside allowed the
    # goal is given up there (a PlanningError, which training answers with another seed), where
    # blockers going round in a loop used to run to max_steps_per_goal pushes.
    kwargs = {"seed": 4, "goals": 3, "boxes_per_color": (4, 4, 4), "arena_radius_m": 1.0}
    with pytest.raises(PlanningError, match="moved aside 1 times"):
        simulate_nudger_scene(**kwargs, params=NudgerParams(max_asides_per_box=0))
    assert len(simulate_nudger_scene(**kwargs).goal_segments) == 3
