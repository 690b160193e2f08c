"""Scenarios: one YAML file says what to run, for the ROS-free model runner and the ROS graph alike.

Schema (SI units; every key optional unless marked *required*)::

    name: via_points_example        # default: the file stem
    description: "..."              # free text
    seed: 7                         # int >= 0 (default 0)
    duration_s: 60                  # *required*, > 0
    initial_pose: [4.0, 5.0, 1.5708]   # *required*, m, m, rad: the true start (the simulator's)
    transient_s: 5.0                # metrics ignore t < transient_s (default 5), < duration_s
    trajectory:                     # *required*: type + the keys of that type, see below
      type: waypoints
      ...
    plant: {k, mass, inertia, c, coulomb, wheel_inertia, floor_mu}   # true plant; omitted = nominal
    controller: {type, rate_hz, feedback, kp, k, gamma, saturation, voltage_limit,
                 beta_hat_initial_ratio}
    zigbee: {readers, shadowing_db, rate_hz, calibration}
    robots: 2                       # a fleet on this floor (default: one robot); or a list, one
                                    # mapping per robot of the keys it changes (robot_documents)
    # plant.profile, zigbee.profile (ideal | thesis_hall) and their imperfection keys:
    # omniguide_core.scenario.realism (all optional; omitted = ideal, today's behaviour)

Trajectory keys by type (the constructor arguments of :mod:`omniguide_core.control.trajectory`; a
waypoints/tour trajectory starts from ``initial_pose``):

* regulation: ``goal`` [x, y, theta]
* line: ``start`` [x, y], ``speed_mps``, ``direction_rad``, ``heading_rad``
* circle: ``center``, ``radius``, ``omega_radps``, ``phase_rad`` (0), and ``heading_rad`` or
  ``heading`` (tangent | time)
* ellipse: as circle with ``radii`` [r1, r2]
* cardioid: ``scale``, ``omega_radps``, ``heading_rad``, ``center`` ([0, 0]), ``phase_rad`` (0)
* waypoints: ``waypoints`` [[x, y], ...], ``speed_limit_mps``, ``accel_limit_mps2``,
  ``heading_rad`` (default: the start heading), ``stop_at_waypoints`` (false)
* tour: ``stops`` [{pose: [x, y, theta], dwell_s}, ...], ``speed_limit_mps``,
  ``accel_limit_mps2``, ``yaw_rate_limit_radps`` (0.5)

Plant keys map onto :class:`~omniguide_core.platform.params.RobotParams` (k -> motor_gain, inertia ->
body_inertia, c -> viscous_friction, coulomb -> coulomb_friction); ``floor_mu`` is the floor's
friction coefficient for the physics simulator (omitted: the simulator's own default).

Controller keys: ``type`` adaptive | backstepping | kinematic; ``feedback`` fused (default: the
run starts with the ZigBee pose initialization) | odom | truth (the pose the controller closes the
loop on); ``kp``, ``k`` (3 each), ``gamma``, ``rate_hz``
(defaults: :class:`~omniguide_core.platform.params.ControllerGains`); ``saturation`` (false = the
thesis's model mode without actuator limits, erratum 3); ``voltage_limit`` [V] (default:
RobotParams.voltage_limit); ``beta_hat_initial_ratio`` = beta_hat(0) / beta_nominal (1.0).

ZigBee keys: ``readers`` [[x, y, z], ...] (>= 3; default: the three readers of 2.3.3.6),
``shadowing_db`` (log-normal shadowing std of one RSSI reading, dB), ``rate_hz`` (readings per
second per reader), ``calibration`` (the site's calibration file, what ``./omniguide calibrate
--out FILE`` writes: a path relative to the scenario file, else to the config directory, or
absolute; resolved to an absolute path at load, refused if no such file; default: the config
directory's zigbee_calibration.yaml).

Reading a scenario file (by name or path, with ``dotted.key=value`` overrides) is
:mod:`omniguide_core.scenario.files`'s; where the files live, :mod:`omniguide_core.scenario.locations`'s.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Iterator, Mapping, Sequence

from omniguide_core.control.trajectory import (
    Trajectory,
    TrajectoryError,
    finite_number,
    finite_vector,
    non_negative_number,
    point_list,
    positive_number,
)
from omniguide_core.control.trajectory_spec import (
    REQUIRED,
    TRAJECTORY_TYPES,
    trajectory_from_spec,
    trajectory_spec_keys,
)
from omniguide_core.platform.params import ControllerGains, ParameterError, RobotParams
from omniguide_core.scenario.locations import scenarios_dir
from omniguide_core.scenario.realism import PlantRealismKeys, ZigbeeRealismKeys


class ScenarioError(ValueError):
    """A scenario file or override is wrong. ``key`` is the dotted key at fault."""

    def __init__(self, key: str, problem: str, source: str | None = None) -> None:
        self.key = key
        self.problem = problem
        prefix = f"{source}: " if source else ""
        super().__init__(f"{prefix}'{key}': {problem}")


@contextmanager
def _keyed(prefix: str = "") -> Iterator[None]:
    """Turn a TrajectoryError raised by a shared check into a ScenarioError under ``prefix``."""
    try:
        yield
    except TrajectoryError as exc:
        raise ScenarioError(prefix + exc.key, exc.problem) from exc


# --------------------------------------------------------------------------------------------
# Value checks: each takes the dotted key and the raw value, returns the normalised value
# --------------------------------------------------------------------------------------------

Check = Callable[[str, Any], Any]


def _number(key: str, value: Any) -> float:
    with _keyed():
        return finite_number(key, value)


def _positive(key: str, value: Any) -> float:
    with _keyed():
        return positive_number(key, value)


def _non_negative(key: str, value: Any) -> float:
    with _keyed():
        return non_negative_number(key, value)


def _seed(key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ScenarioError(key, f"must be an integer >= 0, got {value!r}")
    return value


def _text(key: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(key, f"must be a non-empty string, got {value!r}")
    return value


def _flag(key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError(key, f"must be true or false, got {value!r}")
    return value


def _pose(key: str, value: Any) -> tuple[float, float, float]:
    with _keyed():
        return tuple(float(v) for v in finite_vector(key, value, 3))  # type: ignore[return-value]


def _positive_triple(key: str, value: Any) -> tuple[float, float, float]:
    triple = _pose(key, value)
    for i, v in enumerate(triple):
        _positive(f"{key}[{i}]", v)
    return triple


def _readers(key: str, value: Any) -> tuple[tuple[float, float, float], ...]:
    with _keyed():
        points = point_list(key, value, 3)
    if len(points) < 3:
        raise ScenarioError(key, f"a planar fix needs at least 3 readers, got {len(points)}")
    return tuple(tuple(float(v) for v in p) for p in points)


def _one_of(*options: str) -> Check:
    def check(key: str, value: Any) -> str:
        if value not in options:
            raise ScenarioError(key, f"must be one of {', '.join(options)}, got {value!r}")
        return value
    return check


def _optional(check: Check) -> Check:
    def optional(key: str, value: Any) -> Any:
        return None if value is None else check(key, value)
    return optional


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlantSpec(PlantRealismKeys):
    """The true plant, as differences from the nominal RobotParams (None = nominal); the realism
    keys of :class:`~omniguide_core.scenario.realism.PlantRealismKeys` besides."""

    k: float | None = None                # motor_gain [Nm/V]
    mass: float | None = None             # [kg]
    inertia: float | None = None          # body_inertia [kg m^2]
    c: float | None = None                # viscous_friction [Nm s/rad]
    coulomb: float | None = None          # coulomb_friction [Nm]
    wheel_inertia: float | None = None    # [kg m^2]
    floor_mu: float | None = None         # floor friction coefficient (simulator only)

    CHECKS = MappingProxyType({
        "k": _optional(_positive), "mass": _optional(_positive), "inertia": _optional(_positive),
        "c": _optional(_non_negative), "coulomb": _optional(_non_negative),
        "wheel_inertia": _optional(_positive), "floor_mu": _optional(_positive),
        **PlantRealismKeys.REALISM_CHECKS,
    })
    ROBOT_FIELDS = MappingProxyType({
        "k": "motor_gain", "mass": "mass", "inertia": "body_inertia", "c": "viscous_friction",
        "coulomb": "coulomb_friction", "wheel_inertia": "wheel_inertia",
    })


CONTROLLER_TYPES = ("adaptive", "backstepping", "kinematic")
FEEDBACK_SOURCES = ("odom", "fused", "truth")


@dataclass(frozen=True)
class ControllerSpec:
    """Which controller, on which pose feedback, with which gains and actuator limits.

    ``feedback`` defaults to ``fused``: the robot does not know where it starts, so a graph run first
    initializes its pose by ZigBee (2.3.3.5) and the scenario's ``initial_pose`` is the simulator's
    alone. ``odom`` (dead reckoning from the known start) is what the thesis's experiments ran on.
    """

    type: str = "adaptive"
    rate_hz: float = ControllerGains.rate_hz
    feedback: str = "fused"
    kp: tuple[float, float, float] = ControllerGains.kp
    k: tuple[float, float, float] = ControllerGains.k
    gamma: float = ControllerGains.gamma
    saturation: bool = True
    voltage_limit: float = RobotParams.voltage_limit
    beta_hat_initial_ratio: float = 1.0
    # The graph's encoder-derived velocities need the dead zone (see ControllerGains); the same
    # default here keeps the model runner's law identical to the graph's.
    adaptation_deadzone: float = 0.003

    CHECKS = MappingProxyType({
        "type": _one_of(*CONTROLLER_TYPES), "rate_hz": _positive, "feedback": _one_of(*FEEDBACK_SOURCES),
        "kp": _positive_triple, "k": _positive_triple, "gamma": _non_negative, "saturation": _flag,
        "voltage_limit": _positive, "beta_hat_initial_ratio": _positive, "adaptation_deadzone": _non_negative,
    })


# The three readers of the static-fix experiment (2.3.3.6), cm -> m.
THESIS_READERS = ((0.47, 5.44, 0.75), (4.00, 6.80, 0.74), (4.73, 3.13, 0.74))


@dataclass(frozen=True)
class ZigbeeSpec(ZigbeeRealismKeys):
    """Reader layout [m] and RSSI emulation of the ZigBee localisation (Chapter 2); the realism keys
    of :class:`~omniguide_core.scenario.realism.ZigbeeRealismKeys` besides."""

    readers: tuple[tuple[float, float, float], ...] = THESIS_READERS
    shadowing_db: float = 4.0
    rate_hz: float = 5.0
    calibration: str | None = None     # absolute path once loaded; None = config/zigbee_calibration.yaml

    CHECKS = MappingProxyType({"readers": _readers, "shadowing_db": _non_negative, "rate_hz": _positive,
                               "calibration": _optional(_text), **ZigbeeRealismKeys.REALISM_CHECKS})


def _calibration_path(value: str, source: str | None) -> str:
    """zigbee.calibration as an absolute path: as given if absolute, else next to the scenario file
    (``source``), else in the config directory; ScenarioError if none of them is a file."""
    path = Path(value).expanduser()
    if path.is_absolute():
        candidates = [path]
    else:
        candidates = ([Path(source).resolve().parent / path] if source else []) + [scenarios_dir().parent / path]
    for candidate in candidates:
        if candidate.is_file():
            return str(candidate.resolve())
    raise ScenarioError("zigbee.calibration", f"no such calibration file (looked for "
                                              f"{', '.join(str(c) for c in candidates)})")


@dataclass(frozen=True)
class TrajectorySpec:
    """The ``trajectory:`` section: ``type`` and that type's keys, defaults filled in (frozen)."""

    type: str
    params: Mapping[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.type, **thaw(self.params)}


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


