"""Faults while running: SIGKILL, Ctrl-C, a stream that changes frame size or whose timestamps misbehave.

Kills are real: `boxintent process` runs in a subprocess on a ~100 s rendered scene and is
signalled once its tracks.csv holds a few hundred rows. Frame-size changes and irregular
container timestamps cannot be written with OpenCV's encoders (and its FFmpeg decoder rescales
a raw MJPEG stream whose frame size changes, see the last test), so those edges are driven
in-process through `pipeline.cli.main` with a `cv2.VideoCapture` stand-in that alters the
real decoded stream.
"""

from __future__ import annotations

import csv
import io
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from pipeline import cli
from pipeline.mcap_read import TruncatedLogWarning, read_log
from tests.conftest import REPO, assert_user_error, run_cli

FPS = 10.0
TRACKS_HEADER = "frame,t_s,track_id,color,x_m,y_m"


@pytest.fixture(scope="session")
def long_scene(tmp_path_factory) -> Path:
    """Three goals (~100 s) at 320x240 and 10 fps: long enough to be stopped mid-way."""
    from recordings.synth import synth_scene

    out = tmp_path_factory.mktemp("long_scene")
    synth_scene(out, seed=11, goals=3, size=(320, 240), fps=FPS, boxes_per_color="2", progress=False)
    return out


def _complete_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    """Header and rows; every line complete (newline-terminated, as many fields as the header)."""
    text = path.read_text()
    assert text == "" or text.endswith("\n"), f"{path.name}: last line incomplete: {text[-80:]!r}"
    rows = list(csv.reader(io.StringIO(text)))
    assert rows, f"{path.name} has no header"
    header, body = rows[0], rows[1:]
    bad = [r for r in body if len(r) != len(header)]
    assert not bad, f"{path.name}: incomplete rows {bad[:3]}"
    return header, body


