"""The completion hold: the on-line belief kept from a goal's completion until a push starts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from models.completion_hold import DONE_NAMES, STARTED_NAME, CompletionHold
from models.features import FeatureParams, feature_names

NAMES = ["f_a", *DONE_NAMES, STARTED_NAME, "f_b"]


def _x(done: tuple[float, float, float] = (0.0, 0.0, 0.0), started: float = 0.0) -> np.ndarray:
    return np.array([0.3, *done, started, -1.0])


def test_it_reads_the_evidence_block_and_needs_one():
    hold = CompletionHold.for_features(feature_names(FeatureParams()))
    names = feature_names(FeatureParams())
    assert [names[c] for c in hold.done_columns] == list(DONE_NAMES) and names[hold.started_column] == STARTED_NAME
    assert CompletionHold.for_features(feature_names(FeatureParams(feature_set="S+D+I"))) is None


def test_the_belief_stays_from_a_completion_until_a_push_starts():
    hold = CompletionHold.for_features(NAMES)
    p0, p1, p2 = np.array([0.7, 0.2, 0.1]), np.array([0.2, 0.7, 0.1]), np.array([0.1, 0.2, 0.7])
    assert hold.step(_x(), p0, 0)[1] == 0  # nothing completed: the decoder's own
    assert hold.step(_x(done=(0.0, 1.0, 0.0)), p1, 1) == (p0, 0)  # a completion: kept
    assert hold.step(_x(done=(0.0, 1.0, 0.0)), p2, 2) == (p0, 0)  # still nothing pushed since
    assert hold.step(None, p2, 2)[1] == 2  # not observed: nothing to hold by
    assert hold.step(_x(done=(0.0, 1.0, 0.0), started=1.0), p1, 1)[1] == 1  # a push started: released
    assert hold.step(_x(done=(1.0, 0.0, 0.0)), p2, 2) == (p1, 1)  # the next completion: the belief before it
    hold.reset()
    assert hold.step(_x(done=(1.0, 0.0, 0.0)), p2, 2)[1] == 2  # the first observation has nothing before it


def test_whole_sequence_labels_agree_with_stepping():
    rng = np.random.default_rng(3)
    X = np.column_stack(
        (rng.normal(size=60), rng.random((60, 3)) < 0.3, rng.random(60) < 0.5, rng.normal(size=60))
    ).astype(float)
    labels = rng.integers(0, 3, 60)
    observed = rng.random(60) < 0.9
    hold = CompletionHold.for_features(NAMES)
    stepped = [hold.step(X[t] if observed[t] else None, np.eye(3)[k], int(k))[1] for t, k in enumerate(labels)]
    np.testing.assert_array_equal(CompletionHold.for_features(NAMES).labels(labels, X, observed), stepped)
    assert any(a != b for a, b in zip(stepped, labels, strict=True))


@pytest.mark.parametrize("seed", range(3))
def test_a_person_who_lingers_after_a_goal_ends_it_correctly_labelled(seed):
    """The planner's person with a 15 s pause after every goal (it belongs to the finished goal): the
    shipped model, fed the truth's positions, reads each goal right at its last observation once the
    label is held from its completion (the filter's own label left it during the pause in about a
    third of such goals, measured over six scenes)."""
    from models.dataset import sequence_from_truth
    from pipeline.config import PipelineConfig
    from pipeline.model_io import load_model
    from recordings.simulator import SimParams, simulate_scene

    config = PipelineConfig.defaults()
    model = load_model(None, config)
    person = dataclasses.replace(SimParams(), between_goals_pause_s=(15.0, 15.0))
    truth = simulate_scene(seed=seed, goals=4, params=person)
    seq = sequence_from_truth(truth, config)
    decoder = model.online("filter")
    plain = np.array([int(np.argmax(decoder.step(x))) for x in seq.X])
    held = CompletionHold.for_features(feature_names(config.features)).labels(plain, seq.X)
    for goal in truth.goal_segments[:-1]:
        last = int(np.searchsorted(seq.t_s, goal.t_end_s - 1e-9)) - 1
        assert held[last] == seq.y[last], goal
