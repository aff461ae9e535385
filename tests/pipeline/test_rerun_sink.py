"""rerun sink: a headless .rrd from hand-built records, read back with rerun's own reader."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from pipeline.errors import BoxIntentError, ConfigError, InputError
from pipeline.mcap_log import McapLogger
from pipeline.records import (
    LABELS,
    ActivePush,
    ArenaCalibration,
    Detection,
    IntentEstimate,
    PushEvent,
    Track,
    s_to_ns,
)
from pipeline.rerun_sink import RerunSink, replay_log_to_rerun
from pipeline.rerun_viewer import live_viewer_problem, viewer_executable

ARENA = ArenaCalibration(cx_px=300.0, cy_px=250.0, r_px=180.0, radius_m=1.2)
N_FRAMES = 20


def _frame(f: int) -> tuple[int, list[Detection], list[Track]]:
    t = s_to_ns(f / 10.0)
    xy = [(0.3 * np.cos(0.1 * f + i), 0.3 * np.sin(0.1 * f + i)) for i in range(3)]
    dets = [
        Detection(f, t, c, tuple(ARENA.world_to_px(np.array(p))[0]), p, 150.0)
        for c, p in zip(("red", "green", "blue"), xy, strict=True)
    ]
    tracks = [Track(f, t, i, d.color, d.xy_m, (0.0, 0.1), f % 4 != 0, 0.02) for i, d in enumerate(dets)]
    return t, dets, tracks


def _jpeg() -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", np.full((48, 64, 3), 90, np.uint8))
    assert ok
    return buf.tobytes()


def _contents(rrd: Path) -> tuple[dict[str, set[str]], dict[str, pa.DataType]]:
    """entity path -> timelines it has data on; timeline -> its arrow index type."""
    entities: dict[str, set[str]] = {}
    index_types: dict[str, pa.DataType] = {}
    for chunk in RrdReader(rrd).stream():
        entities.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
        schema = chunk.to_record_batch().schema
        for name in chunk.timeline_names:
            index_types[name] = schema.field(name).type
    return entities, index_types


def test_saved_recording_has_entities_and_timelines(tmp_path: Path) -> None:
    rrd = tmp_path / "run.rrd"
    jpeg = _jpeg()
    with RerunSink(rrd_path=rrd, arena=ARENA) as sink:
        for f in range(N_FRAMES):
            t, dets, tracks = _frame(f)
            sink.set_time(f, t)
            sink.log_image(jpeg)
            sink.log_detections(dets, ARENA)
            sink.log_tracks(tracks)
            active = [ActivePush(1, "green", t, (0.0, 0.0), tracks[1].xy_m, (0.1, 0.0))] if f > 5 else []
            done = [PushEvent(2, "blue", t - 10**9, t, (0.0, 0.0), (0.4, 0.2))] if f == 10 else []
            sink.log_pushes(done, active)
            sink.log_intent(IntentEstimate(t, "to-wall", (0.2, 0.5, 0.3)))
    assert rrd.stat().st_size > len(jpeg)
    reader = RrdReader(rrd)
    assert [r.application_id for r in reader.recordings()] == ["boxintent"]
    assert reader.blueprints(), "the layout blueprint is saved with the recording"
    entities, index_types = _contents(rrd)
    per_frame = [
        "/camera/image", "/camera/detections", "/camera/tracks", "/camera/pushed", "/world/boxes", "/world/trails",
        "/world/pushes", "/world/pushed", "/events", "/intent/label",
    ] + [f"/intent/p/{label}" for label in LABELS]
    for path in per_frame:
        assert {"frame", "video_time"} <= entities.get(path, set()), path
    for path in ("/world/arena", "/camera/arena"):
        assert path in entities  # static: no timeline
    assert index_types["frame"] == pa.int64()
    assert index_types["video_time"] == pa.duration("ns")


def test_image_is_logged_encoded_not_raw(tmp_path: Path) -> None:
    rrd = tmp_path / "img.rrd"
    jpeg = _jpeg()
    with RerunSink(rrd_path=rrd) as sink:
        sink.set_time(0, 0)
        sink.log_image(jpeg)
    columns = set()
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path == "/camera/image":
            columns |= set(chunk.to_record_batch().schema.names)
    assert any(c.startswith("EncodedImage:") for c in columns)
    assert not any(c.startswith("Image:") for c in columns)


def test_batched_intents_land_on_both_timelines(tmp_path: Path) -> None:
    rrd = tmp_path / "batch.rrd"
    est = [IntentEstimate(s_to_ns(0.5 * k), LABELS[k % 3], (0.5, 0.3, 0.2)) for k in range(50)]
    with RerunSink(rrd_path=rrd) as sink:
        sink.log_intents(est, frames=list(range(0, 250, 5)))
    rows = 0
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path == "/intent/p/to-line" and "video_time" in chunk.timeline_names:
            batch = chunk.to_record_batch()
            assert "frame" in chunk.timeline_names
            rows += batch.num_rows
    assert rows == len(est)


def test_replay_of_an_mcap_log(tmp_path: Path) -> None:
    log_path = tmp_path / "run.mcap"
    with McapLogger(log_path, arena=ARENA) as log:
        log.log_config({"x": 1})
        for f in range(N_FRAMES):
            t, dets, tracks = _frame(f)
            log.log_detections(t, f, dets)
            log.log_tracks(t, f, tracks)
            if f % 5 == 4:
                log.log_intent(t, IntentEstimate(t, "to-line", (0.6, 0.2, 0.2)))
    rrd = tmp_path / "replay.rrd"
    n = replay_log_to_rerun(log_path, rrd_path=rrd)
    assert n == 1 + 2 * N_FRAMES + N_FRAMES // 5  # arena + detections + tracks + intents
    entities, _ = _contents(rrd)
    for path in ("/camera/detections", "/world/boxes", "/camera/tracks", "/intent/p/to-wall"):
        assert {"frame", "video_time"} <= entities[path], path


def test_replay_of_a_missing_log_raises_before_opening_a_sink(tmp_path: Path) -> None:
    with pytest.raises(InputError):
        replay_log_to_rerun(tmp_path / "nope.mcap", rrd_path=tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists()


def test_no_display_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("pipeline.rerun_viewer._listening", lambda port: False)  # a viewer open here takes it
    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert "no display" in (live_viewer_problem() or "")
    with pytest.raises(BoxIntentError, match="no display for a live viewer; use --rrd FILE"):
        RerunSink(spawn=True)
    monkeypatch.setenv("DISPLAY", ":0")
    assert "no display" not in (live_viewer_problem() or "")


@pytest.mark.parametrize("kwargs", [{}, {"spawn": True, "rrd_path": "x.rrd"}])
def test_exactly_one_destination(kwargs: dict) -> None:
    with pytest.raises(ConfigError, match="exactly one"):
        RerunSink(**kwargs)


def test_logging_cost_per_frame(tmp_path: Path) -> None:
    """Measures (and prints) the cost of one frame's detections and tracks calls."""
    frames = [_frame(f) for f in range(200)]
    with RerunSink(rrd_path=tmp_path / "bench.rrd", arena=ARENA) as sink:
        t0 = time.perf_counter()
        for f, (t, dets, _) in enumerate(frames):
            sink.set_time(f, t)
            sink.log_detections(dets * 4)
        t1 = time.perf_counter()
        for f, (t, _, tracks) in enumerate(frames):
            sink.set_time(f, t)
            sink.log_tracks(tracks * 4)
        t2 = time.perf_counter()
    n = len(frames)
    det_us, trk_us = 1e6 * (t1 - t0) / n, 1e6 * (t2 - t1) / n
    print(f"\nrerun: detections {det_us:.0f} us/frame, tracks {trk_us:.0f} us/frame (12 records each)")


