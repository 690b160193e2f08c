"""The PyBullet platform world against the thesis model (3.22) and against Coulomb physics.

Reference numbers come from other code or from closed-form physics, never from the plant:
OmniDynamics (3.22)/(3.31) for rolling without slip, and hand-derived values for sliding
(a chassis driven by two wheels sliding at mu N each accelerates at mu g / 2; a sliding wheel
settles where k u - c omega = r mu N).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from omniguide_core.localization.dead_reckoning import DeadReckoner
from omniguide_core.platform.dynamics import OmniDynamics
from omniguide_core.platform.kinematics import wheel_matrix_body, wrap_angle
from omniguide_core.platform.params import RobotParams
from omniguide_core.platform.pybullet_plant import GRAVITY, PlantClosedError, PyBulletPlant
from omniguide_core.platform.wheel_traction import implicit_wheel_step

NOMINAL = RobotParams()
MODEL_REL_TOL = 0.005       # the brief asks 5 %; the plant does 0.22 %; 0.5 % still sees 2 I_w / r^2 (0.8 %)
VELOCITY_FLOOR = 1e-6       # [m/s or rad/s] absolute slack where the model says exactly 0
PURE_X = (1.0, 0.0, 0.0)


def voltages_for(params: RobotParams, body_direction: tuple[float, float, float], volts: float) -> np.ndarray:
    """Wheel voltages proportional to the rolling wheel speeds of a body twist, peak ``volts``."""
    u = wheel_matrix_body(params.arrangement_angle, params.base_radius) @ np.asarray(body_direction, float)
    return volts * u / np.max(np.abs(u))


def run_plant_and_model(plant: PyBulletPlant, params: RobotParams, U: np.ndarray, pose0: np.ndarray,
                        sample_times: tuple[float, ...]):
    """Drive the plant and OmniDynamics with the same held U; samples of (t, plant, model)."""
    dynamics = OmniDynamics(params)
    plant.reset(pose0)
    x = np.concatenate([pose0, np.zeros(3)])
    samples = []
    for t in sample_times:
        for _ in range(int(round((t - plant.time) / plant.physics_period))):
            plant.step(U)
            x = dynamics.step(x, U, plant.physics_period)
        samples.append((plant.time, plant.pose, plant.world_velocity, x.copy()))
    return samples


def assert_matches_model(samples, pose0: np.ndarray) -> None:
    for t, _pose, velocity, x in samples:
        speed_model = np.linalg.norm(x[3:5])
        assert np.linalg.norm(velocity[:2] - x[3:5]) <= MODEL_REL_TOL * speed_model + VELOCITY_FLOOR, t
        assert abs(velocity[2] - x[5]) <= MODEL_REL_TOL * abs(x[5]) + VELOCITY_FLOOR, t
    _, pose, _, x = samples[-1]
    displacement_model = x[:2] - pose0[:2]
    assert np.linalg.norm(pose[:2] - x[:2]) <= MODEL_REL_TOL * np.linalg.norm(displacement_model) + 1e-6
    assert abs(wrap_angle(pose[2] - x[2])) <= MODEL_REL_TOL * abs(x[2] - pose0[2]) + 1e-6
    # the comparison means something only if the robot really moved
    assert np.linalg.norm(displacement_model) + NOMINAL.base_radius * abs(x[2] - pose0[2]) > 0.1


@pytest.fixture
def plant():
    with PyBulletPlant(NOMINAL) as world:
        yield world


# ------------------------------------------------------------------ rolling without slip

STEP_CASES = {
    "pure_x": (NOMINAL, PURE_X, 6.0, (0.0, 0.0, 0.0)),
    "pure_y": (NOMINAL, (0.0, 1.0, 0.0), 6.0, (0.3, -0.2, 0.0)),
    "pure_rotation": (NOMINAL, (0.0, 0.0, 1.0), 4.0, (0.0, 0.0, 0.0)),
    # turning while translating exercises the Coriolis terms; delta and f_c not zero
    "mixed": (NOMINAL.with_overrides(arrangement_angle=0.3, coulomb_friction=0.01),
              (0.15, 0.05, 0.5), 5.0, (0.3, -0.2, 0.7)),
}


@pytest.mark.parametrize("case", list(STEP_CASES))
def test_voltage_step_matches_thesis_model_without_slip(case):
    params, direction, volts, pose0 = STEP_CASES[case]
    with PyBulletPlant(params, floor_mu=0.8) as world:
        samples = run_plant_and_model(world, params, voltages_for(params, direction, volts),
                                      np.array(pose0), (0.5, 1.0, 2.0, 4.0))
    assert_matches_model(samples, np.array(pose0))


def test_lower_physics_rate_still_matches_model():
    with PyBulletPlant(NOMINAL, physics_hz=250.0) as world:
        samples = run_plant_and_model(world, NOMINAL, voltages_for(NOMINAL, PURE_X, 6.0), np.zeros(3),
                                      (1.0, 3.0))
    assert samples[-1][0] == pytest.approx(3.0)
    assert_matches_model(samples, np.zeros(3))


def test_wheel_angles_are_unwrapped_integrals_of_rolling(plant):
    plant.step_for(voltages_for(NOMINAL, (0.0, 0.0, 1.0), 4.0), 4.0)
    turned = plant.pose[2]                     # 0.9 rad: below pi, so no wrap to undo
    rolled = NOMINAL.base_radius * turned / NOMINAL.wheel_radius
    assert rolled > math.pi                    # wheel angles must come out unwrapped
    np.testing.assert_allclose(plant.wheel_angles, rolled, rtol=5e-3)

    plant.reset(np.zeros(3))
    plant.step_for(voltages_for(NOMINAL, PURE_X, 6.0), 3.0)
    angles = plant.wheel_angles
    # delta = 0: wheels 2 and 4 drive along -x and +x, wheels 1 and 3 only roll on their rollers
    assert NOMINAL.wheel_radius * angles[3] == pytest.approx(plant.pose[0], rel=5e-3)
    assert angles[1] == pytest.approx(-angles[3], rel=1e-9)
    assert np.max(np.abs(angles[[0, 2]])) < 1e-6


def test_body_twist_is_world_velocity_seen_from_the_heading(plant):
    plant.reset(np.array([1.0, -2.0, 3.0]))
    plant.step_for(voltages_for(NOMINAL, PURE_X, 6.0), 1.0)
    velocity, twist = plant.world_velocity, plant.body_twist
    assert math.atan2(velocity[1], velocity[0]) == pytest.approx(3.0, abs=1e-6)
    assert twist[0] == pytest.approx(np.hypot(velocity[0], velocity[1]), rel=1e-9)
    assert abs(twist[1]) < 1e-9


# ------------------------------------------------------------------ slip

def drive_with_dead_reckoning(world: PyBulletPlant, U: np.ndarray, duration: float, reckoner: DeadReckoner):
    """Step the world, feed its wheel rates to (2.14); largest |slip| and wheel-steps at mu N."""
    largest_slip, saturated_steps = 0.0, 0
    limit = world.floor_mu * world.normal_loads
    for _ in range(int(round(duration / world.physics_period))):
        world.step(U)
        reckoner.update(world.wheel_rates, world.physics_period)
        largest_slip = max(largest_slip, float(np.max(np.abs(world.slip_velocities))))
        saturated_steps += bool(np.any(np.abs(world.traction_forces) >= limit * (1 - 1e-12)))
    return largest_slip, saturated_steps


def dead_reckoning_error(world: PyBulletPlant, reckoner: DeadReckoner) -> float:
    return float(np.linalg.norm(reckoner.pose[:2] - world.pose[:2]))


def test_full_voltage_on_a_slippery_floor_slips_and_fools_dead_reckoning():
    U = voltages_for(NOMINAL, PURE_X, 24.0)
    mu = 0.02                                      # mu N = 3.8 N < the 7.0 N a 24 V stall gives
    traction_limit = mu * NOMINAL.mass * GRAVITY / 4
    with PyBulletPlant(NOMINAL, floor_mu=mu) as world:
        reckoner = DeadReckoner(NOMINAL)
        drive_with_dead_reckoning(world, U, 1.0, reckoner)
        # two wheels sliding at mu N push 78 kg at mu g / 2
        assert world.world_velocity[0] == pytest.approx(mu * GRAVITY / 2 * 1.0, rel=1e-6)
        np.testing.assert_allclose(np.abs(world.traction_forces[[1, 3]]), traction_limit, rtol=1e-12)
        largest_slip, _ = drive_with_dead_reckoning(world, U, 1.0, reckoner)
        # a sliding wheel settles where k u - c omega = r mu N
        rim_sliding = NOMINAL.wheel_radius * (NOMINAL.motor_gain * 24.0 - NOMINAL.wheel_radius * traction_limit) \
            / NOMINAL.viscous_friction
        assert NOMINAL.wheel_radius * world.wheel_rates[3] == pytest.approx(rim_sliding, rel=1e-6)
        assert largest_slip > 0.1                  # rim 0.34 m/s, chassis 0.2 m/s at 2 s
        slippery_error = dead_reckoning_error(world, reckoner)
    with PyBulletPlant(NOMINAL, floor_mu=0.8) as world:
        reckoner = DeadReckoner(NOMINAL)
        largest_slip_dry, _ = drive_with_dead_reckoning(world, U, 2.0, reckoner)
        dry_error = dead_reckoning_error(world, reckoner)
    assert slippery_error > 0.4                    # 0.47 m after 2 s on 0.2 m travelled
    assert dry_error < 2e-3                        # 0.7 mm: T / b of slip compliance
    assert largest_slip_dry < 1e-3


def test_mu_005_holds_a_full_voltage_start_but_not_a_reversal_at_speed():
    # From rest 24 V gives at most k u / r = 7.1 N per wheel, under mu N = 9.6 N; reversing at
    # 0.38 m/s adds the c omega of the spinning wheel: (k u + c omega) / r = 10.8 N > mu N.
    U = voltages_for(NOMINAL, PURE_X, 24.0)
    errors = {}
    for mu in (0.05, 0.8):
        with PyBulletPlant(NOMINAL, floor_mu=mu) as world:
            reckoner = DeadReckoner(NOMINAL)
            slip_start, saturated_start = drive_with_dead_reckoning(world, U, 3.0, reckoner)
            assert saturated_start == 0 and slip_start < 1e-3
            slip_reverse, saturated_reverse = drive_with_dead_reckoning(world, -U, 1.5, reckoner)
            errors[mu] = (dead_reckoning_error(world, reckoner), slip_reverse, saturated_reverse)
    error, slip, saturated = errors[0.05]
    assert slip > 0.05 and saturated > 200          # a burst of about half a second
    assert error > 0.02                             # 2.8 cm
    error_dry, slip_dry, saturated_dry = errors[0.8]
    assert saturated_dry == 0 and slip_dry < 2e-3
    assert error_dry < 1e-3


def test_no_traction_means_chassis_coasts_undamped_and_wheels_run_free(plant):
    U = voltages_for(NOMINAL, PURE_X, 6.0)
    plant.step_for(U, 1.0)
    before = plant.world_velocity
    plant.set_floor_mu(0.0)
    plant.step_for(U, 2.0)
    # PyBullet's default damping (0.04) would have taken 8 % off in 2 s
    np.testing.assert_allclose(plant.world_velocity, before, atol=1e-9)
    free_rate = NOMINAL.motor_gain * 6.0 / NOMINAL.viscous_friction
    np.testing.assert_allclose(np.abs(plant.wheel_rates[[1, 3]]), free_rate, rtol=1e-3)


def test_any_slip_stiffness_is_stable_and_large_ones_agree():
    U = np.array([3.0, -5.0, -4.0, 6.0])
    results = {}
    for b in (1e4, 1e8):
        with PyBulletPlant(NOMINAL, slip_stiffness=b) as world:
            world.step_for(U, 2.0)
            results[b] = (world.world_velocity, np.max(np.abs(world.slip_velocities)))
    np.testing.assert_allclose(results[1e8][0][:2], results[1e4][0][:2], rtol=5e-3)
    assert results[1e8][1] < 1e-6


def test_implicit_wheel_step_sticks_or_slides_at_exactly_mu_n():
    omega, ground = np.zeros(4), np.array([0.1, -0.1, 0.0, 0.2])
    voltage = np.array([24.0, -24.0, 24.0, 0.0])   # each needs more than 2 N to stick
    omega_next, traction = implicit_wheel_step(omega, ground, voltage, NOMINAL, 1e-3, 1e9, np.full(4, 1e6))
    np.testing.assert_allclose(NOMINAL.wheel_radius * omega_next, ground, atol=1e-6)   # sticks
    limit = np.full(4, 2.0)
    omega_next, traction = implicit_wheel_step(omega, ground, voltage, NOMINAL, 1e-3, 1e9, limit)
    np.testing.assert_allclose(np.abs(traction), limit)
    slip = NOMINAL.wheel_radius * omega_next - ground
    assert np.all(np.sign(slip) == np.sign(traction))     # friction opposes the sliding


# ------------------------------------------------------------------ state, inputs, flatness

def test_chassis_stays_flat_over_twenty_seconds(plant):
    z_rest = plant.out_of_plane[0]
    worst = np.zeros(3)
    for k in range(20):
        U = np.array([6.0, -2.0, 3.0, 5.0]) * (1 if k % 10 < 5 else -1)
        plant.step_for(U, 1.0)
        worst = np.maximum(worst, np.abs(plant.out_of_plane - [z_rest, 0.0, 0.0]))
    assert abs(plant.pose[2]) > 0.3 and np.linalg.norm(plant.pose[:2]) > 0.3   # it moved and turned
    assert worst[0] < 1e-4                       # z [m]: 24 um of contact settling seen
    assert worst[1] < 1e-4 and worst[2] < 1e-4   # roll, pitch [rad]: 3.3e-5 seen


def test_idle_chassis_does_not_fall_asleep(plant):
    U = voltages_for(NOMINAL, PURE_X, 6.0)
    plant.step_for(U, 1.0)
    fresh = plant.pose
    plant.reset(np.zeros(3))
    plant.step_for(np.zeros(4), 3.0)             # Bullet deactivates bodies at rest after 2 s
    plant.step_for(U, 1.0)
    np.testing.assert_allclose(plant.pose, fresh, atol=1e-6)


def test_reset_places_the_chassis_at_rest(plant):
    plant.step_for(np.array([6.0, -2.0, 3.0, 5.0]), 1.0)
    plant.reset(np.array([1.0, -2.0, 3.0]), wheel_angles=np.array([0.1, 0.2, 0.3, 40.0]))
    np.testing.assert_allclose(plant.pose, [1.0, -2.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(plant.world_velocity, 0.0, atol=1e-12)
    np.testing.assert_allclose(plant.wheel_angles, [0.1, 0.2, 0.3, 40.0])
    assert plant.time == 0.0 and not np.any(plant.wheel_rates)
    plant.step_for(np.zeros(4), 0.5)
    assert plant.time == pytest.approx(0.5)
    np.testing.assert_allclose(plant.normal_loads, NOMINAL.mass * GRAVITY / 4)


@pytest.mark.parametrize("bad", [[math.nan, 0, 0, 0], [0, math.inf, 0, 0], [1.0, 2.0, 3.0]])
def test_bad_voltages_are_refused_and_change_nothing(plant, bad):
    with pytest.raises(ValueError, match="voltages"):
        plant.step(bad)
    with pytest.raises(ValueError, match="voltages"):
        plant.step_for(bad, 0.1)
    assert plant.time == 0.0 and not np.any(plant.wheel_rates)


def test_voltages_beyond_the_limit_are_clipped():
    with PyBulletPlant(NOMINAL) as absurd, PyBulletPlant(NOMINAL) as limited:
        absurd.step_for([100.0, -100.0, 30.0, -1e6], 0.3)
        limited.step_for([24.0, -24.0, 24.0, -24.0], 0.3)
        np.testing.assert_array_equal(absurd.wheel_rates, limited.wheel_rates)
        np.testing.assert_array_equal(absurd.pose, limited.pose)


@pytest.mark.parametrize("kwargs", [dict(floor_mu=-0.1), dict(floor_mu=math.nan), dict(physics_hz=0.0),
                                    dict(slip_stiffness=0.0), dict(slip_stiffness=math.inf)])
def test_bad_construction_is_refused(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        PyBulletPlant(NOMINAL, **kwargs)


def test_bad_commands_are_refused_and_closed_plant_says_so():
    world = PyBulletPlant(NOMINAL)
    with pytest.raises(ValueError, match="mu"):
        world.set_floor_mu(-1.0)
    with pytest.raises(ValueError, match="duration"):
        world.step_for(np.zeros(4), -0.1)
    for steps in (-1, 1.5, True, "10"):
        with pytest.raises(ValueError, match="steps"):
            world.step(np.zeros(4), steps)
    assert world.time == 0.0
    world.step(np.zeros(4), 0)
    assert world.time == 0.0
    with pytest.raises(ValueError, match="pose"):
        world.reset([0.0, math.nan, 0.0])
    world.close()
    world.close()
    with pytest.raises(PlantClosedError):
        world.step(np.zeros(4))
    with pytest.raises(ValueError, match="params_true"):
        PyBulletPlant({"mass": 78.0})


@pytest.mark.parametrize("holding_torque", [0.25, 0.5, 1.0])
def test_the_brake_stops_a_cruising_robot_as_its_torque_says_and_holds_it(holding_torque):
    """Applied at 0.2 m/s, the brakes bring the robot below 1 cm/s well within 2 s; the time
    scales as 1 / torque (a dry-friction stop), and the robot then stays put at 0 V."""
    params = RobotParams()
    with PyBulletPlant(params, brake_torque=holding_torque) as plant:
        plant.reset([0.0, 0.0, math.pi / 4])
        plant.step_for([6.0, -6.0, -6.0, 6.0], 4.0)
        v0 = float(np.hypot(*plant.world_velocity[:2]))
        plant.set_brake(True)
        stopped_after = None
        for k in range(1, 301):
            plant.step_for(np.zeros(4), 0.01)
            if stopped_after is None and np.hypot(*plant.world_velocity[:2]) < 0.01:
                stopped_after = k * 0.01
        held_at = plant.pose.copy()
        plant.step_for(np.zeros(4), 1.0)
        drift = float(np.hypot(*(plant.pose[:2] - held_at[:2])))
    # Four brake forces T/r along the wheel axes at 45 deg to the motion decelerate M + wheels.
    wheels_mass = 4 * params.wheel_inertia / params.wheel_radius ** 2
    deceleration = 4 * holding_torque / params.wheel_radius * math.cos(math.pi / 4) / (params.mass + wheels_mass / 2)
    expected = (v0 - 0.01) / deceleration
    assert v0 > 0.12
    assert stopped_after is not None and stopped_after < 2.0
    assert stopped_after == pytest.approx(expected, rel=0.2)
    assert drift < 1e-3


def test_a_released_brake_changes_nothing():
    with PyBulletPlant(RobotParams(), brake_torque=1.0) as braked_then_released, \
            PyBulletPlant(RobotParams(), brake_torque=0.0) as unbraked:
        for plant in (braked_then_released, unbraked):
            plant.reset([0.0, 0.0, 0.3])
        braked_then_released.set_brake(True)
        braked_then_released.set_brake(False)
        for plant in (braked_then_released, unbraked):
            plant.step_for([3.0, -2.0, 1.0, 4.0], 1.0)
        assert not braked_then_released.brake_applied
        assert np.array_equal(braked_then_released.pose, unbraked.pose)
