"""The organizer person: determinism, truth conventions, no overlap, pushes consistent with box motion,
every goal reached, a rendered video, and its habits (hesitation, clearing moves, face-on legs, a
slowing tempo with a creep at the end, touch-ups, line gathering, groups in a row, wall runs)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from pipeline.errors import ConfigError
from recordings.block_scene import goal_reached
from recordings.organizer import OrganizerParams, simulate_organizer_scene
from recordings.render import write_video
from recordings.truth import SceneTruth, load_truth, save_truth
from recordings.world import corner_radius, square_gap

CASES = [  # seed, boxes per colour, arena radius, rate
    (1, (2, 2, 2), 1.0, 10.0),
    (2, (5, 2, 3), 1.0, 30.0),
    (3, (4, 4, 4), 2.0, 10.0),
    (4, (3, 5, 2), 2.0, 15.0),
    (5, (5, 5, 5), 1.5, 10.0),
    (6, (3, 3, 3), 1.5, 10.0),
]

# Habits switched off, so that a test can switch on one at a time.
PLAIN = OrganizerParams(
    survey_prob=(0.0, 0.0), long_pause_prob=(0.0, 0.0), clear_prob=(0.0, 0.0), legs_prob=(0.0, 0.0),
    slack_frac=(0.0, 0.0), touchup_prob=(0.0, 0.0), line_gather_prob=(0.0, 0.0), line_wall_prob=(0.0, 0.0),
)


@pytest.fixture(scope="module")
def scenes() -> list[SceneTruth]:
    return [
        simulate_organizer_scene(seed=s, goals=3, rate_hz=hz, boxes_per_color=c, arena_radius_m=r)
        for s, c, r, hz in CASES
    ]


def sides(truth: SceneTruth) -> np.ndarray:
    return np.array([b.side_m for b in truth.boxes])


def frame(truth: SceneTruth, t_s: float) -> int:
    return int(round(t_s * truth.rate_hz))


def segment_frames(truth: SceneTruth, g: int) -> np.ndarray:
    return np.flatnonzero(truth.goal_index == g)


def reached(truth: SceneTruth, label: str, k: int) -> bool:
    return goal_reached(label, truth.box_xy_m[k], sides(truth), truth.colors, truth.arena_radius_m,
                        angle_rad=truth.box_angle_rad[k])


def pushes_in(truth: SceneTruth, g: int) -> list:
    seg = truth.goal_segments[g]
    return [p for p in truth.pushes if seg.t_start_s <= p.t_start_s < seg.t_end_s]


def path_length(p) -> float:
    return float(np.linalg.norm(np.subtract(p.end_xy_m, p.start_xy_m)))


ARRAYS = ("t_s", "box_xy_m", "box_angle_rad", "person_xy_m", "person_heading_rad", "person_target_box", "pushing",
          "goal_index")


def test_same_seed_same_truth_and_other_seeds_differ():
    a = simulate_organizer_scene(seed=11, goals=2, boxes_per_color=(3, 2, 4), arena_radius_m=1.1)
    b = simulate_organizer_scene(seed=11, goals=2, boxes_per_color=(3, 2, 4), arena_radius_m=1.1)
    c = simulate_organizer_scene(seed=12, goals=2, boxes_per_color=(3, 2, 4), arena_radius_m=1.1)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.pushes == b.pushes and a.goal_segments == b.goal_segments and a.boxes == b.boxes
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
        assert 0.05 * radius < s.min() and s.max() < 0.16 * radius and s.max() / s.min() < 1.07
        assert truth.wall_thickness_m == pytest.approx(0.04 * radius)
        assert np.all(truth.person_target_box[truth.pushing] >= 0)
        assert np.all(np.linalg.norm(truth.person_xy_m, axis=1) <= radius + 1e-9)
        speed = np.linalg.norm(np.diff(truth.person_xy_m, axis=0), axis=1) * hz
        assert speed.max() < 1.6  # the person walks and swings round boxes, never jumps
        assert np.isfinite(truth.person_heading_rad).all() and np.abs(truth.person_heading_rad).max() <= np.pi


def test_boxes_never_overlap_and_stay_on_the_floor(scenes):
    for truth in scenes:
        xy, ang, s = truth.box_xy_m, truth.box_angle_rad, sides(truth)
        i, j = np.triu_indices(len(s), k=1)
        gap = square_gap(xy[:, i], ang[:, i], s[i], xy[:, j], ang[:, j], s[j])
        assert gap.min() > 0.0
        T, _ = ang.shape
        reach = corner_radius(xy.reshape(-1, 2), ang.reshape(-1), np.tile(s, T))
        assert reach.max() < truth.arena_radius_m


def test_a_box_moves_only_while_it_is_pushed_from_behind(scenes):
    for truth in scenes:
        moved = (np.abs(np.diff(truth.box_xy_m, axis=0)).max(axis=2) > 1e-9) | (
            np.abs(np.diff(truth.box_angle_rad, axis=0)) > 1e-9
        )
        k, box = np.nonzero(moved)
        assert len(k) > 0
        assert np.all(truth.pushing[k + 1])
        assert np.all(truth.person_target_box[k + 1] == box)
        assert moved.sum(axis=1).max() == 1  # one box at a time
        # the person is behind the box, on the far side from where it goes
        step = truth.box_xy_m[k + 1, box] - truth.box_xy_m[k, box]
        to_person = truth.person_xy_m[k + 1] - truth.box_xy_m[k + 1, box]
        going = np.linalg.norm(step, axis=1) > 1e-4
        assert np.mean(np.sum(step * to_person, axis=1)[going] < 0) > 0.97


def test_push_records_match_the_box_motion(scenes):
    for truth in scenes:
        xy = truth.box_xy_m
        covered = np.zeros(truth.n_frames, dtype=bool)
        for p in truth.pushes:
            a, z = frame(truth, p.t_start_s), frame(truth, p.t_end_s)
            assert a < z
            np.testing.assert_allclose(xy[a, p.box_id], p.start_xy_m, atol=1e-9)
            np.testing.assert_allclose(xy[z, p.box_id], p.end_xy_m, atol=1e-9)
            assert np.abs(xy[a + 1, p.box_id] - xy[a, p.box_id]).max() > 0  # the last frame at the start
            assert np.abs(xy[z - 1, p.box_id] - xy[z, p.box_id]).max() > 0  # the first at the end
            assert truth.pushing[a : z + 1].all() and np.all(truth.person_target_box[a : z + 1] == p.box_id)
            assert not covered[a : z + 1].any()
            covered[a : z + 1] = True
        moving = np.abs(np.diff(xy, axis=0)).max(axis=(1, 2)) > 1e-9
        assert covered[1:][moving].all()


def test_goal_segments_are_contiguous_and_alternate(scenes):
    for truth in scenes:
        segs = truth.goal_segments
        assert len(segs) == 3
        assert segs[0].t_start_s == 0.0
        assert segs[-1].t_end_s == pytest.approx(truth.t_s[-1] + 1.0 / truth.rate_hz)
        for a, b in zip(segs, segs[1:], strict=False):
            assert a.t_end_s == b.t_start_s and a.label != b.label
        push_starts = {p.t_start_s for p in truth.pushes}
        for g, seg in enumerate(segs):
            k = segment_frames(truth, g)
            assert k[0] == frame(truth, seg.t_start_s) and k[-1] + 1 == frame(truth, seg.t_end_s)
            assert np.all(np.diff(k) == 1)
            assert seg.t_start_s <= seg.t_first_move_s < seg.t_end_s and seg.t_first_move_s in push_starts
            assert min(p.t_start_s for p in pushes_in(truth, g)) == seg.t_first_move_s
            assert not truth.pushing[k[-1]]  # the pause after the finished layout belongs to the goal


def test_every_goal_is_reached_at_its_end_and_not_at_its_start(scenes):
    for truth in scenes:
        for g, seg in enumerate(truth.goal_segments):
            k = segment_frames(truth, g)
            assert reached(truth, seg.label, int(k[-1]))
            assert not reached(truth, seg.label, int(k[0]))


def test_goals_take_a_reasonable_time(scenes):
    lengths = [g.t_end_s - g.t_start_s for t in scenes for g in t.goal_segments]
    assert 15.0 < min(lengths) and max(lengths) < 400.0
    assert 30.0 < np.mean(lengths) < 200.0


def test_the_person_hesitates_looking_round_before_each_goal(scenes):
    for truth in scenes:
        for g, seg in enumerate(truth.goal_segments):
            k0 = frame(truth, seg.t_start_s)
            hands_on = frame(truth, seg.t_first_move_s) - round(0.6 * truth.rate_hz)  # before the grab
            assert seg.t_first_move_s - seg.t_start_s > 1.5
            before = slice(k0, hands_on)
            assert not truth.pushing[before].any()
            # standing still for a while, turning the head between glances
            still = np.linalg.norm(np.diff(truth.person_xy_m[before], axis=0), axis=1) < 1e-9
            assert still.sum() >= truth.rate_hz * 1.0
            if g:
                turns = np.abs(np.diff(np.unwrap(truth.person_heading_rad[before])))[still]
                assert turns.max() > 0


def away_moves(truth: SceneTruth) -> int:
    """Pushes that take a box farther from where it is at its goal's end, while it is pushed again
    later in the same goal: moves that do not serve the goal."""
    count = 0
    for g, _ in enumerate(truth.goal_segments):
        final = truth.box_xy_m[segment_frames(truth, g)[-1]]
        ps = pushes_in(truth, g)
        for i, p in enumerate(ps):
            later = any(q.box_id == p.box_id for q in ps[i + 1 :])
            d0 = np.linalg.norm(np.subtract(p.start_xy_m, final[p.box_id]))
            d1 = np.linalg.norm(np.subtract(p.end_xy_m, final[p.box_id]))
            count += int(later and d1 > d0 + 0.02)
    return count


def test_clearing_moves_shove_a_box_aside_before_the_real_push():
    clearing = simulate_organizer_scene(seed=21, goals=3, params=replace(PLAIN, clear_prob=(1.0, 1.0)))
    plain = simulate_organizer_scene(seed=21, goals=3, params=PLAIN)
    assert away_moves(clearing) >= 3
    assert away_moves(clearing) > 2 * away_moves(plain)


def test_face_on_legs_split_a_diagonal_move_into_two_square_pushes():
    def legs(truth):
        found = 0
        for a, b in zip(truth.pushes, truth.pushes[1:], strict=False):
            if a.box_id != b.box_id or not np.allclose(a.end_xy_m, b.start_xy_m):
                continue
            d1, d2 = np.subtract(a.end_xy_m, a.start_xy_m), np.subtract(b.end_xy_m, b.start_xy_m)
            square = abs(d1 @ d2) < 1e-6 * np.linalg.norm(d1) * np.linalg.norm(d2) + 1e-9
            ka, za = frame(truth, a.t_start_s), frame(truth, a.t_end_s)
            still_angle = np.ptp(truth.box_angle_rad[ka : za + 1, a.box_id]) < 1e-9
            hands_off = not truth.pushing[za + 1 : frame(truth, b.t_start_s)].all()
            found += int(square and still_angle and hands_off)
        return found

    always = simulate_organizer_scene(seed=22, goals=2, params=replace(PLAIN, legs_prob=(1.0, 1.0)))
    never = simulate_organizer_scene(seed=22, goals=2, params=PLAIN)
    assert legs(always) >= 3
    assert legs(never) == 0


def final_pushes(truth: SceneTruth, g: int) -> list:
    """Each box's last push in goal g (the one into its place), in time order."""
    last = {p.box_id: p for p in pushes_in(truth, g)}
    return sorted(last.values(), key=lambda p: p.t_start_s)


