"""Training the intent CRF (`boxintent train`): simulated position-level trials -> a saved model.

The training scenes vary what the model must not depend on: arena radius (0.8-2.0 m) and the
number of boxes of each colour (2-5, drawn per colour). Every trial is used twice, once with the
exact positions and once with Gaussian position noise of a few tenths of a percent to one percent
of the arena radius, roughly what detection and tracking add, so the push detector and the
features see perception-like jitter during training too. Training seeds are kept apart from
evaluation seeds (`boxintent evaluate` uses seed 0, i.e. scene seeds 0..trials-1).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence as SequenceOf
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from models.dataset import Sequence, sequence_from_truth
from models.features import FeatureExtractor, FeatureParams
from pipeline.config import PipelineConfig
from pipeline.errors import BoxIntentError, ConfigError

DEFAULT_TRAIN_SEED = 1000
DEFAULT_L2 = 1.0
DEFAULT_MAX_ITER = 1000  # L-BFGS stopped at 200 on the full training set before converging
ARENA_RADIUS_RANGE_M = (0.8, 2.0)
BOXES_PER_COLOR_RANGE = (2, 5)
# Position noise of the augmented copy, as a fraction of the arena radius (drawn per trial).
NOISE_STD_RANGE_R = (0.003, 0.01)
# A scene the simulator cannot plan is redrawn with the next sub-seed, at most this many times.
MAX_SCENE_ATTEMPTS = 5


@dataclasses.dataclass(frozen=True, slots=True)
class SceneSpec:
    """One training scene: simulator seed, arena radius (m) and box counts (R, G, B)."""

    seed: int
    arena_radius_m: float
    boxes_per_color: tuple[int, int, int]
    noise_std_r: float


def scene_specs(*, trials: int, seed: int) -> list[SceneSpec]:
    """`trials` scene descriptions drawn from `seed`; same seed, same list."""
    if not isinstance(trials, int) or trials < 1:
        raise ConfigError(f"train: trials must be an integer >= 1, got {trials!r}")
    rng = np.random.default_rng(seed)
    lo, hi = BOXES_PER_COLOR_RANGE
    specs = []
    for i in range(trials):
        counts = rng.integers(lo, hi + 1, size=3)
        specs.append(
            SceneSpec(
                seed=int(seed) * 1000 + i,
                arena_radius_m=float(rng.uniform(*ARENA_RADIUS_RANGE_M)),
                boxes_per_color=(int(counts[0]), int(counts[1]), int(counts[2])),
                noise_std_r=float(rng.uniform(*NOISE_STD_RANGE_R)),
            )
        )
    return specs


def simulate_spec(spec: SceneSpec, *, goals: int):
    """Simulate one training scene; a scene the planner gives up on is redrawn with a nearby seed."""
    from recordings.simulator import simulate_scene

    last: Exception | None = None
    for attempt in range(MAX_SCENE_ATTEMPTS):
        try:
            return simulate_scene(
                seed=spec.seed + 100_000 * attempt,
                goals=goals,
                boxes_per_color=spec.boxes_per_color,
                arena_radius_m=spec.arena_radius_m,
            )
        except RuntimeError as exc:  # the simulator's PlanningError: that layout cannot be completed
            last = exc
    raise BoxIntentError(f"train: could not simulate a scene for {spec} ({last})")


def _spec_sequences(args: tuple[SceneSpec, int, PipelineConfig, bool]) -> list[Sequence]:
    """One training scene -> its clean sequence, plus the noisy copy if asked (a pool task)."""
    spec, goals, config, augment = args
    truth = simulate_spec(spec, goals=goals)
    out = [sequence_from_truth(truth, config, name=f"seed{spec.seed}")]
    if augment:
        out.append(
            sequence_from_truth(
                truth, config, noise_std_r=spec.noise_std_r, seed=spec.seed, name=f"seed{spec.seed}-noisy"
            )
        )
    return out


def training_sequences(
    *,
    trials: int,
    goals: int,
    seed: int,
    config: PipelineConfig,
    augment: bool = True,
    progress: bool = False,
    jobs: int = 1,
) -> list[Sequence]:
    """Simulated trials -> sequences with `config`'s features: each clean, plus a noisy copy if `augment`.

    jobs > 1 simulates and builds the scenes in that many worker processes; the result (and its
    order) is the same as with one.
    """
    if not isinstance(jobs, int) or not 1 <= jobs <= 64:
        raise ConfigError(f"train: jobs must be an integer in [1, 64], got {jobs!r}")
    specs = scene_specs(trials=trials, seed=seed)
    items = [(spec, goals, config, augment) for spec in specs]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), desc="train scenes", file=sys.stderr, dynamic_ncols=True)
    out: list[Sequence] = []
    try:
        if jobs == 1 or len(items) == 1:
            results = map(_spec_sequences, items)
            pool = None
        else:
            pool = ProcessPoolExecutor(max_workers=jobs)
            results = pool.map(_spec_sequences, items)
        try:
            for seqs in results:
                out += seqs
                if bar is not None:
                    bar.update(1)
        finally:
            if pool is not None:
                pool.shutdown()
    finally:
        if bar is not None:
            bar.close()
    return out


def train_model(
    sequences: SequenceOf[Sequence],
    *,
    l2: float = DEFAULT_L2,
    max_iter: int = DEFAULT_MAX_ITER,
    feature_config: dict | None = None,
):
    """Fit a LinearChainCRF on `sequences` (each X (T,D), y (T,) label indices); returns the model."""
    from models.crf import LinearChainCRF

    if not sequences:
        raise ConfigError("train: no training sequences")
    widths = {s.X.shape[1] for s in sequences}
    if len(widths) != 1:
        raise ConfigError(f"train: sequences disagree on the number of features: {sorted(widths)}")
    if feature_config is not None and len(feature_config.get("names", ())) not in (0, *widths):
        raise ConfigError(
            f"train: feature_config names {len(feature_config['names'])} features, sequences have {widths.pop()}"
        )
    return LinearChainCRF(l2=l2, max_iter=max_iter).fit(
        [s.X for s in sequences], [s.y for s in sequences], feature_config=feature_config
    )


def train_default(
    out_path: Path,
    *,
    trials: int = 9,
    goals: int = 9,
    seed: int = DEFAULT_TRAIN_SEED,
    feature_set: str | None = None,
    delta_w_s: float | None = None,
    config: PipelineConfig | None = None,
    l2: float = DEFAULT_L2,
    max_iter: int = DEFAULT_MAX_ITER,
    augment: bool = True,
    force: bool = False,
    progress: bool = True,
    jobs: int = 2,
) -> Path:
    """Simulate, build sequences, train and save the model to `out_path`; returns the path.

    The features are `config.features` (default `FeatureParams()`, which is what the pipeline uses
    unless told otherwise), with `feature_set` / `delta_w_s` overriding theirs when given. The model
    stores that feature configuration, and the pipeline refuses a model whose configuration differs.
    """
    out_path = Path(out_path)
    if out_path.exists() and not force:
        raise BoxIntentError(f"{out_path} exists; pass --force to overwrite it")
    config = config if config is not None else PipelineConfig.defaults()
    params: FeatureParams = config.features
    overrides = {k: v for k, v in (("feature_set", feature_set), ("delta_w_s", delta_w_s)) if v is not None}
    if overrides:
        params = dataclasses.replace(params, **overrides)
        config = config.replace(features=params)
    sequences = training_sequences(
        trials=trials, goals=goals, seed=seed, config=config, augment=augment, progress=progress, jobs=jobs
    )
    model = train_model(sequences, l2=l2, max_iter=max_iter, feature_config=FeatureExtractor(params).config())
    out_path.parent.mkdir(parents=True, exist_ok=True)
    model.save(out_path)
    if progress:
        n_obs = sum(s.X.shape[0] for s in sequences)
        print(
            f"train: {len(sequences)} sequences, {n_obs} observations, features {params.feature_set} "
            f"w={params.delta_w_s:g}s, {model.n_iter_} iterations -> {out_path}",
            file=sys.stderr,
        )
    return out_path
