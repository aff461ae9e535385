"""Simulated scenes: determinism, goals reached, no overlap, plausible speeds, truth consistency."""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import pytest

from pipeline.errors import BoxIntentError, ConfigError
from recordings.nudger import simulate_nudger_scene
from recordings.simulator import SimParams, position_trials, simulate_scene
from recordings.synth import parse_boxes_per_color, synth_dataset, synth_scene
from recordings.truth import SceneTruth, load_truth, save_truth
from recordings.world import corner_radius, square_gap

P = SimParams()


@pytest.fixture(scope="module")
def scene() -> SceneTruth:
    t0 = time.perf_counter()
    truth = simulate_scene(seed=3, goals=9, rate_hz=10.0)
    elapsed = time.perf_counter() - t0
    per_goal = len(truth.pushes) / len(truth.goal_segments)
    print(f"\n9-goal scene: {truth.t_s[-1]:.0f} s long, {len(truth.pushes)} pushes ({per_goal:.1f}/goal), "
          f"simulated in {elapsed:.2f} s")
    return truth


@pytest.fixture(scope="module")
def variants() -> list[SceneTruth]:
    return [
        simulate_scene(seed=11, goals=4, rate_hz=10.0, arena_radius_m=0.8, boxes_per_color=(5, 5, 5)),
        simulate_scene(seed=12, goals=4, rate_hz=10.0, arena_radius_m=2.0, boxes_per_color=(2, 5, 3)),
        simulate_scene(seed=13, goals=3, rate_hz=15.0, arena_radius_m=1.2, boxes_per_color=(3, 2, 5)),
    ]


def all_scenes(scene: SceneTruth, variants: list[SceneTruth]) -> list[SceneTruth]:
    return [scene, *variants]


def sides(truth: SceneTruth) -> np.ndarray:
    return np.array([b.side_m for b in truth.boxes])


# --- goal recognisers (from positions only) ------------------------------------------------------


def line_error_m(xy: np.ndarray) -> float:
    """Mean perpendicular distance to the total-least-squares line through (N,2) points."""
    centred = xy - xy.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[-1]
    return float(np.abs(centred @ normal).mean())


def reached(truth: SceneTruth, label: str, k: int) -> bool:
    xy, ang, s = truth.box_xy_m[k], truth.box_angle_rad[k], sides(truth)
    if label == "to-line":
        return line_error_m(xy) < 0.2 * s.mean()
    if label == "to-wall":
        return bool(np.all(corner_radius(xy, ang, s) >= truth.arena_radius_m - s))
    colors = np.array(truth.colors)
    for c in set(truth.colors):
        idx = np.flatnonzero(colors == c)
        d = np.linalg.norm(xy[idx, None] - xy[None, idx], axis=-1) + np.eye(len(idx)) * 1e9
        if np.any(d.min(axis=1) > 1.5 * s[idx].max()):
            return False
        other = np.flatnonzero(colors != c)
        dd = np.linalg.norm(xy[idx, None] - xy[None, other], axis=-1)
        if dd.min() < 2.0 * s.max():
            return False
    return True


def test_every_goal_is_reached_and_recognisable_at_its_end(scene, variants):
    for truth in all_scenes(scene, variants):
        for g, seg in enumerate(truth.goal_segments):
            k = int(np.flatnonzero(truth.goal_index == g)[-1])
            assert reached(truth, seg.label, k), (truth.seed, g, seg.label)


def test_goals_are_not_recognised_before_work_starts(scene):
    # The recognisers must be able to fail: at a segment's start the new goal is not yet met.
    misses = 0
    for g, seg in enumerate(scene.goal_segments[1:], start=1):
        k = int(np.flatnonzero(scene.goal_index == g)[0])
        misses += not reached(scene, seg.label, k)
    assert misses >= len(scene.goal_segments) - 2


def test_labels_change_only_to_a_different_goal(scene, variants):
    for truth in all_scenes(scene, variants):
        labels = [g.label for g in truth.goal_segments]
        assert all(a != b for a, b in zip(labels, labels[1:], strict=False))
        steps = np.diff(truth.goal_index)
        assert set(np.unique(steps)) <= {0, 1}
        assert truth.goal_index[0] == 0 and truth.goal_index[-1] == len(labels) - 1
        for seg in truth.goal_segments:
            assert seg.t_start_s <= seg.t_first_move_s <= seg.t_end_s
            first = min(p.t_start_s for p in truth.pushes if seg.t_start_s <= p.t_start_s < seg.t_end_s)
            assert seg.t_first_move_s == pytest.approx(first)


