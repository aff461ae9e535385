"""Training the intent CRF (`boxintent train`): simulated position-level trials -> a saved model.

The training scenes vary what the model must not depend on: arena radius (0.8-2.0 m), the number of
boxes of each colour (2-5, drawn per colour) and the person (`vary_person`, `draw_person`): how fast
they walk and push, how often and how long they pause, how whimsically they pick the next box, how
much their pushes curve and how far apart they set the boxes of a colour group, one person per trial
around the simulator's default person. The shipped model is trained on `DEFAULT_TRIALS` = 27 such
trials. Measured with joint training, on 16 held-out scenes x 6 goals for each of eight pushing styles
(before the group gaps were drawn), against the earlier recipe (9 trials, all with the simulator's default person):
mean TTCC 40.6 -> 28.9 observations, lower in every style (slow pushes 58.5 -> 31.9, frequent pauses
59.5 -> 31.7), on-line accuracy 0.851 -> 0.846 (-0.005 +- 0.006); three training seeds gave
28.9-31.8 TTCC and 0.840-0.855 accuracy, where the earlier recipe ranged over 0.823-0.865 and 40-53. A varied
person did not help on average with 9 trials (likely too few to cover the ranges).

A second simulated person (`recordings.nudger`, written independently of `recordings.simulator`:
compact lines, hexagonal colour clusters, pushes in nudges, boxes misplaced and corrected later)
can add trials of 3-5 goals (`nudger_trials`, `boxintent train --nudger-trials N`), so that the
model does not learn one simulator's habits as the task's; the shipped model is trained with
`DEFAULT_NUDGER_TRIALS` = 54 of them (what they changed is measured there). A third
(`recordings.improviser`, written apart from both: layouts invented where the boxes stand, moves in
strokes, pulls and overshoots, loose groups) adds `DEFAULT_IMPROVISER_TRIALS` = 54 more
(`improviser_trials`, `boxintent train --improviser-trials N`).

Every trial is used twice, once with the exact positions and once with Gaussian position noise of
a few tenths of a percent to one percent of the arena radius, roughly what detection and tracking
add, so the push detector and the features see perception-like jitter during training too.
Training seeds are kept apart from evaluation seeds (`boxintent evaluate` uses seed 0, i.e. scene
seeds 0..trials-1).
"""

from __future__ import annotations

import dataclasses
import sys
import warnings
from collections.abc import Sequence as SequenceOf
from pathlib import Path

import numpy as np

from models.dataset import Sequence, sequence_from_truth
from models.features import FeatureExtractor, FeatureParams
from pipeline.config import PipelineConfig
from pipeline.errors import BoxIntentError, ConfigError
from pipeline.parallel import check_jobs, ordered_map
from pipeline.records import LABELS
from recordings.improviser import ImproviserParams
from recordings.nudger import NudgerParams
from recordings.organizer import OrganizerParams
from recordings.simulator import SimParams

DEFAULT_TRAIN_SEED = 1000
DEFAULT_TRIALS = 27
# L2 weight of the joint CRF fit (`--training joint`). With 9 training trials, 1.0 let the model
# follow the draw of trials:
# 3.0 raised on-line accuracy on every one of eight pushing styles for each of three training seeds
# (+0.007 to +0.015 averaged over the styles) at unchanged TTCC; 10 gained a little more accuracy
# but switched ~3 observations later. With the 27 trials of drawn people (joint recipe),
# 1.0 was again worse (style mean accuracy 0.833 against 0.846, TTCC 29.6 against 28.9).
DEFAULT_L2 = 3.0
DEFAULT_MAX_ITER = 1000  # L-BFGS stopped at 200 on the full training set before converging
# The shipped model is trained piecewise (models.crf): each factor by its own likelihood. Against the
# joint fit on the same 54 sequences, for each of three training seeds, it read an unseen person's 40
# scenes 4-7 points more accurately and the suites' 95 other scenes 1-3 points more (README, Intent).
DEFAULT_TRAINING = "piecewise"
# Penalty of the piecewise state factor (a logistic regression summed over ~72,000 observations):
# 100 is scikit-learn's C = 0.01; C = 0.1 read the unseen person's scenes a little worse.
PIECEWISE_L2 = 100.0
# Weight of the piecewise state factor. 1 (observations taken as independent) switched labels back
# and forth: mean TTCC 5-11 observations longer on the suites; 0.3 was slower to switch to a new goal.
EVIDENCE_SCALE = 0.5


