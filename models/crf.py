"""Linear-chain conditional random field over real-valued observation sequences.

Model (M labels, D features, standardised observations z_t = (x_t - mean) / scale):

    score(y | x) = pi[y_0] + sum_t (W z_t + b)[y_t] + sum_{t>=1} A[y_{t-1}, y_t]
    p(y | x)     = exp(score(y | x)) / Z(x)

Training maximises the L2-regularised conditional log-likelihood summed over all sequences,

    J(theta) = sum_n log p(y^n | x^n) - (l2 / 2) * ||theta||^2,   theta = (W, b, A, pi),

with L-BFGS on the exact gradient from a log-space forward-backward (``training="joint"``).

``training="piecewise"`` (Sutton & McCallum's piecewise training) fits each factor on its own by
maximum likelihood: the state factor as an L2-penalised multinomial logistic regression of y_t on z_t
(penalty l2 on W), the transition and start factors as the observed label-transition and first-label
frequencies (add-one smoothed). They are combined as

    W z + b = evidence_scale * (W_lr z + b_lr - log prior),   A = log p(y_t | y_{t-1}),   pi = log p(y_0),

the label prior divided out of the per-observation posterior so that it is not counted twice
(once there, once in the transitions). Consecutive observations share most of their evidence (the
features look back over seconds), so multiplying their per-observation likelihoods overcounts it;
`evidence_scale` < 1 tempers that. Joint training learns transitions and state weights that fit
the training person's habits together (e.g. a drift toward one goal while evidence is weak); the
piecewise factors cannot, and read an unseen person's pushing better (README, Intent).

Mapping to CRFsuite's ``c2``: CRFsuite minimises ``-sum_n log p(y^n | x^n) + c2 * ||w||^2``, so the
same optimum is reached with ``c2 = l2 / 2`` when CRFsuite is given the same standardised features plus a
constant-1 attribute (which plays the role of ``b``). CRFsuite has no start weights; ``pi`` is the only
parameter without a counterpart there.

The time recursion is a blocked scan: the chain is cut into ~sqrt(N) chunks, the per-chunk prefix products
of the M x M transfer matrices are built with one vectorised step per chunk position (exponentiated and
renormalised row by row, log scales kept apart), one short pass carries the forward vector across chunk
boundaries, and every forward vector is then one vectorised vector-matrix product; forward and backward run
as one batch. Any non-finite result (pathological ranges of ~700 nats) falls back to an exact log-space
(log-sum-exp) version of the same scan; Viterbi uses its max-plus form. A training batch is a
single concatenated stream in which each sequence start uses a rank-1 "reset" matrix (every row equal to
pi + U_t), which factorises the stream into independent chains, so padding is never needed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from operator import add, mul
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

from pipeline.errors import ConfigError, InputError

FORMAT = "boxintent-crf"
VERSION = 1

# A standardised feature this many standard deviations out carries no more evidence than a saturated one;
# clipping keeps every state score finite for any finite input.
Z_CLIP = 1e6
_TINY_SUM = 1e-280  # below this a probability-space sum has lost its precision
_add_reduce = np.add.reduce
# Columns whose spread is below this fraction of their magnitude are numerically constant.
CONST_REL_STD = 1e-12
# Chunk length of the scaled scan, in units of sqrt(chain length).
CHUNK_FACTOR = 1.5
# Below this many matrices the scan runs as a plain recursion on vectors.
_SCAN_DIRECT = 16

ONLINE_METHODS = ("filter", "prefix-viterbi")
TRAINING_METHODS = ("joint", "piecewise")


def _serial_blas() -> threadpool_limits:
    """Context pinning BLAS to one thread: the products here are small ((N,D) x (D,M) with M ~ 3), so
    multi-threaded BLAS spends more on synchronisation than it saves (about 10x slower on a busy 2-core
    machine) and oversubscribes cores when several models train in parallel processes."""
    return threadpool_limits(limits=1, user_api="blas")


# ----------------------------------------------------------------------------------------------------------
# semiring products on stacks of M x M log-matrices


def _lse(a: np.ndarray, axis: int) -> np.ndarray:
    """log(sum(exp(a), axis)) without overflow; all -inf slices give -inf."""
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return np.log(np.sum(np.exp(a - m), axis=axis)) + np.squeeze(m, axis=axis)


def _lse_mul_safe(p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Log-semiring product R_ij = log sum_k exp(P_ik + G_kj): (C,M,M),(C,M,M) -> (C,M,M)."""
    return _lse(p[:, :, :, None] + g[:, None, :, :], axis=2)