def test_scene_length_and_goal_count(scene):
    assert len(scene.goal_segments) == 9
    assert scene.n_frames == len(scene.t_s)
    np.testing.assert_allclose(np.diff(scene.t_s), 0.1)


def test_boxes_never_overlap_and_stay_inside_the_arena(scene, variants):
    for truth in all_scenes(scene, variants):
        s = sides(truth)
        n = len(s)
        i, j = np.triu_indices(n, k=1)
        xy, ang = truth.box_xy_m, truth.box_angle_rad
        gap = square_gap(xy[:, i], ang[:, i], s[i], xy[:, j], ang[:, j], s[j])  # (T, pairs)
        assert gap.min() > -1e-6 * s.mean(), truth.seed
        flat_r = corner_radius(xy.reshape(-1, 2), ang.reshape(-1), np.tile(s, truth.n_frames))
        assert flat_r.max() <= truth.arena_radius_m + 1e-6
        assert np.all(np.linalg.norm(truth.person_xy_m, axis=1) <= truth.arena_radius_m + 1e-6)


def test_an_overlap_would_be_detected():
    s = np.array([0.2])
    assert square_gap(np.zeros(2), 0.0, s, np.array([0.19, 0.0]), 0.0, s) < 0
    assert square_gap(np.zeros(2), 0.0, s, np.array([0.2, 0.0]), 0.0, s) == pytest.approx(0.0)
    # A rotated square reaches further along the diagonal (corner-to-face contact).
    assert square_gap(np.zeros(2), 0.0, s, np.array([0.22, 0.0]), np.pi / 4, s) < 0


def speeds(xy: np.ndarray, rate_hz: float) -> np.ndarray:
    return np.linalg.norm(np.diff(xy, axis=0), axis=-1) * rate_hz


def test_pushed_box_and_walking_speeds_are_in_range(scene, variants):
    for truth in all_scenes(scene, variants):
        v_box = speeds(truth.box_xy_m, truth.rate_hz)  # (T-1, N)
        assert v_box.max() <= P.push_speed_mps[1] * 1.02
        walking = (truth.person_target_box >= 0) & ~truth.pushing
        v_person = speeds(truth.person_xy_m, truth.rate_hz)
        both = walking[:-1] & walking[1:]
        assert v_person[both].max() <= P.walk_speed_mps[1] * 1.02
        # Long enough moves reach their cruise speed, never below the stated minimum, except
        # pushes slowed to bound the box's turn rate (a minority).
        ramp_push = P.push_speed_mps[0] ** 2 / P.push_accel_mps2
        reached_cruise = []
        for p in truth.pushes:
            k0, k1 = np.searchsorted(truth.t_s, [p.t_start_s, p.t_end_s])
            if np.hypot(*np.subtract(p.end_xy_m, p.start_xy_m)) > 3 * ramp_push:
                reached_cruise.append(v_box[k0:k1, p.box_id].max() >= 0.95 * P.push_speed_mps[0])
        assert np.mean(reached_cruise) >= 0.8
        edges = np.flatnonzero(np.diff(np.concatenate([[0], walking.astype(int), [0]])))
        checked = 0
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            length = np.linalg.norm(np.diff(truth.person_xy_m[a:b], axis=0), axis=1).sum()
            if length > 2 * P.walk_speed_mps[0] ** 2 / P.walk_accel_mps2 + 0.3:
                assert v_person[a : b - 1].max() >= 0.9 * P.walk_speed_mps[0]
                checked += 1
        assert checked > 0