def recipe_crf(
    training: str = DEFAULT_TRAINING, *, l2: float | None = None, max_iter: int = DEFAULT_MAX_ITER, tol: float = 1e-6
):
    """An unfitted LinearChainCRF trained as the shipped recipe trains `training` ("joint" or "piecewise"):
    its L2 weight unless `l2` is given, and the piecewise evidence scale."""
    from models.crf import LinearChainCRF

    if training == "piecewise":
        l2 = PIECEWISE_L2 if l2 is None else l2
        return LinearChainCRF(l2=l2, max_iter=max_iter, tol=tol, training=training, evidence_scale=EVIDENCE_SCALE)
    return LinearChainCRF(l2=DEFAULT_L2 if l2 is None else l2, max_iter=max_iter, tol=tol, training=training)


ARENA_RADIUS_RANGE_M = (0.8, 2.0)
BOXES_PER_COLOR_RANGE = (2, 5)
# Position noise of the augmented copy, as a fraction of the arena radius (drawn per trial).
NOISE_STD_RANGE_R = (0.003, 0.01)
# A scene the simulator cannot plan is redrawn with the next sub-seed, at most this many times. The
# second person gives up on a third of its crowded five-goal scenes (14 boxes of up to 0.16 r: a box
# moved aside more than `max_asides_per_box` times), so five attempts could all fail: one of the 54
# such scenes of the default seed did.
MAX_SCENE_ATTEMPTS = 12

