"""Peak memory and throughput of `boxintent process` against video length.

    python -m tools.bench_memory [--minutes 3 10 30] [--cache DIR]

Renders one 640x480 scene per length (cached in --cache), runs `process` on each in its own
subprocess and reads that child's peak RSS from the kernel (os.wait4). A pipeline whose memory
is flat keeps every peak within 10% of the shortest run's.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FPS = 15.0
SIZE = (640, 480)
SECONDS_PER_GOAL = 70.0  # typical simulated goal with 4 boxes per colour


def render(minutes: float, cache: Path, seed: int) -> Path:
    from recordings.render import write_video
    from recordings.simulator import simulate_scene
    from tools.bench_render import window

    path = cache / f"long_{minutes:g}min.mp4"
    if path.is_file():
        return path
    n = int(minutes * 60 * FPS)
    goals = int(minutes * 60 / SECONDS_PER_GOAL) + 2
    truth = simulate_scene(seed=seed, goals=goals, rate_hz=FPS)
    while truth.n_frames < n:  # rare: a scene of quick goals; add goals until long enough
        goals += 3
        truth = simulate_scene(seed=seed, goals=goals, rate_hz=FPS)
    write_video(window(truth, 0, n), path, size=SIZE, fps=FPS, seed=seed, progress=True)
    return path


def run_process(video: Path, out_dir: Path, *, max_frames: int | None = None) -> tuple[float, float, int]:
    """(peak RSS MiB, wall s, frames) of one `process` run in a fresh interpreter."""
    cmd = [sys.executable, "-m", "pipeline.cli", "process", str(video), "--out", str(out_dir), "--quiet", "--force"]
    if max_frames is not None:
        cmd += ["--max-frames", str(max_frames)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"process failed on {video}: {proc.stderr.read().decode()[-500:]}")
    frames = sum(1 for _ in (out_dir / "tracks.csv").open()) - 1
    return usage.ru_maxrss / 1024.0, wall, frames


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[3.0, 10.0, 30.0])
    ap.add_argument("--cache", type=Path, default=None, help="folder to keep rendered videos between runs")
    ap.add_argument("--seed", type=int, default=21)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        cache = args.cache or Path(tmp)
        cache.mkdir(parents=True, exist_ok=True)
        rows = []
        startup_s = None
        for minutes in args.minutes:
            video = render(minutes, cache, args.seed)
            if startup_s is None:
                # Start-up (imports, model, arena calibration) is paid once per run, not per frame.
                startup_s = run_process(video, Path(tmp) / "startup", max_frames=int(FPS))[1]
            rss, wall, _ = run_process(video, Path(tmp) / f"out_{minutes:g}")
            frames = int(minutes * 60 * FPS)
            rows.append((minutes, rss, wall, frames / max(wall - startup_s, 1e-9)))
            print(
                f"{minutes:5g} min ({frames} frames): peak RSS {rss:7.1f} MiB, {rows[-1][3]:6.1f} frames/s "
                f"(wall {wall:.1f} s, start-up {startup_s:.1f} s excluded)"
            )
    base_rss, base_fps = rows[0][1], rows[0][3]
    for minutes, rss, _, fps in rows[1:]:
        print(
            f"{minutes:g} min vs {rows[0][0]:g} min: peak RSS ratio {rss / base_rss:.3f} (target within 1.10), "
            f"throughput ratio {fps / base_fps:.3f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
