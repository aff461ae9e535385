"""Track-to-detection association: vectorised costs, gating and the Hungarian method.

Rows are tracks (N), columns detections (K). A gated pair carries cost +inf; `assign`
solves the rectangular assignment on the finite pairs only, so a track is left to coast
rather than being matched to a detection outside its gate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

# chi-square quantile with 2 degrees of freedom at 0.999: a squared Mahalanobis distance
# above it is a 1-in-1000 event for a correctly predicted box.
CHI2_2DOF_999 = 13.815510557964274


def euclidean_distance(a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
    """(N,2), (K,2) -> (N,K) Euclidean distances."""
    a_xy = np.asarray(a_xy, dtype=float).reshape(-1, 2)
    b_xy = np.asarray(b_xy, dtype=float).reshape(-1, 2)
    # sqrt(dx^2 + dy^2) spelled out: several times cheaper than np.linalg.norm on small arrays
    dx = b_xy[None, :, 0] - a_xy[:, None, 0]
    dy = b_xy[None, :, 1] - a_xy[:, None, 1]
    return np.sqrt(dx * dx + dy * dy)


def innovation_covariance(pred_cov: np.ndarray, meas_std_m: np.ndarray) -> np.ndarray:
    """(N,2,2) track position covariances, (K,) or (N,K) measurement stds -> (N,K,2,2) S = P + R.

    A per-pair std lets the measurement noise depend on how the detection compares with
    the track (e.g. its area against the track's usual area).
    """
    pred_cov = np.asarray(pred_cov, dtype=float).reshape(-1, 2, 2)
    r = np.asarray(meas_std_m, dtype=float) ** 2
    r = np.broadcast_to(r if r.ndim == 2 else r.reshape(1, -1), (pred_cov.shape[0], r.shape[-1]))
    return pred_cov[:, None, :, :] + r[:, :, None, None] * np.eye(2)


def _d2_and_det(pred_xy: np.ndarray, S: np.ndarray, det_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,2), (N,K,2,2), (K,2) -> ((N,K) y^T S^-1 y, (N,K) det S), S inverted in closed form."""
    pred_xy = np.asarray(pred_xy, dtype=float).reshape(-1, 2)
    det_xy = np.asarray(det_xy, dtype=float).reshape(-1, 2)
    y0 = det_xy[None, :, 0] - pred_xy[:, None, 0]
    y1 = det_xy[None, :, 1] - pred_xy[:, None, 1]
    S = np.asarray(S, dtype=float)
    a, b, c, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1]
    det = a * d - b * c
    # S^-1 = [[d, -b], [-c, a]] / det S
    return (y0 * (d * y0 - b * y1) + y1 * (a * y1 - c * y0)) / det, det


def mahalanobis_sq(pred_xy: np.ndarray, S: np.ndarray, det_xy: np.ndarray) -> np.ndarray:
    """(N,2) predictions, (N,K,2,2) innovation covariances, (K,2) detections -> (N,K) d^2.

    d^2 = y^T S^-1 y with innovation y = z - H x-.
    """
    return _d2_and_det(pred_xy, S, det_xy)[0]


def gaussian_nll_cost(
    pred_xy: np.ndarray, S: np.ndarray, det_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N,2), (N,K,2,2), (K,2) -> ((N,K) cost, (N,K) d^2).

    cost = d^2 + ln det S: twice the negative log-likelihood of the detection under the
    track's prediction (constant dropped). The log-determinant stops a coasting track with
    a wide covariance from winning detections that a confident track explains better.
    """
    d2, det = _d2_and_det(pred_xy, S, det_xy)
    return d2 + np.log(det), d2


def track_detection_costs(
    pred_xy: np.ndarray, pred_cov: np.ndarray, meas_std_m: np.ndarray, det_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,2) predictions, (N,2,2) their covariances, (N,K) measurement stds, (K,2) detections
    -> ((N,K) cost, (N,K) d^2, (N,K) Euclidean distance).

    The same numbers as `gaussian_nll_cost(pred_xy, innovation_covariance(pred_cov, meas_std_m),
    det_xy)` and `euclidean_distance(pred_xy, det_xy)`, from the components of S = P + r I
    without forming the (N,K,2,2) array.
    """
    pred_xy = np.asarray(pred_xy, dtype=float).reshape(-1, 2)
    det_xy = np.asarray(det_xy, dtype=float).reshape(-1, 2)
    cov = np.asarray(pred_cov, dtype=float).reshape(-1, 2, 2)
    r = np.asarray(meas_std_m, dtype=float) ** 2  # (N,K)
    y0 = det_xy[None, :, 0] - pred_xy[:, None, 0]
    y1 = det_xy[None, :, 1] - pred_xy[:, None, 1]
    a = cov[:, 0, 0, None] + r
    d = cov[:, 1, 1, None] + r
    b = cov[:, 0, 1, None]
    c = cov[:, 1, 0, None]
    det = a * d - b * c
    # d^2 = y^T S^-1 y with S^-1 = [[d, -b], [-c, a]] / det S
    d2 = (y0 * (d * y0 - b * y1) + y1 * (a * y1 - c * y0)) / det
    return d2 + np.log(det), d2, np.sqrt(y0 * y0 + y1 * y1)


