"""The intent stage of `DownstreamStages`: which decoder labels the timeline."""

from __future__ import annotations

import numpy as np
import pytest

from models.crf import LinearChainCRF
from pipeline.config import IntentParams, PipelineConfig
from pipeline.downstream import DownstreamStages
from pipeline.records import LABELS, NS_PER_S, Observation


def _model_and_sequence(seed: int) -> tuple[LinearChainCRF, np.ndarray]:
    """A CRF fitted on noisy sticky sequences and a held-out sequence of the same kind."""
    rng = np.random.default_rng(seed)

    def sequence(n: int) -> tuple[np.ndarray, np.ndarray]:
        y = np.repeat(rng.integers(0, 3, size=n // 10), 10)
        x = rng.normal(0.0, 1.6, size=(len(y), 4))
        x[np.arange(len(y)), y] += 1.0
        return x, y

    data = [sequence(200) for _ in range(4)]
    model = LinearChainCRF(l2=0.1, max_iter=100).fit([x for x, _ in data], [y for _, y in data])
    return model, sequence(300)[0]


def test_an_observation_with_no_box_in_view_is_not_weighed():
    model, x = _model_and_sequence(seed=2)
    stages = DownstreamStages(PipelineConfig.defaults(), arena_radius_m=1.5, model=model)
    start = np.exp(model.pi_ - model.pi_.max())
    start /= start.sum()
    for t in range(4):
        empty = stages.on_observation(Observation(t_ns=t * NS_PER_S // 2, values=x[t], n_boxes=0))
        np.testing.assert_allclose(empty.p, start, atol=1e-12)
        assert not empty.observed
    reference = model.online()
    for t in range(4, 30):
        # Counted boxes and an unknown count (a log written before the count was kept) are both weighed.
        n_boxes = 12 if t % 2 else None
        estimate = stages.on_observation(Observation(t_ns=t * NS_PER_S // 2, values=x[t], n_boxes=n_boxes))
        np.testing.assert_allclose(estimate.p, reference.step(x[t]), atol=1e-12)
        assert estimate.observed


@pytest.mark.parametrize("method", ["filter", "prefix-viterbi"])
def test_the_timeline_label_is_the_configured_decoder_s(method):
    """With the prefix Viterbi the label is the last label of the best path so far, which the
    filtered probabilities (still what the timeline's p columns hold) need not peak at; with the
    filter it is their argmax."""
    model, x = _model_and_sequence(seed=4)
    config = PipelineConfig.defaults().replace(intent=IntentParams(online_method=method))
    stages = DownstreamStages(config, arena_radius_m=1.5, model=model)
    reference = model.online(method)
    labels, argmax_p = [], []
    for t, values in enumerate(x):
        estimate = stages.on_observation(Observation(t_ns=t * NS_PER_S // 2, values=values))
        p = reference.step(values)
        np.testing.assert_allclose(estimate.p, p)
        labels.append(estimate.label)
        argmax_p.append(LABELS[int(np.argmax(estimate.p))])
        assert estimate.label == LABELS[int(reference.label)]
    if method == "filter":
        assert labels == argmax_p
    else:
        assert sum(a != b for a, b in zip(labels, argmax_p, strict=True)) >= 3


@pytest.mark.parametrize("hold", [True, False])
def test_the_timeline_holds_the_belief_through_a_completion_when_configured(hold):
    """The shipped model on a simulated scene's features: with `intent.hold_after_completion` each
    row the completion hold keeps repeats the row before it, p and label; off, every row is the
    decoder's own."""
    from models.completion_hold import CompletionHold
    from models.dataset import sequence_from_truth
    from pipeline.model_io import load_model
    from recordings.simulator import simulate_scene

    config = PipelineConfig.defaults().replace(intent=IntentParams(hold_after_completion=hold))
    model = load_model(None, config)
    seq = sequence_from_truth(simulate_scene(seed=1, goals=3), config)
    stages = DownstreamStages(config, arena_radius_m=1.5, model=model)
    rule = CompletionHold.for_features(stages.features.names)
    reference = model.online("filter")
    held_rows = 0
    previous = None
    for t, values in enumerate(seq.X):
        estimate = stages.on_observation(Observation(t_ns=t * NS_PER_S // 2, values=values, n_boxes=12))
        own = reference.step(values)
        if hold and previous is not None and rule.holds(values):
            assert (estimate.p, estimate.label) == (previous.p, previous.label)
            held_rows += 1
        else:
            np.testing.assert_allclose(estimate.p, own, atol=1e-12)
        previous = estimate
    if hold:
        assert held_rows >= 3  # the scene completes three goals
