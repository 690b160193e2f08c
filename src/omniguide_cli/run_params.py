"""The parameters of a graph run: config/*.yaml + the scenario -> the ros__parameters of every node,
checked against the nodes' schemas (omniguide_core.node_params), adjusted for the run (lockstep
watchdog, pacing by the recorder) and written as one ``--params-file``
(:func:`write_params_file`). The orchestrator (:mod:`omniguide_cli.orchestrate`) starts the nodes
on it."""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import yaml

from omniguide_core.node_params import validate_node_parameters
from omniguide_core.platform.params import FRAME_KEYS, ParameterError, RobotParams, load_robot_params, load_ros_params
from omniguide_core.scenario.realism import bridge_parameters, simulator_parameters, zigbee_emulator_parameters
from omniguide_core.scenario.schema import Scenario

from .paths import config_dir

LOCKSTEP_WATCHDOG_TIMEOUT_MS = 500
# How far (simulated time) the lockstep loop may run ahead of what the recorder has written: well
# inside every publisher's 1000-sample history, and > the recorder's 20 ms progress timer at the
# fastest real-time factor.
RECORDER_MAX_LAG_S = 0.5


def _robot_dict(params: RobotParams) -> dict[str, Any]:
    """What robot.yaml's '/**' section gives every node: the platform and the frame names."""
    frames = {key: value for key, value in load_ros_params(config_dir() / "robot.yaml", "omniguide_robot").items()
              if key in FRAME_KEYS}
    return {**dataclasses.asdict(params), **frames}


def calibrate_by_site_survey(node_params: dict[str, dict[str, Any]], emulator_params: dict[str, Any]):
    """The localizer and the EKF of ``node_params`` calibrated by a survey of the floor the zigbee
    emulator of ``emulator_params`` builds (calibration.site_survey), and what it found printed.
    Returns (the calibration rows, the shadowing model) it gave them."""
    from omniguide_core.localization.calibration import survey_note
    from omniguide_core.localization.run_params import calibrate_by_site_survey as calibrate
    surveys, rows, model = calibrate(node_params, emulator_params)
    note, warning = survey_note(surveys)
    print(f"[omniguide] zigbee: {note}", file=sys.stderr, flush=True)
    if warning:
        print(f"[omniguide] WARNING: {warning}", file=sys.stderr, flush=True)
    return rows, model


def build_run_params(scenario: Scenario, scenario_file: Path, mode: str,
                     survey_site: bool = True) -> dict[str, dict[str, Any]]:
    """ros__parameters for every node of the graph, from config/ and the scenario (its realism
    keys too: the drawn robot, encoders and radio floor, as ``simulate_on_plant`` draws them)."""
    cfg = config_dir()
    nominal = load_robot_params(cfg / "robot.yaml")
    true_plant = scenario.robot_params_true(nominal)
    gains = scenario.controller_gains()
    ctrl = scenario.controller
    rate = gains.rate_hz
    node_params = {
        "simulator": {
            **load_ros_params(cfg / "simulator.yaml", "simulator"),
            **_robot_dict(true_plant),
            "initial_pose": [float(v) for v in scenario.initial_pose],
            "control_rate_hz": float(rate),
            "duration_s": float(scenario.duration_s),
            "mode": mode,
            "autostart": False,
            **simulator_parameters(scenario),
        },
        "bridge": {
            **load_ros_params(cfg / "bridge.yaml", "bridge"),
            **_robot_dict(nominal),
            "initial_pose": [float(v) for v in scenario.initial_pose],
            "control_rate_hz": float(rate),
            **bridge_parameters(scenario),
        },
        "controller": {
            **load_ros_params(cfg / "controller.yaml", "controller"),
            **_robot_dict(nominal),
            "controller_type": ctrl.type,
            "feedback": ctrl.feedback,
            "rate_hz": float(rate),
            "kp": [float(v) for v in gains.kp],
            "k": [float(v) for v in gains.k],
            "gamma": float(gains.gamma),
            "adaptation_deadzone": float(gains.adaptation_deadzone),
            "saturation": bool(ctrl.saturation),
            "beta_hat_initial_ratio": float(ctrl.beta_hat_initial_ratio),
            "scenario_file": str(scenario_file),
        },
    }
    from omniguide_core.localization.run_params import localization_run_params, zigbee_timeout_warning
    from omniguide_core.scenario.realism import surveys_its_site
    localization, extra_s = localization_run_params(
        cfg, scenario, _robot_dict(nominal), float(node_params["controller"].get("goal_speed_mps", 0.2)),
        float(node_params["controller"].get("goal_accel_mps2", 0.1)))
    if localization["zigbee_emulator"].get("enabled"):
        localization["zigbee_emulator"].update(zigbee_emulator_parameters(scenario))
        if survey_site and surveys_its_site(scenario):     # a site of its own: calibrated there, as 2.3.3.1 asks
            calibrate_by_site_survey(localization, localization["zigbee_emulator"])
    node_params.update(localization)
    node_params["ekf"]["control_rate_hz"] = float(rate)     # its wheel-slip detector's period
    follow_bridge_watchdog(node_params)
    initializes = bool(localization["ekf"].get("enabled"))
    # The fused run first initializes (2.3.3.5) in the EKF's arbitrary frame, then runs the scenario;
    # an odom or truth run has no initial pose to wait for (controller.yaml's true would hang it).
    node_params["controller"]["wait_for_initial_pose"] = initializes
    if initializes:
        node_params["simulator"]["duration_s"] = float(scenario.duration_s + extra_s)
    if scenario.plant.floor_mu is not None:
        node_params["simulator"]["floor_mu"] = float(scenario.plant.floor_mu)
    node_params["controller"]["voltage_limit"] = float(ctrl.voltage_limit)
    node_params["simulator"]["voltage_limit"] = float(max(ctrl.voltage_limit, true_plant.voltage_limit)) \
        if ctrl.saturation else 1e6
    node_params["bridge"]["voltage_limit"] = float(ctrl.voltage_limit) if ctrl.saturation else 1e6
    for name, params in node_params.items():
        params["use_sim_time"] = name != "simulator"   # the simulator is the clock
    check_run_params(node_params)
    warning = zigbee_timeout_warning(node_params["ekf"], node_params["localizer"])
    if warning:
        print(f"[omniguide] WARNING: {warning}", file=sys.stderr, flush=True)
    return node_params