def rest_bonus_cost(
    cost: np.ndarray, rest_xy: np.ndarray, rest_std_m: np.ndarray, det_xy: np.ndarray, rest_weight: float
) -> np.ndarray:
    """(M,K) costs (`track_detection_costs`) of tracks hidden while still, (M,2) where they were
    last seen, (M,K) std of a detection of a box still there, (K,2) detections -> (M,K) costs.

    The motion model grows a hidden track's covariance as for a box that may be pushed at any
    moment, so after a few seconds a track hidden longer loses, through the log-determinant, a
    detection a few cm from where its box stood to a track hidden for less time whose box stood
    far away. Yet a box hidden while still has most likely not moved (the person stood by it or
    over it). The likelihood of a detection is the motion model's plus `rest_weight` times that of
    a box still where it was last seen; the cost is twice its negative log. Far from that spot the
    cost is the motion model's: a hidden still box is not held back against other tracks there,
    since a track whose box was moving when hidden may as well have stopped. `rest_weight` 0
    returns `cost` unchanged; `rest_std_m` must be > 0.
    """
    if rest_weight <= 0.0 or np.size(cost) == 0:
        return np.asarray(cost, dtype=float)
    r = np.asarray(rest_std_m, dtype=float) ** 2
    dx = det_xy[None, :, 0] - rest_xy[:, None, 0]
    dy = det_xy[None, :, 1] - rest_xy[:, None, 1]
    rest = (dx * dx + dy * dy) / r + 2.0 * np.log(r) - 2.0 * math.log(rest_weight)
    return -2.0 * np.logaddexp(-0.5 * rest, -0.5 * np.asarray(cost, dtype=float))


def gate(
    cost: np.ndarray,
    d2: np.ndarray,
    dist_m: np.ndarray,
    *,
    d2_max: float,
    max_dist_m: np.ndarray | float,
    min_dist_m: float = 0.0,
) -> np.ndarray:
    """(N,K) cost with +inf on pairs outside the gate.

    A pair passes when (d^2 <= d2_max or dist <= min_dist_m) and dist <= max_dist_m.
    `max_dist_m` is a scalar or an (N,) per-track metric cap; `min_dist_m` keeps pairs that
    are metrically close even when the covariance is overconfident.
    """
    cap = np.asarray(max_dist_m, dtype=float)
    if cap.ndim:
        cap = cap.reshape(-1, 1)
    ok = ((d2 <= d2_max) | (dist_m <= min_dist_m)) & (dist_m <= cap)
    return np.where(ok, np.asarray(cost, dtype=float), np.inf)


