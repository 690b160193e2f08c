"""The pose filter of Section 2.4.3: wheel odometry fused with ZigBee, on filterpy's EKF. ROS-free.

State X = (x, y, theta) in the map frame [m, m, rad]. The thesis writes a linear Kalman filter
with A = I and the dead-reckoning increment as a known input (2.15), and C = I (2.16); its
process noise B Q B^T (2.20) leaves B undefined (erratum 12). Here:

* prediction: X(k) = f(X(k-1), omega(k-1), omega(k)), the RK2 dead-reckoning step (2.14)-(2.15)
  (``dead_reckoning.rk2_step``); F = df/dX; Q = G Q_u G^T with G = df/domega, the wheel-speed
  noise entering through the odometry input, plus a small floor; while a wheel slips
  (wheel_slip.WheelSlipDetector) the step is taken on the last rolling wheel speeds and Q grows by
  the motion withheld (robot_localization's answer to a sensor known bad: trust it less, say so);
* loose update with a ZigBee position fix, C = [I_2 0] (a fix has no heading), (2.16)-(2.22);
* pose update, C = I_3 (the thesis's C, for the pose-initialisation result);
* tight update with one reader's RSSI through h(X) = A_i - 10 n_i log10 |p - T_i|, usable with
  fewer than three readers in view;
* with a static shadowing field in the model (``PoseFilterConfig.models_shadowing``), each reader
  heard adds a state s_i [dB], its field at the tag's place, and h(X) gains + s_i. A field is the
  same at the same spot, so readings taken there are not independent: without s_i, n readings at
  one place count as n times the information and the estimate is pulled, confidently, to where the
  field says (2 m and 80 degrees off, with a stated 0.1 m, at a 4 dB field: issue 14). s_i is a
  first-order Gauss-Markov process in the distance travelled d, s(k) = phi s(k-1) + w with
  phi = exp(-|delta d| / d_c) and var w = sigma_s^2 (1 - phi^2): stationary of std sigma_s with
  Gudmundson's correlation exp(-d / d_c) along the path, the state-augmentation answer to coloured
  measurement noise (Bryson and Henrikson, 1968). Standing still, phi = 1: more readings there
  only average the fading.

Every update is gated on the Mahalanobis distance of its innovation. The gate alone does not stop a
reader that keeps repeating one value (a few dB of innovation per metre of range error: it stays
inside the gate while it drags the estimate) nor the fraction of a biased reader's readings that
falls inside the gate, so each reader's RSSI goes through a :class:`ReaderHealth` monitor first
(stuck and inconsistent readers are quarantined, counted and reported). Gain and covariance update
are filterpy's ``ExtendedKalmanFilter.update`` (Joseph form, (I-KH) P (I-KH)^T + K R K^T, which
stays positive definite for any gain); the covariance is re-symmetrized and its variances capped
after every step.

The filter's settings are :mod:`~omniguide_core.localization.ekf_config`'s, its process and
measurement models and the gate :mod:`~omniguide_core.localization.ekf_models`'s, the per-reader
monitor :mod:`~omniguide_core.localization.reader_health`'s.
"""
from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from omniguide_core.localization.ekf_config import NOISE_REFERENCE_INTERVAL, FusionError, PoseFilterConfig
from omniguide_core.localization.ekf_models import chi2_gate, odometry_step, rssi_model
from omniguide_core.localization.radio import ReaderCalibration
from omniguide_core.localization.radio_environment import shadowing_correlation
from omniguide_core.localization.reader_health import READER_OK, ReaderHealth, reader_label
from omniguide_core.platform.kinematics import wrap_angle
from omniguide_core.platform.params import RobotParams

SOURCES = ("position_fix", "pose", "rssi")
ZIGBEE_SOURCES = frozenset(SOURCES)  # every measurement we fuse comes from the ZigBee system

STATUS_OK = "ok"
STATUS_ZIGBEE_TIMEOUT = "predict-only (zigbee timeout)"
STATUS_WHEEL_SLIP = "wheel slip: predicting with the wheel motion withheld, covariance grown by it"


