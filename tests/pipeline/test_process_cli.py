"""`boxintent process` and `replay` through the real CLI: output contract, determinism, on-line, replay.

All runs use the session's `short_scene` (one goal, 640x480 at 15 fps) and its processed
outputs; each extra run here happens once per session.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.records import LABELS
from tests.conftest import run_cli

CSV_OUTPUTS = ("tracks.csv", "pushes.csv", "timeline.csv")
PREFIX_FRAMES = 150


def _rows(path: Path) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader(io.StringIO(path.read_text())))
    return rows[0], rows[1:]


def _fps(scene: Path) -> float:
    return float(json.loads((scene / "truth.json").read_text())["video"]["fps"])


@pytest.fixture(scope="module")
def second_run(short_scene, tmp_path_factory):
    """The same video and config processed again (stdout kept for the segment table)."""
    out = tmp_path_factory.mktemp("second") / "run"
    result = run_cli("process", str(short_scene / "scene.mp4"), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    return out, result


@pytest.fixture(scope="module")
def prefix_run(short_scene, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("prefix") / "run"
    result = run_cli(
        "process", str(short_scene / "scene.mp4"), "--out", str(out), "--quiet", "--max-frames", str(PREFIX_FRAMES)
    )
    assert result.returncode == 0, result.stderr
    return out


# --- output contract ------------------------------------------------------------------------------


def test_tracks_csv_contract(processed_short_scene, short_scene):
    header, rows = _rows(processed_short_scene / "tracks.csv")
    assert header[:6] == ["frame", "t_s", "track_id", "color", "x_m", "y_m"]
    assert rows
    frames = [int(r[0]) for r in rows]
    assert frames[0] >= 0 and frames == sorted(frames)
    fps = _fps(short_scene)
    for r in rows:
        assert float(r[1]) == pytest.approx(int(r[0]) / fps, abs=1e-6)
        assert r[3] in ("red", "green", "blue")
        assert np.isfinite([float(r[4]), float(r[5])]).all()
    # A box of the scene is inside the arena (radius 1.5 m plus its wall).
    xy = np.array([[float(r[4]), float(r[5])] for r in rows])
    assert np.hypot(xy[:, 0], xy[:, 1]).max() < 1.5 * 1.2


def test_pushes_csv_contract(processed_short_scene):
    header, rows = _rows(processed_short_scene / "pushes.csv")
    assert header == ["track_id", "color", "t_start_s", "t_end_s", "x_start_m", "y_start_m", "x_end_m", "y_end_m"]
    assert rows, "the scene has pushes"
    track_ids = {r[2] for r in _rows(processed_short_scene / "tracks.csv")[1]}
    for r in rows:
        assert r[0] in track_ids
        assert float(r[2]) < float(r[3])
        assert np.isfinite([float(v) for v in r[4:]]).all()


def test_timeline_csv_contract(processed_short_scene):
    header, rows = _rows(processed_short_scene / "timeline.csv")
    assert header == ["t_s", "label", "p_to_line", "p_to_wall", "p_to_groups"]
    t = np.array([float(r[0]) for r in rows])
    assert t[0] == 0.0
    np.testing.assert_allclose(np.diff(t), 0.5, atol=1e-9)
    p = np.array([[float(v) for v in r[2:]] for r in rows])
    assert (p >= 0).all() and (p <= 1).all()
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)
    labels = [r[1] for r in rows]
    assert set(labels) <= set(LABELS)
    assert labels == [LABELS[i] for i in p.argmax(axis=1)]


def test_timeline_covers_the_video(processed_short_scene, short_scene):
    frames = max(int(r[0]) for r in _rows(processed_short_scene / "tracks.csv")[1]) + 1
    last_t = float(_rows(processed_short_scene / "timeline.csv")[1][-1][0])
    video_end = (frames - 1) / _fps(short_scene)
    assert video_end - 0.5 < last_t <= video_end + 1e-9


def test_timeline_png_written(processed_short_scene):
    data = (processed_short_scene / "timeline.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000


def test_boxes_and_segment_table_printed(second_run, short_scene):
    out, result = second_run
    first, *table = result.stdout.strip().splitlines()
    # The boxes followed, per colour (the scene has two of each), and the pushes written.
    _, pushes = _rows(out / "pushes.csv")
    truth = json.loads((short_scene / "truth.json").read_text())
    assert len(truth["boxes"]) == 6
    assert first == f"boxes: 6 tracked (2 red, 2 green, 2 blue); {len(pushes)} push{'' if len(pushes) == 1 else 'es'}"
    lines = [ln.split() for ln in table]
    assert lines[0][:3] == ["start_s", "end_s", "label"]
    segments = lines[1:]
    assert segments and all(s[2] in LABELS for s in segments)
    starts, ends = [float(s[0]) for s in segments], [float(s[1]) for s in segments]
    assert starts[0] == 0.0 and starts[1:] == ends[:-1]
    # The last one ends at the video's last frame, not at the last observation before it.
    assert ends[-1] == pytest.approx(truth["t_s"][-1], abs=0.051)
    # Segments are the timeline's runs of one label.
    _, rows = _rows(out / "timeline.csv")
    runs = sum(1 for a, b in zip(rows, rows[1:], strict=False) if a[1] != b[1]) + 1
    assert len(segments) == runs


# --- determinism, on-line ---------------------------------------------------------------------


@pytest.mark.parametrize("name", CSV_OUTPUTS)
def test_same_input_same_bytes(name, processed_short_scene, second_run):
    out, _ = second_run
    assert (out / name).read_bytes() == (processed_short_scene / name).read_bytes()


def test_max_frames_timeline_is_a_prefix_of_the_full_run(processed_short_scene, prefix_run, short_scene):
    """On-line: a row at t_s never uses frames after t_s, so stopping early changes no earlier row."""
    _, part = _rows(prefix_run / "timeline.csv")
    _, full = _rows(processed_short_scene / "timeline.csv")
    assert part and len(part) < len(full)
    assert part == full[: len(part)]
    assert float(part[-1][0]) <= (PREFIX_FRAMES - 1) / _fps(short_scene) + 1e-9
    frames = {int(r[0]) for r in _rows(prefix_run / "tracks.csv")[1]}
    assert max(frames) == PREFIX_FRAMES - 1


# --- replay -------------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=["detections", "tracks", "features"])
def replayed(request, processed_short_scene, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"replay_{request.param}") / "run"
    result = run_cli("replay", str(processed_short_scene / "run.mcap"), "--from", request.param, "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    return out


@pytest.mark.parametrize("name", CSV_OUTPUTS)
def test_replay_reproduces_the_run_byte_for_byte(name, replayed, processed_short_scene):
    assert (replayed / name).read_bytes() == (processed_short_scene / name).read_bytes()


def test_replay_writes_a_finished_log_naming_its_source(replayed, processed_short_scene):
    from mcap.reader import make_reader

    from pipeline.mcap_format import TOPIC_CONFIG
    from pipeline.mcap_read import read_log

    with open(replayed / "run.mcap", "rb") as fh:
        assert make_reader(fh).get_summary() is not None
    config = next(iter(read_log(replayed / "run.mcap", topics=[TOPIC_CONFIG]))).value
    assert config["config"]["run"]["source_log"] == str(processed_short_scene / "run.mcap")
    assert config["config"]["run"]["command"].startswith("replay --from ")


def test_replay_log_holds_what_the_runs_did_image_for_image(replayed, processed_short_scene):
    # Each start re-makes its own stage on; the images, and the records before the start (the active
    # pushes with the tracks), are the source log's, so that a view of the replay shows the run.
    from mcap.reader import make_reader

    from pipeline.mcap_format import TOPIC_ACTIVE, TOPIC_DETECTIONS, TOPIC_IMAGE, TOPIC_TRACKS

    def messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
        out: dict[str, list[tuple[int, bytes]]] = {}
        with open(path, "rb") as fh:
            for _, channel, message in make_reader(fh).iter_messages(log_time_order=False):
                out.setdefault(channel.topic, []).append((message.log_time, message.data))
        return out

    source, replay = messages(processed_short_scene / "run.mcap"), messages(replayed / "run.mcap")
    assert source[TOPIC_IMAGE] and any(data != b'{"active":[]}' for _, data in source[TOPIC_ACTIVE])
    for topic in (TOPIC_IMAGE, TOPIC_DETECTIONS, TOPIC_TRACKS, TOPIC_ACTIVE):
        assert replay[topic] == source[topic], topic


def test_replay_with_a_changed_config_changes_the_outputs(processed_short_scene, tmp_path):
    """The byte-identity above is not vacuous: other push thresholds give other pushes."""
    from pipeline.config import config_to_toml, load_config

    config = load_config(None)
    rest_s = config.push.min_rest_s
    text = config_to_toml(config).replace(f"min_rest_s = {rest_s!r}", f"min_rest_s = {rest_s * 0.4!r}")
    assert text != config_to_toml(config)
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    out = tmp_path / "o"
    result = run_cli("replay", str(processed_short_scene / "run.mcap"), "--from", "tracks", "--out", str(out),
                     "--config", str(cfg))
    assert result.returncode == 0, result.stderr
    assert (out / "pushes.csv").read_bytes() != (processed_short_scene / "pushes.csv").read_bytes()


# --- log rates ------------------------------------------------------------------------------------


def _frames_on(run: Path, topic: str) -> list[int]:
    from pipeline.mcap_read import read_log

    return sorted({m.frame for m in read_log(run / "run.mcap", topics=[topic])})


@pytest.mark.parametrize(
    ("flags", "images_every", "views_every"),
    [(("--log-images", "4"), 4, 4), (("--log-images", "0", "--log-views", "5"), None, 5)],
)
def test_views_are_drawn_on_the_logged_images_or_at_their_own_rate(
    flags, images_every, views_every, short_scene, tmp_path
):
    from pipeline.mcap_format import TOPIC_ANNOTATIONS, TOPIC_IMAGE, TOPIC_TRACKS

    out = tmp_path / "run"
    result = run_cli("process", str(short_scene / "scene.mp4"), "--out", str(out), "--quiet", "--max-frames", "40",
                     *flags)
    assert result.returncode == 0, result.stderr
    tracked = _frames_on(out, TOPIC_TRACKS)
    assert tracked == list(range(40))  # records are logged every frame whatever the view rate
    views = _frames_on(out, TOPIC_ANNOTATIONS)
    assert views == [f for f in range(40) if f % views_every == 0]
    images = _frames_on(out, TOPIC_IMAGE)
    assert images == ([] if images_every is None else views)


def test_bad_log_rates_are_one_line_errors(short_scene, tmp_path):
    for flags in (("--log-views", "0"), ("--log-images", "-2")):
        result = run_cli("process", str(short_scene / "scene.mp4"), "--out", str(tmp_path / flags[0][2:]), *flags)
        assert result.returncode != 0
        assert "Traceback" not in result.stderr and flags[0] in result.stderr


def test_each_drawn_frame_has_one_annotation_with_its_detections_and_track_ids(short_scene, tmp_path):
    # The first seconds' frames are tracked only once the box counts are learned, seconds after their
    # detections were logged: their squares and track ids must still share one message.
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from mcap.reader import make_reader

    out = tmp_path / "run"
    result = run_cli("process", str(short_scene / "scene.mp4"), "--out", str(out), "--quiet", "--max-frames", "40",
                     "--log-images", "0", "--log-views", "1")
    assert result.returncode == 0, result.stderr
    times = []
    with open(out / "run.mcap", "rb") as fh:
        for _, _, message in make_reader(fh).iter_messages(topics=["/camera/annotations"]):
            times.append(message.log_time)
            ann = ImageAnnotations.FromString(message.data)
            assert len(ann.points) > 0 and len(ann.texts) > 0, message.log_time
    assert len(times) == 40 and len(set(times)) == 40


def test_the_scene_line_reports_the_rendered_arena(short_scene, tmp_path):
    import re

    result = run_cli("process", str(short_scene / "scene.mp4"), "--out", str(tmp_path / "run"), "--max-frames", "20")
    assert result.returncode == 0, result.stderr
    line = next(ln for ln in result.stderr.splitlines() if ln.startswith("arena: "))
    cx, cy, r, mm = map(float, re.match(
        r"arena: floor edge centred at \((\d+), (\d+)\) px, radius (\d+) px = 1\.5 m \(([\d.]+) mm a pixel; "
        r"found in the first frames\); box side [\d.]+ m \(\d+ px\)$", line).groups())
    true_cx, true_cy, true_r = json.loads((short_scene / "truth.json").read_text())["video"]["arena_px"]
    assert abs(cx - true_cx) <= 1.0 and abs(cy - true_cy) <= 1.0 and abs(r - true_r) <= 1.0
    assert abs(mm - 1500.0 / r) < 0.1


def test_a_tinted_light_after_a_black_frame_is_balanced_reported_and_logged(short_scene, tmp_path):
    import re

    import cv2

    from pipeline.mcap_read import read_log

    light = np.float32([0.85, 1.22, 0.85])  # B, G, R: a green fluorescent cast
    cap = cv2.VideoCapture(str(short_scene / "scene.mp4"))
    video = tmp_path / "green.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (640, 480))
    writer.write(np.zeros((480, 640, 3), np.uint8))  # a black first frame: measured on the next
    for _ in range(45):
        ok, frame = cap.read()
        assert ok
        writer.write(np.clip(frame * light, 0, 255).astype(np.uint8))
    writer.release()
    out = tmp_path / "run"
    result = run_cli("process", str(video), "--out", str(out), "--log-images", "0")
    assert result.returncode == 0, result.stderr
    line = next(ln for ln in result.stderr.splitlines() if ln.startswith("light: "))
    gains = np.array(list(map(float, re.search(r"gains B ([\d.]+), G ([\d.]+), R ([\d.]+)", line).groups())))
    assert "boxes: 6 tracked (2 red, 2 green, 2 blue)" in result.stdout, result.stdout
    run = next(iter(read_log(out / "run.mcap", topics=["/config"]))).value["config"]["run"]
    assert np.allclose(run["balance_gains_bgr"], gains, atol=0.006)
    # The balanced floor is the renderer's floor under white light, up to its mean level.
    balanced = np.array(run["balance_gains_bgr"]) * np.array(run["floor_bgr"])
    rendered = np.array([176.0, 182.0, 186.0])
    assert np.allclose(balanced / balanced.mean(), rendered / rendered.mean(), atol=0.04), (line, run)
