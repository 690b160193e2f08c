"""Every node's parameter files, checked without ROS: every key of every node section of
config/*.yaml is required, typed, finite and in range, and nothing unknown gets through.

Cases are (file, node, key) for each key a node reads from each of the files ``ros2 run`` gives
it (omniguide_core.node_params.NODE_CONFIG_FILES); robot.yaml's keys count for the nodes that use
them and are accepted, not required, by the others.
"""
from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest

from omniguide_core.node_params import (
    KNOWN_TO_EVERY_NODE,
    NODE_CONFIG_FILES,
    NODES,
    ROBOT,
    validate_node_parameters,
    validate_parameters,
)
from omniguide_core.platform.params import THESIS_GAINS_1KHZ, ControllerGains, ParameterError, load_ros_params

CONFIG = Path(__file__).resolve().parents[3] / "config"
FILES = ("robot.yaml", "simulator.yaml", "bridge.yaml", "controller.yaml", "localization.yaml",
         "zigbee_calibration.yaml")
NAN = float("nan")


def section(file: str, node: str) -> dict:
    """The parameters ``file`` gives ``node`` (robot.yaml: its '/**' section)."""
    return load_ros_params(CONFIG / file, node)


def node_files(node: str) -> dict:
    """What a node started with its config files is given: the sections merged in order."""
    given: dict = {}
    for file in NODE_CONFIG_FILES[node]:
        given.update(section(file, node))
    return given


def cases() -> list[tuple[str, str, str]]:
    return [(file, node, key) for node, files in NODE_CONFIG_FILES.items() for file in files
            for key in section(file, node) if key in NODES[node].defaults]


CASES = cases()
CASE_IDS = [f"{file}-{node}-{key}" for file, node, key in CASES]


def given_with(node: str, key: str, value) -> dict:
    given = copy.deepcopy(node_files(node))
    given[key] = value
    return given


def refused(node: str, given: dict) -> str:
    with pytest.raises(ParameterError) as info:
        validate_node_parameters(node, given)
    return str(info.value)


# ------------------------------------------------------------------------------------------
# The shipped files are complete
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("node", list(NODES))
def test_each_node_accepts_its_config_files_and_gets_every_key(node):
    values = validate_node_parameters(node, node_files(node))
    assert list(values) == list(NODES[node].defaults)


def test_every_config_file_and_every_node_section_has_cases():
    covered = {(file, node) for file, node, _ in CASES}
    assert {file for file, _ in covered} == set(FILES)
    assert {node for _, node in covered} == set(NODES)
    assert len(CASES) == 217   # README (Reliability) quotes it: a key added or dropped changes it


@pytest.mark.parametrize("node", ["zigbee_emulator", "localizer"])
def test_a_node_that_does_not_use_the_robot_keys_accepts_them_and_does_not_need_them(node):
    with_robot = node_files(node)
    without = {k: v for k, v in with_robot.items() if k not in ROBOT.defaults}
    assert set(ROBOT.defaults) <= set(with_robot)
    assert validate_node_parameters(node, with_robot) == validate_node_parameters(node, without)
    assert not set(ROBOT.defaults) & set(validate_node_parameters(node, without))


@pytest.mark.parametrize("name", ["use_sim_time", "start_type_description_service", "qos_overrides./clock.publisher.depth"])
def test_standard_ros_parameters_are_accepted(name):
    given = given_with("controller", name, True)
    assert name not in validate_node_parameters("controller", given)


# ------------------------------------------------------------------------------------------
# Refusals, one per (file, node, key)
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("file, node, key", CASES, ids=CASE_IDS)
def test_a_key_left_out_is_refused_naming_it_and_its_file(file, node, key):
    given = node_files(node)
    del given[key]
    message = refused(node, given)
    assert f"parameter '{key}' missing from the parameter files (see config/{file})" == message


def wrong_types(default) -> list:
    if isinstance(default, bool):
        return ["yes", 1]
    if isinstance(default, int):
        return ["wrong", 1.5, True]
    if isinstance(default, float):
        return ["wrong", True, [default]]
    if isinstance(default, str):
        return [1.5, True, [default]]
    element = default[0]
    return ["wrong", 1.0, [], [True] * len(default), ["a"] * len(default)] if isinstance(element, float) \
        else ["wrong", []]


@pytest.mark.parametrize("file, node, key", CASES, ids=CASE_IDS)
def test_a_value_of_another_type_is_refused_naming_the_key(file, node, key):
    for value in wrong_types(NODES[node].defaults[key]):
        assert f"parameter '{key}'" in refused(node, given_with(node, key, value)), value


@pytest.mark.parametrize("file, node, key", [c for c in CASES if isinstance(NODES[c[1]].defaults[c[2]], float)
                                             or isinstance(NODES[c[1]].defaults[c[2]], list)
                                             and isinstance(NODES[c[1]].defaults[c[2]][0], float)],
                         ids=lambda c: str(c))
