"""Ground-truth JSON format: round trip and rejection of foreign or corrupted files."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from pipeline.errors import InputError
from recordings.simulator import simulate_scene
from recordings.truth import DECIMALS, VideoInfo, load_truth, save_truth


@pytest.fixture(scope="module")
def truth():
    t = simulate_scene(seed=21, goals=2, rate_hz=10.0, boxes_per_color=(2, 3, 2))
    t.video = VideoInfo("scene.mp4", 640, 480, 10.0, (320.0, 240.0, 200.0))
    return t


def test_round_trip_keeps_every_field(truth, tmp_path):
    path = tmp_path / "truth.json"
    save_truth(truth, path)
    back = load_truth(path)
    tol = 0.6 * 10.0**-DECIMALS
    for name in ("t_s", "box_xy_m", "box_angle_rad", "person_xy_m", "person_heading_rad"):
        np.testing.assert_allclose(getattr(back, name), getattr(truth, name), atol=tol, err_msg=name)
    for name in ("person_target_box", "pushing", "goal_index"):
        np.testing.assert_array_equal(getattr(back, name), getattr(truth, name), err_msg=name)
    assert back.boxes == [type(b)(b.id, b.color, round(b.side_m, DECIMALS)) for b in truth.boxes]
    assert [g.label for g in back.goal_segments] == [g.label for g in truth.goal_segments]
    assert len(back.pushes) == len(truth.pushes)
    assert back.video == truth.video
    assert (back.seed, back.rate_hz, back.arena_radius_m) == (truth.seed, truth.rate_hz, truth.arena_radius_m)
    # Saving what was loaded gives the same bytes.
    save_truth(back, tmp_path / "again.json")
    assert (tmp_path / "again.json").read_bytes() == path.read_bytes()


def test_every_field_is_filled(truth):
    assert truth.n_frames > 10
    assert (truth.person_target_box >= 0).any() and (truth.person_target_box == -1).any()
    assert truth.pushing.any() and not truth.pushing.all()
    assert len(truth.pushes) >= 1 and len(truth.goal_segments) == 2


def _doc(truth, tmp_path) -> dict:
    save_truth(truth, tmp_path / "t.json")
    return json.loads((tmp_path / "t.json").read_text())


@pytest.mark.parametrize(
    "corrupt",
    [
        lambda d: d.update(format="something-else"),
        lambda d: d.update(version=99),
        lambda d: d.pop("box_xy_m"),
        lambda d: d.update(box_xy_m=d["box_xy_m"][:-1]),
        lambda d: d["boxes"][0].update(color="purple"),
        lambda d: d["goal_segments"][0].update(label="to-moon"),
        lambda d: d.update(goal_index=[7] * len(d["goal_index"])),
    ],
)
def test_malformed_documents_raise_input_error(truth, tmp_path, corrupt):
    doc = _doc(truth, tmp_path)
    corrupt(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError):
        load_truth(path)


@pytest.mark.parametrize(
    ("corrupt", "where"),
    [
        (lambda d: d["goal_segments"][1].pop("t_start_s"), "goal_segments[1] has no 't_start_s'"),
        (lambda d: d["boxes"][2].pop("side_m"), "boxes[2] has no 'side_m'"),
        (lambda d: d["pushes"][0].update(end_xy_m=None), "pushes[0]: "),
        (lambda d: d["video"].pop("fps"), "video has no 'fps'"),
        (lambda d: d.pop("seed"), "no 'seed' at the top level"),
        (lambda d: d.update(rate_hz="fast"), "rate_hz: "),
        (lambda d: d.update(seed=float("inf")), "seed: "),  # 1e999 in the file
        (lambda d: d["t_s"].__setitem__(0, "zzz"), "t_s: "),
        (lambda d: d["box_xy_m"].pop(), "box_xy_m: "),
        (lambda d: d["boxes"].__setitem__(0, "red"), "boxes[0] is not an object"),
        (lambda d: d.update(pushes={"a": 1}), "pushes is not a list"),
    ],
    ids=["segment-key", "box-key", "push-type", "video-key", "top-level-key", "top-level-type", "overflow",
         "array-item", "array-length", "item-not-object", "not-a-list"],
)
def test_a_missing_or_mistyped_field_is_named_by_its_place_in_the_document(truth, tmp_path, corrupt, where):
    # "KeyError: 't_start_s'" alone leaves the user searching every goal segment and push for it.
    doc = _doc(truth, tmp_path)
    corrupt(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"malformed ground truth: " + re.escape(where)):
        load_truth(path)


def test_non_json_truncated_and_missing_files_raise_input_error(truth, tmp_path):
    good = tmp_path / "good.json"
    save_truth(truth, good)
    truncated = tmp_path / "truncated.json"
    truncated.write_text(good.read_text()[: len(good.read_text()) // 2])
    binary = tmp_path / "binary.json"
    binary.write_bytes(bytes(range(256)))
    foreign = tmp_path / "foreign.json"
    foreign.write_text(json.dumps([1, 2, 3]))
    for path in (truncated, binary, foreign, tmp_path / "missing.json"):
        with pytest.raises(InputError):
            load_truth(path)