def _max_mul(p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Max-plus product R_ij = max_k (P_ik + G_kj): (C,M,M),(C,M,M) -> (C,M,M)."""
    return np.max(p[:, :, :, None] + g[:, None, :, :], axis=2)


def _lse_vec(v: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Row vectors times log-matrices: (...,M),(...,M,M) -> (...,M)."""
    return _lse(v[..., :, None] + p, axis=-2)


def _max_vec(v: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.max(v[..., :, None] + p, axis=-2)


_Mul = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _scan(v0: np.ndarray, g: np.ndarray, mul: _Mul, vec: _Mul) -> np.ndarray:
    """All prefix vectors of a chain recursion a_t = a_{t-1} (x) G_t in a (log or max-plus) semiring.

    v0: (M,) initial vector a_0; g: (n,M,M) matrices G_1..G_n -> (n+1,M) vectors a_0..a_n.
    """
    n, m = g.shape[0], v0.shape[0]
    out = np.empty((n + 1, m))
    out[0] = v0
    if n <= _SCAN_DIRECT:
        for t in range(n):
            out[t + 1] = vec(out[t], g[t])
        return out
    # chunk length ~ sqrt(n) balances the in-chunk loop against the (recursive) scan of chunk totals
    length = max(4, int(math.sqrt(n)))
    chunks = -(-n // length)
    pad = chunks * length - n
    if pad:
        ident = np.full((pad, m, m), -1e300)
        ident[:, np.arange(m), np.arange(m)] = 0.0
        g = np.concatenate([g, ident], axis=0)
    blocks = g.reshape(chunks, length, m, m)
    prefix = np.empty_like(blocks)
    prefix[:, 0] = blocks[:, 0]
    for k in range(1, length):
        prefix[:, k] = mul(prefix[:, k - 1], blocks[:, k])
    starts = _scan(v0, prefix[:, -1], mul, vec)[:-1]  # (chunks, M): vector entering each chunk
    inner = vec(starts[:, None, :], prefix)  # (chunks, length, M)
    out[1:] = inner.reshape(chunks * length, m)[:n]
    return out


def _rowmax(x: np.ndarray) -> np.ndarray:
    """Max over the last axis, (..., M) -> (...); an explicit loop over M columns is far cheaper than a
    numpy reduction along a short axis."""
    r = x[..., 0].copy()
    for j in range(1, x.shape[-1]):
        np.maximum(r, x[..., j], out=r)
    return r


def _scan_scaled(v0: np.ndarray, e: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Log-semiring prefix vectors a_t = lse_i(a_{t-1,i} + G_t[i,:]) of B independent recursions,
    computed in scaled probability space.

    v0: (B,M) log vectors a_0; e: (B,n,M,M) exp(G_t - shift_t), entries <= 1; shift: (B,n)
    -> (B,n+1,M) log vectors. Prefix products inside a chunk are renormalised row by row every step (row
    log scales accumulate in `log_row`), so a row underflows only if one matrix's rows differ by ~700 nats;
    that, and an all-zero vector, shows up as a non-finite output, on which callers use the safe path.
    """
    bsz, n, m = e.shape[0], e.shape[1], v0.shape[1]
    out = np.empty((bsz, n + 1, m))
    out[:, 0] = v0
    if n == 0:
        return out
    # chunk length: the in-chunk loop (length steps on many small matrices) costs more per step than the
    # pass over chunks (one vector each), hence somewhat longer chunks than sqrt(n)
    length = max(1, int(round(CHUNK_FACTOR * math.sqrt(n))))
    chunks = -(-n // length)
    full = chunks - 1
    rem = n - full * length
    # position-major layout (length, B*chunks, M, M) so every in-loop slice is contiguous, filled in one
    # strided copy; the padded tail of the last chunk holds identity matrices
    blocks = np.empty((length, bsz * chunks, m, m))
    view = blocks.reshape(length, bsz, chunks, m, m).transpose(1, 2, 0, 3, 4)  # (B, chunks, length, M, M)
    view[:, :full] = e[:, : full * length].reshape(bsz, full, length, m, m)
    view[:, full, :rem] = e[:, full * length :]
    view[:, full, rem:] = np.eye(m)
    shift_b = np.zeros((length, bsz * chunks))
    shift_view = shift_b.reshape(length, bsz, chunks).transpose(1, 2, 0)
    shift_view[:, :full] = shift[:, : full * length].reshape(bsz, full, length)
    shift_view[:, full, :rem] = shift[:, full * length :]
    prefix = np.empty_like(blocks)
    prefix[0] = blocks[0]
    rows = np.empty((length, bsz * chunks, m))
    rows[0] = 1.0
    # An underflowed row (max 0) divides 0/0 here; the NaN it leaves is the caller's cue to take the
    # safe path, so the division warning is expected and silenced.
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(1, length):
            # P_k = diag(1/r) P_{k-1} E_k with r the row maxima; written in place, no temporaries
            p, r = prefix[k], rows[k]
            np.matmul(prefix[k - 1], blocks[k], out=p)
            np.maximum(p[:, :, 0], p[:, :, -1], out=r)
            for j in range(1, m - 1):
                np.maximum(r, p[:, :, j], out=r)
            np.divide(p, r[:, :, None], out=p)
    with np.errstate(divide="ignore"):
        log_row = np.cumsum(np.log(rows), axis=0)  # (length, B*chunks, M): log scale of row i of prefix k
    log_shift = np.cumsum(shift_b, axis=0)  # (length, B*chunks)
    # chunk totals with their row scales folded in, then a sequential pass over chunks
    last = log_row[-1]
    last_max = _rowmax(last)
    totals = (np.exp(last - last_max[:, None])[:, :, None] * prefix[-1]).reshape(bsz, chunks, m, m)
    starts = np.empty((bsz, chunks, m))
    tops = np.empty((bsz, chunks))
    v0_max = _rowmax(v0)
    vec = np.exp(v0 - v0_max[:, None])[:, None, :]  # (B,1,M)
    for c in range(chunks):
        starts[:, c] = vec[:, 0]
        nxt = vec @ totals[:, c]
        top = _rowmax(nxt)  # (B,1)
        if not (top > 0).all():  # a whole vector underflowed: only the safe path can continue
            out[:, 1:] = np.nan
            return out
        vec = nxt / top[:, :, None]
        tops[:, c] = top[:, 0]
    # log scale of the vector entering each chunk
    log_step = np.log(tops) + (last_max + log_shift[-1]).reshape(bsz, chunks)
    log_start = np.cumsum(log_step, axis=1) - log_step + v0_max[:, None]  # (B, chunks), exclusive
    # every forward vector at once: a_{c,k} = start_c P_{c,k}
    with np.errstate(divide="ignore"):
        q = np.log(starts.reshape(bsz * chunks, m))[None] + log_row  # (length, B*chunks, M)
    q_max = _rowmax(q)
    inner = np.einsum("kci,kcij->kcj", np.exp(q - q_max[:, :, None]), prefix)
    with np.errstate(divide="ignore"):
        inner = np.log(inner) + (q_max + log_shift + log_start.reshape(-1)[None, :])[:, :, None]
    inner = inner.transpose(1, 0, 2).reshape(bsz, chunks * length, m)
    out[:, 1:] = inner[:, :n]
    return out


# ----------------------------------------------------------------------------------------------------------
# forward-backward on a concatenated stream


def _transfer(u: np.ndarray, a: np.ndarray, pi: np.ndarray, is_start: np.ndarray) -> np.ndarray:
    """Log transfer matrices G_t[i,j] for t = 1..N-1: A_ij + U_tj, or pi_j + U_tj at sequence starts.

    u: (N,M) state scores, a: (M,M), pi: (M,), is_start: (N,) bool -> (N-1,M,M).
    """
    g = a[None, :, :] + u[1:, None, :]
    reset = is_start[1:]
    if reset.any():
        g[reset] = (pi[None, :] + u[1:][reset])[:, None, :]
    return g


class _Chain:
    """Forward-backward on a stream of independent chains (each sequence start resets the chain).

    u: (N,M) state scores, a: (M,M), pi: (M,), is_start: (N,) bool. Results: alpha, beta (N,M) log
    forward/backward vectors; log_z, the sum of the chains' log partition functions.
    """

    def __init__(self, u: np.ndarray, a: np.ndarray, pi: np.ndarray, is_start: np.ndarray):
        self.u = u
        n, m = u.shape
        reset = is_start[1:]
        self.a_max = float(a.max())
        self.ea = np.exp(a - self.a_max)
        u_max = _rowmax(u)
        eu = np.exp(u - u_max[:, None])
        # exp(G_t) = kernel_t * exp(U_t) per column; the kernel is exp(A), or rows of exp(pi) at resets
        pi_max = float(pi.max())
        shift = u_max[1:] + np.where(reset, pi_max, self.a_max)
        # forward matrices, and the backward recursion's (reversed, transposed), run as one batch of two
        e = np.empty((2, n - 1, m, m))
        np.multiply(self.ea[None], eu[1:, None, :], out=e[0])
        if reset.any():
            e[0, reset] = np.exp(pi - pi_max)[None, None, :] * eu[1:][reset][:, None, :]
        e[1] = e[0, ::-1].transpose(0, 2, 1)
        v0 = pi + u[0]
        both = _scan_scaled(np.stack([v0, np.zeros(m)]), e, np.stack([shift, shift[::-1]]))
        self.alpha = both[0]
        self.beta = both[1, ::-1]
        self.log_z = float(_lse(self.alpha[-1], axis=0))
        if not (math.isfinite(self.log_z) and np.isfinite(self.alpha).all() and np.isfinite(self.beta).all()):
            g = _transfer(u, a, pi, is_start)
            gt = np.ascontiguousarray(g[::-1].transpose(0, 2, 1))
            self.alpha = _scan(v0, g, _lse_mul_safe, _lse_vec)
            self.beta = _scan(np.zeros(m), gt, _lse_mul_safe, _lse_vec)[::-1]
            self.log_z = float(_lse(self.alpha[-1], axis=0))

    def marginals(self) -> np.ndarray:
        """(N,M) p(y_t = j | x)."""
        return np.exp(self.alpha + self.beta - self.log_z)

    def pair_marginal_sum(self, weight: np.ndarray) -> np.ndarray:
        """sum_t weight_t p(y_{t-1}=i, y_t=j | x) over t = 1..N-1: weight (N-1,) -> (M,M).

        Factorised as exp(A_ij) * sum_t exp(alpha_{t-1,i}) exp(U_tj + beta_tj) / Z with per-t shifts; the
        combined shift is bounded by the range of A, so it cannot overflow.
        """
        fa = self.alpha[:-1]
        m1 = _rowmax(fa)
        left = np.exp(fa - m1[:, None])
        right = self.u[1:] + self.beta[1:]
        m2 = _rowmax(right)
        w = weight * np.exp(np.where(weight != 0, m1 + m2 + self.a_max - self.log_z, -np.inf))
        right = np.exp(right - m2[:, None]) * w[:, None]
        return self.ea * (left.T @ right)


def _viterbi(u: np.ndarray, a: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """Most probable label path of one chain: u (T,M) state scores -> (T,) label indices."""
    t_len, m = u.shape
    g = a[None, :, :] + u[1:, None, :]
    delta = _scan(pi + u[0], g, _max_mul, _max_vec)  # (T,M)
    back = np.argmax(delta[:-1, :, None] + a[None, :, :], axis=1)  # (T-1,M): best y_{t-1} given y_t
    path = np.empty(t_len, dtype=np.intp)
    path[-1] = int(np.argmax(delta[-1]))
    if t_len > 1:
        # suffix composition of the back-pointer maps by pointer doubling: comp[t] maps y_{T-1} -> y_t
        comp = np.empty((t_len - 1, m), dtype=np.intp)
        comp[:] = back
        span = 1
        while span < t_len - 1:
            # comp[t] currently maps y_{min(t+span,T-1)} -> y_t; extend by composing with comp[t+span]
            head = comp[: t_len - 1 - span]
            comp[: t_len - 1 - span] = np.take_along_axis(head, comp[span:], axis=1)
            span *= 2
        path[:-1] = comp[:, path[-1]]
    return path


# ----------------------------------------------------------------------------------------------------------
# input checks


def _as_sequence(x: np.ndarray, n_features: int | None, what: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 2:
        raise ValueError(f"{what}: expected a (T, D) array, got shape {arr.shape}")
    if n_features is not None and arr.shape[1] != n_features:
        raise ValueError(f"{what}: expected D={n_features} features, got {arr.shape[1]}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what}: contains NaN or infinite values")
    return arr


def _as_labels(y: np.ndarray, t_len: int, what: str) -> np.ndarray:
    arr = np.asarray(y)
    if arr.ndim != 1 or arr.shape[0] != t_len:
        raise ValueError(f"{what}: expected ({t_len},) labels, got shape {arr.shape}")
    if arr.dtype.kind == "f":
        if not np.isfinite(arr).all() or not np.all(arr == np.round(arr)):
            raise ValueError(f"{what}: labels must be integers")
        arr = arr.astype(np.int64)
    elif arr.dtype.kind not in "iub":
        raise ValueError(f"{what}: labels must be integers, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def _column_stats(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std per column, overflow-free for huge magnitudes: (N,D) -> (D,), (D,); std 1 if constant."""
    mag = np.max(np.abs(x), axis=0) if x.shape[0] else np.zeros(x.shape[1])
    mag = np.where(mag > 0, mag, 1.0)
    xs = x / mag
    mean_s = xs.mean(axis=0)
    std_s = xs.std(axis=0)
    mean = mean_s * mag
    constant = std_s <= CONST_REL_STD * np.maximum(np.abs(mean_s), 1.0)
    std = np.where(constant, 1.0, std_s * mag)
    return mean, std


def _normalise_config(cfg: dict | None) -> dict | None:
    """A JSON round trip, so tuples/lists and int/float keys compare as they would after save/load."""
    if cfg is None:
        return None
    if not isinstance(cfg, dict):
        raise ValueError(f"feature_config must be a dict or None, got {type(cfg).__name__}")
    return json.loads(json.dumps(cfg, sort_keys=True))


# ----------------------------------------------------------------------------------------------------------


_ZIP_MAGIC = b"PK\x03\x04"


def _looks_like_npz(path: str | Path) -> bool:
    """True when the file starts like a zip archive (what .npz files are)."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(_ZIP_MAGIC)) == _ZIP_MAGIC
    except OSError:
        return False


def is_model_file(path: str | Path) -> bool:
    """True when `path` is an .npz archive that `save` wrote (any version): a file that training may
    replace, unlike any other file a mistyped --out names."""
    if not _looks_like_npz(path):
        return False
    try:
        with np.load(path, allow_pickle=False) as data:
            return "format" in data.files and str(data["format"]) == FORMAT
    except Exception:  # a damaged archive: not one to replace unasked either
        return False


class LinearChainCRF:
    """Linear-chain CRF with dense real-valued state features (estimator contract: parameters in
    ``__init__``, learned attributes ending in ``_``).

    l2: L2 penalty weight (l2/2 * ||theta||^2 against the log-likelihood summed over sequences; CRFsuite's
        c2 = l2/2). max_iter: L-BFGS iterations. tol: relative objective decrease at which L-BFGS stops
        (scipy's ``ftol``; the projected-gradient test uses tol per training step). standardize: learn
        on z-scored features. training: "joint" (the whole chain's likelihood) or "piecewise" (each
        factor's own, see the module's docstring; l2 then penalises the state factor's logistic
        regression, summed over observations). evidence_scale: the piecewise state factor's weight.
    """

    def __init__(
        self,
        l2: float = 1.0,
        max_iter: int = 200,
        tol: float = 1e-6,
        standardize: bool = True,
        training: str = "joint",
        evidence_scale: float = 1.0,
    ):
        self.l2 = l2
        self.max_iter = max_iter
        self.tol = tol
        self.standardize = standardize
        self.training = training
        self.evidence_scale = evidence_scale

    # ---- parameters -----------------------------------------------------------------------------------

    def _check_params(self) -> None:
        if not (isinstance(self.l2, int | float) and math.isfinite(self.l2) and self.l2 >= 0):
            raise ConfigError(f"l2 must be a finite number >= 0, got {self.l2!r}")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ConfigError(f"max_iter must be an integer >= 1, got {self.max_iter!r}")
        if not (isinstance(self.tol, int | float) and math.isfinite(self.tol) and self.tol > 0):
            raise ConfigError(f"tol must be a finite number > 0, got {self.tol!r}")
        if self.training not in TRAINING_METHODS:
            raise ConfigError(f"training must be one of {TRAINING_METHODS}, got {self.training!r}")
        scale = self.evidence_scale
        if not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0):
            raise ConfigError(f"evidence_scale must be a finite number > 0, got {scale!r}")
        if self.training == "joint" and scale != 1.0:
            raise ConfigError(f"evidence_scale applies to piecewise training only, got {scale!r} with joint")

    def get_params(self, deep: bool = True) -> dict:
        return {
            "l2": self.l2,
            "max_iter": self.max_iter,
            "tol": self.tol,
            "standardize": self.standardize,
            "training": self.training,
            "evidence_scale": self.evidence_scale,
        }

    def _check_fitted(self) -> None:
        if not hasattr(self, "W_"):
            raise ValueError("LinearChainCRF is not fitted: call fit() or load() first")

    @property
    def n_features_(self) -> int:
        self._check_fitted()
        return int(self.W_.shape[1])

    def _standardise(self, x: np.ndarray) -> np.ndarray:
        """(T,D) raw -> (T,D) standardised and clipped to +-Z_CLIP."""
        with np.errstate(over="ignore"):
            z = (x - self.mean_) / self.scale_
        return np.clip(z, -Z_CLIP, Z_CLIP, out=z)

    def _state_scores(self, x: np.ndarray) -> np.ndarray:
        """(T,D) raw features -> (T,M) state scores U = W z + b."""
        return self._standardise(x) @ self.W_.T + self.b_

    # ---- training -------------------------------------------------------------------------------------

    def fit(
        self,
        X_list: Sequence[np.ndarray],
        y_list: Sequence[np.ndarray],
        feature_config: dict | None = None,
        init: LinearChainCRF | None = None,
    ) -> LinearChainCRF:
        """Learn W_, b_, A_, pi_ from sequences X_list[n] (T_n,D) with labels y_list[n] (T_n,) ints.

        init: a fitted model with the same classes and number of features whose parameters (in its
        standardised space) start the optimisation instead of zeros, e.g. the fit of a neighbouring
        setting; the optimum is the same, it is reached in fewer iterations.
        """
        self._check_params()
        if isinstance(X_list, np.ndarray) or isinstance(y_list, np.ndarray):
            raise ValueError("X_list and y_list must be lists of per-sequence arrays")
        if len(X_list) == 0:
            raise ValueError("fit: X_list is empty")
        if len(X_list) != len(y_list):
            raise ValueError(f"fit: {len(X_list)} feature sequences but {len(y_list)} label sequences")
        xs, ys = [], []
        n_features = None
        for i, (x, y) in enumerate(zip(X_list, y_list, strict=True)):
            x = _as_sequence(x, n_features, f"fit: X_list[{i}]")
            n_features = x.shape[1]
            xs.append(x)
            ys.append(_as_labels(y, x.shape[0], f"fit: y_list[{i}]"))
        keep = [i for i, x in enumerate(xs) if x.shape[0] > 0]
        if not keep:
            raise ValueError("fit: every sequence is empty")
        lengths = np.array([xs[i].shape[0] for i in keep])
        x_all = np.concatenate([xs[i] for i in keep], axis=0)
        y_all = np.concatenate([ys[i] for i in keep])
        self.feature_config_ = _normalise_config(feature_config)

        self.classes_ = np.unique(y_all)
        y_idx = np.searchsorted(self.classes_, y_all)
        m, d = self.classes_.shape[0], x_all.shape[1]
        if self.standardize:
            self.mean_, self.scale_ = _column_stats(x_all)
        else:
            self.mean_, self.scale_ = np.zeros(d), np.ones(d)
        z = self._standardise(x_all)
        is_start = np.zeros(x_all.shape[0], dtype=bool)
        is_start[np.concatenate([[0], np.cumsum(lengths)[:-1]])] = True
        if self.training == "piecewise":
            if init is not None:
                raise ValueError("fit: init applies to joint training only")
            self._fit_piecewise(z, y_idx, is_start, m)
            return self

        objective = _Objective(z, y_idx, is_start, m, float(self.l2))
        theta0 = np.zeros(objective.size)
        if init is not None:
            init._check_fitted()
            if init.n_features_ != d or not np.array_equal(np.asarray(init.classes_), self.classes_):
                raise ValueError(
                    f"fit: init has {init.n_features_} features and classes {list(init.classes_)}, "
                    f"the data {d} and {list(self.classes_)}"
                )
            theta0 = np.concatenate([init.W_.ravel(), init.b_, init.A_.ravel(), init.pi_])
        res = self._minimise(objective, theta0, z.shape[0])
        self.W_, self.b_, self.A_, self.pi_ = objective.unpack(res.x)
        self.n_iter_ = int(res.nit)
        self.converged_ = bool(res.success)
        return self

    def _minimise(self, objective: Callable, theta0: np.ndarray, n_obs: int):
        """L-BFGS on `objective` (value and gradient) from theta0, stopped by max_iter and tol per observation."""
        options = {"maxiter": int(self.max_iter), "ftol": float(self.tol), "gtol": float(self.tol) * n_obs}
        with _serial_blas():
            return minimize(objective, theta0, jac=True, method="L-BFGS-B", options=options)

    def _fit_piecewise(self, z: np.ndarray, y: np.ndarray, is_start: np.ndarray, m: int) -> None:
        """W_, b_, A_, pi_ by piecewise training (module docstring) on standardised z (N,D), labels y (N,)."""
        objective = _SoftmaxObjective(z, y, m, float(self.l2))
        res = self._minimise(objective, np.zeros(objective.size), z.shape[0])
        w, b = objective.unpack(res.x)
        inside = ~is_start[1:]
        transitions = np.ones((m, m))  # add-one: a transition never seen in training stays possible
        np.add.at(transitions, (y[:-1][inside], y[1:][inside]), 1.0)
        firsts = np.ones(m) + np.bincount(y[is_start], minlength=m)
        prior = (np.bincount(y, minlength=m) + 1.0) / (y.shape[0] + m)
        scale = float(self.evidence_scale)
        self.W_ = scale * w
        self.b_ = scale * (b - np.log(prior))
        self.A_ = np.log(transitions / transitions.sum(axis=1, keepdims=True))
        self.pi_ = np.log(firsts / firsts.sum())
        self.n_iter_ = int(res.nit)
        self.converged_ = bool(res.success)

    # ---- inference ------------------------------------------------------------------------------------

    def _one(self, x: np.ndarray, what: str) -> np.ndarray:
        self._check_fitted()
        return _as_sequence(x, self.n_features_, what)

    def predict(self, X: np.ndarray | Sequence[np.ndarray]) -> np.ndarray | list[np.ndarray]:
        """Viterbi labels (in classes_ values): (T,D) -> (T,); a list of sequences -> a list."""
        if isinstance(X, list | tuple):
            return [self.predict(x) for x in X]
        x = self._one(X, "predict")
        if x.shape[0] == 0:
            return self.classes_[:0].copy()
        with _serial_blas():
            return self.classes_[_viterbi(self._state_scores(x), self.A_, self.pi_)]

    def predict_marginals(self, X: np.ndarray | Sequence[np.ndarray]) -> np.ndarray | list[np.ndarray]:
        """Smoothed marginals p(y_t | x_1..T), columns in classes_ order: (T,D) -> (T,M); lists map."""
        if isinstance(X, list | tuple):
            return [self.predict_marginals(x) for x in X]
        x = self._one(X, "predict_marginals")
        m = self.classes_.shape[0]
        if x.shape[0] == 0:
            return np.zeros((0, m))
        with _serial_blas():
            u = self._state_scores(x)
            p = _Chain(u, self.A_, self.pi_, np.zeros(x.shape[0], dtype=bool)).marginals()
        return p / p.sum(axis=1, keepdims=True)

    def log_likelihood(
        self, X_list: np.ndarray | Sequence[np.ndarray], y_list: np.ndarray | Sequence[np.ndarray]
    ) -> float:
        """Sum over sequences of log p(y | x) (no penalty); accepts one (T,D),(T,) pair or lists of them."""
        self._check_fitted()
        if isinstance(X_list, np.ndarray):
            X_list, y_list = [X_list], [y_list]
        if len(X_list) != len(y_list):
            raise ValueError(f"log_likelihood: {len(X_list)} feature sequences but {len(y_list)} label sequences")
        total = 0.0
        for i, (x, y) in enumerate(zip(X_list, y_list, strict=True)):
            x = self._one(x, f"log_likelihood: X_list[{i}]")
            y = _as_labels(y, x.shape[0], f"log_likelihood: y_list[{i}]")
            if x.shape[0] == 0:
                continue
            idx = np.searchsorted(self.classes_, y)
            idx = np.minimum(idx, self.classes_.shape[0] - 1)
            if not np.array_equal(self.classes_[idx], y):
                raise ValueError(f"log_likelihood: y_list[{i}] has labels outside classes_ {self.classes_.tolist()}")
            with _serial_blas():
                u = self._state_scores(x)
                log_z = _Chain(u, self.A_, self.pi_, np.zeros(x.shape[0], dtype=bool)).log_z
            score = self.pi_[idx[0]] + u[np.arange(idx.shape[0]), idx].sum() + self.A_[idx[:-1], idx[1:]].sum()
            total += float(score) - log_z
        return total

    def online(self, method: str = "filter") -> OnlineDecoder:
        """A constant-memory on-line decoder ("filter" or "prefix-viterbi", see OnlineDecoder)."""
        self._check_fitted()
        return OnlineDecoder(self, method)

    # ---- persistence ----------------------------------------------------------------------------------

    def save(self, path: str | Path) -> None:
        """Write the model as a small .npz (no pickles) at exactly `path`."""
        self._check_fitted()
        arrays = {
            "format": np.array(FORMAT),
            "version": np.array(VERSION),
            "hyperparameters": np.array(json.dumps(self.get_params(), sort_keys=True)),
            "feature_config": np.array(json.dumps(self.feature_config_, sort_keys=True)),
            "classes": self.classes_,
            "W": self.W_,
            "b": self.b_,
            "A": self.A_,
            "pi": self.pi_,
            "mean": self.mean_,
            "scale": self.scale_,
            "n_iter": np.array(self.n_iter_),
        }
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> LinearChainCRF:
        """Read a model written by `save`; InputError for a missing/corrupt file or another format/version."""
        try:
            with np.load(path, allow_pickle=False) as data:
                fields = {k: data[k] for k in data.files}
        except FileNotFoundError:
            raise InputError(f"{path}: CRF model file not found") from None
        except (PermissionError, IsADirectoryError) as exc:
            raise InputError(f"CRF model file {path}: cannot read ({exc.strerror})") from None
        except (OSError, ValueError, EOFError) as exc:
            # np.load falls back to unpickling anything that is neither a zip nor a .npy file, so for an
            # arbitrary file its message ("contains pickled data") would point the wrong way.
            if _looks_like_npz(path):
                raise InputError(f"CRF model file {path} is not a readable .npz: {exc}") from None
            raise InputError(f"{path} is not a boxintent model (not an .npz archive)") from None
        except Exception as exc:  # zipfile.BadZipFile and friends raised from inside np.load
            raise InputError(f"CRF model file {path} is corrupt: {exc}") from None
        fmt = str(fields.get("format", ""))
        if fmt != FORMAT:
            raise InputError(f"{path} is not a {FORMAT} model (format {fmt!r})")
        try:
            version = int(fields["version"])
            if version != VERSION:
                raise InputError(f"{path}: {FORMAT} version {version} is not supported (expected {VERSION})")
            hyper = json.loads(str(fields["hyperparameters"]))
            model = cls(**hyper)
            try:
                model._check_params()
            except ConfigError as exc:
                raise InputError(f"{path}: {FORMAT} model has invalid hyperparameters: {exc}") from None
            model.feature_config_ = json.loads(str(fields["feature_config"]))
            model.classes_ = np.asarray(fields["classes"])
            model.W_ = np.asarray(fields["W"], dtype=float)
            model.b_ = np.asarray(fields["b"], dtype=float)
            model.A_ = np.asarray(fields["A"], dtype=float)
            model.pi_ = np.asarray(fields["pi"], dtype=float)
            model.mean_ = np.asarray(fields["mean"], dtype=float)
            model.scale_ = np.asarray(fields["scale"], dtype=float)
            model.n_iter_ = int(fields["n_iter"])
        except InputError:
            raise
        except (KeyError, ValueError, TypeError) as exc:
            raise InputError(f"{path}: {FORMAT} model is incomplete or malformed: {exc}") from None
        m, d = model.classes_.shape[0], model.mean_.shape[0]
        shapes_ok = (
            model.classes_.ndim == 1
            and model.W_.shape == (m, d)
            and model.b_.shape == (m,)
            and model.A_.shape == (m, m)
            and model.pi_.shape == (m,)
            and model.scale_.shape == (d,)
        )
        finite = all(np.isfinite(a).all() for a in (model.W_, model.b_, model.A_, model.pi_, model.mean_))
        if not shapes_ok or not finite or not (model.scale_ > 0).all():
            raise InputError(f"{path}: {FORMAT} model has inconsistent or non-finite arrays")
        _check_classes(model.classes_, path)
        return model

    def check_feature_config(self, expected: dict) -> None:
        """ConfigError naming the first differing key if the stored feature configuration != `expected`."""
        self._check_fitted()
        stored = self.feature_config_
        want = _normalise_config(expected)
        if stored is None or want is None:
            if stored != want:
                raise ConfigError(
                    "feature configuration mismatch: the model stores "
                    f"{'none' if stored is None else 'one'} but the pipeline has "
                    f"{'none' if want is None else 'one'}"
                )
            return
        for key in sorted(set(stored) | set(want)):
            if key not in stored:
                raise ConfigError(
                    f"feature configuration mismatch at key {key!r}: not stored in the model (it was trained by an "
                    "earlier version of the features; retrain it: boxintent train)"
                )
            if key not in want:
                raise ConfigError(f"feature configuration mismatch at key {key!r}: not in the pipeline's config")
            if stored[key] != want[key]:
                raise ConfigError(
                    f"feature configuration mismatch at key {key!r}: model {_brief(stored[key])} != pipeline "
                    f"{_brief(want[key])} (use the --config the model was trained with, or retrain: boxintent train)"
                )


def _check_classes(classes: np.ndarray, path: str | Path) -> None:
    """InputError unless `classes` are integers, distinct and ascending, as `fit` writes them
    (np.unique): a repeated class would split one label's probability over two rows, and
    `log_likelihood` looks labels up by binary search."""
    if classes.dtype.kind not in "iu":
        raise InputError(f"{path}: {FORMAT} model classes must be integer labels, got {classes.dtype} values")
    if classes.size > 1 and not (np.diff(classes) > 0).all():
        raise InputError(
            f"{path}: {FORMAT} model classes {classes.tolist()} must be distinct and ascending "
            "(as training writes them)"
        )


def _brief(value: object, limit: int = 60) -> str:
    """A config value short enough for a one-line error (long lists are summarised)."""
    text = repr(value)
    if len(text) <= limit:
        return text
    if isinstance(value, list):
        return f"[{len(value)} items: {repr(value[0])[:20]}, ..., {repr(value[-1])[:20]}]"
    return text[: limit - 3] + "..."


class _Objective:
    """Negative penalised log-likelihood and its exact gradient on a concatenated stream.

    z: (N,D) standardised features, y: (N,) label indices, is_start: (N,) bool sequence starts.
    Parameter vector layout: W (M*D), b (M), A (M*M), pi (M).
    """

    def __init__(self, z: np.ndarray, y: np.ndarray, is_start: np.ndarray, m: int, l2: float):
        self.z, self.y, self.is_start, self.m, self.l2 = z, y, is_start, m, l2
        n, d = z.shape
        self.d = d
        self.size = m * d + m + m * m + m
        onehot = np.zeros((n, m))
        onehot[np.arange(n), y] = 1.0
        self.cont = ~is_start[1:]  # transitions inside a sequence, indexed t-1 for t = 1..N-1
        self.cont_w = self.cont.astype(float)
        self.y_prev, self.y_next = y[:-1][self.cont], y[1:][self.cont]
        self.y_first = y[is_start]
        self.rows = np.arange(n)
        # empirical feature counts (constant over the optimisation)
        self.emp_w = onehot.T @ z
        self.emp_b = onehot.sum(axis=0)
        self.emp_a = np.zeros((m, m))
        np.add.at(self.emp_a, (self.y_prev, self.y_next), 1.0)
        self.emp_pi = onehot[is_start].sum(axis=0)

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        m, d = self.m, self.d
        i = m * d
        w = theta[:i].reshape(m, d).copy()
        b = theta[i : i + m].copy()
        a = theta[i + m : i + m + m * m].reshape(m, m).copy()
        pi = theta[i + m + m * m :].copy()
        return w, b, a, pi

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        w, b, a, pi = self.unpack(theta)
        u = self.z @ w.T + b
        chain = _Chain(u, a, pi, self.is_start)
        log_z = chain.log_z
        marg = chain.marginals()  # (N,M) p(y_t = j | x)
        xi_sum = chain.pair_marginal_sum(self.cont_w)  # (M,M) expected transition counts inside sequences
        score = u[self.rows, self.y].sum() + pi[self.y_first].sum() + a[self.y_prev, self.y_next].sum()
        loglik = float(score) - log_z
        grad = np.concatenate(
            [
                (self.emp_w - marg.T @ self.z).ravel(),
                self.emp_b - marg.sum(axis=0),
                (self.emp_a - xi_sum).ravel(),
                self.emp_pi - marg[self.is_start].sum(axis=0),
            ]
        )
        value = -loglik + 0.5 * self.l2 * float(theta @ theta)
        return value, -grad + self.l2 * theta


class _SoftmaxObjective:
    """Negative L2-penalised log-likelihood of a multinomial logistic regression and its gradient.

    z: (N,D) standardised features, y: (N,) label indices. Parameters: W (M*D), penalised, then b (M).
    """

    def __init__(self, z: np.ndarray, y: np.ndarray, m: int, l2: float):
        self.z, self.m, self.l2 = z, m, l2
        self.d = z.shape[1]
        self.size = m * self.d + m
        self.onehot = np.zeros((z.shape[0], m))
        self.onehot[np.arange(z.shape[0]), y] = 1.0

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = self.m * self.d
        return theta[:i].reshape(self.m, self.d).copy(), theta[i:].copy()

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        w, b = self.unpack(theta)
        u = self.z @ w.T + b
        log_p = u - _lse(u, axis=1)[:, None]
        resid = self.onehot - np.exp(log_p)
        value = -float((log_p * self.onehot).sum()) + 0.5 * self.l2 * float((w * w).sum())
        grad = np.concatenate([(-(resid.T @ self.z) + self.l2 * w).ravel(), -resid.sum(axis=0)])
        return value, grad


class OnlineDecoder:
    """Per-observation decoder over a fitted LinearChainCRF, O(M^2 + MD) time and constant memory per step.

    method "filter": `label` is argmax of the filtered posterior p(y_t | x_1..t).
    method "prefix-viterbi": `label` is the last label of the Viterbi path over x_1..t (max-product
    forward recursion); `proba` is still the filtered posterior. Both are None before the first step
    (after `step_unobserved` alone: the start distribution and its most likely label).
    Call `step` once per observation, in order; `reset` starts a new sequence.
    """

    def __init__(self, model: LinearChainCRF, method: str = "filter"):
        if method not in ONLINE_METHODS:
            raise ConfigError(f"online method must be one of {ONLINE_METHODS}, got {method!r}")
        self.method = method
        self.classes = model.classes_
        # Standardisation folded into the weights: W ((x - mean) / scale) + b = (W / scale) x + b - (W / scale) mean.
        self._w = np.ascontiguousarray(model.W_ / model.scale_)
        self._b = model.b_ - self._w @ model.mean_
        self._a = model.A_.copy()
        self._pi = model.pi_.copy()
        self._mean = model.mean_.copy()
        self._n_features = model.W_.shape[1]
        self._viterbi = method == "prefix-viterbi"
        with np.errstate(over="ignore"):
            self._x_hi = self._mean + Z_CLIP * model.scale_
            self._x_lo = self._mean - Z_CLIP * model.scale_
        # p(y_{t-1}) and exp(A - max A) for the filter's sum-product in probability space
        self._shift = float(self._a.max()) if self._a.size else 0.0
        self._ea_cols: list[list[float]] = np.exp(self._a - self._shift).T.tolist()
        self._a_cols: list[list[float]] = self._a.T.tolist()  # (M,) columns A[:, j]
        self._labels: list = list(self.classes)
        self._pi_list: list[float] = self._pi.tolist()
        self._b_list: list[float] = self._b.tolist()
        self.reset()

    def reset(self) -> None:
        # log p(y_t | x_1..t) = _log_alpha_un - _log_norm, (M,); normalised only where needed (the
        # filter's underflow branch), as the normalised values are not needed at every step
        self._log_alpha_un: list[float] | None = None
        self._log_norm = 0.0
        self._delta: list[float] | None = None  # max-product forward scores, shifted to max 0, (M,)
        self.proba: np.ndarray | None = None
        self._prev_p: list[float] = []  # proba as floats
        self.label = None

    def step_unobserved(self) -> np.ndarray:
        """One time step without an observation (nothing was in view) -> (M,) belief in classes_ order.

        Before the first observation the chain has not started: the belief is its start distribution
        softmax(pi), the state is left as it was, and the first `step` starts the chain as if this had
        not been called. After it, the filter predicts one step through the transitions alone,
        p(y_t | x_1..t-1) = sum_i p(y_{t-1} = i | x_1..t-1) exp(A_ij) / Z; so does the prefix Viterbi.
        """
        if self._log_alpha_un is None:
            mx = max(self._pi_list)
            e = [math.exp(v - mx) for v in self._pi_list]
            tot = sum(e)
            p = np.array([v / tot for v in e])
            self.proba = p
            self.label = self._labels[e.index(max(e))]
            return p
        return self._advance([0.0] * len(self._labels))

    def step(self, x: np.ndarray) -> np.ndarray:
        """One observation x (D,) raw features -> (M,) p(y_t | x_1..t) in classes_ order."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self._n_features,):
            raise ValueError(f"step: expected ({self._n_features},) features, got shape {x.shape}")
        # one cheap reduction on the fast path (the ufunc's own, without `sum`'s argument handling);
        # only a non-finite sum needs the element-wise check
        if not math.isfinite(_add_reduce(x)) and not np.isfinite(x).all():
            raise ValueError("step: observation contains NaN or infinite values")
        # Clipping x to mean +- Z_CLIP scale before standardising clips z to +-Z_CLIP and keeps
        # (x - mean) / scale from overflowing.
        xc = np.minimum(x, self._x_hi)
        np.maximum(xc, self._x_lo, out=xc)
        # M is a handful of labels: from the products on, plain floats (numpy's per-call overhead
        # would dominate the M x M work).
        u = list(map(add, (self._w @ xc).tolist(), self._b_list))
        return self._advance(u)

    def _advance(self, u: list[float]) -> np.ndarray:
        """One step of the recursions with state scores u (M,) -> the filtered posterior (M,)."""
        exp = math.exp
        if self._log_alpha_un is None:
            la = list(map(add, self._pi_list, u))
            if self._viterbi:
                top = max(la)
                self._delta = [v - top for v in la]
        else:
            # forward filter: log alpha_t(j) = lse_i(log alpha_{t-1}(i) + A_ij) + U_tj
            # = log sum_i p(y_{t-1} = i) exp(A_ij) + U_tj, as log alpha_{t-1} is normalised; the
            # log-space form is kept for a column whose sum underflows.
            prev_p = self._prev_p
            shift = self._shift
            la = []
            for ecol, col, uj in zip(self._ea_cols, self._a_cols, u, strict=True):
                q = sum(map(mul, prev_p, ecol))
                if q > _TINY_SUM:
                    la.append(math.log(q) + shift + uj)
                    continue
                norm = self._log_norm
                s = [(l0 - norm) + aij for l0, aij in zip(self._log_alpha_un, col, strict=True)]
                mx = max(s)
                la.append(math.log(sum([exp(v - mx) for v in s])) + mx + uj)
            if self._viterbi:
                # max-product: delta_t(j) = max_i(delta_{t-1}(i) + A_ij) + U_tj
                dprev = self._delta
                dl = [
                    max([d0 + aij for d0, aij in zip(dprev, col, strict=True)]) + uj
                    for col, uj in zip(self._a_cols, u, strict=True)
                ]
                top = max(dl)
                self._delta = [v - top for v in dl]
        mx = max(la)
        e = [exp(v - mx) for v in la]
        tot = sum(e)
        self._log_alpha_un, self._log_norm = la, mx + math.log(tot)
        self._prev_p = prev_p = [v / tot for v in e]
        p = np.array(prev_p)
        self.proba = p
        scores = self._delta if self._viterbi else e
        self.label = self._labels[scores.index(max(scores))]
        return p
