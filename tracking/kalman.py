"""Constant-velocity Kalman filter for one box on the floor, in world metres.

State x = [x_m, y_m, vx_mps, vy_mps] (world frame), measurement z = [x_m, y_m].
The filter is a `filterpy.kalman.KalmanFilter` built by `make_cv_filter` from named
settings; `BoxFilter` wraps it with the time step taken from frame timestamps, so
irregular frame rates work, and with a coasting model for boxes hidden by the person.
"""

from __future__ import annotations

import math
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


class BoxFilter:
    """One box's filter: `predict(dt_s)` each frame, `update(z)` when it is seen.

    `kf.x_prior` / `kf.x_post` (filterpy) hold the last prediction and correction.
    """

    def __init__(self, xy_m: tuple[float, float] | np.ndarray, settings: KalmanSettings) -> None:
        self.settings = settings
        self.kf = make_cv_filter(xy_m, settings)

    def predict(self, dt_s: float, *, coasting: bool = False) -> None:
        """Advance by `dt_s` seconds; `coasting` (unseen last frame) damps the velocity."""
        if dt_s <= 0.0:
            return
        s = self.settings
        if coasting:
            decay = math.exp(-dt_s / s.coast_velocity_tau_s)
            F = cv_transition(dt_s, velocity_decay=decay, tau_s=s.coast_velocity_tau_s)
        else:
            F = cv_transition(dt_s)
        # x- = F x ; P- = F P F^T + Q
        self.kf.predict(F=F, Q=cv_process_noise(dt_s, s.accel_std_mps2))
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
