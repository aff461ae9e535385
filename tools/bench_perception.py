"""Perception throughput: bare decode vs decode + detect + track, frames per second.

    python -m tools.bench_perception [--frames 300] [--threads 1] [--repeats 3] [--video FILE ...]

Without `--video`, renders a 1280x720 and a 640x480 mp4 of one synthetic scene's start into a
temporary directory (skipped with a message when the renderer is missing), and a 1280x720 clip
of the same scene ending where its first to-groups goal is finished: the start has no touching
boxes, the clip has merged blobs to split, which cost the detector more. OpenCV, BLAS and the
video decoder (FFmpeg, whose threads `cv2.setNumThreads` does not limit) are limited to `--threads`
threads, and the process to as many CPUs where the OS allows it (1 = one core: the decoder's
threads then neither add their own overhead to the decode rate nor run beside the pipeline on
another core). Each video is measured `--repeats` times
(decode, decode+detect and decode+detect+track interleaved) and the fastest run of each is
kept. Rates are given twice: from wall-clock time, and from the process's CPU time, which
is what one core can do and is not skewed by other programs sharing the machine. The arena
is calibrated once from the first frames (reported, not part of the per-frame rate).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from pipeline.records import NS_PER_S, ArenaCalibration
from tracking.arena import calibrate_arena
from tracking.detection import BoxDetector, DetectionParams

SIZES: tuple[tuple[int, int], ...] = ((1280, 720), (640, 480))
CALIBRATION_FRAMES = 10
TARGET_RATIO = 0.5
GROUPS_PREFIX = "bench_groups_"  # the clip that ends a to-groups goal: merged blobs to split


@dataclass(frozen=True, slots=True)
class Rate:
    """Frames handled and the wall-clock and CPU seconds they took."""

    frames: int
    wall_s: float
    cpu_s: float

    @property
    def wall_fps(self) -> float:
        return self.frames / max(self.wall_s, 1e-12)

    @property
    def cpu_fps(self) -> float:
        return self.frames / max(self.cpu_s, 1e-12)


@dataclass(frozen=True, slots=True)
class PipelineRun:
    """One pass of decode + detect (+ track): the whole loop's rate and the CPU ms per frame of each stage."""

    rate: Rate
    detect_ms: float
    track_ms: float
    dets_per_frame: float
    box_side_px: float | None


def _open(path: Path, threads: int) -> cv2.VideoCapture:
    """The video opened with its decoder (FFmpeg, whose threads `cv2.setNumThreads` does not reach)
    limited to `threads` threads; 0 leaves the decoder's default."""
    if threads > 0:
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_N_THREADS, threads])
        if cap.isOpened():
            return cap
    return cv2.VideoCapture(str(path))


def _frames(path: Path, threads: int) -> Iterator[np.ndarray]:
    cap = _open(path, threads)
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield frame
    finally:
        cap.release()


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float], frames: int) -> Rate:
    wall, cpu = _clock()
    return Rate(frames=frames, wall_s=wall - start[0], cpu_s=cpu - start[1])


def decode_rate(path: Path, *, threads: int) -> Rate:
    """Rate of reading every frame and nothing else."""
    start = _clock()
    n = sum(1 for _ in _frames(path, threads))
    return _since(start, n)


def calibrate(path: Path, *, radius_m: float, threads: int) -> tuple[ArenaCalibration, float]:
    """Arena calibration from the first frames, and the seconds it took."""
    head = []
    for frame in _frames(path, threads):
        head.append(frame)
        if len(head) >= CALIBRATION_FRAMES:
            break
    start = time.perf_counter()
    arena = calibrate_arena(head, radius_m=radius_m)
    return arena, time.perf_counter() - start


