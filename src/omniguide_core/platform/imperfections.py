"""What a real four-wheel omni platform has and the thesis model (3.22) leaves out, per wheel.

:class:`PlantImperfections` is one robot's realised set (the numbers of four particular wheels,
motors and mountings); :mod:`omniguide_core.platform.realism` draws one from a profile's spreads.
:class:`~omniguide_core.platform.pybullet_plant.PyBulletPlant` takes it as ``imperfections``; each
item changes the physics where that physics lives, none adds noise to an output:

* wheel i's effective radius r_i = r (1 + radius_error_i) enters the slip s_i = r_i omega_i - v_i
  and the reaction torque r_i T_i of (3.10); with four wheels on three degrees of freedom the
  motors then fight, and the internal forces and scrub follow from the slip law;
* motor i's gain k_i = k (1 + gain_error_i), viscous friction c_i = c (1 + viscous_error_i) and
  Coulomb friction f_i = f_c + coulomb_nm_i enter (3.10);
* the mounting: wheel i's centre at L_i = L + mount_radius_error_i, angle
  alpha_i = delta + (i - 1) pi / 2 + mount_angle_error_i, its driving direction turned by
  axle_yaw_error_i; the rows of Q in (3.8)/(3.9) are then [d_i, p_i x d_i] of each wheel
  (:func:`wheel_geometry`);
* rolling resistance of the wheel: a torque r_i C_rr N_i opposing the spin; roller resistance: a
  force C_lat N_i on the chassis at the contact, along the roller axis, opposing the roller
  rolling (the rollers' bearings and their own rolling resistance);
* normal-load transfer: with the centre of mass at height h the horizontal ground force F moves
  load between the wheels (:func:`normal_loads`), so the traction limits mu N_i and the
  resistances C N_i differ per wheel and change while accelerating;
* a floor friction map: rectangles of another mu (tile, carpet, a wet spot) under the wheels'
  contact points (:class:`FrictionPatch`);
* the motor driver's dead zone: |u| below it gives no torque (:func:`dead_zone`).

All default to the ideal platform; ``PlantImperfections()`` is the thesis model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Optional, Sequence

import numpy as np

from omniguide_core.platform.kinematics import wheel_matrix_body
from omniguide_core.platform.params import RobotParams

WHEEL_COUNT = 4
GRAVITY = 9.81                 # [m/s^2], as the plant's
ROLLER_SMOOTHING = 0.005       # [m/s] tanh width of the rollers' Coulomb resistance (stable at 1 kHz)


class ImperfectionError(ValueError):
    """An imperfection value is malformed or out of range; the message names it."""


def _per_wheel(name: str, value: Sequence[float] | float) -> tuple[float, float, float, float]:
    array = np.broadcast_to(np.asarray(value, dtype=float), (WHEEL_COUNT,)) if np.ndim(value) == 0 \
        else np.asarray(value, dtype=float)
    if array.shape != (WHEEL_COUNT,) or not np.all(np.isfinite(array)):
        raise ImperfectionError(f"'{name}' must be 4 finite numbers (one per wheel), got {value!r}")
    return tuple(float(v) for v in array)  # type: ignore[return-value]


def _non_negative(name: str, value: float) -> float:
    number = float(value)
    if not math.isfinite(number) or number < 0.0:
        raise ImperfectionError(f"'{name}' must be finite and >= 0, got {value!r}")
    return number


@dataclass(frozen=True)
class FrictionPatch:
    """A rectangle of the floor [m, world frame] with its own wheel-floor friction coefficient."""

    x_min: float
    y_min: float
    x_max: float
    y_max: float
    mu: float

    def __post_init__(self) -> None:
        for name in ("x_min", "y_min", "x_max", "y_max"):
            if not math.isfinite(getattr(self, name)):
                raise ImperfectionError(f"friction patch '{name}' must be finite, got {getattr(self, name)}")
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ImperfectionError(f"friction patch must have x_min < x_max and y_min < y_max, got {self}")
        _non_negative("friction patch mu", self.mu)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Which of the points ``xy`` (n, 2) lie on the patch (edges included)."""
        return (xy[:, 0] >= self.x_min) & (xy[:, 0] <= self.x_max) & (xy[:, 1] >= self.y_min) & (xy[:, 1] <= self.y_max)


