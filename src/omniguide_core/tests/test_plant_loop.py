"""The scenario loop on the PyBullet plant (issue 14): ideal, it tracks as the model does; with
the thesis_hall floor, dead reckoning from encoder counts drifts and the robot with it."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omniguide_core.evaluation.metrics import tracking_metrics
from omniguide_core.evaluation.plant_loop import radio_site_of_scenario, simulate_on_plant
from omniguide_core.localization.reader_table import rssi_sigmas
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


def test_fused_feedback_on_the_plant_needs_its_radio_site():
    with pytest.raises(ScenarioError, match="needs a radio_site"):
        simulate_on_plant(load_scenario("experiment_line"))


def _fused_rms_cm(record, transient_s: float) -> float:
    after = record.t >= transient_s
    return float(100.0 * np.sqrt(np.mean(np.sum((record.feedback_pose[after, :2] - record.truth_pose[after, :2]) ** 2, axis=1))))


def test_on_the_thesis_hall_floor_the_filter_that_models_the_field_halves_the_fused_error():
    # experiment_line, fused, both thesis_hall profiles, seed 1 (deterministic), started as the model
    # runner's is (the true start plus an INITIALIZATION_STD error). The site is surveyed as the
    # graph's run surveys it (2.2 / 3.6 / 2.4 dB static, 2.0 per reading, d_c 2.1 m fitted); the same
    # site with the filter of before (readings independent, each reader's whole residual as sigma).
    # Measured when this was written: 14.0 cm rms against 36.4 cm; odometry alone from the known
    # start 4.7 cm (the field still pulls the estimate: issue 14 point 5 is not met).
    scenario = load_scenario("experiment_line", ["plant.profile=thesis_hall", "zigbee.profile=thesis_hall",
                                                 "controller.feedback=fused", "seed=1"])
    site = radio_site_of_scenario(scenario)
    config = site.filter_config
    assert config.models_shadowing and config.shadowing_static_db == pytest.approx(2.81, abs=0.01)
    assert config.shadowing_correlation_m == pytest.approx(2.09, abs=0.01)
    assert np.allclose(site.sigma_db, 2.08, atol=0.01)
    before = dataclasses.replace(site, sigma_db=rssi_sigmas(site.calibrations),
                                 filter_config=dataclasses.replace(config, shadowing_static_db=0.0,
                                                                   shadowing_correlation_m=0.0))
    modelled = _fused_rms_cm(simulate_on_plant(scenario, radio_site=site), scenario.transient_s)
    independent = _fused_rms_cm(simulate_on_plant(scenario, radio_site=before), scenario.transient_s)
    assert 11.0 < modelled < 17.0 and 30.0 < independent < 43.0, (modelled, independent)
    assert modelled < 0.5 * independent
