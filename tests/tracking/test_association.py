"""Costs, gating and assignment."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from tracking.association import (
    CHI2_2DOF_999,
    assign,
    assign_per_color,
    euclidean_distance,
    gate,
    gaussian_nll_cost,
    innovation_covariance,
    mahalanobis_sq,
    track_detection_costs,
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


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fused_costs_equal_the_step_by_step_costs(seed):
    rng = np.random.default_rng(seed)
    n, k = 5, 7
    pred = rng.uniform(-1, 1, (n, 2))
    det = rng.uniform(-1, 1, (k, 2))
    L = rng.normal(0, 0.1, (n, 2, 2))
    cov = L @ L.transpose(0, 2, 1) + 1e-4 * np.eye(2)  # correlated, non-diagonal
    std = rng.uniform(0.01, 0.1, (n, k))
    cost, d2, dist = track_detection_costs(pred, cov, std, det)
    S = innovation_covariance(cov, std)
    cost_ref, d2_ref = gaussian_nll_cost(pred, S, det)
    # reference with a general solver, independent of the closed forms
    y = det[None] - pred[:, None]
    d2_solve = np.einsum("nki,nki->nk", y, np.linalg.solve(S, y[..., None])[..., 0])
    np.testing.assert_allclose(d2, d2_solve, rtol=1e-10)
    np.testing.assert_allclose(cost, d2_solve + np.linalg.slogdet(S)[1], rtol=1e-10)
    np.testing.assert_array_equal(cost, cost_ref)
    np.testing.assert_array_equal(d2, d2_ref)
    np.testing.assert_array_equal(dist, euclidean_distance(pred, det))


def _best_allowed(cost: np.ndarray) -> tuple[int, float]:
    """(largest number of allowed pairs, least cost among assignments of that size), by enumeration."""
    n, k = cost.shape
    best = (0, 0.0)
    for size in range(min(n, k), 0, -1):
        costs = [
            sum(cost[r, c] for r, c in zip(rows, cols, strict=True))
            for rows in itertools.combinations(range(n), size)
            for cols in itertools.permutations(range(k), size)
        ]
        finite = [c for c in costs if np.isfinite(c)]
        if finite:
            return size, min(finite)
    return best


@pytest.mark.parametrize("density", [0.15, 0.5, 0.9])
def test_sparse_gates_are_solved_optimally_with_or_without_the_solver(density):
    rng = np.random.default_rng(int(density * 100))
    fast_path = 0
    for _ in range(30):
        cost = np.where(rng.uniform(size=(4, 5)) < density, rng.uniform(0, 5, (4, 5)), np.inf)
        allowed = np.isfinite(cost)
        fast_path += int(allowed.sum(0).max() <= 1 and allowed.sum(1).max() <= 1)
        matches, un_r, un_c = assign(cost)
        size, total = _best_allowed(cost)
        assert len(matches) == size
        assert cost[matches[:, 0], matches[:, 1]].sum() == pytest.approx(total)
        assert sorted(un_r.tolist() + matches[:, 0].tolist()) == list(range(4))
        assert sorted(un_c.tolist() + matches[:, 1].tolist()) == list(range(5))
    if density < 0.2:
        assert fast_path > 0


def test_per_colour_assignment_equals_assignment_of_each_colour_alone():
    rng = np.random.default_rng(5)
    palette = ["red", "green", "blue"]
    for density in (0.2, 0.6):
        for _ in range(20):
            rows = list(rng.choice(palette, 6))
            cols = list(rng.choice(palette, 7))
            cost = np.where(rng.uniform(size=(6, 7)) < density, rng.uniform(0, 5, (6, 7)), np.inf)
            matches, un_r, un_c = assign_per_color(cost, rows, cols)
            expect = set()
            for color in palette:
                r = [i for i, c in enumerate(rows) if c == color]
                c = [j for j, cc in enumerate(cols) if cc == color]
                m, _, _ = assign(cost[np.ix_(r, c)]) if r and c else (np.zeros((0, 2), int), None, None)
                expect |= {(r[a], c[b]) for a, b in m.tolist()}
            assert set(map(tuple, matches.tolist())) == expect
            assert un_r.tolist() == sorted(set(range(6)) - {a for a, _ in expect})
            assert un_c.tolist() == sorted(set(range(7)) - {b for _, b in expect})


@pytest.mark.parametrize("seed", range(6))
def test_conflict_free_shortcut_agrees_with_the_solver(seed):
    """Sparse random gates: whether or not some row or column has two allowed pairs, the result
    has the solver's size and cost, and each track and detection is used at most once."""
    rng = np.random.default_rng(seed)
    for _ in range(40):
        n, k = rng.integers(1, 7, size=2)
        cost = np.where(rng.uniform(size=(n, k)) < 0.25, rng.uniform(0, 5, (n, k)), np.inf)
        matches, un_rows, un_cols = assign(cost)
        finite = np.isfinite(cost)
        ref_rows, ref_cols = linear_sum_assignment(np.where(finite, cost - 1e6, 0.0))
        keep = finite[ref_rows, ref_cols]
        assert len(matches) == int(keep.sum())
        assert cost[matches[:, 0], matches[:, 1]].sum() == pytest.approx(cost[ref_rows[keep], ref_cols[keep]].sum())
        assert sorted(matches[:, 0].tolist() + un_rows.tolist()) == list(range(n))
        assert sorted(matches[:, 1].tolist() + un_cols.tolist()) == list(range(k))
