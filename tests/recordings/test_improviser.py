"""The improviser person: determinism, truth conventions, no overlap, pushes consistent with box motion,
every goal reached, its goal check on hand-made layouts, and its habits (strokes, pulls, holds)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import ConfigError
from recordings.block_scene import goal_reached
from recordings.improviser import ImproviserParams, simulate_improviser_scene
from recordings.truth import SceneTruth, load_truth, save_truth
from recordings.world import corner_radius, square_gap

CASES = [  # seed, boxes per colour, arena radius, rate
    (1, (2, 2, 2), 0.8, 10.0),
    (2, (5, 2, 3), 0.8, 30.0),
    (3, (4, 4, 4), 2.0, 10.0),
    (4, (3, 5, 2), 2.0, 30.0),
    (5, (5, 5, 5), 1.2, 10.0),
    (6, (2, 3, 4), 1.5, 10.0),
]


@pytest.fixture(scope="module")
def scenes() -> list[SceneTruth]:
    return [
        simulate_improviser_scene(seed=s, goals=4, rate_hz=hz, boxes_per_color=c, arena_radius_m=r)
        for s, c, r, hz in CASES
    ]


def sides(truth: SceneTruth) -> np.ndarray:
    return np.array([b.side_m for b in truth.boxes])


def frame(truth: SceneTruth, t_s: float) -> int:
    return int(round(t_s * truth.rate_hz))


ARRAYS = ("t_s", "box_xy_m", "box_angle_rad", "person_xy_m", "person_heading_rad", "person_target_box", "pushing",
          "goal_index")


def test_same_seed_same_truth_and_other_seeds_differ():
    a = simulate_improviser_scene(seed=11, goals=3, boxes_per_color=(3, 2, 4), arena_radius_m=1.1)
    b = simulate_improviser_scene(seed=11, goals=3, boxes_per_color=(3, 2, 4), arena_radius_m=1.1)
    c = simulate_improviser_scene(seed=12, goals=3, boxes_per_color=(3, 2, 4), arena_radius_m=1.1)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.pushes == b.pushes and a.goal_segments == b.goal_segments and a.boxes == b.boxes
    assert a.box_xy_m.shape != c.box_xy_m.shape or not np.array_equal(a.box_xy_m, c.box_xy_m)
    assert not np.allclose(a.box_xy_m[0], c.box_xy_m[0])
    assert sides(a)[0] != sides(c)[0]


def test_frames_and_boxes_follow_the_truth_conventions(scenes):
    for (_, counts, radius, hz), truth in zip(CASES, scenes, strict=True):
        n = sum(counts)
        T = truth.n_frames
        np.testing.assert_allclose(truth.t_s, np.arange(T) / hz)
        assert truth.box_xy_m.shape == (T, n, 2) and truth.box_angle_rad.shape == (T, n)
        assert truth.person_xy_m.shape == (T, 2) and truth.person_heading_rad.shape == (T,)
        assert truth.pushing.dtype == bool and truth.person_target_box.dtype.kind == "i"
        assert [b.id for b in truth.boxes] == list(range(n))
        assert [truth.colors.count(c) for c in ("red", "green", "blue")] == list(counts)
        s = sides(truth)
        assert 0.08 * radius < s.min() and s.max() < 0.17 * radius and s.max() / s.min() < 1.1
        assert truth.wall_thickness_m == pytest.approx(0.04 * radius)
        assert np.all(truth.person_target_box[truth.pushing] >= 0)
        assert np.all(np.linalg.norm(truth.person_xy_m, axis=1) <= radius + 1e-9)
        # the person walks and swings round boxes, never jumps
        speed = np.linalg.norm(np.diff(truth.person_xy_m, axis=0), axis=1) * hz
        assert speed.max() < 1.6
        assert np.isfinite(truth.person_heading_rad).all() and np.abs(truth.person_heading_rad).max() <= np.pi


def test_the_person_first_stands_still_and_the_start_layout_is_no_goal(scenes):
    for truth in scenes:
        first_push = frame(truth, truth.pushes[0].t_start_s)
        still = int(truth.rate_hz)  # at least one second
        assert first_push > still
        assert np.ptp(truth.person_xy_m[:still], axis=0).max() == 0.0
        assert not truth.pushing[:still].any() and np.all(truth.person_target_box[:still] == -1)
        for label in ("to-line", "to-wall", "to-groups"):
            assert not goal_reached(label, truth.box_xy_m[0], sides(truth), truth.colors, truth.arena_radius_m,
                                    angle_rad=truth.box_angle_rad[0])


def test_boxes_never_overlap_and_stay_on_the_floor(scenes):
    for truth in scenes:
        xy, ang, s = truth.box_xy_m, truth.box_angle_rad, sides(truth)
        i, j = np.triu_indices(len(s), k=1)
        gap = square_gap(xy[:, i], ang[:, i], s[i], xy[:, j], ang[:, j], s[j])
        assert gap.min() >= -1e-9
        T, n = ang.shape
        reach = corner_radius(xy.reshape(-1, 2), ang.reshape(-1), np.tile(s, T))
        assert reach.max() <= truth.arena_radius_m


def test_a_box_moves_only_while_it_is_pushed(scenes):
    for truth in scenes:
        moved = (np.abs(np.diff(truth.box_xy_m, axis=0)).max(axis=2) > 1e-9) | (
            np.abs(np.diff(truth.box_angle_rad, axis=0)) > 1e-9
        )
        k, box = np.nonzero(moved)
        assert len(k) > 0
        assert np.all(truth.pushing[k + 1])
        assert np.all(truth.person_target_box[k + 1] == box)
        assert moved.sum(axis=1).max() == 1  # one box at a time


def test_push_records_match_the_box_motion(scenes):
    for truth in scenes:
        xy = truth.box_xy_m
        covered = np.zeros(truth.n_frames, dtype=bool)
        for p in truth.pushes:
            a, z = frame(truth, p.t_start_s), frame(truth, p.t_end_s)
            assert a < z
            np.testing.assert_allclose(xy[a, p.box_id], p.start_xy_m, atol=1e-9)
            np.testing.assert_allclose(xy[z, p.box_id], p.end_xy_m, atol=1e-9)
            # the last frame at the start, the first at the end
            assert np.abs(xy[a + 1, p.box_id] - xy[a, p.box_id]).max() > 0
            assert np.abs(xy[z - 1, p.box_id] - xy[z, p.box_id]).max() > 0
            assert truth.pushing[a : z + 1].all() and np.all(truth.person_target_box[a : z + 1] == p.box_id)
            assert not covered[a : z + 1].any()
            covered[a : z + 1] = True
        # every push frame with motion lies inside a push record
        moving = np.abs(np.diff(xy, axis=0)).max(axis=(1, 2)) > 1e-9
        assert covered[1:][moving].all()


def test_goal_segments_are_contiguous_and_alternate(scenes):
    for truth in scenes:
        segs = truth.goal_segments
        assert len(segs) == 4
        assert segs[0].t_start_s == 0.0
        assert segs[-1].t_end_s == pytest.approx(truth.t_s[-1] + 1.0 / truth.rate_hz)
        for a, b in zip(segs, segs[1:], strict=False):
            assert a.t_end_s == b.t_start_s and a.label != b.label
        push_starts = {p.t_start_s for p in truth.pushes}
        for g, seg in enumerate(segs):
            k = np.flatnonzero(truth.goal_index == g)
            assert k[0] == frame(truth, seg.t_start_s) and k[-1] + 1 == frame(truth, seg.t_end_s)
            assert np.all(np.diff(k) == 1)
            assert seg.t_start_s <= seg.t_first_move_s < seg.t_end_s and seg.t_first_move_s in push_starts
            inside = [p.t_start_s for p in truth.pushes if seg.t_start_s <= p.t_start_s < seg.t_end_s]
            assert min(inside) == seg.t_first_move_s
            # the pause after the finished layout belongs to the goal: no box moves in its last frames
            assert not truth.pushing[k[-1]]


def test_every_goal_is_reached_at_its_end(scenes):
    for truth in scenes:
        s = sides(truth)
        for g, seg in enumerate(truth.goal_segments):
            k = int(np.flatnonzero(truth.goal_index == g)[-1])
            assert goal_reached(seg.label, truth.box_xy_m[k], s, truth.colors, truth.arena_radius_m,
                                angle_rad=truth.box_angle_rad[k])
            start = int(np.flatnonzero(truth.goal_index == g)[0])
            assert not goal_reached(seg.label, truth.box_xy_m[start], s, truth.colors, truth.arena_radius_m,
                                    angle_rad=truth.box_angle_rad[start])


def test_moves_split_into_strokes_are_consecutive_pushes_of_one_box(scenes):
    def consecutive(truth):
        pairs = zip(truth.pushes, truth.pushes[1:], strict=False)
        return sum(a.box_id == b.box_id and np.allclose(a.end_xy_m, b.start_xy_m) for a, b in pairs)

    assert max(consecutive(t) for t in scenes) >= 1
    always = ImproviserParams(stroke_prob=(1.0, 1.0), pull_prob=(0.0, 0.0))
    never = ImproviserParams(stroke_prob=(0.0, 0.0), pull_prob=(0.0, 0.0), overshoot_prob=(0.0, 0.0),
                             misplace_prob=(0.0, 0.0))
    split = simulate_improviser_scene(seed=7, goals=2, params=always)
    whole = simulate_improviser_scene(seed=7, goals=2, params=never)
    assert consecutive(split) >= 0.3 * len(split.pushes)
    # without strokes, overshoots and misplacing a box is pushed once per goal unless moved aside
    assert consecutive(whole) == 0
    # hands come off the box between strokes (and are on it again, still, just before the next starts)
    for a, b in zip(split.pushes, split.pushes[1:], strict=False):
        if a.box_id == b.box_id:
            between = split.pushing[frame(split, a.t_end_s) + 1 : frame(split, b.t_start_s)]
            assert len(between) > 0 and not between.all()


def test_pulls_put_the_person_ahead_of_the_box_and_pushes_behind():
    pulls = simulate_improviser_scene(seed=8, goals=2, params=ImproviserParams(pull_prob=(1.0, 1.0),
                                                                                pull_max_m=5.0))
    pushes = simulate_improviser_scene(seed=8, goals=2, params=ImproviserParams(pull_prob=(0.0, 0.0)))

    def ahead_fraction(truth):
        ahead = []
        for p in truth.pushes:
            a, z = frame(truth, p.t_start_s), frame(truth, p.t_end_s)
            motion = np.asarray(p.end_xy_m) - np.asarray(p.start_xy_m)
            mid = (a + z) // 2
            to_person = truth.person_xy_m[mid] - truth.box_xy_m[mid, p.box_id]
            ahead.append(float(to_person @ motion) > 0)
        return np.mean(ahead)

    assert ahead_fraction(pushes) == 0.0
    assert ahead_fraction(pulls) > 0.3


def test_a_hold_keeps_the_hands_on_a_standing_box():
    truth = simulate_improviser_scene(seed=9, goals=2, params=ImproviserParams(hold_prob=(1.0, 1.0)))
    holds = 0
    for p in truth.pushes:
        a, z = frame(truth, p.t_start_s), frame(truth, p.t_end_s)
        still = np.abs(np.diff(truth.box_xy_m[a + 1 : z + 1, p.box_id], axis=0)).max(axis=1) == 0
        holds += int(still.sum() >= 2)
    assert holds >= 0.3 * len(truth.pushes)


def test_truth_survives_a_save_and_load(scenes, tmp_path):
    truth = scenes[0]
    save_truth(truth, tmp_path / "truth.json")
    back = load_truth(tmp_path / "truth.json")
    assert back.goal_segments == truth.goal_segments and len(back.pushes) == len(truth.pushes)
    np.testing.assert_allclose(back.box_xy_m, truth.box_xy_m, atol=1e-5)
    np.testing.assert_array_equal(back.labels(), truth.labels())


# --- the goal check on hand-made layouts -------------------------------------------------------------

COLORS9 = ["red"] * 3 + ["green"] * 3 + ["blue"] * 3
SIDE = np.full(9, 0.15)
RADIUS = 1.5


def test_a_straight_line_passes_and_a_bent_or_broken_one_fails():
    t = (np.arange(9) - 4) * 0.2
    u, off = np.array([np.cos(0.7), np.sin(0.7)]), np.array([-np.sin(0.7), np.cos(0.7)]) * 0.4
    line = t[:, None] * u + off
    assert goal_reached("to-line", line, SIDE, COLORS9, RADIUS)
    bent = line.copy()
    bent[5:] += np.abs(t[5:, None]) * 0.8 * np.array([-u[1], u[0]])
    assert not goal_reached("to-line", bent, SIDE, COLORS9, RADIUS)
    broken = line.copy()
    broken[6:] += 0.5 * u  # a hole of more than two box sides
    assert not goal_reached("to-line", broken, SIDE, COLORS9, RADIUS)


def test_separate_colour_groups_pass_and_mixed_or_split_ones_fail():
    cell = np.array([[0.0, 0.0], [0.18, 0.0], [0.09, 0.17]])
    sites = np.array([[0.7, 0.0], [-0.35, 0.6], [-0.35, -0.6]])
    groups = np.concatenate([s + cell for s in sites])
    assert goal_reached("to-groups", groups, SIDE, COLORS9, RADIUS)
    mixed = groups.copy()
    mixed[[2, 5]] = mixed[[5, 2]]
    assert not goal_reached("to-groups", mixed, SIDE, COLORS9, RADIUS)
    split = groups.copy()
    split[0] = [0.0, 0.0]  # a red box alone in the middle
    assert not goal_reached("to-groups", split, SIDE, COLORS9, RADIUS)
    close = np.concatenate([sites[0] + cell, sites[0] + cell + [0, 0.4], sites[2] + cell])
    assert not goal_reached("to-groups", close, SIDE, COLORS9, RADIUS)


def test_boxes_against_the_wall_pass_and_one_off_it_fails():
    phi = np.linspace(0.0, 2 * np.pi, 9, endpoint=False)
    rho = np.sqrt((RADIUS - 0.01) ** 2 - 0.075**2) - 0.075
    wall = rho * np.stack([np.cos(phi), np.sin(phi)], -1)
    assert goal_reached("to-wall", wall, SIDE, COLORS9, RADIUS, angle_rad=phi)
    assert goal_reached("to-wall", wall, SIDE, COLORS9, RADIUS)
    off = wall.copy()
    off[3] *= 0.9
    assert not goal_reached("to-wall", off, SIDE, COLORS9, RADIUS, angle_rad=phi)
    assert not goal_reached("to-wall", off, SIDE, COLORS9, RADIUS)
    with pytest.raises(ValueError):
        goal_reached("to-moon", wall, SIDE, COLORS9, RADIUS)


# --- bad arguments ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"goals": 0},
        {"rate_hz": 0.0},
        {"arena_radius_m": 3.0},
        {"boxes_per_color": 6},
        {"boxes_per_color": (3, 1, 3)},
        {"params": {"push_speed_mps": (0.1, 0.2)}},
        {"seed": -1},
    ],
)
def test_bad_scene_arguments_raise_config_error(kwargs):
    args = {"seed": 1, "goals": 2} | kwargs
    with pytest.raises(ConfigError):
        simulate_improviser_scene(**args)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("push_speed_mps", (0.5, 0.1)),
        ("pull_prob", (0.0, 1.5)),
        ("strokes_n", (1, 3)),
        ("order_modes", ("sideways",)),
        ("box_side_r", (0.1, 0.5)),
        ("hold_s", (-1.0, 1.0)),
        ("angle_residual_rad", float("nan")),
        ("push_turn_radps", 0.0),
    ],
)
def test_bad_params_raise_config_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        ImproviserParams(**{field: value})
