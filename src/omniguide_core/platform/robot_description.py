"""The platform's robot description (URDF), once: written from Table 3.1, read back for PyBullet.

One description serves the simulator (its PyBullet body: :class:`omniguide_core.platform.pybullet_plant.PyBulletPlant`
builds the chassis from :func:`parse_urdf`) and the viewers (the simulator publishes the text on
``/robot_description``, as robot_state_publisher does). :func:`platform_urdf` writes it from the
platform's parameters (config/robot.yaml) and the ZigBee tag's height (config/localization.yaml),
so no number of Table 3.1 is typed into the URDF by hand; the shipped file
``omniguide_sim/urdf/omniguide.urdf`` is its output for the shipped config (a test keeps the two
equal, and regenerates it with ``python -m omniguide_core.platform.robot_description``).

The model:

* ``base_link``: the frame the graph's poses name (map -> base_link), on the floor under the
  platform's centre, x forward. Its inertial is the whole platform's of Table 3.1 (M, and I_m
  about the vertical axis; the roll/pitch inertia I_m / 2 of a flat disc, irrelevant since the
  floor holds the chassis flat), at the chassis box's centre, where the plant applies the
  tractions (no pitching moment by construction). The box is the plant's collision shape: its
  bottom rests on the floor.
* ``wheel_1`` .. ``wheel_4`` (continuous joints of the same names as /wheel_states): wheel i at
  angle delta + (i - 1) 90 deg, its centre at distance L from the centre and r above the floor,
  the axle radial (joint axis x of the joint frame), driving tangentially as in (3.9). Visual
  only (the plant's wheels are not bodies: see pybullet_plant). The inertial's axle moment is
  Table 3.1's I_w; Table 3.1 gives no wheel mass, so the link carries the uniform disc's
  2 I_w / r^2, which nothing in the workspace uses.
* ``zigbee_tag`` (fixed joint): the tag at its height above the floor, on a mast.

The URDF writes every float with ``repr`` so that parsing it back gives the same doubles: a plant
built from the description steps bit for bit as one built from the parameters.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from omniguide_core.platform.params import ParameterError, RobotParams, load_robot_params, load_ros_params

ROBOT_NAME = "omniguide"
BASE_LINK = "base_link"
TAG_LINK = "zigbee_tag"
WHEEL_JOINTS = ("wheel_1", "wheel_2", "wheel_3", "wheel_4")   # omniguide_ros.convert.WHEEL_NAMES
# The description's own geometry (not in Table 3.1): the chassis box the plant collides with, and
# what only a viewer sees.
CHASSIS_HALF_EXTENTS = (0.25, 0.25, 0.15)   # [m]; only the height matters to the plant
WHEEL_WIDTH = 0.04                          # [m], visual
TAG_RADIUS = 0.03                           # [m], visual
MAST_RADIUS = 0.01                          # [m], visual
DEFAULT_TAG_HEIGHT = 1.0                    # [m], config/localization.yaml's zigbee_emulator


class DescriptionError(ValueError):
    """A URDF that is not a description of this platform; the message names what is wrong."""


@dataclass(frozen=True)
class WheelDescription:
    joint: str
    angle: float          # [rad] of the wheel centre about base_link's z: delta + (i - 1) pi / 2
    distance: float       # [m] centre to wheel centre, L
    height: float         # [m] of the wheel centre above the floor (the axle), r
    radius: float         # [m] r
    width: float          # [m]
    axle_inertia: float   # [kg m^2] I_w


@dataclass(frozen=True)
class PlatformDescription:
    """What the plant and the tests read from a URDF (SI units)."""

    mass: float                                        # M [kg]
    inertia_diagonal: tuple[float, float, float]       # (I_xx, I_yy, I_zz = I_m) [kg m^2]
    chassis_half_extents: tuple[float, float, float]   # [m]
    chassis_centre_height: float                       # [m] of the box centre (= CoM) above the floor
    wheels: tuple[WheelDescription, ...]
    tag_height: float                                  # [m]

    @property
    def wheel_radius(self) -> float:
        return self.wheels[0].radius

    @property
    def base_radius(self) -> float:
        return self.wheels[0].distance

    @property
    def arrangement_angle(self) -> float:
        return self.wheels[0].angle

    def mismatches(self, params: RobotParams, rel_tol: float = 1e-12) -> list[str]:
        """What of this description differs from ``params`` (Table 3.1), as 'name: urdf vs params'."""
        found = []

        def check(name: str, got: float, wanted: float) -> None:
            if not math.isclose(got, wanted, rel_tol=rel_tol, abs_tol=1e-15):
                found.append(f"{name}: {got!r} in the URDF, {wanted!r} in the parameters")

        check("mass", self.mass, params.mass)
        check("body_inertia", self.inertia_diagonal[2], params.body_inertia)
        for i, wheel in enumerate(self.wheels):
            check(f"{wheel.joint} radius", wheel.radius, params.wheel_radius)
            check(f"{wheel.joint} height", wheel.height, params.wheel_radius)
            check(f"{wheel.joint} distance", wheel.distance, params.base_radius)
            check(f"{wheel.joint} axle inertia", wheel.axle_inertia, params.wheel_inertia)
            wanted = params.arrangement_angle + i * math.pi / 2
            if abs(math.remainder(wheel.angle - wanted, 2 * math.pi)) > 1e-12:
                found.append(f"{wheel.joint} angle: {wheel.angle!r} in the URDF, {wanted!r} from arrangement_angle")
        return found


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------

def _f(value: float) -> str:
    return repr(float(value))


def _xyz(*values: float) -> str:
    return " ".join(_f(v) for v in values)


def _inertial(parent: ET.Element, mass: float, diagonal: tuple[float, float, float],
              origin_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    inertial = ET.SubElement(parent, "inertial")
    ET.SubElement(inertial, "origin", xyz=_xyz(*origin_xyz), rpy="0.0 0.0 0.0")
    ET.SubElement(inertial, "mass", value=_f(mass))
    ET.SubElement(inertial, "inertia", ixx=_f(diagonal[0]), ixy="0.0", ixz="0.0",
                  iyy=_f(diagonal[1]), iyz="0.0", izz=_f(diagonal[2]))


def _geometry(parent: ET.Element, tag: str, shape: str, origin_xyz, origin_rpy=(0.0, 0.0, 0.0),
              material: Optional[str] = None, **attributes: str) -> None:
    element = ET.SubElement(parent, tag)
    ET.SubElement(element, "origin", xyz=_xyz(*origin_xyz), rpy=_xyz(*origin_rpy))
    ET.SubElement(ET.SubElement(element, "geometry"), shape, **attributes)
    if material is not None:
        ET.SubElement(element, "material", name=material)


def platform_urdf(params: RobotParams, tag_height: float = DEFAULT_TAG_HEIGHT) -> str:
    """The URDF of the platform with ``params`` (Table 3.1) and the tag ``tag_height`` above the floor."""
    if not isinstance(params, RobotParams):
        raise DescriptionError(f"'params' must be a RobotParams, got {type(params).__name__}")
    if not (isinstance(tag_height, (int, float)) and math.isfinite(tag_height) and tag_height > 0):
        raise DescriptionError(f"'tag_height' must be a finite number > 0, got {tag_height!r}")
    hx, hy, hz = CHASSIS_HALF_EXTENTS
    robot = ET.Element("robot", name=ROBOT_NAME)
    for name, rgba in (("chassis", "0.75 0.75 0.78 1.0"), ("wheel", "0.15 0.15 0.15 1.0"),
                       ("tag", "0.95 0.55 0.1 1.0")):
        ET.SubElement(ET.SubElement(robot, "material", name=name), "color", rgba=rgba)

    base = ET.SubElement(robot, "link", name=BASE_LINK)
    _inertial(base, params.mass, (params.body_inertia / 2, params.body_inertia / 2, params.body_inertia),
              (0.0, 0.0, hz))
    box = {"size": _xyz(2 * hx, 2 * hy, 2 * hz)}
    _geometry(base, "visual", "box", (0.0, 0.0, hz), material="chassis", **box)
    _geometry(base, "collision", "box", (0.0, 0.0, hz), **box)

    r = params.wheel_radius
    disc_mass = 2.0 * params.wheel_inertia / (r * r)
    for i, joint_name in enumerate(WHEEL_JOINTS):
        angle = params.arrangement_angle + i * math.pi / 2
        link = ET.SubElement(robot, "link", name=f"{joint_name}_link")
        _inertial(link, disc_mass, (params.wheel_inertia, params.wheel_inertia / 2, params.wheel_inertia / 2))
        # The cylinder's axis is its z: turned onto the joint frame's x, the radial axle.
        _geometry(link, "visual", "cylinder", (0.0, 0.0, 0.0), (0.0, math.pi / 2, 0.0), material="wheel",
                  radius=_f(r), length=_f(WHEEL_WIDTH))
        joint = ET.SubElement(robot, "joint", name=joint_name, type="continuous")
        ET.SubElement(joint, "parent", link=BASE_LINK)
        ET.SubElement(joint, "child", link=f"{joint_name}_link")
        ET.SubElement(joint, "origin", xyz=_xyz(params.base_radius * math.cos(angle),
                                                params.base_radius * math.sin(angle), r),
                      rpy=_xyz(0.0, 0.0, angle))
        ET.SubElement(joint, "axis", xyz="1.0 0.0 0.0")

    tag = ET.SubElement(robot, "link", name=TAG_LINK)
    _geometry(tag, "visual", "sphere", (0.0, 0.0, 0.0), material="tag", radius=_f(TAG_RADIUS))
    mast = float(tag_height) - 2 * hz
    if mast > 0:
        _geometry(tag, "visual", "cylinder", (0.0, 0.0, -mast / 2), material="tag",
                  radius=_f(MAST_RADIUS), length=_f(mast))
    joint = ET.SubElement(robot, "joint", name=f"{TAG_LINK}_joint", type="fixed")
    ET.SubElement(joint, "parent", link=BASE_LINK)
    ET.SubElement(joint, "child", link=TAG_LINK)
    ET.SubElement(joint, "origin", xyz=_xyz(0.0, 0.0, tag_height), rpy="0.0 0.0 0.0")

    ET.indent(robot, space="  ")
    header = ("<?xml version=\"1.0\"?>\n"
              "<!-- The OmniGuide platform (Table 3.1), written by omniguide_core.platform.robot_description from\n"
              "     config/robot.yaml and config/localization.yaml: do not edit by hand; regenerate with\n"
              "     python -m omniguide_core.platform.robot_description > omniguide_sim/urdf/omniguide.urdf -->\n")
    return header + ET.tostring(robot, encoding="unicode") + "\n"


def shipped_urdf(config_dir: Path) -> str:
    """The URDF for the shipped config: robot.yaml's platform, localization.yaml's tag height."""
    params = load_robot_params(Path(config_dir) / "robot.yaml")
    emulator = load_ros_params(Path(config_dir) / "localization.yaml", "zigbee_emulator")
    return platform_urdf(params, float(emulator["tag_height"]))


# --------------------------------------------------------------------------------------------
# Reading (xml.etree: the plant needs no URDF library; the test checks with urdf_parser_py)
# --------------------------------------------------------------------------------------------

def _floats(element: Optional[ET.Element], attribute: str, count: int, where: str,
            default: Optional[str] = None) -> tuple[float, ...]:
    text = element.get(attribute, default) if element is not None else default
    if text is None:
        raise DescriptionError(f"{where}: no '{attribute}'")
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError as exc:
        raise DescriptionError(f"{where}: '{attribute}' is not numbers: {text!r}") from exc
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise DescriptionError(f"{where}: '{attribute}' must be {count} finite numbers, got {text!r}")
    return values


def _origin(parent: ET.Element, where: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    origin = parent.find("origin")
    return (_floats(origin, "xyz", 3, where, "0 0 0"), _floats(origin, "rpy", 3, where, "0 0 0"))


def _single(root: ET.Element, path: str, where: str) -> ET.Element:
    found = root.findall(path)
    if len(found) != 1:
        raise DescriptionError(f"{where}: expected one {path}, found {len(found)}")
    return found[0]


def parse_urdf(text: str) -> PlatformDescription:
    """Read the platform back from a URDF written by :func:`platform_urdf` (or an equivalent one)."""
    try:
        robot = ET.fromstring(text)
    except ET.ParseError as exc:
        raise DescriptionError(f"not valid XML: {exc}") from exc
    if robot.tag != "robot":
        raise DescriptionError(f"the root element is <{robot.tag}>, not <robot>")
    links = {link.get("name"): link for link in robot.findall("link")}
    joints = {joint.get("name"): joint for joint in robot.findall("joint")}
    if BASE_LINK not in links:
        raise DescriptionError(f"no link '{BASE_LINK}'")
    base = links[BASE_LINK]
    where = f"link '{BASE_LINK}'"
    inertial = _single(base, "inertial", where)
    mass = _floats(_single(inertial, "mass", where), "value", 1, where)[0]
    inertia = _single(inertial, "inertia", where)
    diagonal = tuple(_floats(inertia, name, 1, where)[0] for name in ("ixx", "iyy", "izz"))
    off_diagonal = [_floats(inertia, name, 1, where, "0")[0] for name in ("ixy", "ixz", "iyz")]
    if any(off_diagonal):
        raise DescriptionError(f"{where}: the inertia must be diagonal in base_link, got {off_diagonal}")
    com_xyz, com_rpy = _origin(inertial, where + " inertial")
    collision = _single(base, "collision", where)
    box = collision.find("geometry/box")
    if box is None:
        raise DescriptionError(f"{where}: the collision geometry must be a box")
    size = _floats(box, "size", 3, where + " collision box")
    box_xyz, box_rpy = _origin(collision, where + " collision")
    half_extents = tuple(s / 2 for s in size)
    if any(box_rpy) or box_xyz[:2] != (0.0, 0.0) or box_xyz[2] != half_extents[2]:
        raise DescriptionError(f"{where}: the collision box must be upright, centred over base_link and "
                               f"rest on the floor (origin z = half its height), got xyz {box_xyz} rpy {box_rpy}")
    if com_xyz != box_xyz or any(com_rpy):
        raise DescriptionError(f"{where}: the centre of mass must be the box's centre {box_xyz} "
                               f"(the tractions act there), got {com_xyz}")

    wheels = []
    for name in WHEEL_JOINTS:
        if name not in joints:
            raise DescriptionError(f"no joint '{name}'")
        joint = joints[name]
        where = f"joint '{name}'"
        if joint.get("type") != "continuous":
            raise DescriptionError(f"{where}: must be continuous, got {joint.get('type')!r}")
        if _single(joint, "parent", where).get("link") != BASE_LINK:
            raise DescriptionError(f"{where}: its parent must be '{BASE_LINK}'")
        child_name = _single(joint, "child", where).get("link")
        if child_name not in links:
            raise DescriptionError(f"{where}: no child link '{child_name}'")
        xyz, rpy = _origin(joint, where)
        if _floats(joint.find("axis"), "xyz", 3, where, "1 0 0") != (1.0, 0.0, 0.0):
            raise DescriptionError(f"{where}: the axle must be the joint frame's x (radial)")
        distance = math.hypot(xyz[0], xyz[1])
        angle = math.atan2(xyz[1], xyz[0])
        if rpy[:2] != (0.0, 0.0) or abs(math.remainder(rpy[2] - angle, 2 * math.pi)) > 1e-9:
            raise DescriptionError(f"{where}: the joint frame must face radially out (rpy 0 0 {angle}), got {rpy}")
        child = links[child_name]
        cylinder = child.find("visual/geometry/cylinder")
        if cylinder is None:
            raise DescriptionError(f"link '{child_name}': the visual must be a cylinder")
        wheel_inertial = _single(child, "inertial", f"link '{child_name}'")
        axle_inertia = _floats(_single(wheel_inertial, "inertia", f"link '{child_name}'"), "ixx", 1,
                               f"link '{child_name}'")[0]
        wheels.append(WheelDescription(
            joint=name, angle=angle, distance=distance, height=xyz[2],
            radius=_floats(cylinder, "radius", 1, f"link '{child_name}'")[0],
            width=_floats(cylinder, "length", 1, f"link '{child_name}'")[0], axle_inertia=axle_inertia))

    tag_joint = next((j for j in joints.values() if _child(j) == TAG_LINK), None)
    if tag_joint is None or TAG_LINK not in links:
        raise DescriptionError(f"no link '{TAG_LINK}' on a joint")
    tag_xyz, _ = _origin(tag_joint, f"joint '{tag_joint.get('name')}'")
    description = PlatformDescription(mass=mass, inertia_diagonal=diagonal,  # type: ignore[arg-type]
                                      chassis_half_extents=half_extents,  # type: ignore[arg-type]
                                      chassis_centre_height=box_xyz[2], wheels=tuple(wheels),
                                      tag_height=tag_xyz[2])
    for value, name in ((mass, "mass"), (min(diagonal), "inertia"), (min(half_extents), "box size"),
                        (min(w.radius for w in wheels), "wheel radius")):
        if not value > 0:
            raise DescriptionError(f"the {name} must be > 0, got {value}")
    return description


def _child(joint: ET.Element) -> Optional[str]:
    child = joint.find("child")
    return None if child is None else child.get("link")


def description_for(params: RobotParams, tag_height: float = DEFAULT_TAG_HEIGHT) -> PlatformDescription:
    """The description of the platform with ``params``: :func:`parse_urdf` of :func:`platform_urdf`."""
    return parse_urdf(platform_urdf(params, tag_height))


def urdf_for_params(urdf_text: str, params: RobotParams) -> tuple[str, list[str]]:
    """``urdf_text`` if it describes ``params``; else the URDF written for ``params`` with the
    text's tag height (a scenario's true plant differs from the shipped one). Returns the text and
    what differed (empty when the given text is kept)."""
    description = parse_urdf(urdf_text)
    differences = description.mismatches(params)
    if not differences:
        return urdf_text, []
    return platform_urdf(params, description.tag_height), differences


def main(argv: Optional[list[str]] = None) -> int:
    """Print the shipped URDF (config/ of the workspace, or the directory given)."""
    import sys
    args = sys.argv[1:] if argv is None else argv
    config = Path(args[0]) if args else Path(__file__).resolve().parents[2] / "config"
    try:
        sys.stdout.write(shipped_urdf(config))
    except (ParameterError, OSError, KeyError) as exc:
        print(f"robot_description: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
