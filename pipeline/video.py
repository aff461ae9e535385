"""Video decoding at the edge of the pipeline: OpenCV in, numbered frames with video times out.

Frame times are `index / fps`: container timestamps of user recordings jump or repeat often
enough that the frame index is the only clock every later stage can rely on. Irregular
container timestamps are reported as a warning, not used.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import InputError, refuse_special_file
from pipeline.records import NS_PER_S


@dataclass(frozen=True, slots=True)
class VideoFrame:
    index: int  # 0-based index of the decoded frame
    t_ns: int
    image_bgr: np.ndarray  # (H, W, 3) uint8


@dataclass(frozen=True, slots=True)
class VideoInfo:
    path: Path
    width: int
    height: int
    fps: float
    frame_count: int  # as the container claims; 0 when unknown


class VideoFrameSizeChanged(InputError):
    """The stream changed frame size mid-way; frames before it were processed."""


def probe_video(path: Path, *, fps_override: float | None = None) -> VideoInfo:
    """Open `path`, decode its first frame and return its geometry; InputError for anything unusable."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a directory, expected a video file")
    # A named pipe or a device has no size to check and cannot be seeked, as decoding needs.
    refuse_special_file(path, "a video file")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: file is empty (0 bytes)")
    try:
        # OpenCV reports an unreadable file as one it cannot decode: say which it is.
        with path.open("rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputError(f"{path}: not a video OpenCV can decode")
        ok, image = cap.read()
        if not ok or image is None:
            raise InputError(f"{path}: no decodable video frame")
        # FFmpeg opens a PNG or JPEG as a one-frame "video": no motion, so no pushes or goals. A raw
        # MJPEG stream also starts like a JPEG, but has a second frame.
        if cv2.haveImageReader(str(path)) and not cap.grab():
            raise InputError(f"{path}: a still image, not a video")
        fps = fps_override if fps_override else float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        if not math.isfinite(fps) or fps <= 0 or fps > 1000:
            raise InputError(f"{path}: frame rate unknown ({fps}); pass --fps")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        h, w = image.shape[:2]
        return VideoInfo(path=path, width=int(w), height=int(h), fps=fps, frame_count=max(count, 0))
    finally:
        cap.release()


def read_frames(
    info: VideoInfo, *, start_frame: int = 0, max_frames: int | None = None, quiet: bool = False
) -> Iterator[VideoFrame]:
    """Yield decoded frames in order. Call `probe_video` first.

    A stream that ends before the container's frame count warns (truncated file) and stops;
    a frame of another size raises `VideoFrameSizeChanged` after all earlier frames were yielded.
    `quiet`: no warning about the stream (its end, its timestamps), for the looks at the first frames
    made before a run (calibration), which leave them to the run's own read: said once, not per look.
    """
    cap = cv2.VideoCapture(str(info.path))
    if not cap.isOpened():
        raise InputError(f"{info.path}: not a video OpenCV can decode")
    try:
        if start_frame:
            cap.set(cv2.CAP_PROP_POS_FRAMES, start_frame)
        index = start_frame
        last_pos_ms = -math.inf
        irregular = 0
        while max_frames is None or index - start_frame < max_frames:
            ok, image = cap.read()
            if not ok or image is None:
                break
            if image.shape[0] != info.height or image.shape[1] != info.width:
                raise VideoFrameSizeChanged(
                    f"{info.path}: frame {index} is {image.shape[1]}x{image.shape[0]}, "
                    f"the stream started at {info.width}x{info.height}; stopped there"
                )
            pos_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC) or 0.0)
            # A gap of more than two frame periods is a jump (dropped frames or an edited stream).
            if index > start_frame and not 0.0 < pos_ms - last_pos_ms <= 2000.0 / info.fps:
                irregular += 1
            last_pos_ms = pos_ms
            yield VideoFrame(index=index, t_ns=int(round(index * NS_PER_S / info.fps)), image_bgr=image)
            index += 1
        if quiet:
            return
        decoded = index - start_frame
        expected = info.frame_count - start_frame
        # A --max-frames limit the stream did not reach still means the file ended early.
        if (max_frames is None or decoded < max_frames) and info.frame_count and decoded < expected - 1:
            warnings.warn(
                f"{info.path}: video ended after {decoded} of {expected} frames (truncated file?); "
                "outputs cover the decoded part",
                stacklevel=2,
            )
        if irregular:
            warnings.warn(
                f"{info.path}: {irregular} container timestamps repeat, go backwards or jump; "
                "frame times use index / fps",
                stacklevel=2,
            )
    finally:
        cap.release()
