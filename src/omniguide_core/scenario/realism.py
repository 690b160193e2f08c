"""The scenario keys of issue 14's realism: ``plant.profile`` and the plant's imperfections,
``zigbee.profile`` and the radio floor. Registered in :mod:`omniguide_core.scenario.schema` by
:class:`PlantRealismKeys` / :class:`ZigbeeRealismKeys` (the sections' base classes) and their
``REALISM_CHECKS``.

Every key defaults to None, which means "the profile's value"; ``profile`` defaults to None,
which means ``ideal`` (today's behaviour, draw for draw). A scenario file that sets none of them
loads, dumps and runs exactly as before. The keys, their ideal values, ranges and sources are in
:mod:`omniguide_core.platform.realism` (plant), :mod:`omniguide_core.sopc.encoder_errors`
(``encoder_*``) and :mod:`omniguide_core.localization.radio_environment` (zigbee).

::

    plant:
      profile: ideal | thesis_hall       # thesis_hall: two parameters fitted to Table 3.2 (bench realism)
      radius_spread: 0.00141             # rel. std of the effective wheel radius, per wheel
      radius_bias: -0.007                # rel. mean error of the effective radius
      gain_spread, friction_spread       # rel. std of k_i; of c_i and f_i
      motor_coulomb_nm: 0.02             # mean Coulomb friction added per wheel [Nm]
      mount_angle_spread, axle_yaw_spread   # [rad] std
      mount_radius_spread                # [m] std
      rolling_resistance, roller_friction   # C_rr, C_lat (x N_i)
      com_height_m: 0.4                  # load transfer; omitted under ideal: loads M g / 4
      dead_zone_v: 0.2                   # motor driver [V]
      friction_patches: [[x_min, y_min, x_max, y_max, mu], ...]   # world frame [m]
      encoder_noise_counts: 0.3          # edge jitter [counts, std]
      encoder_max_rate_hz: 333333        # counts/s beyond which counts are lost
    zigbee:
      profile: ideal | thesis_hall
      shadowing_correlation_m: 3.0       # Gudmundson d_c; 0: shadowing independent per reading
      fast_fading_db: 2.0                # per reading
      reader_bias_db: 2.0                # per reader, std

The draws: the plant's per-wheel errors from stream [seed, PLANT_STREAM], the encoders' jitter
from [seed, ENCODER_STREAM], the radio fields as in ``radio_environment`` ([seed, 4, ...]).

Who applies them: :func:`plant_imperfections` for
:class:`~omniguide_core.platform.pybullet_plant.PyBulletPlant`, :func:`encoder_imperfections`
for :class:`~omniguide_core.sopc.encoder_errors.ImperfectEncoders`, :func:`radio_channel` for
:class:`~omniguide_core.localization.radio.RssiEmulator`, all three in
:func:`~omniguide_core.evaluation.plant_loop.simulate_on_plant`. The ROS graph gets the same draws
as node parameters (the realised per-wheel values, not the profile's spreads, so that a real
robot's measured values could be set the same way): :func:`simulator_parameters`,
:func:`bridge_parameters`, :func:`zigbee_emulator_parameters`. Only the model runner, which
integrates (3.22) and not the PyBullet plant, refuses them (:func:`refuse_unapplied_realism`).
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any, Callable, Optional

import numpy as np

from omniguide_core.control.trajectory import TrajectoryError, finite_number, non_negative_number
from omniguide_core.localization.radio_environment import DEFAULT_RADIO_PROFILE, RADIO_PROFILES, RadioEnvironment
from omniguide_core.platform.imperfections import (
    FrictionPatch,
    ImperfectionError,
    PlantImperfections,
    imperfection_parameters,
)
from omniguide_core.platform.realism import DEFAULT_PLANT_PROFILE, PLANT_PROFILES, PlantRealism
from omniguide_core.sopc.encoder_errors import ENCODER_PROFILES, EncoderImperfections, encoder_parameters

PLANT_STREAM = 5
ENCODER_STREAM = 6


def _fail(key: str, problem: str) -> None:
    from omniguide_core.scenario.schema import ScenarioError  # schema imports this module
    raise ScenarioError(key, problem)


def _checked(check: Callable[[str, Any], Any]) -> Callable[[str, Any], Any]:
    def optional(key: str, value: Any) -> Any:
        if value is None:
            return None
        try:
            return check(key, value)
        except TrajectoryError as exc:
            _fail(exc.key, exc.problem)
    return optional


def _profile(names):
    def check(key: str, value: Any) -> str:
        if value not in names:
            _fail(key, f"must be one of {', '.join(names)}, got {value!r}")
        return value
    return _checked(check)


def _positive(key: str, value: Any) -> float:
    number = finite_number(key, value)
    if number <= 0.0:
        _fail(key, f"must be > 0, got {value!r}")
    return number


def _relative_bias(key: str, value: Any) -> float:
    number = finite_number(key, value)
    if not -0.5 < number < 0.5:
        _fail(key, f"must be in (-0.5, 0.5) (a relative error), got {value!r}")
    return number


def _patches(key: str, value: Any) -> tuple[tuple[float, float, float, float, float], ...]:
    if not isinstance(value, (list, tuple)):
        _fail(key, f"must be a list of [x_min, y_min, x_max, y_max, mu], got {value!r}")
    patches = []
    for i, patch in enumerate(value):
        if not isinstance(patch, (list, tuple)) or len(patch) != 5:
            _fail(f"{key}[{i}]", f"must be [x_min, y_min, x_max, y_max, mu], got {patch!r}")
        numbers = tuple(finite_number(f"{key}[{i}][{j}]", v) for j, v in enumerate(patch))
        try:
            FrictionPatch(*numbers)
        except ImperfectionError as exc:
            _fail(f"{key}[{i}]", str(exc))
        patches.append(numbers)
    return tuple(patches)


_NON_NEGATIVE = _checked(non_negative_number)


@dataclass(frozen=True)
class PlantRealismKeys:
    """The realism keys of the ``plant`` section (None: the profile's value)."""

    profile: Optional[str] = None
    radius_spread: Optional[float] = None
    radius_bias: Optional[float] = None
    gain_spread: Optional[float] = None
    friction_spread: Optional[float] = None
    motor_coulomb_nm: Optional[float] = None
    mount_angle_spread: Optional[float] = None
    mount_radius_spread: Optional[float] = None
    axle_yaw_spread: Optional[float] = None
    rolling_resistance: Optional[float] = None
    roller_friction: Optional[float] = None
    com_height_m: Optional[float] = None
    dead_zone_v: Optional[float] = None
    friction_patches: Optional[tuple[tuple[float, float, float, float, float], ...]] = None
    encoder_noise_counts: Optional[float] = None
    encoder_max_rate_hz: Optional[float] = None

    REALISM_CHECKS = MappingProxyType({
        "profile": _profile(tuple(PLANT_PROFILES)), "radius_bias": _checked(_relative_bias),
        "friction_patches": _checked(_patches), "encoder_max_rate_hz": _checked(_positive),
        **{name: _NON_NEGATIVE for name in ("radius_spread", "gain_spread", "friction_spread", "motor_coulomb_nm",
                                            "mount_angle_spread", "mount_radius_spread", "axle_yaw_spread",
                                            "rolling_resistance", "roller_friction", "com_height_m", "dead_zone_v",
                                            "encoder_noise_counts")},
    })


@dataclass(frozen=True)
class ZigbeeRealismKeys:
    """The realism keys of the ``zigbee`` section (None: the profile's value)."""

    profile: Optional[str] = None
    shadowing_correlation_m: Optional[float] = None
    fast_fading_db: Optional[float] = None
    reader_bias_db: Optional[float] = None

    REALISM_CHECKS = MappingProxyType({
        "profile": _profile(tuple(RADIO_PROFILES)), "shadowing_correlation_m": _NON_NEGATIVE,
        "fast_fading_db": _NON_NEGATIVE, "reader_bias_db": _NON_NEGATIVE,
    })


def _given(spec: Any, names) -> dict[str, Any]:
    return {name: getattr(spec, name) for name in names if getattr(spec, name) is not None}


def plant_realism(plant: PlantRealismKeys) -> PlantRealism:
    """The plant profile with the section's own keys substituted."""
    realism = PLANT_PROFILES[plant.profile or DEFAULT_PLANT_PROFILE]
    values = _given(plant, [f.name for f in fields(PlantRealism)])
    if "friction_patches" in values:
        values["friction_patches"] = tuple(FrictionPatch(*p) for p in values["friction_patches"])
    return realism.with_values(**values)


def plant_imperfections(scenario) -> Optional[PlantImperfections]:
    """One robot drawn from the scenario's plant realism (stream [seed, 5]); None when it is ideal,
    so that the plant steps its ideal path."""
    realism = plant_realism(scenario.plant)
    if realism.is_ideal:
        return None
    return realism.draw(np.random.default_rng([scenario.seed, PLANT_STREAM]))


def encoder_imperfections(plant: PlantRealismKeys) -> EncoderImperfections:
    """The encoders of the plant profile with the section's ``encoder_*`` keys substituted."""
    profile = ENCODER_PROFILES[plant.profile or DEFAULT_PLANT_PROFILE]
    noise = profile.noise_counts if plant.encoder_noise_counts is None else plant.encoder_noise_counts
    rate = profile.max_count_rate_hz if plant.encoder_max_rate_hz is None else plant.encoder_max_rate_hz
    return EncoderImperfections(noise_counts=noise, max_count_rate_hz=rate)


def encoder_rng(scenario) -> np.random.Generator:
    return seeded_encoder_rng(scenario.seed)


def seeded_encoder_rng(seed: int) -> np.random.Generator:
    """The encoders' jitter stream of a run's ``seed`` (the bridge's ``seed`` parameter)."""
    return np.random.default_rng([int(seed), ENCODER_STREAM])


def radio_channel(scenario) -> tuple[float, Optional[RadioEnvironment]]:
    """(the emulator's per-reading shadowing std, the radio environment) of the scenario's zigbee
    section; ideal: (zigbee.shadowing_db, None), today's emulator."""
    zigbee = scenario.zigbee
    return _radio_realism(zigbee).channel(zigbee.shadowing_db, len(zigbee.readers), scenario.seed)


def surveys_its_site(scenario) -> bool:
    """Whether a run calibrates its readers by surveying its own site
    (localization.calibration.site_survey) rather than with a calibration file: when its radio
    floor is not ideal (each seed a site of its own) and its scenario names no ``zigbee.calibration``."""
    return scenario.zigbee.calibration is None and radio_channel(scenario)[1] is not None


def _radio_realism(zigbee):
    realism = RADIO_PROFILES[zigbee.profile or DEFAULT_RADIO_PROFILE]
    return type(realism)(**{**{f.name: getattr(realism, f.name) for f in fields(realism)},
                            **_given(zigbee, ("shadowing_correlation_m", "fast_fading_db", "reader_bias_db"))})


def simulator_parameters(scenario) -> dict[str, Any]:
    """The simulator node's imperfection parameters: the robot :func:`plant_imperfections` draws."""
    return imperfection_parameters(plant_imperfections(scenario))


def bridge_parameters(scenario) -> dict[str, Any]:
    """The bridge node's encoder parameters and the seed of their jitter (:func:`encoder_rng`)."""
    return {**encoder_parameters(encoder_imperfections(scenario.plant)), "seed": int(scenario.seed)}


def zigbee_emulator_parameters(scenario) -> dict[str, Any]:
    """The zigbee emulator node's radio-floor parameters: with its ``shadowing_db`` and ``seed``
    (the scenario's) they rebuild :func:`radio_channel`'s environment (``radio_channel_of``)."""
    realism = _radio_realism(scenario.zigbee)
    bias = [0.0] if realism.is_ideal else \
        [float(b) for b in realism.reader_biases(len(scenario.zigbee.readers), scenario.seed)]
    return {"shadowing_correlation_m": float(realism.shadowing_correlation_m),
            "fast_fading_db": float(realism.fast_fading_db), "reader_bias_db": bias}


def refuse_unapplied_realism(scenario, where: str) -> None:
    """ScenarioError if the scenario asks for a realistic plant or radio: ``where`` (the model
    runner) does not apply those keys, and running it ideal would be a lie."""
    asked = []
    if not (plant_realism(scenario.plant).is_ideal and encoder_imperfections(scenario.plant).is_ideal):
        asked.append("plant")
    if radio_channel(scenario)[1] is not None:
        asked.append("zigbee")
    if asked:
        _fail(f"{asked[0]}.profile", f"{where} does not apply the realism keys ({' and '.join(asked)} "
                                     "not ideal); the ROS graph and the core's plant loop "
                                     "(omniguide_core.evaluation.plant_loop) do")
