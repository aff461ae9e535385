"""Perception throughput: bare decode vs decode + detect + track, frames per second.

    python -m tools.bench_perception [--frames 300] [--threads 1] [--video FILE ...]

Without `--video`, renders a 1280x720 and a 640x480 mp4 of one synthetic scene into a
temporary directory (skipped with a message when the renderer is missing). The arena is
calibrated once from the first frames (reported, not part of the per-frame rate).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from pipeline.records import NS_PER_S
from tracking.arena import calibrate_arena
from tracking.detection import BoxDetector, DetectionParams

SIZES: tuple[tuple[int, int], ...] = ((1280, 720), (640, 480))
CALIBRATION_FRAMES = 10


def _frames(path: Path) -> Iterator[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield frame
    finally:
        cap.release()


def decode_fps(path: Path) -> tuple[float, int]:
    """(frames per second, frame count) of reading every frame."""
    start = time.perf_counter()
    n = sum(1 for _ in _frames(path))
    return n / (time.perf_counter() - start), n


def perception_fps(path: Path, *, radius_m: float, track: bool = True) -> tuple[float, float, int, float | None]:
    """(decode+detect(+track) fps, calibration seconds, detections per frame, learned box side px)."""
    cap = cv2.VideoCapture(str(path))
    fps = cap.get(cv2.CAP_PROP_FPS) or 15.0
    head = []
    while len(head) < CALIBRATION_FRAMES:
        ok, frame = cap.read()
        if not ok:
            break
        head.append(frame)
    cap.release()
    start = time.perf_counter()
    arena = calibrate_arena(head, radius_m=radius_m)
    calib_s = time.perf_counter() - start

    detector = BoxDetector(DetectionParams(), arena)
    tracker = _make_tracker() if track else None
    n_det = 0
    start = time.perf_counter()
    n = 0
    for k, frame in enumerate(_frames(path)):
        t_ns = int(round(k * NS_PER_S / fps))
        dets = detector.detect(frame, frame=k, t_ns=t_ns)
        if tracker is not None:
            tracker.update(dets, frame=k, t_ns=t_ns)
        n_det += len(dets)
        n += 1
    rate = n / (time.perf_counter() - start)
    side = detector.single_box_area_px_
    return rate, calib_s, round(n_det / max(n, 1)), None if side is None else float(np.sqrt(side))


def _make_tracker():
    try:
        from tracking.box_tracker import BoxTracker
    except ImportError:
        return None
    return BoxTracker()


def _render_videos(out_dir: Path, *, n_frames: int) -> tuple[list[Path], float, str] | None:
    try:
        from recordings.render import write_video
        from tools.bench_render import bench_scene
    except ImportError as exc:
        print(f"renderer not available ({exc}); pass --video FILE to measure real videos")
        return None
    truth, source = bench_scene(n_frames=n_frames)
    paths = []
    for w, h in SIZES:
        path = out_dir / f"bench_{w}x{h}.mp4"
        write_video(truth, path, size=(w, h), fps=float(truth.rate_hz), progress=False)
        paths.append(path)
    return paths, truth.arena_radius_m, source


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames per rendered video")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (1 = one core)")
    ap.add_argument("--video", type=Path, nargs="*", default=None, help="measure these videos instead")
    ap.add_argument("--arena-radius-m", type=float, default=1.5, help="floor radius for --video files")
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.threads)
    tracked = "detect+track" if _make_tracker() is not None else "detect (no tracker)"
    with tempfile.TemporaryDirectory() as tmp:
        if args.video:
            paths, radius_m, source = list(args.video), args.arena_radius_m, "given videos"
        else:
            made = _render_videos(Path(tmp), n_frames=args.frames)
            if made is None:
                return
            paths, radius_m, source = made
        print(f"source: {source}; OpenCV threads {args.threads}; pipeline: decode+{tracked}")
        print(
            f"{'video':>22} {'frames':>6} {'decode fps':>10} {'+detect fps':>11} {'pipeline fps':>12} "
            f"{'ratio':>6} {'calib s':>7} {'dets/frame':>10} {'box side px':>11}"
        )
        for path in paths:
            dec, n = decode_fps(path)
            det_only, *_ = perception_fps(path, radius_m=radius_m, track=False)
            rate, calib_s, per_frame, side = perception_fps(path, radius_m=radius_m)
            side_txt = "-" if side is None else f"{side:.1f}"
            print(
                f"{path.name:>22} {n:>6} {dec:>10.0f} {det_only:>11.0f} {rate:>12.0f} {rate / dec:>6.2f} "
                f"{calib_s:>7.2f} {per_frame:>10} {side_txt:>11}"
            )


if __name__ == "__main__":
    main()