def friction_under(patches: Sequence[FrictionPatch], contacts_xy: np.ndarray, background: np.ndarray) -> np.ndarray:
    """mu under each wheel contact: ``background`` (the floor's, or a slip burst's) unless a patch
    covers the contact; where patches overlap the later one in the list wins."""
    mu = np.array(background, dtype=float)
    for patch in patches:
        mu = np.where(patch.contains(contacts_xy), patch.mu, mu)
    return mu


def dead_zone(voltage: np.ndarray, width: float) -> np.ndarray:
    """The motor driver's dead zone: 0 for |u| <= width, u - width sign(u) beyond (continuous)."""
    if width == 0.0:
        return voltage
    return np.sign(voltage) * np.maximum(np.abs(voltage) - width, 0.0)


@dataclass(frozen=True)
class PlantImperfections:
    """One platform's realised imperfections (see the module docstring); the defaults are ideal.

    Per-wheel tuples (4 each, wheel order of (3.9)): ``radius_error`` and ``gain_error`` and
    ``viscous_error`` are relative (0.01 = 1 % more), ``coulomb_nm`` [Nm] is added to the robot's
    f_c, ``mount_angle_error`` [rad] moves the wheel about the centre, ``mount_radius_error`` [m]
    moves it radially, ``axle_yaw_error`` [rad] turns its driving direction. Scalars:
    ``rolling_resistance`` C_rr and ``roller_friction`` C_lat (dimensionless, x N_i),
    ``com_height`` [m] (None: the loads stay M g / 4), ``dead_zone_v`` [V],
    ``friction_patches`` (:class:`FrictionPatch`, world frame).
    """

    radius_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    gain_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    viscous_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    coulomb_nm: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    mount_angle_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    mount_radius_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    axle_yaw_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    rolling_resistance: float = 0.0
    roller_friction: float = 0.0
    com_height: Optional[float] = None
    dead_zone_v: float = 0.0
    friction_patches: tuple[FrictionPatch, ...] = field(default=())

    def __post_init__(self) -> None:
        for name in ("radius_error", "gain_error", "viscous_error", "coulomb_nm", "mount_angle_error",
                     "mount_radius_error", "axle_yaw_error"):
            object.__setattr__(self, name, _per_wheel(name, getattr(self, name)))
        for name in ("radius_error", "gain_error", "viscous_error"):
            if min(getattr(self, name)) <= -1.0:
                raise ImperfectionError(f"'{name}' must be > -1 (a positive value), got {getattr(self, name)}")
        if min(self.coulomb_nm) < 0.0:
            raise ImperfectionError(f"'coulomb_nm' must be >= 0 on every wheel, got {self.coulomb_nm}")
        for name in ("rolling_resistance", "roller_friction", "dead_zone_v"):
            object.__setattr__(self, name, _non_negative(name, getattr(self, name)))
        if self.com_height is not None:
            object.__setattr__(self, "com_height", _non_negative("com_height", self.com_height))
        patches = tuple(self.friction_patches)
        if not all(isinstance(p, FrictionPatch) for p in patches):
            raise ImperfectionError(f"'friction_patches' must be FrictionPatch objects, got {patches!r}")
        object.__setattr__(self, "friction_patches", patches)

    @property
    def mounting_is_exact(self) -> bool:
        return not any(self.mount_angle_error) and not any(self.mount_radius_error) and not any(self.axle_yaw_error)


