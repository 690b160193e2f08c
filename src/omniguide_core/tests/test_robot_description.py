"""The robot description (URDF) against config/: read with a URDF library, not with our own parser.

urdf_parser_py (PyPI ``urdfdom-py``, the ROS URDF parser's Python implementation) reads the
shipped file; every dimension is compared with config/robot.yaml (Table 3.1) and the tag height
with config/localization.yaml. The plant built from the shipped file steps bit for bit as the
one built from the parameters.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from omniguide_core.platform.params import RobotParams, load_ros_params, platform_mapping
from omniguide_core.platform.pybullet_plant import PlantInputError, PyBulletPlant
from omniguide_core.platform.robot_description import (
    WHEEL_JOINTS,
    DescriptionError,
    parse_urdf,
    platform_urdf,
    shipped_urdf,
    urdf_for_params,
)

ROOT = Path(__file__).resolve().parents[3]
CONFIG = ROOT / "config"
SHIPPED = ROOT / "omniguide_sim" / "urdf" / "omniguide.urdf"


@pytest.fixture(scope="module")
def robot_yaml() -> dict:
    return load_ros_params(CONFIG / "robot.yaml", "omniguide_robot")


@pytest.fixture(scope="module")
def urdf():
    from urdf_parser_py.urdf import URDF  # urdfdom-py
    return URDF.from_xml_string(SHIPPED.read_bytes())


def test_shipped_file_is_the_generator_output_for_config():
    assert SHIPPED.read_text() == shipped_urdf(CONFIG), (
        "omniguide_sim/urdf/omniguide.urdf is stale: regenerate it with "
        "PYTHONPATH=src python -m omniguide_core.platform.robot_description > omniguide_sim/urdf/omniguide.urdf")


def test_chassis_mass_and_inertia_are_table_3_1(urdf, robot_yaml):
    base = urdf.link_map["base_link"]
    assert urdf.get_root() == "base_link"
    assert base.inertial.mass == robot_yaml["mass"]
    assert base.inertial.inertia.izz == robot_yaml["body_inertia"]
    assert base.inertial.inertia.ixx == base.inertial.inertia.iyy == robot_yaml["body_inertia"] / 2
    assert (base.inertial.inertia.ixy, base.inertial.inertia.ixz, base.inertial.inertia.iyz) == (0, 0, 0)
    # CoM at the centre of the collision box, whose bottom is the floor (z = 0 in base_link)
    box = base.collisions[0]
    assert box.origin.xyz[2] == box.geometry.size[2] / 2
    assert list(base.inertial.origin.xyz) == list(box.origin.xyz)


def test_four_omni_wheels_90_deg_apart_at_L_with_radius_r(urdf, robot_yaml):
    r, L = robot_yaml["wheel_radius"], robot_yaml["base_radius"]
    delta = robot_yaml["arrangement_angle"]
    wheels = [urdf.joint_map[name] for name in WHEEL_JOINTS]
    assert len([j for j in urdf.joints if j.type == "continuous"]) == 4
    for i, joint in enumerate(wheels):
        x, y, z = joint.origin.xyz
        angle = delta + i * math.pi / 2
        assert joint.type == "continuous" and joint.parent == "base_link"
        assert math.isclose(math.hypot(x, y), L, rel_tol=1e-15)
        assert abs(math.remainder(math.atan2(y, x) - angle, 2 * math.pi)) < 1e-15
        assert z == r                                     # the axle r above the floor
        assert joint.origin.rpy[2] == angle and list(joint.axis) == [1.0, 0.0, 0.0]   # radial axle
        link = urdf.link_map[joint.child]
        assert link.visuals[0].geometry.radius == r
        assert link.inertial.inertia.ixx == robot_yaml["wheel_inertia"]
    # 90 deg apart
    angles = [math.atan2(j.origin.xyz[1], j.origin.xyz[0]) for j in wheels]
    for a, b in zip(angles, angles[1:] + angles[:1]):
        assert math.isclose(math.remainder(b - a, 2 * math.pi), math.pi / 2, abs_tol=1e-12)


def test_tag_at_the_emulators_height(urdf):
    height = load_ros_params(CONFIG / "localization.yaml", "zigbee_emulator")["tag_height"]
    joint = next(j for j in urdf.joints if j.child == "zigbee_tag")
    assert joint.type == "fixed" and joint.parent == "base_link"
    assert list(joint.origin.xyz) == [0.0, 0.0, height]


def test_own_parser_reads_what_the_library_reads(robot_yaml):
    description = parse_urdf(SHIPPED.read_text())
    assert description.mismatches(RobotParams.from_mapping(platform_mapping(robot_yaml))) == []
    assert description.mass == robot_yaml["mass"]
    assert description.inertia_diagonal[2] == robot_yaml["body_inertia"]
    assert description.wheel_radius == robot_yaml["wheel_radius"]
    assert math.isclose(description.base_radius, robot_yaml["base_radius"], rel_tol=1e-15)


def test_plant_from_the_shipped_urdf_steps_bit_for_bit_as_from_parameters():
    params = RobotParams()
    with PyBulletPlant(params) as from_params, \
            PyBulletPlant(params, description=parse_urdf(SHIPPED.read_text())) as from_file:
        rng = np.random.default_rng(3)
        for plant in (from_params, from_file):
            plant.reset([0.5, -1.0, 0.2])
        for k in range(400):
            if k % 50 == 0:
                u = rng.uniform(-24.0, 24.0, 4)
            from_params.step(u)
            from_file.step(u)
        assert np.array_equal(from_params.pose, from_file.pose)
        assert np.array_equal(from_params.world_velocity, from_file.world_velocity)
        assert np.array_equal(from_params.wheel_rates, from_file.wheel_rates)
        # the chassis rests on the floor at the URDF's CoM height (less the contact's 0.01 mm)
        assert abs(from_file.out_of_plane[0] - from_file.description.chassis_centre_height) < 1e-4


def test_a_true_plant_that_differs_gets_a_description_of_its_own():
    shipped = SHIPPED.read_text()
    assert urdf_for_params(shipped, RobotParams()) == (shipped, [])
    heavier = RobotParams(mass=90.0, body_inertia=8.1)
    text, differences = urdf_for_params(shipped, heavier)
    assert any(d.startswith("mass") for d in differences) and any(d.startswith("body_inertia") for d in differences)
    assert parse_urdf(text).mismatches(heavier) == []
    assert parse_urdf(text).tag_height == parse_urdf(shipped).tag_height


def test_plant_refuses_a_description_of_another_robot():
    with pytest.raises(PlantInputError, match="mass"):
        PyBulletPlant(RobotParams(mass=90.0), description=parse_urdf(SHIPPED.read_text()))


@pytest.mark.parametrize("text, match", [
    ("not xml <", "not valid XML"),
    ("<robt/>", "not <robot>"),
    ("<robot name='x'/>", "no link 'base_link'"),
])
def test_bad_urdf_is_refused_with_a_reason(text, match):
    with pytest.raises(DescriptionError, match=match):
        parse_urdf(text)


def test_bad_urdf_values_are_refused():
    text = platform_urdf(RobotParams())
    with pytest.raises(DescriptionError, match="finite"):
        parse_urdf(text.replace('<mass value="78.0" />', '<mass value="nan" />'))
    with pytest.raises(DescriptionError, match="no joint 'wheel_3'"):
        parse_urdf(text.replace('name="wheel_3"', 'name="wheel_x"'))
    with pytest.raises(DescriptionError, match="tag_height"):
        platform_urdf(RobotParams(), tag_height=-1.0)


def test_installed_share_holds_the_shipped_file():
    ament = pytest.importorskip("ament_index_python.packages")
    try:
        share = Path(ament.get_package_share_directory("omniguide_sim"))
    except ament.PackageNotFoundError:
        pytest.skip("the workspace is not built (no omniguide_sim in the ament index)")
    assert (share / "urdf" / "omniguide.urdf").read_text() == SHIPPED.read_text()