def pipeline_rate(path: Path, *, arena: ArenaCalibration, fps: float, track: bool, threads: int) -> PipelineRun:
    """Decode + detect, and track when `track`, every frame of `path`."""
    detector = BoxDetector(DetectionParams(), arena)
    tracker = _make_tracker() if track else None
    n_det = 0
    n = 0
    detect_cpu = 0.0
    track_cpu = 0.0
    start = _clock()
    for k, frame in enumerate(_frames(path, threads)):
        t_ns = int(round(k * NS_PER_S / fps))
        c0 = time.process_time()
        dets = detector.detect(frame, frame=k, t_ns=t_ns)
        c1 = time.process_time()
        detect_cpu += c1 - c0
        if tracker is not None:
            tracker.update_frames(dets, frame=k, t_ns=t_ns)
            track_cpu += time.process_time() - c1
        n_det += len(dets)
        n += 1
    if tracker is not None:
        c0 = time.process_time()
        tracker.flush()
        track_cpu += time.process_time() - c0
    rate = _since(start, n)
    area = detector.single_box_area_px_
    return PipelineRun(
        rate=rate,
        detect_ms=1e3 * detect_cpu / max(n, 1),
        track_ms=1e3 * track_cpu / max(n, 1),
        dets_per_frame=n_det / max(n, 1),
        box_side_px=None if area is None else float(np.sqrt(area)),
    )


def _make_tracker():
    try:
        from tracking.box_tracker import BoxTracker
    except ImportError:
        return None
    return BoxTracker()


def _fastest(rates: list[Rate]) -> Rate:
    return Rate(
        frames=rates[0].frames, wall_s=min(r.wall_s for r in rates), cpu_s=min(r.cpu_s for r in rates)
    )


def _fastest_run(runs: list[PipelineRun]) -> PipelineRun:
    best = min(runs, key=lambda r: r.rate.cpu_s)
    return PipelineRun(
        rate=_fastest([r.rate for r in runs]),
        detect_ms=min(r.detect_ms for r in runs),
        track_ms=min(r.track_ms for r in runs),
        dets_per_frame=best.dets_per_frame,
        box_side_px=best.box_side_px,
    )


def measure(
    path: Path, *, radius_m: float, repeats: int, threads: int = 1
) -> tuple[Rate, PipelineRun, PipelineRun, float]:
    """(decode, decode+detect, decode+detect+track, calibration seconds), fastest of `repeats`; the
    decoder limited to `threads` threads."""
    arena, calib_s = calibrate(path, radius_m=radius_m, threads=threads)
    cap = _open(path, threads)
    fps = cap.get(cv2.CAP_PROP_FPS) or 15.0
    cap.release()
    dec, det, full = [], [], []
    for _ in range(repeats):
        dec.append(decode_rate(path, threads=threads))
        det.append(pipeline_rate(path, arena=arena, fps=fps, track=False, threads=threads))
        full.append(pipeline_rate(path, arena=arena, fps=fps, track=True, threads=threads))
    return _fastest(dec), _fastest_run(det), _fastest_run(full), calib_s


def _render_videos(out_dir: Path, *, n_frames: int) -> tuple[list[Path], float, str] | None:
    try:
        from recordings.render import write_video
        from tools.bench_render import bench_scene, grouped_clip
    except ImportError as exc:
        print(f"renderer not available ({exc}); pass --video FILE to measure real videos")
        return None
    truth, source = bench_scene(n_frames=n_frames)
    paths = []
    for w, h in SIZES:
        path = out_dir / f"bench_{w}x{h}.mp4"
        write_video(truth, path, size=(w, h), fps=float(truth.rate_hz), progress=False)
        paths.append(path)
    groups = grouped_clip(n_frames=n_frames)
    if groups is None:
        print("no groups clip: the simulated scene (or its to-groups goal) is not available")
    else:
        w, h = SIZES[0]
        path = out_dir / f"{GROUPS_PREFIX}{w}x{h}.mp4"
        write_video(groups, path, size=(w, h), fps=float(groups.rate_hz), progress=False)
        paths.append(path)
    return paths, truth.arena_radius_m, source


