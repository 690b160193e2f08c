"""The pose filter's models (Section 2.4.3), ROS-free: the odometry process model with its two
Jacobians (:func:`odometry_step`), the RSSI measurement model of the tight update
(:func:`rssi_model`) and the chi-square gate of every update (:func:`chi2_gate`)."""
from __future__ import annotations

import math

import numpy as np
from scipy.special import erf, gammaincinv

from omniguide_core.localization.dead_reckoning import rk2_step
from omniguide_core.localization.radio import ReaderCalibration, rssi_dbm
from omniguide_core.platform.kinematics import body_wheel_matrices
from omniguide_core.platform.params import RobotParams

LN10 = math.log(10.0)


def chi2_gate(gate_sigma: float, dof: int) -> float:
    """Chi-square quantile with dof degrees of freedom at the probability of a +-gate_sigma
    scalar interval: P(|N(0,1)| <= k) = erf(k / sqrt 2)."""
    probability = float(erf(gate_sigma / math.sqrt(2.0)))
    return float(2.0 * gammaincinv(0.5 * dof, probability))


def rssi_model(state: np.ndarray, reader_xyz: np.ndarray, calib: ReaderCalibration,
               tag_height: float) -> tuple[float, np.ndarray]:
    """h(X) = A - 10 n log10 |p - T| of the tight update, the log-distance law (2.1) in dBm form
    (erratum 10, ``radio.rssi_dbm``), and its 1x3 Jacobian.

    p = (x, y, tag_height): the range is 3-D. dh/dp_xy = -10 n / ln10 * (p - T)_xy / |p - T|^2;
    the heading does not enter.
    """
    offset = np.array([state[0] - reader_xyz[0], state[1] - reader_xyz[1], tag_height - reader_xyz[2]])
    range_sq = max(float(offset @ offset), 1e-6)  # 1 mm: keeps h finite with the tag at the antenna
    h = float(rssi_dbm(math.sqrt(range_sq), calib.A, calib.n))
    gain = -10.0 * calib.n / (LN10 * range_sq)
    return h, np.array([[gain * offset[0], gain * offset[1], 0.0]])


def odometry_step(pose, omega_prev, omega_now, dt: float,
                  params: RobotParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The RK2 dead-reckoning step (2.14) as the EKF's process model, with its two Jacobians.

    Returns (f, F, G): f = rk2_step(...), F = df/dX (3x3), G = df/de (3x4) for a wheel-speed
    error e held over the period (added to both omega samples). Both are exact for (2.14):
    theta(k) - theta(k-1) = T r sum(omega) / (4 L) does not depend on theta, so the world
    displacement (dx, dy) rotates rigidly with the heading, F = [[1, 0, -dy], [0, 1, dx], [0, 0, 1]];
    and G = (T r / 2) [P#(theta(k-1)) + P#(theta(k))] plus the swing of P#(theta(k)) v(k) through
    theta(k), which moves by T r / (4 L) per unit error on every wheel.

    P#(theta) = R(theta) Q#(delta) (kinematics: P(theta) = Q(delta) R(theta)^T), so Q# is fetched
    once per call and only the 2x2 rotations are evaluated here: this runs at 100 Hz.
    """
    x = np.asarray(pose, dtype=float)
    new = rk2_step(x, omega_prev, omega_now, dt, params)  # validates its inputs
    dx, dy = new[0] - x[0], new[1] - x[1]
    F = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
    _, Q_pinv = body_wheel_matrices(params.arrangement_angle, params.base_radius)   # P#(theta) = R(theta) Q#
    c0, s0, c1, s1 = math.cos(x[2]), math.sin(x[2]), math.cos(new[2]), math.sin(new[2])
    half_tr = 0.5 * dt * params.wheel_radius
    rotation_sum = half_tr * np.array([[c0 + c1, -(s0 + s1)], [s0 + s1, c0 + c1]])
    G = np.empty((3, 4))
    G[:2] = rotation_sum @ Q_pinv[:2]
    G[2] = 2.0 * half_tr * Q_pinv[2]
    body_velocity_now = params.wheel_radius * (Q_pinv[:2] @ np.asarray(omega_now, dtype=float))
    swing = half_tr * dt / (4.0 * params.base_radius)
    # world velocity at theta(k) is R(theta(k)) times the body velocity; its theta-derivative is
    # (-v_y, v_x).
    vx = c1 * body_velocity_now[0] - s1 * body_velocity_now[1]
    vy = s1 * body_velocity_now[0] + c1 * body_velocity_now[1]
    G[0] -= swing * vy
    G[1] += swing * vx
    return new, F, G


