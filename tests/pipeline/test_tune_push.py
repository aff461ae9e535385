"""`boxintent tune-push`: the search through the real CLI, and its scoring and sampling as units.

CLI runs replay the session's `processed_short_scene` (one goal, 640x480 at 15 fps) against the
`short_scene` ground truth with small candidate budgets. Scoring is checked on hand-built pushes:
the hand-label matcher (end time within `PUSH_MATCH_S`, end position within
`HAND_LABEL_POS_TOL_R` arena radii) and the synthetic-truth matcher with the don't-care rule of
`tracking.evaluation` (true pushes shorter than `MIN_SCORED_PUSH_M` neither required nor penalised).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import PipelineConfig, load_config
from pipeline.errors import ConfigError, InputError
from pipeline.records import NS_PER_S, PushEvent
from pipeline.tune_push import (
    HAND_LABEL_POS_TOL_R,
    PUSH_MATCH_S,
    SEARCH_FACTOR,
    HandPush,
    TuneScene,
    detect,
    f1_of,
    load_scene,
    push_scores,
    read_hand_labels,
    sample_candidates,
    tunable_fields,
)
from recordings.truth import BoxSpec, SceneTruth, TruePush, load_truth
from tests.conftest import assert_user_error, run_cli, snapshot_files
from tests.log_rewrite import rewrite_log
from tracking.evaluation import MIN_SCORED_PUSH_M, match_pushes, track_to_box_map
from tracking.push_detection import PushParams

TRIALS = 12
CSV_HEAD = ["rank", "f1", "precision", "recall", "accuracy", "mean_ttcc_obs", "is_default"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _tune(log: Path, truth: Path, out: Path, *extra: str):
    return run_cli("tune-push", str(log), "--truth", str(truth), "--out", str(out), *extra)


def _csv(path: Path) -> list[dict[str, str]]:
    text = path.read_text()
    assert text.endswith("\n")
    return list(csv.DictReader(io.StringIO(text)))


def _table(stdout: str) -> tuple[list[str], list[list[str]]]:
    """(header names, rows of tokens) of the ranked table printed on stdout."""
    lines = stdout.strip().splitlines()
    start = next(i for i, line in enumerate(lines) if line.split()[:2] == ["rank", "F1"])
    rows = []
    for line in lines[start + 1 :]:
        tokens = line.split()
        if not tokens or not tokens[0].isdigit():
            break
        rows.append(tokens)
    return lines[start].split(), rows


def _searched(params: PushParams) -> dict[str, float]:
    return {name: getattr(params, name) for name in tunable_fields(params)}


def _params(row: dict[str, str]) -> dict[str, float]:
    return {name: float(row[name]) for name in tunable_fields(PushParams())}


def _default_row(rows: list[dict[str, str]]) -> dict[str, str]:
    defaults = [r for r in rows if r["is_default"] == "1"]
    assert len(defaults) == 1, defaults
    return defaults[0]


@pytest.fixture(scope="module")
def scene_files(short_scene, processed_short_scene) -> tuple[Path, Path]:
    return processed_short_scene / "run.mcap", short_scene / "truth.json"


@pytest.fixture(scope="module")
def tuned(scene_files, tmp_path_factory):
    """One search of TRIALS candidates over two workers, with its progress bar."""
    log, truth = scene_files
    out = tmp_path_factory.mktemp("tune") / "t"
    result = _tune(log, truth, out, "--trials", str(TRIALS), "--jobs", "2", "--seed", "0")
    assert result.returncode == 0, result.stderr
    return out, result


@pytest.fixture(scope="module")
def truth_scene(scene_files) -> TuneScene:
    scene, _ = load_scene(*scene_files)
    return scene


# --- the search through the CLI -------------------------------------------------------------------


def test_ranked_table_is_printed_best_first_with_the_defaults_tagged(tuned):
    out, result = tuned
    head, rows = _table(result.stdout)
    assert head[:6] == ["rank", "F1", "P", "R", "acc", "TTCC"]
    assert head[6:] == tunable_fields(PushParams())
    assert 1 <= len(rows) <= TRIALS
    assert [int(r[0]) for r in rows] == list(range(1, len(rows) + 1))
    f1 = [float(r[1]) for r in rows]
    assert f1 == sorted(f1, reverse=True)
    table_csv = _csv(out / "tune_push.csv")
    # The printed table is the head of the saved ranking.
    assert f1 == pytest.approx([float(r["f1"]) for r in table_csv[: len(rows)]], abs=6e-4)
    default_rank = int(_default_row(table_csv)["rank"])
    tagged = [int(r[0]) for r in rows if r[-1] == "(defaults)"]
    assert tagged == ([default_rank] if default_rank <= len(rows) else [])
    summary = result.stdout.strip().splitlines()[-1]
    assert summary.startswith("best push F1 ") and "push.toml" in summary
    best, default = (float(w) for w in summary.split() if w.replace(".", "").isdigit())
    assert best == f1[0] and best >= default
    assert default == pytest.approx(float(_default_row(table_csv)["f1"]), abs=6e-4)
    # The progress bar goes to stderr and reaches the full candidate count.
    assert "tune-push" in result.stderr and f"{TRIALS}/{TRIALS}" in result.stderr


def test_csv_ranks_every_candidate_and_the_best_is_no_worse_than_the_defaults(tuned):
    out, _ = tuned
    header = next(csv.reader(io.StringIO((out / "tune_push.csv").read_text())))
    assert header == CSV_HEAD + tunable_fields(PushParams())
    rows = _csv(out / "tune_push.csv")
    assert len(rows) == TRIALS
    assert [int(r["rank"]) for r in rows] == list(range(1, TRIALS + 1))
    f1 = [float(r["f1"]) for r in rows]
    assert f1 == sorted(f1, reverse=True)
    default = _default_row(rows)
    # The log was processed with the default configuration: candidate 0 is exactly that.
    assert _params(default) == pytest.approx(_searched(PushParams()))
    assert f1[0] >= float(default["f1"])
    for r in rows:
        p, rc, f = float(r["precision"]), float(r["recall"]), float(r["f1"])
        assert 0.0 <= min(p, rc, f) and max(p, rc, f) <= 1.0
        assert f == pytest.approx(2 * p * rc / (p + rc) if p + rc else 0.0, abs=2e-4)
        # Every candidate is a valid parameter set within the search span around the defaults.
        params = PushParams(**_params(r))
        for name in tunable_fields(params):
            ratio = getattr(params, name) / getattr(PushParams(), name)
            assert 1 / SEARCH_FACTOR * 0.995 <= ratio <= SEARCH_FACTOR * 1.005, (name, ratio)
    # Goal labels are in truth.json, so the defaults also get on-line accuracy and TTCC.
    assert 0.0 <= float(default["accuracy"]) <= 1.0
    assert float(rows[0]["mean_ttcc_obs"]) >= 0.0


def test_defaults_row_scores_the_process_runs_own_pushes(tuned, scene_files, processed_short_scene, truth_scene):
    """Replaying the logged tracks with the defaults reproduces the on-line detector's pushes,
    and the defaults' row is their push F1 by tracking.evaluation's rules."""
    out, _ = tuned
    rows = list(csv.DictReader(io.StringIO((processed_short_scene / "pushes.csv").read_text())))
    replayed = detect(PushParams(), truth_scene.tracks_by_frame)
    assert len(replayed) == len(rows) > 0
    for p, r in zip(sorted(replayed, key=lambda e: e.t_end_ns), rows, strict=True):
        assert p.track_id == int(r["track_id"])
        assert p.t_end_ns / NS_PER_S == pytest.approx(float(r["t_end_s"]), abs=1e-3)
        assert p.end_xy_m == pytest.approx((float(r["x_end_m"]), float(r["y_end_m"])), abs=1e-3)
    truth = load_truth(scene_files[1])
    online = [
        PushEvent(
            int(r["track_id"]),
            r["color"],
            round(float(r["t_start_s"]) * NS_PER_S),
            round(float(r["t_end_s"]) * NS_PER_S),
            (float(r["x_start_m"]), float(r["y_start_m"])),
            (float(r["x_end_m"]), float(r["y_end_m"])),
        )
        for r in rows
    ]
    mapping = track_to_box_map(truth, truth_scene.tracks_by_frame)
    side_m = float(np.mean([b.side_m for b in truth.boxes]))
    precision, recall, f1 = match_pushes(truth, online, mapping, side_m=side_m).scores()
    default = _default_row(_csv(out / "tune_push.csv"))
    assert float(default["f1"]) == pytest.approx(f1, abs=1e-4)
    assert float(default["precision"]) == pytest.approx(precision, abs=1e-4)
    assert float(default["recall"]) == pytest.approx(recall, abs=1e-4)


def test_push_toml_is_a_push_section_that_config_accepts_and_reproduces(tuned, scene_files, tmp_path):
    out, _ = tuned
    text = (out / "push.toml").read_text()
    assert "[push]" in text
    assert [line for line in text.splitlines() if line.startswith("[")] == ["[push]"]
    config = load_config(out / "push.toml")
    best = _csv(out / "tune_push.csv")[0]
    assert _searched(config.push) == pytest.approx(_params(best), rel=1e-5)
    assert config.push.rest_radius_px == PushParams().rest_radius_px  # a property of the view: not searched
    assert dataclasses.replace(config, push=PushParams()) == PipelineConfig.defaults()
    # Passed back with --config, the best section becomes the defaults' row and scores as it did.
    again = _tune(*scene_files, tmp_path / "again", "--config", str(out / "push.toml"), "--trials", "1", "--quiet")
    assert again.returncode == 0, again.stderr
    (row,) = _csv(tmp_path / "again" / "tune_push.csv")
    assert row["is_default"] == "1"
    assert _params(row) == pytest.approx(_params(best), rel=1e-5)
    assert float(row["f1"]) == float(best["f1"])


def test_png_is_a_real_image(tuned):
    import matplotlib.image

    out, _ = tuned
    data = (out / "tune_push.png").read_bytes()
    assert data[:8] == PNG_MAGIC
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert width >= 300 and height >= 300
    pixels = matplotlib.image.imread(out / "tune_push.png")
    # Points coloured by F1 and a colour bar: far more than a blank figure's few colours.
    colours = np.unique((pixels[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50


def test_same_seed_same_table_whatever_the_worker_count(tuned, scene_files, tmp_path):
    out, result = tuned
    again = _tune(*scene_files, tmp_path / "t", "--trials", str(TRIALS), "--jobs", "1", "--seed", "0")
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "t" / "tune_push.csv").read_bytes() == (out / "tune_push.csv").read_bytes()
    assert (tmp_path / "t" / "push.toml").read_bytes() == (out / "push.toml").read_bytes()
    assert again.stdout.replace(str(tmp_path / "t"), "OUT") == result.stdout.replace(str(out), "OUT")


def test_existing_results_are_refused_without_force(tuned, scene_files):
    out, _ = tuned
    before = snapshot_files(out)
    result = _tune(*scene_files, out, "--trials", "1", "--quiet")
    assert_user_error(result, "tune-push", "--force")
    assert snapshot_files(out) == before


# --- hand-labelled push ends ----------------------------------------------------------------------


def _write_labels(path: Path, pushes, *, positions: bool) -> Path:
    lines = ["t_end_s,x_end_m,y_end_m" if positions else "t_end_s"]
    lines += [f"{q.t_end_s},{q.end_xy_m[0]},{q.end_xy_m[1]}" if positions else f"{q.t_end_s}" for q in pushes]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("positions", [True, False], ids=["with-positions", "times-only"])
def test_labels_of_the_true_push_ends_score_the_defaults_as_truth_json(positions, scene_files, truth_scene, tmp_path):
    truth = truth_scene.truth
    ends = sorted(q.t_end_s for q in truth.pushes)
    # Why the two may differ in general: a label has no start, so every labelled push is required
    # (no don't-care for short ones), and no box, so without positions only time tells pushes apart.
    assert all(
        math.hypot(q.end_xy_m[0] - q.start_xy_m[0], q.end_xy_m[1] - q.start_xy_m[1]) >= MIN_SCORED_PUSH_M
        for q in truth.pushes
    ), "scene has short pushes: the two scorings differ by design"
    assert np.diff(ends).min() > 2 * PUSH_MATCH_S, "push ends too close for a time-only comparison"
    labels = _write_labels(tmp_path / "labels.csv", truth.pushes, positions=positions)
    hand_scene, _ = load_scene(scene_files[0], labels)
    assert hand_scene.truth is None and len(hand_scene.hand_pushes) == len(truth.pushes)
    pushes = detect(PushParams(), truth_scene.tracks_by_frame)
    assert push_scores(hand_scene, pushes) == push_scores(truth_scene, pushes)
    assert f1_of([hand_scene], PushParams()) == f1_of([truth_scene], PushParams())


def test_hand_labelled_csv_through_the_cli(tuned, scene_files, truth_scene, tmp_path):
    out, _ = tuned
    pushes = truth_scene.truth.pushes
    # The documented format, with empty position cells on some rows.
    lines = ["t_end_s,x_end_m,y_end_m"]
    lines += [
        f"{q.t_end_s},{q.end_xy_m[0]},{q.end_xy_m[1]}" if i % 2 else f"{q.t_end_s},," for i, q in enumerate(pushes)
    ]
    labels = tmp_path / "labels.csv"
    labels.write_text("\n".join(lines) + "\n")
    result = _tune(scene_files[0], labels, tmp_path / "h", "--trials", "3", "--jobs", "1", "--quiet")
    assert result.returncode == 0, result.stderr
    rows = _csv(tmp_path / "h" / "tune_push.csv")
    assert len(rows) == 3
    default = _default_row(rows)
    assert float(default["f1"]) == float(_default_row(_csv(out / "tune_push.csv"))["f1"])
    # No goal labels in a push CSV: the downstream columns are left empty (nan).
    assert all(math.isnan(float(r["accuracy"])) for r in rows)


def test_read_hand_labels_format(tmp_path):
    path = tmp_path / "l.csv"
    # A spreadsheet export: byte-order mark, CRLF line ends, empty position cells, a blank line.
    path.write_bytes(b"\xef\xbb\xbft_end_s,x_end_m,y_end_m\r\n12.5,0.81,-0.40\r\n19.0,,\r\n\r\n21,1e-1,0\r\n")
    assert read_hand_labels(path, arena_radius_m=1.5) == [
        HandPush(12.5, (0.81, -0.40)),
        HandPush(19.0, None),
        HandPush(21.0, (0.1, 0.0)),
    ]
    path.write_text("t_end_s\n3.25\n")
    assert read_hand_labels(path, arena_radius_m=1.5) == [HandPush(3.25, None)]
    # Typed by hand, with a space after each comma.
    path.write_text("t_end_s, x_end_m, y_end_m \n12.5, 0.81, -0.40\n19.0, , \n")
    assert read_hand_labels(path, arena_radius_m=1.5) == [HandPush(12.5, (0.81, -0.40)), HandPush(19.0, None)]
    path.write_text("note,t_end_s\nstart of goal 2,7\n")
    assert read_hand_labels(path, arena_radius_m=1.5) == [HandPush(7.0, None)]
    # A centre read by hand a little past the wall (1.6 m in a 1.5 m arena) is within the slack.
    path.write_text("t_end_s,x_end_m,y_end_m\n3.0,0,-1.6\n")
    assert read_hand_labels(path, arena_radius_m=1.5) == [HandPush(3.0, (0.0, -1.6))]


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("time,x\n1.0,2\n", ["header", "t_end_s"]),
        ("", ["header", "t_end_s"]),
        ("t_end_s,x_end_m,y_end_m\n4.0,0,0\n4.2,abc,1\n", ["line 3", "numbers"]),
        ("t_end_s\n\n", None),  # a header and nothing else: no pushes, not an error
        ("t_end_s\nnan\n", ["line 2", "finite"]),
        ("t_end_s,note\n,\n", ["line 2", "numbers"]),
        ("t_end_s,x_end_m,y_end_m\n4.2,1.0,\n", ["line 2", "x_end_m", "y_end_m"]),
        ("t_end_s\n3.0\n-1.5\n", ["line 3", ">= 0"]),
        ("t_end_s,x_end,y_end\n3.0,0.1,0.2\n", ["x_end, y_end", "x_end_m and y_end_m"]),
        # A note with an unquoted comma shifts nothing here, but says the row is not what the header says.
        ("t_end_s,x_end_m,y_end_m,note\n3.0,0.1,0.2,left, then right\n", ["line 2", "5 fields", "header has 4"]),
        ("t_end_s,x_end_m,y_end_m\n3.0,0.1,0.2\n\n4.0,0.5,0.5,7\n", ["line 4", "4 fields"]),
        # 99 m in a 1.5 m arena: a unit or typing slip, which would match no push and lower every F1 alike.
        ("t_end_s,x_end_m,y_end_m\n3.0,99,0.2\n", ["line 2", "(99, 0.2)", "radius 1.5 m"]),
        ("t_end_s,x_end_m,y_end_m\n3.0,0,-1.7\n", ["line 2", "radius 1.5 m"]),
    ],
    ids=["no-header", "empty-file", "non-numeric", "header-only", "nan", "empty-time", "half-position", "negative",
         "misspelt-position", "extra-field", "extra-field-after-blank-line", "far-outside-arena", "beyond-slack"],
)
def test_malformed_hand_labels(text, words, tmp_path):
    path = tmp_path / "labels.csv"
    path.write_text(text)
    if words is None:
        assert read_hand_labels(path, arena_radius_m=1.5) == []
        return
    with pytest.raises(InputError) as err:
        read_hand_labels(path, arena_radius_m=1.5)
    message = str(err.value)
    assert "\n" not in message and str(path) in message
    for word in words:
        assert word in message


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("time\n1.0\n", ["labels.csv", "t_end_s"]),
        ("t_end_s,x_end_m,y_end_m\n4.2,abc,1\n", ["labels.csv", "line 2"]),
        # The radius checked against is the one the log records.
        ("t_end_s,x_end_m,y_end_m\n4.2,99,1\n", ["labels.csv", "line 2", "radius 1.5 m"]),
        # The only scene has no labelled push: every parameter set would score F1 0.
        ("t_end_s\n", ["no truth file holds a push"]),
    ],
    ids=["no-header", "non-numeric", "outside-the-arena", "no-push-anywhere"],
)
def test_malformed_hand_labels_through_the_cli(text, words, scene_files, tmp_path):
    labels = tmp_path / "labels.csv"
    labels.write_text(text)
    out = tmp_path / "o"
    result = _tune(scene_files[0], labels, out, "--trials", "2", "--quiet")
    assert_user_error(result, "tune-push", *words)
    assert snapshot_files(out) == {}


# --- hand-label matching (unit) -------------------------------------------------------------------


def _push(t_end_s: float, end_xy_m=(0.0, 0.0), track_id: int = 1) -> PushEvent:
    t_start_ns, t_end_ns = round((t_end_s - 2.0) * NS_PER_S), round(t_end_s * NS_PER_S)
    return PushEvent(track_id, "red", t_start_ns, t_end_ns, (0.0, 0.0), end_xy_m)


def _hand_scene(labels: list[HandPush], radius_m: float = 1.5) -> TuneScene:
    return TuneScene("hand", [], None, labels, {}, radius_m)


TOL = HAND_LABEL_POS_TOL_R * 1.5  # metres, in a 1.5 m arena
HAND_CASES = [
    # (labels, detected pushes, arena radius m, expected (tp, detected, true))
    ([HandPush(10.0, None)], [_push(10.0 + 0.9 * PUSH_MATCH_S)], 1.5, (1, 1, 1)),
    ([HandPush(10.0, None)], [_push(10.0 - 1.1 * PUSH_MATCH_S)], 1.5, (0, 1, 1)),
    ([HandPush(10.0, (1.0, 0.0))], [_push(10.0, (1.0 + 0.9 * TOL, 0.0))], 1.5, (1, 1, 1)),
    ([HandPush(10.0, (1.0, 0.0))], [_push(10.0, (1.0, 1.1 * TOL))], 1.5, (0, 1, 1)),
    # The position tolerance is a fraction of the arena radius: the same offset fits a larger arena.
    ([HandPush(10.0, (1.0, 0.0))], [_push(10.0, (1.0, 1.1 * TOL))], 3.0, (1, 1, 1)),
    # One-to-one: a second detection near the same label is a false positive.
    ([HandPush(10.0, None)], [_push(9.8), _push(10.1, track_id=2)], 1.5, (1, 2, 1)),
    # Each detection takes the nearest free label in time.
    ([HandPush(10.0, None), HandPush(11.0, None)], [_push(10.2), _push(10.9, track_id=2)], 1.5, (2, 2, 2)),
    ([HandPush(10.0, None), HandPush(30.0, None)], [], 1.5, (0, 0, 2)),
    ([], [_push(4.0)], 1.5, (0, 1, 0)),
]


@pytest.mark.parametrize(("labels", "pushes", "radius_m", "expected"), HAND_CASES)
def test_hand_label_matching(labels, pushes, radius_m, expected):
    assert push_scores(_hand_scene(labels, radius_m), pushes) == expected
    assert push_scores(_hand_scene(labels, radius_m), pushes[::-1]) == expected


def test_f1_pools_scenes_and_nothing_to_find_is_perfect():
    empty = _hand_scene([])
    assert f1_of([empty], PushParams()) == (1.0, 1.0, 1.0)
    # A scene with a labelled push but no tracks: nothing detected, recall 0.
    f1, precision, recall = f1_of([empty, _hand_scene([HandPush(3.0, None)])], PushParams())
    assert (f1, precision, recall) == (0.0, 0.0, 0.0)


# --- synthetic-truth matching with the don't-care rule (unit) -------------------------------------

SIDE_M = 0.12
LONG = TruePush(0, 1.0, 3.0, (0.0, 0.0), (0.5, 0.0))
SHORT = TruePush(1, 4.0, 5.0, (0.5, 0.5), (0.5 + 0.5 * MIN_SCORED_PUSH_M, 0.5))
JUST_SCORED = TruePush(2, 7.0, 8.0, (-0.5, 0.0), (-0.5 + 1.1 * MIN_SCORED_PUSH_M, 0.0))
TRACK_OF_BOX = {10: 0, 11: 1, 12: 2}


def _truth(pushes: list[TruePush]) -> SceneTruth:
    boxes = [BoxSpec(i, "red", SIDE_M) for i in range(3)]
    one = np.zeros(1)
    return SceneTruth(
        seed=0,
        rate_hz=10.0,
        arena_radius_m=1.5,
        wall_thickness_m=0.05,
        boxes=boxes,
        t_s=one,
        box_xy_m=np.zeros((1, 3, 2)),
        box_angle_rad=np.zeros((1, 3)),
        person_xy_m=np.zeros((1, 2)),
        person_heading_rad=one,
        person_target_box=np.full(1, -1),
        pushing=np.zeros(1, bool),
        goal_index=np.zeros(1, int),
        goal_segments=[],
        pushes=pushes,
    )


def _found(q: TruePush, track_id: int, dt_s: float = 0.3) -> PushEvent:
    return PushEvent(
        track_id, "red", round(q.t_start_s * NS_PER_S), round((q.t_end_s + dt_s) * NS_PER_S), q.start_xy_m, q.end_xy_m
    )


DONT_CARE_CASES = {
    "long-and-short-found": ([LONG, SHORT], [_found(LONG, 10), _found(SHORT, 11)], (1, 1, 1)),
    "short-missed-is-not-required": ([LONG, SHORT], [_found(LONG, 10)], (1, 1, 1)),
    "short-found-is-not-a-false-positive": ([LONG, SHORT], [_found(SHORT, 11)], (0, 0, 1)),
    "nothing-found": ([LONG, SHORT], [], (0, 0, 1)),
    "spurious-push-counts": ([LONG, SHORT], [_found(LONG, 10), _found(LONG, 10, dt_s=5.0)], (1, 2, 1)),
    "wrong-box-is-no-match": ([LONG], [_found(LONG, 11)], (0, 1, 1)),
    "late-end-is-no-match": ([LONG], [_found(LONG, 10, dt_s=1.1 * PUSH_MATCH_S)], (0, 1, 1)),
    "just-above-the-floor-is-scored": ([SHORT, JUST_SCORED], [], (0, 0, 1)),
    "just-above-the-floor-found": ([SHORT, JUST_SCORED], [_found(JUST_SCORED, 12)], (1, 1, 1)),
}


@pytest.mark.parametrize(("true_pushes", "found", "expected"), DONT_CARE_CASES.values(), ids=DONT_CARE_CASES.keys())
def test_push_scores_short_true_pushes_are_dont_care(true_pushes, found, expected):
    scene = TuneScene("synthetic", [], _truth(true_pushes), None, TRACK_OF_BOX, 1.5)
    assert push_scores(scene, found) == expected
    m = match_pushes(scene.truth, found, TRACK_OF_BOX, side_m=SIDE_M)
    assert (m.matched, m.detected, m.true) == expected
    assert m.short_true == sum(q is SHORT for q in true_pushes)


# --- candidate sampling (unit) --------------------------------------------------------------------


def test_tunable_fields_are_the_positive_float_thresholds():
    names = tunable_fields(PushParams())
    assert names and set(names) <= {f.name for f in dataclasses.fields(PushParams)}
    assert all(isinstance(getattr(PushParams(), n), float) and getattr(PushParams(), n) > 0 for n in names)
    assert "rest_radius_px" not in names  # the view's pixel floor, not a pushing habit
    assert "min_round_trip_m" not in names  # beyond a partial view's centroid shift, not a habit


@pytest.mark.parametrize("seed", [0, 7])
def test_sample_candidates(seed):
    default = PushParams()
    a = sample_candidates(default, 40, np.random.default_rng(seed))
    assert a == sample_candidates(default, 40, np.random.default_rng(seed))
    assert a[0] is default and len(a) == 40
    assert len({dataclasses.astuple(c) for c in a}) == 40
    other = sample_candidates(default, 40, np.random.default_rng(seed + 1))
    assert other[0] is default and other[1:] != a[1:]
    for c in a[1:]:
        for name in tunable_fields(default):
            ratio = getattr(c, name) / getattr(default, name)
            assert 1 / SEARCH_FACTOR * 0.995 <= ratio <= SEARCH_FACTOR * 1.005, (name, ratio)
            assert float(f"{getattr(c, name):.3g}") == getattr(c, name)
    # Draws cover the span rather than clustering at the defaults.
    ratios = np.log([c.move_dist_m / default.move_dist_m for c in a[1:]]) / np.log(SEARCH_FACTOR)
    assert ratios.min() < -0.3 and ratios.max() > 0.3
    assert sample_candidates(default, 1, np.random.default_rng(seed)) == [default]


def test_sample_candidates_only_returns_valid_parameter_sets():
    # Search around a point where many draws are invalid (rest radius drawn above move distance).
    tight = PushParams(move_dist_m=0.03, rest_radius_m=0.029)
    out = sample_candidates(tight, 30, np.random.default_rng(1))
    assert len(out) > 1
    for c in out:
        try:
            PushParams(**dataclasses.asdict(c))
        except ConfigError as exc:  # pragma: no cover - the assertion below reports it
            pytest.fail(f"invalid candidate {c}: {exc}")


# --- input errors through the CLI -----------------------------------------------------------------


def _no_tracks(body: dict) -> None:
    body["tracks"] = []


def test_one_truth_per_log(scene_files, tmp_path):
    log, truth = scene_files
    out = tmp_path / "o"
    result = run_cli("tune-push", str(log), str(log), "--truth", str(truth), "--out", str(out), "--quiet")
    assert_user_error(result, "tune-push", "2 logs", "1 --truth")
    assert not out.exists()
    result = run_cli("tune-push", str(log), "--truth", str(truth), str(truth), "--out", str(out), "--quiet")
    assert_user_error(result, "tune-push", "1 logs", "2 --truth")


@pytest.mark.parametrize(
    ("which", "words"),
    [
        ("missing-log", ["nope.mcap"]),
        ("missing-truth-json", ["nope.json", "not found"]),
        ("missing-truth-csv", ["nope.csv"]),
        ("truth-as-log", ["truth.json", "not an MCAP"]),
        ("log-as-truth", ["run.mcap", "not a text CSV"]),
        ("no-tracks-channel", ["notracks.mcap", "/tracks"]),
        ("no-tracks", ["empty.mcap", "no tracks"]),
    ],
)
def test_bad_inputs_are_one_line_errors(which, words, scene_files, tmp_path):
    log, truth = scene_files
    if which == "missing-log":
        log = tmp_path / "nope.mcap"
    elif which == "missing-truth-json":
        truth = tmp_path / "nope.json"
    elif which == "missing-truth-csv":
        truth = tmp_path / "nope.csv"
    elif which == "truth-as-log":
        log = truth
    elif which == "log-as-truth":
        truth = log
    elif which == "no-tracks-channel":
        log = rewrite_log(log, tmp_path / "notracks.mcap", drop={"/tracks"})
    else:
        log = rewrite_log(log, tmp_path / "empty.mcap", edit={"/tracks": _no_tracks})
    out = tmp_path / "o"
    result = _tune(log, truth, out, "--trials", "2", "--jobs", "1", "--quiet")
    assert_user_error(result, "tune-push", *words)
    assert not out.exists()  # not even an empty folder


@pytest.mark.parametrize(
    ("folder", "words"),
    [("holds_results", ["already holds results", "--force"]), ("parent_is_a_file", ["a_file is a file, not a folder"])],
)
def test_the_output_folder_is_checked_before_any_log_is_read(folder, words, scene_files, tmp_path, monkeypatch, capsys):
    import pipeline.tune_push
    from pipeline import cli

    if folder == "holds_results":
        out = tmp_path / "o"
        out.mkdir()
        (out / "push.toml").write_text("an earlier search\n")
    else:
        (tmp_path / "a_file").write_text("")
        out = tmp_path / "a_file" / "o"  # root ignores permission bits; a file as the parent stops it too

    def read_log_first(*args, **kwargs):
        raise AssertionError("a log was read before the output folder was checked")

    monkeypatch.setattr(pipeline.tune_push, "load_scene", read_log_first)
    log, truth = scene_files
    code = cli.main(["tune-push", str(log), "--truth", str(truth), "--out", str(out), "--quiet"])
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and line.startswith("boxintent tune-push: error: "), line
    assert all(w in line for w in words), line


def test_trials_must_be_positive(scene_files, tmp_path):
    result = _tune(*scene_files, tmp_path / "o", "--trials", "0", "--quiet")
    assert_user_error(result, "tune-push", "--trials")


@pytest.mark.parametrize("default_at", [2, 14])
def test_the_table_always_shows_the_defaults_row(default_at):
    from pipeline.tune_push import Candidate, _format_table

    base = PushParams()
    ranked = [Candidate(dataclasses.replace(base, min_rest_s=1.0 + 0.1 * i), 1.0 - 0.01 * i, 1.0, 1.0)
              for i in range(20)]
    ranked[default_at - 1] = default = Candidate(base, ranked[default_at - 1].f1, 1.0, 1.0)
    lines = _format_table(ranked, default, shown=10).splitlines()[1:]
    ranks = [line.split()[0] for line in lines]
    tagged = [line.split()[0] for line in lines if line.endswith("(defaults)")]
    assert tagged == [str(default_at)]
    if default_at <= 10:
        assert ranks == [str(i) for i in range(1, 11)]
    else:  # the top ten, a gap, then the defaults at their own rank
        assert ranks == [str(i) for i in range(1, 11)] + ["...", str(default_at)]


def test_ctrl_c_keeps_the_sets_scored_so_far(scene_files, tmp_path, monkeypatch, capsys):
    import pipeline.tune_push as tp

    real, calls = tp.f1_of, []

    def stopped_at_the_fourth(scenes, params):
        calls.append(params)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(scenes, params)

    monkeypatch.setattr(tp, "f1_of", stopped_at_the_fourth)
    out = tmp_path / "tune"
    with pytest.raises(KeyboardInterrupt):
        tp.tune_push([scene_files[0]], truth_paths=[scene_files[1]], config=None, out_dir=out,
                     trials=10, jobs=1, progress=False)
    rows = _csv(out / "tune_push.csv")
    assert len(rows) == 3  # the defaults and the two sets after them, ranked
    assert (out / "push.toml").exists()
    assert "stopped after 3 of 10" in capsys.readouterr().err


def test_search_starts_from_the_logged_configuration(scene_files, tmp_path):
    # Without --config the search is centred on the push section the run was made with.
    cfg = tmp_path / "slow.toml"
    cfg.write_text("[push]\nmin_rest_s = 3.5\n")
    run = tmp_path / "run"
    result = run_cli("replay", str(scene_files[0]), "--from", "tracks", "--config", str(cfg), "--out", str(run))
    assert result.returncode == 0, result.stderr
    out = tmp_path / "tune"
    result = _tune(run / "run.mcap", scene_files[1], out, "--trials", "1", "--quiet")
    assert result.returncode == 0, result.stderr
    assert load_config(out / "push.toml").push.min_rest_s == 3.5
    # Those are not the defaults, and the table and summary do not call them so.
    assert "(starting settings)" in result.stdout and " vs starting settings " in result.stdout
    assert "defaults" not in result.stdout


def test_the_config_read_is_never_overwritten_by_the_push_toml_written(tuned, scene_files, tmp_path):
    # The README's loop: pass push.toml back with --config; into the same folder it would be rewritten.
    out, _ = tuned
    again = tmp_path / "again"
    again.mkdir()
    config = again / "push.toml"
    config.write_bytes((out / "push.toml").read_bytes())
    before = snapshot_files(again)
    result = _tune(*scene_files, again, "--config", str(config), "--trials", "1", "--quiet", "--force")
    assert_user_error(result, "tune-push", "push.toml", "overwrite the input")
    assert snapshot_files(again) == before


def test_pushes_after_the_logs_end_are_warned_about(scene_files, tmp_path):
    log, _ = scene_files
    labels = tmp_path / "late.csv"
    labels.write_text("t_end_s\n3.0\n9999\n")
    with pytest.warns(UserWarning, match="1 of 2 pushes end after the log's last frame"):
        load_scene(log, labels)


# --- a truth of another video ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def other_videos_truth(tmp_path_factory) -> Path:
    """Ground truth of a 12 fps, 426x240 scene: not the video of `processed_short_scene` (15 fps, 640x480)."""
    from recordings.synth import synth_scene

    out = tmp_path_factory.mktemp("other_truth")
    synth_scene(out, seed=4, goals=1, size=(426, 240), fps=12.0, boxes_per_color="2", video=False, progress=False)
    return out / "truth.json"


def _another_videos_warnings(caught) -> list[str]:
    return [str(w.message) for w in caught if "looks like another video's truth" in str(w.message)]


def test_a_truth_of_another_video_is_warned_about_as_process_does(scene_files, other_videos_truth):
    log, own_truth = scene_files
    with pytest.warns(UserWarning) as caught:
        load_scene(log, other_videos_truth)
    [message] = _another_videos_warnings(caught)
    assert "12 Hz" in message and "the video: 15 fps" in message and "640x480" in message
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_scene(log, own_truth)
    assert not _another_videos_warnings(caught)


def test_without_its_video_the_logged_rate_is_compared(scene_files, other_videos_truth, tmp_path):
    log, own_truth = scene_files

    def video_moved(body: dict) -> None:
        body["config"]["run"]["video"] = str(tmp_path / "moved.mp4")

    moved = rewrite_log(log, tmp_path / "moved.mcap", edit={"/config": video_moved})
    with pytest.warns(UserWarning) as caught:
        load_scene(moved, other_videos_truth)
    [message] = _another_videos_warnings(caught)
    assert "12 Hz" in message and "the video: 15 fps" in message


def test_ctrl_c_while_scoring_downstream_keeps_every_sets_push_f1(scene_files, tmp_path, monkeypatch, capsys):
    import pipeline.tune_push as tp

    real, calls = tp.downstream_scores, []

    def stopped_at_the_second(scenes, config, model):
        calls.append(config.push)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(scenes, config, model)

    monkeypatch.setattr(tp, "downstream_scores", stopped_at_the_second)
    out = tmp_path / "tune"
    with pytest.raises(KeyboardInterrupt):
        tp.tune_push([scene_files[0]], truth_paths=[scene_files[1]], config=None, out_dir=out,
                     trials=6, top_k=3, jobs=1, progress=False)
    rows = _csv(out / "tune_push.csv")
    assert len(rows) == 6  # every set scored for push F1 is ranked
    # The defaults were scored downstream first; the set stopped at has no downstream score.
    defaults = [r for r in rows if r["is_default"] == "1"]
    assert defaults and defaults[0]["accuracy"] != "nan"
    assert sum(r["accuracy"] != "nan" for r in rows) == 1
    assert (out / "push.toml").exists()
    assert "stopped while scoring the leading sets downstream (1 of 3 done)" in capsys.readouterr().err


def test_ctrl_c_while_writing_lets_the_files_finish(scene_files, tmp_path, monkeypatch, capsys):
    import os
    import signal

    import pipeline.tune_push as tp

    real = tp._plot

    def interrupted_plot(path, ranked, names):
        os.kill(os.getpid(), signal.SIGINT)  # as a Ctrl-C while the plot is drawn
        real(path, ranked, names)

    monkeypatch.setattr(tp, "_plot", interrupted_plot)
    out = tmp_path / "tune"
    with pytest.raises(KeyboardInterrupt):
        tp.tune_push([scene_files[0]], truth_paths=[scene_files[1]], config=None, out_dir=out,
                     trials=3, jobs=1, progress=False)
    assert (out / "tune_push.png").stat().st_size > 0
    assert len(_csv(out / "tune_push.csv")) == 3 and (out / "push.toml").exists()
    assert "interrupted while writing its files; they were finished first" in capsys.readouterr().err
