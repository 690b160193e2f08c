"""The simulator node builds its PyBullet plant with the imperfections its parameters describe
(issue 14): a drawn thesis_hall robot plus a friction patch reaches the plant exactly, and the
shipped (ideal) parameters give the ideal plant (imperfections None: the ideal code path). The
node is built in-process and never spun."""
from __future__ import annotations

from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

CONFIG = Path(__file__).resolve().parents[1] / "config"


def simulator_plant_imperfections(tmp_path: Path, overrides: dict):
    import rclpy
    import yaml

    from omniguide_sim.simulator_node import SimulatorNode
    extra = tmp_path / "simulator_overrides.yaml"
    extra.write_text(yaml.safe_dump({"simulator": {"ros__parameters": overrides}}))
    rclpy.init(args=["--ros-args", "--params-file", str(CONFIG / "robot.yaml"), "--params-file",
                     str(CONFIG / "simulator.yaml"), "--params-file", str(extra)])
    try:
        node = SimulatorNode()
        try:
            return node.plant.imperfections
        finally:
            node.close()
            node.destroy_node()
    finally:
        rclpy.shutdown()


def test_a_drawn_robot_with_a_friction_patch_reaches_the_plant_exactly(tmp_path):
    from omniguide_core.platform.imperfections import FrictionPatch
    from omniguide_core.scenario.files import load_scenario
    from omniguide_core.scenario.realism import plant_imperfections, simulator_parameters
    scenario = load_scenario("experiment_line", ["plant.profile=thesis_hall", "plant.friction_patches=[[2, 1, 3, 4, 0.3]]"])
    drawn = plant_imperfections(scenario)
    assert drawn.friction_patches == (FrictionPatch(2.0, 1.0, 3.0, 4.0, 0.3),)
    assert simulator_plant_imperfections(tmp_path, simulator_parameters(scenario)) == drawn


def test_the_shipped_parameters_give_the_ideal_plant(tmp_path):
    assert simulator_plant_imperfections(tmp_path, {}) is None