def test_pushes_slow_down_as_the_layout_fills_and_final_pushes_creep_in():
    params = replace(PLAIN, push_fast_mps=(0.6, 0.6), push_slow_mps=(0.12, 0.12), creep_mps=(0.04, 0.04),
                     dock_m=(0.1, 0.1))
    truth = simulate_organizer_scene(seed=23, goals=2, boxes_per_color=4, params=params)
    for g, _ in enumerate(truth.goal_segments):
        peaks = []
        for p in final_pushes(truth, g):
            a, z = frame(truth, p.t_start_s), frame(truth, p.t_end_s)
            v = np.linalg.norm(np.diff(truth.box_xy_m[a : z + 1, p.box_id], axis=0), axis=1) * truth.rate_hz
            if path_length(p) > 0.3:
                peaks.append(v.max())
                assert v[-3:].max() <= 0.04 + 1e-9  # the last bit at the creep speed
        assert len(peaks) >= 4 and peaks[0] > 1.5 * peaks[-1]


def test_touch_ups_are_short_slow_pushes_after_the_layout_is_reached():
    params = replace(PLAIN, slack_frac=(1.0, 1.0), touchup_prob=(1.0, 1.0), touchup_boxes=(2, 2))
    loose = simulate_organizer_scene(seed=24, goals=3, params=params)
    tidy = simulate_organizer_scene(seed=24, goals=3, params=replace(params, touchup_prob=(0.0, 0.0)))

    def touch_ups(truth):
        found = []
        for g, seg in enumerate(truth.goal_segments):
            for p in pushes_in(truth, g):
                if reached(truth, seg.label, frame(truth, p.t_start_s)):
                    found.append(p)
        return found

    ups = touch_ups(loose)
    assert len(ups) >= 3
    side = float(sides(loose).mean())
    assert all(path_length(p) < 0.5 * side for p in ups)
    assert all(path_length(p) / (p.t_end_s - p.t_start_s) < 0.1 for p in ups)
    assert touch_ups(tidy) == []