# The simulated person, drawn per trial (`draw_person`) around the simulator's default person
# (pushes at 0.2-0.5 m/s, walks at 0.6-1.2 m/s, pauses mid-push in a quarter of the pushes for
# 0.3-1.5 s, 0.2-1.2 s between boxes). People differ from it by factors, not offsets, so each
# behaviour is the default scaled by a factor drawn log-uniformly in a range that is symmetric
# in log scale where nothing argues otherwise: push speed 1/2.5-2.5x (0.08-0.2 m/s for the
# slowest, 0.5-1.25 m/s for the fastest), its acceleration with it, walk speed 1/2-1.5x, pause and
# between-box times 1/3-3x. A push's speed and acceleration share one factor (a slow pusher also
# starts slowly), with the acceleration's own spread on top.
PUSH_SPEED_FACTOR_RANGE = (1 / 2.5, 2.5)
PUSH_ACCEL_SPREAD_RANGE = (1 / 1.5, 1.5)  # on top of the push speed factor
WALK_SPEED_FACTOR_RANGE = (1 / 2.0, 1.5)  # a brisk walk at 1.8 m/s at most
PAUSE_FACTOR_RANGE = (1 / 3.0, 3.0)  # mid-push pause durations
BETWEEN_BOXES_FACTOR_RANGE = (1 / 3.0, 3.0)  # pause before walking to the next box
PAUSE_PROB_RANGE = (0.0, 0.6)  # chance that a push pauses midway (default 0.25)
CHOICE_NOISE_RANGE = (0.1, 1.5)  # log-normal whim when picking the next box (default 0.35)
CURVE_PROB_RANGE = (0.1, 0.8)  # chance that a clear push still curves (default 0.4)
CURVE_DEV_FACTOR_RANGE = (1 / 2.5, 2.5)  # its largest bulge (default 6% of the push length)
# The gap a person leaves between the boxes of a colour group, in box sides, drawn log-uniformly:
# from the default's 0.04 (boxes face to face) to 0.6 (centres 1.6 sides apart). A model trained only
# on tight groups learned that a group is one whose boxes touch, and read a person who leaves gaps
# (another renderer's person, 1.5 sides centre to centre) as anything but to-groups.
GROUP_GAP_SIDE_RANGE = (0.04, 0.6)
# The person is drawn from a stream of its own, so the scenes' seeds, radii and counts do not
# depend on whether the person varies.
_PERSON_STREAM = 1
# The second person's trials: scenes drawn from a stream of their own (adding them leaves the
# planner's trials as they were), each of NUDGER_GOALS_RANGE goals (its scenes are longer per goal
# than the planner's, whose trials hold 9). 54 of them beside the shipped recipe's 27 (true
# positions unless said): another independently written person's 20 scenes (the README's fifth
# person, not in this project) 0.636 -> 0.694 on-line accuracy, mean TTCC 65.7 -> 62.2
# observations; the fourth renderer's 10 videos (the nudger's origin) through perception
# 0.711 -> 0.724, 31.6 -> 32.4; but this simulator's people read
# later: 16 held-out scenes with drawn persons 0.850 -> 0.848, 24.6 -> 30.2 (never correct 1 -> 7 of
# 80 goals), the 32 random-suite videos 0.902 -> 0.904, 21.8 -> 28.8 (0 -> 6 of 64). A flip to
# the next goal as soon as a layout is complete costs a whole segment here, where the pause after a
# finished goal still belongs to it; the nudger's goal ended with its last push. Its goals now keep
# the planner's pause (`nudger_person`); at the S+D+E+G features the same command reads the fifth
# person 0.706 / 58.4, the fourth renderer's videos 0.734 / 27.6, the held-out scenes 0.855 / 26.5
# (4 never correct), the random suite 0.892 / 24.1 (1 never), against 0.680 / 64.9, 0.705 / 33.4,
# 0.864 / 24.2 and 0.907 / 15.1 without nudger trials. Two more people written apart from this
# project from the task's description only (kept outside it, positions only) decide it: the fifth
# person 0.680 -> 0.706 (training seed 1000) and 0.678 -> 0.724 (seed 1001), a sixth person's 20
# scenes 0.788 / 60.1 -> 0.810 / 52.0 and 0.804 / 59.4 -> 0.830 / 50.0; this simulator's own scenes
# lose 1-1.5 points and read later (above). A model meant for people it has not seen should not
# learn one simulated person's habits, so the shipped recipe adds them.
DEFAULT_NUDGER_TRIALS = 54
NUDGER_GOALS_RANGE = (3, 5)
_NUDGER_STREAM = 2
# A third person (`recordings.improviser`, written apart from both: layouts invented where the boxes
# are, moves in strokes, pulls, overshoots, loose groups), drawn like the second: scenes from a stream
# of their own, IMPROVISER_GOALS_RANGE goals each. 54 of them beside the recipe's 27 + 54 (training
# seeds 1000 / 1001, true positions, acc / TTCC in observations): the fifth person 0.733 / 50.8 ->
# 0.757 / 47.1 and 0.739 / 49.1 -> 0.742 / 46.7; the sixth 0.834 / 44.4 -> 0.843 / 43.0 and
# 0.849 / 40.5 -> 0.857 / 40.6; the fourth renderer's scenes 0.755 -> 0.771 and 0.704 -> 0.749; 27
# instead of 54 gained about half as much. This simulator's 16 held-out scenes lose: 0.851 / 25.8 ->
# 0.838 / 28.8 and 0.840 / 27.7 -> 0.822 / 34.7 (see the README).
DEFAULT_IMPROVISER_TRIALS = 54
IMPROVISER_GOALS_RANGE = (3, 5)
_IMPROVISER_STREAM = 3
# A fourth person (`recordings.organizer`, written apart from the three: hesitates before a goal,
# builds layouts region by region in an order that keeps early pushes ambiguous, clears boxes out of
# the way, pushes along a box's faces, slows down as the layout fills, tidies finished layouts),
# drawn like the second and third; none in the shipped recipe. 54 of them (seed 1000, true positions,
# acc / TTCC in observations) read the sixth person 0.843 / 43.0 -> 0.823 / 44.5, this simulator's
# 16 held-out scenes 0.838 / 28.8 -> 0.825 / 28.6, the fifth and the fourth renderer's alike
# (0.757 / 47.1 -> 0.757 / 46.6, 0.771 / 25.7 -> 0.773 / 26.0); see the README.
DEFAULT_ORGANIZER_TRIALS = 0
ORGANIZER_GOALS_RANGE = (3, 5)
_ORGANIZER_STREAM = 4


