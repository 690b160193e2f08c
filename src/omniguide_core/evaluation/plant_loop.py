"""A scenario closed on the PyBullet plant, ROS-free: the realistic floor of issue 14 on the core.

:func:`simulate_on_plant` is :func:`~omniguide_core.evaluation.runner.simulate` with the plant
swapped: :class:`~omniguide_core.platform.pybullet_plant.PyBulletPlant` with the scenario's
imperfections (:func:`~omniguide_core.scenario.realism.plant_imperfections`), and the odometry
from encoder counts as the bridge makes it (shaft angle -> counts, through
:class:`~omniguide_core.sopc.encoder_errors.ImperfectEncoders` -> wheel angle -> speed as the
count difference over the control period -> dead reckoning (2.14) with the NOMINAL parameters).
Feedback ``odom`` (the thesis's experiments, from the known start) or ``truth``; ``fused`` is not
run here yet (the radio floor is not wired into the fused estimator).
"""
from __future__ import annotations

import numpy as np

from omniguide_core.control.laws import PlatformState, Reference
from omniguide_core.evaluation.metrics import RunRecord
from omniguide_core.localization.dead_reckoning import DeadReckoner
from omniguide_core.platform.kinematics import world_velocity_from_wheel_speeds
from omniguide_core.platform.params import RobotParams
from omniguide_core.platform.pybullet_plant import PyBulletPlant
from omniguide_core.scenario.assembly import controller_for_scenario
from omniguide_core.scenario.realism import encoder_imperfections, encoder_rng, plant_imperfections
from omniguide_core.scenario.schema import Scenario, ScenarioError
from omniguide_core.sopc.encoder_errors import ImperfectEncoders
from omniguide_core.sopc.qep import counts_to_wheel_angle, shaft_angle_to_counts

DEFAULT_FLOOR_MU = 0.8      # the simulator node's default (node_params)


def simulate_on_plant(scenario: Scenario, nominal: RobotParams | None = None, physics_hz: float = 1000.0) -> RunRecord:
    """Run ``scenario`` on the PyBullet plant with its realism keys; one row per control period."""
    feedback = scenario.controller.feedback
    if feedback not in ("odom", "truth"):
        raise ScenarioError("controller.feedback", f"the plant loop runs odom or truth feedback, got {feedback!r}")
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
                state = PlatformState(odom_pose, world_velocity_from_wheel_speeds(odom_pose[2], omega, nominal))
            sample = trajectory.sample(t)
            out = controller.step(state, Reference(sample.pose, sample.velocity, sample.acceleration), period)
            rows["truth"][k], rows["reference"][k], rows["feedback"][k] = truth, sample.pose, state.pose
            rows["odom"][k], rows["voltage"][k] = odom_pose, out.voltage
            saturated[k], beta_hat[k] = out.saturated, out.beta_hat
            plant.step(out.voltage, substeps)
    return RunRecord(t=np.arange(n) * period, truth_pose=rows["truth"], reference_pose=rows["reference"],
                     feedback_pose=rows["feedback"], voltage=rows["voltage"], saturated=saturated,
                     beta_hat=beta_hat, odom_pose=rows["odom"])
