"""Replay speed: `replay --from detections` vs re-processing the video, on the same rendered scene.

    python -m tools.bench_replay [--seconds 60] [--size 640x480,1280x720]

Both runs write the same outputs (CSV + MCAP, no images logged); the figure is the ratio of
their wall times (target: replay at least 20x faster), one line per frame size. The replay's
own per-frame cost is printed too: it does not depend on the frame size, the video's does.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def bench(*, seconds: float, size: tuple[int, int], fps: float, seed: int) -> dict:
    from pipeline.process import process_video
    from pipeline.replay import replay_log
    from recordings.render import write_video
    from recordings.simulator import simulate_scene

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        truth = simulate_scene(seed=seed, goals=max(1, int(seconds // 60) + 1), rate_hz=fps)
        n = min(truth.n_frames, int(seconds * fps))
        video = tmp / "scene.mp4"
        write_video(_trim(truth, n), video, size=size, fps=fps, seed=seed, progress=False)
        t0 = time.perf_counter()
        process_video(video, out_dir=tmp / "full", log_images_every=0, progress=False)
        t_full = time.perf_counter() - t0
        t0 = time.perf_counter()
        replay_log(tmp / "full" / "run.mcap", start="detections", out_dir=tmp / "replay", quiet=True)
        t_replay = time.perf_counter() - t0
        same = all(
            (tmp / "full" / f).read_bytes() == (tmp / "replay" / f).read_bytes()
            for f in ("tracks.csv", "pushes.csv", "timeline.csv")
        )
    return {"frames": n, "process_s": t_full, "replay_s": t_replay, "speedup": t_full / t_replay, "identical": same}


def _trim(truth, n: int):
    import dataclasses

    per_frame = (
        "t_s",
        "box_xy_m",
        "box_angle_rad",
        "person_xy_m",
        "person_heading_rad",
        "person_target_box",
        "pushing",
        "goal_index",
    )
    return dataclasses.replace(truth, **{k: getattr(truth, k)[:n] for k in per_frame})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--size", default="640x480,1280x720", help="WxH, or several separated by commas")
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args(argv)
    for size in args.size.split(","):
        w, h = (int(v) for v in size.strip().split("x"))
        r = bench(seconds=args.seconds, size=(w, h), fps=args.fps, seed=args.seed)
        print(
            f"replay-from-detections vs process ({r['frames']} frames {w}x{h}): process {r['process_s']:.2f} s, "
            f"replay {r['replay_s']:.2f} s ({1e3 * r['replay_s'] / max(r['frames'], 1):.2f} ms/frame) -> "
            f"{r['speedup']:.1f}x faster (target >= 20x); outputs identical: {r['identical']}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