@dataclasses.dataclass(frozen=True, slots=True)
class SceneSpec:
    """One training scene: simulator seed, arena radius (m), box counts (R, G, B), the augmented
    copy's noise (arena radii), the simulated person and, when it is fixed, the number of goals."""

    seed: int
    arena_radius_m: float
    boxes_per_color: tuple[int, int, int]
    noise_std_r: float
    # A NudgerParams: the scene is `recordings.nudger`'s; an ImproviserParams, `recordings.improviser`'s;
    # an OrganizerParams, `recordings.organizer`'s.
    person: SimParams | NudgerParams | ImproviserParams | OrganizerParams = SimParams()
    goals: int | None = None  # None: as many as the caller asks for


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    """A factor drawn uniformly in log scale between `bounds` (lo, hi), 0 < lo <= hi."""
    return float(np.exp(rng.uniform(np.log(bounds[0]), np.log(bounds[1]))))


def _scaled(pair: tuple[float, float], factor: float, top: float) -> tuple[float, float]:
    """A (min, max) range times `factor`, capped at `top` (the simulator's limit for it)."""
    return min(pair[0] * factor, top), min(pair[1] * factor, top)


def draw_person(rng: np.random.Generator) -> SimParams:
    """One simulated person: the default person's behaviour scaled by factors drawn from the ranges
    above (world parameters such as box sizes and the pause between goals stay the defaults).

    With 27 trials this is what the shipped model is trained on (the module docstring has the
    measurements); with 9 it made the model less dependent on which trials were drawn but no
    better on average over pushing styles.
    """
    base = SimParams()
    push = _log_uniform(rng, PUSH_SPEED_FACTOR_RANGE)
    accel = push * _log_uniform(rng, PUSH_ACCEL_SPREAD_RANGE)
    walk = _log_uniform(rng, WALK_SPEED_FACTOR_RANGE)
    pause = _log_uniform(rng, PAUSE_FACTOR_RANGE)
    between = _log_uniform(rng, BETWEEN_BOXES_FACTOR_RANGE)
    return dataclasses.replace(
        base,
        push_speed_mps=_scaled(base.push_speed_mps, push, 2.0),
        push_accel_mps2=base.push_accel_mps2 * accel,
        walk_speed_mps=_scaled(base.walk_speed_mps, walk, 3.0),
        walk_accel_mps2=base.walk_accel_mps2 * walk,
        pause_s=_scaled(base.pause_s, pause, 30.0),
        between_boxes_pause_s=_scaled(base.between_boxes_pause_s, between, 30.0),
        pause_prob=float(rng.uniform(*PAUSE_PROB_RANGE)),
        choice_noise=float(rng.uniform(*CHOICE_NOISE_RANGE)),
        curve_prob=float(rng.uniform(*CURVE_PROB_RANGE)),
        curve_dev_frac=min(base.curve_dev_frac * _log_uniform(rng, CURVE_DEV_FACTOR_RANGE), 0.3),
        group_gap_side=_log_uniform(rng, GROUP_GAP_SIDE_RANGE),
    )


def scene_specs(
    *,
    trials: int,
    seed: int,
    vary_person: bool = False,
    nudger_trials: int = 0,
    improviser_trials: int = 0,
    organizer_trials: int = 0,
) -> list[SceneSpec]:
    """`trials` scene descriptions drawn from `seed`, then `nudger_trials` of the second person
    (`recordings.nudger`), then `improviser_trials` of the third (`recordings.improviser`), then
    `organizer_trials` of the fourth (`recordings.organizer`); same arguments, same list.

    With `vary_person` each of the first `trials` scenes has its own person (`draw_person`), else the
    simulator's default person; the other fields do not depend on it, and no person's scenes depend
    on how many of the others' there are.
    """
    if not isinstance(trials, int) or trials < 1:
        raise ConfigError(f"trials must be an integer >= 1, got {trials!r}")
    others = (("nudger_trials", nudger_trials), ("improviser_trials", improviser_trials),
              ("organizer_trials", organizer_trials))
    for name, value in others:
        if not isinstance(value, int) or value < 0:
            raise ConfigError(f"{name} must be an integer >= 0, got {value!r}")
    rng = np.random.default_rng(seed)
    person_rng = np.random.default_rng((int(seed), _PERSON_STREAM))
    specs = [
        _drawn_spec(rng, int(seed) * 1000 + i, person=draw_person(person_rng) if vary_person else SimParams())
        for i in range(trials)
    ]
    return (
        specs
        + _person_specs(nudger_trials, seed, nudger_person(), _NUDGER_STREAM, NUDGER_GOALS_RANGE)
        + _person_specs(improviser_trials, seed, ImproviserParams(), _IMPROVISER_STREAM, IMPROVISER_GOALS_RANGE)
        + _person_specs(organizer_trials, seed, OrganizerParams(), _ORGANIZER_STREAM, ORGANIZER_GOALS_RANGE)
    )