def test_pushes_match_box_motion(scene, variants):
    for truth in all_scenes(scene, variants):
        dt = 1.0 / truth.rate_hz
        tol = P.push_speed_mps[1] * dt + 1e-6
        moving = np.linalg.norm(np.diff(truth.box_xy_m, axis=0), axis=-1) > 1e-7  # (T-1, N)
        covered = np.zeros_like(moving)
        for p in truth.pushes:
            k0 = int(np.searchsorted(truth.t_s, p.t_start_s, side="right")) - 1
            k1 = int(np.searchsorted(truth.t_s, p.t_end_s, side="left"))
            covered[max(k0, 0) : k1, p.box_id] = True
            assert np.linalg.norm(truth.box_xy_m[max(k0, 0), p.box_id] - p.start_xy_m) <= tol
            k_end = min(k1, truth.n_frames - 1)
            assert np.linalg.norm(truth.box_xy_m[k_end, p.box_id] - p.end_xy_m) <= tol
            # The person is on that box for the whole push (mid-push pauses included).
            inside = (truth.t_s > p.t_start_s + 1e-9) & (truth.t_s < p.t_end_s - 1e-9)
            assert np.all(truth.pushing[inside]) and np.all(truth.person_target_box[inside] == p.box_id)
        assert not np.any(moving & ~covered)
        starts = [p.t_start_s for p in truth.pushes]
        assert starts == sorted(starts)
        ends = np.array([p.t_end_s for p in truth.pushes])
        assert np.all(ends[:-1] <= np.array(starts[1:]) + 1e-9)


def test_mid_push_pauses_happen_without_splitting_pushes(scene):
    paused = 0
    v = speeds(scene.box_xy_m, scene.rate_hz)
    for p in scene.pushes:
        k0, k1 = np.searchsorted(scene.t_s, [p.t_start_s, p.t_end_s])
        seg = v[k0 + 2 : k1 - 2, p.box_id]
        paused += bool(np.any(seg < 1e-9))
    assert 0 < paused < len(scene.pushes)


def test_boxes_turn_a_little_while_pushed(scene):
    step = np.abs(np.diff(scene.box_angle_rad, axis=0))
    rate = step * scene.rate_hz
    assert rate.max() > 0
    assert rate.max() <= P.max_turn_rate_rad_s * 1.05
    assert step.max() < np.pi / 8  # never a turn that makes a square ambiguous between frames


@pytest.mark.parametrize(
    "simulate, seed", [(simulate_scene, 5), (simulate_nudger_scene, 7)], ids=["planner", "nudger"]
)
def test_same_seed_same_bytes_different_seed_differs(tmp_path, simulate, seed):
    a = simulate(seed=seed, goals=2)
    b = simulate(seed=seed, goals=2)
    c = simulate(seed=seed + 1, goals=2)
    for name, t in (("a", a), ("b", b), ("c", c)):
        save_truth(t, tmp_path / f"{name}.json")
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert (tmp_path / "a.json").read_bytes() != (tmp_path / "c.json").read_bytes()


def test_the_goal_callback_sees_every_goal_and_changes_nothing(tmp_path):
    calls = []
    watched = simulate_scene(seed=5, goals=3, on_goal=lambda: calls.append(len(calls)))
    assert calls == [0, 1, 2]
    save_truth(watched, tmp_path / "watched.json")
    save_truth(simulate_scene(seed=5, goals=3), tmp_path / "plain.json")
    assert (tmp_path / "watched.json").read_bytes() == (tmp_path / "plain.json").read_bytes()


def test_rate_only_changes_sampling():
    lo = simulate_scene(seed=8, goals=2, rate_hz=10.0)
    hi = simulate_scene(seed=8, goals=2, rate_hz=20.0)
    np.testing.assert_allclose(hi.box_xy_m[::2][: lo.n_frames], lo.box_xy_m, atol=1e-9)
    assert [g.label for g in lo.goal_segments] == [g.label for g in hi.goal_segments]


def test_counts_and_sizes_follow_the_request(variants):
    small, large, mixed = variants
    assert small.colors.count("red") == 5 and len(small.boxes) == 15
    assert [large.colors.count(c) for c in ("red", "green", "blue")] == [2, 5, 3]
    assert [mixed.colors.count(c) for c in ("red", "green", "blue")] == [3, 2, 5]
    for t in variants:
        frac = sides(t) / (2 * t.arena_radius_m)
        assert frac.min() >= P.box_side_diam[0] - 1e-9 and frac.max() <= P.box_side_diam[1] + 1e-9
        assert t.wall_thickness_m == pytest.approx(0.04 * t.arena_radius_m)


