"""Robot and controller parameters: Table 3.1 and friends, loaded and validated once.

Everything here is SI: metres, kilograms, seconds, radians, volts, newton-metres.
The thesis mixes cm and m; the conversion happens in the YAML files (which are SI) and
nowhere else.

Parameter files are in ROS 2 ``--params-file`` form::

    omniguide_robot:
      ros__parameters:
        wheel_radius: 0.0508
        ...

so the same file feeds the nodes (through rclpy) and the ROS-free core (through
:func:`load_ros_params`).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml


class ParameterError(ValueError):
    """A parameter is missing, unknown, of the wrong type or out of range. The message names it."""


# --------------------------------------------------------------------------------------------
# Generic validation helpers
# --------------------------------------------------------------------------------------------

def _finite_number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(f"parameter '{name}' must be a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(f"parameter '{name}' must be finite, got {value}")
    return value


def _positive(name: str, value: Any) -> float:
    value = _finite_number(name, value)
    if value <= 0.0:
        raise ParameterError(f"parameter '{name}' must be > 0, got {value}")
    return value


def _non_negative(name: str, value: Any) -> float:
    value = _finite_number(name, value)
    if value < 0.0:
        raise ParameterError(f"parameter '{name}' must be >= 0, got {value}")
    return value


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ParameterError(f"parameter '{name}' must be an integer, got {type(value).__name__} {value!r}")
    if value <= 0:
        raise ParameterError(f"parameter '{name}' must be > 0, got {value}")
    return int(value)


def _vector3_positive(name: str, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 3:
        raise ParameterError(f"parameter '{name}' must be a list of 3 numbers, got {value!r}")
    return tuple(_positive(f"{name}[{i}]", v) for i, v in enumerate(value))  # type: ignore[return-value]


def _check_known_keys(section: str, given: Mapping[str, Any], known: set[str]) -> None:
    unknown = sorted(set(given) - known)
    if unknown:
        raise ParameterError(f"unknown parameter(s) in '{section}': {', '.join(unknown)} "
                             f"(known: {', '.join(sorted(known))})")


# --------------------------------------------------------------------------------------------
# Robot parameters (Table 3.1 + encoder/DAC hardware of 2.2.2 and Chapter 4)
# --------------------------------------------------------------------------------------------

# The ranges of RobotParams, also checked on a node's parameter files (omniguide_core.node_params).
ROBOT_POSITIVE = ("wheel_radius", "base_radius", "wheel_inertia", "body_inertia", "mass", "motor_gain",
                  "coulomb_smoothing", "voltage_limit")
ROBOT_NON_NEGATIVE = ("viscous_friction", "coulomb_friction")
ROBOT_POSITIVE_INT = ("encoder_ppr", "quadrature", "gear_ratio", "qep_bits", "dac_bits")


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the four-wheel omni platform (Table 3.1), SI units.

    ``motor_gain`` is the thesis's k (k_0 = 0.015 Nm/V, erratum 13); ``viscous_friction`` is c
    (Nm s/rad); ``coulomb_friction`` is the magnitude f_c of f_i = f_c sign(omega_i) in (3.10), in
    Nm at the wheel; ``arrangement_angle`` is delta of (2.11)/(3.8).
    """

    wheel_radius: float = 0.0508          # r [m]
    base_radius: float = 0.26             # L [m], centre of mass to wheel centre
    wheel_inertia: float = 0.00080477     # I_w [kg m^2]
    body_inertia: float = 7.02            # I_m [kg m^2]
    mass: float = 78.0                    # M [kg]
    viscous_friction: float = 0.025       # c [Nm s/rad]
    motor_gain: float = 0.015             # k [Nm/V]
    coulomb_friction: float = 0.0         # f_c [Nm]
    coulomb_smoothing: float = 0.05       # [rad/s] width of the tanh that smooths sign(omega)
    arrangement_angle: float = 0.0        # delta [rad]
    voltage_limit: float = 24.0           # |u_i| <= voltage_limit [V] (24 V motors, 2.2.2)
    encoder_ppr: int = 300                # pulses per motor revolution (2.2.2)
    quadrature: int = 4                   # counts per pulse (x4 decoding)
    gear_ratio: int = 20                  # motor revolutions per wheel revolution (20:1)
    qep_bits: int = 18                    # QEP counter width (4.3.3)
    dac_bits: int = 12                    # AD7541 (4.2)

    def __post_init__(self) -> None:
        for name in ROBOT_POSITIVE:
            _positive(name, getattr(self, name))
        for name in ROBOT_NON_NEGATIVE:
            _non_negative(name, getattr(self, name))
        _finite_number("arrangement_angle", self.arrangement_angle)
        for name in ROBOT_POSITIVE_INT:
            _positive_int(name, getattr(self, name))

    @property
    def counts_per_wheel_rev(self) -> int:
        """300 pulses x 4 quadrature x 20:1 gear = 24000 counts per wheel revolution."""
        return self.encoder_ppr * self.quadrature * self.gear_ratio

    @property
    def beta(self) -> float:
        """The adaptive parameter beta = r / k of Section 3.4 (called theta there; erratum 6)."""
        return self.wheel_radius / self.motor_gain

    def with_overrides(self, **overrides: Any) -> "RobotParams":
        """A copy with some fields replaced (validated again)."""
        _check_known_keys("robot", overrides, {f.name for f in fields(self)})
        return dataclasses.replace(self, **overrides)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], section: str = "robot") -> "RobotParams":
        _check_known_keys(section, values, {f.name for f in fields(cls)})
        return cls(**dict(values))


