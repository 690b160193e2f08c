"""Kinematics of the four-wheel omni platform: (2.11)-(2.13), (3.3), (3.9).

Frames (REP-103): the world frame w and the moving (body) frame m, x forward, y left, z up,
heading theta counter-clockwise positive. A world velocity is S_dot = [x_dot, y_dot, theta_dot];
a body twist is s_dot = [x_dot_m, y_dot_m, theta_dot] with S_dot = R(theta) s_dot (3.6).

Wheel i has its driving direction at delta + i * 90 deg (Fig. 2.11); its rim speed is
v_i = r omega_i. Because the body-frame wheel matrix Q(delta) of (3.9) and the world-frame
P(theta) of (2.11) are related by P(theta) = Q(delta) R(theta)^T = Q(delta + theta), every
matrix here is built from one function, :func:`_wheel_matrix`.
"""
from __future__ import annotations

import functools
import math
from typing import Union

import numpy as np

from omniguide_core.platform.params import RobotParams

TWO_PI = 2.0 * math.pi

ArrayLike = Union[np.ndarray, list, tuple]


class KinematicsInputError(ValueError):
    """An argument to a kinematics function has the wrong shape or is not finite."""


def as_finite_vector(name: str, value: ArrayLike, size: int) -> np.ndarray:
    """``value`` as a float array of shape (size,), or a KinematicsInputError naming ``name``."""
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise KinematicsInputError(f"'{name}' must have shape ({size},), got {array.shape}")
    if not np.isfinite(array).all():
        raise KinematicsInputError(f"'{name}' must be finite, got {array}")
    return array


