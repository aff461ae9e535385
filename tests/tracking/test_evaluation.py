"""Scoring against hand-built ground truth: push matching rules and track metrics."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from pipeline.config import PipelineConfig
from pipeline.records import PushEvent, Track, s_to_ns
from recordings.truth import BoxSpec, GoalSegment, SceneTruth, TruePush, load_truth, save_truth
from tests.conftest import assert_user_error, run_cli
from tracking.evaluation import PUSH_MATCH_S, majority_box, score_pushes, score_tracks

SIDE = 0.15


def truth_with(box_xy_m: np.ndarray, pushes: list[TruePush], rate_hz: float = 10.0) -> SceneTruth:
    T, N, _ = box_xy_m.shape
    return SceneTruth(
        seed=0, rate_hz=rate_hz, arena_radius_m=1.5, wall_thickness_m=0.05,
        boxes=[BoxSpec(i, "red", SIDE) for i in range(N)],
        t_s=np.arange(T) / rate_hz, box_xy_m=box_xy_m, box_angle_rad=np.zeros((T, N)),
        person_xy_m=np.zeros((T, 2)), person_heading_rad=np.zeros(T), person_target_box=-np.ones(T, int),
        pushing=np.zeros(T, bool), goal_index=np.zeros(T, int),
        goal_segments=[GoalSegment("to-line", 0.0, T / rate_hz, 0.0)], pushes=pushes,
    )


def push(track_id: int, t_end_s: float, end_xy: tuple[float, float]) -> PushEvent:
    return PushEvent(track_id, "red", s_to_ns(max(0.0, t_end_s - 2.0)), s_to_ns(t_end_s), (0.0, 0.0), end_xy)


TRUE = [TruePush(0, 1.0, 3.0, (0.0, 0.0), (0.5, 0.0)), TruePush(1, 4.0, 6.0, (0.0, 0.5), (0.5, 0.5))]
STILL = np.zeros((70, 2, 2))


@pytest.mark.parametrize(
    "detected, expected_prf",
    [
        ([push(10, 3.2, (0.5, 0.02)), push(11, 6.0, (0.5, 0.5))], (1.0, 1.0, 1.0)),
        ([push(10, 3.0 + PUSH_MATCH_S + 0.1, (0.5, 0.0))], (0.0, 0.0, 0.0)),  # end too late
        ([push(10, 3.0, (0.5 + 1.1 * SIDE, 0.0))], (0.0, 0.0, 0.0)),  # end too far
        ([push(11, 3.0, (0.5, 0.0))], (0.0, 0.0, 0.0)),  # track follows another box
        ([push(10, 2.5, (0.5, 0.0)), push(10, 3.1, (0.5, 0.0))], (0.5, 0.5, 0.5)),  # split: one counts
        ([], (0.0, 0.0, 0.0)),
    ],
)
def test_push_matching_rules(detected, expected_prf):
    truth = truth_with(STILL, TRUE)
    assert score_pushes(truth, detected, {10: 0, 11: 1}, side_m=SIDE) == pytest.approx(expected_prf)


def test_majority_box_picks_the_most_followed_box():
    from collections import Counter

    assert majority_box(Counter({(5, 0): 10, (5, 1): 3, (6, 1): 7})) == {5: 0, 6: 1}


def _tracks(xy: np.ndarray, ids: list[int], rate_hz: float = 10.0) -> list[list[Track]]:
    return [
        [Track(k, s_to_ns(k / rate_hz), ids[i], "red", (float(xy[k, i, 0]), float(xy[k, i, 1])), (0.0, 0.0), True, 0.0)
         for i in range(len(ids))]
        for k in range(xy.shape[0])
    ]


def test_perfect_tracks_score_one_and_a_swap_is_an_id_switch():
    gt = np.zeros((40, 2, 2))
    gt[:, 1, 0] = 1.0
    truth = truth_with(gt, [])
    perfect = score_tracks(truth, _tracks(gt + 0.01, [3, 4]), [])
    assert perfect.mota == pytest.approx(1.0) and perfect.idf1 == pytest.approx(1.0)
    assert perfect.id_switches == 0
    assert perfect.mean_pos_err_m == pytest.approx(np.hypot(0.01, 0.01))
    swapped = gt.copy()
    swapped[20:] = gt[20:, ::-1]
    s = score_tracks(truth, _tracks(swapped, [3, 4]), [])
    assert s.id_switches == 2
    assert s.idf1 == pytest.approx(0.5)


def test_true_pushes_shorter_than_the_jitter_floor_are_dont_care():
    from tracking.evaluation import MIN_SCORED_PUSH_M, match_pushes

    nudge = TruePush(1, 4.0, 6.0, (0.0, 0.5), (0.5 * MIN_SCORED_PUSH_M, 0.5))
    truth = truth_with(STILL, [TRUE[0], nudge])
    found = push(10, 3.0, (0.5, 0.0))
    # missing the nudge costs no recall; finding it costs no precision
    for detected in ([found], [found, push(11, 6.0, nudge.end_xy_m)]):
        m = match_pushes(truth, detected, {10: 0, 11: 1}, side_m=SIDE)
        assert (m.matched, m.detected, m.true, m.short_true) == (1, 1, 1, 1)
        assert m.scores() == pytest.approx((1.0, 1.0, 1.0))
    # a spurious push on the nudged box that matches nothing still counts against precision
    m = match_pushes(truth, [found, push(11, 12.0, (0.9, 0.9))], {10: 0, 11: 1}, side_m=SIDE)
    assert m.scores()[0] == pytest.approx(0.5)
    # a push just at the floor is scored
    long_enough = TruePush(1, 4.0, 6.0, (0.0, 0.5), (MIN_SCORED_PUSH_M * 1.01, 0.5))
    m = match_pushes(truth_with(STILL, [TRUE[0], long_enough]), [found], {10: 0, 11: 1}, side_m=SIDE)
    assert (m.true, m.short_true) == (2, 0) and m.scores()[1] == pytest.approx(0.5)


def test_a_truth_of_another_video_is_warned_about_before_it_is_scored(short_scene, tmp_path):
    from recordings.simulator import simulate_scene
    from tracking.evaluation import perceive_scene

    scene = tmp_path / "mismatched"
    scene.mkdir()
    shutil.copy(short_scene / "scene.mp4", scene / "scene.mp4")
    save_truth(simulate_scene(seed=77, goals=2, rate_hz=15.0), scene / "truth.json")  # a longer scene
    with pytest.warns(UserWarning, match="another video's truth"):
        perceive_scene(scene, config=PipelineConfig.defaults())


def test_the_table_names_scenes_as_the_csv_does_and_totals_the_frames():
    from dataclasses import replace

    from tracking.evaluation import format_scores

    gt = np.zeros((40, 2, 2))
    gt[:, 1, 0] = 1.0
    one = score_tracks(truth_with(gt, []), _tracks(gt, [3, 4]), [], scene="runs/a/scene")
    rows = [one, replace(one, scene="runs/b/scene", frames=60)]
    lines = format_scores(rows).splitlines()
    # Two folders of the same name stay apart; the mean row averages, the frames are totalled.
    assert lines[1].split()[:2] == ["runs/a/scene", "40"] and lines[2].split()[:2] == ["runs/b/scene", "60"]
    assert lines[3].split()[0] == "mean" and lines[3].split()[1] == f"{one.mota:.3f}"
    assert lines[4] == "2 scenes, 100 frames"
    long = replace(one, scene="/some/long/path/to/the/recordings/scene_0042")
    label = format_scores([long]).splitlines()[1].split()[0]
    assert len(label) == 28 and label == "…" + long.scene[-27:]


def _scene_with_video_named(short_scene, folder, name: str):
    """A copy of `short_scene` whose video is `name`, as its truth.json says."""
    folder.mkdir()
    shutil.copy(short_scene / "scene.mp4", folder / name)
    truth = load_truth(short_scene / "truth.json")
    truth.video = dataclasses.replace(truth.video, file=name)
    save_truth(truth, folder / "truth.json")
    return folder


def test_a_scene_folder_is_scored_on_the_video_its_truth_names(short_scene, tmp_path):
    scene = _scene_with_video_named(short_scene, tmp_path / "take1", "my_take.mp4")
    result = run_cli("eval-tracking", str(scene), "--quiet", "--out-csv", str(tmp_path / "scores.csv"))
    assert result.returncode == 0, result.stderr
    rows = (tmp_path / "scores.csv").read_text().splitlines()
    assert len(rows) == 2 and "take1" in rows[1]


def test_a_scene_whose_named_video_is_missing_is_refused_naming_it(short_scene, tmp_path):
    scene = _scene_with_video_named(short_scene, tmp_path / "take2", "my_take.mp4")
    (scene / "my_take.mp4").unlink()
    result = run_cli("eval-tracking", str(scene), "--quiet")
    assert_user_error(result, "eval-tracking", "take2", "my_take.mp4")


def test_a_truth_naming_no_video_file_looks_for_the_scene_video_without_printing_none(tmp_path):
    from recordings.synth import synth_scene

    scene = tmp_path / "nameless"
    synth_scene(scene, seed=2, goals=1, size=(320, 240), fps=10.0, boxes_per_color="2", video=False, progress=False)
    doc = json.loads((scene / "truth.json").read_text())
    doc["video"] = {"file": None, "width": 320, "height": 240, "fps": 10.0, "arena_px": [160.0, 120.0, 100.0]}
    (scene / "truth.json").write_text(json.dumps(doc))
    assert load_truth(scene / "truth.json").video.file == ""
    result = run_cli("eval-tracking", str(scene), "--quiet")
    line = assert_user_error(result, "eval-tracking", "no scene.mp4 or scene.avi")
    assert "None" not in line


def test_a_video_file_given_for_a_scene_folder_is_named_as_a_file(short_scene):
    result = run_cli("eval-tracking", str(short_scene / "scene.mp4"), "--quiet")
    assert_user_error(result, "eval-tracking", "scene.mp4", "is a file, not a scene folder")
