"""Costs, gating and assignment."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tracking.association import (
    CHI2_2DOF_999,
    assign,
    assign_per_color,
    euclidean_distance,
    gate,
    gaussian_nll_cost,
    innovation_covariance,
    mahalanobis_sq,
)


def brute_force(cost: np.ndarray) -> float:
    n, k = cost.shape
    best = np.inf
    if n <= k:
        for cols in itertools.permutations(range(k), n):
            best = min(best, sum(cost[i, c] for i, c in enumerate(cols)))
    else:
        for rows in itertools.permutations(range(n), k):
            best = min(best, sum(cost[r, j] for j, r in enumerate(rows)))
    return best


def test_hungarian_is_optimal_on_a_hand_built_matrix():
    # Greedy (row by row, cheapest first) would take (0,0)=1 and pay 10 for row 1; optimum is 2 + 3.
    cost = np.array([[1.0, 2.0], [3.0, 10.0]])
    matches, un_r, un_c = assign(cost)
    assert sorted(map(tuple, matches.tolist())) == [(0, 1), (1, 0)]
    assert un_r.size == 0 and un_c.size == 0


@pytest.mark.parametrize("shape", [(3, 3), (3, 5), (5, 3), (4, 4)])
def test_assignment_matches_brute_force(shape):
    rng = np.random.default_rng(sum(shape))
    for _ in range(5):
        cost = rng.uniform(0, 10, shape)
        matches, _, _ = assign(cost)
        assert cost[matches[:, 0], matches[:, 1]].sum() == pytest.approx(brute_force(cost))
        assert len(matches) == min(shape)


def test_forbidden_pairs_stay_unmatched():
    cost = np.array([[1.0, np.inf], [np.inf, np.inf], [np.inf, 0.5]])
    matches, un_r, un_c = assign(cost)
    assert sorted(map(tuple, matches.tolist())) == [(0, 0), (2, 1)]
    assert un_r.tolist() == [1] and un_c.size == 0


def test_gating_rejects_far_pairs_and_grows_with_covariance():
    pred = np.array([[0.0, 0.0], [1.0, 0.0]])
    det = np.array([[0.05, 0.0], [1.5, 0.0]])
    tight = np.array([np.eye(2) * 0.02**2, np.eye(2) * 0.02**2])
    loose = np.array([np.eye(2) * 0.02**2, np.eye(2) * 0.3**2])
    dist = euclidean_distance(pred, det)
    for cov, expect_far_ok in ((tight, False), (loose, True)):
        S = innovation_covariance(cov, np.full(2, 0.02))
        cost, d2 = gaussian_nll_cost(pred, S, det)
        g = gate(cost, d2, dist, d2_max=CHI2_2DOF_999, max_dist_m=np.array([0.3, 0.6]))
        assert np.isfinite(g[0, 0])
        assert np.isinf(g[0, 1]) and np.isinf(g[1, 0])
        assert np.isfinite(g[1, 1]) == expect_far_ok
    # the metric cap bounds the gate however large the covariance
    S = innovation_covariance(loose, np.full(2, 0.02))
    cost, d2 = gaussian_nll_cost(pred, S, det)
    g = gate(cost, d2, dist, d2_max=CHI2_2DOF_999, max_dist_m=0.3)
    assert np.isinf(g[1, 1])


def test_min_dist_keeps_close_pairs_under_an_overconfident_covariance():
    pred = np.zeros((1, 2))
    det = np.array([[0.05, 0.0]])
    S = innovation_covariance(np.eye(2)[None] * 1e-6, np.array([1e-3]))
    cost, d2 = gaussian_nll_cost(pred, S, det)
    dist = euclidean_distance(pred, det)
    assert np.isinf(gate(cost, d2, dist, d2_max=CHI2_2DOF_999, max_dist_m=1.0))[0, 0]
    assert np.isfinite(gate(cost, d2, dist, d2_max=CHI2_2DOF_999, max_dist_m=1.0, min_dist_m=0.08))[0, 0]


def test_mahalanobis_shapes_and_values():
    pred = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    det = np.array([[0.3, 0.4], [1.0, 1.0]])
    S = innovation_covariance(np.zeros((3, 2, 2)), np.array([[0.1, 0.1], [0.5, 0.5], [1.0, 1.0]]))
    assert S.shape == (3, 2, 2, 2)
    d2 = mahalanobis_sq(pred, S, det)
    assert d2.shape == (3, 2)
    assert d2[0, 0] == pytest.approx(0.25 / 0.01)
    assert d2[1, 1] == pytest.approx(0.0)
    assert euclidean_distance(pred, det)[0, 0] == pytest.approx(0.5)


def test_nll_cost_prefers_the_confident_track_at_equal_mahalanobis_distance():
    pred = np.array([[0.0, 0.0], [0.0, 0.0]])
    det = np.array([[0.1, 0.0]])
    cov = np.array([np.eye(2) * 0.01, np.eye(2) * 0.04])
    det_far = np.array([[0.2, 0.0]])
    c_near, _ = gaussian_nll_cost(pred[:1], innovation_covariance(cov[:1], [0.0]), det)
    c_far, _ = gaussian_nll_cost(pred[1:], innovation_covariance(cov[1:], [0.0]), det_far)
    assert c_near[0, 0] < c_far[0, 0]


def test_per_colour_assignment_never_crosses_colours():
    # The red track sits on the green detection; it must not take it.
    cost = euclidean_distance(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 0.0], [0.9, 0.0]]))
    matches, un_r, un_c = assign_per_color(cost, ["red", "green"], ["green", "red"])
    assert sorted(map(tuple, matches.tolist())) == [(0, 1), (1, 0)]
    matches, un_r, un_c = assign_per_color(cost, ["red", "red"], ["green", "blue"])
    assert matches.shape == (0, 2) and un_r.tolist() == [0, 1] and un_c.tolist() == [0, 1]


def test_empty_inputs():
    m, r, c = assign(np.zeros((0, 3)))
    assert m.shape == (0, 2) and r.size == 0 and c.tolist() == [0, 1, 2]
    m, r, c = assign_per_color(np.zeros((2, 0)), ["red", "red"], [])
    assert m.shape == (0, 2) and r.tolist() == [0, 1]
