"""The platform's imperfections (issue 14): each changes what its physics says, by numbers derived
by hand, and nothing when it is ideal.

The straight-line cases drive the robot of Table 3.1 (delta = 0) along body x with u = (0, -V, 0, V):
wheels 2 and 4 (at y = +-L) drive, wheels 1 and 3 (at x = +-L) roll on their rollers. In steady
state with rolling, the ideal plant transmits no traction at all (the chassis has no drag), so the
rim speed of a driven wheel is its free speed r k V / c = v0.

A 1 % error on wheel 4 (first order in eps, b -> infinity, Coriolis terms of second order):
the yaw moment balance L sum T_i = 0 with T_i = (k_i u_i - c_i omega_i) / r_i and
omega_i = v_i / r_i gives, for
* radius r_4 = r (1 + eps):  -4 c L w / r^2 + eps k V / r = 0   ->  w = +eps v0 / (4 L),
* gain   k_4 = k (1 + eps):   the same                          ->  w = +eps v0 / (4 L),
* viscous c_4 = c (1 + eps):  -4 c L w / r^2 - eps c v0 / r^2 = 0  ->  w = -eps v0 / (4 L).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from omniguide_core.localization.dead_reckoning import DeadReckoner
from omniguide_core.platform.imperfections import (
    GRAVITY,
    FrictionPatch,
    ImperfectionError,
    LoadModel,
    PlantImperfections,
    WheelDrive,
    dead_zone,
    friction_under,
    wheel_geometry,
)
from omniguide_core.platform.kinematics import wheel_matrix_body
from omniguide_core.platform.motor import brake_torque, drive_torque
from omniguide_core.platform.params import RobotParams
from omniguide_core.platform.pybullet_plant import PyBulletPlant
from omniguide_core.platform.realism import PLANT_PROFILES, THESIS_HALL, PlantRealism
from omniguide_core.platform.wheel_traction import implicit_wheel_step

NOMINAL = RobotParams()
L, R, K, C = NOMINAL.base_radius, NOMINAL.wheel_radius, NOMINAL.motor_gain, NOMINAL.viscous_friction
EPS = 0.01
STEADY_HZ = 250.0     # steady states do not depend on the (implicit) wheel step; 4x fewer steps


def straight(volts: float) -> np.ndarray:
    return np.array([0.0, -volts, 0.0, volts])


def free_speed(volts: float) -> float:
    """v0 = r k V / c: the rim speed of a driven wheel that transmits no traction [m/s]."""
    return R * K * volts / C


def steady_yaw_rate(imperfections: PlantImperfections | None, volts: float = 6.0, settle_s: float = 35.0,
                    window_s: float = 5.0, reckoner: DeadReckoner | None = None):
    """Heading rate over the last ``window_s`` after ``settle_s`` (8.6 yaw time constants of
    I / (4 c L^2 / r^2) = 2.7 s); the dead-reckoned heading rate beside it if ``reckoner``."""
    with PyBulletPlant(NOMINAL, physics_hz=STEADY_HZ, imperfections=imperfections) as world:
        steps = int(round(settle_s / world.physics_period))
        for _ in range(steps):
            world.step(straight(volts))
            if reckoner is not None:
                reckoner.update(world.wheel_rates, world.physics_period)
        heading, odom_heading = world.pose[2], reckoner.pose[2] if reckoner else 0.0
        for _ in range(int(round(window_s / world.physics_period))):
            world.step(straight(volts))
            if reckoner is not None:
                reckoner.update(world.wheel_rates, world.physics_period)
        odom_rate = (reckoner.pose[2] - odom_heading) / window_s if reckoner else None
        return (world.pose[2] - heading) / window_s, odom_rate, world.body_twist


# ------------------------------------------------------------------ ideal means ideal

def test_ideal_imperfections_step_the_plant_exactly_as_the_ideal_path():
    params = NOMINAL.with_overrides(coulomb_friction=0.01, arrangement_angle=0.3)
    U = np.array([6.0, -24.0, 3.0, 24.0])
    results = []
    for imperfections in (None, PlantImperfections()):
        with PyBulletPlant(params, floor_mu=0.05, imperfections=imperfections) as world:   # slips at 24 V
            world.reset([0.3, -0.2, 0.7])
            world.step_for(U, 1.5)
            world.step_for(-U, 1.5)
            world.set_brake(True)
            world.step_for(np.zeros(4), 0.5)
            results.append(np.concatenate([world.pose, world.world_velocity, world.wheel_rates, world.wheel_angles,
                                           world.traction_forces, world.normal_loads]))
    np.testing.assert_array_equal(results[0], results[1])


@pytest.mark.parametrize("profile", ["ideal", "thesis_hall"])
def test_a_held_command_over_n_steps_is_n_single_steps_to_the_bit(profile):
    # step(u, n) checks, clips and dead-zones u once for its n physics steps (the simulator's
    # control period): the physics must be exactly that of n calls of step(u)
    imperfections = None if profile == "ideal" else PLANT_PROFILES[profile].draw(np.random.default_rng(3))
    commands = [np.array([6.0, -24.0, 3.0, 24.0]), np.array([0.1, -0.3, 30.0, -5.0]), np.zeros(4)]
    results = []
    for batched in (False, True):
        with PyBulletPlant(NOMINAL, floor_mu=0.3, imperfections=imperfections) as world:
            world.reset([0.3, -0.2, 0.7])
            for k in range(60):
                u = commands[k % 3]
                if batched:
                    world.step(u, 10)
                else:
                    for _ in range(10):
                        world.step(u)
            results.append(np.concatenate([world.pose, world.world_velocity, world.wheel_rates, world.wheel_angles,
                                           world.traction_forces, world.slip_velocities, world.normal_loads,
                                           [world.time]]))
    assert results[1][-1] == pytest.approx(0.6)
    np.testing.assert_array_equal(results[0], results[1])


def test_the_nominal_wheel_drive_is_the_thesis_motor_model_to_the_bit():
    # implicit_wheel_step (identical wheels) is the per-wheel step on WheelDrive.of(params): the
    # ideal plant stays what it was only if these torques are motor.py's (3.10) exactly
    omega = np.array([1.0, -2.0, 0.5, 3.0, 1e-4, -3e-4, 0.0])
    voltage = np.array([24.0, -12.0, 3.0, 0.0, 0.1, -0.2, 5.0])
    params = NOMINAL.with_overrides(coulomb_friction=0.02)
    drive = WheelDrive.of(params)
    for i in range(0, len(omega) - 3):
        w, u = omega[i:i + 4], voltage[i:i + 4]
        np.testing.assert_array_equal(drive.torque(u, w), drive_torque(u, w, params))
        np.testing.assert_array_equal(0.5 * np.tanh(w / drive.smoothing), brake_torque(w, 0.5, params.coulomb_smoothing))
    limit = np.full(4, 2.0)
    step = implicit_wheel_step(omega[:4], np.array([0.05, -0.1, 0.0, 0.2]), voltage[:4], params, 1e-3, 1e4, limit, 0.5)
    assert np.all(np.abs(step[1]) <= limit)


def test_ideal_profile_draws_the_ideal_platform_and_the_geometry_is_the_thesis_q():
    assert PLANT_PROFILES["ideal"].draw(np.random.default_rng(7)) == PlantImperfections()
    geometry = wheel_geometry(NOMINAL.with_overrides(arrangement_angle=0.3))
    np.testing.assert_array_equal(geometry.drive, wheel_matrix_body(0.3, L))


# ------------------------------------------------------------------ unequal wheels and motors

def test_a_one_percent_larger_wheel_yaws_a_straight_robot_at_eps_v0_over_4l_and_odometry_cannot_see_it():
    reckoner = DeadReckoner(NOMINAL)
    rate, odom_rate, twist = steady_yaw_rate(PlantImperfections(radius_error=(0.0, 0.0, 0.0, EPS)), reckoner=reckoner)
    expected = EPS * free_speed(6.0) / (4 * L)                  # 1.758e-3 rad/s
    assert rate == pytest.approx(expected, rel=0.015)           # 0.994 of it: the O(eps) remainder
    # (2.14) with the nominal radius reads wheel 4 as 1 % slow, exactly what the yaw needs: it
    # sees a straight run while the robot turns (|w_odom| < 5 % of w).
    assert abs(odom_rate) < 0.05 * expected
    ideal_rate, _, _ = steady_yaw_rate(None, settle_s=5.0, window_s=5.0)
    assert abs(ideal_rate) < 1e-3 * expected         # PyBullet's contact rounding at 250 Hz: 8.5e-7 rad/s seen


@pytest.mark.parametrize("field, sign", [("gain_error", +1.0), ("viscous_error", -1.0)])
def test_a_one_percent_motor_difference_yaws_at_plus_minus_eps_v0_over_4l(field, sign):
    errors = {field: (0.0, 0.0, 0.0, EPS)}
    reckoner = DeadReckoner(NOMINAL)
    rate, odom_rate, _ = steady_yaw_rate(PlantImperfections(**errors), reckoner=reckoner)
    expected = sign * EPS * free_speed(6.0) / (4 * L)
    assert rate == pytest.approx(expected, rel=0.015)           # gain 1.000, viscous 0.992 of it
    assert odom_rate == pytest.approx(rate, rel=0.01)           # equal wheels: odometry sees this turn


def test_coulomb_friction_per_wheel_slows_the_driven_wheels_by_f_over_c():
    # Steady and traction-free: k V - c omega - f = 0 on each driven wheel, so v = r (k V - f) / c.
    volts, f = 6.0, 0.02
    with PyBulletPlant(NOMINAL, physics_hz=STEADY_HZ, imperfections=PlantImperfections(coulomb_nm=(0.0, f, 0.0, f))) as world:
        world.step_for(straight(volts), 35.0)
        speed = world.body_twist[0]
    assert speed == pytest.approx(R * (K * volts - f) / C, rel=2e-3)     # 0.142 against 0.183 ideal


# ------------------------------------------------------------------ resistances and the dead zone

@pytest.mark.parametrize("field", ["rolling_resistance", "roller_friction"])
def test_rolling_and_roller_resistance_cost_r_c_n_at_the_driven_wheels(field):
    """Rolling resistance: each driven wheel loses r C_rr N (wheels 1 and 3 do not spin).
    Roller friction: wheels 1 and 3 slide along their roller axes at v, 2 C_lat N of drag that the
    two driven wheels carry, C_lat N each. Either way v = r (k V - r C N) / c with N = M g / 4."""
    volts, coefficient = 24.0, 0.01
    N = NOMINAL.mass * GRAVITY / 4
    with PyBulletPlant(NOMINAL, physics_hz=STEADY_HZ, imperfections=PlantImperfections(**{field: coefficient})) as world:
        world.step_for(straight(volts), 35.0)
        speed = world.body_twist[0]
    assert speed == pytest.approx(R * (K * volts - R * coefficient * N) / C, rel=2e-3)   # 0.632 against 0.731


def test_the_dead_zone_eats_its_width_and_holds_a_small_command():
    np.testing.assert_array_equal(dead_zone(np.array([-1.0, -0.2, 0.0, 0.1, 0.5]), 0.2), [-0.8, 0.0, 0.0, 0.0, 0.3])
    width = 0.5
    with PyBulletPlant(NOMINAL, physics_hz=STEADY_HZ, imperfections=PlantImperfections(dead_zone_v=width)) as world:
        world.step_for(straight(0.4), 2.0)
        # no torque: only PyBullet's contact rounding moves it (1e-21 m/s seen)
        assert np.max(np.abs(world.world_velocity)) < 1e-12 and np.max(np.abs(world.wheel_rates)) < 1e-12
        world.step_for(straight(6.0), 35.0)
        speed = world.body_twist[0]
    assert speed == pytest.approx(free_speed(6.0 - width), rel=2e-3)


# ------------------------------------------------------------------ mounting

def test_mounting_errors_move_the_rows_of_q_as_derived_by_hand():
    angle, radial, yaw = 0.01, 0.002, 0.02
    geometry = wheel_geometry(NOMINAL, PlantImperfections(mount_angle_error=(angle, 0, 0, 0),
                                                          mount_radius_error=(0, radial, 0, 0),
                                                          axle_yaw_error=(0, 0, yaw, 0)))
    nominal = wheel_matrix_body(0.0, L)
    # wheel 1 slid along its circle by `angle`: p = L (cos a, sin a), d = (-sin a, cos a), arm L
    np.testing.assert_allclose(geometry.drive[0], [-math.sin(angle), math.cos(angle), L], atol=1e-15)
    # wheel 2 (p = (0, L), d = (-1, 0)) moved out by `radial`: arm L + radial
    np.testing.assert_allclose(geometry.drive[1], [-1.0, 0.0, L + radial], atol=1e-15)
    # wheel 3 (p = (-L, 0)) turned by `yaw`: d = (sin y, -cos y), arm p x d = L cos y
    np.testing.assert_allclose(geometry.drive[2], [math.sin(yaw), -math.cos(yaw), L * math.cos(yaw)], atol=1e-15)
    np.testing.assert_allclose(geometry.drive[3], nominal[3], atol=1e-15)
    # the roller axis of wheel 3 is its turned axle (radial): e = (-cos y, -sin y), arm p x e = L sin y
    np.testing.assert_allclose(geometry.roller[2], [-math.cos(yaw), -math.sin(yaw), L * math.sin(yaw)], atol=1e-15)


def test_a_plant_with_mounting_errors_rolls_its_wheels_where_they_are():
    errors = PlantImperfections(mount_angle_error=(0.01, -0.005, 0.0, 0.008), axle_yaw_error=(0.0, 0.01, -0.01, 0.0))
    moved = wheel_geometry(NOMINAL, errors).drive
    with PyBulletPlant(NOMINAL, imperfections=errors) as world, PyBulletPlant(NOMINAL) as ideal:
        for plant in (world, ideal):
            plant.step_for(np.array([6.0, -3.0, 2.0, 5.0]), 5.0)
        rim = R * world.wheel_rates
        np.testing.assert_allclose(rim, moved @ world.body_twist, atol=2e-4)        # T / b of slip, 1.8e-4
        assert np.max(np.abs(rim - wheel_matrix_body(0.0, L) @ world.body_twist)) > 5e-4     # 0.94 mm/s
        assert np.linalg.norm(world.pose[:2] - ideal.pose[:2]) > 1e-3


# ------------------------------------------------------------------ load transfer

def test_load_transfer_is_m_a_h_over_the_wheelbase():
    h, accel = 0.4, 0.3
    geometry = wheel_geometry(NOMINAL)
    model = LoadModel(NOMINAL.mass, geometry.positions, h)
    M = NOMINAL.mass
    transfer = M * accel * h / (2 * L)          # wheelbase 2 L: 36 N of 191 N
    np.testing.assert_allclose(model.loads(np.array([M * accel, 0.0])),
                               M * GRAVITY / 4 + np.array([-transfer, 0.0, transfer, 0.0]), rtol=1e-12)
    np.testing.assert_allclose(model.loads(np.array([0.0, -M * accel])),
                               M * GRAVITY / 4 + np.array([0.0, transfer, 0.0, -transfer]), rtol=1e-12)
    np.testing.assert_allclose(model.loads(np.zeros(2)), M * GRAVITY / 4, rtol=1e-12)


def test_the_plant_moves_load_to_the_wheel_behind_the_acceleration():
    """Along body x from rest at 24 V: wheel 3 (at x = -L) gains M a h / (2 L), wheel 1 loses it,
    with a the chassis acceleration (here from the velocity over one step)."""
    h = 0.4
    with PyBulletPlant(NOMINAL, imperfections=PlantImperfections(com_height=h)) as world:
        world.step_for(straight(24.0), 0.5)
        v_before = world.body_twist[0]
        world.step(straight(24.0))
        accel = (world.body_twist[0] - v_before) / world.physics_period
        loads = world.normal_loads
    transfer = NOMINAL.mass * accel * h / (2 * L)
    assert accel > 0.1
    assert loads[2] - NOMINAL.mass * GRAVITY / 4 == pytest.approx(transfer, rel=0.01)
    assert NOMINAL.mass * GRAVITY / 4 - loads[0] == pytest.approx(transfer, rel=0.01)
    assert loads.sum() == pytest.approx(NOMINAL.mass * GRAVITY, rel=1e-12)


def test_with_load_transfer_the_unloaded_wheels_reach_their_traction_limit_first():
    """Diagonally, u = 24 (1, -1, -1, 1) V: all four wheels drive, each needing about 7.0 N at the
    start, below mu M g / 4 = 7.65 N at mu = 0.04. With h = 0.8 m the 19.8 N of thrust (along
    (1, 1)/sqrt 2) moves h F_x / (2 L) = 21.5 N off wheel 1 and as much off wheel 2: their
    mu N_i = 6.8 N is too little, and they slip while wheels 3 and 4 hold."""
    U = np.array([24.0, -24.0, -24.0, 24.0])
    saturated = {}
    for h in (None, 0.8):
        with PyBulletPlant(NOMINAL, floor_mu=0.04, imperfections=PlantImperfections(com_height=h)) as world:
            hits = np.zeros(4, dtype=int)
            for _ in range(300):
                world.step(U)
                hits += np.abs(world.traction_forces) >= 0.04 * world.normal_loads * (1 - 1e-12)
            saturated[h] = hits
    assert not saturated[None].any()
    assert np.all(saturated[0.8][:2] > 100) and not saturated[0.8][2:].any()      # 155 of 300 steps each


# ------------------------------------------------------------------ the floor friction map

def test_friction_under_takes_the_last_patch_that_covers_a_contact():
    patches = (FrictionPatch(0.0, 0.0, 2.0, 2.0, 0.3), FrictionPatch(1.0, 1.0, 3.0, 3.0, 0.1))
    contacts = np.array([[0.5, 0.5], [1.5, 1.5], [2.5, 2.5], [5.0, 0.0]])
    np.testing.assert_array_equal(friction_under(patches, contacts, np.full(4, 0.8)), [0.3, 0.1, 0.1, 0.8])
    with pytest.raises(ImperfectionError):
        FrictionPatch(1.0, 0.0, 0.0, 1.0, 0.5)


def test_a_wet_patch_under_the_robot_is_a_slippery_floor_and_one_elsewhere_is_nothing():
    U = straight(24.0)
    wet = PlantImperfections(friction_patches=(FrictionPatch(-1.0, -1.0, 1.0, 1.0, 0.02),))
    far = PlantImperfections(friction_patches=(FrictionPatch(5.0, 5.0, 6.0, 6.0, 0.02),))
    with PyBulletPlant(NOMINAL, imperfections=wet) as on_patch, PyBulletPlant(NOMINAL, floor_mu=0.02) as slippery, \
            PyBulletPlant(NOMINAL, imperfections=far) as off_patch, PyBulletPlant(NOMINAL) as dry:
        for plant in (on_patch, slippery, off_patch, dry):
            plant.step_for(U, 1.0)
        np.testing.assert_array_equal(on_patch.world_velocity, slippery.world_velocity)   # mu g / 2 = 0.098 m/s
        np.testing.assert_array_equal(off_patch.world_velocity, dry.world_velocity)
        assert on_patch.world_velocity[0] == pytest.approx(0.02 * GRAVITY / 2, rel=1e-6)


# ------------------------------------------------------------------ profiles

def test_a_profile_draw_is_seeded_and_its_spreads_are_what_they_say():
    first, again = (THESIS_HALL.draw(np.random.default_rng([3, 5])) for _ in range(2))
    assert first == again and first != THESIS_HALL.draw(np.random.default_rng([4, 5]))
    draws = [PlantRealism(radius_spread=0.003).draw(np.random.default_rng(seed)) for seed in range(500)]
    errors = np.array([d.radius_error for d in draws]).ravel()          # 2000 wheels
    assert np.std(errors) == pytest.approx(0.003, rel=0.1)               # 3 sigma-truncated: 0.987 of it
    assert np.max(np.abs(errors)) <= 3 * 0.003 + 1e-15
    assert all(d.gain_error == (0.0,) * 4 and d.mount_angle_error == (0.0,) * 4 for d in draws)
    # one spread switched on does not reshuffle another's draws
    one = PlantRealism(gain_spread=0.03).draw(np.random.default_rng(11))
    both = PlantRealism(gain_spread=0.03, radius_spread=0.003).draw(np.random.default_rng(11))
    assert one.gain_error == both.gain_error


def test_bad_imperfections_are_refused():
    with pytest.raises(ImperfectionError, match="radius_error"):
        PlantImperfections(radius_error=(0.0, 0.0, 0.0))
    with pytest.raises(ImperfectionError, match="coulomb_nm"):
        PlantImperfections(coulomb_nm=(-0.1, 0.0, 0.0, 0.0))
    with pytest.raises(ImperfectionError, match="rolling_resistance"):
        PlantImperfections(rolling_resistance=math.nan)
    with pytest.raises(ImperfectionError, match="gain_spread"):
        PlantRealism(gain_spread=-0.1)
    with pytest.raises(ValueError, match="imperfections"):
        PyBulletPlant(NOMINAL, imperfections={"radius_error": 0.01})