def _finite_scalar(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise KinematicsInputError(f"'{name}' must be finite, got {value}")
    return value


def wrap_angle(angle: Union[float, np.ndarray]) -> Union[float, np.ndarray]:
    """Wrap an angle (or an array of angles) to (-pi, pi]."""
    if isinstance(angle, (float, int)) or np.ndim(angle) == 0:
        wrapped = math.pi - math.fmod(math.pi - float(angle), TWO_PI)
        # fmod keeps the sign of its argument: bring (-pi, 3 pi) back into (-pi, pi]
        if wrapped > math.pi:
            wrapped -= TWO_PI
        elif wrapped <= -math.pi:
            wrapped += TWO_PI
        return wrapped
    angle = np.asarray(angle, dtype=float)
    wrapped = math.pi - np.mod(math.pi - angle, TWO_PI)
    # np.mod can round up to exactly 2 pi for tiny negative arguments
    return np.where(wrapped <= -math.pi, wrapped + TWO_PI, wrapped)


def rotation(theta: float) -> np.ndarray:
    """^w_m R(theta) of (3.3): body-frame vectors to world-frame vectors (3x3)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_rate(theta: float, theta_dot: float) -> np.ndarray:
    """d/dt ^w_m R(theta(t)) = theta_dot dR/dtheta, the ^w R_dot of (3.27)-(3.28) (3x3)."""
    c, s = math.cos(theta), math.sin(theta)
    return theta_dot * np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def _wheel_matrix(angle: float, base_radius: float) -> np.ndarray:
    """The 4x3 matrix of (2.11)/(3.9) with the wheel directions rotated by ``angle``."""
    c, s = math.cos(angle), math.sin(angle)
    L = base_radius
    return np.array([[-s, c, L],
                     [-c, -s, L],
                     [s, -c, L],
                     [c, s, L]])


def wheel_matrix_world(theta: float, delta: float, base_radius: float) -> np.ndarray:
    """P(theta) of (2.11): rim speeds v = r omega = P(theta) S_dot from the world velocity (4x3)."""
    return _wheel_matrix(delta + theta, base_radius)


def wheel_matrix_world_pinv(theta: float, delta: float, base_radius: float) -> np.ndarray:
    """P#(theta) of (2.12), the left inverse of P(theta) (P# P = I_3) (3x4).

    P^T P = diag(2, 2, 4 L^2) for any theta and delta, so P# = (P^T P)^-1 P^T in closed form.
    """
    return _wheel_matrix(delta + theta, base_radius).T * _left_inverse_scale(base_radius)[:, None]


def wheel_matrix_body(delta: float, base_radius: float) -> np.ndarray:
    """Q(delta) of (3.9): omega = Q(delta) s_dot / r from the body twist (4x3)."""
    return _wheel_matrix(delta, base_radius)


def wheel_matrix_body_pinv(delta: float, base_radius: float) -> np.ndarray:
    """Left inverse of Q(delta): Q# Q = I_3, Q# = diag(1/2, 1/2, 1/(4 L^2)) Q^T (3x4)."""
    return _wheel_matrix(delta, base_radius).T * _left_inverse_scale(base_radius)[:, None]


def _left_inverse_scale(base_radius: float) -> np.ndarray:
    """diag of (Q^T Q)^-1 = (1/2, 1/2, 1/(4 L^2)), the same for every wheel-direction angle."""
    return np.array([0.5, 0.5, 0.25 / base_radius ** 2])


def wheel_speeds_from_world_velocity(theta: float, S_dot: ArrayLike, params: RobotParams) -> np.ndarray:
    """omega = P(theta) S_dot / r of (2.11) [rad/s], shape (4,)."""
    theta = _finite_scalar("theta", theta)
    S_dot = as_finite_vector("S_dot", S_dot, 3)
    P = wheel_matrix_world(theta, params.arrangement_angle, params.base_radius)
    return P @ S_dot / params.wheel_radius


def world_velocity_from_wheel_speeds(theta: float, omega: ArrayLike, params: RobotParams) -> np.ndarray:
    """S_dot = P#(theta) r omega of (2.13) [m/s, m/s, rad/s], shape (3,).

    With four wheels and three degrees of freedom this is the least-squares fit: a wheel-speed
    component that no rigid motion explains (wheels fighting each other) is discarded.
    """
    theta = _finite_scalar("theta", theta)
    omega = as_finite_vector("omega", omega, 4)
    P_pinv = wheel_matrix_world_pinv(theta, params.arrangement_angle, params.base_radius)
    return P_pinv @ (params.wheel_radius * omega)


@functools.lru_cache(maxsize=64)
def body_wheel_matrices(delta: float, base_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Q(delta) and Q#(delta), kept read-only per robot: the body-frame conversions run several
    times a control period (bridge, controller, EKF) with one robot's constants."""
    matrices = wheel_matrix_body(delta, base_radius), wheel_matrix_body_pinv(delta, base_radius)
    for matrix in matrices:
        matrix.flags.writeable = False
    return matrices


def wheel_speeds_from_body_twist(twist: ArrayLike, params: RobotParams) -> np.ndarray:
    """omega = Q(delta) s_dot / r of (3.9) [rad/s], shape (4,)."""
    twist = as_finite_vector("twist", twist, 3)
    Q, _ = body_wheel_matrices(params.arrangement_angle, params.base_radius)
    return Q @ twist / params.wheel_radius


def body_twist_from_wheel_speeds(omega: ArrayLike, params: RobotParams) -> np.ndarray:
    """s_dot = Q#(delta) r omega, the least-squares inverse of (3.9), shape (3,)."""
    omega = as_finite_vector("omega", omega, 4)
    _, Q_pinv = body_wheel_matrices(params.arrangement_angle, params.base_radius)
    return Q_pinv @ (params.wheel_radius * omega)


def body_twist_from_world_velocity(theta: float, S_dot: ArrayLike) -> np.ndarray:
    """s_dot = R(theta)^T S_dot of (3.28)."""
    return rotation(_finite_scalar("theta", theta)).T @ as_finite_vector("S_dot", S_dot, 3)


def world_velocity_from_body_twist(theta: float, twist: ArrayLike) -> np.ndarray:
    """S_dot = R(theta) s_dot of (3.6)."""
    return rotation(_finite_scalar("theta", theta)) @ as_finite_vector("twist", twist, 3)
