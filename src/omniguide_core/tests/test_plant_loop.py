"""The scenario loop on the PyBullet plant (issue 14): ideal, it tracks as the model does; with
the thesis_hall floor, dead reckoning from encoder counts drifts and the robot with it."""
from __future__ import annotations

import numpy as np
import pytest

from omniguide_core.evaluation.metrics import tracking_metrics
from omniguide_core.evaluation.plant_loop import simulate_on_plant
from omniguide_core.scenario.files import load_scenario
from omniguide_core.scenario.schema import ScenarioError

SHORT = ["controller.feedback=odom", "duration_s=20", "transient_s=15"]


def test_the_ideal_plant_tracks_the_line_on_encoder_odometry_to_a_millimetre():
    scenario = load_scenario("experiment_line", SHORT)
    record = simulate_on_plant(scenario)
    metrics = tracking_metrics(record, scenario.transient_s)
    assert metrics["mean_cm"] < 0.2                       # 0.043 cm over the full 49 s run
    assert np.hypot(*(record.odom_pose[-1, :2] - record.truth_pose[-1, :2])) < 2e-3


def test_the_thesis_hall_floor_makes_dead_reckoning_drift():
    scenario = load_scenario("experiment_line", [*SHORT, "plant.profile=thesis_hall"])
    record = simulate_on_plant(scenario)
    metrics = tracking_metrics(record, scenario.transient_s)
    drift = np.hypot(*(record.odom_pose[-1, :2] - record.truth_pose[-1, :2]))
    assert drift > 0.01                                   # seed 1: 8.4 cm over the full 49 s (0.86 % of 9.8 m)
    assert metrics["mean_cm"] > 1.0
    assert metrics["vs_feedback_mean_cm"] < 0.5           # the controller still tracks what it believes


def test_fused_feedback_is_not_run_on_the_plant_yet():
    with pytest.raises(ScenarioError, match="odom or truth"):
        simulate_on_plant(load_scenario("experiment_line"))