# --------------------------------------------------------------------------------------------
# Controller gains (Section 3.5.1 and Table 3.1) with the discrete-time stability check
# --------------------------------------------------------------------------------------------

# With exact cancellation, eta_dot = -K eta and Ye_dot = -Kp Ye + eta; a zero-order-hold loop
# sampled at T behaves like eta[k+1] = (1 - K T) eta[k], which needs K T < 1 to stay monotone
# (and < 2 not to diverge). We refuse K T >= 1 outright.
STABILITY_LIMIT_KT = 1.0


@dataclass(frozen=True)
class ControllerGains:
    """Backstepping gains Kp, K (3.35)-(3.40), adaptation gain gamma (3.49), control rate.

    ``beta_band`` bounds the estimate beta_hat = (r/k)_hat by projection, as a fraction of the
    nominal beta: beta_hat in [beta_band[0] * beta_nominal, beta_band[1] * beta_nominal].
    """

    kp: tuple[float, float, float] = (1.43, 1.5, 2.5)
    k: tuple[float, float, float] = (50.0, 50.0, 30.0)
    gamma: float = 1000.0    # gamma' of (3.49), see control.AdaptiveBacksteppingController
    rate_hz: float = 100.0
    beta_band: tuple[float, float] = (0.2, 5.0)
    # (3.49) has the term eta^T (K + Kp) eta, which is never negative: measurement noise on the
    # velocity (one encoder count per period is 1.3 mm/s at 100 Hz) would ratchet beta_hat up for
    # ever. The classic robust-adaptive remedy is a dead zone: no update while |eta| is below the
    # noise floor [m/s, rad/s]. 0 = the thesis's law as printed (right for the noise-free model);
    # the graph's controller.yaml sets 3 mm/s for its encoder-derived velocities.
    adaptation_deadzone: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", _vector3_positive("kp", self.kp))
        object.__setattr__(self, "k", _vector3_positive("k", self.k))
        _non_negative("gamma", self.gamma)
        _positive("rate_hz", self.rate_hz)
        _non_negative("adaptation_deadzone", self.adaptation_deadzone)
        if not isinstance(self.beta_band, (list, tuple)) or len(self.beta_band) != 2:
            raise ParameterError(f"parameter 'beta_band' must be [low, high], got {self.beta_band!r}")
        low, high = (_positive("beta_band[0]", self.beta_band[0]),
                     _positive("beta_band[1]", self.beta_band[1]))
        if not low < 1.0 < high:
            raise ParameterError(f"parameter 'beta_band' must satisfy low < 1 < high, got {self.beta_band!r}")
        object.__setattr__(self, "beta_band", (low, high))
        self.check_discrete_stability()

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    def check_discrete_stability(self) -> None:
        """Refuse gain/rate pairs for which the sampled loop goes unstable (K T >= 1)."""
        fastest_gain = max(max(self.k), max(self.kp))
        worst = fastest_gain * self.period
        if worst >= STABILITY_LIMIT_KT:
            max_rate_ok = fastest_gain / STABILITY_LIMIT_KT
            raise ParameterError(
                f"parameters 'k'/'rate_hz' are unstable together: max gain {max(self.k):g} 1/s x "
                f"period {self.period:g} s = {worst:.3g} >= {STABILITY_LIMIT_KT} "
                f"(the sampled backstepping loop needs K*T < 1; raise rate_hz above {max_rate_ok:g} Hz "
                f"or lower k)")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], section: str = "controller") -> "ControllerGains":
        _check_known_keys(section, values, {f.name for f in fields(cls)})
        kwargs = dict(values)
        for key in ("kp", "k", "beta_band"):
            if key in kwargs and isinstance(kwargs[key], list):
                kwargs[key] = tuple(kwargs[key])
        return cls(**kwargs)


