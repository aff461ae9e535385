"""Per-observation cost of the on-line path: features `.step` + CRF decoder `.step`.

Snapshots come from a simulated scene run through the push detector (as at run time); the CRF is
a short fit on that scene's own observations (its weights do not change the cost). The baseline,
timed in the same run, is one bare numpy matrix-vector product of the decoder's size, so the
ratio is comparable across machines.

    python -m tools.bench_online [--feature-set S+D+I+P] [--delta-w-s 2] [--repeats 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

TARGET_US = 50.0


def scene_snapshots(*, seed: int, goals: int, params) -> list:
    """SceneSnapshots at the observation rate for one simulated scene (ground-truth tracks)."""
    from models.dataset import truth_tracks
    from pipeline.config import PipelineConfig
    from pipeline.observation import ObservationClock, make_snapshot
    from recordings.simulator import simulate_scene
    from tracking.push_detection import PushDetector

    truth = simulate_scene(seed=seed, goals=goals)
    detector = PushDetector(PipelineConfig.defaults().push)
    clock = ObservationClock(params.rate_hz)
    snapshots = []
    current: list = []
    for tracks in truth_tracks(truth):
        t_ns = tracks[0].t_ns
        for t_obs in clock.due_before(t_ns):
            snapshots.append(
                make_snapshot(
                    t_obs, current, list(detector.pushes), detector.active(), arena_radius_m=truth.arena_radius_m
                )
            )
        detector.update(tracks)
        current = tracks
    return snapshots


def best_of(repeats: int, fn) -> float:
    """Smallest wall time (s) of `repeats` calls of fn()."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench(*, feature_set: str, delta_w_s: float, seed: int, goals: int, repeats: int) -> dict:
    from models.crf import LinearChainCRF
    from models.dataset import labels_at
    from models.features import FeatureExtractor, FeatureParams
    from pipeline.records import NS_PER_S
    from recordings.simulator import simulate_scene

    params = dataclasses.replace(FeatureParams(), feature_set=feature_set, delta_w_s=delta_w_s)
    snapshots = scene_snapshots(seed=seed, goals=goals, params=params)
    extractor = FeatureExtractor(params)
    X = np.array([extractor.step(s).values for s in snapshots])
    truth = simulate_scene(seed=seed, goals=goals)
    y = labels_at(truth, np.array([s.t_ns / NS_PER_S for s in snapshots]))
    model = LinearChainCRF(l2=1.0, max_iter=30).fit([X], [y])
    n = len(snapshots)

    def run_features() -> None:
        extractor.reset()
        for s in snapshots:
            extractor.step(s)

    decoder = model.online("filter")

    def run_decoder() -> None:
        decoder.reset()
        for x in X:
            decoder.step(x)

    w = np.ascontiguousarray(model.W_)
    z = X[n // 2].copy()

    def run_dot() -> None:
        for _ in range(n):
            w @ z

    t_feat = best_of(repeats, run_features) / n * 1e6
    t_dec = best_of(repeats, run_decoder) / n * 1e6
    t_dot = best_of(repeats, run_dot) / n * 1e6
    return {
        "observations": n,
        "features": X.shape[1],
        "features_us": t_feat,
        "decoder_us": t_dec,
        "total_us": t_feat + t_dec,
        "dot_us": t_dot,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--feature-set", default="S+D+I+P")
    parser.add_argument("--delta-w-s", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--goals", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    r = bench(
        feature_set=args.feature_set, delta_w_s=args.delta_w_s, seed=args.seed, goals=args.goals, repeats=args.repeats
    )
    print(f"{r['observations']} observations, {r['features']} features ({args.feature_set}, w={args.delta_w_s:g} s)")
    print(f"features.step   {r['features_us']:8.1f} us/obs")
    print(f"decoder.step    {r['decoder_us']:8.1f} us/obs")
    print(f"total           {r['total_us']:8.1f} us/obs  (target <= {TARGET_US:g})")
    print(f"baseline W @ z  {r['dot_us']:8.2f} us/call -> total is {r['total_us'] / r['dot_us']:.0f}x the bare product")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
