"""Renderer throughput: render-only and render+encode frames per second at 640x480 and 1280x720.

    python -m tools.bench_render [--frames 150] [--threads 1]

Uses a simulated scene when `recordings.simulator` is available, otherwise a hand-built one
(twelve boxes, a person walking round the arena and pushing every few seconds).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from recordings.render import SceneRenderer, write_video
from recordings.truth import BoxSpec, GoalSegment, SceneTruth

SIZES: tuple[tuple[int, int], ...] = ((640, 480), (1280, 720))


def hand_built_scene(*, n_frames: int, rate_hz: float = 15.0, radius_m: float = 1.5) -> SceneTruth:
    """Twelve static-ish boxes on a ring and a person circling inside it, pushing now and then."""
    n = 12
    t_s = np.arange(n_frames) / rate_hz
    ring = 2 * math.pi * np.arange(n) / n
    base = 0.55 * radius_m * np.column_stack((np.cos(ring), np.sin(ring)))
    box_xy = np.repeat(base[None], n_frames, axis=0)
    box_xy[:, 0] += np.outer(np.clip(t_s - 1.0, 0.0, 2.0) * 0.1, [-1.0, 0.0])
    phase = 0.4 * t_s
    person = 0.35 * radius_m * np.column_stack((np.cos(phase), np.sin(phase)))
    heading = phase + math.pi / 2
    pushing = (t_s % 4.0) < 1.5
    return SceneTruth(
        seed=0,
        rate_hz=rate_hz,
        arena_radius_m=radius_m,
        wall_thickness_m=0.04 * radius_m,
        boxes=[BoxSpec(i, ("red", "green", "blue")[i % 3], 0.1 * radius_m) for i in range(n)],
        t_s=t_s,
        box_xy_m=box_xy,
        box_angle_rad=np.tile(ring * 0.3, (n_frames, 1)),
        person_xy_m=person,
        person_heading_rad=heading,
        person_target_box=np.zeros(n_frames, dtype=int),
        pushing=pushing,
        goal_index=np.zeros(n_frames, dtype=int),
        goal_segments=[GoalSegment("to-line", 0.0, float(t_s[-1]), 1.0)],
        pushes=[],
    )


def bench_scene(*, n_frames: int) -> tuple[SceneTruth, str]:
    """A scene of at least `n_frames` frames (trimmed), and where it came from."""
    try:
        from recordings.simulator import simulate_scene
    except ImportError:
        return hand_built_scene(n_frames=n_frames), "hand-built"
    try:
        truth = simulate_scene(seed=0, rate_hz=15.0)
    except Exception as exc:  # a benchmark should still measure the renderer if simulation fails
        return hand_built_scene(n_frames=n_frames), f"hand-built (simulator failed: {exc})"
    if truth.n_frames < n_frames:
        return hand_built_scene(n_frames=n_frames), "hand-built (simulated scene too short)"
    return window(truth, 0, n_frames), "simulator"


def grouped_clip(*, n_frames: int) -> SceneTruth | None:
    """The `n_frames` frames of the simulated scene that end where its first to-groups goal is
    finished: touching same-colour boxes, whose merged blobs the detector splits (the scene's
    start, which `bench_scene` takes, has none). None without the simulator or such a goal."""
    try:
        from recordings.simulator import simulate_scene

        truth = simulate_scene(seed=0, rate_hz=15.0)
    except Exception:  # a benchmark should still run the other measurements
        return None
    for seg in truth.goal_segments:
        if seg.label == "to-groups":
            end = min(int(np.searchsorted(truth.t_s, seg.t_end_s)), truth.n_frames)
            if end >= n_frames:
                return window(truth, end - n_frames, n_frames)
    return None


def window(truth: SceneTruth, start: int, n: int) -> SceneTruth:
    """Frames [start, start + n) of a scene, its times (frames, goals, pushes) starting again at 0;
    the goals and pushes kept are those that overlap the window."""
    sl = slice(start, start + n)
    t0, t1 = float(truth.t_s[start]), float(truth.t_s[min(start + n, truth.n_frames) - 1])
    goals = [
        replace(g, t_start_s=max(g.t_start_s - t0, 0.0), t_end_s=g.t_end_s - t0,
                t_first_move_s=max(g.t_first_move_s - t0, 0.0))
        for g in truth.goal_segments if g.t_end_s > t0 and g.t_start_s <= t1
    ]
    pushes = [replace(q, t_start_s=q.t_start_s - t0, t_end_s=q.t_end_s - t0)
              for q in truth.pushes if q.t_end_s > t0 and q.t_start_s <= t1]
    return SceneTruth(
        seed=truth.seed,
        rate_hz=truth.rate_hz,
        arena_radius_m=truth.arena_radius_m,
        wall_thickness_m=truth.wall_thickness_m,
        boxes=truth.boxes,
        t_s=truth.t_s[sl] - truth.t_s[start],
        box_xy_m=truth.box_xy_m[sl],
        box_angle_rad=truth.box_angle_rad[sl],
        person_xy_m=truth.person_xy_m[sl],
        person_heading_rad=truth.person_heading_rad[sl],
        person_target_box=truth.person_target_box[sl],
        pushing=truth.pushing[sl],
        goal_index=truth.goal_index[sl] - truth.goal_index[start],
        goal_segments=goals,
        pushes=pushes,
    )


def render_fps(truth: SceneTruth, *, size: tuple[int, int]) -> float:
    renderer = SceneRenderer(truth, size=size, seed=0)
    start = time.perf_counter()
    for k in range(truth.n_frames):
        renderer.render(k)
    return truth.n_frames / (time.perf_counter() - start)


def encode_fps(truth: SceneTruth, *, size: tuple[int, int], suffix: str) -> float:
    """Includes the renderer's one-off setup, as a real `write_video` call does."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        write_video(truth, Path(tmp) / f"bench{suffix}", size=size, fps=15.0, progress=False)
        return truth.n_frames / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150, help="frames per measurement")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (1 = one core)")
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.threads)
    truth, source = bench_scene(n_frames=args.frames)
    print(f"scene: {source}, {truth.n_frames} frames, {len(truth.boxes)} boxes, OpenCV threads {args.threads}")
    print(f"{'size':>10} {'render fps':>11} {'+mp4v fps':>10} {'+MJPG fps':>10}")
    for size in SIZES:
        r = render_fps(truth, size=size)
        mp4 = encode_fps(truth, size=size, suffix=".mp4")
        avi = encode_fps(truth, size=size, suffix=".avi")
        print(f"{size[0]:>5}x{size[1]:<4} {r:>11.0f} {mp4:>10.0f} {avi:>10.0f}")


if __name__ == "__main__":
    main()
