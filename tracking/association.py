"""Track-to-detection association: vectorised costs, gating and the Hungarian method.

Rows are tracks (N), columns detections (K). A gated pair carries cost +inf; `assign`
solves the rectangular assignment on the finite pairs only, so a track is left to coast
rather than being matched to a detection outside its gate.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

# chi-square quantile with 2 degrees of freedom at 0.999: a squared Mahalanobis distance
# above it is a 1-in-1000 event for a correctly predicted box.
CHI2_2DOF_999 = 13.815510557964274


def euclidean_distance(a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
    """(N,2), (K,2) -> (N,K) Euclidean distances."""
    a_xy = np.asarray(a_xy, dtype=float).reshape(-1, 2)
    b_xy = np.asarray(b_xy, dtype=float).reshape(-1, 2)
    return np.linalg.norm(a_xy[:, None, :] - b_xy[None, :, :], axis=-1)


def innovation_covariance(pred_cov: np.ndarray, meas_std_m: np.ndarray) -> np.ndarray:
    """(N,2,2) track position covariances, (K,) or (N,K) measurement stds -> (N,K,2,2) S = P + R.

    A per-pair std lets the measurement noise depend on how the detection compares with
    the track (e.g. its area against the track's usual area).
    """
    pred_cov = np.asarray(pred_cov, dtype=float).reshape(-1, 2, 2)
    r = np.asarray(meas_std_m, dtype=float) ** 2
    r = np.broadcast_to(r if r.ndim == 2 else r.reshape(1, -1), (pred_cov.shape[0], r.shape[-1]))
    return pred_cov[:, None, :, :] + r[:, :, None, None] * np.eye(2)


def mahalanobis_sq(pred_xy: np.ndarray, S: np.ndarray, det_xy: np.ndarray) -> np.ndarray:
    """(N,2) predictions, (N,K,2,2) innovation covariances, (K,2) detections -> (N,K) d^2.

    d^2 = y^T S^-1 y with innovation y = z - H x-.
    """
    pred_xy = np.asarray(pred_xy, dtype=float).reshape(-1, 2)
    det_xy = np.asarray(det_xy, dtype=float).reshape(-1, 2)
    y = det_xy[None, :, :] - pred_xy[:, None, :]
    if y.size == 0:
        return np.zeros(y.shape[:2])
    sol = np.linalg.solve(S, y[..., None])[..., 0]
    return np.einsum("nki,nki->nk", y, sol)


def gaussian_nll_cost(
    pred_xy: np.ndarray, S: np.ndarray, det_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N,2), (N,K,2,2), (K,2) -> ((N,K) cost, (N,K) d^2).

    cost = d^2 + ln det S: twice the negative log-likelihood of the detection under the
    track's prediction (constant dropped). The log-determinant stops a coasting track with
    a wide covariance from winning detections that a confident track explains better.
    """
    d2 = mahalanobis_sq(pred_xy, S, det_xy)
    if d2.size == 0:
        return d2, d2
    _, logdet = np.linalg.slogdet(S)
    return d2 + logdet, d2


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
    finite = cost[allowed]
    shifted = np.where(allowed, cost - finite.min(), 0.0)
    big = (shifted.max() + 1.0) * (min(n, k) + 1)
    rows, cols = linear_sum_assignment(np.where(allowed, shifted - big, 0.0))
    keep = allowed[rows, cols]
    matches = np.column_stack((rows[keep], cols[keep])).astype(int)
    un_rows = np.setdiff1d(np.arange(n), matches[:, 0])
    un_cols = np.setdiff1d(np.arange(k), matches[:, 1])
    return matches, un_rows, un_cols


def assign_per_color(cost: np.ndarray, row_colors: list[str], col_colors: list[str]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like `assign`, but a track may only take a detection of its own colour.

    (N,K) cost, N row colours, K column colours -> (M,2) matches (indices into the full
    matrix), unmatched rows, unmatched cols.
    """
    cost = np.asarray(cost, dtype=float)
    rc = np.asarray(row_colors, dtype=object)
    cc = np.asarray(col_colors, dtype=object)
    matches = []
    for color in sorted(set(rc.tolist()) | set(cc.tolist())):
        r_idx = np.flatnonzero(rc == color)
        c_idx = np.flatnonzero(cc == color)
        m, _, _ = assign(cost[np.ix_(r_idx, c_idx)])
        if len(m):
            matches.append(np.column_stack((r_idx[m[:, 0]], c_idx[m[:, 1]])))
    matched = np.concatenate(matches).astype(int) if matches else np.zeros((0, 2), dtype=int)
    un_rows = np.setdiff1d(np.arange(cost.shape[0]), matched[:, 0])
    un_cols = np.setdiff1d(np.arange(cost.shape[1]), matched[:, 1])
    return matched, un_rows, un_cols