def thaw(value: Any) -> Any:
    """A frozen value (mappings, tuples) as plain dicts and lists, a copy."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    return value


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module docstring for the schema)."""

    name: str
    duration_s: float
    initial_pose: tuple[float, float, float]
    trajectory: TrajectorySpec
    seed: int = 0
    transient_s: float = 5.0
    description: str = ""
    plant: PlantSpec = PlantSpec()
    controller: ControllerSpec = ControllerSpec()
    zigbee: ZigbeeSpec = ZigbeeSpec()
    # A fleet: one mapping per robot of the top-level keys it changes; () = one robot
    robots: tuple[Mapping[str, Any], ...] = ()
    source: str | None = field(default=None, compare=False)   # the file it came from

    def make_trajectory(self) -> Trajectory:
        """The reference trajectory, starting (for waypoints/tour) from ``initial_pose``."""
        return trajectory_from_spec(self.trajectory.to_dict(), self.initial_pose)

    def robot_params_true(self, nominal: RobotParams) -> RobotParams:
        """``nominal`` with the plant section's values substituted: the simulated robot."""
        changes = {PlantSpec.ROBOT_FIELDS[key]: getattr(self.plant, key)
                   for key in PlantSpec.ROBOT_FIELDS if getattr(self.plant, key) is not None}
        return nominal.with_overrides(**changes)

    def controller_gains(self) -> ControllerGains:
        """Kp, K, gamma and rate from the controller section (beta_band: ControllerGains's)."""
        c = self.controller
        return ControllerGains(kp=c.kp, k=c.k, gamma=c.gamma, rate_hz=c.rate_hz,
                               adaptation_deadzone=c.adaptation_deadzone)