def _drawn_spec(rng: np.random.Generator, scene_seed: int, **fixed) -> SceneSpec:
    """A scene with box counts, arena radius and noise drawn from `rng`, in that order; `fixed` the
    other SceneSpec fields."""
    lo, hi = BOXES_PER_COLOR_RANGE
    counts = rng.integers(lo, hi + 1, size=3)
    return SceneSpec(
        seed=scene_seed,
        arena_radius_m=float(rng.uniform(*ARENA_RADIUS_RANGE_M)),
        boxes_per_color=(int(counts[0]), int(counts[1]), int(counts[2])),
        noise_std_r=float(rng.uniform(*NOISE_STD_RANGE_R)),
        **fixed,
    )


def nudger_person() -> NudgerParams:
    """The second person as training draws it: its goals keep the planner's pause after their last
    push (`SimParams.between_goals_pause_s`), so that both persons' goals end alike."""
    return NudgerParams(finished_goal_tail_s=SimParams().between_goals_pause_s)


def _person_specs(
    trials: int,
    seed: int,
    person: NudgerParams | ImproviserParams | OrganizerParams,
    stream: int,
    goals_range: tuple[int, int],
) -> list[SceneSpec]:
    """Another person's scenes, from the same ranges as the planner's, each with its number of goals
    drawn from `goals_range`, from random stream `stream`. Their seeds are the planner's: another
    simulator makes other scenes of them."""
    rng = np.random.default_rng((int(seed), stream))
    specs = []
    for i in range(trials):
        spec = _drawn_spec(rng, int(seed) * 1000 + i, person=person)
        goals = int(rng.integers(goals_range[0], goals_range[1] + 1))
        specs.append(dataclasses.replace(spec, goals=goals))
    return specs


def simulate_spec(spec: SceneSpec, *, goals: int):
    """Simulate one training scene (`goals` goals unless the spec fixes them); a scene the simulator
    gives up on is redrawn with a nearby seed."""
    from recordings.improviser import simulate_improviser_scene
    from recordings.nudger import simulate_nudger_scene
    from recordings.organizer import simulate_organizer_scene
    from recordings.simulator import simulate_scene

    if isinstance(spec.person, NudgerParams):
        simulate = simulate_nudger_scene
    elif isinstance(spec.person, ImproviserParams):
        simulate = simulate_improviser_scene
    elif isinstance(spec.person, OrganizerParams):
        simulate = simulate_organizer_scene
    else:
        simulate = simulate_scene
    last: Exception | None = None
    for attempt in range(MAX_SCENE_ATTEMPTS):
        try:
            return simulate(
                seed=spec.seed + 100_000 * attempt,
                goals=goals if spec.goals is None else spec.goals,
                boxes_per_color=spec.boxes_per_color,
                arena_radius_m=spec.arena_radius_m,
                params=spec.person,
            )
        except RuntimeError as exc:  # the simulator's PlanningError: that layout cannot be completed
            last = exc
    raise BoxIntentError(f"could not simulate a scene for {spec} ({last})")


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
    vary_person: bool = False,
    nudger_trials: int = 0,
    improviser_trials: int = 0,
    organizer_trials: int = 0,
    progress: bool = False,
    jobs: int = 1,
) -> list[Sequence]:
    """Simulated trials -> sequences with `config`'s features: each clean, plus a noisy copy if `augment`.

    `vary_person`: each trial's person drawn by `draw_person` (else the simulator's default person).
    `nudger_trials`, `improviser_trials`, `organizer_trials`: that many trials of the second person
    (`recordings.nudger`), the third (`recordings.improviser`) and the fourth (`recordings.organizer`)
    after them.

    jobs > 1 simulates and builds the scenes in that many worker processes; the result (and its
    order) is the same as with one.
    """
    check_jobs(jobs)
    specs = scene_specs(
        trials=trials, seed=seed, vary_person=vary_person, nudger_trials=nudger_trials,
        improviser_trials=improviser_trials, organizer_trials=organizer_trials,
    )
    items = [(spec, goals, config, augment) for spec in specs]
    out: list[Sequence] = []
    for seqs in ordered_map(_spec_sequences, items, jobs, desc="train scenes", progress=progress):
        out += seqs
    return out


