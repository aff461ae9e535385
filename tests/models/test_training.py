"""Model training: scene variety, saved model matches its features, overwrite rules, learning works."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import models.training
from models.crf import LinearChainCRF
from models.dataset import Sequence
from models.features import FeatureExtractor, FeatureParams
from models.training import (
    ARENA_RADIUS_RANGE_M,
    BOXES_PER_COLOR_RANGE,
    GROUP_GAP_SIDE_RANGE,
    NOISE_STD_RANGE_R,
    PAUSE_PROB_RANGE,
    PUSH_SPEED_FACTOR_RANGE,
    SceneSpec,
    draw_person,
    scene_specs,
    simulate_spec,
    train_default,
    train_model,
)
from pipeline.config import PipelineConfig
from pipeline.errors import BoxIntentError, ConfigError
from pipeline.model_io import load_model


def test_scene_specs_vary_arena_and_box_counts_within_ranges():
    specs = scene_specs(trials=40, seed=1000)
    radii = [s.arena_radius_m for s in specs]
    assert all(ARENA_RADIUS_RANGE_M[0] <= r <= ARENA_RADIUS_RANGE_M[1] for r in radii)
    assert max(radii) - min(radii) > 0.5 * (ARENA_RADIUS_RANGE_M[1] - ARENA_RADIUS_RANGE_M[0])
    counts = [c for s in specs for c in s.boxes_per_color]
    assert set(counts) == set(range(BOXES_PER_COLOR_RANGE[0], BOXES_PER_COLOR_RANGE[1] + 1))
    assert any(len(set(s.boxes_per_color)) > 1 for s in specs)
    assert all(NOISE_STD_RANGE_R[0] <= s.noise_std_r <= NOISE_STD_RANGE_R[1] for s in specs)
    assert scene_specs(trials=40, seed=1000) == specs


def test_drawn_people_stay_in_their_ranges_and_straddle_the_default_person():
    from recordings.simulator import SimParams

    base = SimParams()
    rng = np.random.default_rng(11)
    people = [draw_person(rng) for _ in range(200)]  # each one built, so each passed SimParams' checks
    lo, hi = PUSH_SPEED_FACTOR_RANGE
    factors = np.array([p.push_speed_mps[0] / base.push_speed_mps[0] for p in people])
    assert np.all((factors >= lo * (1 - 1e-9)) & (factors <= hi * (1 + 1e-9)))
    # Log-uniform around the default: about as many slower pushers as faster ones, reaching far both ways.
    assert 0.35 < np.mean(factors < 1.0) < 0.65
    assert factors.min() < 0.6 and factors.max() > 1.7
    # One person's pushes keep the default's spread of speeds (one factor scales both ends).
    ratios = [p.push_speed_mps[1] / p.push_speed_mps[0] for p in people]
    np.testing.assert_allclose(ratios, base.push_speed_mps[1] / base.push_speed_mps[0])
    probs = [p.pause_prob for p in people]
    assert PAUSE_PROB_RANGE[0] <= min(probs) and max(probs) <= PAUSE_PROB_RANGE[1]
    assert min(p.between_boxes_pause_s[1] for p in people) < base.between_boxes_pause_s[1]
    assert max(p.between_boxes_pause_s[1] for p in people) > base.between_boxes_pause_s[1]
    # What is not about the person stays the simulator's world.
    assert {p.box_side_diam for p in people} == {base.box_side_diam}
    # Some pack their groups tight, some leave gaps; lines keep the default's slots.
    gaps = np.array([p.group_gap_side for p in people])
    lo, hi = GROUP_GAP_SIDE_RANGE
    assert np.all((gaps >= lo * (1 - 1e-9)) & (gaps <= hi * (1 + 1e-9)))
    assert gaps.min() < 0.06 and gaps.max() > 0.45
    assert {p.slot_gap_side for p in people} == {base.slot_gap_side}


def test_scene_specs_give_each_trial_its_own_person_without_changing_the_scenes():
    from recordings.simulator import SimParams

    varied = scene_specs(trials=6, seed=1000, vary_person=True)
    plain = scene_specs(trials=6, seed=1000)
    assert all(s.person == SimParams() for s in plain)
    assert len({s.person for s in varied}) == 6
    strip = [dataclasses.replace(s, person=SimParams()) for s in varied]
    assert strip == plain  # seeds, radii, counts and noise do not depend on the person
    assert scene_specs(trials=6, seed=1000, vary_person=True) == varied


def test_second_person_trials_follow_the_planner_trials_without_changing_them():
    from recordings.nudger import NudgerParams

    plain = scene_specs(trials=5, seed=1000, vary_person=True)
    both = scene_specs(trials=5, seed=1000, vary_person=True, nudger_trials=7)
    assert both[:5] == plain
    second = both[5:]
    assert len(second) == 7 and all(isinstance(s.person, NudgerParams) for s in second)
    # Its goals end as the planner's do: the pause after a finished layout belongs to that goal.
    from recordings.simulator import SimParams

    assert all(s.person == models.training.nudger_person() for s in second)
    assert second[0].person.finished_goal_tail_s == SimParams().between_goals_pause_s != (0.0, 0.0)
    lo, hi = models.training.NUDGER_GOALS_RANGE
    assert all(lo <= s.goals <= hi for s in second) and len({s.goals for s in second}) > 1
    assert all(ARENA_RADIUS_RANGE_M[0] <= s.arena_radius_m <= ARENA_RADIUS_RANGE_M[1] for s in second)
    assert len({s.boxes_per_color for s in second}) > 1
    assert scene_specs(trials=5, seed=1000, vary_person=True, nudger_trials=7) == both
    with pytest.raises(ConfigError, match="nudger_trials"):
        scene_specs(trials=5, seed=1000, nudger_trials=-1)


def test_a_second_person_spec_is_simulated_by_that_person_with_its_own_goal_count():
    from recordings.nudger import NudgerParams

    spec = SceneSpec(
        seed=77, arena_radius_m=1.3, boxes_per_color=(2, 3, 2), noise_std_r=0.005, person=NudgerParams(), goals=3
    )
    truth = simulate_spec(spec, goals=9)
    assert len(truth.goal_segments) == 3
    assert truth.arena_radius_m == 1.3 and [b.color for b in truth.boxes].count("green") == 3
    assert simulate_spec(spec, goals=9).box_xy_m.tobytes() == truth.box_xy_m.tobytes()


def test_third_person_trials_follow_the_others_without_changing_them():
    from recordings.improviser import ImproviserParams

    two = scene_specs(trials=5, seed=1000, vary_person=True, nudger_trials=7)
    three = scene_specs(trials=5, seed=1000, vary_person=True, nudger_trials=7, improviser_trials=4)
    assert three[:12] == two
    third = three[12:]
    assert len(third) == 4 and all(isinstance(s.person, ImproviserParams) for s in third)
    lo, hi = models.training.IMPROVISER_GOALS_RANGE
    assert all(lo <= s.goals <= hi for s in third)
    # Its scenes do not depend on how many of the second person's there are.
    assert scene_specs(trials=5, seed=1000, improviser_trials=4)[5:] == third
    with pytest.raises(ConfigError, match="improviser_trials"):
        scene_specs(trials=5, seed=1000, improviser_trials=-1)


def test_fourth_person_trials_follow_the_others_without_changing_them():
    from recordings.organizer import OrganizerParams

    three = scene_specs(trials=5, seed=1000, vary_person=True, nudger_trials=7, improviser_trials=4)
    four = scene_specs(trials=5, seed=1000, vary_person=True, nudger_trials=7, improviser_trials=4, organizer_trials=3)
    assert four[:16] == three
    fourth = four[16:]
    assert len(fourth) == 3 and all(isinstance(s.person, OrganizerParams) for s in fourth)
    lo, hi = models.training.ORGANIZER_GOALS_RANGE
    assert all(lo <= s.goals <= hi for s in fourth)
    assert scene_specs(trials=5, seed=1000, organizer_trials=3)[5:] == fourth
    with pytest.raises(ConfigError, match="organizer_trials"):
        scene_specs(trials=5, seed=1000, organizer_trials=-1)


def test_a_fourth_person_spec_is_simulated_by_that_person():
    from recordings.organizer import OrganizerParams, simulate_organizer_scene

    spec = SceneSpec(
        seed=41, arena_radius_m=1.2, boxes_per_color=(2, 3, 2), noise_std_r=0.005, person=OrganizerParams(), goals=3
    )
    truth = simulate_spec(spec, goals=9)
    expected = simulate_organizer_scene(
        seed=41, goals=3, boxes_per_color=(2, 3, 2), arena_radius_m=1.2, params=OrganizerParams()
    )
    assert truth.box_xy_m.tobytes() == expected.box_xy_m.tobytes()


def test_a_third_person_spec_is_simulated_by_that_person():
    from recordings.improviser import ImproviserParams, simulate_improviser_scene

    spec = SceneSpec(
        seed=78, arena_radius_m=1.1, boxes_per_color=(3, 2, 2), noise_std_r=0.005, person=ImproviserParams(), goals=3
    )
    truth = simulate_spec(spec, goals=9)
    direct = simulate_improviser_scene(seed=78, goals=3, boxes_per_color=(3, 2, 2), arena_radius_m=1.1)
    assert len(truth.goal_segments) == 3 and truth.box_xy_m.tobytes() == direct.box_xy_m.tobytes()


def test_a_scene_the_person_gives_up_on_is_redrawn_with_the_next_seeds(monkeypatch):
    import recordings.nudger
    from recordings.nudger import NudgerParams
    from recordings.simulator import PlanningError

    real = recordings.nudger.simulate_nudger_scene
    seeds: list[int] = []

    def gives_up_until(n_failures: int):
        def simulate(*, seed, **kwargs):
            seeds.append(seed)
            if len(seeds) <= n_failures:
                raise PlanningError("to-groups: box 1 moved aside 7 times, the blockers go round in a loop")
            return real(seed=seed, **kwargs)

        return simulate

    spec = SceneSpec(
        seed=77, arena_radius_m=1.3, boxes_per_color=(2, 2, 2), noise_std_r=0.005, person=NudgerParams(), goals=1
    )
    # Five failures in a row happened in the default recipe's second-person scenes: the sixth seed is tried.
    monkeypatch.setattr(recordings.nudger, "simulate_nudger_scene", gives_up_until(5))
    truth = simulate_spec(spec, goals=9)
    assert seeds == [77 + 100_000 * k for k in range(6)]
    assert truth.seed == seeds[-1]
    seeds.clear()
    monkeypatch.setattr(recordings.nudger, "simulate_nudger_scene", gives_up_until(10**6))
    with pytest.raises(BoxIntentError, match="could not simulate a scene.*go round in a loop"):
        simulate_spec(spec, goals=9)
    assert len(seeds) == models.training.MAX_SCENE_ATTEMPTS


def test_simulated_trial_follows_the_spec_person():
    from recordings.simulator import SimParams

    def mean_push_speed(params: SimParams) -> float:
        spec = SceneSpec(seed=4321, arena_radius_m=1.2, boxes_per_color=(2, 2, 2), noise_std_r=0.005, person=params)
        truth = simulate_spec(spec, goals=1)
        dist = [np.hypot(p.end_xy_m[0] - p.start_xy_m[0], p.end_xy_m[1] - p.start_xy_m[1]) for p in truth.pushes]
        return float(np.sum(dist) / np.sum([p.t_end_s - p.t_start_s for p in truth.pushes]))

    slow = mean_push_speed(SimParams(push_speed_mps=(0.08, 0.1), push_accel_mps2=0.3, pause_prob=0.0))
    fast = mean_push_speed(SimParams(push_speed_mps=(0.6, 0.8), push_accel_mps2=2.0, pause_prob=0.0))
    # Chord over duration never exceeds the top speed; turns and short pushes slow the fast one down.
    assert slow <= 0.1 and fast > 2.0 * slow


def test_training_seeds_are_apart_from_evaluation_seeds():
    from recordings.simulator import trial_seed

    evaluation = {trial_seed(0, i) for i in range(9)}
    assert not evaluation & {s.seed for s in scene_specs(trials=9, seed=1000)}


@pytest.mark.filterwarnings("ignore:the training trials hold no")  # a tiny training set, on purpose
def test_train_default_writes_a_model_matching_its_features(tmp_path):
    out = tmp_path / "model.npz"
    params = FeatureParams(feature_set="S+D+I", delta_w_s=1.0)
    config = PipelineConfig.defaults().replace(features=params)
    path = train_default(
        out, trials=2, goals=2, seed=5, config=config, max_iter=30, nudger_trials=1, improviser_trials=1,
        organizer_trials=1, progress=False,
    )
    assert path == out and out.is_file()
    model = LinearChainCRF.load(out)
    assert model.feature_config_ == FeatureExtractor(params).config()
    assert model.n_features_ == len(FeatureExtractor(params).names)
    load_model(out, config)  # the pipeline accepts it for this configuration
    other = PipelineConfig.defaults().replace(features=dataclasses.replace(params, delta_w_s=3.0))
    with pytest.raises(ConfigError, match="delta_w_s"):
        load_model(out, other)


def test_train_default_refuses_to_overwrite_without_force(tmp_path):
    import shutil

    from pipeline.model_io import DEFAULT_MODEL_PATH

    out = tmp_path / "model.npz"
    shutil.copyfile(DEFAULT_MODEL_PATH, out)
    with pytest.raises(BoxIntentError, match="force"):
        train_default(out, trials=1, goals=2, seed=5, progress=False)
    assert out.read_bytes() == DEFAULT_MODEL_PATH.read_bytes()


@pytest.mark.filterwarnings("ignore:the training trials hold no")  # one short trial: a goal may be missing
def test_train_default_with_force_replaces_a_model_and_no_other_file(tmp_path):
    import shutil

    from models.crf import LinearChainCRF
    from pipeline.model_io import DEFAULT_MODEL_PATH

    log = tmp_path / "run.mcap"
    log.write_bytes(b"\x89MCAP0\r\n a run log")
    other_npz = tmp_path / "arrays.npz"
    np.savez(other_npz, a=np.arange(3))
    for path in (log, other_npz):
        before = path.read_bytes()
        with pytest.raises(BoxIntentError, match="not a boxintent model"):
            train_default(path, trials=1, goals=2, seed=5, progress=False, force=True)
        assert path.read_bytes() == before
    model = tmp_path / "model.npz"
    shutil.copyfile(DEFAULT_MODEL_PATH, model)
    train_default(model, trials=1, goals=2, seed=5, progress=False, force=True, nudger_trials=0, improviser_trials=0)
    assert model.read_bytes() != DEFAULT_MODEL_PATH.read_bytes()
    LinearChainCRF.load(model)


def _toy_sequence(rng: np.random.Generator, n_segments: int = 8) -> Sequence:
    """Labels in runs of 15-40 observations; feature j is high while label j holds (plus noise)."""
    y = np.concatenate([np.full(rng.integers(15, 40), rng.integers(3)) for _ in range(n_segments)])
    X = 1.5 * np.eye(3)[y] + rng.normal(size=(y.size, 3))
    return Sequence(X=X, y=y, t_s=np.arange(y.size) * 0.5, first_move_index=np.zeros(0, dtype=int))


@pytest.mark.parametrize("training", ["joint", "piecewise"])
def test_model_trained_on_separable_toy_data_beats_chance_on_line(training):
    rng = np.random.default_rng(3)
    model = train_model([_toy_sequence(rng) for _ in range(4)], l2=1.0, max_iter=100, training=training)
    test = _toy_sequence(rng)
    decoder = model.online("filter")
    on_line = np.array([model.classes_[int(np.argmax(decoder.step(x)))] for x in test.X])
    per_observation = np.argmax(test.X, axis=1)  # what one observation alone gives
    chance = np.max(np.bincount(test.y)) / test.y.size
    assert np.mean(on_line == test.y) > chance + 0.3
    # The chain pools evidence over time, so it beats reading each observation alone.
    assert np.mean(on_line == test.y) > np.mean(per_observation == test.y)


def test_train_model_rejects_mixed_widths():
    rng = np.random.default_rng(0)
    a = _toy_sequence(rng, 2)
    b = dataclasses.replace(a, X=a.X[:, :2])
    with pytest.raises(ConfigError, match="number of features"):
        train_model([a, b])


def test_training_sequences_in_worker_processes_equal_the_serial_ones():
    from models.training import training_sequences

    config = PipelineConfig.defaults()
    kwargs = dict(trials=2, goals=2, seed=7, config=config, augment=True)
    serial = training_sequences(**kwargs, jobs=1)
    pooled = training_sequences(**kwargs, jobs=2)
    assert [s.name for s in pooled] == [s.name for s in serial] and len(serial) == 4
    for a, b in zip(serial, pooled, strict=True):
        np.testing.assert_array_equal(a.X, b.X)
        np.testing.assert_array_equal(a.y, b.y)
    with pytest.raises(ConfigError, match="jobs"):
        training_sequences(**kwargs, jobs=0)


@pytest.mark.parametrize(
    "argv, trials, vary_person, training, nudger_trials, improviser_trials, organizer_trials",
    [
        ([], "default", True, "piecewise", "default", "default", "default"),
        (
            ["--trials", "3", "--default-person", "--training", "joint", "--nudger-trials", "0",
             "--improviser-trials", "2", "--organizer-trials", "1"],
            3, False, "joint", 0, 2, 1,
        ),
    ],
)
def test_train_command_passes_the_recipe(
    monkeypatch, tmp_path, argv, trials, vary_person, training, nudger_trials, improviser_trials, organizer_trials
):
    import models.training
    from pipeline.cli import main

    seen = {}
    monkeypatch.setattr(models.training, "train_default", lambda out, **kw: seen.update(kw, out=out))
    assert main(["train", "--out", str(tmp_path / "m.npz"), *argv]) == 0
    assert seen["trials"] == (models.training.DEFAULT_TRIALS if trials == "default" else trials)
    assert seen["vary_person"] is vary_person
    assert seen["training"] == training
    assert seen["nudger_trials"] == (
        models.training.DEFAULT_NUDGER_TRIALS if nudger_trials == "default" else nudger_trials
    )
    assert seen["improviser_trials"] == (
        models.training.DEFAULT_IMPROVISER_TRIALS if improviser_trials == "default" else improviser_trials
    )
    assert seen["organizer_trials"] == (
        models.training.DEFAULT_ORGANIZER_TRIALS if organizer_trials == "default" else organizer_trials
    )


def test_the_recipe_trains_piecewise_and_joint_on_request():
    rng = np.random.default_rng(1)
    seqs = [_toy_sequence(rng) for _ in range(4)]
    piecewise = train_model(seqs, max_iter=100)
    assert piecewise.get_params()["training"] == "piecewise"
    assert piecewise.l2 == models.training.PIECEWISE_L2
    assert piecewise.evidence_scale == models.training.EVIDENCE_SCALE
    joint = train_model(seqs, max_iter=100, training="joint")
    assert (joint.training, joint.l2, joint.evidence_scale) == ("joint", models.training.DEFAULT_L2, 1.0)
    # the two recipes decode their training sequences about equally well, by different parameters
    for model in (piecewise, joint):
        acc = np.mean([(np.asarray(model.predict(s.X)) == s.y).mean() for s in seqs])
        assert acc > 0.8
    assert not np.allclose(piecewise.A_, joint.A_)
    assert train_model(seqs, max_iter=100, l2=7.0).l2 == 7.0  # an explicit penalty wins over the recipe's


def test_a_model_that_never_saw_a_goal_is_warned_about():
    from models.dataset import Sequence

    rng = np.random.default_rng(0)
    seqs = [Sequence(X=rng.normal(size=(40, 3)), y=np.repeat([0, 1], 20), t_s=np.arange(40) * 0.5,
                     first_move_index=np.array([0, 20])) for _ in range(2)]
    with pytest.warns(UserWarning, match="no to-groups goal"):
        model = train_model(seqs, max_iter=20)
    assert sorted(int(c) for c in model.classes_) == [0, 1]
