"""Per-observation cost of the on-line path: features `.step` + CRF decoder `.step`.

Snapshots come from a simulated scene run through the push detector (as at run time); the CRF is
a short fit on that scene's own observations (its weights do not change the cost). Two
baselines are timed in the same run, interleaved with the measured calls, so the ratios are
comparable across machines and loads: one bare numpy matrix-vector product of the decoder's
size, and the features' "S" set (the study's five simple features) on the same snapshots.

Each call is timed on its own, every repeat; a call's cost is its fastest repeat (what it costs
when nothing else holds the core), and the reported figure is the mean of those over the
observations. The time of the fastest whole pass is printed beside it.

    python -m tools.bench_online [--feature-set S+E] [--delta-w-s 2] [--repeats 15]

Without --feature-set / --delta-w-s the shipped defaults (`FeatureParams()`) are timed.
    python -m tools.bench_online --all-sets
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable, Sequence

import numpy as np

TARGET_US = 50.0
BASELINE_SET = "S"


def scene_snapshots(*, seed: int, goals: int, params) -> list:
    """SceneSnapshots at the observation rate for one simulated scene (ground-truth tracks)."""
    from models.dataset import truth_tracks
    from pipeline.config import PipelineConfig
    from pipeline.observation import ObservationClock, established_pushes, make_snapshot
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
                    t_obs,
                    current,
                    list(detector.pushes),
                    established_pushes(detector.active(), detector.params.min_push_dist_m),
                    arena_radius_m=truth.arena_radius_m,
                )
            )
        detector.update(tracks)
        current = tracks
    return snapshots


def per_call_us(
    passes: Sequence[tuple[Callable[[], None], Callable[[object], object], Sequence]], repeats: int
) -> list[tuple[float, float]]:
    """Time each (reset, step, inputs) pass `repeats` times, interleaved.

    Returns per pass (mean over inputs of each call's fastest repeat, fastest whole pass / inputs),
    both in microseconds per call.
    """
    clock = time.perf_counter_ns
    best = [np.full(len(inputs), np.inf) for _, _, inputs in passes]
    whole = [np.inf] * len(passes)
    for _ in range(repeats):
        for k, (reset, step, inputs) in enumerate(passes):
            reset()
            cost = np.empty(len(inputs))
            for i, item in enumerate(inputs):
                t0 = clock()
                step(item)
                cost[i] = clock() - t0
            np.minimum(best[k], cost, out=best[k])
            whole[k] = min(whole[k], float(cost.sum()))
    return [
        (float(b.mean()) / 1e3, w / len(inputs) / 1e3) for b, w, (_, _, inputs) in zip(best, whole, passes, strict=True)
    ]


def bench(*, feature_set: str, delta_w_s: float, seed: int, goals: int, repeats: int) -> dict:
    from models.crf import LinearChainCRF
    from models.dataset import labels_at
    from models.features import FeatureExtractor, FeatureParams
    from pipeline.records import NS_PER_S
    from recordings.simulator import simulate_scene

    params = dataclasses.replace(FeatureParams(), feature_set=feature_set, delta_w_s=delta_w_s)
    snapshots = scene_snapshots(seed=seed, goals=goals, params=params)
    extractor = FeatureExtractor(params)
    baseline = FeatureExtractor(dataclasses.replace(params, feature_set=BASELINE_SET))
    X = np.array([extractor.step(s).values for s in snapshots])
    truth = simulate_scene(seed=seed, goals=goals)
    y = labels_at(truth, np.array([s.t_ns / NS_PER_S for s in snapshots]))
    model = LinearChainCRF(l2=1.0, max_iter=30).fit([X], [y])
    decoder = model.online("filter")
    w = np.ascontiguousarray(model.W_)
    z = X[len(X) // 2].copy()
    (feat, feat_pass), (dec, dec_pass), (base, _), (dot, _) = per_call_us(
        [
            (extractor.reset, extractor.step, snapshots),
            (decoder.reset, decoder.step, list(X)),
            (baseline.reset, baseline.step, snapshots),
            (lambda: None, lambda _: w @ z, range(len(X))),
        ],
        repeats,
    )
    return {
        "observations": len(snapshots),
        "features": X.shape[1],
        "features_us": feat,
        "decoder_us": dec,
        "total_us": feat + dec,
        "total_pass_us": feat_pass + dec_pass,
        "baseline_s_us": base,
        "dot_us": dot,
    }


def report(r: dict, *, feature_set: str, delta_w_s: float) -> str:
    total = r["total_us"]
    verdict = "meets" if total <= TARGET_US else "misses"
    return "\n".join(
        [
            f"{r['observations']} observations, {r['features']} features ({feature_set}, w={delta_w_s:g} s)",
            f"features.step   {r['features_us']:8.1f} us/obs",
            f"decoder.step    {r['decoder_us']:8.1f} us/obs",
            f"total           {total:8.1f} us/obs  ({verdict} the target of {TARGET_US:g};"
            f" fastest whole pass {r['total_pass_us']:.1f})",
            f"baseline '{BASELINE_SET}' features {r['baseline_s_us']:6.1f} us/obs -> total is"
            f" {total / r['baseline_s_us']:.1f}x the simple features",
            f"baseline W @ z  {r['dot_us']:8.2f} us/call -> total is {total / r['dot_us']:.0f}x the bare product",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    from models.features import FEATURE_SETS, FeatureParams

    defaults = FeatureParams()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--feature-set", default=defaults.feature_set, choices=list(FEATURE_SETS))
    parser.add_argument("--all-sets", action="store_true", help="one line per feature set instead")
    parser.add_argument("--delta-w-s", type=float, default=defaults.delta_w_s)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--goals", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args(argv)
    common = {"delta_w_s": args.delta_w_s, "seed": args.seed, "goals": args.goals, "repeats": args.repeats}
    if not args.all_sets:
        r = bench(feature_set=args.feature_set, **common)
        print(report(r, feature_set=args.feature_set, delta_w_s=args.delta_w_s))
        return 0
    print(f"{'set':10s} {'features':>9s} {'decoder':>8s} {'total':>7s}  us/obs   x'{BASELINE_SET}'  x(W@z)")
    for name in FEATURE_SETS:
        if name == "D" and args.delta_w_s == 0.0:
            continue
        r = bench(feature_set=name, **common)
        print(
            f"{name:10s} {r['features_us']:9.1f} {r['decoder_us']:8.1f} {r['total_us']:7.1f}"
            f"         {r['total_us'] / r['baseline_s_us']:6.1f}  {r['total_us'] / r['dot_us']:6.0f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
