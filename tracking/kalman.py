"""Constant-velocity Kalman filter for one box on the floor, in world metres.

State x = [x_m, y_m, vx_mps, vy_mps] (world frame), measurement z = [x_m, y_m].
The filter is a `filterpy.kalman.KalmanFilter` built by `make_cv_filter` from named
settings; `BoxFilter` wraps it with the time step taken from frame timestamps, so
irregular frame rates work, and with a coasting model for boxes hidden by the person.

A tracker steps a dozen filters every frame, so besides the per-box `predict` / `update`
(which call filterpy) there are batched twins, `predict_filters` and `update_filters`, that
apply the same equations to stacked states in one numpy pass and write the results back to
each filter. `CvModel` caches F and Q per time step, which is nearly constant in a video.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from pipeline.errors import ConfigError


@dataclass(frozen=True, slots=True)
class KalmanSettings:
    """Noise settings of the per-box filter.

    pos_meas_std_m: standard deviation of a detection's centroid (full, unoccluded box).
    accel_std_mps2: white-noise acceleration driving the velocity (Q of the CV model).
    init_vel_std_mps: prior standard deviation of the velocity of a new track.
    coast_velocity_tau_s: while a track is not seen its velocity decays as exp(-dt/tau),
        since hidden boxes are usually at rest or pushed slowly.
    max_pos_std_m: cap on the positional standard deviation, so a long-hidden box does
        not end up with an unbounded covariance (its position is bounded by the arena).
    """

    pos_meas_std_m: float = 0.02
    accel_std_mps2: float = 1.0
    init_vel_std_mps: float = 0.3
    coast_velocity_tau_s: float = 0.5
    max_pos_std_m: float = 1.0

    def __post_init__(self) -> None:
        for key in ("pos_meas_std_m", "accel_std_mps2", "init_vel_std_mps", "coast_velocity_tau_s",
                    "max_pos_std_m"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"kalman.{key} must be a finite number > 0, got {value!r}")


def cv_transition(dt_s: float, *, velocity_decay: float = 1.0, tau_s: float | None = None) -> np.ndarray:
    """(4,4) state transition over `dt_s` seconds.

    With velocity_decay a = exp(-dt/tau) < 1 the velocity relaxes toward zero and the
    position advances by the integral of the decaying velocity, tau * (1 - a) * v.
    """
    if velocity_decay >= 1.0 or tau_s is None:
        step = dt_s
    else:
        step = tau_s * (1.0 - velocity_decay)
    F = np.eye(4)
    F[0, 2] = F[1, 3] = step
    F[2, 2] = F[3, 3] = velocity_decay
    return F


def cv_process_noise(dt_s: float, accel_std_mps2: float) -> np.ndarray:
    """(4,4) discrete white-noise-acceleration Q for state order [x, y, vx, vy].

    Per axis Q = sigma_a^2 * [[dt^4/4, dt^3/2], [dt^3/2, dt^2]].
    """
    q = accel_std_mps2**2
    Q = np.zeros((4, 4))
    Q[0, 0] = Q[1, 1] = q * dt_s**4 / 4.0
    Q[0, 2] = Q[2, 0] = Q[1, 3] = Q[3, 1] = q * dt_s**3 / 2.0
    Q[2, 2] = Q[3, 3] = q * dt_s**2
    return Q


def make_cv_filter(xy_m: tuple[float, float] | np.ndarray, settings: KalmanSettings) -> KalmanFilter:
    """A filterpy KalmanFilter at rest at `xy_m` (2,) with the CV model's H and R."""
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.array([float(xy_m[0]), float(xy_m[1]), 0.0, 0.0])
    kf.H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    kf.R = np.eye(2) * settings.pos_meas_std_m**2
    kf.P = np.diag(
        [settings.pos_meas_std_m**2, settings.pos_meas_std_m**2, settings.init_vel_std_mps**2,
         settings.init_vel_std_mps**2]
    )
    kf.F = cv_transition(0.0)
    kf.Q = np.zeros((4, 4))
    return kf


# Entries of a 2x2 matrix's adjugate [[s11, -s01], [-s10, s00]], from its entries in row order.
_ADJUGATE_ORDER = np.array([3, 1, 2, 0])
_ADJUGATE_SIGN = np.array([1.0, -1.0, -1.0, 1.0])
_EYE4 = np.eye(4)
_EYE4.flags.writeable = False

