"""The EKF's model of a static shadowing field (PoseFilterConfig.shadowing_*), and the survey's
estimate of it (calibration.shadowing_model): numbers derived by hand in each test."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omniguide_core.localization.calibration import ReaderSurvey, shadowing_correlation_m, split_residual
from omniguide_core.localization.ekf import PoseFilter
from omniguide_core.localization.ekf_config import PoseFilterConfig
from omniguide_core.localization.ekf_models import rssi_model
from omniguide_core.localization.fixes import fix_from_readings
from omniguide_core.localization.lagged_filter import LaggedPoseFilter
from omniguide_core.localization.pose_refinement import refine_initial_pose
from omniguide_core.localization.radio import ReaderCalibration, averaged_rssi_sigma
from omniguide_core.localization.radio_environment import ShadowingField
from omniguide_core.localization.reader_health import reader_label
from omniguide_core.platform.kinematics import wheel_speeds_from_body_twist
from omniguide_core.platform.params import RobotParams

PARAMS = RobotParams()
READERS = np.array([[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]])  # 2.3.3.6
CALIBRATIONS = [ReaderCalibration(-48.0, 2.2, 2.0), ReaderCalibration(-50.0, 2.5, 2.0), ReaderCalibration(-52.0, 2.8, 2.0)]
TAG_HEIGHT = 1.0
STATIC_DB, FADING_DB, CORRELATION_M = 3.0, 2.0, 2.5
POSE = np.array([2.0, 4.5, 0.3])


def shadowing_config(**extra) -> PoseFilterConfig:
    return PoseFilterConfig(shadowing_static_db=STATIC_DB, shadowing_correlation_m=CORRELATION_M,
                            process_noise_floor=(0.0, 0.0, 0.0), reader_quarantine=False, **extra)


def h(reader: int, pose=POSE) -> float:
    return rssi_model(np.asarray(pose, dtype=float), READERS[reader], CALIBRATIONS[reader], TAG_HEIGHT)[0]


def read(pose_filter: PoseFilter, reader: int, value: float, t: float = 0.0) -> bool:
    return pose_filter.update_rssi(READERS[reader], CALIBRATIONS[reader], value, FADING_DB, TAG_HEIGHT, t)


def test_standing_still_the_shadowing_state_is_the_conjugate_gaussian_mean_of_the_offset():
    # The pose known (variance 1e-14): N readings of one reader, each h + c, give its state the
    # posterior of a N(0, s^2) prior under N observations of variance f^2:
    # mean N s^2 c / (N s^2 + f^2), variance s^2 f^2 / (N s^2 + f^2).
    offset, readings = 2.5, 40
    pose_filter = PoseFilter(PARAMS, POSE, np.eye(3) * 1e-14, shadowing_config())
    for _ in range(readings):
        assert read(pose_filter, 0, h(0) + offset)
    estimate, std = pose_filter.shadowing[reader_label(READERS[0])]
    s2, f2 = STATIC_DB ** 2, FADING_DB ** 2
    assert estimate == pytest.approx(readings * s2 * offset / (readings * s2 + f2), rel=1e-6)   # 2.4729 dB
    assert std ** 2 == pytest.approx(s2 * f2 / (readings * s2 + f2), rel=1e-6)                 # 0.0990 dB^2
    assert np.allclose(pose_filter.pose, POSE, atol=1e-5)
    assert pose_filter.state[0].shape == (4,)          # the pose and one reader's state


def test_the_shadowing_state_decays_over_the_distance_travelled_as_gudmundsons_model():
    # After moving delta d with no reading: mean phi m, variance phi^2 v + s^2 (1 - phi^2),
    # phi = exp(-delta d / d_c).
    pose_filter = PoseFilter(PARAMS, POSE, np.eye(3) * 1e-6, shadowing_config())
    for _ in range(10):
        read(pose_filter, 1, h(1) - 3.0)
    label = reader_label(READERS[1])
    mean, std = pose_filter.shadowing[label]
    before = pose_filter.pose
    omega = wheel_speeds_from_body_twist((0.4, 0.0, 0.0), PARAMS)
    for _ in range(100):                                # 1 s at 0.4 m/s
        pose_filter.predict(omega, omega, 0.01)
    travelled = float(np.hypot(*(pose_filter.pose[:2] - before[:2])))
    assert travelled == pytest.approx(0.4, rel=1e-3)
    phi = math.exp(-travelled / CORRELATION_M)            # per-step decays multiply to the whole: 0.852
    after_mean, after_std = pose_filter.shadowing[label]
    assert after_mean == pytest.approx(phi * mean, rel=1e-6)
    assert after_std ** 2 == pytest.approx(phi ** 2 * std ** 2 + STATIC_DB ** 2 * (1 - phi ** 2), rel=1e-6)


def test_readings_at_one_spot_leave_the_static_floor_where_independent_ones_shrink_to_nothing():
    # N readings of 3 readers at one spot, broad pose prior: the field cannot be averaged away, so
    # the position covariance is the linear batch posterior of z = H p + s + v (s ~ N(0, s^2 I), v the
    # fading averaged, N(0, f^2 / N I)), which tends to (H^T H / s^2)^-1 as N grows (H: the readers'
    # position gradients). Taken as independent (no shadowing states, sigma^2 = s^2 + f^2) it
    # shrinks as 1/N instead. Noise-free readings keep the linearization point at the truth: with
    # the fading drawn, the estimate wanders by the floor's half metre, and an EKF relinearized
    # there finds information that is not in the data (the EKF-SLAM inconsistency; 3000 noisy
    # readings gave 0.17 / 0.21 m^2 against the floor's 0.31 / 0.65 m^2 when this was written).
    readings = 300
    H = np.vstack([rssi_model(POSE, READERS[i], CALIBRATIONS[i], TAG_HEIGHT)[1][0, :2] for i in range(3)])
    prior = np.diag([100.0, 100.0, STATIC_DB ** 2, STATIC_DB ** 2, STATIC_DB ** 2])
    augmented = np.hstack([H, np.eye(3)])
    batch = np.linalg.inv(np.linalg.inv(prior) + augmented.T @ augmented * readings / FADING_DB ** 2)[:2, :2]
    floor = np.linalg.inv(H.T @ H / STATIC_DB ** 2)                  # std 0.55 / 0.81 m on its diagonal here
    modelled = PoseFilter(PARAMS, POSE, np.diag([100.0, 100.0, 1.0]), shadowing_config())
    independent = PoseFilter(PARAMS, POSE, np.diag([100.0, 100.0, 1.0]),
                             PoseFilterConfig(process_noise_floor=(0.0, 0.0, 0.0), reader_quarantine=False))
    sigma_independent = math.hypot(STATIC_DB, FADING_DB)
    for _ in range(readings):
        for i in range(3):
            assert read(modelled, i, h(i))
            independent.update_rssi(READERS[i], CALIBRATIONS[i], h(i), sigma_independent, TAG_HEIGHT, 0.0)
    got = modelled.covariance[:2, :2]
    assert np.allclose(got, batch, rtol=1e-6, atol=1e-9)
    assert np.allclose(got, floor, rtol=0.01)
    expected_independent = np.linalg.inv(np.diag([1e-2, 1e-2]) + H.T @ H * readings / sigma_independent ** 2)
    assert np.allclose(independent.covariance[:2, :2], expected_independent, rtol=1e-6)
    assert np.trace(independent.covariance[:2, :2]) < np.trace(got) / 150     # x1/230 here


def test_off_by_default_and_without_either_setting():
    assert not PoseFilterConfig().models_shadowing
    assert not PoseFilterConfig(shadowing_static_db=3.0).models_shadowing
    assert not PoseFilterConfig(shadowing_correlation_m=3.0).models_shadowing
    pose_filter = PoseFilter(PARAMS, POSE, np.eye(3) * 0.01)
    read(pose_filter, 0, h(0) + 1.0)
    assert pose_filter.state[0].shape == (3,) and pose_filter.shadowing == {}


def test_a_lagged_filter_replays_the_shadowing_states_with_the_pose():
    # A reading fused late at its stamp gives the same state whole as one fused on time, and a
    # reader first heard after the snapshot the replay starts from keeps its prior there.
    omega = wheel_speeds_from_body_twist((0.2, 0.05, 0.1), PARAMS)
    outcomes = []
    for arrival in (42, 50):                 # stamped at period 40, due at 50 (delay 0.1 s)
        lagged = LaggedPoseFilter(PoseFilter(PARAMS, POSE, np.eye(3) * 0.01, shadowing_config()), 0.1, 1.0)
        for k in range(1, 80):
            lagged.step(0.01 * k, omega)
            if k == 30:
                lagged.add(0.30, lambda f: read(f, 0, h(0) + 2.0, 0.30))
            if k == arrival:
                lagged.add(0.40, lambda f: read(f, 2, h(2) - 1.5, 0.40))
        outcomes.append(lagged.filter.state)
    assert outcomes[0][0].shape == (5,)
    assert np.allclose(outcomes[0][0], outcomes[1][0], atol=1e-12)
    assert np.allclose(outcomes[0][1], outcomes[1][1], atol=1e-12)


def test_a_fix_from_averaged_readings_keeps_the_static_part_whole():
    assert averaged_rssi_sigma(2.0, 25) == pytest.approx(0.4)
    assert averaged_rssi_sigma(2.0, 25, 3.0) == pytest.approx(math.sqrt(9.0 + 0.16))
    samples = [[h(i, POSE)] * 25 for i in range(3)]
    sigma = np.full(3, FADING_DB)
    alone = fix_from_readings(READERS, CALIBRATIONS, samples, TAG_HEIGHT, sigma)
    with_field = fix_from_readings(READERS, CALIBRATIONS, samples, TAG_HEIGHT, sigma, static_db=STATIC_DB)
    # every range sigma scales by sqrt(9.16) / 0.4 = 7.57, so the covariance by its square (57.25); the
    # residual pooling of least_squares_position is 0 here (exact readings) and the same in both
    assert np.allclose(with_field.covariance, alone.covariance * (9.16 / 0.16), rtol=1e-9)


def _synthetic_survey(field: ShadowingField, grid: np.ndarray, fading_db: float, readings: int,
                      rng: np.random.Generator) -> ReaderSurvey:
    """A survey whose fit is exact, so its residuals are the field plus the fading."""
    values = np.repeat(field(grid), readings) + fading_db * rng.standard_normal(len(grid) * readings)
    distances = np.ones(values.size)                 # log10(1) = 0: the residual is rssi - A
    fit = ReaderCalibration(0.0, 2.0, float(np.std(values)))
    return ReaderSurvey(fit, distances, values, np.ones(values.size, dtype=bool),
                        np.repeat(np.arange(len(grid)), readings), grid)


def test_the_survey_variogram_finds_the_fields_correlation_distance():
    # Surveys far larger than d_c (24 x 24 m at 1 m, d_c 3 m, 4 readers pooled, 5 synthetic sites):
    # one site's estimate scatters (2.5-5.1 m here when this was written: a single realization's
    # variogram), their median lands within 15 % of d_c. On the thesis's 5 x 7 m site the same fit
    # gives 1.1-4.0 m over seeds 1-10 (3 m true); the filter takes its own site's.
    x, y = np.meshgrid(np.arange(0.0, 24.0), np.arange(0.0, 24.0))
    grid = np.column_stack([x.ravel(), y.ravel()])
    estimates = []
    for site in range(1, 6):
        rng = np.random.default_rng(site)
        surveys = [_synthetic_survey(ShadowingField(3.0, 3.0, np.random.default_rng([site, i])), grid, 2.0, 10, rng)
                   for i in range(4)]
        estimates.append(shadowing_correlation_m(surveys))
        assert split_residual(surveys[0]).per_reading_db == pytest.approx(2.0, rel=0.03)
    assert float(np.median(estimates)) == pytest.approx(3.0, rel=0.15)
    assert 0.7 * 3.0 < min(estimates) and max(estimates) < 2.0 * 3.0


def _initialization_in_a_field(site: int, correlated: bool):
    """Steps 1-5 seen by the refinement: 5 s standing, 2.5 m along body x at 0.2 m/s, 5 s standing,
    3 readers at 5 Hz in a field of STATIC_DB over CORRELATION_M plus FADING_DB per reading; the
    exact odometry. Returns (pose error, covariance) of the refined pose at the end."""
    rng = np.random.default_rng([site, 0])
    fields = [ShadowingField(STATIC_DB, CORRELATION_M, np.random.default_rng([site, 1, i])) for i in range(3)]
    t_odom = np.arange(0.0, 22.51, 0.01)
    along = np.clip((t_odom - 5.0) * 0.2, 0.0, 2.5)
    q = np.column_stack([along, np.zeros_like(along), np.zeros_like(along)])
    start = np.array([1.5, 4.0, 0.5])
    heading = np.array([math.cos(start[2]), math.sin(start[2])])
    t_read, index, rssi = [], [], []
    for t in np.arange(0.0, 22.5, 0.2):
        where = start[:2] + heading * np.interp(t, t_odom, along)
        for i in range(3):
            pose = np.array([*where, start[2]])
            t_read.append(t)
            index.append(i)
            rssi.append(h(i, pose) + fields[i](where) + FADING_DB * rng.standard_normal())
    end = np.array([*(start[:2] + 2.5 * heading), start[2]])
    guess = end + np.array([0.3, -0.2, 0.2])
    if correlated:
        refined = refine_initial_pose(guess, 22.5, t_odom, q, t_read, index, rssi, READERS, CALIBRATIONS,
                                      [FADING_DB] * 3, TAG_HEIGHT, static_db=STATIC_DB, correlation_m=CORRELATION_M)
    else:     # the refinement of before: every reading independent, of the whole residual's std
        refined = refine_initial_pose(guess, 22.5, t_odom, q, t_read, index, rssi, READERS, CALIBRATIONS,
                                      [math.hypot(STATIC_DB, FADING_DB)] * 3, TAG_HEIGHT)
    error = refined.pose - end
    error[2] = math.remainder(error[2], 2.0 * math.pi)
    return error, refined.covariance


def test_the_initial_pose_refinement_in_a_field_says_how_far_off_it_is():
    # The normalized estimation error squared e^T P^-1 e of a consistent 3-dof estimate is chi-square
    # with 3 dof (median 2.37). Over 20 sites: 3.0 with the readings correlated by the field
    # (generalized least squares), 106 taken as independent, whose covariance counts 25 readings at
    # one spot as 25 looks at the field; median position error 0.53 m against 0.69 m, heading 11.8
    # against 15.9 deg (measured when this was written). A field of 3 dB over 2.5 m leaves the pose
    # half a metre off whatever the estimator: the information is not in a 2.5 m move.
    nees, errors = {}, {}
    for correlated in (True, False):
        runs = [_initialization_in_a_field(site, correlated) for site in range(1, 21)]
        nees[correlated] = float(np.median([e @ np.linalg.solve(P, e) for e, P in runs]))
        errors[correlated] = float(np.median([np.hypot(e[0], e[1]) for e, _ in runs]))
    assert 1.0 < nees[True] < 8.0 and nees[False] > 50.0, nees
    assert errors[True] < 0.9 * errors[False], errors