def _table(rows: list[tuple[str, int, Rate, PipelineRun, PipelineRun, float]], clock: str) -> list[str]:
    lines = [
        f"{clock} clock:",
        f"{'video':>22} {'frames':>6} {'decode fps':>10} {'+detect fps':>11} {'+track fps':>10} {'ratio':>6}",
    ]
    for name, n, dec, det, full, _ in rows:
        rates = [getattr(r, f"{clock}_fps") for r in (dec, det.rate, full.rate)]
        lines.append(
            f"{name:>22} {n:>6} {rates[0]:>10.0f} {rates[1]:>11.0f} {rates[2]:>10.0f} {rates[2] / rates[0]:>6.2f}"
        )
    return lines


def _pin_to_cores(n: int) -> str:
    """Restrict the process to its first `n` allowed CPUs where the OS allows it; says which."""
    try:
        allowed = sorted(os.sched_getaffinity(0))
        chosen = allowed[: max(1, n)]
        os.sched_setaffinity(0, chosen)
    except (AttributeError, OSError):  # not Linux, or not permitted: any core
        return "any core"
    return f"CPU {','.join(map(str, chosen))}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames per rendered video")
    ap.add_argument(
        "--threads", type=int, default=1,
        help="threads of OpenCV, BLAS and the video decoder, and CPUs the process may run on (1 = one core)",
    )
    ap.add_argument("--repeats", type=int, default=3, help="measurements per video; the fastest is kept")
    ap.add_argument("--video", type=Path, nargs="*", default=None, help="measure these videos instead")
    ap.add_argument("--arena-radius-m", type=float, default=1.5, help="floor radius for --video files")
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.threads)
    cores = _pin_to_cores(args.threads)
    tracked = "detect+track" if _make_tracker() is not None else "detect (no tracker)"
    with tempfile.TemporaryDirectory() as tmp, threadpool_limits(limits=args.threads):
        if args.video:
            paths, radius_m, source = list(args.video), args.arena_radius_m, "given videos"
        else:
            made = _render_videos(Path(tmp), n_frames=args.frames)
            if made is None:
                return
            paths, radius_m, source = made
        print(
            f"source: {source}; OpenCV, BLAS and decoder threads {args.threads}, on {cores}; "
            f"pipeline: decode+{tracked}; fastest of {args.repeats}"
        )
        rows = []
        for path in paths:
            repeats = max(1, args.repeats)
            dec, det, full, calib_s = measure(path, radius_m=radius_m, repeats=repeats, threads=args.threads)
            rows.append((path.name, dec.frames, dec, det, full, calib_s))
        for clock in ("wall", "cpu"):
            print("\n".join(_table(rows, clock)))
        print("per-frame CPU cost:")
        print(
            f"{'video':>22} {'decode ms':>9} {'detect ms':>9} {'track ms':>8} {'dets/frame':>10} "
            f"{'box side px':>11} {'calib s':>7}"
        )
        for name, n, dec, det, full, calib_s in rows:
            side = "-" if full.box_side_px is None else f"{full.box_side_px:.1f}"
            print(
                f"{name:>22} {1e3 * dec.cpu_s / max(n, 1):>9.3f} {det.detect_ms:>9.3f} {full.track_ms:>8.3f} "
                f"{full.dets_per_frame:>10.1f} {side:>11} {calib_s:>7.2f}"
            )
        for row in [rows[0], *(r for r in rows[1:] if r[0].startswith(GROUPS_PREFIX))]:
            ratio = row[4].rate.cpu_fps / row[2].cpu_fps
            verdict = "meets" if ratio >= TARGET_RATIO else "misses"
            print(f"{row[0]}: decode+detect+track / decode = {ratio:.2f} (CPU clock), {verdict} the "
                  f"{TARGET_RATIO:.1f}x target")


if __name__ == "__main__":
    main()