# --------------------------------------------------------------------------------------------
# Per-wheel drive: the constants of (3.10) for each wheel
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class WheelDrive:
    """r_i, k_i, c_i, f_i of (3.10) per wheel (arrays of 4) and the shared I_w, tanh width."""

    radius: np.ndarray
    gain: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray
    inertia: float
    smoothing: float

    @classmethod
    def of(cls, params: RobotParams, imperfections: PlantImperfections = PlantImperfections()) -> "WheelDrive":
        """The nominal constants of ``params`` times (1 + error) (Coulomb: plus ``coulomb_nm``)."""
        one = np.ones(WHEEL_COUNT)
        return cls(radius=params.wheel_radius * (one + imperfections.radius_error),
                   gain=params.motor_gain * (one + imperfections.gain_error),
                   viscous=params.viscous_friction * (one + imperfections.viscous_error),
                   coulomb=params.coulomb_friction + np.asarray(imperfections.coulomb_nm),
                   inertia=params.wheel_inertia, smoothing=params.coulomb_smoothing)

    def torque(self, voltage: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """k_i u_i - c_i omega_i - f_i tanh(omega_i / eps) [Nm]: (3.10) without the traction."""
        return self.torque_of(self.gain * voltage, omega, self.spin_sign(omega))

    def spin_sign(self, omega: np.ndarray) -> np.ndarray:
        """tanh(omega_i / eps): the smoothed sign of the spin that every dry friction opposes."""
        return np.tanh(omega / self.smoothing)

    def torque_of(self, applied: np.ndarray, omega: np.ndarray, spin_sign: np.ndarray) -> np.ndarray:
        """:meth:`torque` from its parts, for a step that evaluates it at several omega under one
        voltage: ``applied`` = k_i u_i, ``spin_sign`` = :meth:`spin_sign` (omega)."""
        return applied - self.viscous * omega - self.coulomb * spin_sign


# --------------------------------------------------------------------------------------------
# Geometry: the rows of Q for wheels where they really are
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class WheelGeometry:
    """Where the wheels are (body frame) and which way they drive and roll.

    ``drive`` (4x3): row i = [d_i, p_i x d_i], the contact speed along the driving direction per
    body twist (Q of (3.9)) and, transposed, the body force per unit traction (3.8); ``roller``
    (4x3): the same for the roller axis e_i (the wheel's axle direction); ``positions`` (4x2): p_i.
    """

    drive: np.ndarray
    roller: np.ndarray
    positions: np.ndarray


def wheel_geometry(params: RobotParams, imperfections: PlantImperfections = PlantImperfections()) -> WheelGeometry:
    """The wheels of ``params`` moved by the mounting errors. With exact mounting ``drive`` is
    ``kinematics.wheel_matrix_body`` itself (to the bit)."""
    i = np.arange(WHEEL_COUNT)
    alpha = params.arrangement_angle + i * (math.pi / 2.0) + np.asarray(imperfections.mount_angle_error)
    distance = params.base_radius + np.asarray(imperfections.mount_radius_error)
    positions = np.column_stack([distance * np.cos(alpha), distance * np.sin(alpha)])
    heading = alpha + np.asarray(imperfections.axle_yaw_error)     # driving direction is heading + 90 deg
    d = np.column_stack([-np.sin(heading), np.cos(heading)])
    e = np.column_stack([np.cos(heading), np.sin(heading)])

    def rows(direction: np.ndarray) -> np.ndarray:
        moment = positions[:, 0] * direction[:, 1] - positions[:, 1] * direction[:, 0]
        return np.column_stack([direction, moment])

    drive = wheel_matrix_body(params.arrangement_angle, params.base_radius) if imperfections.mounting_is_exact \
        else rows(d)
    return WheelGeometry(drive=drive, roller=rows(e), positions=positions)


# --------------------------------------------------------------------------------------------
# Normal loads with load transfer
# --------------------------------------------------------------------------------------------

class LoadModel:
    """N_i from the weight and the horizontal ground force, for a rigid chassis on four contacts.

    Moment balance about the centre of mass (no roll or pitch acceleration) with the ground
    forces F acting at the floor, h below it: sum N_i = M g, sum p_ix N_i = -h F_x,
    sum p_iy N_i = -h F_y. Four contacts and three equations leave one internal 'warp' mode; for
    equal contact compliances it carries nothing, which is the minimum-norm solution
    N = A^T (A A^T)^-1 b. For the square layout that is N = M g / 4 -+ M a h / (2 L) on the two
    wheels on the axis of the acceleration: M a h / wheelbase, the wheelbase being 2 L.
    Loads are clipped at 0 (a lifted wheel), which the robots of Table 3.1 never come near.
    """

    def __init__(self, mass: float, positions: np.ndarray, com_height: float) -> None:
        A = np.vstack([np.ones(WHEEL_COUNT), positions[:, 0], positions[:, 1]])
        self._pinv = A.T @ np.linalg.inv(A @ A.T)
        self._weight = mass * GRAVITY
        self._height = float(com_height)

    def loads(self, ground_force_xy: np.ndarray) -> np.ndarray:
        """N_i [N] for the horizontal ground force on the chassis (body frame) [N]."""
        b = np.array([self._weight, -self._height * ground_force_xy[0], -self._height * ground_force_xy[1]])
        return np.maximum(self._pinv @ b, 0.0)


# --------------------------------------------------------------------------------------------
# As node parameters: the simulator's (omniguide_core.node_params.SIMULATOR)
# --------------------------------------------------------------------------------------------

# ROS parameters are flat: a patch is 5 numbers, and a list cannot be empty, so [0.0] is "none".
NO_FRICTION_PATCHES = (0.0,)
PATCH_VALUES = 5
# parameter name -> PlantImperfections field, per-wheel lists first
_PER_WHEEL_PARAMETERS = {
    "wheel_radius_error": "radius_error", "motor_gain_error": "gain_error", "motor_viscous_error": "viscous_error",
    "motor_coulomb_nm": "coulomb_nm", "wheel_mount_angle_error": "mount_angle_error",
    "wheel_mount_radius_error": "mount_radius_error", "wheel_axle_yaw_error": "axle_yaw_error",
}
PER_WHEEL_PARAMETERS = tuple(_PER_WHEEL_PARAMETERS)
_SCALAR_PARAMETERS = {"rolling_resistance": "rolling_resistance", "roller_friction": "roller_friction",
                      "driver_dead_zone_v": "dead_zone_v"}
RELATIVE_ERROR_PARAMETERS = ("wheel_radius_error", "motor_gain_error", "motor_viscous_error")


def friction_patches_from_flat(flat: Sequence[float]) -> tuple[FrictionPatch, ...]:
    """[x_min, y_min, x_max, y_max, mu, ...] -> patches; [0.0] (NO_FRICTION_PATCHES): none."""
    values = [float(v) for v in flat]
    if tuple(values) == NO_FRICTION_PATCHES:
        return ()
    if not values or len(values) % PATCH_VALUES:
        raise ImperfectionError(f"'friction_patches' must be [x_min, y_min, x_max, y_max, mu] per patch, "
                                f"flat (a multiple of 5 numbers), or [0.0] for none; got {len(values)} numbers")
    return tuple(FrictionPatch(*values[i:i + PATCH_VALUES]) for i in range(0, len(values), PATCH_VALUES))


def friction_patches_to_flat(patches: Sequence[FrictionPatch]) -> list[float]:
    if not patches:
        return list(NO_FRICTION_PATCHES)
    return [float(getattr(p, name)) for p in patches for name in ("x_min", "y_min", "x_max", "y_max", "mu")]


def imperfection_parameters(imperfections: Optional[PlantImperfections]) -> dict[str, object]:
    """The simulator's parameters that realise ``imperfections`` (None: the ideal platform's).

    ``com_height_m`` 0 stands for None: with the ground forces at the centre of mass there is no
    load transfer, which is what None (loads M g / 4) means."""
    imperfections = imperfections or PlantImperfections()
    values: dict[str, object] = {name: [float(v) for v in getattr(imperfections, field_name)]
                                 for name, field_name in _PER_WHEEL_PARAMETERS.items()}
    values.update({name: float(getattr(imperfections, field_name)) for name, field_name in _SCALAR_PARAMETERS.items()})
    values["com_height_m"] = float(imperfections.com_height or 0.0)
    values["friction_patches"] = friction_patches_to_flat(imperfections.friction_patches)
    return values


def imperfections_from_parameters(values: Mapping[str, object]) -> Optional[PlantImperfections]:
    """The platform the simulator's parameters describe; None when they are all ideal, so that the
    plant steps its ideal path (to the bit)."""
    imperfections = PlantImperfections(
        **{field_name: tuple(values[name]) for name, field_name in _PER_WHEEL_PARAMETERS.items()},
        **{field_name: float(values[name]) for name, field_name in _SCALAR_PARAMETERS.items()},
        com_height=float(values["com_height_m"]) or None,
        friction_patches=friction_patches_from_flat(values["friction_patches"]))
    return None if imperfections == PlantImperfections() else imperfections


def check_relative_errors(value: Sequence[float]) -> None:
    """A relative error per wheel must leave the quantity positive (> -1)."""
    if len(value) != WHEEL_COUNT or min(value) <= -1.0:
        raise ImperfectionError(f"must be 4 relative errors > -1 (one per wheel), got {list(value)}")