THESIS_GAINS_1KHZ = dict(kp=(1.43, 1.5, 2.5), k=(278.57, 148.5, 37.5), gamma=0.01, rate_hz=1000.0)
"""Section 3.5.1's gains, meant for the 1 kHz ISR of Chapter 4 (K T = 0.28)."""


# --------------------------------------------------------------------------------------------
# YAML in --params-file form
# --------------------------------------------------------------------------------------------

def load_ros_params(path: str | Path, node_name: str) -> dict[str, Any]:
    """Read ``node_name: ros__parameters: {...}`` from a ROS 2 params file.

    Accepts the ``/**`` wildcard section as rclpy does; the node's own section wins.
    """
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ParameterError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(document, dict):
        raise ParameterError(f"{path}: expected a mapping of node names to ros__parameters")
    merged: dict[str, Any] = {}
    for key in ("/**", node_name, f"/{node_name}"):
        section = document.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ParameterError(f"{path}: section '{key}' has no 'ros__parameters'")
        params = section["ros__parameters"] or {}
        if not isinstance(params, dict):
            raise ParameterError(f"{path}: '{key}.ros__parameters' must be a mapping")
        merged.update(params)
    if not merged and node_name not in document:
        raise ParameterError(f"{path}: no section for node '{node_name}'")
    return merged


# robot.yaml's '/**' section also names the robot's tf frames (node_params.FRAME_NAMES, a fleet
# robot's "robot_1/"): every node gets them with the platform, but they are not the platform.
FRAME_KEYS = ("frame_prefix",)


def platform_mapping(params: Mapping[str, Any]) -> dict[str, Any]:
    """robot.yaml's parameters without its frame names: what RobotParams takes."""
    return {k: v for k, v in params.items() if k not in FRAME_KEYS}


def load_robot_params(path: str | Path, node_name: str = "omniguide_robot") -> RobotParams:
    return RobotParams.from_mapping(platform_mapping(load_ros_params(path, node_name)),
                                    section=f"{Path(path).name}:{node_name}")


def load_controller_gains(path: str | Path, node_name: str = "controller") -> ControllerGains:
    values = {k: v for k, v in load_ros_params(path, node_name).items()
              if k in {f.name for f in fields(ControllerGains)}}
    return ControllerGains.from_mapping(values, section=f"{Path(path).name}:{node_name}")