def test_nan_and_inf_are_refused_naming_the_key(file, node, key):
    given = node_files(node)[key]
    for bad in (NAN, math.inf, -math.inf):
        value = [bad, *given[1:]] if isinstance(given, list) else bad
        message = refused(node, given_with(node, key, value))
        assert f"parameter '{key}'" in message and "must be finite" in message


def ranged(kind: str) -> list[tuple[str, str, str]]:
    return [c for c in CASES if c[2] in getattr(NODES[c[1]], kind)]


def below(value, amount):
    """``value`` with its first number (a list's first element) set to ``amount``, of its type."""
    if isinstance(value, list):
        return [type(value[0])(amount), *value[1:]]
    return type(value)(amount)


@pytest.mark.parametrize("file, node, key", ranged("positive"), ids=lambda c: str(c))
def test_zero_and_negative_are_refused_where_the_node_needs_a_positive_value(file, node, key):
    value = node_files(node)[key]
    for amount in (0, -1):
        assert f"parameter '{key}' must be > 0" in refused(node, given_with(node, key, below(value, amount)))


# The checks the nodes made themselves before the schema held the ranges: they must not get lost.
NODE_CHECKED_POSITIVE = {
    "simulator": ["physics_rate_hz", "control_rate_hz", "real_time_factor", "lockstep_timeout_s"],
    "bridge": ["control_rate_hz", "velocity_window", "watchdog_timeout_ms"],
    "controller": ["rate_hz", "goal_speed_mps", "goal_accel_mps2", "feedback_timeout_s"],
    "zigbee_emulator": ["rate_hz"],
    "localizer": ["window_size", "window_max_span_s", "init_samples", "init_move_distance_m",
                  "init_collect_timeout_s", "goal_speed_mps", "goal_accel_mps2", "init_max_attempts",
                  "reader_position_tolerance_m"],
    "ekf": ["zigbee_timeout_s", "gate_sigma", "history_s", "reader_position_tolerance_m", "wheel_radius", "mass"],
}


@pytest.mark.parametrize("node, key", [(n, k) for n, keys in NODE_CHECKED_POSITIVE.items() for k in keys])
def test_the_ranges_the_nodes_checked_are_still_checked(node, key):
    assert key in NODES[node].positive
    value = node_files(node)[key]
    assert f"parameter '{key}' must be > 0" in refused(node, given_with(node, key, below(value, 0)))


@pytest.mark.parametrize("file, node, key", ranged("non_negative"), ids=lambda c: str(c))
def test_negative_is_refused_where_the_node_needs_a_non_negative_value(file, node, key):
    value = node_files(node)[key]
    assert f"parameter '{key}' must be >= 0" in refused(node, given_with(node, key, below(value, -1)))
    validate_node_parameters(node, given_with(node, key, below(value, 0)))


def misspelled(key: str) -> str:
    return key + key[-1]


@pytest.mark.parametrize("file, node, key", CASES, ids=CASE_IDS)
def test_a_misspelled_key_is_refused_with_the_key_it_resembles(file, node, key):
    given = node_files(node)
    given[misspelled(key)] = given.pop(key)
    assert refused(node, given) == f"unknown parameter '{misspelled(key)}' (did you mean '{key}'?)"


@pytest.mark.parametrize("node", list(NODES))
def test_an_unknown_key_is_refused_even_when_nothing_is_missing(node):
    message = refused(node, given_with(node, "qwertyuiop", 1.0))
    assert message.startswith("unknown parameter 'qwertyuiop' (known: ")


@pytest.mark.parametrize("file, node, key", ranged("choices"), ids=lambda c: str(c))
def test_a_value_outside_the_choices_is_refused_naming_them(file, node, key):
    choices = NODES[node].choices[key]
    assert refused(node, given_with(node, key, "bogus")) == \
        f"parameter '{key}' must be one of {', '.join(choices)}, got 'bogus'"


@pytest.mark.parametrize("file, node, key", ranged("lengths"), ids=lambda c: str(c))
def test_a_list_of_the_wrong_length_is_refused(file, node, key):
    value = node_files(node)[key]
    message = refused(node, given_with(node, key, value + value[:1]))
    assert message.startswith(f"parameter '{key}' must have {NODES[node].lengths[key]} values")


# ------------------------------------------------------------------------------------------
# The rules themselves, on plain dicts
# ------------------------------------------------------------------------------------------

def test_an_int_is_taken_for_a_float_and_lists_come_back_as_lists():
    values = validate_parameters({"rate": 1.0, "k": [1.0, 2.0], "n": 3}, {"rate": 100, "k": (1, 2.5), "n": 4})
    assert values == {"rate": 100.0, "k": [1.0, 2.5], "n": 4}
    assert isinstance(values["rate"], float) and all(isinstance(v, float) for v in values["k"])


