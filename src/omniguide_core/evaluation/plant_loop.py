"""A scenario closed on the PyBullet plant, ROS-free: the realistic floor of issue 14 on the core.

:func:`simulate_on_plant` is :func:`~omniguide_core.evaluation.runner.simulate` with the plant
swapped: :class:`~omniguide_core.platform.pybullet_plant.PyBulletPlant` with the scenario's
imperfections (:func:`~omniguide_core.scenario.realism.plant_imperfections`), and the odometry
from encoder counts as the bridge makes it (shaft angle -> counts, through
:class:`~omniguide_core.sopc.encoder_errors.ImperfectEncoders` -> wheel angle -> speed as the
count difference over the control period -> dead reckoning (2.14) with the NOMINAL parameters).
Feedback ``odom`` (the thesis's experiments, from the known start), ``truth``, or ``fused`` with a
``radio_site`` (:func:`radio_site_of_scenario`: the run's radio floor, calibrated as the graph's run
is, by its site survey where it has a site of its own): the graph's localization half on the core
(:class:`~omniguide_core.localization.fused_estimator.FusedEstimator`, on the encoders' wheel speeds),
started as the model runner's is, from the true start plus an error drawn from N(0, ``start_std``)
(stream [seed, 3]) with that covariance.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from omniguide_core.control.laws import PlatformState, Reference
from omniguide_core.evaluation.metrics import RunRecord
from omniguide_core.localization.dead_reckoning import DeadReckoner
from omniguide_core.localization.fused_estimator import FusedEstimator, RadioSite, radio_site_from_run_params
from omniguide_core.localization.initialization import INITIALIZATION_STD
from omniguide_core.localization.run_params import calibrate_by_site_survey, localization_run_params
from omniguide_core.platform.kinematics import world_velocity_from_wheel_speeds
from omniguide_core.platform.params import RobotParams
from omniguide_core.platform.pybullet_plant import PyBulletPlant
from omniguide_core.scenario.assembly import controller_for_scenario
from omniguide_core.scenario.locations import scenarios_dir
from omniguide_core.scenario.realism import (
    encoder_imperfections,
    encoder_rng,
    plant_imperfections,
    surveys_its_site,
    zigbee_emulator_parameters,
)
from omniguide_core.scenario.schema import Scenario, ScenarioError
from omniguide_core.sopc.encoder_errors import ImperfectEncoders
from omniguide_core.sopc.qep import counts_to_wheel_angle, shaft_angle_to_counts

DEFAULT_FLOOR_MU = 0.8      # the simulator node's default (node_params)


def localization_node_params(scenario: Scenario, config_dir: str | Path | None = None) -> dict[str, dict]:
    """The zigbee_emulator, localizer and ekf nodes' parameters as a graph run of ``scenario`` gets
    them (omniguide_cli.run_params.build_run_params): config/localization.yaml, the radio floor,
    and, where the run has a site of its own, the calibration its site survey fits."""
    config_dir = Path(config_dir) if config_dir is not None else scenarios_dir().parent
    params, _ = localization_run_params(config_dir, scenario, {}, 0.2, 0.1)   # the goal limits set only the extra time
    params["zigbee_emulator"].update(zigbee_emulator_parameters(scenario))
    if surveys_its_site(scenario):
        calibrate_by_site_survey(params, params["zigbee_emulator"])
    return params


def radio_site_of_scenario(scenario: Scenario, config_dir: str | Path | None = None) -> RadioSite:
    """The radio site a graph run of ``scenario`` has (:func:`localization_node_params`)."""
    params = localization_node_params(scenario, config_dir)
    return radio_site_from_run_params(params["zigbee_emulator"], params["ekf"])


def simulate_on_plant(scenario: Scenario, nominal: RobotParams | None = None, physics_hz: float = 1000.0,
                      radio_site: RadioSite | None = None, start_std=INITIALIZATION_STD) -> RunRecord:
    """Run ``scenario`` on the PyBullet plant with its realism keys; one row per control period."""
    feedback = scenario.controller.feedback
    if feedback not in ("odom", "truth", "fused"):
        raise ScenarioError("controller.feedback", f"the plant loop runs odom, truth or fused feedback, got {feedback!r}")
    if feedback == "fused" and radio_site is None:
        raise ScenarioError("controller.feedback", "fused feedback on the plant needs a radio_site (radio_site_of_scenario)")
    nominal = nominal or RobotParams()
    true_params = scenario.robot_params_true(nominal)
    controller = controller_for_scenario(scenario, nominal)
    trajectory = scenario.make_trajectory()
    period = scenario.controller_gains().period
    substeps = max(1, int(round(period * physics_hz)))
    n = int(round(scenario.duration_s / period))
    encoder_errors = encoder_imperfections(scenario.plant)
    encoders = ImperfectEncoders(encoder_errors, encoder_rng(scenario) if encoder_errors.noise_counts > 0 else None)
    odometry = DeadReckoner(nominal, initial_pose=scenario.initial_pose)
    estimator = None
    if feedback == "fused":
        start_error = np.random.default_rng([scenario.seed, 3]).normal(0.0, start_std)
        estimator = FusedEstimator(radio_site, nominal, np.asarray(scenario.initial_pose, dtype=float) + start_error,
                                   np.diag(np.square(start_std)), period, seed=scenario.seed)
    voltage = np.zeros(4)
    rows = {key: np.zeros((n, width)) for key, width in
            (("truth", 3), ("reference", 3), ("feedback", 3), ("odom", 3), ("voltage", 4))}
    saturated, beta_hat = np.zeros(n, dtype=bool), np.zeros(n)
    floor_mu = DEFAULT_FLOOR_MU if scenario.plant.floor_mu is None else scenario.plant.floor_mu
    with PyBulletPlant(true_params, floor_mu=floor_mu, physics_hz=substeps / period,
                       imperfections=plant_imperfections(scenario)) as plant:
        plant.reset(np.asarray(scenario.initial_pose, dtype=float))
        previous = None
        heading_turns = 0.0
        last_heading = plant.pose[2]
        for k in range(n):
            t = k * period
            counts = encoders.read(np.asarray(shaft_angle_to_counts(plant.wheel_angles, true_params)), period)
            angle = np.asarray(counts_to_wheel_angle(counts, nominal))
            omega = np.zeros(4) if previous is None else (angle - previous) / period
            previous = angle
            odom_pose = odometry.update(omega, period) if k else odometry.pose
            truth = plant.pose
            # unwrap the plant's heading (in (-pi, pi]) as the model runner's is continuous
            heading_turns += np.round((last_heading - truth[2]) / (2 * np.pi)) * 2 * np.pi
            last_heading = truth[2]
            truth = np.array([truth[0], truth[1], truth[2] + heading_turns])
            if feedback == "truth":
                state = PlatformState(truth, plant.world_velocity)
            else:
                pose = estimator.step(t, omega, voltage, truth) if estimator is not None else odom_pose
                state = PlatformState(pose, world_velocity_from_wheel_speeds(pose[2], omega, nominal))
            sample = trajectory.sample(t)
            out = controller.step(state, Reference(sample.pose, sample.velocity, sample.acceleration), period)
            rows["truth"][k], rows["reference"][k], rows["feedback"][k] = truth, sample.pose, state.pose
            rows["odom"][k], rows["voltage"][k] = odom_pose, out.voltage
            saturated[k], beta_hat[k] = out.saturated, out.beta_hat
            voltage = out.voltage
            plant.step(out.voltage, substeps)
    return RunRecord(t=np.arange(n) * period, truth_pose=rows["truth"], reference_pose=rows["reference"],
                     feedback_pose=rows["feedback"], voltage=rows["voltage"], saturated=saturated,
                     beta_hat=beta_hat, odom_pose=rows["odom"])
