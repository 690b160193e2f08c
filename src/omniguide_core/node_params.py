"""Every node's parameters (name, default, range) and their validation, without ROS.

A node declares exactly the parameters of its schema (``omniguide_ros.params.declare_and_read``)
and refuses to start, naming the key, when its parameter files leave one out, misspell one, give
one of another type, a NaN or a value out of range: a default silently standing in for a
forgotten key would run the robot on a value nobody chose. The default only fixes the type.
Being ROS-free, the same check runs on the files themselves (tests, the orchestrator).

The robot's parameters (``config/robot.yaml``, the ``/**`` section) reach every node, so a node
that does not use them accepts them; standard rclpy parameters are accepted everywhere too.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Callable, Mapping

from omniguide_core.localization.ekf_config import PoseFilterConfig
from omniguide_core.localization.radio import SENSITIVITY_DBM
from omniguide_core.localization.tag_radios import check_tag_seeds, check_tags
from omniguide_core.platform.imperfections import (
    PER_WHEEL_PARAMETERS,
    RELATIVE_ERROR_PARAMETERS,
    WHEEL_COUNT,
    check_relative_errors,
    friction_patches_from_flat,
    imperfection_parameters,
)
from omniguide_core.platform.params import (
    FRAME_KEYS,
    ROBOT_NON_NEGATIVE,
    ROBOT_POSITIVE,
    ROBOT_POSITIVE_INT,
    ControllerGains,
    ParameterError,
    RobotParams,
)
from omniguide_core.scenario.schema import THESIS_READERS
from omniguide_core.sopc.encoder_errors import EncoderImperfections, encoder_parameters

STANDARD_ROS_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})
STANDARD_ROS_PREFIXES = ("qos_overrides.",)
_EMPTY: Mapping[str, Any] = MappingProxyType({})


@dataclass(frozen=True)
class Schema:
    """Parameters: name -> default (the default's type is the parameter's), the config/ file that
    gives each, and their ranges. ``a | b`` is both sets of parameters."""

    defaults: Mapping[str, Any]
    files: Mapping[str, str]
    positive: frozenset[str] = frozenset()
    non_negative: frozenset[str] = frozenset()
    choices: Mapping[str, tuple[str, ...]] = field(default_factory=lambda: _EMPTY)
    lengths: Mapping[str, int] = field(default_factory=lambda: _EMPTY)
    # name -> the core's own check of a value (raises ValueError saying what is wrong): what a
    # range cannot say, e.g. a flat list of patches
    checks: Mapping[str, Callable[[Any], None]] = field(default_factory=lambda: _EMPTY)

    def __or__(self, other: "Schema") -> "Schema":
        return Schema({**self.defaults, **other.defaults}, {**self.files, **other.files},
                      self.positive | other.positive, self.non_negative | other.non_negative,
                      {**self.choices, **other.choices}, {**self.lengths, **other.lengths},
                      {**self.checks, **other.checks})

    def validate(self, given: Mapping[str, Any], known: frozenset[str] = frozenset()) -> dict[str, Any]:
        """The values of every parameter, from ``given``; ParameterError naming the first bad key."""
        values = validate_parameters(self.defaults, given, known, self.files)
        check_ranges(self, values)
        return values


def schema(file: str, defaults: Mapping[str, Any], positive=(), non_negative=(), choices=None,
           lengths=None, checks=None) -> Schema:
    """The parameters one config/ ``file`` gives."""
    unknown = (set(positive) | set(non_negative) | set(choices or ()) | set(lengths or ())
               | set(checks or ())) - set(defaults)
    assert not unknown, f"ranges for parameters without a default: {sorted(unknown)}"
    return Schema(MappingProxyType(dict(defaults)), MappingProxyType({name: file for name in defaults}),
                  frozenset(positive), frozenset(non_negative), MappingProxyType(dict(choices or {})),
                  MappingProxyType(dict(lengths or {})), MappingProxyType(dict(checks or {})))


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------

def validate_parameters(defaults: Mapping[str, Any], given: Mapping[str, Any], known: frozenset[str] = frozenset(),
                        files: Mapping[str, str] = _EMPTY) -> dict[str, Any]:
    """``given`` checked against ``defaults`` (name -> default): every name present, of the
    default's type (an int is taken for a float), floats finite, no name that is neither in
    ``defaults`` nor in ``known`` nor a standard ROS parameter. Returns name -> value (ints made
    floats where the default is one, lists as lists); ParameterError names the key at fault."""
    for name in given:
        if name not in defaults and name not in known and not _standard(name):
            close = difflib.get_close_matches(name, list(defaults), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (known: {', '.join(defaults)})"
            raise ParameterError(f"unknown parameter '{name}'{hint}")
    missing = [name for name in defaults if name not in given]
    if missing:
        raise ParameterError(_missing_message(missing, files))
    return {name: _typed(name, default, given[name]) for name, default in defaults.items()}


def check_ranges(schema: Schema, values: Mapping[str, Any]) -> None:
    for name, options in schema.choices.items():
        if values[name] not in options:
            raise ParameterError(f"parameter '{name}' must be one of {', '.join(options)}, got '{values[name]}'")
    for name, length in schema.lengths.items():
        if len(values[name]) != length:
            raise ParameterError(f"parameter '{name}' must have {length} values, got {values[name]}")
    for name in schema.positive:
        if not all(v > 0 for v in _numbers(values[name])):
            raise ParameterError(f"parameter '{name}' must be > 0, got {values[name]}")
    for name in schema.non_negative:
        if not all(v >= 0 for v in _numbers(values[name])):
            raise ParameterError(f"parameter '{name}' must be >= 0, got {values[name]}")
    for name, check in schema.checks.items():
        try:
            check(values[name])
        except ValueError as exc:
            raise ParameterError(f"parameter '{name}': {exc}") from exc


def _standard(name: str) -> bool:
    return name in STANDARD_ROS_PARAMETERS or name.startswith(STANDARD_ROS_PREFIXES)


def _missing_message(missing: list[str], files: Mapping[str, str]) -> str:
    by_file: dict[str, list[str]] = {}
    for name in missing:
        by_file.setdefault(files.get(name, ""), []).append(name)
    parts = []
    for file, names in by_file.items():
        quoted = ", ".join(f"'{n}'" for n in names)
        where = f" (see config/{file})" if file else ""
        parts.append(f"parameter{'s' if len(names) > 1 else ''} {quoted} missing from the parameter files{where}")
    return "; ".join(parts)


def _numbers(value: Any) -> list:
    return list(value) if isinstance(value, list) else [value]


_TYPE_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _typed(name: str, default: Any, value: Any) -> Any:
    if not isinstance(default, (list, tuple)):
        return _scalar(name, type(default), value, f"parameter '{name}'")
    element = type(default[0])
    if isinstance(value, (str, bytes)) or not _is_sequence(value) or len(value) == 0:
        raise ParameterError(f"parameter '{name}' must be a non-empty list of {_plural(element)}, "
                             f"got {type(value).__name__} {value!r}")
    return [_scalar(name, element, v, f"parameter '{name}' [{i}]") for i, v in enumerate(value)]


def _scalar(name: str, kind: type, value: Any, what: str) -> Any:
    if kind is float and _is_int(value):
        value = float(value)
    ok = isinstance(value, bool) if kind is bool else (isinstance(value, kind) and not isinstance(value, bool))
    if not ok:
        raise ParameterError(f"{what} must be {_TYPE_NAMES[kind]}, got {type(value).__name__} {value!r}")
    if kind is float and not math.isfinite(value):
        raise ParameterError(f"{what} must be finite, got {value}")
    return value


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_sequence(value: Any) -> bool:
    # rclpy hands array parameters over as array.array, a params file's as lists
    return hasattr(value, "__len__") and hasattr(value, "__getitem__")


def _plural(kind: type) -> str:
    return {bool: "true/false values", int: "integers", float: "numbers", str: "strings"}[kind]


# --------------------------------------------------------------------------------------------
# The schemas: config/robot.yaml, then one per node
# --------------------------------------------------------------------------------------------

ROBOT = schema("robot.yaml", dataclasses.asdict(RobotParams()),
               positive=ROBOT_POSITIVE + ROBOT_POSITIVE_INT, non_negative=ROBOT_NON_NEGATIVE)
# tf frame names: "robot_1/" makes robot_1/base_link, robot_1/odom (a fleet's robot; "map" is the
# floor's, shared). In robot.yaml's '/**' section with the platform, so every node knows it.
FRAME_NAMES = schema("robot.yaml", {key: "" for key in FRAME_KEYS})
KNOWN_TO_EVERY_NODE = frozenset(ROBOT.defaults) | frozenset(FRAME_NAMES.defaults)

_IDEAL_PLATFORM = imperfection_parameters(None)

SIMULATOR = ROBOT | FRAME_NAMES | schema("simulator.yaml", {
    "initial_pose": [0.0, 0.0, 0.0],
    "floor_mu": 0.8,
    "brake_torque_nm": 0.5,   # each wheel's fail-safe brake, applied by the bridge on a watchdog trip
    "physics_rate_hz": 1000.0,
    "control_rate_hz": 100.0,
    "mode": "lockstep",
    "real_time_factor": 1.0,
    "duration_s": 0.0,
    "lockstep_resend_s": 1.0,
    "lockstep_timeout_s": 2.0,
    "command_timeout_s": 0.5,  # realtime: no motor voltage this long -> 0 V and the brakes (a dead bridge)
    "autostart": True,        # False: wait for a std_srvs/Trigger call on ~/start (the orchestrator's start gate)
    "start_delay_s": 0.5,
    "gui": False,
    "slip_bursts": [0.0],     # flat [t_start, t_end, mu, ...] triples; [0.0] = none
    "recorder_max_lag_s": 0.0,  # lockstep: hold a period while the recorder is further behind; 0 = no recorder
    # The platform's imperfections (omniguide_core.platform.imperfections), ideal by default
    **_IDEAL_PLATFORM,
}, positive=("physics_rate_hz", "control_rate_hz", "real_time_factor", "lockstep_resend_s", "lockstep_timeout_s",
             "command_timeout_s"),
   non_negative=("floor_mu", "brake_torque_nm", "duration_s", "start_delay_s", "recorder_max_lag_s",
                 "motor_coulomb_nm", "rolling_resistance", "roller_friction", "com_height_m", "driver_dead_zone_v"),
   choices={"mode": ("lockstep", "realtime")},
   lengths={"initial_pose": 3, **{name: WHEEL_COUNT for name in PER_WHEEL_PARAMETERS}},
   checks={"friction_patches": friction_patches_from_flat,
           **{name: check_relative_errors for name in RELATIVE_ERROR_PARAMETERS}})

BRIDGE = ROBOT | FRAME_NAMES | schema("bridge.yaml", {
    "control_rate_hz": 100.0,
    "initial_pose": [0.0, 0.0, 0.0],
    "dead_reckoning": "rk2",
    "velocity_window": 2,
    "watchdog_timeout_ms": 100,
    "position_variance_per_metre": 1e-4,
    "heading_variance_per_metre": 1e-4,
    "heading_variance_per_radian": 1e-3,
    "tcp_enabled": True,
    "tcp_host": "127.0.0.1",   # the register socket's bind address: another host reaches it only when asked
    "tcp_port": 0,
    "tcp_allow": ["127.0.0.1"],   # the clients it serves (addresses or networks); others refused, counted
    "sim_timeout_s": 2.0,
    "time_jump_back_s": 1.0,
    # omniguide_core.platform.wheel_slip.WheelSlipDetector: FAULT_FLAGS.WHEEL_SLIP
    "slip_window_s": 0.05,
    "slip_accel_margin": 20.0,
    "slip_residual": 0.25,
    "slip_confirm_s": 0.03,
    "slip_residual_confirm_s": 0.3,
    # omniguide_core.sopc.encoder_errors: edge jitter [counts, std] and the count rate beyond
    # which counts are lost (0 = none lost); ideal by default. seed: the jitter's (the run's).
    **encoder_parameters(EncoderImperfections()),
    "seed": 0,
}, positive=("control_rate_hz", "velocity_window", "watchdog_timeout_ms", "sim_timeout_s", "time_jump_back_s",
             "slip_window_s", "slip_accel_margin", "slip_residual", "slip_confirm_s", "slip_residual_confirm_s"),
   non_negative=("position_variance_per_metre", "heading_variance_per_metre", "heading_variance_per_radian",
                 "tcp_port", "encoder_noise_counts", "encoder_max_rate_hz", "seed"),
   choices={"dead_reckoning": ("rk2", "rk4")}, lengths={"initial_pose": 3})

_GAINS = ControllerGains()
CONTROLLER_TYPES = ("adaptive", "backstepping", "kinematic")
FEEDBACKS = ("odom", "fused", "truth")
CONTROLLER = ROBOT | FRAME_NAMES | schema("controller.yaml", {
    "controller_type": "adaptive",
    "feedback": "fused",
    "rate_hz": _GAINS.rate_hz,
    "kp": list(_GAINS.kp),
    "k": list(_GAINS.k),
    "gamma": _GAINS.gamma,
    "beta_band": list(_GAINS.beta_band),
    "adaptation_deadzone": 0.003,
    "beta_hat_initial_ratio": 1.0,
    "saturation": True,
    "scenario_file": "",
    "goal_speed_mps": 0.2,
    "goal_accel_mps2": 0.1,
    "cmd_vel_timeout_s": 0.5,         # /cmd_vel older than this (sim time): the reference stops
    "feedback_timeout_s": 0.5,
    "time_jump_back_s": 1.0,
    "path_points": 400,
    "wait_for_initial_pose": True,    # with fused feedback; false on odom/truth (the controller node's docstring)
    "initial_pose_match_m": 0.05,     # warn if the feedback is further than this from the initial pose
}, positive=("rate_hz", "kp", "k", "beta_band", "beta_hat_initial_ratio", "goal_speed_mps", "goal_accel_mps2",
             "cmd_vel_timeout_s", "feedback_timeout_s", "time_jump_back_s", "path_points"),
   non_negative=("gamma", "adaptation_deadzone", "initial_pose_match_m"),
   choices={"controller_type": CONTROLLER_TYPES, "feedback": FEEDBACKS},
   lengths={"kp": 3, "k": 3, "beta_band": 2})

_THESIS_READERS_FLAT = [float(v) for reader in THESIS_READERS for v in reader]
_ENABLED = schema("localization.yaml", {"enabled": True})   # false: the node idles
# The reader layout, the same in the localizer and the EKF.
_LAYOUT = schema("localization.yaml", {
    "readers": _THESIS_READERS_FLAT,       # [x, y, z] per reader [m], flat; reader id = index
    "tag_height": 1.0,                     # the tag on the robot [m]
    "reader_position_tolerance_m": 0.05,   # a reading's point must be this close to its reader
    "rssi_sigma_db": 0.0,                  # per-reading RSSI std; 0 = each reader's calibration residual
    "shadowing_static_db": 0.0,            # the site's static shadowing std (a survey's); 0 = readings independent
    "shadowing_correlation_m": 0.0,        # its correlation distance; 0 = none modelled
}, positive=("reader_position_tolerance_m",), non_negative=("rssi_sigma_db", "shadowing_static_db",
                                                            "shadowing_correlation_m")) | schema("zigbee_calibration.yaml", {
    "calibrated_readers": [0.0],           # [x, y, z, A, n, residual_db] per reader (./omniguide calibrate)
})

ZIGBEE_EMULATOR = _ENABLED | schema("localization.yaml", {
    "readers": _THESIS_READERS_FLAT,  # [x, y, z] per reader [m], flat; reader id = index
    # [x, y, z, true A, true n] per installed reader (config/localization.yaml lists the site)
    "site_readers": [0.47, 5.44, 0.75, -48.0, 2.2, 4.00, 6.80, 0.74, -50.0, 2.5, 4.73, 3.13, 0.74, -52.0, 2.8],
    "default_true_A": -50.0,         # true A [dBm] of a reader not in site_readers
    "default_true_n": 2.5,           # true n of a reader not in site_readers
    "tag_height": 1.0,               # [m]
    "shadowing_db": 4.0,             # log-normal shadowing std of one reading [dB]
    "sensitivity_dbm": SENSITIVITY_DBM,
    "dropout_prob": 0.05,            # a reading lost
    "outlier_prob": 0.02,            # a multipath excursion of +-outlier_db
    "outlier_db": 20.0,
    "rate_hz": 5.0,                  # readings per second per reader
    "reader_rates_hz": [0.0],        # per-reader rates; [0.0] = every reader at rate_hz
    "stagger": True,                 # spread the readers' phases over one period
    "outages": [0.0],                # [reader (-1 = all), t_start, t_end, ...] in sim time; [0.0] = none
    "seed": 0,
    # The radio floor (omniguide_core.localization.radio_environment.radio_channel_of), ideal by default:
    "shadowing_correlation_m": 0.0,  # > 0: shadowing_db is a fixed field over the floor per reader (seeded)
    "fast_fading_db": 0.0,           # per reading, on top
    "reader_bias_db": [0.0],         # per reader (or one for all) [dB]
    # The tags this reader network hears (omniguide_core.localization.tag_radios): "" = the robot of
    # the emulator's own namespace, else a robot's namespace (robot_1: /robot_1/sim/ground_truth);
    # tag k's readings carry tag_id k. The environment above is the site's, shared by every tag.
    "tags": [""],
    "tag_seeds": [-1],               # each tag's per-reading seed, one per tag; -1 = seed + the tag's index
}, positive=("rate_hz", "default_true_n"),
   non_negative=("shadowing_db", "dropout_prob", "outlier_prob", "seed", "shadowing_correlation_m", "fast_fading_db"),
   checks={"tags": check_tags, "tag_seeds": check_tag_seeds})

LOCALIZER = _ENABLED | FRAME_NAMES | _LAYOUT | schema("localization.yaml", {
    "window_size": 5,               # readings per reader averaged into one fix (2.9)
    "window_max_span_s": 2.0,       # a window closes after this long even if a reader stayed silent
    "auto_initialize": True,        # run 2.3.3.5 at start
    "init_samples": 25,             # n of Step 1, per reader, at each end of the move
    "init_move_distance_m": 1.5,    # Delta d of Step 5
    "init_move_direction_rad": 0.0,  # body-frame direction of the move (0 = forward)
    "init_goal_lead_s": 0.3,        # the move starts this long (sim time) after the start fix
    "init_settle_s": 1.0,           # wait after the move's nominal end before the end window
    "init_collect_timeout_s": 8.0,  # a window with a silent reader closes after this long
    "init_refine": True,            # refine the thesis's result with every reading and the odometry
    "init_publish_lead_s": 2.0,     # /localization/initial_pose is stamped this long after the last reading
    "init_max_attempts": 3,         # after a failed attempt, start over at most this many times in all
    "goal_speed_mps": 0.2,          # the controller's goal_speed_mps / goal_accel_mps2: the move's duration
    "goal_accel_mps2": 0.1,
    "odom_topic": "odom",           # relative: the robot's namespace's
    "tag_id": 0,                    # the robot's tag: /zigbee/rssi messages of another tag are ignored (counted)
}, positive=("window_size", "window_max_span_s", "init_samples", "init_move_distance_m", "init_collect_timeout_s",
             "goal_speed_mps", "goal_accel_mps2", "init_max_attempts"),
   non_negative=("init_goal_lead_s", "init_settle_s", "init_publish_lead_s", "tag_id"))

_FILTER = PoseFilterConfig()
EKF = _ENABLED | ROBOT | FRAME_NAMES | _LAYOUT | schema("localization.yaml", {
    "mode": "tight",                      # loose (/zigbee/pose fixes) | tight (/zigbee/rssi readings)
    "gate_sigma": _FILTER.gate_sigma,
    "zigbee_timeout_s": _FILTER.zigbee_timeout,
    "wheel_noise_floor": _FILTER.wheel_noise_floor,    # a [rad/s] of the wheel-speed error a + b |omega|
    "wheel_noise_slope": _FILTER.wheel_noise_slope,    # b [-]
    "process_noise_floor": list(_FILTER.process_noise_floor),
    "max_position_std": _FILTER.max_position_std,
    "max_heading_std": _FILTER.max_heading_std,
    "initial_pose_guess": [0.0, 0.0, 0.0],           # the prior before initialization (NOT the true start)
    "initial_std_guess": [10.0, 10.0, math.pi],      # its std [m, m, rad]
    "require_initial_pose": True,                    # false: fuse from the guess on (tests, a known start)
    "initial_position_std_min_m": 0.0,               # floors on an initial pose's std
    "initial_heading_std_min_rad": 0.0,
    "fix_delay_s": 1.0,                              # fuse a fix this long after its stamp (its window)
    "rssi_delay_s": 0.1,                             # fuse a reading this long after its stamp
    "history_s": 3.0,                                # periods kept to fuse measurements at their stamps
    "output_smoothing_s": 1.0,                       # corrections reach /odometry/filtered over this (0 = at once)
    # while the core's WheelSlipDetector (on /wheel_states and /wheel_cmd) says a wheel slips
    "control_rate_hz": 100.0,                        # /wheel_states per second (the orchestrator's, per run)
    "slip_withheld_std": _FILTER.slip_withheld_std,
    "slip_window_s": 0.05,
    "slip_accel_margin": 20.0,
    "slip_residual": 0.25,
    "slip_confirm_s": 0.03,
    "slip_residual_confirm_s": 0.3,
    "wheel_cmd_timeout_s": 0.1,      # the bridge's watchdog_timeout_ms: an older /wheel_cmd means 0 V (per run)
    "tag_id": 0,                     # the robot's tag: /zigbee/rssi messages of another tag are ignored (counted)
}, positive=("zigbee_timeout_s", "gate_sigma", "history_s", "max_position_std", "max_heading_std",
             "initial_std_guess", "control_rate_hz", "slip_window_s", "slip_accel_margin", "slip_residual", "slip_confirm_s",
             "slip_residual_confirm_s", "wheel_cmd_timeout_s"),
   non_negative=("wheel_noise_floor", "wheel_noise_slope", "process_noise_floor", "initial_position_std_min_m",
                 "initial_heading_std_min_rad", "fix_delay_s", "rssi_delay_s", "output_smoothing_s",
                 "slip_withheld_std", "tag_id"),
   choices={"mode": ("loose", "tight")},
   lengths={"initial_pose_guess": 3, "initial_std_guess": 3, "process_noise_floor": 3})

NODES: Mapping[str, Schema] = MappingProxyType({
    "simulator": SIMULATOR, "bridge": BRIDGE, "controller": CONTROLLER,
    "zigbee_emulator": ZIGBEE_EMULATOR, "localizer": LOCALIZER, "ekf": EKF,
})
# What `ros2 run <pkg> <node> --ros-args --params-file config/<file> ...` gets, in order.
NODE_CONFIG_FILES: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "simulator": ("robot.yaml", "simulator.yaml"),
    "bridge": ("robot.yaml", "bridge.yaml"),
    "controller": ("robot.yaml", "controller.yaml"),
    "zigbee_emulator": ("robot.yaml", "localization.yaml"),
    "localizer": ("robot.yaml", "localization.yaml", "zigbee_calibration.yaml"),
    "ekf": ("robot.yaml", "localization.yaml", "zigbee_calibration.yaml"),
})


def validate_node_parameters(node: str, given: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters of ``node`` (a key of NODES) from what its parameter files gave."""
    return NODES[node].validate(given, KNOWN_TO_EVERY_NODE)