def check_run_params(node_params: dict[str, dict[str, Any]]) -> None:
    """Refuse, naming node and key, what a node of the run would refuse at start: every node
    wants every key of its schema (omniguide_core.node_params), and nothing unknown."""
    for name, params in node_params.items():
        if not params.get("enabled", True):
            continue   # not started
        try:
            validate_node_parameters(name, params)
        except ParameterError as exc:
            raise ParameterError(f"run parameters of node '{name}': {exc}") from exc


def follow_bridge_watchdog(node_params: dict[str, dict[str, Any]]) -> None:
    """The EKF takes a /wheel_cmd older than the bridge's watchdog for 0 V (in place)."""
    if "ekf" in node_params and "bridge" in node_params:
        node_params["ekf"]["wheel_cmd_timeout_s"] = node_params["bridge"]["watchdog_timeout_ms"] / 1000.0


def relax_watchdog_for_lockstep(node_params: dict[str, dict[str, Any]]) -> None:
    """Give the bridge's watchdog at least LOCKSTEP_WATCHDOG_TIMEOUT_MS (in place), for a lockstep run.

    In lockstep simulated time waits for the slowest node, so a wall-clock stall of a loaded
    machine (seen: > 100 ms at load average 10) is not a dead controller; the watchdog tripping
    then would hand the sim a 0 V period and break determinism."""
    bridge = node_params["bridge"]
    bridge["watchdog_timeout_ms"] = max(int(bridge["watchdog_timeout_ms"]), LOCKSTEP_WATCHDOG_TIMEOUT_MS)
    follow_bridge_watchdog(node_params)


def relax_fail_safes_for_fleet(node_params: dict[str, dict[str, Any]]) -> None:
    """A lockstep fleet robot's bridge watchdog and controller feedback timeout wait as long as
    its simulator waits for a period's answer, ``lockstep_timeout_s`` (in place).

    N robots' loops share the machine's cores, so a live node stalls longer than in a one-robot
    run: a fleet of 2 on a busy 2-core machine held a controller for 0.83 s of wall
    time, past the 500 ms of :func:`relax_watchdog_for_lockstep`, and the trip braked robot 1 at
    the start of its initialization move, so it no longer repeated the one-robot run. A stall
    past lockstep_timeout_s is a missed period, counted, whatever these two do. The one-robot run
    keeps the shorter fail-safes its link-fault tests stop the robot with."""
    wait_s = float(node_params["simulator"]["lockstep_timeout_s"])
    bridge, controller = node_params["bridge"], node_params["controller"]
    bridge["watchdog_timeout_ms"] = max(int(bridge["watchdog_timeout_ms"]), int(round(1000.0 * wait_s)))
    controller["feedback_timeout_s"] = max(float(controller["feedback_timeout_s"]), wait_s)
    follow_bridge_watchdog(node_params)


def write_params_file(path: Path, node_params: dict[str, dict[str, Any]]) -> None:
    document = {name: {"ros__parameters": params} for name, params in node_params.items()}
    path.write_text(yaml.safe_dump(document, sort_keys=False))


def pace_by_recorder(node_params: dict[str, dict[str, Any]], mode: str, recorded: bool) -> None:
    """In lockstep with a bag, the loop waits for the recorder (in place)."""
    node_params["simulator"]["recorder_max_lag_s"] = RECORDER_MAX_LAG_S if recorded and mode == "lockstep" else 0.0