def _signal_when(video: Path, out: Path, sig: int, *, rows: int) -> subprocess.CompletedProcess:
    """Start `process`, send `sig` once tracks.csv holds `rows` rows, wait for the exit."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "process", str(video), "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    deadline = time.monotonic() + 120
    tracks = out / "tracks.csv"
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if tracks.exists() and tracks.read_bytes().count(b"\n") > rows:
                break
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be signalled; use a longer scene"
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


def _read_all(log: Path, **kwargs):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        messages = list(read_log(log, **kwargs))
    return messages, caught


def _check_tracks_agree(csv_rows: list[list[str]], log: Path) -> None:
    """Every /tracks message in the log is, to the CSV's rounding, the CSV's rows for that frame."""
    by_frame: dict[int, list[list[str]]] = {}
    for r in csv_rows:
        by_frame.setdefault(int(r[0]), []).append(r)
    messages, _ = _read_all(log, topics=["/tracks"])
    assert messages, "no /tracks in the log"
    for msg in messages:
        rows = by_frame.get(msg.frame, [])
        assert [int(r[2]) for r in rows] == [t.track_id for t in msg.value], msg.frame
        for r, t in zip(rows, msg.value, strict=True):
            assert float(r[4]) == pytest.approx(t.xy_m[0], abs=1e-5)
            assert float(r[5]) == pytest.approx(t.xy_m[1], abs=1e-5)


def test_sigkill_leaves_readable_consistent_outputs(long_scene, tmp_path):
    out = tmp_path / "killed"
    result = _signal_when(long_scene / "scene.mp4", out, signal.SIGKILL, rows=400)
    assert result.returncode == -signal.SIGKILL

    header, tracks = _complete_csv(out / "tracks.csv")
    assert ",".join(header).startswith(TRACKS_HEADER)
    frames = [int(r[0]) for r in tracks]
    assert frames == sorted(frames) and len(tracks) >= 400
    total = int(round(105 * FPS))
    assert max(frames) < total * 0.9, "the kill came too late to test anything"
    _complete_csv(out / "pushes.csv")
    _, timeline = _complete_csv(out / "timeline.csv")
    assert timeline

    log = out / "run.mcap"
    messages, caught = _read_all(log)
    assert any(issubclass(w.category, TruncatedLogWarning) for w in caught)
    logged_frames = [m.frame for m in messages if m.topic == "/tracks"]
    # The log lags the flushed CSV by at most its open chunk; what it holds is the CSV's prefix.
    assert logged_frames == sorted(set(frames))[: len(logged_frames)]
    assert len(logged_frames) >= len(set(frames)) - 10
    _check_tracks_agree(tracks, log)

    replayed = tmp_path / "replayed"
    result = run_cli("replay", str(log), "--from", "detections", "--out", str(replayed))
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    _, rows = _complete_csv(replayed / "tracks.csv")
    assert rows and int(rows[-1][0]) == max(logged_frames)
    with open(replayed / "run.mcap", "rb") as fh:
        assert make_reader(fh).get_summary() is not None

    repaired = tmp_path / "repaired.mcap"
    result = run_cli("mcap-repair", str(log), str(repaired))
    assert result.returncode == 0, result.stderr
    with open(repaired, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.statistics.message_count == len(messages)


def test_sigint_stops_cleanly_and_finalises_every_output(long_scene, tmp_path):
    out = tmp_path / "interrupted"
    result = _signal_when(long_scene / "scene.mp4", out, signal.SIGINT, rows=400)
    assert result.returncode == 130, result.stderr
    assert "Traceback" not in result.stderr
    line = next(ln for ln in result.stderr.splitlines() if ln.startswith("interrupted after"))
    n_frames = int(line.split()[2])
    assert 0 < n_frames < 105 * FPS

    _, tracks = _complete_csv(out / "tracks.csv")
    frames = sorted({int(r[0]) for r in tracks})
    assert frames == list(range(n_frames)), "tracks.csv must cover exactly the frames it reports"
    _, timeline = _complete_csv(out / "timeline.csv")
    assert float(timeline[-1][0]) <= (n_frames - 1) / FPS + 1e-9
    assert (out / "timeline.png").is_file()
    assert "start_s" in result.stdout  # the segment table of the part it did

    with open(out / "run.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics.message_count > 0
    messages, caught = _read_all(out / "run.mcap", topics=["/tracks", "/intent"])
    assert not caught, [str(w.message) for w in caught]
    assert sorted({m.frame for m in messages if m.topic == "/tracks"}) == frames
    assert sum(m.topic == "/intent" for m in messages) == len(timeline)
    _check_tracks_agree(tracks, out / "run.mcap")


@pytest.mark.parametrize("stage", ["arena", "box_side"])
def test_sigint_during_calibration_keeps_the_csv_headers(stage, long_scene, tmp_path, monkeypatch, capsys):
    # The first seconds read frames to find the arena and the box side, before the outputs open.
    import tracking.arena
    from pipeline import process

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    if stage == "arena":
        monkeypatch.setattr(tracking.arena, "calibrate_arena", interrupted)
    else:
        monkeypatch.setattr(process, "scene_detector", interrupted)
    out = tmp_path / "out"
    code = cli.main(["process", str(long_scene / "scene.mp4"), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 130, err
    assert "Traceback" not in err and "interrupted" in err
    assert sorted(p.name for p in out.iterdir()) == ["pushes.csv", "timeline.csv", "tracks.csv"]
    for name in ("tracks.csv", "pushes.csv", "timeline.csv"):
        header, rows = _complete_csv(out / name)
        assert header and rows == [], name


def test_sigint_during_calibration_leaves_an_earlier_run_whole(long_scene, tmp_path, monkeypatch, capsys):
    """With --force into a folder of an earlier run, a Ctrl-C before the first frame has written
    nothing of its own: the earlier run's files stay as they were (not cut to headers)."""
    import tracking.arena
    from tests.conftest import snapshot_files

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    out = tmp_path / "out"
    out.mkdir()
    for name in ("tracks.csv", "pushes.csv", "timeline.csv", "run.mcap", "timeline.png"):
        (out / name).write_text(f"earlier {name}\n")
    before = snapshot_files(out)
    monkeypatch.setattr(tracking.arena, "calibrate_arena", interrupted)
    code = cli.main(["process", str(long_scene / "scene.mp4"), "--out", str(out), "--quiet", "--force"])
    assert code == 130, capsys.readouterr().err
    assert snapshot_files(out) == before