def _fake_viewer(tmp_path: Path, script: str) -> Path:
    exe = tmp_path / "rerun"
    exe.write_text("#!/bin/sh\n" + script)
    exe.chmod(0o755)
    return exe


def test_a_viewer_that_cannot_open_its_window_is_an_error_not_a_hang(tmp_path, monkeypatch) -> None:
    # What the real viewer does with a DISPLAY set but no X server behind it.
    said = "Error: winit EventLoopError: Failed to open connection to X server"
    exe = _fake_viewer(tmp_path, f"echo '{said}' >&2\nexit 1\n")
    monkeypatch.setattr("pipeline.rerun_viewer.viewer_executable", lambda: exe)
    monkeypatch.setattr("pipeline.rerun_viewer._listening", lambda port: False)
    monkeypatch.setenv("DISPLAY", ":99")
    t0 = time.monotonic()
    with pytest.raises(BoxIntentError, match=r"exited at start, code 1: Error: winit .*X server; use --rrd FILE"):
        RerunSink(spawn=True)
    assert time.monotonic() - t0 < 5.0


def test_a_viewer_that_never_listens_is_given_up_on(tmp_path, monkeypatch) -> None:
    exe = _fake_viewer(tmp_path, "sleep 30\n")
    monkeypatch.setattr("pipeline.rerun_viewer.viewer_executable", lambda: exe)
    monkeypatch.setattr("pipeline.rerun_viewer._listening", lambda port: False)
    monkeypatch.setattr("pipeline.rerun_viewer.START_TIMEOUT_S", 0.5)
    monkeypatch.setenv("DISPLAY", ":99")
    with pytest.raises(BoxIntentError, match=r"did not start within 0.5 s; use --rrd FILE"):
        RerunSink(spawn=True)