TOP_LEVEL_CHECKS: Mapping[str, Check] = MappingProxyType({
    "name": _text, "description": lambda key, value: "" if value is None else _text(key, value),
    "seed": _seed, "duration_s": _positive, "initial_pose": _pose, "transient_s": _non_negative,
})
SECTIONS = MappingProxyType({"plant": PlantSpec, "controller": ControllerSpec, "zigbee": ZigbeeSpec})
REQUIRED_KEYS = ("duration_s", "initial_pose", "trajectory")
# What one robot of a fleet may change: not the floor (its readers and their calibration, zigbee),
# not the name. plant and controller merge into the scenario's; the others replace.
ROBOT_KEYS = ("seed", "initial_pose", "trajectory", "duration_s", "transient_s", "description", "plant",
              "controller")
MERGED_ROBOT_KEYS = ("plant", "controller")
MAX_ROBOTS = 16


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _robots(key: str, value: Any) -> tuple[Mapping[str, Any], ...]:
    """``robots: N`` (N robots, each the scenario at seed + k - 1) or a list of per-robot mappings."""
    if _is_int(value):
        if not 1 <= value <= MAX_ROBOTS:
            raise ScenarioError(key, f"must be 1..{MAX_ROBOTS} robots, got {value}")
        return tuple(MappingProxyType({}) for _ in range(value)) if value > 1 else ()
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_ROBOTS:
        raise ScenarioError(key, f"must be a number of robots or a list of 1..{MAX_ROBOTS} mappings, got {value!r}")
    robots = []
    for i, robot in enumerate(value):
        robot = {} if robot is None else robot
        if not isinstance(robot, Mapping):
            raise ScenarioError(f"{key}[{i}]", f"must be a mapping of the keys robot {i + 1} changes, got {robot!r}")
        _check_keys(f"{key}[{i}].", robot, ROBOT_KEYS)
        robots.append(_freeze(robot))
    return tuple(robots) if len(robots) > 1 else ()