def test_position_trials_use_distinct_documented_seeds():
    trials = position_trials(trials=2, seed=1, goals=1)
    assert [t.seed for t in trials] == [1000, 1001]
    assert not np.array_equal(trials[0].box_xy_m[0], trials[1].box_xy_m[0])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"arena_radius_m": 0.7},
        {"arena_radius_m": 2.1},
        {"boxes_per_color": 1},
        {"boxes_per_color": (2, 6, 3)},
        {"boxes_per_color": (2, 3)},
        {"goals": 0},
        {"rate_hz": 0.5},
    ],
)
@pytest.mark.parametrize("simulate", [simulate_scene, simulate_nudger_scene], ids=["planner", "nudger"])
def test_out_of_range_arguments_raise_config_error(simulate, kwargs):
    with pytest.raises(ConfigError):
        simulate(seed=0, **kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [{"pause_prob": 1.5}, {"walk_speed_mps": (1.2, 0.6)}, {"push_speed_mps": (0.2,)}, {"hand_reach_m": -1.0}],
)
def test_sim_params_are_validated_with_the_key_named(kwargs):
    with pytest.raises(ConfigError, match=next(iter(kwargs))):
        SimParams(**kwargs)


# --- synth library functions (no video) --------------------------------------------------------


def test_parse_boxes_per_color():
    assert parse_boxes_per_color("4") == (4, 4, 4)
    assert parse_boxes_per_color("3,2,5") == (3, 2, 5)
    assert parse_boxes_per_color(3) == (3, 3, 3)
    for bad in ("x", "3,2", "1", "3,2,6"):
        with pytest.raises(ConfigError):
            parse_boxes_per_color(bad)
    # The message names what was wrong: one count for every colour, or the colour whose count is out.
    with pytest.raises(ConfigError, match=r"count of each colour must be in 2\.\.5, got 99"):
        parse_boxes_per_color("99")
    with pytest.raises(ConfigError, match=r"green count must be in 2\.\.5, got 6"):
        parse_boxes_per_color("3,6,2")


def test_synth_scene_writes_truth_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "new" / "scene"
    truth = synth_scene(out, seed=2, goals=1, fps=10.0, boxes_per_color="2,3,2", video=False)
    loaded = load_truth(out / "truth.json")
    np.testing.assert_allclose(loaded.box_xy_m, truth.box_xy_m, atol=1e-5)
    err = capsys.readouterr().err
    assert "1 goal," in err
    assert "simulating:" in err and "1/1" in err  # the simulation's own progress display, to its end
    synth_scene(out, seed=4, goals=1, fps=10.0, video=False, force=True, progress=False)
    assert "simulating" not in capsys.readouterr().err  # as synth-dataset runs it, under its own bar
    with pytest.raises(BoxIntentError, match="overwrite"):
        synth_scene(out, seed=2, goals=1, fps=10.0, video=False)
    synth_scene(out, seed=3, goals=1, fps=10.0, video=False, force=True)
    assert load_truth(out / "truth.json").seed == 3


@pytest.mark.parametrize(
    "kwargs", [{"size": (100, 100)}, {"size": (4000, 1080)}, {"fps": 5.0}, {"fps": 60.0}, {"goals": 0},
               {"arena_radius_m": 3.0}, {"video_format": "mkv"}]
)
def test_synth_scene_validates_ranges(tmp_path, kwargs):
    with pytest.raises(ConfigError):
        synth_scene(tmp_path, **{"seed": 0, "video": False, **kwargs})
    assert not (tmp_path / "truth.json").exists()


def test_synth_dataset_writes_one_directory_per_trial(tmp_path):
    truths = synth_dataset(tmp_path, trials=2, seed=4, goals=1, fps=10.0, progress=False)
    assert [t.seed for t in truths] == [4000, 4001]
    for i in range(2):
        doc = json.loads((tmp_path / f"trial_{i:02d}" / "truth.json").read_text())
        assert doc["seed"] == 4000 + i
    with pytest.raises(BoxIntentError):
        synth_dataset(tmp_path, trials=2, seed=4, goals=1, fps=10.0, progress=False)


