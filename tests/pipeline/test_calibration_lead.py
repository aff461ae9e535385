"""Arena calibration of a recording that starts on blank frames (the camera starting, a cut-in)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.config import PipelineConfig
from pipeline.errors import InputError
from pipeline.process import calibrate
from pipeline.video import probe_video
from tests.tracking.test_arena import draw_arena
from tracking.arena import is_blank_frame

SIZE = (320, 240)
CIRCLE = (166.0, 118.0, 92.0)
FPS = 10.0


def _write(path: Path, frames: list[np.ndarray]) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, SIZE)
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    return path


def _blank(level: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noisy = level + rng.normal(0.0, 3.0, (SIZE[1], SIZE[0], 3))
    return np.clip(noisy, 0, 255).astype(np.uint8)


def test_blank_frames_are_told_from_a_dark_scene():
    assert is_blank_frame(np.zeros((SIZE[1], SIZE[0], 3), np.uint8))
    assert is_blank_frame(_blank(128, 1))  # grey with sensor noise
    scene = draw_arena(SIZE, CIRCLE)
    assert not is_blank_frame(scene)
    assert not is_blank_frame((scene * 0.4).astype(np.uint8))  # a dark exposure still shows the arena


@pytest.mark.parametrize("level", [0, 128])
def test_calibration_skips_a_blank_lead_in(tmp_path, level):
    # 1.5 s of black or grey, then the scene: the first two seconds' median is the blank frame.
    lead = [_blank(level, k) for k in range(15)]
    scene = [draw_arena(SIZE, CIRCLE, seed=k) for k in range(25)]
    info = probe_video(_write(tmp_path / "lead.avi", lead + scene))
    cal = calibrate(info, arena_px=None, arena_radius_m=1.5, config=PipelineConfig.defaults())
    assert abs(cal.cx_px - CIRCLE[0]) < 2 and abs(cal.cy_px - CIRCLE[1]) < 2 and abs(cal.r_px - CIRCLE[2]) < 2


def test_a_video_of_blank_frames_is_refused_with_the_reason(tmp_path):
    info = probe_video(_write(tmp_path / "black.avi", [_blank(0, k) for k in range(30)]))
    with pytest.raises(InputError, match=r"first 30 frames \(3\.0 s\) are blank.*--arena-px"):
        calibrate(info, arena_px=None, arena_radius_m=1.5, config=PipelineConfig.defaults())


def test_eval_tracking_names_the_scene_whose_arena_is_not_found(tmp_path, short_scene):
    from tests.conftest import assert_user_error, run_cli

    scene = tmp_path / "blank scene"
    scene.mkdir()
    (scene / "truth.json").write_bytes((short_scene / "truth.json").read_bytes())
    writer = cv2.VideoWriter(str(scene / "scene.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (640, 480))
    for _ in range(20):
        writer.write(np.zeros((480, 640, 3), np.uint8))
    writer.release()
    last = assert_user_error(run_cli("eval-tracking", str(scene), "--quiet"), "eval-tracking", "blank scene", "blank")
    assert "--arena-px" not in last  # eval-tracking has no such flag


def _copy_with_lead_in(src: Path, dst: Path, lead_frames: int, level: int) -> Path:
    """`src` re-encoded as MJPG by OpenCV's own encoder after `lead_frames` uniform frames of `level`:
    each frame is coded on its own at one quality (FFmpeg's MJPG rate control would code the scene's first
    frame after a lead-in differently), so the scene's frames decode the same in every copy."""
    from pipeline.video import read_frames

    info = probe_video(src)
    writer = cv2.VideoWriter(
        str(dst), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*"MJPG"), info.fps, (info.width, info.height)
    )
    assert writer.isOpened()
    for _ in range(lead_frames):
        writer.write(np.full((info.height, info.width, 3), level, np.uint8))
    for vf in read_frames(info, quiet=True):
        writer.write(vf.image_bgr)
    writer.release()
    return dst


def _csv_rows(path: Path) -> list[dict[str, str]]:
    import csv

    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_long_blank_lead_in_gives_the_same_side_floor_tracks_and_pushes_later(tmp_path, short_scene):
    # Longer than the frames the box side, the floor's colour and the box counts are learned from: each
    # learner must start where the scene does, so the run is the plain video's, later by the lead-in.
    from pipeline.process import process_video, scene_detector

    lead, level = 75, 128  # 5 s at 15 fps of grey: lit, as a floor would be
    plain = _copy_with_lead_in(short_scene / "scene.mp4", tmp_path / "plain.avi", 0, level)
    late = _copy_with_lead_in(short_scene / "scene.mp4", tmp_path / "late.avi", lead, level)
    config = PipelineConfig.defaults()
    fitted = []
    for video in (plain, late):
        info = probe_video(video)
        arena = calibrate(info, arena_px=None, arena_radius_m=1.5, config=config)
        detector, side_m = scene_detector(info, arena, config)
        fitted.append((side_m, detector.floor_bgr_))
        process_video(video, out_dir=tmp_path / video.stem, progress=False, write_mcap=False)
    assert fitted[0][0] is not None and fitted[1] == fitted[0]
    dt = lead / probe_video(late).fps
    plain_pushes, late_pushes = (_csv_rows(tmp_path / name / "pushes.csv") for name in ("plain", "late"))
    assert len(plain_pushes) >= 2 and len(late_pushes) == len(plain_pushes)
    for a, b in zip(plain_pushes, late_pushes, strict=True):
        assert (a["track_id"], a["x_end_m"], a["y_end_m"]) == (b["track_id"], b["x_end_m"], b["y_end_m"])
        assert float(b["t_end_s"]) - float(a["t_end_s"]) == pytest.approx(dt, abs=2e-3)
    plain_tracks, late_tracks = (_csv_rows(tmp_path / name / "tracks.csv") for name in ("plain", "late"))
    assert all(int(r["frame"]) >= lead for r in late_tracks)
    key = ("track_id", "color", "x_m", "y_m")
    assert [tuple(r[k] for k in key) for r in late_tracks] == [tuple(r[k] for k in key) for r in plain_tracks]
    # With no box in view the model has nothing to weigh: the lead-in reads the chain's start distribution,
    # and the goal is read from the first boxes on exactly as in the plain video.
    from pipeline.model_io import load_model

    probs = ("p_to_line", "p_to_wall", "p_to_groups")
    plain_tl, late_tl = (_csv_rows(tmp_path / name / "timeline.csv") for name in ("plain", "late"))
    n_lead = round(dt * config.features.rate_hz)
    assert len(late_tl) == len(plain_tl) + n_lead
    pi = load_model(None, config).pi_
    start = np.exp(pi - pi.max()) / np.exp(pi - pi.max()).sum()
    for row in late_tl[:n_lead]:
        assert [float(row[k]) for k in probs] == pytest.approx(start.tolist(), abs=1e-6)
    for a, b in zip(plain_tl, late_tl[n_lead:], strict=True):
        assert (a["label"], *(a[k] for k in probs)) == (b["label"], *(b[k] for k in probs))
        assert float(b["t_s"]) - float(a["t_s"]) == pytest.approx(dt, abs=1e-6)