def robot_documents(document: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One scenario document per robot of a fleet scenario (one, without ``robots``, otherwise):
    robot k's is the scenario with seed + k - 1, then its own mapping (plant and controller merged
    into the scenario's sections, other keys replaced)."""
    base = {key: thaw(value) for key, value in document.items() if key != "robots"}
    robots = document.get("robots")
    if robots is None or robots == 1:
        return [base]
    overrides = [{}] * robots if _is_int(robots) else [thaw(r) or {} for r in robots]
    documents = []
    for k, robot in enumerate(overrides, start=1):
        doc = thaw(base)
        doc["seed"] = int(base.get("seed", 0)) + k - 1
        for key, value in robot.items():
            if key in MERGED_ROBOT_KEYS and isinstance(value, Mapping):
                doc[key] = {**(doc.get(key) or {}), **value}
            else:
                doc[key] = value
        documents.append(doc)
    return documents


def _check_keys(prefix: str, given: Mapping[str, Any], known: Sequence[str]) -> None:
    for key in given:
        if key not in known:
            raise ScenarioError(f"{prefix}{key}", f"unknown key (known: {', '.join(known)})")


def _section(cls: type, raw: Any, name: str) -> Any:
    if raw is None:
        return cls()
    if not isinstance(raw, Mapping):
        raise ScenarioError(name, f"must be a mapping, got {raw!r}")
    _check_keys(f"{name}.", raw, list(cls.CHECKS))
    return cls(**{key: cls.CHECKS[key](f"{name}.{key}", value) for key, value in raw.items()})


def _trajectory_spec(raw: Any, initial_pose: tuple[float, float, float]) -> TrajectorySpec:
    if not isinstance(raw, Mapping):
        raise ScenarioError("trajectory", f"must be a mapping with a 'type', got {raw!r}")
    kind = raw.get("type")
    if not isinstance(kind, str) or kind not in TRAJECTORY_TYPES:
        raise ScenarioError("trajectory.type", f"must be one of {', '.join(TRAJECTORY_TYPES)}, got {kind!r}")
    with _keyed("trajectory."):
        trajectory_from_spec(raw, initial_pose)          # validates every value, once
    defaults = {key: default for key, default in trajectory_spec_keys(kind).items()
                if default is not REQUIRED and default is not None}
    params = {key: value for key, value in raw.items() if key != "type"}
    params.update({key: value for key, value in defaults.items() if key not in params})
    return TrajectorySpec(type=kind, params=_freeze(params))


def scenario_from_dict(document: Any, default_name: str = "scenario", source: str | None = None) -> Scenario:
    """Validate a parsed scenario mapping; every error names its dotted key."""
    try:
        return _scenario_from_dict(document, default_name, source)
    except ScenarioError as exc:
        if source is None:
            raise
        raise ScenarioError(exc.key, exc.problem, source) from exc


def _scenario_from_dict(document: Any, default_name: str, source: str | None) -> Scenario:
    if not isinstance(document, Mapping):
        raise ScenarioError("<root>", f"a scenario must be a mapping, got {type(document).__name__}")
    known = [*TOP_LEVEL_CHECKS, "trajectory", *SECTIONS, "robots"]
    _check_keys("", document, known)
    for key in REQUIRED_KEYS:
        if key not in document:
            raise ScenarioError(key, "is required")
    values = {key: TOP_LEVEL_CHECKS[key](key, document[key]) for key in TOP_LEVEL_CHECKS if key in document}
    values.setdefault("name", default_name)
    values.update({name: _section(cls, document.get(name), name) for name, cls in SECTIONS.items()})
    values["trajectory"] = _trajectory_spec(document["trajectory"], values["initial_pose"])
    if values["zigbee"].calibration is not None:
        calibration = _calibration_path(values["zigbee"].calibration, source)
        values["zigbee"] = replace(values["zigbee"], calibration=calibration)
    if "robots" in document:
        values["robots"] = _robots("robots", document["robots"])
        if values["robots"]:
            _check_robots(document, default_name, source)
    scenario = Scenario(**values, source=source)
    if scenario.transient_s >= scenario.duration_s:
        raise ScenarioError("transient_s", f"must be < duration_s = {scenario.duration_s}, got {scenario.transient_s}")
    _check_controller(scenario)
    return scenario


def _check_robots(document: Mapping[str, Any], default_name: str, source: str | None) -> None:
    """Every robot's scenario must be valid on its own; an error names robots[i].key."""
    for i, robot_document in enumerate(robot_documents(document)):
        try:
            _scenario_from_dict(robot_document, default_name, source)
        except ScenarioError as exc:
            raise ScenarioError(f"robots[{i}].{exc.key}", exc.problem) from exc


def _check_controller(scenario: Scenario) -> None:
    try:
        gains = scenario.controller_gains()
    except ParameterError as exc:
        raise ScenarioError("controller.k", f"with controller.rate_hz: {exc}") from exc
    low, high = gains.beta_band
    ratio = scenario.controller.beta_hat_initial_ratio
    if not low <= ratio <= high:
        raise ScenarioError("controller.beta_hat_initial_ratio",
                            f"must lie in the projection band [{low}, {high}], got {ratio}")



def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The resolved scenario as plain YAML-ready data; ``scenario_from_dict`` reads it back equal."""
    def section(spec: Any) -> dict[str, Any]:
        return {f.name: thaw(getattr(spec, f.name)) for f in fields(spec)
                if getattr(spec, f.name) is not None}
    result: dict[str, Any] = {
        "name": scenario.name, "seed": scenario.seed, "duration_s": scenario.duration_s,
        "initial_pose": list(scenario.initial_pose), "transient_s": scenario.transient_s,
    }
    if scenario.description:
        result["description"] = scenario.description
    result["trajectory"] = scenario.trajectory.to_dict()
    result.update({name: section(getattr(scenario, name)) for name in SECTIONS})
    if scenario.robots:
        result["robots"] = [thaw(robot) for robot in scenario.robots]
    return result