# Distinct time steps kept by one CvModel; frame timestamps in integer nanoseconds give a
# handful of distinct steps per video, irregular ones are recomputed after a reset.
_MAX_CACHED_STEPS = 64


class CvModel:
    """F (seen and coasting) and Q of the constant-velocity model per time step, cached.

    One instance can be shared by every filter of a tracker; the cache is bounded.
    """

    def __init__(self, settings: KalmanSettings) -> None:
        self.settings = settings
        self._steps: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def matrices(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(4,4) F when seen, (4,4) F when coasting, (4,4) Q for a step of `dt_s` seconds (read-only)."""
        cached = self._steps.get(dt_s)
        if cached is not None:
            return cached
        if len(self._steps) >= _MAX_CACHED_STEPS:
            self._steps.clear()
        s = self.settings
        decay = math.exp(-dt_s / s.coast_velocity_tau_s)
        mats = (
            cv_transition(dt_s),
            cv_transition(dt_s, velocity_decay=decay, tau_s=s.coast_velocity_tau_s),
            cv_process_noise(dt_s, s.accel_std_mps2),
        )
        for m in mats:
            m.flags.writeable = False
        self._steps[dt_s] = mats
        return mats


class BoxFilter:
    """One box's filter: `predict(dt_s)` each frame, `update(z)` when it is seen.

    `kf.x_prior` / `kf.x_post` (filterpy) hold the last prediction and correction.
    `model` shares cached transition matrices between filters (one is made if omitted).
    """

    def __init__(
        self, xy_m: tuple[float, float] | np.ndarray, settings: KalmanSettings, *, model: CvModel | None = None
    ) -> None:
        self.settings = settings
        self.model = model if model is not None and model.settings == settings else CvModel(settings)
        self.kf = make_cv_filter(xy_m, settings)

    def predict(self, dt_s: float, *, coasting: bool = False) -> None:
        """Advance by `dt_s` seconds; `coasting` (unseen last frame) damps the velocity."""
        if dt_s <= 0.0:
            return
        F_seen, F_coast, Q = self.model.matrices(dt_s)
        # x- = F x ; P- = F P F^T + Q
        self.kf.predict(F=F_coast if coasting else F_seen, Q=Q)
        self._cap_position_covariance()

    def update(self, z_xy_m: tuple[float, float] | np.ndarray, *, meas_std_m: float | None = None) -> None:
        """Correct with a measured centroid (2,) metres; `meas_std_m` overrides R's std."""
        std = self.settings.pos_meas_std_m if meas_std_m is None else float(meas_std_m)
        # y = z - H x- ; S = H P- H^T + R ; K = P- H^T S^-1 ; x+ = x- + K y ; P+ = (I - K H) P-
        self.kf.update(np.asarray(z_xy_m, dtype=float).reshape(2), R=np.eye(2) * std**2)

    def _cap_position_covariance(self) -> None:
        # Scaling the positional block (and its cross terms) keeps P positive definite.
        P = self.kf.P
        var_max = float(max(P[0, 0], P[1, 1]))
        cap = self.settings.max_pos_std_m**2
        if var_max > cap:
            k = math.sqrt(cap / var_max)
            S = np.diag([k, k, 1.0, 1.0])
            self.kf.P = S @ P @ S

    @property
    def xy_m(self) -> np.ndarray:
        """(2,) position in metres."""
        return self.kf.x[:2].copy()

    @property
    def v_mps(self) -> np.ndarray:
        """(2,) velocity in metres per second."""
        return self.kf.x[2:].copy()

    @property
    def pos_cov(self) -> np.ndarray:
        """(2,2) position covariance in m^2."""
        return self.kf.P[:2, :2].copy()

    @property
    def pos_std_m(self) -> float:
        """RMS positional standard deviation sqrt(trace(P_pos)/2), metres."""
        return float(math.sqrt(0.5 * (self.kf.P[0, 0] + self.kf.P[1, 1])))

    @property
    def state(self) -> np.ndarray:
        """(4,) [x_m, y_m, vx_mps, vy_mps]."""
        return self.kf.x.copy()


def stack_states(filters: Sequence[BoxFilter]) -> tuple[np.ndarray, np.ndarray]:
    """N filters -> ((N,4) states, (N,4,4) covariances), copies."""
    if not filters:
        return np.zeros((0, 4)), np.zeros((0, 4, 4))
    return np.array([f.kf.x for f in filters], dtype=float), np.array([f.kf.P for f in filters], dtype=float)


def predict_filters(
    filters: Sequence[BoxFilter], dt_s: float, coasting: Sequence[bool], model: CvModel
) -> tuple[np.ndarray, np.ndarray]:
    """`BoxFilter.predict(dt_s, coasting=c)` for every filter in one numpy pass (`FilterBank.predict`).

    All filters must use `model.settings`. Writes x, P, x_prior, P_prior back to each filter
    and returns copies of the predicted ((N,4) states, (N,4,4) covariances); with `dt_s <= 0`
    nothing moves and the current states are returned.
    """
    if not filters:
        return stack_states(filters)
    bank = FilterBank(model)
    bank.bind(filters)
    X, P = bank.predict(dt_s, np.asarray(coasting, dtype=bool))
    return X.copy(), P.copy()


def update_filters(
    filters: Sequence[BoxFilter], z_xy_m: np.ndarray, meas_std_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """`BoxFilter.update(z_xy_m[i], meas_std_m=meas_std_m[i])` for every filter in one numpy pass
    (`FilterBank.update`).

    (M,2) measured centroids in metres, (M,) measurement stds in metres. Writes the posterior
    (and filterpy's y, S, SI, K, z) back to each filter; returns ((M,4) x+, (M,4,4) P+).
    """
    if not filters:
        return stack_states(filters)
    bank = FilterBank(filters[0].model)
    bank.bind(filters)
    return bank.update(np.arange(len(filters)), z_xy_m, meas_std_m)


class FilterBank:
    """The states of a set of `BoxFilter`s stacked in arrays that the filters share.

    After `bind(filters)` each filter's `kf.x`, `kf.P`, `kf.x_prior` and `kf.P_prior` are row
    views of the bank's (N,4) and (N,4,4) arrays, and `predict` / `update` apply the equations
    of `predict_filters` / `update_filters` to the stack in place: every filter sees its new
    state without a per-filter copy. A filter's first batched update also makes its `x_post`,
    `P_post`, `y`, `S`, `SI`, `K` and `z` row views. A filter whose `x` or `P` was rebound since
    (by filterpy's own `predict` / `update`, or by assignment) is read back at the next `bind`,
    so per-box and batched steps can be mixed freely.
    """

    def __init__(self, model: CvModel) -> None:
        self.model = model
        self._filters: list[BoxFilter] = []
        self._bind_arrays(0)

    def _bind_arrays(self, n: int) -> None:
        self.X = np.zeros((n, 4))
        self.P = np.zeros((n, 4, 4))
        self.X_prior = np.zeros((n, 4))
        self.P_prior = np.zeros((n, 4, 4))
        self.X_post = np.zeros((n, 4))
        self.P_post = np.zeros((n, 4, 4))
        self.Y = np.zeros((n, 2))
        self.S = np.zeros((n, 2, 2))
        self.SI = np.zeros((n, 2, 2))
        self.K = np.zeros((n, 4, 2))
        self.Z = np.zeros((n, 2))
        # Row views made once per bind: list(array) hands out one view per row.
        self._x_rows, self._P_rows = list(self.X), list(self.P)
        self._row_list = list(range(n))
        self._post_rows = list(zip(self.X_post, self.P_post, self.Y, self.S, self.SI, self.K, self.Z, strict=True))

    def __len__(self) -> int:
        return len(self._filters)

    @property
    def filters(self) -> list[BoxFilter]:
        return list(self._filters)

    def bind(self, filters: Sequence[BoxFilter]) -> None:
        """Make `filters` (in this order) the bank's rows; nothing to do when they already are."""
        filters = list(filters)
        if filters == self._filters and all(
            f.kf.x is x and f.kf.P is P for f, x, P in zip(filters, self._x_rows, self._P_rows, strict=True)
        ):
            return
        for f in filters:
            if f.model.settings != self.model.settings:
                raise ValueError("FilterBank: every filter must use the bank model's settings")
        n = len(filters)
        self._filters = filters
        self._bind_arrays(n)
        for i, f in enumerate(filters):
            kf = f.kf
            self.X[i] = np.asarray(kf.x, dtype=float).reshape(4)
            self.P[i] = kf.P
            self.X_prior[i] = np.asarray(kf.x_prior, dtype=float).reshape(4)
            self.P_prior[i] = kf.P_prior
            kf.x, kf.P, kf.x_prior, kf.P_prior = self._x_rows[i], self._P_rows[i], self.X_prior[i], self.P_prior[i]

    def predict(self, dt_s: float, coasting: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`BoxFilter.predict(dt_s, coasting=c)` for every row; (N,) bool `coasting`.

        Returns the bank's own (N,4) states and (N,4,4) covariances (live arrays: later updates
        change them). With `dt_s <= 0` nothing moves.
        """
        if dt_s <= 0.0 or not self._filters:
            return self.X, self.P
        F_seen, F_coast, Q = self.model.matrices(dt_s)
        coasting = np.asarray(coasting, dtype=bool)
        # (N,4,4) per row, or the one (4,4) shared by all when no row coasts (the common frame)
        F = np.where(coasting[:, None, None], F_coast, F_seen) if coasting.any() else F_seen
        # x- = F x ; P- = F P F^T + Q
        X = (F @ self.X[:, :, None])[:, :, 0]
        # F^T as np.swapaxes(F, -1, -2) gives it (the same view), without the function's wrapper
        P = (F @ self.P) @ (F.T if F.ndim == 2 else F.transpose(0, 2, 1)) + Q
        self.X_prior[...] = X
        self.P_prior[...] = P
        # The positional cap of `BoxFilter._cap_position_covariance`: P <- S P S, S = diag(k, k, 1, 1).
        var_max = np.maximum(P[:, 0, 0], P[:, 1, 1])
        cap = self.model.settings.max_pos_std_m**2
        over = var_max > cap
        if over.any():
            s = np.ones((len(self._filters), 4))
            s[over, :2] = np.sqrt(cap / var_max[over])[:, None]
            P = (P * s[:, :, None]) * s[:, None, :]
        self.X[...] = X
        self.P[...] = P
        return self.X, self.P

    def update(self, rows: np.ndarray, z_xy_m: np.ndarray, meas_std_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`BoxFilter.update(z_xy_m[j], meas_std_m=meas_std_m[j])` for the filters at (M,) `rows`.

        (M,2) centroids in metres, (M,) measurement stds in metres; returns ((M,4) x+, (M,4,4) P+).
        """
        rows = np.asarray(rows, dtype=int).reshape(-1)
        if len(rows) == 0:
            return np.zeros((0, 4)), np.zeros((0, 4, 4))
        row_list = rows.tolist()
        # Every row in order (the common frame): slices instead of gathers and scatters.
        sel = slice(None) if row_list == self._row_list else rows
        X, P = self.X[sel], self.P[sel]
        z = np.asarray(z_xy_m, dtype=float).reshape(-1, 2)
        r = np.asarray(meas_std_m, dtype=float).reshape(-1) ** 2  # R = r I
        # y = z - H x-
        y = z - X[:, :2]
        # S = H P- H^T + R ; P- H^T is P-'s first two columns
        PHT = P[:, :, :2]
        S = PHT[:, :2, :].copy()
        S[:, 0, 0] += r
        S[:, 1, 1] += r
        # S^-1 = [[s11, -s01], [-s10, s00]] / det S, from S's entries in row order (one gather
        # and exact sign flips: fewer numpy calls than entry-by-entry assignments, the same values)
        s = S.reshape(-1, 4)
        det = s[:, 0] * s[:, 3] - s[:, 1] * s[:, 2]
        SI = (s[:, _ADJUGATE_ORDER] * _ADJUGATE_SIGN).reshape(-1, 2, 2) / det[:, None, None]
        # K = P- H^T S^-1 ; x+ = x- + K y
        K = PHT @ SI
        X = X + (K @ y[:, :, None])[:, :, 0]
        # Joseph form, as filterpy: P+ = (I - K H) P- (I - K H)^T + K R K^T
        I_KH = np.zeros(P.shape)
        I_KH[:, :, :2] -= K
        I_KH += _EYE4
        P = (I_KH @ P) @ I_KH.transpose(0, 2, 1) + (K * r[:, None, None]) @ K.transpose(0, 2, 1)
        self.X[sel] = X
        self.P[sel] = P
        self.X_post[sel] = X
        self.P_post[sel] = P
        self.Y[sel] = y
        self.S[sel] = S
        self.SI[sel] = SI
        self.K[sel] = K
        self.Z[sel] = z
        for i in row_list:
            kf = self._filters[i].kf
            views = self._post_rows[i]
            if kf.x_post is not views[0]:
                kf.x_post, kf.P_post, kf.y, kf.S, kf.SI, kf.K, kf.z = views
            # filterpy computes these lazily from y and S; clear the cached values as its update does.
            kf._log_likelihood = kf._likelihood = kf._mahalanobis = None
        return X, P

