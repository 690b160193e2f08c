"""Kinematics (2.11)-(2.13), (3.3), (3.9): inverses, frame relations, known wheel patterns."""
import math

import numpy as np
import pytest

from omniguide_core.platform.kinematics import (
    KinematicsInputError,
    body_twist_from_wheel_speeds,
    body_twist_from_world_velocity,
    rotation,
    rotation_rate,
    wheel_matrix_body,
    wheel_matrix_body_pinv,
    wheel_matrix_world,
    wheel_matrix_world_pinv,
    wheel_speeds_from_body_twist,
    wheel_speeds_from_world_velocity,
    world_velocity_from_body_twist,
    world_velocity_from_wheel_speeds,
    wrap_angle,
)
from omniguide_core.platform.params import RobotParams

RNG = np.random.default_rng(20090601)
N_RANDOM = 300


def random_angles(n: int = N_RANDOM) -> np.ndarray:
    return RNG.uniform(-10.0, 10.0, size=n)


def test_left_inverse_of_world_wheel_matrix_is_identity_for_random_theta_and_delta():
    worst = 0.0
    for theta, delta, L in zip(random_angles(), random_angles(), RNG.uniform(0.05, 1.0, N_RANDOM)):
        product = wheel_matrix_world_pinv(theta, delta, L) @ wheel_matrix_world(theta, delta, L)
        worst = max(worst, np.max(np.abs(product - np.eye(3))))
    assert worst < 1e-12


def test_pinv_matches_the_printed_2_12():
    theta, delta, L = 0.7, 0.3, 0.26
    s, c = math.sin(delta + theta), math.cos(delta + theta)
    printed = np.array([[-s / 2, -c / 2, s / 2, c / 2],
                        [c / 2, -s / 2, -c / 2, s / 2],
                        [1 / (4 * L)] * 4])
    assert np.allclose(wheel_matrix_world_pinv(theta, delta, L), printed, atol=1e-15)


def test_world_matrix_is_body_matrix_times_rotation_transpose():
    # P(theta) S_dot must equal Q(delta) s_dot with s_dot = R^T S_dot (3.6), (3.9)
    for theta, delta in zip(random_angles(50), random_angles(50)):
        P = wheel_matrix_world(theta, delta, 0.26)
        Q = wheel_matrix_body(delta, 0.26)
        assert np.allclose(P, Q @ rotation(theta).T, atol=1e-14)


def test_body_twist_to_wheel_speeds_and_back_round_trips():
    worst = 0.0
    for delta in random_angles(60):
        params = RobotParams(arrangement_angle=float(delta))
        for twist in RNG.normal(0.0, [0.5, 0.5, 1.0], size=(5, 3)):
            back = body_twist_from_wheel_speeds(wheel_speeds_from_body_twist(twist, params), params)
            worst = max(worst, np.max(np.abs(back - twist)))
    assert worst < 1e-13


def test_body_conversions_use_q_and_its_left_inverse_for_each_robot_unchanged_by_their_callers():
    # Q and Q# are kept per (delta, L) between calls: a result changed in place by a caller
    # must not change the next one, and two robots must not share theirs
    omega = np.array([1.0, -2.0, 0.5, 3.0])
    for delta, radius in ((0.0, 0.26), (0.3, 0.26), (0.0, 0.31), (0.0, 0.26)):
        params = RobotParams(arrangement_angle=delta, base_radius=radius)
        twist = body_twist_from_wheel_speeds(omega, params)
        np.testing.assert_array_equal(twist, wheel_matrix_body_pinv(delta, radius) @ (params.wheel_radius * omega))
        speeds = wheel_speeds_from_body_twist(twist, params)
        np.testing.assert_array_equal(speeds, wheel_matrix_body(delta, radius) @ twist / params.wheel_radius)
        twist[:] = 1e9
        speeds[:] = -1e9


def test_world_velocity_to_wheel_speeds_and_back_round_trips():
    params = RobotParams(arrangement_angle=0.2)
    worst = 0.0
    for theta in random_angles(100):
        S_dot = RNG.normal(0.0, [0.5, 0.5, 1.0])
        omega = wheel_speeds_from_world_velocity(theta, S_dot, params)
        worst = max(worst, np.max(np.abs(world_velocity_from_wheel_speeds(theta, omega, params) - S_dot)))
    assert worst < 1e-13