# --- in-process edges of the video stream -------------------------------------------------------


class _AlteredCapture:
    """A real cv2.VideoCapture whose frames from `resize_from` on are resized to `size`, and whose
    container timestamps are replaced by `pos_ms(index)` when given."""

    real = cv2.VideoCapture

    def __init__(self, path, *args, resize_from=None, size=None, pos_ms=None):
        self._cap = self.real(path, *args)
        self._index = -1
        self._resize_from, self._size, self._pos_ms = resize_from, size, pos_ms

    def isOpened(self):  # noqa: N802 (OpenCV's name)
        return self._cap.isOpened()

    def read(self):
        ok, image = self._cap.read()
        if ok:
            self._index += 1
            if self._resize_from is not None and self._index >= self._resize_from:
                image = cv2.resize(image, self._size)
        return ok, image

    def get(self, prop):
        if prop == cv2.CAP_PROP_POS_MSEC and self._pos_ms is not None:
            return self._pos_ms(self._index)
        return self._cap.get(prop)

    def set(self, prop, value):
        return self._cap.set(prop, value)

    def release(self):
        self._cap.release()


def _patch_capture(monkeypatch, **kwargs) -> None:
    monkeypatch.setattr(cv2, "VideoCapture", lambda path, *a: _AlteredCapture(path, *a, **kwargs))


