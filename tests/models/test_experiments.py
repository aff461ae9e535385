"""The study's experiments: LOOCV bookkeeping, scoring, feature-block assembly, report outputs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from models import experiments
from models.dataset import TrialFeatures, sequence_from_truth, trial_features_from_truth
from models.experiments import (
    FoldTask,
    applicable,
    online_labels,
    run_fold,
    run_study,
    score_sequence,
    segment_bounds,
    train_indices,
)
from models.features import FeatureParams
from models.goal_evidence import EVIDENCE_NAMES
from models.push_gains import GAIN_NAMES
from pipeline.config import PipelineConfig
from pipeline.errors import ConfigError


@pytest.fixture(scope="module")
def tiny_truths():
    from recordings.simulator import position_trials

    return position_trials(trials=3, seed=0, goals=2)


@pytest.fixture(scope="module")
def tiny_study(tiny_truths, tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    result = run_study(
        out, truths=tiny_truths, windows_s=(0, 2), feature_sets=("S+D", "D"), jobs=1, progress=False, max_iter=60
    )
    return out, result


# --- feature blocks ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_blocks(tiny_truths):
    return trial_features_from_truth(tiny_truths[0], PipelineConfig.defaults())


@pytest.mark.parametrize(("feature_set", "w_s"), [("S+D", 2.0), ("D+I", 0.5), ("S+D+I+P", 6.0)])
def test_matrix_from_blocks_equals_running_the_extractor(tiny_truths, tiny_blocks, feature_set, w_s):
    config = PipelineConfig.defaults()
    params = dataclasses.replace(config.features, feature_set=feature_set, delta_w_s=w_s)
    direct = sequence_from_truth(tiny_truths[0], config.replace(features=params))
    assembled = tiny_blocks.matrix(feature_set, w_s)
    assert assembled.shape == direct.X.shape
    np.testing.assert_allclose(assembled, direct.X, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tiny_blocks.y, direct.y)


def test_segment_starts_follow_the_goal_segments(tiny_truths, tiny_blocks):
    blocks = tiny_blocks
    starts = blocks.segment_start_index
    assert starts[0] == 0 and np.all(np.diff(starts) > 0)
    # Each segment's label is the truth's goal label there.
    for k, g in enumerate(tiny_truths[0].goal_segments):
        assert blocks.y[starts[k]] == ["to-line", "to-wall", "to-groups"].index(g.label)
    assert np.all(blocks.first_move_index >= starts)


# --- scoring ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("y_pred", "ttcc", "never", "acc"),
    [
        # truth: goal A (0) for 4 observations, then goal B (1) for 4
        ([0, 0, 0, 0, 1, 1, 1, 1], (0, 0), (False, False), 1.0),
        ([1, 0, 0, 0, 0, 0, 1, 1], (1, 2), (False, False), 0.625),
        ([0, 1, 0, 0, 1, 0, 1, 0], (2, 4), (False, True), 0.625),
        ([2, 2, 2, 2, 2, 2, 2, 2], (4, 4), (True, True), 0.0),
    ],
)
def test_score_sequence_table(y_pred, ttcc, never, acc):
    y_true = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    s = score_sequence(y_true, np.array(y_pred), np.array([0, 4]))
    assert s.ttcc_obs == ttcc
    assert s.never_correct == never
    assert s.accuracy == pytest.approx(acc)


def test_two_goals_with_the_same_label_are_scored_as_two_segments():
    y_true = np.zeros(6, dtype=int)
    y_pred = np.array([0, 0, 0, 1, 0, 0])
    merged = score_sequence(y_true, y_pred, np.array([0]))
    split = score_sequence(y_true, y_pred, np.array([0, 3]))
    assert merged.ttcc_obs == (4,)
    assert split.ttcc_obs == (0, 1)


def test_segment_bounds_drop_empty_segments():
    assert segment_bounds(np.array([0, 3, 3, 5]), 7) == [(0, 3), (3, 5), (5, 7)]


def test_applicable_marks_d_at_zero_window_empty():
    assert not applicable("D", 0.0)
    assert applicable("D", 0.5)
    assert applicable("S+D", 0.0)


# --- cross-validation never sees its test trial ----------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 9])
def test_train_indices_are_all_other_trials(n):
    for k in range(n):
        train = train_indices(n, k)
        assert k not in train
        assert sorted(train + [k]) == list(range(n))


def _tagged_trial(tag: int, n_obs: int, rng: np.random.Generator) -> TrialFeatures:
    """A trial whose first simple feature is its tag, so any matrix built from it shows where it came from."""
    y = (np.arange(n_obs) * 3 // n_obs).astype(int)
    simple = rng.normal(size=(n_obs, 5)) + y[:, None]
    simple[:, 0] = tag
    return TrialFeatures(
        simple=simple,
        indicator=np.zeros((n_obs, 22)),
        progress=np.zeros((n_obs, 19)),
        evidence=np.zeros((n_obs, len(EVIDENCE_NAMES))),
        gains=np.zeros((n_obs, len(GAIN_NAMES))),
        t_ns=(np.arange(n_obs) * 500_000_000).astype(np.int64),
        y=y,
        first_move_index=np.array([0, n_obs // 3, 2 * n_obs // 3]),
        segment_start_index=np.array([0, n_obs // 3, 2 * n_obs // 3]),
        params=FeatureParams(),
        name=f"tagged{tag}",
    )


def test_run_fold_trains_only_on_other_trials(monkeypatch):
    import models.baselines
    import models.crf

    seen: list[set[float]] = []
    real_crf_fit = models.crf.LinearChainCRF.fit
    real_tree_fit = models.baselines.DecisionTreeBaseline.fit

    def crf_fit(self, X_list, y_list, feature_config=None, init=None):
        seen.append({float(v) for X in X_list for v in np.unique(X[:, 0])})
        return real_crf_fit(self, X_list, y_list, feature_config, init)

    def tree_fit(self, X_list, y_list):
        seen.append({float(v) for X in X_list for v in np.unique(X[:, 0])})
        return real_tree_fit(self, X_list, y_list)

    monkeypatch.setattr(models.crf.LinearChainCRF, "fit", crf_fit)
    monkeypatch.setattr(models.baselines.DecisionTreeBaseline, "fit", tree_fit)
    rng = np.random.default_rng(0)
    trials = [_tagged_trial(tag, 60, rng) for tag in range(4)]
    for test in range(4):
        seen.clear()
        cells = run_fold(FoldTask(test=test, feature_set="S+D", windows_s=(0.0, 1.0), l2=1.0, max_iter=20), trials)
        assert seen and all(s == {float(t) for t in range(4) if t != test} for s in seen)
        assert {c.test for c in cells} == {test}
        assert all(c.y_pred.shape == (60,) for c in cells)


# --- the study end to end (tiny) -------------------------------------------------------------------------


def test_study_writes_report_figures_and_results(tiny_study):
    out, _ = tiny_study
    report = (out / "report.md").read_text()
    assert "Best configuration" in report and "human" in report
    for name in ("fig3_accuracy_vs_w.png", "fig4_tree_accuracy_vs_w.png", "fig5_ttcc_vs_w.png", "fig6_timing.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
        assert name in report
    results = json.loads((out / "results.json").read_text())
    assert results["settings"]["trials"] == 3


def test_study_numbers_are_in_range(tiny_study):
    out, result = tiny_study
    results = json.loads((out / "results.json").read_text())
    rows = results["rows"]
    assert rows
    n_segments = sum(len(t.segment_start_index) for t in result.trials)
    for r in rows:
        assert 0.0 <= r["accuracy_mean"] <= 1.0
        assert all(0.0 <= a <= 1.0 for a in r["accuracy_per_fold"])
        assert r["ttcc_mean_obs"] is None or r["ttcc_mean_obs"] >= 0.0
        assert r["ttcc_std_obs"] is None or r["ttcc_std_obs"] >= 0.0
        assert 0 <= r["never_correct"] <= r["segments"] == n_segments
        assert r["folds"] == 3 and r["complete"]
    assert results["earliest_evidence"]["mean_obs"] >= 0.0
    assert results["best"]["feature_set"] in ("S+D", "D")


def test_study_skips_d_at_zero_window_and_covers_every_fold(tiny_study):
    _, result = tiny_study
    cells = result.cells
    assert not any(c.feature_set == "D" and c.w_s == 0.0 for c in cells)
    for fs, w in (("S+D", 0.0), ("S+D", 2.0), ("D", 2.0)):
        for method in experiments.METHODS:
            tests = sorted(c.test for c in cells if (c.feature_set, c.w_s, c.method) == (fs, w, method))
            assert tests == [0, 1, 2]


def test_study_rejects_bad_arguments(tmp_path, tiny_truths):
    with pytest.raises(ConfigError, match="feature set"):
        run_study(tmp_path, truths=tiny_truths, feature_sets=("S+Q",), progress=False)
    with pytest.raises(ConfigError, match="at least 2 trials"):
        run_study(tmp_path, truths=tiny_truths[:1], progress=False)



def test_an_interrupted_study_reports_the_folds_it_ran(tiny_truths, tmp_path, monkeypatch):
    real = experiments._run_fold_star
    calls = []

    def stop_at_the_fifth(args):
        calls.append(args[0])
        if len(calls) == 5:
            raise KeyboardInterrupt
        return real(args)

    monkeypatch.setattr(experiments, "_run_fold_star", stop_at_the_fifth)
    with pytest.raises(KeyboardInterrupt):
        run_study(tmp_path, truths=tiny_truths, windows_s=(0, 2), feature_sets=("S+D", "D"), jobs=1,
                  progress=False, max_iter=40)
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["interrupted"] == {"fold_tasks_done": 4, "fold_tasks": 6}
    # The four tasks run are kept: one set has its three folds, the other one of them.
    by_set = {fs: sum(t.feature_set == fs for t in calls[:4]) for fs in ("S+D", "D")}
    assert sorted(by_set.values()) == [1, 3]
    for row in results["rows"]:
        assert row["folds"] == by_set[row["feature_set"]]
        assert row["complete"] == (by_set[row["feature_set"]] == 3)
    partial = min(by_set, key=by_set.get)
    assert results["best"]["feature_set"] != partial
    report = (tmp_path / "report.md").read_text()
    assert "**Interrupted**: stopped after 4 of 6 fold tasks" in report
    assert " (1 fold) |" in report


def test_a_set_the_interrupted_sweep_never_ran_reads_not_run():
    row = {"feature_set": "S+D", "w_s": 2.0, "method": "crf-online", "accuracy_mean": 0.9, "complete": True,
           "folds": 3}
    table = experiments._table([row], "crf-online", (0.0, 2.0), ("S+D", "D"), lambda r: f"{r['accuracy_mean']:.1f}")
    assert table.splitlines()[2:] == ["| S+D | n/a | 0.9 |", "| D | not run | not run |"]


def test_a_study_stopped_before_any_fold_writes_nothing(tiny_truths, tmp_path, monkeypatch):
    def stop(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(experiments, "_run_fold_star", stop)
    with pytest.raises(KeyboardInterrupt):
        run_study(tmp_path, truths=tiny_truths, windows_s=(2,), feature_sets=("S+D",), jobs=1, progress=False)
    assert not (tmp_path / "results.json").exists() and not (tmp_path / "report.md").exists()

# --- through perception -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rendered_scene(tmp_path_factory):
    from recordings.render import write_video
    from recordings.simulator import simulate_scene
    from recordings.truth import save_truth

    scene = tmp_path_factory.mktemp("scene")
    truth = simulate_scene(seed=4, goals=2, boxes_per_color=2, rate_hz=10.0)
    truth.video = write_video(truth, scene / "scene.avi", size=(320, 240), fps=10.0, progress=False)
    save_truth(truth, scene / "truth.json")
    return scene, truth


@pytest.fixture(scope="module")
def perceived(rendered_scene):
    from models.experiments import sequences_from_videos

    scene, truth = rendered_scene
    (video,) = sequences_from_videos([scene], PipelineConfig.defaults())
    return video, trial_features_from_truth(truth, PipelineConfig.defaults())


def test_rows_with_no_box_in_view_are_not_weighed(tiny_blocks):
    from models.crf import LinearChainCRF

    trial = tiny_blocks
    X = trial.matrix("S+D+E", 2.0)
    model = LinearChainCRF(l2=1.0, max_iter=30).fit([X], [trial.y])
    # A lead-in of rows from the trial's last goal (another label than its first), marked not observed.
    lead = 12
    padded = np.concatenate([X[-lead:], X])
    observed = np.arange(len(padded)) >= lead
    filt, prefix = online_labels(model, padded, observed)
    plain_filt, plain_prefix = online_labels(model, X)
    np.testing.assert_array_equal(filt[lead:], plain_filt)
    np.testing.assert_array_equal(prefix[lead:], plain_prefix)
    assert set(filt[:lead].tolist()) == {model.classes_[int(np.argmax(model.pi_))]}
    weighed, _ = online_labels(model, padded)
    assert not np.array_equal(weighed, filt)


def test_sequences_from_videos_match_the_position_level_features(perceived):
    video, position = perceived
    assert video.observed is not None and video.observed.all()  # the rendered scene opens on its boxes
    assert video.n_obs == position.n_obs
    np.testing.assert_array_equal(video.y, position.y)
    np.testing.assert_array_equal(video.segment_start_index, position.segment_start_index)
    assert video.matrix("S+D+I+P", 2.0).shape == position.matrix("S+D+I+P", 2.0).shape
    # Perception's box centres sit well within a box side (>= 0.1 arena radii) of the truth.
    err = np.abs(video.simple - position.simple)
    assert np.median(err) < 0.02


def test_study_reports_perception_beside_position_level(perceived, tiny_truths, tmp_path):
    video, _ = perceived
    result = run_study(
        tmp_path,
        truths=tiny_truths,
        windows_s=(2,),
        feature_sets=("S+D",),
        jobs=1,
        progress=False,
        max_iter=40,
        video_sequences=[video],
        plots=False,
    )
    scores = result.results["video"]
    assert scores["feature_set"] == "S+D" and scores["w_s"] == 2.0
    assert scores["perception"]["scenes"] == 1
    assert 0.0 <= scores["perception"]["accuracy_mean"] <= 1.0
    assert "Through perception" in (tmp_path / "report.md").read_text()



def test_study_runs_scene_folders_through_perception(rendered_scene, tiny_truths, tmp_path):
    scene, _ = rendered_scene
    result = run_study(tmp_path, truths=tiny_truths, windows_s=(2,), feature_sets=("S+D",), jobs=1,
                       progress=False, max_iter=40, video_dirs=[scene], plots=False)
    video = result.results["video"]
    # The folder's video through perception, beside the same scene's true positions.
    assert video["perception"]["scenes"] == 1 and video["position_same_scenes"]["scenes"] == 1
    assert video["perception"]["segments"] == video["position_same_scenes"]["segments"] == 2

def test_video_comparison_scores_the_same_scenes_both_ways(perceived, tiny_study):
    video, position = perceived
    _, study = tiny_study
    out = experiments.video_comparison(
        study.trials, [video], "S+D", 2.0, l2=1.0, max_iter=40, position_twins=[position]
    )
    for key in ("perception", "position_same_scenes"):
        assert out[key]["scenes"] == 1 and out[key]["segments"] == 2
        assert 0.0 <= out[key]["accuracy_mean"] <= 1.0


def test_the_printed_summary_gives_the_through_video_result_when_there_is_one():
    from models.experiments import _summary_line

    online = {"accuracy_mean": 0.9, "ttcc_mean_obs": 12.0, "never_correct": 0, "segments": 9}
    results = {"best": {"feature_set": "S+D+E", "w_s": 8.0, "crf-online": online}, "runtime_s": {"total": 3.0},
               "video": None}
    assert "through perception" not in _summary_line(results)
    video = {"scenes": 2, "accuracy_mean": 0.812, "ttcc_mean_obs": 20.5, "never_correct": 0, "segments": 6}
    results["video"] = {"feature_set": "S+D+E", "w_s": 8.0, "perception": video,
                        "position_same_scenes": {**video, "accuracy_mean": 0.825}}
    last = _summary_line(results).splitlines()[-1]
    assert last == ("evaluate: through perception (2 videos): on-line accuracy 0.812, TTCC 20.5 obs; "
                    "same scenes on true positions 0.825")


def test_every_feature_set_has_a_cost_for_scheduling_its_folds():
    from models.experiments import _task_cost, windows_for
    from models.features import FEATURE_SETS

    trial = _tagged_trial(0, 30, np.random.default_rng(0))
    widths = {name: len(trial.matrix(name, 2.0)[0]) for name in FEATURE_SETS}
    for name in FEATURE_SETS:
        task = FoldTask(test=0, feature_set=name, windows_s=(0.0, 2.0), l2=1.0, max_iter=5)
        # The matrix's width times the windows the set runs at.
        assert _task_cost(task, [trial]) == widths[name] * len(windows_for(name, task.windows_s)) > 0