def test_world_and_body_routes_give_the_same_wheel_speeds():
    params = RobotParams(arrangement_angle=-0.4)
    theta, S_dot = 2.1, np.array([0.3, -0.1, 0.4])
    via_body = wheel_speeds_from_body_twist(body_twist_from_world_velocity(theta, S_dot), params)
    assert np.allclose(wheel_speeds_from_world_velocity(theta, S_dot, params), via_body, atol=1e-14)
    assert np.allclose(world_velocity_from_body_twist(theta, body_twist_from_world_velocity(theta, S_dot)), S_dot)


def test_forward_motion_drives_wheels_2_and_4_only_with_delta_zero():
    # (3.9) with delta = 0: omega_2 = -x_dot / r, omega_4 = +x_dot / r, wheels 1 and 3 roll freely
    params = RobotParams()
    omega = wheel_speeds_from_body_twist([0.2, 0.0, 0.0], params)
    expected = np.array([0.0, -0.2, 0.0, 0.2]) / 0.0508
    assert np.allclose(omega, expected, atol=1e-12)


def test_pure_rotation_spins_all_wheels_at_L_theta_dot_over_r():
    params = RobotParams(arrangement_angle=0.37)
    omega = wheel_speeds_from_body_twist([0.0, 0.0, 0.5], params)
    assert np.allclose(omega, 0.26 * 0.5 / 0.0508, atol=1e-12)


def test_wheels_fighting_each_other_move_nothing():
    # [1, -1, 1, -1] is orthogonal to every column of P(theta): no rigid motion explains it
    params = RobotParams(arrangement_angle=0.9)
    for theta in random_angles(20):
        assert np.allclose(world_velocity_from_wheel_speeds(theta, [1.0, -1.0, 1.0, -1.0], params), 0.0,
                           atol=1e-14)


def test_rotation_is_orthonormal_and_counter_clockwise():
    R = rotation(math.pi / 2)
    assert np.allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)   # x_m points along +y_w
    for theta in random_angles(30):
        R = rotation(theta)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


def test_rotation_rate_is_the_time_derivative_of_rotation():
    h = 1e-6
    for theta, theta_dot in zip(random_angles(30), RNG.normal(0.0, 2.0, 30)):
        numeric = (rotation(theta + h * theta_dot) - rotation(theta - h * theta_dot)) / (2 * h)
        assert np.allclose(rotation_rate(theta, theta_dot), numeric, atol=1e-8)


@pytest.mark.parametrize("angle, expected", [
    (0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi),
    (-3 * math.pi, math.pi), (math.pi + 0.1, -math.pi + 0.1), (-math.pi - 0.1, math.pi - 0.1),
    (7.0, 7.0 - 2 * math.pi), (-1e-17, -1e-17),
])
def test_wrap_angle_known_values(angle, expected):
    assert wrap_angle(angle) == pytest.approx(expected, abs=1e-12)


def test_wrap_angle_range_and_equivalence_on_arrays():
    angles = np.concatenate([RNG.uniform(-100, 100, 1000), [math.pi, -math.pi, 0.0, -1e-300]])
    wrapped = wrap_angle(angles)
    assert np.all(wrapped > -math.pi) and np.all(wrapped <= math.pi)
    turns = (angles - wrapped) / (2 * math.pi)
    assert np.allclose(turns, np.round(turns), atol=1e-9)
    assert all(wrap_angle(float(a)) == pytest.approx(w, abs=1e-12) for a, w in zip(angles[:50], wrapped[:50]))


@pytest.mark.parametrize("call", [
    lambda p: wheel_speeds_from_world_velocity(0.0, [1.0, 2.0], p),
    lambda p: wheel_speeds_from_world_velocity(float("nan"), [1.0, 2.0, 3.0], p),
    lambda p: world_velocity_from_wheel_speeds(0.0, [1.0, 2.0, 3.0, float("inf")], p),
    lambda p: wheel_speeds_from_body_twist(np.zeros((3, 1)), p),
    lambda p: body_twist_from_wheel_speeds([1.0, 2.0, 3.0], p),
])
def test_bad_input_raises_value_error_naming_it(call):
    with pytest.raises(KinematicsInputError) as info:
        call(RobotParams())
    assert isinstance(info.value, ValueError)
    assert any(name in str(info.value) for name in ("S_dot", "theta", "omega", "twist"))