def test_the_viewer_beside_this_python_is_found_off_path(monkeypatch) -> None:
    # A virtual environment's bin/ used without activating it: rerun is not on PATH.
    beside = Path(sys.executable).with_name("rerun")
    if not beside.is_file():
        pytest.skip("rerun-sdk's viewer command is not installed beside this Python")
    monkeypatch.setenv("PATH", "")
    assert viewer_executable() == beside


def test_a_viewer_given_up_on_is_stopped_with_what_it_started(tmp_path, monkeypatch) -> None:
    # `rerun` on PATH is often a wrapper that starts the real viewer: neither may outlive the error.
    pid_file = tmp_path / "child.pid"
    exe = _fake_viewer(tmp_path, f"sleep 60 &\necho $! > {pid_file}\nwait\n")
    monkeypatch.setattr("pipeline.rerun_viewer.viewer_executable", lambda: exe)
    monkeypatch.setattr("pipeline.rerun_viewer._listening", lambda port: False)
    monkeypatch.setattr("pipeline.rerun_viewer.START_TIMEOUT_S", 1.0)
    monkeypatch.setenv("DISPLAY", ":99")
    with pytest.raises(BoxIntentError, match="did not start within"):
        RerunSink(spawn=True)
    child = int(pid_file.read_text())
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and Path(f"/proc/{child}").exists():
        status = Path(f"/proc/{child}/status").read_text() if Path(f"/proc/{child}/status").exists() else ""
        if "zombie" in status:
            break
        time.sleep(0.05)
    assert not Path(f"/proc/{child}").exists() or "zombie" in Path(f"/proc/{child}/status").read_text()


_FROZEN_VIEWER_RUN = """
import socket, sys, threading, warnings
import pipeline.rerun_viewer, pipeline.rerun_sink
from pipeline.rerun_sink import RerunSink

server = socket.socket()
server.bind(("127.0.0.1", 0))
server.listen(50)
port = server.getsockname()[1]
taken = []

def answer(c):
    # HTTP gets its answer, as from a viewer's server; the stream is taken and never answered.
    c.settimeout(0.5)
    try:
        head = c.recv(4)
    except OSError:
        head = b""
    if head == b"GET ":
        c.sendall(b"HTTP/1.1 400 Bad Request\\r\\ncontent-length: 0\\r\\n\\r\\n")
        c.close()
    else:
        taken.append(c)

def serve():
    while True:
        c, _ = server.accept()
        threading.Thread(target=answer, args=(c,), daemon=True).start()

threading.Thread(target=serve, daemon=True).start()
pipeline.rerun_viewer.VIEWER_PORT = port
pipeline.rerun_viewer.VIEWER_URL = f"rerun+http://127.0.0.1:{port}/proxy"
pipeline.rerun_sink.FLUSH_TIMEOUT_S = 0.5
sink = RerunSink(spawn=True)
sink.set_time(0, 0)
sink.rec.log("events", __import__("rerun").TextLog("x" * 100000))
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    sink.close()
print("|".join(str(w.message) for w in caught))
"""


def test_a_viewer_that_freezes_neither_hangs_the_end_of_the_run_nor_its_exit(tmp_path) -> None:
    import subprocess

    script = tmp_path / "frozen.py"
    script.write_text(_FROZEN_VIEWER_RUN)
    env = {**os.environ, "DISPLAY": ":99", "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60, env=env)
    assert result.returncode == 0, result.stderr
    assert "the rerun viewer stopped taking data during the run" in result.stdout
