"""Scenario schema: shipped files, overrides, refusals naming the key, round trip, mappings."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from omniguide_core.control.trajectory import Circle, Line, Regulation
from omniguide_core.control.waypoints import Tour, Waypoints
from omniguide_core.platform.params import ControllerGains, RobotParams
from omniguide_core.scenario.files import load_fleet, load_scenario
from omniguide_core.scenario.locations import list_scenarios, scenarios_dir
from omniguide_core.scenario.schema import ScenarioError, scenario_from_dict, scenario_to_dict

SHIPPED = ["experiment_line", "experiment_via_points", "museum_tour", "thesis_cardioid", "thesis_circle",
           "thesis_ellipse", "thesis_line", "thesis_regulation", "via_points_example"]
THESIS_SIMULATIONS = [name for name in SHIPPED if name.startswith("thesis_")]
REAL_RUNS = ["experiment_line", "experiment_via_points", "museum_tour"]
READERS_M = [[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]]    # 2.3.3.6, cm / 100


@pytest.fixture(scope="module")
def loaded() -> dict:
    return {name: load_scenario(name) for name in SHIPPED}


def minimal(**changes) -> dict:
    document = {"duration_s": 10.0, "initial_pose": [0.0, 0.0, 0.0],
                "trajectory": {"type": "regulation", "goal": [1.0, 0.0, 0.0]}}
    document.update(changes)
    return document


# ------------------------------------------------------------------------------------------
# Shipped files
# ------------------------------------------------------------------------------------------

def test_every_shipped_scenario_is_listed():
    assert set(SHIPPED) <= set(list_scenarios())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenario_loads_and_its_route_fits_in_the_run(name, loaded):
    scenario = loaded[name]
    assert scenario.name == name
    trajectory = scenario.make_trajectory()
    if math.isfinite(trajectory.duration):
        assert trajectory.duration <= scenario.duration_s           # the route completes
    assert 0.0 <= scenario.transient_s < scenario.duration_s
    pose, velocity, acceleration = trajectory.sample_many(np.linspace(0, scenario.duration_s, 101))
    assert np.all(np.isfinite(pose)) and np.all(np.isfinite(velocity)) and np.all(np.isfinite(acceleration))


@pytest.mark.parametrize("name", THESIS_SIMULATIONS)
def test_thesis_simulations_run_in_model_mode_on_truth(name, loaded):
    assert loaded[name].controller.saturation is False
    assert loaded[name].controller.feedback == "truth"
    # Section 3.5.2-3.5.6 simulate the non-adaptive law (3.38) with the gains of 3.5.1 at 1 kHz
    controller = loaded[name].controller
    assert controller.type == "backstepping" and controller.rate_hz == 1000.0
    assert controller.k == (278.57, 148.5, 37.5) and controller.kp == (1.43, 1.5, 2.5)


# Every real run starts from an unknown pose and finds itself (the thesis's experiments, 3.5.7, ran on
# dead reckoning from a known start: --set controller.feedback=odom).
REAL_RUN_FEEDBACK = {"experiment_line": "fused", "experiment_via_points": "fused", "museum_tour": "fused"}


@pytest.mark.parametrize("name", REAL_RUNS)
def test_experiments_and_tour_run_with_limits_on_their_feedback(name, loaded):
    controller = loaded[name].controller
    assert controller.saturation is True and controller.voltage_limit == 24.0
    assert controller.feedback == REAL_RUN_FEEDBACK[name]
    assert controller.type == "adaptive" and controller.rate_hz == 100.0
    np.testing.assert_allclose(loaded[name].zigbee.readers, READERS_M)


def test_thesis_simulation_references(loaded):
    regulation = loaded["thesis_regulation"].make_trajectory()
    assert isinstance(regulation, Regulation)
    goal = regulation.sample(0.0).pose
    assert math.hypot(goal[0], goal[1]) == pytest.approx(1.0, abs=1e-6)       # erratum 1
    line = loaded["thesis_line"].make_trajectory()
    assert isinstance(line, Line)
    np.testing.assert_allclose(line.sample(1.0).velocity, [0.1, 0.1, 0.0], atol=1e-6)   # erratum 2
    np.testing.assert_allclose(loaded["thesis_line"].initial_pose, [0.3, 0.0, 0.0])
    circle = loaded["thesis_circle"].make_trajectory()
    assert isinstance(circle, Circle) and circle.radius == 3.0
    np.testing.assert_allclose(circle.sample(2.0).pose, [3 * math.cos(2.0), 3 * math.sin(2.0), 2.0])
    ellipse = loaded["thesis_ellipse"].make_trajectory().sample(1.0).pose
    np.testing.assert_allclose(ellipse, [2 * math.cos(0.3), 5 * math.sin(0.3), math.pi / 2], atol=1e-6)
    cardioid = loaded["thesis_cardioid"]
    assert cardioid.duration_s == pytest.approx(2 * math.pi, abs=1e-6)
    t = 1.0
    np.testing.assert_allclose(cardioid.make_trajectory().sample(t).pose,
                               [2 * (1 + math.cos(t)) * math.cos(t), 2 * (1 + math.cos(t)) * math.sin(t),
                                math.pi / 2], atol=1e-6)


def test_experiment_line_matches_3_5_7(loaded):
    scenario = loaded["experiment_line"]
    np.testing.assert_allclose(scenario.initial_pose, [2.5, 1.0, math.pi / 2], atol=1e-6)
    assert scenario.duration_s == pytest.approx(4900 * 0.010)
    pose = scenario.make_trajectory().sample(10.0).pose
    np.testing.assert_allclose(pose, [2.0 * math.cos(math.pi / 4), 2.0 * math.sin(math.pi / 4), math.pi / 4],
                               atol=1e-6)


def test_experiment_via_points_match_3_5_7(loaded):
    scenario = loaded["experiment_via_points"]
    np.testing.assert_allclose(scenario.initial_pose, [4.0, 5.0, math.pi / 2], atol=1e-6)
    via_cm = [(350, 580), (300, 680), (350, 750), (460, 800), (360, 850), (480, 900), (400, 1000)]
    np.testing.assert_allclose(scenario.trajectory.params["waypoints"], np.array(via_cm) / 100.0)
    assert scenario.trajectory.params["speed_limit_mps"] == 0.2
    route = scenario.make_trajectory()
    assert isinstance(route, Waypoints)
    assert scenario.duration_s >= route.duration
    np.testing.assert_allclose(route.sample(scenario.duration_s).pose, [4.0, 10.0, math.pi / 2], atol=1e-6)


def test_museum_tour_stays_inside_the_reader_triangle(loaded):
    scenario = loaded["museum_tour"]
    tour = scenario.make_trajectory()
    assert isinstance(tour, Tour)
    assert 4 <= len(tour.stops) <= 6
    assert all(5.0 <= stop.dwell_s <= 10.0 for stop in tour.stops)
    assert 90.0 <= tour.duration <= 120.0
    corners = np.array(scenario.zigbee.readers)[:, :2]
    pose, _, _ = tour.sample_many(np.linspace(0.0, tour.duration, 2001))
    for i in range(3):                                     # same side of each edge as the third corner
        a, b, c = corners[i], corners[(i + 1) % 3], corners[(i + 2) % 3]
        side = lambda p: (b[0] - a[0]) * (p[..., 1] - a[1]) - (b[1] - a[1]) * (p[..., 0] - a[0])
        assert np.all(side(pose[:, :2]) * side(c) > 0.0)


def test_via_points_example_is_the_schema_example(loaded):
    scenario = loaded["via_points_example"]
    assert scenario.seed == 7 and scenario.duration_s == 60.0 and scenario.transient_s == 5.0
    assert scenario.plant.k == 0.015 and scenario.plant.floor_mu == 0.8
    assert scenario.controller.feedback == "fused"
    assert scenario.zigbee.shadowing_db == 4.0 and scenario.zigbee.rate_hz == 5.0
    np.testing.assert_allclose(scenario.trajectory.params["waypoints"], [[3.5, 5.8], [3.0, 6.8], [3.5, 7.5]])


# ------------------------------------------------------------------------------------------
# Overrides
# ------------------------------------------------------------------------------------------

def test_overrides_replace_values():
    scenario = load_scenario("via_points_example",
                             ["controller.feedback=truth", "plant.k=0.009", "duration_s=30",
                              "trajectory.waypoints=[[4.0, 6.0]]", "plant.coulomb=1e-3"])
    assert scenario.controller.feedback == "truth"
    assert scenario.plant.k == 0.009
    assert scenario.plant.coulomb == 0.001                 # YAML 1.2 float, not the string '1e-3'
    assert scenario.duration_s == 30.0
    np.testing.assert_allclose(scenario.make_trajectory().sample(100.0).pose[:2], [4.0, 6.0])


def test_override_creates_a_missing_section_and_changes_the_goal():
    scenario = load_scenario("thesis_regulation", ["plant.mass=90", "trajectory.goal=[-1.0, 0.0, 3.14159]"])
    assert scenario.robot_params_true(RobotParams()).mass == 90.0
    np.testing.assert_allclose(scenario.make_trajectory().sample(0.0).pose, [-1.0, 0.0, 3.14159])


# ------------------------------------------------------------------------------------------
# Refusals
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("override, key", [
    ("plant.kk=1", "plant.kk"),
    ("bogus=1", "bogus"),
    ("controller.gain=3", "controller.gain"),
    ("trajectory.radius=2", "trajectory.radius"),
    ("plant.k=fast", "plant.k"),
    ("plant.k=.nan", "plant.k"),
    ("plant.mass=-78", "plant.mass"),
    ("duration_s=.inf", "duration_s"),
    ("duration_s=true", "duration_s"),
    ("seed=1.5", "seed"),
    ("initial_pose=[1, 2]", "initial_pose"),
    ("initial_pose=[1, .nan, 0]", "initial_pose[1]"),
    ("controller.feedback=gps", "controller.feedback"),
    ("controller.type=pid", "controller.type"),
    ("controller.saturation=1", "controller.saturation"),
    ("controller.kp=[1, 2]", "controller.kp"),
    ("controller.k=[1, 2, -3]", "controller.k[2]"),
    ("controller.rate_hz=10", "controller.k"),             # K T = 5: unstable
    ("controller.beta_hat_initial_ratio=9", "controller.beta_hat_initial_ratio"),
    ("zigbee.readers=[[0, 0, 1], [1, 0, 1]]", "zigbee.readers"),
    ("zigbee.shadowing_db=-1", "zigbee.shadowing_db"),
    ("trajectory.speed_limit_mps=.nan", "trajectory.speed_limit_mps"),
    ("trajectory.waypoints=[[1, 2], [3]]", "trajectory.waypoints[1]"),
    ("trajectory.type=spiral", "trajectory.type"),
    ("transient_s=60", "transient_s"),
    ("seed.value=1", "seed"),
])
def test_bad_values_are_refused_naming_the_key(override, key):
    with pytest.raises(ScenarioError) as info:
        load_scenario("via_points_example", [override])
    assert info.value.key == key
    assert f"'{key}'" in str(info.value)


def test_malformed_override_and_missing_file_are_refused():
    with pytest.raises(ScenarioError, match="dotted.key=value"):
        load_scenario("via_points_example", ["controller.feedback"])
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario("no_such_scenario_here")


@pytest.mark.parametrize("missing", ["duration_s", "initial_pose", "trajectory"])
def test_required_keys(missing):
    document = minimal()
    del document[missing]
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(document)
    assert info.value.key == missing


@pytest.mark.parametrize("section", ["", "plant.", "controller.", "zigbee.", "trajectory."])
@pytest.mark.parametrize("name", SHIPPED)
def test_an_unknown_key_is_refused_in_every_section_of_every_shipped_scenario(name, section):
    with pytest.raises(ScenarioError) as info:
        load_scenario(name, [f"{section}bogus_key=1"])
    assert info.value.key == f"{section}bogus_key"
    assert "unknown key" in str(info.value) and f"'{section}bogus_key'" in str(info.value)


def test_an_unknown_key_of_a_tour_stop_is_refused():
    document = yaml.safe_load((scenarios_dir() / "museum_tour.yaml").read_text())
    document["trajectory"]["stops"][2]["dwell"] = 5.0
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(document)
    assert info.value.key == "trajectory.stops[2].dwell"


def test_a_section_must_be_a_mapping():
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(minimal(plant=[1, 2]))
    assert info.value.key == "plant"


# ------------------------------------------------------------------------------------------
# Defaults, round trip, parameter mappings, locations
# ------------------------------------------------------------------------------------------

def test_defaults_come_from_the_parameter_classes():
    scenario = scenario_from_dict(minimal(), default_name="bare")
    gains, nominal = ControllerGains(adaptation_deadzone=0.003), RobotParams()
    assert scenario.name == "bare" and scenario.seed == 0 and scenario.transient_s == 5.0
    assert scenario.controller_gains() == gains         # the graph's dead zone, so model and graph agree
    assert scenario.controller.voltage_limit == nominal.voltage_limit
    assert scenario.controller.feedback == "fused"      # the robot does not know where it starts
    assert scenario.robot_params_true(nominal) == nominal
    np.testing.assert_allclose(scenario.zigbee.readers, READERS_M)


def test_scenario_gains_reach_controller_gains():
    scenario = scenario_from_dict(minimal(controller={"kp": [1, 2, 3], "k": [40, 41, 42], "gamma": 0.5,
                                                      "rate_hz": 200}))
    gains = scenario.controller_gains()
    assert gains.kp == (1.0, 2.0, 3.0) and gains.k == (40.0, 41.0, 42.0)
    assert gains.gamma == 0.5 and gains.rate_hz == 200.0


def test_plant_keys_map_onto_robot_params():
    plant = {"k": 0.011, "mass": 90.0, "inertia": 8.0, "c": 0.03, "coulomb": 0.2, "wheel_inertia": 0.001}
    true = scenario_from_dict(minimal(plant=plant)).robot_params_true(RobotParams())
    assert (true.motor_gain, true.mass, true.body_inertia, true.viscous_friction, true.coulomb_friction,
            true.wheel_inertia) == (0.011, 90.0, 8.0, 0.03, 0.2, 0.001)
    assert true.wheel_radius == RobotParams().wheel_radius


@pytest.mark.parametrize("name", SHIPPED)
def test_resolved_scenario_reads_back_equal(name, loaded, tmp_path):
    resolved = scenario_to_dict(loaded[name])
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(resolved, sort_keys=False))
    again = load_scenario(path)
    assert again == loaded[name]
    assert scenario_to_dict(again) == resolved


def test_resolved_scenario_fills_trajectory_defaults(loaded):
    resolved = scenario_to_dict(loaded["museum_tour"])
    assert resolved["trajectory"]["yaw_rate_limit_radps"] == 0.5
    resolved = scenario_to_dict(loaded["thesis_cardioid"])
    assert resolved["trajectory"]["center"] == [0.0, 0.0] and resolved["trajectory"]["phase_rad"] == 0.0


def test_config_dir_from_environment(monkeypatch, tmp_path):
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "tiny.yaml").write_text(yaml.safe_dump(minimal(duration_s=7.0)))
    monkeypatch.setenv("OMNIGUIDE_CONFIG_DIR", str(tmp_path))
    assert scenarios_dir() == tmp_path / "scenarios"
    assert list_scenarios() == ["tiny"]
    scenario = load_scenario("tiny")
    assert scenario.name == "tiny" and scenario.duration_s == 7.0


def test_default_config_dir_is_the_repository_config(monkeypatch, tmp_path):
    monkeypatch.delenv("OMNIGUIDE_CONFIG_DIR", raising=False)
    monkeypatch.delenv("OMNIGUIDE_ROOT", raising=False)
    monkeypatch.chdir(tmp_path)   # the source tree's, not the working directory's (it once fell back to it)
    assert scenarios_dir() == Path(__file__).resolve().parents[3] / "config" / "scenarios"


def test_zigbee_calibration_is_resolved_beside_the_scenario_then_in_config(tmp_path):
    (tmp_path / "site.yaml").write_text(yaml.safe_dump(minimal(zigbee={"calibration": "own.yaml"})))
    with pytest.raises(ScenarioError, match="zigbee.calibration.*no such calibration file"):
        load_scenario(tmp_path / "site.yaml")
    (tmp_path / "own.yaml").write_text("localizer: {ros__parameters: {}}\n")
    scenario = load_scenario(tmp_path / "site.yaml")
    assert scenario.zigbee.calibration == str((tmp_path / "own.yaml").resolve())
    shipped = load_scenario(tmp_path / "site.yaml", ["zigbee.calibration=zigbee_calibration.yaml"])
    assert shipped.zigbee.calibration == str(scenarios_dir().parent.resolve() / "zigbee_calibration.yaml")
    assert load_scenario(tmp_path / "site.yaml", ["zigbee.calibration=null"]).zigbee.calibration is None
    assert "calibration" not in scenario_to_dict(load_scenario("via_points_example"))["zigbee"]   # default: config's


# ------------------------------------------------------------------------------------------
# robots: a fleet on one floor
# ------------------------------------------------------------------------------------------

def test_robots_n_gives_n_robots_each_the_scenario_at_seed_plus_k_minus_1():
    assert load_scenario("experiment_line").robots == ()
    assert len(load_scenario("experiment_line", ["robots=3"]).robots) == 3
    assert load_scenario("experiment_line", ["robots=1"]).robots == ()
    fleet = load_fleet("experiment_line", ["robots=3", "seed=7"])
    assert [s.seed for s in fleet] == [7, 8, 9]
    assert {s.initial_pose for s in fleet} == {load_scenario("experiment_line").initial_pose}
    assert all(s.robots == () for s in fleet)     # each robot's scenario is a one-robot scenario


def test_a_robots_list_changes_each_robots_keys_and_merges_plant_and_controller():
    fleet = load_fleet("experiment_line", ["robots=[{}, {seed: 40, initial_pose: [1, 3, 0], controller: {feedback: odom}}]"])
    assert [s.seed for s in fleet] == [1, 40]
    assert fleet[1].initial_pose == (1.0, 3.0, 0.0) and fleet[0].initial_pose == (2.5, 1.0, 1.5707963)
    assert fleet[1].controller.feedback == "odom" and fleet[1].controller.voltage_limit == 24.0   # merged
    assert fleet[0].controller.feedback == "fused"
    shipped = load_fleet("museum_fleet")
    assert [s.initial_pose[:2] for s in shipped] == [(3.6, 4.0), (4.2, 5.5)] and shipped[1].initial_pose[2] == 3.1415927
    assert shipped[1].trajectory.params["stops"][0]["pose"] == (4.3, 4.0, -1.5707963)
    assert [s.seed for s in shipped] == [3, 4]
    scenario = load_scenario("museum_fleet")
    assert scenario_from_dict(scenario_to_dict(scenario)) == scenario


def test_load_fleet_takes_a_count_and_per_robot_overrides_over_the_file():
    assert [s.initial_pose[:2] for s in load_fleet("museum_fleet", robots=3)] == [(3.6, 4.0), (4.2, 5.5), (3.6, 4.0)]
    assert len(load_fleet("museum_fleet", robots=1)) == 1
    assert [s.seed for s in load_fleet("experiment_line", robots=2, robot_overrides={2: ["seed=9"]})] == [1, 9]


@pytest.mark.parametrize("robots, key, says", [
    ("0", "robots", "1..16"), ("17", "robots", "1..16"), ("[]", "robots", "1..16"), ("true", "robots", "number of robots"),
    ("[{}, 3]", "robots[1]", "mapping"), ("[{}, {zigbee: {rate_hz: 2}}]", "robots[1].zigbee", "unknown key"),
    ("[{}, {name: b}]", "robots[1].name", "unknown key"),
    ("[{}, {initial_pose: [1, 2]}]", "robots[1].initial_pose", "3 numbers"),
    ("[{}, {transient_s: 200}]", "robots[1].transient_s", "< duration_s"),
])
def test_a_bad_robots_key_is_refused_naming_the_robot_and_key(robots, key, says):
    with pytest.raises(ScenarioError) as info:
        load_scenario("experiment_line", [f"robots={robots}"])
    assert info.value.key == key and says in info.value.problem, (info.value.key, info.value.problem)