def test_a_line_may_be_gathered_first_and_grows_from_one_end():
    def line_goals(params):
        for seed in range(30, 42):
            truth = simulate_organizer_scene(seed=seed, goals=1, params=params)
            if truth.goal_segments[0].label == "to-line":
                yield truth

    def heaped(truth) -> bool:
        """The goal's first push stops the box well off its place in the line, nearer the line's middle."""
        final = truth.box_xy_m[-1]
        first = truth.pushes[0]
        side = float(sides(truth).mean())
        off_place = np.linalg.norm(np.subtract(first.end_xy_m, final[first.box_id])) > side
        middle = final.mean(axis=0)
        inwards = np.linalg.norm(np.subtract(first.end_xy_m, middle)) < np.linalg.norm(
            np.subtract(first.start_xy_m, middle))
        return bool(off_place and inwards)

    gathering = list(line_goals(replace(PLAIN, line_gather_prob=(1.0, 1.0))))
    plain = list(line_goals(PLAIN))
    assert len(gathering) >= 3 and len(plain) >= 3
    assert sum(map(heaped, gathering)) >= 0.5 * len(gathering)
    assert sum(map(heaped, plain)) <= 0.25 * len(plain)
    for truth in plain:  # boxes go into the line in their order along it, from one end
        final = truth.box_xy_m[-1]
        centred = final - final.mean(axis=0)
        along = centred @ np.linalg.svd(centred, full_matrices=False)[2][0]
        placed = [p.box_id for p in final_pushes(truth, 0)]  # in time order
        rank_along = np.argsort(np.argsort(along[placed]))
        assert abs(np.corrcoef(np.arange(len(placed)), rank_along)[0, 1]) > 0.8


