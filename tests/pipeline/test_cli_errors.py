"""Users' mistakes through the real CLI: one-line errors, exit code 2, nothing already written destroyed.

Every test drives `boxintent` in a subprocess. Clips are rendered once per session at 320x240
and 10 fps from a simulated scene (a few seconds each), so the whole file stays short.

Unwritable outputs while running as root: permission bits do not stop root, so the tests use
failures root gets too: an `--out` whose parent is a regular file (ENOTDIR), an `--out` that is
a regular file, a result name that is a directory (EISDIR), and a result file symlinked to
`/dev/full`, where every write fails with ENOSPC (a disk that fills up mid-run).
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from tests.conftest import assert_user_error, run_cli, snapshot_files
from tests.log_rewrite import rewrite_log

FPS = 10.0
SIZE = (320, 240)
CLIP_FRAMES = 80
BOX_YELLOW_BGR = (0, 210, 230)


def _render_clip(path: Path, *, frames: int, boxes: str = "drawn", arena: bool = True) -> Path:
    """An MJPG AVI of a simulated scene. boxes: "drawn" | "hidden" | "yellow" (unconfigured colour)."""
    from recordings.render import SceneRenderer
    from recordings.simulator import simulate_scene

    truth = simulate_scene(seed=5, goals=1, rate_hz=FPS, boxes_per_color=(2, 2, 2), arena_radius_m=1.5)
    xy = truth.box_xy_m.copy()
    if boxes != "drawn":
        truth.box_xy_m[:] = np.nan  # the renderer skips boxes without a position
    renderer = SceneRenderer(truth, size=SIZE, seed=5)
    cal = renderer.calibration
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, SIZE)
    assert writer.isOpened()
    for k in range(frames):
        image = renderer.render(k) if arena else np.full((SIZE[1], SIZE[0], 3), 120, np.uint8)
        if boxes == "yellow":
            for i, box in enumerate(truth.boxes):
                cx, cy = cal.world_to_px(xy[k, i][None])[0]
                half = box.side_m / cal.m_per_px / 2
                cv2.rectangle(image, (int(cx - half), int(cy - half)), (int(cx + half), int(cy + half)),
                              BOX_YELLOW_BGR, -1)
        writer.write(image)
    writer.release()
    return path


@pytest.fixture(scope="session")
def clips(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("clips")
    return {
        "scene": _render_clip(d / "scene.avi", frames=CLIP_FRAMES),
        "no_boxes": _render_clip(d / "no_boxes.avi", frames=40, boxes="hidden"),
        "yellow": _render_clip(d / "yellow.avi", frames=40, boxes="yellow"),
        "no_arena": _render_clip(d / "no_arena.avi", frames=30, arena=False),
    }


@pytest.fixture(scope="session")
def clip_run(clips, tmp_path_factory) -> Path:
    """`process` outputs of the scene clip (a small, real run.mcap)."""
    out = tmp_path_factory.mktemp("clip_run") / "run"
    result = run_cli("process", str(clips["scene"]), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture
def earlier_results(tmp_path) -> Path:
    """An output folder holding an earlier run's results and a file of the user's."""
    out = tmp_path / "out"
    out.mkdir()
    for name in ("tracks.csv", "pushes.csv", "timeline.csv", "run.mcap"):
        (out / name).write_text(f"earlier {name}\n")
    (out / "notes.txt").write_text("the user's own file\n")
    return out


def _csv_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    text = path.read_text()
    assert text.endswith("\n")
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], rows[1:]


def _check_outputs_valid(out: Path) -> None:
    """The CSVs parse with their headers; every timeline row is a distribution with its argmax label."""
    for name, first in (("tracks.csv", "frame"), ("pushes.csv", "track_id"), ("timeline.csv", "t_s")):
        header, rows = _csv_rows(out / name)
        assert header[0] == first
        assert all(len(r) == len(header) for r in rows)
    _, rows = _csv_rows(out / "timeline.csv")
    assert rows, "no timeline rows"
    for t_s, label, *p in rows:
        probs = np.array([float(v) for v in p])
        assert np.isfinite(float(t_s)) and np.all(np.isfinite(probs))
        assert abs(probs.sum() - 1.0) < 1e-4
        assert label == ("to-line", "to-wall", "to-groups")[int(np.argmax(probs))]


# --- the video argument -------------------------------------------------------------------------


def _truncated_mp4(p: Path, scene: Path) -> None:
    # OpenCV writes the mp4 index (moov) at the end: a file cut mid-way has no decodable frame.
    from recordings.render import write_video
    from recordings.simulator import simulate_scene

    truth = simulate_scene(seed=1, goals=1, rate_hz=FPS, boxes_per_color=2)
    truth.t_s = truth.t_s[:20]
    full = p.with_name("full.mp4")
    write_video(truth, full, size=SIZE, fps=FPS, progress=False)
    data = full.read_bytes()
    p.write_bytes(data[: len(data) // 2])


BAD_VIDEOS = {
    "missing": (lambda p, scene: None, ["no such file"]),
    "directory": (lambda p, scene: p.mkdir(), ["is a directory"]),
    "zero_bytes": (lambda p, scene: p.write_bytes(b""), ["empty"]),
    "text_named_mp4": (lambda p, scene: p.write_text("this is not a video\n" * 100), ["decode"]),
    "truncated_mp4": (_truncated_mp4, ["decode"]),
}


@pytest.mark.parametrize("kind", list(BAD_VIDEOS))
def test_bad_video_is_a_one_line_error_and_keeps_earlier_results(kind, tmp_path, clips, earlier_results):
    make, words = BAD_VIDEOS[kind]
    video = tmp_path / "clip.mp4"
    make(video, clips["scene"])
    before = snapshot_files(earlier_results)
    # --force: even when overwriting is allowed, a run that cannot start must not touch anything.
    result = run_cli("process", str(video), "--out", str(earlier_results), "--force", "--quiet")
    assert_user_error(result, "process", str(video), *words)
    assert snapshot_files(earlier_results) == before


def test_truncated_avi_processes_what_decodes_and_warns(tmp_path, clips):
    data = clips["scene"].read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    result = run_cli("process", str(cut), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    warning = [line for line in result.stderr.splitlines() if line.startswith("boxintent process: warning:")]
    assert any("truncated" in line for line in warning), result.stderr
    _check_outputs_valid(out)
    _, rows = _csv_rows(out / "tracks.csv")
    last_frame = max(int(r[0]) for r in rows)
    assert CLIP_FRAMES // 4 <= last_frame < CLIP_FRAMES - 1
    assert (out / "timeline.png").stat().st_size > 0
    with open(out / "run.mcap", "rb") as fh:
        assert make_reader(fh).get_summary() is not None


def test_a_video_ending_within_the_calibration_frames_is_warned_about_once(tmp_path, clips):
    # The calibration's looks at the first frames (arena, box side, floor colour) reach the end too:
    # the run's own read says it.
    data = clips["scene"].read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 8])  # about 10 of the 80 frames, fewer than the arena's 20
    result = run_cli("process", str(cut), "--out", str(tmp_path / "out"), "--quiet")
    assert result.returncode == 0, result.stderr
    ended = [line for line in result.stderr.splitlines() if "video ended after" in line]
    assert len(ended) == 1, result.stderr
    assert ended[0].startswith("boxintent process: warning:") and "truncated file?" in ended[0]


@pytest.mark.parametrize("clip", ["no_boxes", "yellow"])
def test_no_configured_boxes_visible_finishes_with_a_clear_warning(clip, tmp_path, clips):
    """Boxes hidden, or of a colour no [detection] class describes: a valid, empty-handed run."""
    out = tmp_path / "out"
    result = run_cli("process", str(clips[clip]), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    warnings = [line for line in result.stderr.splitlines() if line.startswith("boxintent process: warning:")]
    assert any("no boxes were detected" in line and "red, green, blue" in line for line in warnings), result.stderr
    _check_outputs_valid(out)
    assert _csv_rows(out / "tracks.csv")[1] == []
    assert _csv_rows(out / "pushes.csv")[1] == []
    assert (out / "timeline.png").is_file()


def test_video_without_an_arena_fails_calibration_suggesting_arena_px(tmp_path, clips):
    out = tmp_path / "out"
    result = run_cli("process", str(clips["no_arena"]), "--out", str(out), "--quiet")
    assert_user_error(result, "process", "arena", "--arena-px")
    assert not out.exists()  # the folder made for the run is removed again: nothing was written
    # The suggested override is enough to run it.
    result = run_cli("process", str(clips["no_arena"]), "--out", str(out), "--arena-px", "160,120,100", "--quiet")
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize(
    "args, words",
    [
        (["--arena-px", "5000,5000,10"], ["arena"]),
        (["--arena-px", "160,120,1"], ["--arena-px", "too small"]),
        (["--arena-radius-m", "0"], ["--arena-radius-m"]),
        (["--max-frames", "0"], ["--max-frames"]),
        (["--max-frames", "-5"], ["--max-frames"]),
    ],
)
def test_impossible_process_options(args, words, tmp_path, clips):
    out = tmp_path / "out"
    result = run_cli("process", str(clips["scene"]), "--out", str(out), "--quiet", *args)
    assert_user_error(result, "process", *words)
    assert not out.exists()


def test_malformed_arena_px_is_a_usage_error(tmp_path, clips):
    result = run_cli("process", str(clips["scene"]), "--out", str(tmp_path / "o"), "--arena-px", "1,2")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "--arena-px" in result.stderr.strip().splitlines()[-1]


# --- the output folder --------------------------------------------------------------------------


def test_folder_with_results_is_refused_without_force(clips, earlier_results):
    before = snapshot_files(earlier_results)
    result = run_cli("process", str(clips["scene"]), "--out", str(earlier_results), "--quiet", "--max-frames", "20")
    assert_user_error(result, "process", "already holds results", "--force", "tracks.csv")
    assert snapshot_files(earlier_results) == before


def test_force_overwrites_only_the_tools_files(clips, earlier_results):
    (earlier_results / "sub").mkdir()
    (earlier_results / "sub" / "data.csv").write_text("keep me\n")
    result = run_cli("process", str(clips["scene"]), "--out", str(earlier_results), "--quiet", "--force",
                     "--max-frames", "30")
    assert result.returncode == 0, result.stderr
    assert (earlier_results / "notes.txt").read_text() == "the user's own file\n"
    assert (earlier_results / "sub" / "data.csv").read_text() == "keep me\n"
    assert _csv_rows(earlier_results / "timeline.csv")[0][0] == "t_s"
    assert (earlier_results / "run.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_force_leaves_no_earlier_result_beside_a_run_that_writes_fewer(clips, earlier_results):
    """With --force and --no-mcap the earlier run's log would sit beside CSVs it does not belong to:
    a run that starts writing removes it (and nothing of the user's)."""
    result = run_cli("process", str(clips["scene"]), "--out", str(earlier_results), "--quiet", "--force",
                     "--max-frames", "20", "--no-mcap")
    assert result.returncode == 0, result.stderr
    assert not (earlier_results / "run.mcap").exists()
    assert _csv_rows(earlier_results / "timeline.csv")[0][0] == "t_s"
    assert (earlier_results / "notes.txt").read_text() == "the user's own file\n"


@pytest.mark.parametrize("why", ["arena", "result_is_a_folder", "broken_link"])
def test_a_forced_run_refused_after_the_folder_check_keeps_the_earlier_results(why, clips, earlier_results):
    """Refused once the output folder was accepted (an arena circle outside the frames), or on a result
    name no file can be written to: nothing of the earlier run is removed."""
    extra: tuple[str, ...] = ()
    if why == "arena":
        extra, words = ("--arena-px", "5000,5000,10"), ["outside"]
    elif why == "result_is_a_folder":
        (earlier_results / "timeline.png").mkdir()
        words = ["timeline.png", "is a folder"]
    else:
        (earlier_results / "timeline.png").symlink_to(earlier_results / "gone" / "plot.png")
        words = ["timeline.png", "is a link"]
    before = snapshot_files(earlier_results)
    result = run_cli("process", str(clips["scene"]), "--out", str(earlier_results), "--quiet", "--force", *extra)
    assert_user_error(result, "process", *words)
    assert snapshot_files(earlier_results) == before


def test_replay_without_a_log_into_the_logs_folder_keeps_the_log(tmp_path, clip_run):
    """A replay that writes no log (`write_mcap=False`) may write beside the log it reads: that file
    is an input and stays; the earlier run's files that are not inputs are replaced."""
    from pipeline.replay import replay_log

    run = tmp_path / "run"
    run.mkdir()
    for f in clip_run.iterdir():
        (run / f.name).write_bytes(f.read_bytes())
    log = (run / "run.mcap").read_bytes()
    (run / "tracks.csv").write_text("earlier tracks\n")
    replay_log(run / "run.mcap", start="detections", out_dir=run, force=True, write_mcap=False, quiet=True)
    assert (run / "run.mcap").read_bytes() == log
    assert (run / "tracks.csv").read_bytes() == (clip_run / "tracks.csv").read_bytes()


def test_out_whose_parent_is_a_file(tmp_path, clips):
    parent = tmp_path / "a_file"
    parent.write_text("x\n")
    result = run_cli("process", str(clips["scene"]), "--out", str(parent / "out"), "--quiet")
    assert_user_error(result, "process", str(parent / "out"), f"{parent} is a file, not a folder")
    assert parent.read_text() == "x\n"


def test_out_that_is_a_file(tmp_path, clips):
    target = tmp_path / "a_file"
    target.write_text("x\n")
    result = run_cli("process", str(clips["scene"]), "--out", str(target), "--quiet", "--force")
    assert_user_error(result, "process", f"{target}: is a file, not a folder")
    assert target.read_text() == "x\n"


def test_result_name_taken_by_a_directory(tmp_path, clips):
    out = tmp_path / "out"
    (out / "timeline.csv").mkdir(parents=True)
    (out / "timeline.csv" / "inside.txt").write_text("keep\n")
    result = run_cli("process", str(clips["scene"]), "--out", str(out), "--quiet", "--force")
    assert_user_error(result, "process", "timeline.csv", "is a folder")
    assert (out / "timeline.csv" / "inside.txt").read_text() == "keep\n"


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
@pytest.mark.parametrize("name", ["tracks.csv", "run.mcap"])
def test_disk_full_mid_run_is_a_one_line_error(name, tmp_path, clips):
    """Every write to /dev/full fails with ENOSPC, for root too: a disk that fills up."""
    out = tmp_path / "out"
    out.mkdir()
    (out / name).symlink_to("/dev/full")
    result = run_cli("process", str(clips["scene"]), "--out", str(out), "--quiet", "--force")
    assert_user_error(result, "process", "cannot write", "no space left")


# --- model files ----------------------------------------------------------------------------------


def _default_model_arrays() -> dict[str, np.ndarray]:
    from pipeline.model_io import DEFAULT_MODEL_PATH

    with np.load(DEFAULT_MODEL_PATH, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _model_other_version(p: Path) -> None:
    arrays = _default_model_arrays()
    arrays["version"] = np.array(int(arrays["version"]) + 98)
    with open(p, "wb") as fh:
        np.savez(fh, **arrays)


def _model_other_format(p: Path) -> None:
    arrays = _default_model_arrays()
    arrays["format"] = np.array("someone-elses-model")
    with open(p, "wb") as fh:
        np.savez(fh, **arrays)


def _model_other_features(p: Path) -> None:
    arrays = _default_model_arrays()
    cfg = json.loads(str(arrays["feature_config"]))
    cfg["rate_hz"] = float(cfg["rate_hz"]) * 2
    arrays["feature_config"] = np.array(json.dumps(cfg, sort_keys=True))
    with open(p, "wb") as fh:
        np.savez(fh, **arrays)


def _model_with_classes(classes: list[int]):
    """A maker of the shipped model with its `classes` array replaced (W keeps its rows)."""

    def make(p: Path) -> None:
        arrays = _default_model_arrays()
        arrays["classes"] = np.array(classes)
        with open(p, "wb") as fh:
            np.savez(fh, **arrays)

    return make


def _model_truncated(p: Path) -> None:
    from pipeline.model_io import DEFAULT_MODEL_PATH

    data = DEFAULT_MODEL_PATH.read_bytes()
    p.write_bytes(data[: len(data) // 2])


BAD_MODELS = {
    "garbage": (lambda p: p.write_bytes(os.urandom(300)), ["model"]),
    "truncated": (_model_truncated, ["model"]),
    "other_format": (_model_other_format, ["someone-elses-model"]),
    "other_version": (_model_other_version, ["version"]),
    "other_features": (_model_other_features, ["feature configuration", "rate_hz"]),
    "missing": (lambda p: None, ["not found"]),
    "class_outside_labels": (_model_with_classes([0, 1, 7]), ["classes", "[7]", "0..2"]),
    "repeated_class": (_model_with_classes([0, 1, 1]), ["classes", "distinct"]),
    "fewer_classes_than_rows": (_model_with_classes([0, 1]), ["inconsistent"]),
}


@pytest.mark.parametrize("kind", list(BAD_MODELS))
def test_bad_model_file(kind, tmp_path, clips, earlier_results):
    make, words = BAD_MODELS[kind]
    model = tmp_path / "model.npz"
    make(model)
    before = snapshot_files(earlier_results)
    result = run_cli("process", str(clips["scene"]), "--out", str(earlier_results), "--model", str(model),
                     "--force", "--quiet")
    assert_user_error(result, "process", *words)
    assert snapshot_files(earlier_results) == before


def test_replay_with_a_model_whose_classes_are_no_labels(tmp_path, clip_run):
    model = tmp_path / "model.npz"
    _model_with_classes([0, 1, 7])(model)
    result = run_cli("replay", str(clip_run / "run.mcap"), "--out", str(tmp_path / "replay"), "--model", str(model))
    assert_user_error(result, "replay", "classes", "[7]")
    assert not (tmp_path / "replay").exists()


# --- configuration files ------------------------------------------------------------------------


def _impossible_push_pair() -> str:
    """The push thresholds whose order matters (rest below move), whichever names this version uses."""
    from dataclasses import fields

    from tracking.push_detection import PushParams

    names = {f.name for f in fields(PushParams)}
    for rest, move in (("rest_speed_mps", "move_speed_mps"), ("rest_radius_m", "move_dist_m")):
        if rest in names and move in names:
            move_value = getattr(PushParams(), move)
            return f"[push]\n{rest} = {move_value * 2}\n{move} = {move_value}\n", rest
    pytest.skip("PushParams has no rest/move threshold pair")


BAD_CONFIGS = {
    "unknown_key": ("[push]\nno_such_key = 1\n", ["push.no_such_key"]),
    "unknown_section": ("[nonsense]\na = 1\n", ["nonsense"]),
    "wrong_type": ('[features]\nrate_hz = "fast"\n', ["features.rate_hz"]),
    "out_of_range": ("[features]\nrate_hz = -1.0\n", ["features.rate_hz"]),
    "not_finite": ("[features]\nrate_hz = nan\n", ["features.rate_hz"]),
    "section_not_table": ("features = 3\n", ["features"]),
    "not_toml": ("this is = = not toml\n", ["TOML"]),
    "binary": (b"\xff\xfe\x00\x01garbage", ["TOML"]),
    "bad_online_method": ('[intent]\nonline_method = "guess"\n', ["intent.online_method"]),
}


def _write_config(p: Path, body: str | bytes) -> None:
    if isinstance(body, bytes):
        p.write_bytes(body)
    else:
        p.write_text(body)


@pytest.mark.parametrize("kind", list(BAD_CONFIGS))
def test_bad_config_for_config_command(kind, tmp_path):
    body, words = BAD_CONFIGS[kind]
    cfg = tmp_path / "c.toml"
    _write_config(cfg, body)
    result = run_cli("config", "--config", str(cfg))
    assert_user_error(result, "config", *words)
    assert result.stdout == ""


def test_impossible_push_thresholds(tmp_path):
    body, key = _impossible_push_pair()
    cfg = tmp_path / "c.toml"
    cfg.write_text(body)
    assert_user_error(run_cli("config", "--config", str(cfg)), "config", f"push.{key}")


@pytest.mark.parametrize("kind", ["unknown_key", "wrong_type", "not_toml"])
def test_bad_config_for_process_keeps_earlier_results(kind, tmp_path, clips, earlier_results):
    body, words = BAD_CONFIGS[kind]
    cfg = tmp_path / "c.toml"
    _write_config(cfg, body)
    before = snapshot_files(earlier_results)
    result = run_cli("process", str(clips["scene"]), "--out", str(earlier_results), "--config", str(cfg),
                     "--force", "--quiet")
    assert_user_error(result, "process", *words)
    assert snapshot_files(earlier_results) == before


def test_bad_config_for_evaluate_names_the_key(tmp_path):
    body, words = BAD_CONFIGS["wrong_type"]
    cfg = tmp_path / "c.toml"
    _write_config(cfg, body)
    out = tmp_path / "report"
    result = run_cli("evaluate", "--out", str(out), "--trials", "2", "--goals", "2", "--config", str(cfg))
    assert_user_error(result, "evaluate", *words)
    assert not out.exists()


def test_missing_config_file(tmp_path):
    result = run_cli("config", "--config", str(tmp_path / "nope.toml"))
    assert_user_error(result, "config", "nope.toml", "not found")


def test_bad_truth_file(tmp_path, clips):
    truth = tmp_path / "truth.json"
    truth.write_text('{"format": "boxintent-truth", "version": 1}')
    out = tmp_path / "out"
    result = run_cli("process", str(clips["scene"]), "--out", str(out), "--truth", str(truth), "--quiet")
    assert_user_error(result, "process", "truth.json", "malformed")
    assert snapshot_files(out) == {}


# --- MCAP logs ------------------------------------------------------------------------------------


def _other_version(body: dict) -> None:
    body["log_format_version"] = 99


def _newer_config_key(body: dict) -> None:
    body["config"]["pipeline"]["push"]["key_from_a_newer_version"] = 1.0


def test_replay_missing_log(tmp_path):
    result = run_cli("replay", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "o"))
    assert_user_error(result, "replay", "nope.mcap")


def test_replay_of_a_video_file(tmp_path, clips):
    result = run_cli("replay", str(clips["scene"]), "--out", str(tmp_path / "o"))
    assert_user_error(result, "replay", "not an MCAP file")


def test_replay_with_a_box_side_larger_than_the_arena_allows_writes_nothing(tmp_path, clip_run):
    config = tmp_path / "big.toml"
    _write_config(config, "[tracking]\nbox_side_m = 100\n")
    out = tmp_path / "replay"
    result = run_cli("replay", str(clip_run / "run.mcap"), "--out", str(out), "--config", str(config))
    assert_user_error(result, "replay", "tracking.box_side_m", "arena of radius 1.5 m")
    assert not out.exists()


def test_replay_from_features_of_vectors_the_model_cannot_read_keeps_the_rows_before(tmp_path, clip_run):
    seen = []

    def shorten_after_the_third(body: dict) -> None:
        seen.append(1)
        if len(seen) > 3:
            body["values"], body["names"] = body["values"][:5], body["names"][:5]

    log = rewrite_log(clip_run / "run.mcap", tmp_path / "short_features.mcap",
                      edit={"/features": shorten_after_the_third})
    out = tmp_path / "replay"
    result = run_cli("replay", str(log), "--from", "features", "--out", str(out))
    assert_user_error(result, "replay", "/features", "holds 5 values", "the model expects", "do not match")
    _, rows = _csv_rows(out / "timeline.csv")
    assert len(rows) == 3  # the observations decoded before the bad one are kept


def test_replay_log_without_detections_channel(tmp_path, clip_run):
    log = tmp_path / "nodet.mcap"
    rewrite_log(clip_run / "run.mcap", log, drop={"/detections"})
    out = tmp_path / "o"
    result = run_cli("replay", str(log), "--from", "detections", "--out", str(out))
    assert_user_error(result, "replay", "/detections")
    assert snapshot_files(out) == {}
    # The stages it does hold still replay.
    result = run_cli("replay", str(log), "--from", "tracks", "--out", str(out))
    assert result.returncode == 0, result.stderr


def test_replay_log_of_another_format_version(tmp_path, clip_run):
    log = tmp_path / "v99.mcap"
    rewrite_log(clip_run / "run.mcap", log, edit={"/config": _other_version})
    result = run_cli("replay", str(log), "--out", str(tmp_path / "o"))
    assert_user_error(result, "replay", "log_format_version", "99")


def test_replay_log_whose_config_this_version_does_not_know(tmp_path, clip_run):
    log = tmp_path / "newer.mcap"
    rewrite_log(clip_run / "run.mcap", log, edit={"/config": _newer_config_key})
    result = run_cli("replay", str(log), "--out", str(tmp_path / "o"))
    assert_user_error(result, "replay", "key_from_a_newer_version", "--config")


def test_replay_log_cut_before_its_configuration(tmp_path, clip_run):
    log = tmp_path / "cut.mcap"
    log.write_bytes((clip_run / "run.mcap").read_bytes()[:600])
    out = tmp_path / "o"
    result = run_cli("replay", str(log), "--out", str(out))
    assert_user_error(result, "replay", str(log))
    assert snapshot_files(out) == {}


def test_replay_truncated_log_replays_its_complete_part(tmp_path, clip_run):
    data = (clip_run / "run.mcap").read_bytes()
    log = tmp_path / "cut.mcap"
    log.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "o"
    result = run_cli("replay", str(log), "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    assert "truncated" in result.stderr
    _check_outputs_valid(out)


@pytest.mark.parametrize("log_name", ["run.mcap", "tracks.csv", "pushes.csv", "timeline.csv", "timeline.png"])
def test_replay_refuses_to_overwrite_the_log_it_reads(log_name, tmp_path, clip_run):
    # Whichever of replay's outputs the log is named as, --force must not truncate it before it is read.
    run = tmp_path / "run"
    run.mkdir()
    for f in clip_run.iterdir():
        (run / f.name).write_bytes(f.read_bytes())
    (run / log_name).write_bytes((clip_run / "run.mcap").read_bytes())
    before = snapshot_files(run)
    result = run_cli("replay", str(run / log_name), "--out", str(run), "--force")
    assert_user_error(result, "replay", f"its {log_name} would overwrite the input")
    assert snapshot_files(run) == before


def test_mcap_repair_of_a_non_mcap_file(tmp_path, clips):
    result = run_cli("mcap-repair", str(clips["scene"]), str(tmp_path / "fixed.mcap"))
    assert_user_error(result, "mcap-repair", "not an MCAP file")
    assert not (tmp_path / "fixed.mcap").exists()


# --- output files named by a flag: checked before the work, never an input, kept without --force ---------


def test_process_rrd_naming_the_video_is_refused_and_the_video_kept(tmp_path, clips):
    video = tmp_path / "scene.avi"
    video.write_bytes(clips["scene"].read_bytes())
    before = video.read_bytes()
    result = run_cli("process", str(video), "--out", str(tmp_path / "o"), "--rrd", str(video), "--quiet")
    assert_user_error(result, "process", "--rrd", "overwrite the input")
    assert video.read_bytes() == before
    assert not (tmp_path / "o").exists()


def test_view_rrd_naming_the_log_is_refused_and_the_log_kept(tmp_path, clip_run):
    log = tmp_path / "run.mcap"
    log.write_bytes((clip_run / "run.mcap").read_bytes())
    result = run_cli("view", str(log), "--rrd", str(log))
    assert_user_error(result, "view", "overwrite the input")
    assert log.read_bytes() == (clip_run / "run.mcap").read_bytes()


def test_existing_output_files_are_kept_without_force(tmp_path, clip_run):
    kept = tmp_path / "kept.bin"
    kept.write_bytes(b"earlier work")
    log = str(clip_run / "run.mcap")
    for command, args, words in [
        ("view", (log, "--rrd", str(kept)), ("exists", "--force")),
        ("mcap-repair", (log, str(kept)), ("exists", "--force")),
        # Not a model: --force would not replace it either, so the hint is not to pass it.
        ("train", ("--out", str(kept), "--trials", "2", "--goals", "1"), ("exists", "not a boxintent model")),
    ]:
        result = run_cli(command, *args)
        assert_user_error(result, command, *words)
        assert kept.read_bytes() == b"earlier work", command


def test_output_file_that_is_a_folder_fails_before_the_work(tmp_path, clip_run):
    folder = tmp_path / "taken"
    folder.mkdir()
    result = run_cli("train", "--out", str(folder), "--trials", "2", "--goals", "1", "--force")
    assert_user_error(result, "train", str(folder), "directory")
    assert "train:" not in result.stderr.replace("boxintent train:", "")  # failed before simulating
    result = run_cli("mcap-repair", str(clip_run / "run.mcap"), str(folder))
    assert_user_error(result, "mcap-repair", "directory")


def test_mcap_repair_creates_the_destination_folder(tmp_path, clip_run):
    dst = tmp_path / "new" / "sub" / "fixed.mcap"
    result = run_cli("mcap-repair", str(clip_run / "run.mcap"), str(dst))
    assert result.returncode == 0, result.stderr
    with dst.open("rb") as fh:
        n = sum(1 for _ in make_reader(fh).iter_messages())
    assert n > 0
    assert result.stderr.strip().splitlines()[-1] == f"wrote {dst}: {n} messages"


def test_mcap_repair_of_a_killed_runs_log_says_how_much_it_kept(tmp_path, clip_run):
    log = clip_run / "run.mcap"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.read_bytes()[: int(0.7 * log.stat().st_size)])
    dst = tmp_path / "fixed.mcap"
    result = run_cli("mcap-repair", str(cut), str(dst))
    assert result.returncode == 0, result.stderr
    with dst.open("rb") as fh:
        messages = list(make_reader(fh).iter_messages())
    last_s = max(m.log_time for _, _, m in messages) / 1e9
    assert result.stderr.strip().splitlines()[-1] == (
        f"wrote {dst}: {len(messages)} messages up to {last_s:.1f} s of video "
        "(the log had no footer: kept up to its last complete chunk)"
    )


def test_view_to_a_file_says_what_it_wrote(tmp_path, clip_run):
    rrd = tmp_path / "run.rrd"
    result = run_cli("view", str(clip_run / "run.mcap"), "--rrd", str(rrd))
    assert result.returncode == 0, result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith(f"wrote {rrd}: ") and line.endswith(f" messages of {clip_run / 'run.mcap'}")
    assert int(line.split(": ")[1].split()[0]) > 0 and rrd.stat().st_size > 0


def test_view_of_a_log_cut_before_any_message(tmp_path, clip_run):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((clip_run / "run.mcap").read_bytes()[:40])
    result = run_cli("view", str(cut), "--rrd", str(tmp_path / "x.rrd"))
    assert_user_error(result, "view", "no messages")


def test_evaluate_refuses_a_folder_holding_a_report(tmp_path):
    out = tmp_path / "study"
    out.mkdir()
    (out / "report.md").write_text("an earlier study\n")
    result = run_cli("evaluate", "--out", str(out), "--trials", "2", "--goals", "1", "--jobs", "1")
    assert_user_error(result, "evaluate", "report.md", "--force")
    assert (out / "report.md").read_text() == "an earlier study\n"


def _scene_folder(folder: Path, video: bytes) -> Path:
    """A scene folder: a truth that loads (a simulated scene's, rendered or not) and `video` as scene.mp4."""
    from recordings.simulator import simulate_scene
    from recordings.truth import save_truth

    folder.mkdir()
    save_truth(simulate_scene(seed=5, goals=1, rate_hz=FPS, boxes_per_color=(2, 2, 2)), folder / "truth.json")
    (folder / "scene.mp4").write_bytes(video)
    return folder


@pytest.mark.parametrize("bad", ["junk_video", "missing_folder", "truth_that_does_not_load"])
def test_evaluate_checks_every_video_folder_before_the_sweep(bad, tmp_path, clips):
    good = _scene_folder(tmp_path / "good", clips["scene"].read_bytes())
    if bad == "junk_video":
        scene = _scene_folder(tmp_path / "bad", b"not a video\n" * 100)
        words = [str(scene / "scene.mp4"), "decode"]
    elif bad == "missing_folder":
        scene = tmp_path / "bad"
        words = [str(scene), "no such scene folder"]
    else:
        scene = _scene_folder(tmp_path / "bad", clips["scene"].read_bytes())
        (scene / "truth.json").write_text("{}")
        words = [str(scene / "truth.json")]
    out = tmp_path / "study"
    result = run_cli("evaluate", "--out", str(out), "--trials", "2", "--goals", "1", "--jobs", "1",
                     "--videos", str(good), str(scene), timeout=120)
    assert_user_error(result, "evaluate", *words)
    assert "folds" not in result.stderr  # refused before the sweep's progress bar
    assert not out.exists()  # not even an empty report folder


def test_eval_tracking_checks_every_scene_before_the_first(tmp_path, clips):
    good = tmp_path / "good"
    good.mkdir()
    (good / "scene.avi").write_bytes(clips["scene"].read_bytes())
    (good / "truth.json").write_text("{}")
    result = run_cli("eval-tracking", str(good), str(tmp_path / "missing"), "--quiet")
    assert_user_error(result, "eval-tracking", "missing", "no such scene folder")
    assert result.stdout == ""  # refused before scoring the first scene


@pytest.mark.parametrize(
    "args",
    [
        ("synth", "{tmp}/s", "--seed=-5", "--no-video"),
        ("train", "--seed=-1", "--out", "{tmp}/m.npz"),
        ("evaluate", "--out", "{tmp}/e", "--seed=-1"),
        ("evaluate", "--out", "{tmp}/e", "--jobs", "0"),
        ("tune-push", "{tmp}/run.mcap", "--truth", "{tmp}/t.json", "--out", "{tmp}/t", "--jobs", "0"),
        ("synth-dataset", "{tmp}/d", "--trials", "0"),
        ("synth", "{tmp}/s", "--fps", "0", "--no-video"),
    ],
    ids=["synth-seed", "train-seed", "evaluate-seed", "evaluate-jobs", "tune-jobs", "dataset-trials", "synth-fps"],
)
def test_out_of_range_counts_and_seeds_are_usage_errors(args, tmp_path):
    result = run_cli(*(a.format(tmp=tmp_path) for a in args))
    assert_user_error(result, args[0], "must be")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["synth", "synth-dataset"])
def test_an_odd_video_size_is_refused_before_any_folder_is_made(command, tmp_path):
    result = run_cli(command, str(tmp_path / "s"), "--goals", "1", "--size", "641x480")
    assert_user_error(result, command, "641x480", "even")
    assert list(tmp_path.iterdir()) == []


def test_synth_fps_help_and_check_say_the_same_range():
    from pipeline.cli import SYNTH_FPS_RANGE
    from recordings.synth import FPS_RANGE

    assert SYNTH_FPS_RANGE == FPS_RANGE
    assert "video frame rate, 10-30" in run_cli("synth", "--help").stdout


@pytest.mark.parametrize("fps", ["5", "31"])
def test_synth_fps_outside_the_rendered_range_is_refused_by_the_flag(fps, tmp_path):
    result = run_cli("synth", str(tmp_path / "s"), "--fps", fps, "--no-video")
    assert_user_error(result, "synth", "argument --fps", "[10, 30]")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "args",
    [
        ("synth", "", "--no-video"),
        ("synth-dataset", "", "--no-video"),
        ("process", "v.avi", "--out", ""),
        ("process", "v.avi", "--out", "o", "--rrd", ""),
        ("replay", "run.mcap", "--out", ""),
        ("view", "run.mcap", "--rrd", ""),
        ("mcap-repair", "run.mcap", ""),
        ("tune-push", "run.mcap", "--truth", "t.json", "--out", ""),
        ("eval-tracking", "scene", "--out-csv", ""),
        ("train", "--out", ""),
        ("evaluate", "--out", ""),
    ],
    ids=["synth", "synth-dataset", "process-out", "process-rrd", "replay", "view", "mcap-repair", "tune-push",
         "eval-tracking", "train", "evaluate"],
)
def test_an_empty_output_path_is_refused_before_anything_is_written(args, tmp_path):
    # Path("") is the current folder: the outputs would land there unasked.
    result = run_cli(*args, cwd=tmp_path)
    assert_user_error(result, args[0], "must be a non-empty path")
    assert list(tmp_path.iterdir()) == []


def test_tune_push_truth_before_the_logs_says_where_they_go(tmp_path, clip_run):
    log, truth = str(clip_run / "run.mcap"), str(tmp_path / "t.json")
    result = run_cli("tune-push", "--truth", truth, log, "--out", str(tmp_path / "t"))
    assert_user_error(result, "tune-push", "before --truth")


def test_file_system_refusal_is_one_line_naming_the_path(tmp_path, monkeypatch, capsys):
    # Permission bits do not stop root (see the module docstring), so the refusal is raised directly.
    import pipeline.config
    from pipeline.cli import main

    def refuse(path):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(pipeline.config, "load_config", refuse)
    code = main(["config", "--config", str(tmp_path / "locked.toml")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err == [f"boxintent config: error: {tmp_path / 'locked.toml'}: Permission denied"]


def test_truth_of_another_video_is_warned_about(tmp_path, clips):
    other = tmp_path / "other"
    result = run_cli("synth", str(other), "--seed", "3", "--goals", "1", "--fps", "15", "--no-video")
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out"
    result = run_cli("process", str(clips["scene"]), "--out", str(out), "--truth", str(other / "truth.json"), "--quiet")
    assert result.returncode == 0, result.stderr
    assert "looks like another video's truth" in result.stderr
    assert (out / "timeline.csv").exists()


def test_truth_of_another_arena_radius_is_warned_about(tmp_path, clips):
    scene = tmp_path / "scene"
    result = run_cli("synth", str(scene), "--seed", "3", "--goals", "1", "--arena-radius-m", "1.2", "--no-video")
    assert result.returncode == 0, result.stderr
    truth_path = scene / "truth.json"
    radius_m = json.loads(truth_path.read_text())["arena_radius_m"]
    other_m = 2.0 * radius_m
    out = tmp_path / "out"
    result = run_cli(
        "process", str(clips["scene"]), "--out", str(out), "--truth", str(truth_path), "--quiet",
        "--arena-radius-m", f"{other_m:g}",
    )
    assert result.returncode == 0, result.stderr
    assert f"gives an arena radius of {radius_m:g} m, this run uses {other_m:g} m" in result.stderr
    assert f"pass --arena-radius-m {radius_m:g}" in result.stderr
    assert (out / "timeline.csv").exists()


@pytest.mark.parametrize(
    "args",
    [("replay", "{dir}", "--out", "{tmp}/r"), ("process", "{video}", "--out", "{tmp}/p", "--config", "{dir}"),
     ("process", "{video}", "--out", "{tmp}/p", "--truth", "{dir}")],
    ids=["log", "config", "truth"],
)
def test_a_folder_given_for_an_input_file_is_named_as_one(args, tmp_path, clips):
    folder = tmp_path / "a_folder"
    folder.mkdir()
    result = run_cli(*(a.format(dir=folder, tmp=tmp_path, video=clips["scene"]) for a in args))
    assert_user_error(result, args[0], str(folder), "is a directory")


@pytest.mark.parametrize(
    "args",
    [("process", "{fifo}", "--out", "{tmp}/p"), ("process", "{video}", "--out", "{tmp}/p", "--config", "{fifo}"),
     ("process", "{video}", "--out", "{tmp}/p", "--truth", "{fifo}"), ("replay", "{fifo}", "--out", "{tmp}/r"),
     ("tune-push", "{log}", "--truth", "{fifo}", "--out", "{tmp}/t")],
    ids=["video", "config", "truth", "log", "hand-labels"],
)
def test_a_named_pipe_given_for_an_input_file_is_named_as_not_a_regular_file(args, tmp_path, clips, clip_run):
    # Not "not found" or "empty": the path exists. Reading it would wait for a writer (a hang).
    fifo = tmp_path / "a_pipe"
    os.mkfifo(fifo)
    values = dict(fifo=fifo, tmp=tmp_path, video=clips["scene"], log=clip_run / "run.mcap")
    result = run_cli(*(a.format(**values) for a in args), timeout=60)
    assert_user_error(result, args[0], str(fifo), "not a regular file")


def test_a_path_named_like_the_command_stays_in_the_message(tmp_path):
    (tmp_path / "config").mkdir()
    result = run_cli("config", "--config", "config", cwd=tmp_path)
    assert_user_error(result, "config", "config: is a directory")


def test_outputs_naming_other_inputs_or_the_runs_own_files_are_refused(tmp_path, clips):
    scene = tmp_path / "scene"
    scene.mkdir()
    (scene / "scene.avi").write_bytes(clips["scene"].read_bytes())
    (scene / "truth.json").write_text("{}")
    cfg = tmp_path / "my.toml"
    cfg.write_text("[push]\nmin_rest_s = 3.0\n")
    before = {p: p.read_bytes() for p in (scene / "scene.avi", cfg)}
    result = run_cli("eval-tracking", str(scene), "--out-csv", str(scene / "scene.avi"), "--force", "--quiet")
    assert_user_error(result, "eval-tracking", "overwrite the input")
    result = run_cli("train", "--out", str(cfg), "--config", str(cfg), "--force", "--trials", "2", "--goals", "1")
    assert_user_error(result, "train", "overwrite the input")
    out = tmp_path / "run"
    result = run_cli("process", str(clips["scene"]), "--out", str(out), "--rrd", str(out / "run.mcap"), "--quiet")
    assert_user_error(result, "process", "own outputs")
    assert {p: p.read_bytes() for p in before} == before
    assert not out.exists()


def test_failed_calibration_with_an_rrd_inside_the_folder_leaves_no_folder(tmp_path, clips):
    out = tmp_path / "out"
    result = run_cli("process", str(clips["no_arena"]), "--out", str(out), "--rrd", str(out / "run.rrd"), "--quiet")
    assert_user_error(result, "process", "arena")
    assert not out.exists()


def test_arena_px_takes_a_centre_left_of_the_frame_without_the_equals_form():
    from pipeline.cli import _attach_signed_values, build_parser

    parser = build_parser()
    args = parser.parse_args(_attach_signed_values(["process", "v.mp4", "--out", "o", "--arena-px", "-10,-5,200"]))
    assert args.arena_px == (-10, -5, 200)
    # Anything else after the flag is left for argparse to judge (here: the flag has no value).
    assert _attach_signed_values(["--arena-px", "--quiet"]) == ["--arena-px", "--quiet"]
    assert _attach_signed_values(["--seed", "-3"]) == ["--seed", "-3"]
    with pytest.raises(SystemExit):
        parser.parse_args(["process", "v.mp4", "--out", "o", "--arena-px", "-10,-5,200"])


def test_a_write_error_naming_no_file_names_the_commands_output(tmp_path, monkeypatch, capsys):
    """A write to an open file (a disk filling up) raises ENOSPC with no file name: the error
    names the output the command was writing instead of printing a bare 'No space left'."""
    import errno

    import pipeline.mcap_read
    from pipeline.cli import main

    def full_disk(src, dst):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(pipeline.mcap_read, "repair_log", full_disk)
    src = tmp_path / "run.mcap"
    src.write_bytes(b"\x89MCAP0\r\n")
    dst = tmp_path / "fixed.mcap"
    assert main(["mcap-repair", str(src), str(dst)]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line == f"boxintent mcap-repair: error: {dst}: {os.strerror(errno.ENOSPC)}"


def test_no_output_overwrites_the_config_being_read(tmp_path, clips, clip_run):
    config = tmp_path / "my.toml"
    text = run_cli("config", "--defaults").stdout
    config.write_text(text)
    result = run_cli("process", str(clips["scene"]), "--out", str(tmp_path / "o"), "--rrd", str(config),
                     "--config", str(config), "--quiet", "--force")
    assert_user_error(result, "process", "--rrd", "overwrite the input")
    out = tmp_path / "run"
    out.mkdir()
    as_output = out / "timeline.csv"
    as_output.write_text(text)
    for args in (
        ["process", str(clips["scene"]), "--out", str(out), "--config", str(as_output), "--quiet", "--force"],
        ["replay", str(clip_run / "run.mcap"), "--out", str(out), "--config", str(as_output), "--force"],
    ):
        result = run_cli(*args)
        assert_user_error(result, args[0], "timeline.csv", "overwrite the input")
    assert config.read_text() == text and as_output.read_text() == text


def test_an_unknown_flag_is_named_by_its_command(tmp_path, clips):
    result = run_cli("process", str(clips["scene"]), "--out", str(tmp_path / "o"), "--bogus")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith("usage: boxintent process")
    assert lines[-1] == "boxintent process: error: unrecognized arguments: --bogus"
    assert not (tmp_path / "o").exists()


def test_the_box_side_probe_reads_no_frame_past_max_frames_and_says_how_many_it_read(tmp_path, clips):
    result = run_cli("process", str(clips["no_boxes"]), "--out", str(tmp_path / "a"), "--quiet", "--max-frames", "7")
    assert result.returncode == 0, result.stderr
    assert "not learned in the first 7 frames" in result.stderr
    result = run_cli("process", str(clips["no_boxes"]), "--out", str(tmp_path / "b"), "--quiet")
    assert "not learned in the first 40 frames" in result.stderr  # a 40-frame clip, under learn_max_frames


def test_an_arena_px_circle_beyond_the_frame_is_warned_about(tmp_path, clips):
    result = run_cli("process", str(clips["scene"]), "--out", str(tmp_path / "o"), "--quiet", "--max-frames", "5",
                     "--arena-px", "160,120,5000")
    assert result.returncode == 0, result.stderr
    assert "reaches beyond" in result.stderr and "fully in view" in result.stderr


def test_an_unknown_flag_before_the_command_is_the_top_levels(tmp_path):
    result = run_cli("--bogus", "process", "v.mp4", "--out", str(tmp_path / "o"))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == "boxintent: error: unrecognized arguments: --bogus"


def test_arena_px_abbreviated_or_not_an_integer_is_read_as_argparse_would(tmp_path):
    from pipeline.cli import _attach_signed_values, build_parser

    parser = build_parser()
    args = parser.parse_args(_attach_signed_values(["process", "v.mp4", "--out", "o", "--arena-p", "-10,5,200"]))
    assert args.arena_px == (-10, 5, 200)
    result = run_cli("process", "v.mp4", "--out", str(tmp_path / "o"), "--arena-px", "-10,1,2.5")
    assert result.returncode == 2
    assert "CX,CY,R in integer pixels" in result.stderr.strip().splitlines()[-1]


def test_image_and_view_rates_with_no_log_to_take_them_are_warned_about(tmp_path, clips):
    out = tmp_path / "out"
    base = ("process", str(clips["scene"]), "--out", str(out), "--quiet", "--no-mcap", "--max-frames", "10", "--force")
    result = run_cli(*base, "--log-images", "3")
    assert result.returncode == 0, result.stderr
    assert "--log-images ignored: nothing logs it with --no-mcap and neither --rrd nor --rerun" in result.stderr
    # Images also go to a rerun recording; the views only into the MCAP log.
    result = run_cli(*base, "--log-images", "3", "--log-views", "2", "--rrd", str(tmp_path / "run.rrd"))
    assert result.returncode == 0, result.stderr
    assert "--log-views ignored: nothing logs it with --no-mcap" in result.stderr
    assert "--log-images ignored" not in result.stderr


def _subparsers(parser):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


def test_the_defaults_the_help_states_are_the_defaults_used():
    """A number in a help text's '(default N)' is the argument's own default, or for the `train`
    options whose default is left to the recipe (None), the recipe's constant."""
    import re

    import models.training as training
    from pipeline.cli import build_parser

    recipe = {
        "trials": training.DEFAULT_TRIALS,
        "nudger_trials": training.DEFAULT_NUDGER_TRIALS,
        "improviser_trials": training.DEFAULT_IMPROVISER_TRIALS,
        "organizer_trials": training.DEFAULT_ORGANIZER_TRIALS,
    }
    checked = 0
    for name, sub in _subparsers(build_parser()).items():
        formatter = sub._get_formatter()
        for action in sub._actions:
            if not action.help:
                continue
            text = formatter._expand_help(action)
            stated = re.search(r"\(default (-?[0-9][0-9.]*)[,)]", text)
            if stated is None:
                continue
            default = action.default
            if default is None and name == "train":
                default = recipe[action.dest]
            assert float(stated.group(1)) == float(default), f"{name} {action.option_strings}: {text!r}"
            checked += 1
    assert checked >= 15


def test_a_printout_nobody_reads_ends_quietly_with_the_outputs_written(tmp_path, clips):
    """`boxintent process ... | head -1`: the reader has gone before the table is printed. Not an
    error of the run: no message, a SIGPIPE exit's status, every output written."""
    import signal
    import subprocess
    import sys

    from tests.conftest import REPO

    out = tmp_path / "out"
    # As a shell runs it: stdout block-buffered (no PYTHONUNBUFFERED), so the printout reaches the pipe
    # only when the buffer is flushed.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    child = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "process", str(clips["scene"]), "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=REPO,
        env=env,
    )
    child.stdout.close()  # nobody reads: the first print fails
    stderr = child.stderr.read().decode()
    assert child.wait(timeout=300) == 128 + signal.SIGPIPE, stderr
    assert stderr == ""
    _check_outputs_valid(out)
    assert (out / "timeline.png").exists()


def test_evaluate_videos_needs_a_scene_folder(tmp_path):
    out = tmp_path / "study"
    result = run_cli("evaluate", "--out", str(out), "--trials", "2", "--goals", "1", "--videos", timeout=60)
    assert result.returncode == 2
    assert "--videos" in result.stderr.strip().splitlines()[-1]
    assert not out.exists()
