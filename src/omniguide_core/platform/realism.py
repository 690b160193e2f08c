"""Plant profiles: how imperfect a platform is, as spreads, and one robot drawn from them.

A :class:`PlantRealism` says how far a robot's wheels, motors and mountings scatter about the
nominal values, and the floor's resistances; :meth:`PlantRealism.draw` realises one robot
(:class:`~omniguide_core.platform.imperfections.PlantImperfections`) from an explicit numpy
Generator. Every per-wheel quantity is drawn on every call, in a fixed order, so switching one
spread on does not reshuffle the others.

Profiles (:data:`PLANT_PROFILES`):

* ``ideal`` (the default everywhere): every spread 0, no resistances, loads M g / 4, no dead zone:
  the thesis model, today's behaviour to the bit.
* ``thesis_hall``: radius_bias and a common scale of the geometric spreads fitted to Table 3.2
  (issue 14, point 4; ``./omniguide bench realism``), the other keys mid-range values of the
  ranges below (not measured on the thesis's robot).

The keys, their ideal value, a physically plausible range and where the range comes from:

=====================  ======  =================  ==========================================================
key                    ideal   plausible range    where the range comes from
=====================  ======  =================  ==========================================================
radius_spread          0       0 - 0.01 (rel.)    wheel-to-wheel effective-diameter mismatch, the dominant
                                                  systematic odometry error of wheeled robots: J. Borenstein,
                                                  L. Feng, "Measurement and correction of systematic odometry
                                                  errors in mobile robots", IEEE T-RA 12(6), 1996 (UMBmark)
radius_bias            0       -0.01 - 0 (rel.)   the same paper's scaling error: tyre and roller compression
                                                  under 19 kg per wheel shortens the effective radius
gain_spread            0       0 - 0.10 (rel.)    engineering estimate (no measurement of these motors):
                                                  unit-to-unit tolerance of motor constants and driver gains
friction_spread        0       0 - 0.3 (rel.)     engineering estimate: gearbox and bearing friction scatter
                                                  between units of one type (2.2.2: 20:1 gearboxes)
motor_coulomb_nm       0       0 - 0.05 Nm        engineering estimate: dry gearbox friction of a few % of the
                                                  0.36 Nm a 24 V command gives through k = 0.015 Nm/V
mount_angle_spread     0       0 - 0.01 rad       engineering estimate: +-1-2 mm of hole position at L = 0.26 m
mount_radius_spread    0       0 - 0.003 m        the same, radially
axle_yaw_spread        0       0 - 0.01 rad       engineering estimate: +-0.5 deg of axle alignment
rolling_resistance     0       0.002 - 0.02       C_rr of hard rubber/polyurethane on hard floors (about 0.01
                                                  for tyres on hard surfaces: T. D. Gillespie, Fundamentals of
                                                  Vehicle Dynamics, SAE 1992, ch. 4)
roller_friction        0       0.002 - 0.02       lateral (roller-axis) resistance of omni-wheel rollers; the
                                                  rollers' friction and slip are measured and modelled in
                                                  R. L. Williams, B. E. Carter, P. Gallina, G. Rosati,
                                                  "Dynamic model with slip for wheeled omnidirectional
                                                  robots", IEEE T-RA 18(3), 2002
com_height_m           None    0.2 - 0.8 m        a tour-guide robot: heavy base, a 1.2-1.5 m body with a
                                                  display; None keeps the loads at M g / 4
dead_zone_v            0       0 - 1 V            engineering estimate: input dead band of a servo driver and
                                                  the static friction behind it
friction_patches       ()      mu 0.2 - 1.0       site-specific: rubber on dry tile ~0.6-0.9, carpet ~0.5, a
                                                  wet spot ~0.2-0.4; no profile sets any
=====================  ======  =================  ==========================================================

Table 3.1's k = 0.015 Nm/V gives at most 7.1 N of traction per wheel at 24 V, so resistances of a
few newtons are felt: 0.005 x N_i = 0.96 N per wheel costs 3.2 V at the wheel that overcomes it.

The ranges are the orders of magnitude those sources report for comparable hardware, not
measurements of the thesis's robot; the calibration of issue 14 (point 4) fits a few of them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType
from typing import Any, Mapping, Optional

import numpy as np

from omniguide_core.platform.imperfections import WHEEL_COUNT, FrictionPatch, ImperfectionError, PlantImperfections

# Spreads are drawn from a normal law truncated at this many standard deviations (a wheel 3 sigma
# off is a rejected part, not a robot that was built).
TRUNCATION_SIGMA = 3.0


@dataclass(frozen=True)
class PlantRealism:
    """The spreads and resistances of a platform profile (see the module docstring for each key)."""

    radius_spread: float = 0.0
    radius_bias: float = 0.0
    gain_spread: float = 0.0
    friction_spread: float = 0.0
    motor_coulomb_nm: float = 0.0
    mount_angle_spread: float = 0.0
    mount_radius_spread: float = 0.0
    axle_yaw_spread: float = 0.0
    rolling_resistance: float = 0.0
    roller_friction: float = 0.0
    com_height_m: Optional[float] = None
    dead_zone_v: float = 0.0
    friction_patches: tuple[FrictionPatch, ...] = field(default=())

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("friction_patches", "com_height_m", "radius_bias") or value is None:
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ImperfectionError(f"'{f.name}' must be a finite number >= 0, got {value!r}")
        if not (math.isfinite(self.radius_bias) and -0.5 < self.radius_bias < 0.5):
            raise ImperfectionError(f"'radius_bias' must be in (-0.5, 0.5), got {self.radius_bias!r}")

    @property
    def is_ideal(self) -> bool:
        return self == PlantRealism()

    def with_values(self, **values: Any) -> "PlantRealism":
        """A copy with some keys replaced (None values are skipped: 'the profile's')."""
        return replace(self, **{k: v for k, v in values.items() if v is not None})

    def draw(self, rng: np.random.Generator) -> PlantImperfections:
        """One robot: per-wheel errors drawn from N(0, spread^2) truncated at 3 sigma, fixed order."""
        if not isinstance(rng, np.random.Generator):
            raise ImperfectionError(f"'rng' must be a numpy Generator, got {type(rng).__name__}")

        def normal() -> np.ndarray:
            return np.clip(rng.standard_normal(WHEEL_COUNT), -TRUNCATION_SIGMA, TRUNCATION_SIGMA)

        radius, gain, viscous, coulomb, angle, distance, yaw = (normal() for _ in range(7))
        friction_scale = np.maximum(1.0 + self.friction_spread * coulomb, 0.0)
        return PlantImperfections(
            radius_error=tuple(self.radius_bias + self.radius_spread * radius),
            gain_error=tuple(self.gain_spread * gain),
            viscous_error=tuple(self.friction_spread * viscous),
            coulomb_nm=tuple(self.motor_coulomb_nm * friction_scale),
            mount_angle_error=tuple(self.mount_angle_spread * angle),
            mount_radius_error=tuple(self.mount_radius_spread * distance),
            axle_yaw_error=tuple(self.axle_yaw_spread * yaw),
            rolling_resistance=self.rolling_resistance, roller_friction=self.roller_friction,
            com_height=self.com_height_m, dead_zone_v=self.dead_zone_v,
            friction_patches=self.friction_patches)


# Calibrated on Table 3.2 (issue 14, point 4; benchmarks/realism.py): radius_bias and one scale
# on the geometric spreads' mid-range values are the two free parameters; the rest are the
# table's mid-range values.
THESIS_HALL_GEOMETRY_MID_RANGE = MappingProxyType({"radius_spread": 0.003, "mount_angle_spread": 0.004,
                                                   "mount_radius_spread": 0.001, "axle_yaw_spread": 0.005})
THESIS_HALL_GEOMETRY_SCALE = 0.47
THESIS_HALL = PlantRealism(
    radius_bias=-0.007, gain_spread=0.03, friction_spread=0.10, motor_coulomb_nm=0.02, rolling_resistance=0.005,
    roller_friction=0.005, com_height_m=0.4, dead_zone_v=0.2,
    **{key: value * THESIS_HALL_GEOMETRY_SCALE for key, value in THESIS_HALL_GEOMETRY_MID_RANGE.items()})
"""The thesis's hall: two parameters fitted to Table 3.2 (dead reckoning on the line, seeds 1-10),
the others mid-range values of the module docstring's table; see docs/RESULTS.md, realism."""

PLANT_PROFILES: Mapping[str, PlantRealism] = MappingProxyType({"ideal": PlantRealism(), "thesis_hall": THESIS_HALL})
DEFAULT_PLANT_PROFILE = "ideal"