def test_groups_in_a_row_and_wall_runs_build_colour_by_colour():
    params = replace(PLAIN, group_site_weights=(1.0, 0.0, 0.0), wall_runs_prob=(1.0, 1.0))
    seen = set()
    for seed in range(40, 60):
        truth = simulate_organizer_scene(seed=seed, goals=1, params=params)
        label = truth.goal_segments[0].label
        if label == "to-line":
            continue
        colours = [truth.colors[p.box_id] for p in truth.pushes]
        changes = sum(a != b for a, b in zip(colours, colours[1:], strict=False))
        assert changes <= 4  # colour after colour, with at most a stray move
        if label == "to-groups":
            centres = np.array([truth.box_xy_m[-1][np.array(truth.colors) == c].mean(axis=0)
                                for c in ("red", "green", "blue")])
            _, sv, _ = np.linalg.svd(centres - centres.mean(axis=0))
            assert sv[1] < 0.35 * sv[0]  # the three groups along a row
        seen.add(label)
        if seen == {"to-groups", "to-wall"}:
            return
    pytest.fail(f"only {seen} among the seeds")


def test_the_scene_renders_to_a_short_video(tmp_path):
    truth = simulate_organizer_scene(seed=5, goals=1, boxes_per_color=2, arena_radius_m=1.0)
    k = 40
    clip = replace(truth, t_s=truth.t_s[:k], box_xy_m=truth.box_xy_m[:k], box_angle_rad=truth.box_angle_rad[:k],
                   person_xy_m=truth.person_xy_m[:k], person_heading_rad=truth.person_heading_rad[:k],
                   person_target_box=truth.person_target_box[:k], pushing=truth.pushing[:k],
                   goal_index=truth.goal_index[:k])
    path = tmp_path / "organizer.avi"
    info = write_video(clip, path, size=(320, 240), fps=10.0, progress=False)
    assert (info.width, info.height) == (320, 240)
    cap = cv2.VideoCapture(str(path))
    frames = 0
    while cap.read()[0]:
        frames += 1
    cap.release()
    assert frames == k


