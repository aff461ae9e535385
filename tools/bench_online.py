"""Per-observation cost of the on-line path: features `.step` + CRF decoder `.step`.

Snapshots come from a simulated scene run through the push detector (as at run time); the CRF is
a short fit on that scene's own observations (its weights do not change the cost). Two
baselines are timed in the same run, interleaved with the measured calls, so the ratios are
comparable across machines and loads: one bare numpy matrix-vector product of the decoder's
size, and the features' "S" set (the study's five simple features) on the same snapshots.

The simulated positions are exact, so a box at rest never moves and the per-step caches hit
more often than at run time, where tracked positions jitter in every frame. The same scene is
therefore also timed (in the same interleaved run) on snapshots made with Gaussian position
noise of `--noise-std-r` arena radii per frame (default 0.005, inside the 0.003-0.01 the
training recipe adds to its noisy copies), printed as the "with position noise" lines.

Each call is timed on its own, every repeat; a call's cost is its fastest repeat (what it costs
when nothing else holds the core), and the reported figure is the mean of those over the
observations. The time of the fastest whole pass is printed beside it.

Those passes call the features back to back, with their code and data hot in the CPU's caches. A
run calls them twice a second between frames of tracking and push detection, so the noisy scene is
also timed that way (the "between frames" line: the push detector takes every frame, untimed).

    python -m tools.bench_online [--feature-set S+E] [--delta-w-s 2] [--repeats 15] [--noise-std-r 0.005]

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
# Position noise of the run-time-like pass, arena radii: inside the training recipe's range
# (models.training.NOISE_STD_RANGE_R, 0.003-0.01).
NOISE_STD_R = 0.005


def scene_snapshots(*, seed: int, goals: int, params, noise_std_r: float = 0.0) -> list:
    """SceneSnapshots at the observation rate for one simulated scene (ground-truth tracks, with
    Gaussian position noise of `noise_std_r` arena radii per frame when it is > 0)."""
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
    for tracks in truth_tracks(truth, noise_std_r=noise_std_r, seed=seed):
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


def in_pipeline_us(*, seed: int, goals: int, params, model, noise_std_r: float, repeats: int) -> float:
    """features.step + decoder.step per observation as a run makes them: between observations the push
    detector takes every frame (untimed), so the features' code and data are no longer in the CPU's
    caches when the next observation comes, unlike in the back-to-back passes. Tracks with position
    noise of `noise_std_r`; each call's fastest repeat, mean over the observations (microseconds)."""
    from models.dataset import truth_tracks
    from models.features import FeatureExtractor
    from pipeline.config import PipelineConfig
    from pipeline.observation import ObservationClock, established_pushes, make_snapshot
    from recordings.simulator import simulate_scene
    from tracking.push_detection import PushDetector

    truth = simulate_scene(seed=seed, goals=goals)
    frames = list(truth_tracks(truth, noise_std_r=noise_std_r, seed=seed))
    clock_ns = time.perf_counter_ns
    best: np.ndarray | None = None
    for _ in range(repeats):
        detector = PushDetector(PipelineConfig.defaults().push)
        extractor = FeatureExtractor(params)
        decoder = model.online("filter")
        obs_clock = ObservationClock(params.rate_hz)
        current: list = []
        costs = []
        for tracks in frames:
            for t_obs in obs_clock.due_before(tracks[0].t_ns):
                snapshot = make_snapshot(
                    t_obs,
                    current,
                    list(detector.pushes),
                    established_pushes(detector.active(), detector.params.min_push_dist_m),
                    arena_radius_m=truth.arena_radius_m,
                )
                t0 = clock_ns()
                decoder.step(extractor.step(snapshot).values)
                costs.append(clock_ns() - t0)
            detector.update(tracks)
            current = tracks
        cost = np.array(costs, dtype=float)
        best = cost if best is None else np.minimum(best, cost)
    return float(best.mean()) / 1e3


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


