"""The orchestrator's run parameters (build_run_params, no ROS): the controller waits for an
initial pose exactly when the run initializes its pose by ZigBee, i.e. on fused feedback.

config/controller.yaml says wait (a controller started by hand on fused feedback must hold until
/localization/initial_pose), so a scenario run on odom or truth must say not to, or it would hang.
"""
from __future__ import annotations

import pytest

from omniguide_cli import run_params
from omniguide_cli.paths import config_dir
from omniguide_core.platform.params import load_ros_params
from omniguide_core.scenario.files import load_scenario


def test_a_controller_started_by_hand_runs_fused_and_waits_for_the_initial_pose():
    params = load_ros_params(config_dir() / "controller.yaml", "controller")
    assert params["feedback"] == "fused" and params["wait_for_initial_pose"] is True


@pytest.mark.parametrize("feedback, initializes", [("fused", True), ("odom", False), ("truth", False)])
def test_the_run_waits_for_an_initial_pose_only_when_it_initializes(feedback, initializes, tmp_path):
    scenario = load_scenario("experiment_line", [f"controller.feedback={feedback}"])
    params = run_params.build_run_params(scenario, tmp_path / "scenario.yaml", "lockstep")
    assert params["controller"]["feedback"] == feedback
    assert params["controller"]["wait_for_initial_pose"] is initializes
    assert params["localizer"]["enabled"] is initializes and params["ekf"]["enabled"] is initializes
    added_s = params["simulator"]["duration_s"] - scenario.duration_s
    # the initialization's time is added to the run (config/localization.yaml: about 48 s)
    assert (20.0 < added_s < 90.0) if initializes else added_s == 0.0


def test_a_scenario_without_a_controller_section_runs_fused(tmp_path):
    path = tmp_path / "bare.yaml"
    path.write_text("duration_s: 10.0\ninitial_pose: [3.6, 4.0, 0.0]\n"
                    "trajectory: {type: regulation, goal: [3.8, 4.0, 0.0]}\n")
    params = run_params.build_run_params(load_scenario(path), path, "lockstep")
    assert params["controller"]["feedback"] == "fused" and params["controller"]["wait_for_initial_pose"] is True


def test_the_ekf_takes_a_wheel_cmd_older_than_the_bridges_watchdog_for_0_v(tmp_path):
    scenario = load_scenario("experiment_via_points")
    realtime = run_params.build_run_params(scenario, tmp_path / "scenario.yaml", "realtime")
    assert realtime["ekf"]["wheel_cmd_timeout_s"] == realtime["bridge"]["watchdog_timeout_ms"] / 1000.0 == 0.1
    lockstep = run_params.build_run_params(scenario, tmp_path / "scenario.yaml", "lockstep")
    run_params.relax_watchdog_for_lockstep(lockstep)
    assert lockstep["ekf"]["wheel_cmd_timeout_s"] == lockstep["bridge"]["watchdog_timeout_ms"] / 1000.0 > 0.1


@pytest.mark.parametrize("overrides", [[], ["plant.profile=thesis_hall", "zigbee.profile=thesis_hall"]],
                         ids=["ideal", "thesis_hall"])
def test_the_graph_gets_the_scenarios_realism_as_the_drawn_values(overrides, tmp_path):
    """Issue 14: no refusal any more; the simulator, bridge and emulator get the robot, encoders
    and radio floor the core's plant loop draws (build_run_params checks them against the schemas)."""
    from omniguide_core.platform.imperfections import imperfection_parameters
    from omniguide_core.scenario.realism import bridge_parameters, simulator_parameters, zigbee_emulator_parameters
    scenario = load_scenario("experiment_line", ["controller.feedback=fused", *overrides])
    params = run_params.build_run_params(scenario, tmp_path / "scenario.yaml", "lockstep")
    for node, expected in (("simulator", simulator_parameters(scenario)), ("bridge", bridge_parameters(scenario)),
                           ("zigbee_emulator", zigbee_emulator_parameters(scenario))):
        assert {key: params[node][key] for key in expected} == expected, node
    ideal = params["simulator"]["wheel_radius_error"] == imperfection_parameters(None)["wheel_radius_error"]
    assert ideal is (not overrides)
    assert (params["zigbee_emulator"]["reader_bias_db"] == [0.0]) is (not overrides)


@pytest.mark.parametrize("timeout_s, warned", [(2.0, True), (3.0, False)])
def test_a_loose_ekf_with_a_timeout_below_a_fix_age_is_warned_of_at_start(timeout_s, warned, tmp_path,
                                                                         monkeypatch, capsys):
    """config/localization.yaml's 2 s timeout suits tight mode; a loose EKF's fixes are up to
    window_max_span_s + fix_delay_s (3 s) old between healthy fixes (test_localization_core)."""
    import shutil

    import yaml
    config = tmp_path / "config"
    shutil.copytree(config_dir(), config)
    document = yaml.safe_load((config / "localization.yaml").read_text())
    document["ekf"]["ros__parameters"].update(mode="loose", zigbee_timeout_s=timeout_s)
    (config / "localization.yaml").write_text(yaml.safe_dump(document))
    monkeypatch.setenv("OMNIGUIDE_CONFIG_DIR", str(config))
    scenario = load_scenario("experiment_line", ["controller.feedback=fused"])
    params = run_params.build_run_params(scenario, tmp_path / "scenario.yaml", "lockstep")
    assert params["ekf"]["mode"] == "loose" and params["ekf"]["zigbee_timeout_s"] == timeout_s
    printed = capsys.readouterr().err
    assert ("WARNING: ekf.zigbee_timeout_s 2 s is below" in printed and "at least 3 s" in printed) is warned, printed
    assert ("WARNING" in printed) is warned
