"""Refinement of the initial pose (after Steps 1-5 of Section 2.3.3.5): Gauss-Newton on every RSSI
reading of the initialization, the odometry carrying each reading to the reference time. ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from omniguide_core.localization.radio import ReaderCalibration
from omniguide_core.localization.radio_environment import shadowing_correlation
from omniguide_core.localization.reading_schedule import _TIME_EPS
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.platform.kinematics import wrap_angle

# --------------------------------------------------------------------------------------------
# Refining the initial pose with every reading of Steps 1-5 and the odometry
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RefinedPose:
    """The initial pose at t_ref refined by :func:`refine_initial_pose`: pose (x, y, theta), its 3x3
    covariance, the readings used and gated out, and the normalized residual chi-square per dof."""

    pose: np.ndarray
    covariance: np.ndarray
    used: int
    gated: int
    chi2_per_dof: float


def _compose_many(T: np.ndarray, q: np.ndarray) -> np.ndarray:
    """T (+) q_k for poses q (k, 3) in SE(2)."""
    c, s = math.cos(T[2]), math.sin(T[2])
    return np.column_stack([T[0] + c * q[:, 0] - s * q[:, 1], T[1] + s * q[:, 0] + c * q[:, 1], T[2] + q[:, 2]])


def _inverse_pose(q: np.ndarray) -> np.ndarray:
    c, s = math.cos(q[2]), math.sin(q[2])
    return np.array([-c * q[0] - s * q[1], s * q[0] - c * q[1], -q[2]])


def _odometry_at(t_odom: np.ndarray, poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Odometry poses at times t, linearly interpolated (heading unwrapped)."""
    heading = np.unwrap(poses[:, 2])
    return np.column_stack([np.interp(t, t_odom, poses[:, 0]), np.interp(t, t_odom, poses[:, 1]),
                            np.interp(t, t_odom, heading)])


def _rssi_residuals(T, q, reader_xyz, A, n, sigma, rssi, tag_height):
    """Normalized residuals (rssi - h) / sigma of (2.1) at the map poses T (+) q, and d/dT."""
    p = _compose_many(T, q)
    offset = np.column_stack([p[:, 0] - reader_xyz[:, 0], p[:, 1] - reader_xyz[:, 1], tag_height - reader_xyz[:, 2]])
    range_sq = np.maximum(np.sum(offset ** 2, axis=1), 1e-6)
    h = A - 10.0 * n * np.log10(np.sqrt(range_sq))
    gain = -10.0 * n / (math.log(10.0) * range_sq)
    dh_dx, dh_dy = gain * offset[:, 0], gain * offset[:, 1]
    c, s = math.cos(T[2]), math.sin(T[2])
    dx_dtheta = -s * q[:, 0] - c * q[:, 1]
    dy_dtheta = c * q[:, 0] - s * q[:, 1]
    J = np.column_stack([dh_dx, dh_dy, dh_dx * dx_dtheta + dh_dy * dy_dtheta])
    return (rssi - h) / sigma, J / sigma[:, None]


@dataclass(frozen=True)
class StaticShadowing:
    """The site's static field as the refinement models it: its std relative to the per-reading
    sigma (``ratio`` = static_db / sigma_db) and its correlation distance [m]."""

    ratio: float
    correlation_m: float