def bench(
    *, feature_set: str, delta_w_s: float, seed: int, goals: int, repeats: int, noise_std_r: float = NOISE_STD_R
) -> dict:
    from models.crf import LinearChainCRF
    from models.dataset import labels_at
    from models.features import FeatureExtractor, FeatureParams
    from pipeline.records import NS_PER_S
    from recordings.simulator import simulate_scene

    params = dataclasses.replace(FeatureParams(), feature_set=feature_set, delta_w_s=delta_w_s)
    snapshots = scene_snapshots(seed=seed, goals=goals, params=params)
    noisy = scene_snapshots(seed=seed, goals=goals, params=params, noise_std_r=noise_std_r)
    extractor = FeatureExtractor(params)
    baseline = FeatureExtractor(dataclasses.replace(params, feature_set=BASELINE_SET))
    X = np.array([extractor.step(s).values for s in snapshots])
    extractor.reset()
    X_noisy = [extractor.step(s).values for s in noisy]
    truth = simulate_scene(seed=seed, goals=goals)
    y = labels_at(truth, np.array([s.t_ns / NS_PER_S for s in snapshots]))
    model = LinearChainCRF(l2=1.0, max_iter=30).fit([X], [y])
    decoder = model.online("filter")
    w = np.ascontiguousarray(model.W_)
    z = X[len(X) // 2].copy()
    timed = per_call_us(
        [
            (extractor.reset, extractor.step, snapshots),
            (decoder.reset, decoder.step, list(X)),
            (baseline.reset, baseline.step, snapshots),
            (lambda: None, lambda _: w @ z, range(len(X))),
            (extractor.reset, extractor.step, noisy),
            (decoder.reset, decoder.step, X_noisy),
            (baseline.reset, baseline.step, noisy),
        ],
        repeats,
    )
    (feat, feat_pass), (dec, dec_pass), (base, _), (dot, _) = timed[:4]
    (feat_n, feat_n_pass), (dec_n, dec_n_pass), (base_n, _) = timed[4:]
    pipeline = in_pipeline_us(
        seed=seed, goals=goals, params=params, model=model, noise_std_r=noise_std_r, repeats=max(1, repeats // 5)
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
        "noise_std_r": noise_std_r,
        "noisy_observations": len(noisy),
        "noisy_features_us": feat_n,
        "noisy_decoder_us": dec_n,
        "noisy_total_us": feat_n + dec_n,
        "noisy_total_pass_us": feat_n_pass + dec_n_pass,
        "noisy_baseline_s_us": base_n,
        "pipeline_total_us": pipeline,
    }


def report(r: dict, *, feature_set: str, delta_w_s: float) -> str:
    total = r["total_us"]
    verdict = "meets" if total <= TARGET_US else "misses"
    noisy = r["noisy_total_us"]
    noisy_verdict = "meets" if noisy <= TARGET_US else "misses"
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
            f"with position noise {r['noise_std_r']:g} r ({r['noisy_observations']} observations, as at run time):",
            f"features.step   {r['noisy_features_us']:8.1f} us/obs",
            f"decoder.step    {r['noisy_decoder_us']:8.1f} us/obs",
            f"total           {noisy:8.1f} us/obs  ({noisy_verdict} the target of {TARGET_US:g};"
            f" fastest whole pass {r['noisy_total_pass_us']:.1f})",
            f"baseline '{BASELINE_SET}' features {r['noisy_baseline_s_us']:6.1f} us/obs on these snapshots -> total is"
            f" {noisy / r['noisy_baseline_s_us']:.1f}x the simple features",
            "between frames, as in a run (push detection on every frame in between, caches cold):",
            f"total           {r['pipeline_total_us']:8.1f} us/obs  "
            f"({'meets' if r['pipeline_total_us'] <= TARGET_US else 'misses'} the target of {TARGET_US:g};"
            f" {r['pipeline_total_us'] / noisy:.1f}x the back-to-back figure)",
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
    parser.add_argument(
        "--noise-std-r", type=float, default=NOISE_STD_R, help="position noise of the run-time-like pass, arena radii"
    )
    args = parser.parse_args(argv)
    common = {
        "delta_w_s": args.delta_w_s,
        "seed": args.seed,
        "goals": args.goals,
        "repeats": args.repeats,
        "noise_std_r": args.noise_std_r,
    }
    if not args.all_sets:
        r = bench(feature_set=args.feature_set, **common)
        print(report(r, feature_set=args.feature_set, delta_w_s=args.delta_w_s))
        return 0
    print(
        f"{'set':10s} {'features':>9s} {'decoder':>8s} {'total':>7s}  us/obs   x'{BASELINE_SET}'  x(W@z)"
        f"  total with noise {args.noise_std_r:g} r"
    )
    for name in FEATURE_SETS:
        if name == "D" and args.delta_w_s == 0.0:
            continue
        r = bench(feature_set=name, **common)
        print(
            f"{name:10s} {r['features_us']:9.1f} {r['decoder_us']:8.1f} {r['total_us']:7.1f}"
            f"         {r['total_us'] / r['baseline_s_us']:6.1f}  {r['total_us'] / r['dot_us']:6.0f}"
            f"  {r['noisy_total_us']:7.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
