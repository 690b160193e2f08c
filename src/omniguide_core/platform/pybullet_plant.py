"""The platform world in PyBullet: a rigid 78 kg chassis on a floor, four omni wheels of our own.

PyBullet has no omni wheel. The chassis is a PyBullet rigid body (mass M, yaw inertia I_m of
Table 3.1) resting on a plane with zero chassis-floor friction, so PyBullet integrates the
Newton-Euler equations (3.7) of the chassis and keeps it on the floor. The wheels are not
PyBullet bodies: each wheel's spin omega_i follows the motor model (3.10),

    I_w omega_dot_i = k u_i - c omega_i - f_i - r T_i,

and the traction T_i the floor exerts along the wheel's driving direction is a Coulomb-limited
slip law, T_i = b s_i with |T_i| <= mu N_i, where the slip velocity s_i = r omega_i - v_i is the
rim speed minus the speed of the chassis point over the contact along the driving direction,
v = Q(delta) s_dot of (3.9). The roller (lateral) direction of an omni wheel is free. The four
tractions reach the chassis as the net body force and yaw moment Q(delta)^T T of (3.8), applied
at the centre of mass so the chassis never pitches. With a large b the slip vanishes and the
plant reduces to the rolling-without-slip model (3.22); with a small mu the wheels spin up
while the chassis lags behind, which dead reckoning cannot see.

The slip mode is stiff (the wheel's reflected inertia I_w / r^2 is 0.31 kg against b ~ 1e4
N s/m), so the wheel spin is integrated by backward Euler with the traction implicit
(:func:`~omniguide_core.platform.wheel_traction.implicit_wheel_step`); the chassis is integrated by PyBullet. The model choice is argued
in omniguide_sim/README.md.

The body's geometry and inertia come from the robot description (URDF,
:mod:`omniguide_core.platform.robot_description`): the chassis box, its centre-of-mass height, M and the
inertia diagonal are read from the URDF's ``base_link`` and built with the same PyBullet calls as
before (createMultiBody of one box, changeDynamics of the inertia), not with ``loadURDF``, whose
wheel links would be bodies of their own. A plant given no description uses the one written for
its parameters.
"""
from __future__ import annotations

import math
from types import TracebackType
from typing import Optional, Sequence, Union

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from omniguide_core.platform.imperfections import (
    ROLLER_SMOOTHING,
    LoadModel,
    PlantImperfections,
    WheelDrive,
    dead_zone,
    friction_under,
    wheel_geometry,
)
from omniguide_core.platform.kinematics import rotation, wheel_matrix_body, wrap_angle
from omniguide_core.platform.params import RobotParams
from omniguide_core.platform.robot_description import PlatformDescription, description_for
from omniguide_core.platform.wheel_traction import implicit_wheel_step_per_wheel

GRAVITY = 9.81                     # [m/s^2]
WHEEL_COUNT = 4
DEFAULT_SLIP_STIFFNESS = 1.0e4     # b [N s/m]: 1.8 N of traction (6 V) slips only 0.18 mm/s
DEFAULT_BRAKE_TORQUE = 0.5         # [Nm] per wheel: about 0.4 m/s^2 of braking (0.2 m/s to rest in 0.5 s), far below wheel lock


ArrayLike = Union[np.ndarray, Sequence[float]]


class PlantInputError(ValueError):
    """Bad input to the plant: wrong shape, NaN/inf, out of range. The message names it."""


class PlantClosedError(RuntimeError):
    """The plant was used after :meth:`PyBulletPlant.close`."""


class PlantSetupError(RuntimeError):
    """PyBullet did not take a dynamics setting the plant relies on (checked by reading it back)."""


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------

