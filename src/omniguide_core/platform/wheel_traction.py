"""The wheel of the simulated platform: its spin (3.10) under Coulomb-limited slip traction, one
backward-Euler step (the slip mode is stiff: b r^2 / I_w ~ 3e4 1/s against a 1 kHz step), for
identical wheels (:func:`implicit_wheel_step`) or each wheel its own (:func:`implicit_wheel_step_per_wheel`).
:class:`~omniguide_core.platform.pybullet_plant.PyBulletPlant` steps it between PyBullet's chassis steps.
"""
from __future__ import annotations

import numpy as np

from omniguide_core.platform.imperfections import WheelDrive
from omniguide_core.platform.params import RobotParams


def implicit_wheel_step(omega: np.ndarray, contact_speed: np.ndarray, voltage: np.ndarray,
                        params: RobotParams, dt: float, slip_stiffness: float,
                        traction_limit: np.ndarray, brake: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """One backward-Euler step of the wheel spin (3.10) under slip traction; (omega_next, T).

    (3.10): I_w omega_dot = tau(u, omega) - r T with tau = k u - c omega - f(omega)
    (``motor.drive_torque``, per wheel ``WheelDrive.torque``), and T = b (r omega - v) limited to +-traction_limit (Coulomb, mu N),
    v being the chassis speed over the contact along the driving direction (held over the step).

    tau is linearised about omega (slope d tau/d omega = -c - f'(omega) <= 0), and T is taken
    at omega_next, so the step is stable for any b: the slip mode's rate b r^2 / I_w (3e4 1/s
    at b = 1e4) is far beyond an explicit 1 kHz step. If the sticking solution needs more than
    mu N, T is clamped to +-mu N (same sign) and omega_next recomputed; that clamp is consistent
    (the slip keeps the sign of T) because b s(T) decreases in T.

    ``brake`` [Nm] is the holding torque of the applied wheel brake (``motor.brake_torque``; 0
    when released), subtracted from tau and linearised with it.
    """
    # One body for both: identical wheels are the per-wheel step with the nominal constants (the
    # same operations in the same order, so the ideal plant is unchanged to the bit).
    return implicit_wheel_step_per_wheel(omega, contact_speed, voltage, WheelDrive.of(params), dt,
                                         slip_stiffness, traction_limit, resisting_torque=brake)


def implicit_wheel_step_per_wheel(omega: np.ndarray, contact_speed: np.ndarray, voltage: np.ndarray,
                                  drive: WheelDrive, dt: float, slip_stiffness: float,
                                  traction_limit: np.ndarray, resisting_torque: np.ndarray | float = 0.0
                                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`implicit_wheel_step` with each wheel's own r_i, k_i, c_i, f_i (``drive``).

    (3.10) with drive.torque (k_i u - c_i omega - f_i tanh(omega / eps)) for tau; the
    difference quotient's step h is far inside the tanh width of the smoothed Coulomb term.

    ``resisting_torque`` [Nm] (per wheel or one for all) is a dry-friction torque opposing the
    spin, tanh-smoothed like the brake: the applied brake plus the rolling resistance r_i C_rr N_i.
    With the nominal constants and the brake alone this is :func:`implicit_wheel_step` to the bit
    (the same operations in the same order).
    """
    r = drive.radius
    b = slip_stiffness
    h = 1e-3 * drive.smoothing

    applied = drive.gain * voltage      # k_i u_i: the same at omega and at omega + h

    def wheel_torque(w: np.ndarray) -> np.ndarray:
        spin_sign = drive.spin_sign(w)
        return drive.torque_of(applied, w, spin_sign) - resisting_torque * spin_sign

    tau = wheel_torque(omega)
    tau_slope = (wheel_torque(omega + h) - tau) / h
    inertia_rate = drive.inertia / dt
    damping = inertia_rate - tau_slope
    free_term = inertia_rate * omega + tau - tau_slope * omega
    stiffness_r = b * r                 # b r_i, both uses the same product (b r) first
    omega_stuck = (free_term + stiffness_r * contact_speed) / (damping + stiffness_r * r)
    traction = b * (r * omega_stuck - contact_speed)
    slipping = np.abs(traction) > traction_limit
    traction = np.minimum(np.maximum(traction, -traction_limit), traction_limit)
    omega_next = np.where(slipping, (free_term - r * traction) / damping, omega_stuck)
    return omega_next, traction