def assign(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Optimal assignment on (N,K) cost where +inf marks forbidden pairs.

    Returns (M,2) matched (row, col) pairs, unmatched rows, unmatched cols. Among all
    assignments it first maximises the number of allowed pairs, then minimises their cost
    (forbidden pairs get a cost larger than any sum of allowed ones).
    """
    cost = np.asarray(cost, dtype=float)
    n, k = cost.shape
    if n == 0 or k == 0:
        return np.zeros((0, 2), dtype=int), np.arange(n), np.arange(k)
    allowed = np.isfinite(cost)
    if not allowed.any():
        return np.zeros((0, 2), dtype=int), np.arange(n), np.arange(k)
    done = _pairs_if_conflict_free(allowed)
    if done is not None:
        return done
    finite = cost[allowed]
    shifted = np.where(allowed, cost - finite.min(), 0.0)
    big = (shifted.max() + 1.0) * (min(n, k) + 1)
    rows, cols = linear_sum_assignment(np.where(allowed, shifted - big, 0.0))
    keep = allowed[rows, cols]
    matches = np.column_stack((rows[keep], cols[keep])).astype(int)
    return matches, _unused(n, matches[:, 0]), _unused(k, matches[:, 1])


def _pairs_if_conflict_free(allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(M,2) pairs, unmatched rows, unmatched cols of an (N,K) mask with at most one allowed pair
    per row and per column (then taking every allowed pair is the one assignment of maximum
    size, so no solver is needed); None when some row or column has two.

    The allowed pairs come out row-sorted, so no row repeats when consecutive rows differ; no
    column repeats when marking the columns used leaves exactly K - M free.
    """
    rows, cols = allowed.nonzero()
    if len(rows) > 1 and not (rows[1:] != rows[:-1]).all():
        return None
    free_cols = np.ones(allowed.shape[1], dtype=bool)
    free_cols[cols] = False
    un_cols = free_cols.nonzero()[0]
    if len(un_cols) != allowed.shape[1] - len(cols):
        return None
    return np.stack((rows, cols), axis=1), _unused(allowed.shape[0], rows), un_cols


def _unused(n: int, used: np.ndarray) -> np.ndarray:
    """Sorted indices in 0..n-1 not in `used`."""
    free = np.ones(n, dtype=bool)
    free[used] = False
    return free.nonzero()[0]


def assign_per_color(cost: np.ndarray, row_colors: Sequence[str], col_colors: Sequence[str]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like `assign`, but a track may only take a detection of its own colour.

    (N,K) cost, N row colours, K column colours (lists or string arrays) -> (M,2) matches
    (indices into the full matrix, grouped by colour in sorted colour order), unmatched rows,
    unmatched cols.
    """
    cost = np.asarray(cost, dtype=float)
    n, k = cost.shape
    row_colors, col_colors = np.asarray(row_colors), np.asarray(col_colors)
    # Colours the solver must settle, and every allowed (row, column) pair with its colour.
    contested: set[object] = set()
    pair_rows = pair_cols = pair_colors = np.zeros(0, dtype=int)
    if n and k:
        allowed = np.isfinite(cost) & (row_colors[:, None] == col_colors[None, :])
        done = _pairs_if_conflict_free(allowed)
        if done is not None:
            return done
        # Only a colour with a row or a column of two allowed pairs needs the solver; every other
        # colour's allowed pairs are its assignment (as `assign` finds), taken from the mask.
        contested = set(row_colors[np.add.reduce(allowed, axis=1) > 1].tolist())
        contested.update(col_colors[np.add.reduce(allowed, axis=0) > 1].tolist())
        pair_rows, pair_cols = allowed.nonzero()
        pair_colors = row_colors[pair_rows]
    rows_of: dict[str, list[int]] = {}
    for i, color in enumerate(row_colors.tolist()):
        rows_of.setdefault(color, []).append(i)
    cols_of: dict[str, list[int]] = {}
    for j, color in enumerate(col_colors.tolist()):
        cols_of.setdefault(color, []).append(j)
    matches = []
    # Only colours with both tracks and detections can match anything.
    for color in sorted(rows_of.keys() & cols_of.keys()):
        if color not in contested:
            own = pair_colors == color
            if own.any():
                matches.append(np.column_stack((pair_rows[own], pair_cols[own])))
            continue
        r_idx = np.array(rows_of[color])
        c_idx = np.array(cols_of[color])
        m, _, _ = assign(cost[np.ix_(r_idx, c_idx)])
        if len(m):
            matches.append(np.column_stack((r_idx[m[:, 0]], c_idx[m[:, 1]])))
    matched = np.concatenate(matches).astype(int) if matches else np.zeros((0, 2), dtype=int)
    return matched, _unused(n, matched[:, 0]), _unused(k, matched[:, 1])