def _finite_vector(name: str, value: ArrayLike, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise PlantInputError(f"'{name}' must have shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise PlantInputError(f"'{name}' must be finite (no NaN/inf), got {array}")
    return array


def _finite_scalar(name: str, value: float, minimum: float, inclusive: bool) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise PlantInputError(f"'{name}' must be a number, got {value!r}") from exc
    too_small = number < minimum if inclusive else number <= minimum
    if not math.isfinite(number) or too_small:
        bound = ">=" if inclusive else ">"
        raise PlantInputError(f"'{name}' must be finite and {bound} {minimum:g}, got {value!r}")
    return number


# --------------------------------------------------------------------------------------------
# The plant
# --------------------------------------------------------------------------------------------

class PyBulletPlant:
    """The four-wheel omni platform in PyBullet: ground truth for the simulator (ROS-free).

    Args:
        params_true: the plant's physical parameters (the controller may be given other ones).
        floor_mu: Coulomb friction coefficient between wheels and floor (>= 0).
        physics_hz: physics rate [Hz]; ``step`` advances one period 1 / physics_hz.
        gui: open the PyBullet GUI instead of DIRECT mode.
        slip_stiffness: b [N s/m] of the slip law T = b s (> 0); any value is stable.
        brake_torque: holding torque [Nm] of each wheel's fail-safe brake, applied by
            :meth:`set_brake` (released at start).
        description: the robot description (``robot_description.parse_urdf``) the body is built
            from; it must describe ``params_true`` (M, I_m, r, L, delta). None: the one written for
            ``params_true``.
        imperfections: the platform's imperfections (:mod:`omniguide_core.platform.imperfections`:
            unequal wheels and motors, mounting errors, rolling and roller resistance, load
            transfer, a floor friction map, the driver's dead zone). None (the default): the ideal
            platform, stepped by the code path the thesis-model tests pin down.

    Ideal, the normal load on each wheel is N_i = M g / 4: the tractions act at the CoM height, so
    there is no load transfer to model (see omniguide_sim/README.md). With
    ``imperfections.com_height`` set, the ground forces act at the floor and the loads follow
    :class:`~omniguide_core.platform.imperfections.LoadModel`, from the previous step's ground force.
    """

    def __init__(self, params_true: RobotParams, floor_mu: float = 0.8, physics_hz: float = 1000.0,
                 gui: bool = False, slip_stiffness: float = DEFAULT_SLIP_STIFFNESS,
                 brake_torque: float = DEFAULT_BRAKE_TORQUE,
                 description: Optional[PlatformDescription] = None,
                 imperfections: Optional[PlantImperfections] = None) -> None:
        if not isinstance(params_true, RobotParams):
            raise PlantInputError(f"'params_true' must be a RobotParams, got {type(params_true).__name__}")
        self._params = params_true
        if description is None:
            description = description_for(params_true)
        elif not isinstance(description, PlatformDescription):
            raise PlantInputError(f"'description' must be a PlatformDescription, got {type(description).__name__}")
        elif differences := description.mismatches(params_true):
            raise PlantInputError("the robot description does not describe the plant's parameters: "
                                  + "; ".join(differences))
        self._description = description
        self._floor_mu = _finite_scalar("floor_mu", floor_mu, 0.0, inclusive=True)
        self._wheel_mu = np.full(WHEEL_COUNT, self._floor_mu)
        self._physics_hz = _finite_scalar("physics_hz", physics_hz, 0.0, inclusive=False)
        self._slip_stiffness = _finite_scalar("slip_stiffness", slip_stiffness, 0.0, inclusive=False)
        self._brake = _finite_scalar("brake_torque", brake_torque, 0.0, inclusive=True)
        self._brake_applied = False
        self._dt = 1.0 / self._physics_hz
        self._Q = wheel_matrix_body(params_true.arrangement_angle, params_true.base_radius)
        self._normal_loads = np.full(WHEEL_COUNT, params_true.mass * GRAVITY / WHEEL_COUNT)
        if imperfections is not None and not isinstance(imperfections, PlantImperfections):
            raise PlantInputError(f"'imperfections' must be PlantImperfections, got {type(imperfections).__name__}")
        self._imperfections = imperfections
        # built once: the wheel step runs every physics step, and building it costs ~20 us
        self._drive = WheelDrive.of(params_true, imperfections or PlantImperfections())
        if imperfections is not None:
            self._geometry = wheel_geometry(params_true, imperfections)
            self._Q = self._geometry.drive
            self._load_model = None if imperfections.com_height is None else \
                LoadModel(params_true.mass, self._geometry.positions, imperfections.com_height)
        self._client: Optional[BulletClient] = BulletClient(connection_mode=pybullet.GUI if gui else pybullet.DIRECT)
        try:
            self._client.setGravity(0.0, 0.0, -GRAVITY)
            self._client.setPhysicsEngineParameter(fixedTimeStep=self._dt, numSubSteps=0)
            self._floor = self._create_floor()
            self._chassis = self._create_chassis()
        except Exception:
            self.close()              # do not leak the physics server on a failed setup
            raise
        # BulletClient builds a new partial on every attribute access: bind the hot ones once.
        self._get_pose = self._client.getBasePositionAndOrientation
        self._get_velocity = self._client.getBaseVelocity
        self._euler = self._client.getEulerFromQuaternion
        self._apply_force = self._client.applyExternalForce
        self._apply_torque = self._client.applyExternalTorque
        self._step_simulation = self._client.stepSimulation
        self.reset(np.zeros(3))

    # ---- world construction ----------------------------------------------------------------

    def _create_floor(self) -> int:
        client = self._bullet()
        shape = client.createCollisionShape(pybullet.GEOM_PLANE)
        floor = client.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape)
        self._set_dynamics(floor, "lateralFriction", 0.0)
        return floor

    def _create_chassis(self) -> int:
        client = self._bullet()
        body = self._description
        shape = client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=list(body.chassis_half_extents))
        chassis = client.createMultiBody(baseMass=body.mass, baseCollisionShapeIndex=shape,
                                         baseVisualShapeIndex=self._create_chassis_visual(),
                                         basePosition=[0.0, 0.0, body.chassis_centre_height])
        # Roll/pitch inertia is irrelevant (the floor holds the chassis flat); the URDF's is a flat
        # disc's I_xx = I_yy = I_zz / 2, as good as any.
        self._set_dynamics(chassis, "localInertiaDiagonal", list(body.inertia_diagonal))
        # One setting per call: changeDynamics silently drops some when they are combined.
        for name in ("lateralFriction", "spinningFriction", "rollingFriction", "restitution",
                     "linearDamping", "angularDamping"):
            self._set_dynamics(chassis, name, 0.0)
        self._set_dynamics(chassis, "activationState", pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)
        self._check_chassis_dynamics(chassis)
        return chassis

    def _create_chassis_visual(self) -> int:
        """Box plus four wheel discs (axles radial), for the GUI only: the wheels are not bodies."""
        client = self._bullet()
        body = self._description
        half_height = body.chassis_centre_height
        shapes, radii, lengths, extents, positions, orientations = [pybullet.GEOM_BOX], [0.0], [0.0], \
            [list(body.chassis_half_extents)], [[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0, 1.0]]
        for wheel in body.wheels:
            # Wheel i sits at angle delta + i 90 deg, driving tangentially as in (3.9).
            shapes.append(pybullet.GEOM_CYLINDER)
            radii.append(wheel.radius)
            lengths.append(wheel.width)
            extents.append([0.0, 0.0, 0.0])
            positions.append([wheel.distance * math.cos(wheel.angle), wheel.distance * math.sin(wheel.angle),
                              wheel.height - half_height])
            orientations.append(client.getQuaternionFromEuler([0.0, math.pi / 2, wheel.angle]))
        return client.createVisualShapeArray(shapeTypes=shapes, radii=radii, lengths=lengths,
                                             halfExtents=extents, visualFramePositions=positions,
                                             visualFrameOrientations=orientations)

    def _set_dynamics(self, body: int, name: str, value: object) -> None:
        self._bullet().changeDynamics(body, -1, **{name: value})

    def _check_chassis_dynamics(self, chassis: int) -> None:
        info = self._bullet().getDynamicsInfo(chassis, -1)
        p = self._params
        readback = {"mass": (info[0], p.mass), "lateralFriction": (info[1], 0.0),
                    "inertia_zz": (info[2][2], p.body_inertia), "restitution": (info[5], 0.0),
                    "rollingFriction": (info[6], 0.0), "spinningFriction": (info[7], 0.0)}
        # getDynamicsInfo does not report damping: the coasting test checks that it is zero.
        for name, (got, wanted) in readback.items():
            if not math.isclose(got, wanted, rel_tol=1e-9, abs_tol=1e-12):
                raise PlantSetupError(f"PyBullet chassis '{name}' reads back {got}, expected {wanted}")

    def _bullet(self) -> BulletClient:
        if self._client is None:
            raise PlantClosedError("the plant is closed")
        return self._client

    # ---- commands ---------------------------------------------------------------------------

    def reset(self, pose: ArrayLike, wheel_angles: Optional[ArrayLike] = None) -> None:
        """Put the chassis at rest at ``pose`` (x, y, theta) [m, m, rad]; time and wheel rates to 0."""
        pose = _finite_vector("pose", pose, 3)
        angles = np.zeros(WHEEL_COUNT) if wheel_angles is None else _finite_vector("wheel_angles", wheel_angles, 4)
        client = self._bullet()
        client.resetBasePositionAndOrientation(
            self._chassis, [pose[0], pose[1], self._description.chassis_centre_height],
            client.getQuaternionFromEuler([0.0, 0.0, pose[2]]))
        client.resetBaseVelocity(self._chassis, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        self._wheel_angles = angles.copy()
        self._omega = np.zeros(WHEEL_COUNT)
        self._traction = np.zeros(WHEEL_COUNT)
        self._slip = np.zeros(WHEEL_COUNT)
        self._steps = 0
        self._normal_loads = np.full(WHEEL_COUNT, self._params.mass * GRAVITY / WHEEL_COUNT)
        self._ground_force = np.zeros(3)

    def step(self, voltages: ArrayLike, steps: int = 1) -> None:
        """Advance ``steps`` physics periods with the motor ``voltages`` [V] held (clipped to +-limit).

        A control period holds one command over its physics steps: the voltages are checked,
        clipped and put through the driver's dead zone once for all of them."""
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise PlantInputError(f"'steps' must be an integer >= 0, got {steps!r}")
        held = self._checked_voltages(voltages)
        self._bullet()
        self._advance_held(held, int(steps))

    def step_for(self, voltages: ArrayLike, duration: float) -> None:
        """Advance ``duration`` [s] (rounded to whole physics periods) with ``voltages`` held."""
        duration = _finite_scalar("duration", duration, 0.0, inclusive=True)
        self.step(voltages, int(round(duration * self._physics_hz)))

    def set_brake(self, applied: bool) -> None:
        """Apply or release the fail-safe wheel brakes (the bridge's brake line)."""
        self._brake_applied = bool(applied)

    @property
    def brake_applied(self) -> bool:
        return self._brake_applied

    def set_floor_mu(self, mu: float) -> None:
        """Change the wheel-floor friction coefficient (a slippery patch, a slip burst)."""
        self._floor_mu = _finite_scalar("mu", mu, 0.0, inclusive=True)
        self._wheel_mu = np.full(WHEEL_COUNT, self._floor_mu)

    def set_wheel_mu(self, mu: ArrayLike) -> None:
        """The friction coefficient under each wheel: one wheel on a wet patch, the others on the floor."""
        mu = _finite_vector("mu", mu, WHEEL_COUNT)
        if np.any(mu < 0.0):
            raise PlantInputError(f"'mu' must be >= 0 under every wheel, got {mu}")
        self._wheel_mu = mu

    def close(self) -> None:
        """Disconnect from PyBullet; further calls raise. Safe to call twice."""
        if self._client is not None:
            self._client.disconnect()
            self._client = None

    def __enter__(self) -> "PyBulletPlant":
        return self

    def __exit__(self, exc_type: Optional[type[BaseException]], exc: Optional[BaseException],
                 traceback: Optional[TracebackType]) -> None:
        self.close()

    def _checked_voltages(self, voltages: ArrayLike) -> np.ndarray:
        voltages = _finite_vector("voltages", voltages, WHEEL_COUNT)
        limit = self._params.voltage_limit
        return np.minimum(np.maximum(voltages, -limit), limit)

    def _advance_held(self, voltages: np.ndarray, steps: int) -> None:
        if self._imperfections is None:
            for _ in range(steps):
                self._advance(voltages)
            return
        driven = dead_zone(voltages, self._imperfections.dead_zone_v)   # what the driver passes on
        for _ in range(steps):
            self._advance_imperfect(driven)

    def _advance(self, voltages: np.ndarray) -> None:
        position, orientation = self._get_pose(self._chassis)
        linear, angular = self._get_velocity(self._chassis)
        to_world = rotation(self._euler(orientation)[2])
        twist = to_world.T @ np.array([linear[0], linear[1], angular[2]])     # (3.28)
        contact_speed = self._Q @ twist            # (3.9): r omega_i when rolling without slip
        self._omega, self._traction = implicit_wheel_step_per_wheel(
            self._omega, contact_speed, voltages, self._drive, self._dt, self._slip_stiffness,
            self._wheel_mu * self._normal_loads, self._brake if self._brake_applied else 0.0)
        self._slip = self._params.wheel_radius * self._omega - contact_speed
        self._ground_force = self._Q.T @ self._traction                     # (3.8)
        force_world = to_world @ self._ground_force                          # (3.6)
        self._apply_force(self._chassis, -1, [force_world[0], force_world[1], 0.0], position,
                          pybullet.WORLD_FRAME)
        self._apply_torque(self._chassis, -1, [0.0, 0.0, force_world[2]], pybullet.WORLD_FRAME)
        self._step_simulation()                    # clears the external forces again
        self._wheel_angles += self._omega * self._dt
        self._steps += 1

    def _advance_imperfect(self, driven: np.ndarray) -> None:
        """:meth:`_advance` for a platform with imperfections (the ideal path stays as it was);
        ``driven``: the voltages past the driver's dead zone."""
        imperfect = self._imperfections
        geometry = self._geometry
        position, orientation = self._get_pose(self._chassis)
        linear, angular = self._get_velocity(self._chassis)
        to_world = rotation(self._euler(orientation)[2])
        twist = to_world.T @ np.array([linear[0], linear[1], angular[2]])     # (3.28)
        contact_speed = geometry.drive @ twist     # along each driving direction, (3.9)
        roller_speed = geometry.roller @ twist     # along each roller axis
        if self._load_model is not None:
            self._normal_loads = self._load_model.loads(self._ground_force[:2])
        loads = self._normal_loads
        mu = self._wheel_mu
        if imperfect.friction_patches:
            contacts = np.asarray(position[:2]) + geometry.positions @ to_world[:2, :2].T
            mu = friction_under(imperfect.friction_patches, contacts, mu)
        resisting = self._brake if self._brake_applied else 0.0
        if imperfect.rolling_resistance:
            resisting = resisting + imperfect.rolling_resistance * self._drive.radius * loads
        self._omega, self._traction = implicit_wheel_step_per_wheel(
            self._omega, contact_speed, driven, self._drive, self._dt,
            self._slip_stiffness, mu * loads, resisting)
        self._slip = self._drive.radius * self._omega - contact_speed
        body_force = geometry.drive.T @ self._traction                         # (3.8)
        if imperfect.roller_friction:
            roller_force = -imperfect.roller_friction * loads * np.tanh(roller_speed / ROLLER_SMOOTHING)
            body_force = body_force + geometry.roller.T @ roller_force
        self._ground_force = body_force
        force_world = to_world @ body_force
        self._apply_force(self._chassis, -1, [force_world[0], force_world[1], 0.0], position,
                          pybullet.WORLD_FRAME)
        self._apply_torque(self._chassis, -1, [0.0, 0.0, force_world[2]], pybullet.WORLD_FRAME)
        self._step_simulation()
        self._wheel_angles += self._omega * self._dt
        self._steps += 1

    # ---- state ------------------------------------------------------------------------------

    def _heading(self) -> float:
        client = self._bullet()
        _, orientation = client.getBasePositionAndOrientation(self._chassis)
        return client.getEulerFromQuaternion(orientation)[2]

    def _body_twist(self, theta: float) -> np.ndarray:
        return rotation(theta).T @ self.world_velocity        # (3.28)

    @property
    def params(self) -> RobotParams:
        return self._params

    @property
    def description(self) -> PlatformDescription:
        """The robot description the body was built from."""
        return self._description

    @property
    def physics_period(self) -> float:
        """1 / physics_hz [s]."""
        return self._dt

    @property
    def floor_mu(self) -> float:
        return self._floor_mu

    @property
    def time(self) -> float:
        """Simulated time since the last reset [s]."""
        return self._steps * self._dt

    @property
    def pose(self) -> np.ndarray:
        """Ground-truth (x, y, theta) [m, m, rad], theta in (-pi, pi]."""
        position, _ = self._bullet().getBasePositionAndOrientation(self._chassis)
        return np.array([position[0], position[1], wrap_angle(self._heading())])

    @property
    def world_velocity(self) -> np.ndarray:
        """(x_dot, y_dot, theta_dot) in the world frame [m/s, m/s, rad/s]."""
        linear, angular = self._bullet().getBaseVelocity(self._chassis)
        return np.array([linear[0], linear[1], angular[2]])

    @property
    def body_twist(self) -> np.ndarray:
        """(x_dot_m, y_dot_m, theta_dot) in the body frame [m/s, m/s, rad/s]."""
        return self._body_twist(self._heading())

    @property
    def out_of_plane(self) -> np.ndarray:
        """(z, roll, pitch) of the chassis CoM [m, rad, rad]: should stay (h, 0, 0)."""
        client = self._bullet()
        position, orientation = client.getBasePositionAndOrientation(self._chassis)
        roll, pitch, _ = client.getEulerFromQuaternion(orientation)
        return np.array([position[2], roll, pitch])

    @property
    def wheel_angles(self) -> np.ndarray:
        """Wheel shaft angles [rad], unbounded (integrated, never wrapped)."""
        return self._wheel_angles.copy()

    @property
    def wheel_rates(self) -> np.ndarray:
        """Wheel spin rates omega_i [rad/s]."""
        return self._omega.copy()

    @property
    def traction_forces(self) -> np.ndarray:
        """T_i of the last step [N]: floor on wheel i along its driving direction, |T_i| <= mu N_i."""
        return self._traction.copy()

    @property
    def slip_velocities(self) -> np.ndarray:
        """s_i = r omega_i - v_i of the last step [m/s]: rim speed minus ground speed at the contact."""
        return self._slip.copy()

    @property
    def normal_loads(self) -> np.ndarray:
        """N_i [N] of the last step (M g / 4 each without load transfer)."""
        return self._normal_loads.copy()

    @property
    def imperfections(self) -> Optional[PlantImperfections]:
        """The platform's imperfections; None: the ideal platform."""
        return self._imperfections

    @property
    def ground_force(self) -> np.ndarray:
        """(F_x, F_y, M_z) of the last step [N, N, Nm], body frame: what the floor exerts on the
        chassis through the wheels (tractions and, with imperfections, the rollers' resistance)."""
        return self._ground_force.copy()