def train_model(
    sequences: SequenceOf[Sequence],
    *,
    l2: float | None = None,
    max_iter: int = DEFAULT_MAX_ITER,
    feature_config: dict | None = None,
    training: str = DEFAULT_TRAINING,
):
    """Fit a `recipe_crf` on `sequences` (each X (T,D), y (T,) label indices); returns the model.
    `l2` None: the recipe's for `training`."""
    if not sequences:
        raise ConfigError("no training sequences")
    widths = {s.X.shape[1] for s in sequences}
    if len(widths) != 1:
        raise ConfigError(f"sequences disagree on the number of features: {sorted(widths)}")
    if feature_config is not None and len(feature_config.get("names", ())) not in (0, *widths):
        raise ConfigError(
            f"train: feature_config names {len(feature_config['names'])} features, sequences have {widths.pop()}"
        )
    model = recipe_crf(training, l2=l2, max_iter=max_iter).fit(
        [s.X for s in sequences], [s.y for s in sequences], feature_config=feature_config
    )
    missing = [label for k, label in enumerate(LABELS) if k not in {int(c) for c in model.classes_}]
    if missing:
        warnings.warn(
            f"the training trials hold no {' or '.join(missing)} goal: the model can never predict "
            f"{'it' if len(missing) == 1 else 'them'} (train on more trials or goals)",
            stacklevel=2,
        )
    return model


def train_default(
    out_path: Path,
    *,
    trials: int = DEFAULT_TRIALS,
    goals: int = 9,
    seed: int = DEFAULT_TRAIN_SEED,
    feature_set: str | None = None,
    delta_w_s: float | None = None,
    config: PipelineConfig | None = None,
    l2: float | None = None,
    max_iter: int = DEFAULT_MAX_ITER,
    training: str = DEFAULT_TRAINING,
    augment: bool = True,
    vary_person: bool = True,
    nudger_trials: int = DEFAULT_NUDGER_TRIALS,
    improviser_trials: int = DEFAULT_IMPROVISER_TRIALS,
    organizer_trials: int = DEFAULT_ORGANIZER_TRIALS,
    force: bool = False,
    progress: bool = True,
    jobs: int = 2,
    inputs: tuple = (),
) -> Path:
    """Simulate, build sequences, train and save the model to `out_path`; returns the path.
    `inputs`: files read for this run (e.g. the config file), which `out_path` must not be.

    The features are `config.features` (default `FeatureParams()`, which is what the pipeline uses
    unless told otherwise), with `feature_set` / `delta_w_s` overriding theirs when given. The model
    stores that feature configuration, and the pipeline refuses a model whose configuration differs.
    """
    from models.crf import is_model_file
    from pipeline.outputs import prepare_out_file

    # Checked before the minutes of simulation and training, not when saving. --force replaces a
    # model, not whatever file a mistyped path names (a run log, a video).
    out_path = prepare_out_file(
        Path(out_path), force=force, inputs=tuple(inputs), flag="--out", replaceable=is_model_file,
        kind="a boxintent model",
    )
    config = config if config is not None else PipelineConfig.defaults()
    params: FeatureParams = config.features
    overrides = {k: v for k, v in (("feature_set", feature_set), ("delta_w_s", delta_w_s)) if v is not None}
    if overrides:
        params = dataclasses.replace(params, **overrides)
        config = config.replace(features=params)
    sequences = training_sequences(
        trials=trials,
        goals=goals,
        seed=seed,
        config=config,
        augment=augment,
        vary_person=vary_person,
        nudger_trials=nudger_trials,
        improviser_trials=improviser_trials,
        organizer_trials=organizer_trials,
        progress=progress,
        jobs=jobs,
    )
    model = train_model(
        sequences, l2=l2, max_iter=max_iter, training=training, feature_config=FeatureExtractor(params).config()
    )
    model.save(out_path)
    if progress:
        n_obs = sum(s.X.shape[0] for s in sequences)
        print(
            f"train: {len(sequences)} sequences, {n_obs} observations, features {params.feature_set} "
            f"w={params.delta_w_s:g}s, {model.n_iter_} iterations -> {out_path}",
            file=sys.stderr,
        )
    return out_path