def test_frame_size_change_stops_there_and_finishes_outputs(long_scene, tmp_path, monkeypatch, capsys):
    change_at = 45
    _patch_capture(monkeypatch, resize_from=change_at, size=(400, 300))
    out = tmp_path / "out"
    code = cli.main(["process", str(long_scene / "scene.mp4"), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    result = subprocess.CompletedProcess([], code, "", err)
    assert_user_error(result, "process", f"frame {change_at}", "400x300", f"frames 0..{change_at - 1}")
    _, tracks = _complete_csv(out / "tracks.csv")
    assert max(int(r[0]) for r in tracks) == change_at - 1
    with open(out / "run.mcap", "rb") as fh:
        assert make_reader(fh).get_summary() is not None
    _, timeline = _complete_csv(out / "timeline.csv")
    assert timeline and float(timeline[-1][0]) <= (change_at - 1) / FPS


@pytest.mark.parametrize(
    "pos_ms",
    [
        lambda k: 100.0 * (k - k % 3),  # every third timestamp repeated
        lambda k: 100.0 * k + (5000.0 if k >= 20 else 0.0),  # a 5 s jump forward
        lambda k: 100.0 * k - (800.0 if k >= 20 else 0.0),  # a step backwards
    ],
    ids=["repeat", "jump", "backwards"],
)
def test_irregular_timestamps_warn_and_frame_times_stay_index_over_fps(
    pos_ms, long_scene, tmp_path, monkeypatch, capsys
):
    _patch_capture(monkeypatch, pos_ms=pos_ms)
    out = tmp_path / "out"
    code = cli.main(["process", str(long_scene / "scene.mp4"), "--out", str(out), "--quiet", "--max-frames", "50"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert any(ln.startswith("boxintent process: warning:") and "timestamps" in ln for ln in err.splitlines()), err
    _, tracks = _complete_csv(out / "tracks.csv")
    assert tracks
    for r in tracks:
        assert float(r[1]) == pytest.approx(int(r[0]) / FPS, abs=1e-6)


def test_regular_timestamps_do_not_warn(long_scene, tmp_path, capsys):
    code = cli.main(["process", str(long_scene / "scene.mp4"), "--out", str(tmp_path / "o"), "--quiet",
                     "--max-frames", "30"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "timestamps" not in err


def test_replay_interrupted_exits_130_with_finished_outputs(long_scene, tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    assert cli.main(["process", str(long_scene / "scene.mp4"), "--out", str(run), "--quiet",
                     "--max-frames", "120"]) == 0
    from pipeline.downstream import DownstreamStages

    real = DownstreamStages.on_detections
    calls = {"n": 0}

    def on_detections(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 80:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(DownstreamStages, "on_detections", on_detections)
    capsys.readouterr()
    out = tmp_path / "replayed"
    code = cli.main(["replay", str(run / "run.mcap"), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 130, err
    assert "interrupted after 79 frames" in err
    with open(out / "run.mcap", "rb") as fh:
        assert make_reader(fh).get_summary() is not None
    _, tracks = _complete_csv(out / "tracks.csv")
    assert max(int(r[0]) for r in tracks) == 78


def test_raw_mjpeg_stream_changing_size_is_decoded_at_the_first_size(long_scene, tmp_path):
    """The real-file counterpart: OpenCV's FFmpeg backend scales every frame of a raw MJPEG stream
    to the first frame's size, so the run completes over all frames without an error."""
    cap = cv2.VideoCapture(str(long_scene / "scene.mp4"))
    stream = tmp_path / "mixed.mjpeg"
    n = 40
    with open(stream, "wb") as fh:
        for k in range(n):
            ok, image = cap.read()
            assert ok
            if k >= n // 2:
                image = cv2.resize(image, (480, 360))
            fh.write(cv2.imencode(".jpg", image)[1].tobytes())
    cap.release()
    out = tmp_path / "out"
    result = run_cli("process", str(stream), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    _, tracks = _complete_csv(out / "tracks.csv")
    assert max(int(r[0]) for r in tracks) == n - 1
    assert np.isfinite([float(r[4]) for r in tracks]).all()


# --- Ctrl-C during the finishing step -------------------------------------------------------------


def _interrupted(*args, **kwargs):
    raise KeyboardInterrupt


@pytest.mark.parametrize("command", ["process", "replay"])
def test_second_ctrl_c_while_finishing_names_what_it_skipped(command, long_scene, tmp_path, monkeypatch, capsys):
    # A second Ctrl-C while the plot is drawn: the outputs closed stay, and one line says what did not happen.
    from pipeline import process

    source = long_scene / "scene.mp4"
    if command == "replay":
        run = tmp_path / "run"
        assert cli.main(["process", str(source), "--out", str(run), "--quiet", "--max-frames", "60"]) == 0
        source = run / "run.mcap"
    monkeypatch.setattr(process, "plot_timeline", _interrupted)
    capsys.readouterr()
    out = tmp_path / "out"
    argv = [command, str(source), "--out", str(out)]
    code = cli.main([*argv, "--quiet", "--max-frames", "60"] if command == "process" else argv)
    captured = capsys.readouterr()
    assert code == 130, captured.err
    assert "Traceback" not in captured.err
    assert "interrupted while finishing: timeline.png not written, segment table not printed" in captured.err
    assert "start_s" not in captured.out and not (out / "timeline.png").exists()
    _, timeline = _complete_csv(out / "timeline.csv")
    assert timeline
    with open(out / "run.mcap", "rb") as fh:
        assert make_reader(fh).get_summary() is not None


def test_ctrl_c_after_the_second_is_ignored_until_the_files_are_closed():
    # The second press interrupts; a third (the user keeps pressing) must not cut short the cleanup.
    import os

    from pipeline.process import deferred_sigint

    with deferred_sigint() as stop_requested:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)
        assert stop_requested()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_started_with_ctrl_c_ignored_a_sigint_does_not_stop_it(long_scene, tmp_path):
    # A background job of a non-interactive script starts with SIGINT ignored: the script's Ctrl-C is not ours.
    out = tmp_path / "background"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "process", str(long_scene / "scene.mp4"), "--out", str(out),
         "--quiet", "--max-frames", "300"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        tracks = out / "tracks.csv"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if tracks.exists() and tracks.read_bytes().count(b"\n") > 50:
                break
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be signalled"
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert "interrupted" not in stderr
    _, rows = _complete_csv(out / "tracks.csv")
    assert max(int(r[0]) for r in rows) == 299