def test_synth_scene_stopped_while_rendering_leaves_no_video_and_no_truth(tmp_path, monkeypatch):
    render = pytest.importorskip("recordings.render")
    real = render.write_video

    def stopped_midway(truth, path, **kwargs):
        small = dataclasses.replace(truth, **{k: getattr(truth, k)[:3] for k in (
            "t_s", "box_xy_m", "box_angle_rad", "person_xy_m", "person_heading_rad", "person_target_box",
            "pushing", "goal_index")})
        real(small, path, **kwargs)  # a real, short file at the render's own path
        assert path.exists()
        raise KeyboardInterrupt

    monkeypatch.setattr(render, "write_video", stopped_midway)
    with pytest.raises(KeyboardInterrupt):
        synth_scene(tmp_path, seed=1, goals=1, fps=10.0, size=(320, 240), boxes_per_color=2, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_synth_scene_with_video_fills_video_info(tmp_path):
    render = pytest.importorskip("recordings.render")
    if not hasattr(render, "write_video"):
        pytest.skip("renderer not available")
    truth = synth_scene(tmp_path, seed=1, goals=1, fps=10.0, size=(320, 240), boxes_per_color=2, progress=False)
    assert truth.video is not None
    assert (tmp_path / truth.video.file).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.mp4", "truth.json"]
    loaded = load_truth(tmp_path / "truth.json")
    assert loaded.video == truth.video
    assert (loaded.video.width, loaded.video.height) == (320, 240)


def _synth_with_file_size_limit(out_dir, limit_bytes: int, *args: str):
    """`boxintent synth` whose writes fail past `limit_bytes` (EFBIG), as on a disk that fills up."""
    import resource
    import subprocess
    import sys

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.run([sys.executable, "-m", "pipeline.cli", "synth", str(out_dir), "--goals", "1", *args],
                          capture_output=True, text=True, timeout=300, preexec_fn=limit)


def test_synth_on_a_full_disk_leaves_no_cut_off_video_or_truth(tmp_path):
    pytest.importorskip("recordings.render")
    video = _synth_with_file_size_limit(tmp_path / "v", 200_000, "--size", "320x240")
    assert video.returncode == 2, video.stderr
    last = video.stderr.strip().splitlines()[-1]
    assert "scene.mp4: the video was not written whole" in last and ".partial" not in last
    truth = _synth_with_file_size_limit(tmp_path / "t", 50_000, "--no-video")
    assert truth.returncode == 2, truth.stderr
    assert truth.stderr.strip().splitlines()[-1].startswith(f"boxintent synth: error: {tmp_path / 't'}: ")
    assert sorted(p.name for p in (tmp_path / "v").iterdir()) == []
    assert sorted(p.name for p in (tmp_path / "t").iterdir()) == []


def test_synth_force_writes_through_a_symlinked_video(tmp_path):
    pytest.importorskip("recordings.render")
    store = tmp_path / "store"
    store.mkdir()
    (store / "kept.mp4").write_bytes(b"old")
    out = tmp_path / "scene"
    out.mkdir()
    (out / "scene.mp4").symlink_to(store / "kept.mp4")
    truth = synth_scene(out, seed=1, goals=1, fps=10.0, size=(320, 240), boxes_per_color=2, progress=False,
                        force=True)
    assert (out / "scene.mp4").is_symlink()
    assert (store / "kept.mp4").stat().st_size > 1000 and truth.video.file == "scene.mp4"
    assert sorted(p.name for p in store.iterdir()) == ["kept.mp4"]


def _like_pitch_at_group_ends(truth: SceneTruth) -> list[float]:
    """At the end of each to-groups goal: each box's nearest same-colour centre, in its own sides."""
    colors = np.array(truth.colors)
    s = sides(truth)
    out = []
    for seg in truth.goal_segments:
        if seg.label != "to-groups":
            continue
        k = int(np.searchsorted(truth.t_s, seg.t_end_s)) - 1
        xy = truth.box_xy_m[k]
        for i in range(len(xy)):
            like = np.flatnonzero((colors == colors[i]) & (np.arange(len(xy)) != i))
            out.append(float(np.linalg.norm(xy[like] - xy[i], axis=1).min() / s[i]))
    return out


def test_group_gap_sets_the_spacing_within_colour_groups():
    loose = SimParams(group_gap_side=0.5)
    truth = simulate_scene(seed=21, goals=6, rate_hz=5.0, boxes_per_color=3, params=loose)
    pitch = _like_pitch_at_group_ends(truth)
    assert pitch, "no to-groups goal in the scene"
    # Grid neighbours one side plus the gap apart (the box-size spread and placing slack on top).
    assert 1.35 <= np.median(pitch) <= 1.65
    tight = _like_pitch_at_group_ends(simulate_scene(seed=21, goals=6, rate_hz=5.0, boxes_per_color=3))
    assert np.median(tight) < 1.2
