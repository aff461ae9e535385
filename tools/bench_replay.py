"""Replay speed: `replay --from detections` vs re-processing the video, on the same rendered scene.

    python -m tools.bench_replay [--seconds 60] [--size 640x480,1280x720] [--repeat 1]

`process` runs twice per frame size: without camera images in its log, and with them at its
default rate (one JPEG per observation: what a user re-running the video pays). Each log is
replayed from its detections; a line per run gives the ratio of the wall times (target: replay
at least 20x faster) and whether the replay's outputs equal the run's: the CSV files byte for
byte and the MCAP record channels message for message. The replay's own per-frame cost is
printed too: it does not depend on the frame size, the video's does. The ratio of CPU times is
printed beside the wall-clock one: it is not skewed by other programs sharing the machine
(process decodes with several threads, so it can exceed the wall-clock ratio). With `--repeat N` each
time is the fastest of N runs (the machine may be busy); a short run of both is made first, so
that imports and first-call set-up are charged to neither.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

RECORD_TOPICS = ("/tracks", "/pushes", "/pushes/active", "/features", "/intent", "/detections")
CSV_FILES = ("tracks.csv", "pushes.csv", "timeline.csv")


def bench(*, seconds: float, size: tuple[int, int], fps: float, seed: int, repeat: int = 1) -> list[dict]:
    """One result per `process` variant (no images, default images) on one rendered scene."""
    from pipeline.process import process_video
    from pipeline.replay import replay_log
    from recordings.render import write_video
    from recordings.simulator import simulate_scene
    from tools.bench_render import window

    results = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        truth = simulate_scene(seed=seed, goals=max(1, int(seconds // 60) + 1), rate_hz=fps)
        n = min(truth.n_frames, int(seconds * fps))
        video = tmp / "scene.mp4"
        write_video(window(truth, 0, n), video, size=size, fps=fps, seed=seed, progress=False)
        # Imports and first-call set-up are paid before timing, so neither run is charged with them.
        process_video(video, out_dir=tmp / "warm", progress=False, max_frames=min(n, 45))
        replay_log(tmp / "warm" / "run.mcap", start="detections", out_dir=tmp / "warm_replay", quiet=True)
        for images, log_images_every in (("no images", 0), ("images", None)):
            run_dir, replay_dir = tmp / f"run_{log_images_every}", tmp / f"replay_{log_images_every}"
            t_full, cpu_full = _best(repeat, lambda d=run_dir, e=log_images_every: process_video(
                video, out_dir=d, log_images_every=e, progress=False, force=True))
            t_replay, cpu_replay = _best(repeat, lambda d=run_dir, r=replay_dir: replay_log(
                d / "run.mcap", start="detections", out_dir=r, quiet=True, force=True))
            results.append({
                "images": images, "frames": n, "process_s": t_full, "replay_s": t_replay,
                "speedup": t_full / t_replay, "cpu_speedup": cpu_full / cpu_replay,
                "identical": _same_outputs(run_dir, replay_dir),
            })
    return results


def _best(repeat: int, job) -> tuple[float, float]:
    """Fastest wall time and fastest CPU time (this process, all threads) of `repeat` runs, seconds."""
    wall, cpu = [], []
    for _ in range(max(1, repeat)):
        t0, c0 = time.perf_counter(), time.process_time()
        job()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def _same_outputs(a: Path, b: Path) -> bool:
    from pipeline.mcap_read import read_log

    if any((a / f).read_bytes() != (b / f).read_bytes() for f in CSV_FILES):
        return False
    for topic in RECORD_TOPICS:
        src = [(m.t_ns, m.frame, m.data) for m in read_log(a / "run.mcap", topics=[topic])]
        dst = [(m.t_ns, m.frame, m.data) for m in read_log(b / "run.mcap", topics=[topic])]
        if src != dst:
            return False
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--size", default="640x480,1280x720", help="WxH, or several separated by commas")
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--repeat", type=int, default=1, help="time each run N times, keep the fastest")
    args = ap.parse_args(argv)
    for size in args.size.split(","):
        w, h = (int(v) for v in size.strip().split("x"))
        for r in bench(seconds=args.seconds, size=(w, h), fps=args.fps, seed=args.seed, repeat=args.repeat):
            print(
                f"replay-from-detections vs process ({r['frames']} frames {w}x{h}, {r['images']}): "
                f"process {r['process_s']:.2f} s, replay {r['replay_s']:.2f} s "
                f"({1e3 * r['replay_s'] / max(r['frames'], 1):.2f} ms/frame) -> {r['speedup']:.1f}x faster "
                f"(target >= 20x; CPU time {r['cpu_speedup']:.1f}x); outputs identical: {r['identical']}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