def test_truth_survives_a_save_and_load(scenes, tmp_path):
    truth = scenes[0]
    save_truth(truth, tmp_path / "truth.json")
    back = load_truth(tmp_path / "truth.json")
    assert back.goal_segments == truth.goal_segments and len(back.pushes) == len(truth.pushes)
    np.testing.assert_allclose(back.box_xy_m, truth.box_xy_m, atol=1e-5)
    np.testing.assert_array_equal(back.labels(), truth.labels())


# --- bad arguments ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"goals": 0},
        {"rate_hz": 0.0},
        {"arena_radius_m": 3.0},
        {"boxes_per_color": 6},
        {"boxes_per_color": (3, 1, 3)},
        {"params": {"push_fast_mps": (0.3, 0.5)}},
        {"seed": -1},
    ],
)
def test_bad_scene_arguments_raise_config_error(kwargs):
    args = {"seed": 1, "goals": 2} | kwargs
    with pytest.raises(ConfigError):
        simulate_organizer_scene(**args)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("push_fast_mps", (0.5, 0.1)),
        ("clear_prob", (0.0, 1.5)),
        ("slack_frac", (0.0, 2.0)),
        ("touchup_boxes", (0, 2)),
        ("group_site_weights", (0.0, 0.0, 0.0)),
        ("group_apart_side", (2.0, 3.0)),
        ("box_side_r", (0.1, 0.5)),
        ("hesitate_s", (-1.0, 1.0)),
        ("clear_reach_side", float("nan")),
        ("turn_radps", 0.0),
        ("wall_margin_m", (0.002, 0.05)),
        ("max_moves_per_box", 1),
        ("glance_s", (0.0, 0.0)),  # the hesitation would look from box to box for ever
    ],
)
def test_bad_params_raise_config_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        OrganizerParams(**{field: value})