def test_keys_known_from_other_schemas_are_accepted_and_not_returned():
    assert validate_parameters({"a": 1}, {"a": 2, "wheel_radius": 0.05}, KNOWN_TO_EVERY_NODE) == {"a": 2}
    with pytest.raises(ParameterError, match="unknown parameter 'wheel_radius'"):
        validate_parameters({"a": 1}, {"a": 2, "wheel_radius": 0.05})


def test_several_missing_keys_are_named_together_by_file():
    given = {k: v for k, v in node_files("controller").items() if k not in ("mass", "gamma", "rate_hz")}
    assert refused("controller", given) == (
        "parameter 'mass' missing from the parameter files (see config/robot.yaml); "
        "parameters 'rate_hz', 'gamma' missing from the parameter files (see config/controller.yaml)")


def test_the_thesis_gains_at_the_graph_rate_are_still_refused_as_unstable():
    """K T >= 1 is the controller's (ControllerGains); the schema passes the values on to it."""
    values = validate_node_parameters("controller", given_with("controller", "k", list(THESIS_GAINS_1KHZ["k"])))
    assert values["rate_hz"] == 100.0
    with pytest.raises(ParameterError, match=r"'k'/'rate_hz' are unstable together.*= 2\.79 >= 1"):
        ControllerGains(kp=tuple(values["kp"]), k=tuple(values["k"]), gamma=values["gamma"], rate_hz=values["rate_hz"])
    at_1khz = validate_node_parameters("controller", {**given_with("controller", "k", list(THESIS_GAINS_1KHZ["k"])),
                                                      "rate_hz": 1000})
    assert max(ControllerGains(k=tuple(at_1khz["k"]), rate_hz=at_1khz["rate_hz"]).k) / 1000.0 < 1.0


# ------------------------------------------------------------------------------------------
# The realism parameters (issue 14): what a range cannot say, the core's own checks say
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("node, key, value, says", [
    ("simulator", "friction_patches", [0.0, 0.0, 1.0, 1.0], "a multiple of 5 numbers"),
    ("simulator", "friction_patches", [1.0, 0.0, 0.0, 1.0, 0.5], "x_min < x_max"),
    ("simulator", "friction_patches", [0.0, 0.0, 1.0, 1.0, 0.5, 0.0, 0.0, 1.0, 1.0, -0.2], "mu"),
    ("simulator", "wheel_radius_error", [-1.0, 0.0, 0.0, 0.0], "relative errors > -1"),
    ("simulator", "motor_gain_error", [0.0, 0.0, 0.0, -1.5], "relative errors > -1"),
    ("simulator", "motor_viscous_error", [0.0, -1.0, 0.0, 0.0], "relative errors > -1"),
    ("simulator", "wheel_mount_angle_error", [0.0, 0.0, 0.0], "must have 4 values"),
    ("simulator", "motor_coulomb_nm", [0.0, -0.01, 0.0, 0.0], "must be >= 0"),
    ("simulator", "com_height_m", -0.4, "must be >= 0"),
    ("simulator", "driver_dead_zone_v", -0.2, "must be >= 0"),
    ("bridge", "encoder_max_rate_hz", -1.0, "must be >= 0"),
    ("bridge", "encoder_noise_counts", -0.3, "must be >= 0"),
    ("zigbee_emulator", "shadowing_correlation_m", -3.0, "must be >= 0"),
    ("zigbee_emulator", "fast_fading_db", -2.0, "must be >= 0"),
])
def test_a_bad_realism_value_is_refused_naming_the_key_and_the_problem(node, key, value, says):
    message = refused(node, given_with(node, key, value))
    assert message.startswith(f"parameter '{key}'") and says in message, message


def test_realistic_values_pass_and_the_ideal_defaults_are_the_shipped_ones():
    from omniguide_core.platform.imperfections import imperfection_parameters
    from omniguide_core.sopc.encoder_errors import EncoderImperfections, encoder_parameters
    simulator = validate_node_parameters("simulator", node_files("simulator"))
    assert {k: simulator[k] for k in imperfection_parameters(None)} == imperfection_parameters(None)
    bridge = validate_node_parameters("bridge", node_files("bridge"))
    assert {k: bridge[k] for k in ("encoder_noise_counts", "encoder_max_rate_hz")} == \
        encoder_parameters(EncoderImperfections())
    validate_node_parameters("simulator", {**node_files("simulator"), "wheel_radius_error": [-0.003, 0.002, 0.0, 0.01],
                                           "friction_patches": [0.0, 0.0, 1.0, 2.0, 0.3, 2.0, 2.0, 3.0, 3.0, 0.5],
                                           "com_height_m": 0.4})
    validate_node_parameters("zigbee_emulator", {**node_files("zigbee_emulator"), "reader_bias_db": [1.0, -2.0, 0.5]})