class _Whitener:
    """The kept residuals and Jacobian, whitened for a static field: one reader's readings at odometry
    positions q_j, q_l share the field's exp(-|q_j - q_l| / d_c), so their normalized covariance is
    I + ratio^2 C; L^-1 of its Cholesky factor makes them independent (generalized least squares).
    Different readers' fields are independent. Without a field: as they are. The factors depend on
    which readings the gate keeps, not on the pose: each set is factored once."""

    def __init__(self, q: np.ndarray, index: np.ndarray, field: StaticShadowing | None) -> None:
        self.q, self.index, self.field = q, index, field
        self._factors: dict[bytes, list[tuple[np.ndarray, np.ndarray]]] = {}    # keep -> (rows, L^-1) per reader

    def __call__(self, e: np.ndarray, J: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e, J = e[keep], J[keep]
        if self.field is None:
            return e, J
        e_w, J_w = np.empty_like(e), np.empty_like(J)
        for rows, L_inv in self._factored(keep):
            e_w[rows] = L_inv @ e[rows]
            J_w[rows] = L_inv @ J[rows]
        return e_w, J_w

    def _factored(self, keep: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        key = keep.tobytes()
        if key not in self._factors:
            q, index = self.q[keep], self.index[keep]
            factors = []
            for reader in np.unique(index):
                rows = np.flatnonzero(index == reader)
                xy = q[rows, :2]
                distance = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
                correlated = np.eye(len(rows)) + self.field.ratio ** 2 * shadowing_correlation(distance, self.field.correlation_m)
                # numpy's inverse of the Cholesky factor, not scipy.linalg: importing that costs the
                # localizer 0.3 s of start-up, enough for it to come up last and miss the first readings
                factors.append((rows, np.linalg.inv(np.linalg.cholesky(correlated))))
            self._factors[key] = factors
        return self._factors[key]


def _gauss_newton(T0, q, reader_xyz, A, n, sigma, rssi, tag_height, gate_sigma, whitened: _Whitener,
                  iterations: int = 25):
    T = np.array(T0, dtype=float)
    keep = np.ones(len(rssi), dtype=bool)
    # a reading's whole std, field and fading, in units of sigma: what the gate measures against
    field = whitened.field
    spread = 1.0 if field is None else math.sqrt(1.0 + field.ratio ** 2)
    for iteration in range(iterations):
        e, J = _rssi_residuals(T, q, reader_xyz, A, n, sigma, rssi, tag_height)
        if iteration >= 3:      # gate once the solution is near: a multipath excursion is not evidence
            keep = np.abs(e) <= gate_sigma * spread
        if np.count_nonzero(keep) < 4:
            break
        e_w, J_w = whitened(e, J, keep)
        step = np.linalg.lstsq(J_w.T @ J_w, J_w.T @ e_w, rcond=None)[0]
        T = T + step
        T[2] = wrap_angle(T[2])
        if np.linalg.norm(step) < 1e-7:
            break
    e, J = _rssi_residuals(T, q, reader_xyz, A, n, sigma, rssi, tag_height)
    keep = np.abs(e) <= gate_sigma * spread
    e_w, J_w = whitened(e, J, keep)
    cost = float(np.sum(e_w ** 2) + gate_sigma ** 2 * np.count_nonzero(~keep))
    return T, cost, keep, e_w, J_w


def refine_initial_pose(pose_guess, t_ref: float, odometry_t, odometry_poses, reading_t, reader_index, rssi,
                        readers, calibrations: Sequence[ReaderCalibration], sigma_db, tag_height: float,
                        gate_sigma: float = 3.0, heading_starts: int = 12, static_db: float = 0.0,
                        correlation_m: float = 0.0) -> RefinedPose:
    """Refine the pose of Steps 1-5 (:class:`~omniguide_core.localization.initialization.PoseInitializer`) with every reading
    taken during them, the odometry giving the robot's motion between the readings.

    The thesis averages two standing windows and draws a line through two fixes (2.5)-(2.8); every
    reading taken while the robot moved is thrown away, and the heading error is the fix error over
    the move length. Here the odometry poses q_k (exact up to the odometry error over a few metres)
    tie all readings to one unknown rigid transform T from the odometry frame to the map, found by
    Gauss-Newton on sum_k ((RSSI_k - h_i(T (+) q_k)) / sigma_i)^2, h the log-distance law (2.1) in
    dBm form, from ``heading_starts`` headings around ``pose_guess`` (the cost has local minima in
    heading), residuals beyond ``gate_sigma`` gated after the first iterations. Returns the pose
    T (+) q(t_ref) and its covariance (J^T J)^-1 mapped through the composition, scaled up by the
    residual chi-square per degree of freedom when that exceeds 1.

    With the site's static field (``static_db`` and ``correlation_m`` both > 0: calibration.shadowing_model),
    ``sigma_db`` is the per-reading part and the sum is generalized least squares: one reader's
    readings are correlated by the field over the distance between the places they were taken at
    (:class:`_Whitener`). The 25 readings a window takes at one spot then count as about one reading
    of the field, not 25, and the covariance says so.
    """
    t_odom = np.asarray(odometry_t, dtype=float)
    poses = np.asarray(odometry_poses, dtype=float).reshape(-1, 3)
    t_read = np.asarray(reading_t, dtype=float)
    index = np.asarray(reader_index, dtype=int)
    values = np.asarray(rssi, dtype=float)
    if t_odom.size < 2 or np.any(np.diff(t_odom) <= 0.0):
        raise LocalizationError("refine_initial_pose needs >= 2 odometry poses with increasing stamps")
    inside = (t_read >= t_odom[0] - _TIME_EPS) & (t_read <= t_odom[-1] + _TIME_EPS)
    if np.count_nonzero(inside) < 10:
        raise LocalizationError(f"only {np.count_nonzero(inside)} readings within the odometry span")
    t_read, index, values = t_read[inside], index[inside], values[inside]
    q = _odometry_at(t_odom, poses, t_read)
    q_ref = _odometry_at(t_odom, poses, np.array([t_ref]))[0]
    readers = np.asarray(readers, dtype=float)
    A = np.array([calibrations[i].A for i in index])
    n = np.array([calibrations[i].n for i in index])
    sigma = np.asarray(sigma_db, dtype=float)[index]
    field = None
    if static_db > 0.0 and correlation_m > 0.0:
        field = StaticShadowing(float(static_db) / float(np.min(sigma)), float(correlation_m))
        if np.ptp(sigma) > 1e-9:
            raise LocalizationError("refine_initial_pose with a static field takes one per-reading sigma_db for all readers")
    guess = np.asarray(pose_guess, dtype=float)
    T_guess = _compose_many(guess, _inverse_pose(q_ref)[None, :])[0]
    centre_odom = np.array([q[:, 0].mean(), q[:, 1].mean(), 0.0])
    centre_map = _compose_many(T_guess, centre_odom[None, :])[0]
    whitened = _Whitener(q, index, field)
    best = None
    for k in range(heading_starts):
        theta = wrap_angle(T_guess[2] + 2.0 * math.pi * k / heading_starts)
        # the same path centre in the map, the path turned about it
        start = _compose_many(np.array([centre_map[0], centre_map[1], theta]),
                              _inverse_pose(centre_odom)[None, :])[0]
        candidate = _gauss_newton(start, q, readers[index], A, n, sigma, values, tag_height, gate_sigma, whitened)
        if best is None or candidate[1] < best[1]:
            best = candidate
    T, cost, keep, e, J = best            # e, J: the kept readings', whitened
    used = int(np.count_nonzero(keep))
    if used < 4:
        raise LocalizationError("refine_initial_pose: fewer than 4 readings survived the gate")
    information = J.T @ J
    if np.linalg.cond(information) > 1e12:
        raise LocalizationError("refine_initial_pose: the readings do not determine the pose (singular)")
    chi2_per_dof = float(np.sum(e ** 2) / max(used - 3, 1))
    covariance_T = np.linalg.inv(information) * max(1.0, chi2_per_dof)
    c, s = math.cos(T[2]), math.sin(T[2])
    M = np.array([[1.0, 0.0, -s * q_ref[0] - c * q_ref[1]], [0.0, 1.0, c * q_ref[0] - s * q_ref[1]], [0.0, 0.0, 1.0]])
    covariance = M @ covariance_T @ M.T
    pose = _compose_many(T, q_ref[None, :])[0]
    pose[2] = wrap_angle(pose[2])
    return RefinedPose(pose=pose, covariance=0.5 * (covariance + covariance.T), used=used,
                       gated=int(keep.size - used), chi2_per_dof=chi2_per_dof)