class _OdometryEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the state prediction replaced by the odometry map.

    ``predict(u)`` is called with u = f(X, omega) already evaluated (the RK2 step), because F and Q
    need that step too; filterpy then does P = F P F^T + Q and keeps x_prior / P_prior. X is the pose,
    then one shadowing state per reader heard when the field is modelled.
    """

    def predict_x(self, u=0) -> None:
        self.x = u


def _pose_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    residual = z - hx
    residual[2] = wrap_angle(residual[2])
    return residual


class PoseFilter:
    """EKF on (x, y, theta) fusing wheel odometry with ZigBee fixes or raw RSSI (Section 2.4.3).

    Like robot_localization's filter core it knows nothing of ROS: the caller passes wheel speeds,
    periods, measurements and their times. predict() is meant for every control period (100 Hz);
    updates whenever a measurement arrives, in time order.
    """

    def __init__(self, params: RobotParams, pose, covariance,
                 config: Optional[PoseFilterConfig] = None, t: float = 0.0) -> None:
        self.params = params
        self.config = config if config is not None else PoseFilterConfig()
        self._gates = {dof: chi2_gate(self.config.gate_sigma, dof) for dof in (1, 2, 3)}
        self._floor_density = np.square(np.asarray(self.config.process_noise_floor, dtype=float))
        self._var_cap = np.array([self.config.max_position_std ** 2] * 2 + [self.config.max_heading_std ** 2])
        self._ekf = _OdometryEKF(dim_x=3, dim_z=1)
        self._shadowing: dict[str, int] = {}            # reader label -> index of its state in X
        self.accepted = {source: 0 for source in SOURCES}
        self.rejected = {source: 0 for source in SOURCES}
        self.last_accepted: dict[str, Optional[float]] = {source: None for source in SOURCES}
        self.last_mahalanobis: Optional[float] = None
        self.slip_periods = 0
        self.wheel_slip = False
        self.readers: dict[str, ReaderHealth] = {}     # by reader_label(position), first heard first
        self.reset(pose, covariance, t)

    # ----------------------------------------------------------------------------------------
    # state access
    # ----------------------------------------------------------------------------------------

    @property
    def pose(self) -> np.ndarray:
        """(x, y, theta) [m, m, rad], theta in (-pi, pi]. A copy."""
        return self._ekf.x[:3].copy()

    @property
    def covariance(self) -> np.ndarray:
        """3x3 covariance of (x, y, theta). A copy."""
        return self._ekf.P[:3, :3].copy()

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, P) whole: the pose, then the readers' shadowing states in the order first heard. Copies."""
        return self._ekf.x.copy(), self._ekf.P.copy()

    @property
    def shadowing(self) -> dict[str, tuple[float, float]]:
        """Each reader's shadowing estimate and its std [dB], by reader label (empty when not modelled)."""
        return {label: (float(self._ekf.x[i]), math.sqrt(float(self._ekf.P[i, i]))) for label, i in self._shadowing.items()}

    def restore_state(self, state: np.ndarray, covariance: np.ndarray) -> None:
        """Set (X, P) back to an earlier :attr:`state`, as :meth:`restore`. Readers first heard
        since then keep their prior (0 dB, sigma_s, uncorrelated)."""
        x, P = self._prior_state(), self._prior_covariance()
        k = len(state)
        x[:k], P[:k, :k] = state, covariance
        self._ekf.x, self._ekf.P = x, P

    def reset(self, pose, covariance, t: float = 0.0) -> None:
        """Restart at ``pose`` with ``covariance`` (e.g. a PoseInitializer result) at time t.
        The accept/reject counts and the readers' health are kept; the ZigBee timeout clock restarts at t."""
        self.restore(pose, covariance)
        self._t_reset = _finite_time(t)

    def restore(self, pose, covariance) -> None:
        """Set the pose back to (pose, covariance) without restarting the ZigBee timeout clock
        (refused readings are no news); the shadowing states, if any, go back to their prior. To
        return to an earlier moment whole, e.g. to fuse a late measurement at its stamp, use
        :meth:`restore_state`."""
        pose = _finite_vector("pose", pose, 3).copy()
        pose[2] = wrap_angle(pose[2])
        covariance = _covariance_matrix("covariance", covariance, 3, allow_singular=True)
        # the shadowing states start again from their prior: a new pose says nothing of the field
        self._ekf.x, self._ekf.P = self._prior_state(), self._prior_covariance()
        self._ekf.x[:3], self._ekf.P[:3, :3] = pose, covariance
        self._bound_covariance()

    def _prior_state(self) -> np.ndarray:
        return np.zeros(3 + len(self._shadowing))

    def _prior_covariance(self) -> np.ndarray:
        P = np.zeros((3 + len(self._shadowing),) * 2)
        P[3:, 3:] = np.eye(len(self._shadowing)) * self.config.shadowing_static_db ** 2
        return P

    def _shadowing_index(self, label: str) -> int:
        """The index of reader ``label``'s shadowing state, added at its prior when first heard."""
        if label not in self._shadowing:
            x, P = self._ekf.x, self._ekf.P
            self._shadowing[label] = len(x)
            grown = _OdometryEKF(dim_x=len(x) + 1, dim_z=1)
            grown.x = np.append(x, 0.0)
            grown.P = np.pad(P, ((0, 1), (0, 1)))
            grown.P[-1, -1] = self.config.shadowing_static_db ** 2
            self._ekf = grown
        return self._shadowing[label]

    # ----------------------------------------------------------------------------------------
    # prediction (2.15), (2.19)-(2.20)
    # ----------------------------------------------------------------------------------------

    def predict(self, omega_prev, omega_now, dt: float, grip_speeds=None) -> None:
        """Propagate over one period dt [s] with the wheel speeds [rad/s] at its start and end:
        X <- f(X, omega), P <- F P F^T + Q (2.15), (2.19)-(2.20) with A replaced by F.

        Q = G diag(sigma_i^2) G^T (NOISE_REFERENCE_INTERVAL / dt) + floor^2 dt, with
        sigma_i = a + b |mean omega_i| and G = df/domega (erratum 12: the noise enters through the
        odometry input); see :func:`odometry_step`.

        ``grip_speeds`` (4,), given while a wheel slips (wheel_slip.WheelSlipDetector.grip_speeds):
        the wheels' motion is withheld, the step taken with the last rolling speeds at both ends,
        and the withheld displacement d = f(X, omega) - f(X, grip) enters Q as a white error of
        std slip_withheld_std |d / dt| over NOISE_REFERENCE_INTERVAL:
        + slip_withheld_std^2 d d^T (NOISE_REFERENCE_INTERVAL / dt). Counted in slip_periods.
        """
        self.wheel_slip = grip_speeds is not None
        if not self.wheel_slip:
            new, F, Q = self._odometry_prediction(omega_prev, omega_now, dt)
        else:
            grip = _finite_vector("grip_speeds", grip_speeds, 4)
            new, F, Q = self._odometry_prediction(grip, grip, dt)
            withheld = odometry_step(self._ekf.x[:3], omega_prev, omega_now, dt, self.params)[0] - new
            withheld[2] = wrap_angle(withheld[2])
            Q += (self.config.slip_withheld_std ** 2 * NOISE_REFERENCE_INTERVAL / dt) * np.outer(withheld, withheld)
            self.slip_periods += 1
        Q[np.diag_indices(3)] += self._floor_density * dt
        if self._shadowing:
            new, F, Q = self._with_shadowing(new, F, Q)
        self._ekf.F = F
        self._ekf.Q = Q
        self._ekf.predict(u=new)
        self._bound_covariance()

    def _with_shadowing(self, new: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The prediction of X whole: the shadowing states decay by phi = exp(-|delta d| / d_c) over
        the planar distance the pose moves, and gain sigma_s^2 (1 - phi^2) of variance."""
        x = self._ekf.x
        phi = shadowing_correlation(math.hypot(new[0] - x[0], new[1] - x[1]), self.config.shadowing_correlation_m)
        k = len(x)
        F_all, Q_all = np.eye(k) * phi, np.eye(k) * (self.config.shadowing_static_db ** 2 * (1.0 - phi * phi))
        F_all[:3, :3], Q_all[:3, :3] = F, Q
        return np.concatenate([new, phi * x[3:]]), F_all, Q_all

    def _odometry_prediction(self, omega_prev, omega_now, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        new, F, G = odometry_step(self._ekf.x[:3], omega_prev, omega_now, dt, self.params)
        mean_speed = 0.5 * np.abs(np.asarray(omega_prev, dtype=float) + np.asarray(omega_now, dtype=float))
        sigma = self.config.wheel_noise_floor + self.config.wheel_noise_slope * mean_speed
        return new, F, (G * (sigma ** 2 * (NOISE_REFERENCE_INTERVAL / dt))) @ G.T

    # ----------------------------------------------------------------------------------------
    # updates (2.16)-(2.22)
    # ----------------------------------------------------------------------------------------

    def update_position_fix(self, xy, covariance, t: float) -> bool:
        """Loose update with a ZigBee position fix (2.16)-(2.22), C = [I_2 0]. True if accepted."""
        z = _finite_vector("xy", xy, 2)
        R = _covariance_matrix("fix covariance", covariance, 2)
        H = np.eye(2, len(self._ekf.x))
        return self._gated_update("position_fix", t, z, R, lambda x: H, lambda x: x[:2], np.subtract)

    def update_pose(self, pose, covariance, t: float) -> bool:
        """Update with a full pose (x, y, theta), C = I_3 as in (2.16); heading residual wrapped."""
        z = _finite_vector("pose", pose, 3)
        R = _covariance_matrix("pose covariance", covariance, 3)
        H = np.eye(3, len(self._ekf.x))
        return self._gated_update("pose", t, z, R, lambda x: H, lambda x: x[:3].copy(), _pose_residual)

    def update_rssi(self, reader_xyz, calib: ReaderCalibration, rssi_dbm: float, sigma_db: float,
                    tag_height: float, t: float) -> bool:
        """Tightly coupled update with one reader's RSSI [dBm] through h(X) = A - 10 n log10 |p - T|.

        One reader at a time: even a single reader in view corrects the position along the line
        to it, where a loose fix needs three. ``sigma_db`` is the per-reading RSSI std (shadowing;
        the fading alone when the field is modelled: its static part is the reader's state).
        The reading goes through the reader's :class:`ReaderHealth` first: a quarantined reader's
        readings are judged but not fused. True if fused.
        """
        T, z, R, H_of, h_of = self._rssi_model(reader_xyz, calib, rssi_dbm, sigma_db, tag_height)
        t = _finite_time(t)
        if self.config.models_shadowing:
            H_of, h_of = self._shadowed(self._shadowing_index(reader_label(T)), H_of, h_of)
        innovation = float(z[0] - h_of(self._ekf.x)[0])
        H = H_of(self._ekf.x)
        normalized = innovation / math.sqrt(float((H @ self._ekf.P @ H.T)[0, 0] + R[0, 0]))
        health = self.readers.setdefault(reader_label(T), ReaderHealth(self.config))
        if not health.admits(float(z[0]), normalized, self._reader_agreement(health)) and self.config.reader_quarantine:
            return False
        accepted = self._gated_update("rssi", t, z, R, H_of, h_of, np.subtract)
        health.count_update(accepted)
        return accepted

    def _rssi_model(self, reader_xyz, calib: ReaderCalibration, rssi_dbm: float, sigma_db: float,
                    tag_height: float):
        T = _finite_vector("reader_xyz", reader_xyz, 3)
        z = np.array([_finite_scalar("rssi_dbm", rssi_dbm)])
        sigma = _finite_scalar("sigma_db", sigma_db)
        if sigma <= 0.0:
            raise FusionError(f"sigma_db must be > 0, got {sigma_db}")
        z_tag = _finite_scalar("tag_height", tag_height)
        R = np.array([[sigma * sigma]])
        return (T, z, R, lambda x: rssi_model(x, T, calib, z_tag)[1],
                lambda x: np.array([rssi_model(x, T, calib, z_tag)[0]]))

    @staticmethod
    def _shadowed(index: int, H_of: Callable, h_of: Callable) -> tuple[Callable, Callable]:
        """h(X) + s_index and its Jacobian over X whole."""
        def jacobian(x: np.ndarray) -> np.ndarray:
            H = np.zeros((1, len(x)))
            H[0, :3] = H_of(x)[0]
            H[0, index] = 1.0
            return H
        return jacobian, lambda x: h_of(x) + x[index]

    def _reader_agreement(self, candidate: "ReaderHealth") -> bool:
        """Whether the admitted readers other than ``candidate`` agree with the estimate: at least one
        has been judged, and none of them is beyond the bias limit. One reader at odds with the
        others is that reader's fault; all of them at odds is the estimate's (after wheel slip, a
        long silence), and quarantining them would leave the filter blind for good."""
        others = [h for h in self.readers.values() if h is not candidate and h.state == READER_OK
                  and h.median_innovation is not None]
        return bool(others) and all(abs(h.median_innovation) <= self.config.reader_bias_limit for h in others)

    def _gated_update(self, source: str, t: float, z: np.ndarray, R: np.ndarray,
                      H_of: Callable, h_of: Callable, residual: Callable) -> bool:
        t = _finite_time(t)
        x, P = self._ekf.x, self._ekf.P
        H = H_of(x)
        y = residual(z, h_of(x))
        S = H @ P @ H.T + R
        distance_sq = float(y @ np.linalg.solve(S, y))
        self.last_mahalanobis = math.sqrt(max(distance_sq, 0.0))
        if distance_sq > self._gates[z.size]:
            self.rejected[source] += 1
            return False
        self._ekf.update(z, HJacobian=H_of, Hx=h_of, R=R, residual=residual)
        self._ekf.x[2] = wrap_angle(self._ekf.x[2])
        self._bound_covariance()
        self.accepted[source] += 1
        self.last_accepted[source] = t
        return True

    # ----------------------------------------------------------------------------------------
    # bookkeeping
    # ----------------------------------------------------------------------------------------

    def _bound_covariance(self) -> None:
        """Symmetrize P and cap its variances, scaling rows/columns so that P stays PD."""
        P = 0.5 * (self._ekf.P + self._ekf.P.T)
        cap = self._var_cap
        if P[0, 0] > cap[0] or P[1, 1] > cap[1] or P[2, 2] > cap[2]:
            scale = np.ones(len(P))
            scale[:3] = np.sqrt(np.minimum(1.0, cap / P.diagonal()[:3]))
            P = P * np.outer(scale, scale)
        self._ekf.P = P

    def zigbee_age(self, t: float) -> float:
        """Seconds since the last accepted ZigBee update (or since reset, if none since)."""
        times = [self._t_reset] + [s for k, s in self.last_accepted.items()
                                   if k in ZIGBEE_SOURCES and s is not None and s >= self._t_reset]
        return _finite_time(t) - max(times)

    def mode(self, t: float) -> str:
        """'ok', or 'predict-only (zigbee timeout)' after zigbee_timeout without an accepted ZigBee update."""
        return STATUS_OK if self.zigbee_age(t) <= self.config.zigbee_timeout else STATUS_ZIGBEE_TIMEOUT

    def status(self, t: float) -> dict:
        """mode(t), with the per-source counts and times and each reader's health."""
        return {
            "mode": self.mode(t),
            "zigbee_age": self.zigbee_age(t),
            "accepted": dict(self.accepted),
            "rejected": dict(self.rejected),
            "last_accepted": dict(self.last_accepted),
            "position_std": float(math.sqrt(max(self._ekf.P[0, 0], self._ekf.P[1, 1]))),
            "heading_std": float(math.sqrt(self._ekf.P[2, 2])),
            "wheel_slip": self.wheel_slip,
            "slip_periods": self.slip_periods,
            "readers": {label: health.summary() for label, health in self.readers.items()},
        }



# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------

def _finite_scalar(name: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise FusionError(f"'{name}' must be a number, got {value!r}") from exc
    if not math.isfinite(number):
        raise FusionError(f"'{name}' must be finite, got {number}")
    return number


def _finite_time(t) -> float:
    return _finite_scalar("t", t)


def _finite_vector(name: str, value, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise FusionError(f"'{name}' must have shape ({size},), got {array.shape}")
    if not np.isfinite(array).all():
        raise FusionError(f"'{name}' must be finite, got {array}")
    return array


def _covariance_matrix(name: str, value, size: int, allow_singular: bool = False) -> np.ndarray:
    matrix = np.asarray(value, dtype=float)
    if matrix.shape != (size, size) or not np.all(np.isfinite(matrix)):
        raise FusionError(f"'{name}' must be a finite {size}x{size} matrix, got {matrix!r}")
    if not np.allclose(matrix, matrix.T, rtol=1e-9, atol=1e-12):
        raise FusionError(f"'{name}' must be symmetric, got {matrix!r}")
    matrix = 0.5 * (matrix + matrix.T)
    smallest = float(np.min(np.linalg.eigvalsh(matrix)))
    if smallest < -1e-12 or (smallest <= 0.0 and not allow_singular):
        kind = "positive semi-definite" if allow_singular else "positive definite"
        raise FusionError(f"'{name}' must be {kind}, got eigenvalues {np.linalg.eigvalsh(matrix)}")
    return matrix
