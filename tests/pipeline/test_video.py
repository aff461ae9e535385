import warnings

import cv2
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.video import VideoFrameSizeChanged, probe_video, read_frames


def _write(path, frames, fps=15.0, fourcc="MJPG"):
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()


def _frames(n, w=64, h=48):
    return [np.full((h, w, 3), (i * 7) % 255, np.uint8) for i in range(n)]


def test_reads_every_frame_with_index_times(tmp_path):
    path = tmp_path / "v.avi"
    _write(path, _frames(20), fps=10.0)
    info = probe_video(path)
    assert (info.width, info.height, info.fps) == (64, 48, 10.0)
    frames = list(read_frames(info))
    assert [f.index for f in frames] == list(range(20))
    assert [f.t_ns for f in frames] == [k * 100_000_000 for k in range(20)]


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: None, "no such file"),
        (lambda p: p.mkdir(), "is a directory"),
        (lambda p: p.write_bytes(b""), "empty"),
        (lambda p: p.write_text("not a video at all\n" * 50), "decode"),
        # A PNG or a JPEG, even named .mp4: FFmpeg would decode it as a one-frame video.
        (lambda p: cv2.imwrite(str(p.with_suffix(".png")), np.full((48, 64, 3), 90, np.uint8))
         and p.with_suffix(".png").rename(p), "still image"),
        (lambda p: p.write_bytes(cv2.imencode(".jpg", np.full((48, 64, 3), 90, np.uint8))[1].tobytes()),
         "still image"),
    ],
)
def test_bad_inputs_raise_one_line_errors(tmp_path, make, message):
    path = tmp_path / "clip.mp4"
    make(path)
    with pytest.raises(InputError, match=message) as err:
        probe_video(path)
    assert "\n" not in str(err.value)


def test_truncated_file_yields_decodable_prefix_and_warns(tmp_path):
    path = tmp_path / "v.avi"
    rng = np.random.default_rng(0)
    _write(path, [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(40)])
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    info = probe_video(cut)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frames = list(read_frames(info))
    assert 0 < len(frames) < 40
    if info.frame_count > len(frames) + 1:
        assert any("truncated" in str(w.message) for w in caught)


def test_frame_size_change_stops_after_earlier_frames(tmp_path, monkeypatch):
    path = tmp_path / "v.avi"
    _write(path, _frames(6))
    info = probe_video(path)
    real_read = cv2.VideoCapture.read
    calls = {"n": 0}

    def read(self):
        ok, img = real_read(self)
        calls["n"] += 1
        if ok and calls["n"] == 4:
            img = cv2.resize(img, (32, 24))
        return ok, img

    monkeypatch.setattr(cv2.VideoCapture, "read", read)
    got = []
    with pytest.raises(VideoFrameSizeChanged, match="frame 3"):
        for f in read_frames(info):
            got.append(f.index)
    assert got == [0, 1, 2]
