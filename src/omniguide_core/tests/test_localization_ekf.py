"""The EKF of Section 2.4.3 (localization.ekf.PoseFilter): odometry prediction, loose and tight ZigBee updates."""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
import pytest

from omniguide_core.localization.dead_reckoning import rk2_step
from omniguide_core.localization.ekf import STATUS_OK, STATUS_ZIGBEE_TIMEOUT, PoseFilter
from omniguide_core.localization.ekf_config import FusionError, PoseFilterConfig
from omniguide_core.localization.ekf_models import chi2_gate, odometry_step, rssi_model
from omniguide_core.localization.fixes import least_squares_position
from omniguide_core.localization.lagged_filter import LaggedPoseFilter
from omniguide_core.localization.radio import (
    ReaderCalibration,
    RssiEmulator,
    distance_from_rssi,
    distance_sigma_from_rssi,
)
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.platform.kinematics import wheel_speeds_from_body_twist, wrap_angle
from omniguide_core.platform.params import RobotParams

PARAMS = RobotParams()
READERS = np.array([[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]])  # 2.3.3.6
TRUE_A = np.array([-48.0, -50.0, -52.0])
TRUE_N = np.array([2.2, 2.5, 2.8])
CALIBRATIONS = [ReaderCalibration(a, n, 4.0) for a, n in zip(TRUE_A, TRUE_N)]
TAG_HEIGHT = 1.0
SHADOWING_DB = 4.0
# Odometry error of the simulated robot: per-wheel scale errors (uneven wear, slip) plus white noise.
WHEEL_SCALE = np.array([1.02, 0.99, 1.015, 0.98])
WHEEL_NOISE = 0.1  # rad/s per 10 ms sample


def positive_definite(P: np.ndarray) -> bool:
    return bool(np.array_equal(P, P.T) and np.min(np.linalg.eigvalsh(P)) > 0.0)


class Drive:
    """A robot driving a constant body twist, and its noisy wheel-speed measurements."""

    def __init__(self, start, twist, rng: np.random.Generator, dt: float = 0.01,
                 scale: np.ndarray = WHEEL_SCALE, noise: float = WHEEL_NOISE) -> None:
        self.truth = np.array(start, dtype=float)
        self.omega_true = wheel_speeds_from_body_twist(twist, PARAMS)
        self.dt, self.scale, self.noise, self.rng = dt, scale, noise, rng
        self.measured = self._measure()
        self.t = 0.0

    def _measure(self) -> np.ndarray:
        return self.omega_true * self.scale + self.noise * self.rng.standard_normal(4)

    def step(self) -> tuple[np.ndarray, np.ndarray]:
        """Advance the truth by dt; the (previous, current) measured wheel speeds."""
        self.truth = rk2_step(self.truth, self.omega_true, self.omega_true, self.dt, PARAMS)
        self.t += self.dt
        previous, self.measured = self.measured, self._measure()
        return previous, self.measured


def rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def feed_rssi(pose_filter: PoseFilter, emulator: RssiEmulator, truth: np.ndarray, t: float,
              readers: Optional[list[int]] = None) -> None:
    for i, value in emulator.sample([truth[0], truth[1], TAG_HEIGHT]):
        if value is not None and (readers is None or i in readers):
            pose_filter.update_rssi(READERS[i], CALIBRATIONS[i], value, SHADOWING_DB, TAG_HEIGHT, t)


def raw_fix(emulator: RssiEmulator, truth: np.ndarray):
    """The loose path: one reading per reader -> ranges (2.10) -> LS fix (2.5)."""
    readings = emulator.sample([truth[0], truth[1], TAG_HEIGHT])
    if any(value is None for _, value in readings):
        return None
    d = np.array([distance_from_rssi(value, CALIBRATIONS[i]) for i, value in readings])
    sigma = np.array([distance_sigma_from_rssi(d[i], CALIBRATIONS[i], SHADOWING_DB) for i in range(3)])
    return least_squares_position(READERS, d, TAG_HEIGHT, distance_sigma=sigma)


# A 3.6 m diagonal through the reader triangle at 0.1 m/s, started with a 0.42 m / 10 deg error.
START = np.array([1.0, 3.5, 0.588])
START_ERROR = np.array([0.3, -0.3, math.radians(10.0)])
START_COVARIANCE = np.diag([0.25, 0.25, math.radians(20.0) ** 2])
FORWARD = (0.1, 0.0, 0.0)


# --------------------------------------------------------------------------------------------
# Process model
# --------------------------------------------------------------------------------------------

def test_odometry_jacobians_match_finite_differences():
    params = PARAMS.with_overrides(arrangement_angle=0.3)
    rng = np.random.default_rng(0)
    eps = 1e-6
    for _ in range(20):
        x = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi)])
        w0, w1 = rng.uniform(-8, 8, 4), rng.uniform(-8, 8, 4)
        T = rng.uniform(0.005, 0.1)
        new, F, G = odometry_step(x, w0, w1, T, params)
        assert np.array_equal(new, rk2_step(x, w0, w1, T, params))

        def f(state, e=np.zeros(4)):
            out = rk2_step(state, w0 + e, w1 + e, T, params)
            out[2] = state[2] + wrap_angle(out[2] - state[2])  # differentiate the unwrapped heading
            return out
        F_num = np.column_stack([(f(x + eps * u) - f(x - eps * u)) / (2 * eps) for u in np.eye(3)])
        G_num = np.column_stack([(f(x, eps * u) - f(x, -eps * u)) / (2 * eps) for u in np.eye(4)])
        assert np.max(np.abs(F - F_num)) < 1e-8
        assert np.max(np.abs(G - G_num)) < 1e-8 * max(1.0, np.max(np.abs(G)) * 1e3)


def test_predict_mean_is_rk2_and_standstill_grows_only_by_the_floors():
    config = PoseFilterConfig(wheel_noise_floor=0.02, wheel_noise_slope=0.05,
                              process_noise_floor=(1e-3, 1e-3, 1e-3))
    pose_filter = PoseFilter(PARAMS, [1.0, 2.0, 3.0], np.zeros((3, 3)), config)
    zero = np.zeros(4)
    for _ in range(6000):  # 60 s at 100 Hz
        pose_filter.predict(zero, zero, 0.01)
    assert np.array_equal(pose_filter.pose, [1.0, 2.0, 3.0])
    P = pose_filter.covariance
    # per axis: 60 s x (floor^2 + (r a)^2 / 2), since x_dot = r (-s a13 - c a24) / 2 over 4 wheels
    expected_xy = 60.0 * (1e-6 + (PARAMS.wheel_radius * 0.02) ** 2 / 2)
    expected_th = 60.0 * (1e-6 + (PARAMS.wheel_radius * 0.02 / (2 * PARAMS.base_radius)) ** 2)
    assert P[0, 0] == pytest.approx(expected_xy, rel=1e-6)
    assert P[1, 1] == pytest.approx(expected_xy, rel=1e-6)
    assert P[2, 2] == pytest.approx(expected_th, rel=1e-6)


def test_covariance_growth_does_not_depend_on_the_rate():
    omega = wheel_speeds_from_body_twist((0.15, 0.05, 0.1), PARAMS)
    results = []
    for dt in (0.01, 0.05):
        pose_filter = PoseFilter(PARAMS, [0.0, 0.0, 0.0], np.diag([1e-4, 1e-4, 1e-4]))
        for _ in range(int(round(30.0 / dt))):
            pose_filter.predict(omega, omega, dt)
        results.append(pose_filter.covariance)
    assert np.allclose(results[0], results[1], rtol=0.03, atol=1e-9)
    assert results[0][0, 0] > 10 * 1e-4  # it did grow


def test_a_slipping_wheel_period_withholds_the_wheel_motion_and_grows_the_covariance_by_it():
    """With grip_speeds the step is taken on them, and the displacement the measured speeds would
    have added enters Q: slip_withheld_std^2 d d^T (1 s / dt) on top of the grip step's Q."""
    grip = wheel_speeds_from_body_twist((0.15, 0.0, 0.1), PARAMS)
    spinning = 3.0 * grip                                   # the wheels report three times the motion
    start, P0, dt = [1.0, 2.0, 0.3], np.diag([1e-4, 1e-4, 1e-4]), 0.01
    rolling, slipping = (PoseFilter(PARAMS, start, P0) for _ in range(2))
    rolling.predict(grip, grip, dt)
    slipping.predict(spinning, spinning, dt, grip_speeds=grip)
    assert np.allclose(slipping.pose, rolling.pose, atol=1e-12)
    withheld = odometry_step(start, spinning, spinning, dt, PARAMS)[0] - rolling.pose
    expected = rolling.covariance + slipping.config.slip_withheld_std ** 2 / dt * np.outer(withheld, withheld)
    assert np.allclose(slipping.covariance, expected, rtol=1e-9, atol=1e-15)
    # over 1 s the std along the withheld motion is slip_withheld_std x the motion withheld
    for _ in range(99):
        slipping.predict(spinning, spinning, dt, grip_speeds=grip)
    withheld_xy = np.hypot(*(rk2_step(start, spinning, spinning, 1.0, PARAMS)[:2]
                             - rk2_step(start, grip, grip, 1.0, PARAMS)[:2]))
    direction = (slipping.pose[:2] - np.asarray(start[:2])) / np.hypot(*(slipping.pose[:2] - np.asarray(start[:2])))
    std_along = math.sqrt(direction @ slipping.covariance[:2, :2] @ direction)
    assert withheld_xy > 0.25                              # 2 x 0.15 m/s for 1 s, on a curve
    assert std_along == pytest.approx(slipping.config.slip_withheld_std * withheld_xy, rel=0.1)
    status = slipping.status(1.0)
    assert status["wheel_slip"] is True and status["slip_periods"] == 100
    slipping.predict(grip, grip, dt)
    assert slipping.status(1.01)["wheel_slip"] is False and slipping.slip_periods == 100
    with pytest.raises(FusionError):
        slipping.predict(grip, grip, dt, grip_speeds=[np.nan, 0.0, 0.0, 0.0])


def test_a_replayed_slip_period_predicts_the_same_and_is_not_counted_again():
    """The ekf node's LaggedPoseFilter re-predicts stored periods to fuse a late reading: a slipping
    period is replayed with its grip speeds and counted once."""
    grip = wheel_speeds_from_body_twist((0.15, 0.0, 0.1), PARAMS)
    lagged = LaggedPoseFilter(PoseFilter(PARAMS, [2.0, 4.0, 0.0], np.eye(3) * 0.01), delay_s=0.1, history_s=3.0)
    direct = PoseFilter(PARAMS, [2.0, 4.0, 0.0], np.eye(3) * 0.01)
    fix = ([2.02, 4.0], np.eye(2) * 0.01, 0.25)
    for k in range(50):
        slipping = 20 <= k < 40
        omega = 3.0 * grip if slipping else grip
        lagged.step(k * 0.01, omega, grip if slipping else None)
        if k:
            direct.predict(3.0 * grip if 20 <= k - 1 < 40 else grip, omega, 0.01, grip if slipping else None)
        if k == 25:
            direct.update_position_fix(*fix)
        if k == 30:
            lagged.add(fix[2], lambda f: f.update_position_fix(*fix))   # late: fused at 0.35 s, at its stamp
    assert lagged.replayed_periods == 10 and lagged.filter.accepted["position_fix"] == 1
    assert lagged.filter.slip_periods == direct.slip_periods == 20
    assert np.allclose(lagged.pose, direct.pose, atol=1e-12)
    assert np.allclose(lagged.covariance, direct.covariance, atol=1e-15)


def test_a_gap_in_the_wheel_states_is_bridged_by_the_encoders_not_the_speeds_at_its_ends():
    """An outage: the robot drove at 0.2 m/s, braked to a stop within the gap, and the first period
    after it says 0 rad/s. The speeds at the gap's ends would put it 0.1 m/s x 21 s = 2.1 m ahead;
    the encoders' angles say how far the wheels turned, and the prediction follows them."""
    from omniguide_core.localization.lagged_filter import WHEEL_GAP_S
    moving = wheel_speeds_from_body_twist((0.2, 0.0, 0.0), PARAMS)
    start = [2.0, 4.0, 0.0]

    def run(with_angles: bool, gap_s: float) -> LaggedPoseFilter:
        lagged = LaggedPoseFilter(PoseFilter(PARAMS, start, np.eye(3) * 0.01), delay_s=0.1, history_s=3.0)
        for k in range(11):                      # 0.1 s at 0.2 m/s: the wheels turned moving * 0.1 s
            lagged.step(k * 0.01, moving, None, moving * (k * 0.01) if with_angles else None)
        braked = moving * 0.1 + moving * 0.25    # then 0.5 s of braking from 0.2 m/s: 5 cm more
        lagged.step(0.1 + gap_s, np.zeros(4), None, braked if with_angles else None)
        return lagged

    bridged, interpolated = run(True, 21.0), run(False, 21.0)
    assert bridged.gaps == 1 and interpolated.gaps == 0
    # 2 cm in the first 0.1 s, 5 cm while braking: x = 2.07 m, as the encoders counted
    assert bridged.pose[:2] == pytest.approx([2.07, 4.0], abs=1e-9)
    assert interpolated.pose[0] == pytest.approx(2.02 + 0.1 * 21.0, abs=1e-6)   # the old extrapolation
    # a period or two lost is not a gap: the speeds at its ends, as before (bit for bit)
    short_with, short_without = run(True, WHEEL_GAP_S / 2), run(False, WHEEL_GAP_S / 2)
    assert short_with.gaps == 0 and np.array_equal(short_with.pose, short_without.pose)
    # NaN angles are no angles: the speeds at the ends
    lagged = LaggedPoseFilter(PoseFilter(PARAMS, start, np.eye(3) * 0.01), delay_s=0.1, history_s=3.0)
    lagged.step(0.0, moving, None, [np.nan] * 4)
    lagged.step(1.0, moving, None, moving)
    assert lagged.gaps == 0 and lagged.pose[0] == pytest.approx(2.2, abs=1e-6)


def test_noise_grows_with_wheel_speed():
    slow, fast = (PoseFilter(PARAMS, [0, 0, 0], np.zeros((3, 3))) for _ in range(2))
    for pose_filter, speed in ((slow, 0.05), (fast, 0.5)):
        omega = wheel_speeds_from_body_twist((speed, 0.0, 0.0), PARAMS)
        for _ in range(100):
            pose_filter.predict(omega, omega, 0.01)
    assert fast.covariance[2, 2] > 2.0 * slow.covariance[2, 2]


# --------------------------------------------------------------------------------------------
# Fusion on a synthetic straight drive
# --------------------------------------------------------------------------------------------

def _straight_drive(seed: int, mode: str, seconds: float = 36.0, silence=None):
    """Loose ('fix') or tight ('rssi') fusion at 5 Hz; returns per-epoch logs."""
    rng = np.random.default_rng(seed)
    drive = Drive(START, FORWARD, rng)
    emulator = RssiEmulator(READERS, TRUE_A, TRUE_N, shadowing_db=SHADOWING_DB, rng=rng)
    pose_filter = PoseFilter(PARAMS, START + START_ERROR, START_COVARIANCE)
    log = {"t": [], "error": [], "raw": [], "trace": [], "mode": [], "heading_error": []}
    for k in range(1, int(round(seconds / drive.dt)) + 1):
        pose_filter.predict(*drive.step(), drive.dt)
        if k % 20:
            continue
        t = drive.t
        if silence is None or not silence[0] <= t < silence[1]:
            if mode == "rssi":
                feed_rssi(pose_filter, emulator, drive.truth, t)
            else:
                fix = raw_fix(emulator, drive.truth)
                if fix is not None:
                    log["raw"].append(np.linalg.norm(fix.xy - drive.truth[:2]))
                    pose_filter.update_position_fix(fix.xy, fix.covariance, t)
        log["t"].append(t)
        log["error"].append(np.linalg.norm(pose_filter.pose[:2] - drive.truth[:2]))
        log["heading_error"].append(wrap_angle(pose_filter.pose[2] - drive.truth[2]))
        log["trace"].append(np.trace(pose_filter.covariance[:2, :2]))
        log["mode"].append(pose_filter.status(t)["mode"])
    return pose_filter, {key: np.array(value) for key, value in log.items()}


def test_loose_fusion_beats_the_raw_fixes():
    fused, raw = [], []
    for seed in range(3):
        _, log = _straight_drive(seed, "fix")
        settled = log["t"] > 9.0
        fused.append(rms(log["error"][settled]))
        raw.append(rms(log["raw"]))
    # measured: raw single-reading fixes 2.2-2.4 m RMS, fused 0.51-0.59 m
    assert np.mean(fused) < 0.35 * np.mean(raw)


def test_tight_fusion_beats_the_raw_fixes_and_recovers_the_heading():
    fused, raw, heading = [], [], []
    for seed in range(3):
        _, log = _straight_drive(seed, "rssi")
        settled = log["t"] > 9.0
        fused.append(rms(log["error"][settled]))
        heading.append(abs(log["heading_error"][-1]))
        _, loose = _straight_drive(seed, "fix", seconds=4.0)
        raw.append(rms(loose["raw"]))
    # measured: fused 0.11-0.17 m RMS after the first 9 s, final heading error 2-4 deg (from 10 deg)
    assert np.mean(fused) < 0.15 * np.mean(raw)
    assert np.mean(fused) < 0.3
    assert math.degrees(max(heading)) < 8.0


def test_zigbee_silence_grows_the_covariance_then_it_reconverges():
    _, log = _straight_drive(1, "rssi", seconds=50.0, silence=(20.0, 40.0))
    t, trace = log["t"], log["trace"]
    before = trace[np.argmin(np.abs(t - 19.8))]
    during = trace[(t >= 20.0) & (t < 40.0)]
    assert np.all(np.diff(during) > 0)
    assert during[-1] > 3.0 * before
    after = trace[np.argmin(np.abs(t - 50.0))]
    assert after < 1.5 * before
    modes = log["mode"]
    assert set(modes[(t > 23.0) & (t < 40.0)]) == {STATUS_ZIGBEE_TIMEOUT}
    assert set(modes[(t > 10.0) & (t < 20.0)]) == {STATUS_OK}
    assert set(modes[t > 41.0]) == {STATUS_OK}
    assert rms(log["error"][t > 45.0]) < 0.4


# --------------------------------------------------------------------------------------------
# Gating
# --------------------------------------------------------------------------------------------

def test_gating_rejects_a_20_db_outlier_and_keeps_the_state():
    pose_filter, _ = _straight_drive(2, "rssi", seconds=20.0)
    accepted, rejected = dict(pose_filter.accepted), dict(pose_filter.rejected)
    pose, P = pose_filter.pose, pose_filter.covariance
    predicted, _ = rssi_model(pose, READERS[1], CALIBRATIONS[1], TAG_HEIGHT)
    assert not pose_filter.update_rssi(READERS[1], CALIBRATIONS[1], predicted + 20.0, SHADOWING_DB,
                                       TAG_HEIGHT, 20.1)
    assert pose_filter.last_mahalanobis > 4.0
    assert np.array_equal(pose_filter.pose, pose) and np.array_equal(pose_filter.covariance, P)
    assert pose_filter.rejected["rssi"] == rejected["rssi"] + 1
    assert pose_filter.update_rssi(READERS[1], CALIBRATIONS[1], predicted + 2.0, SHADOWING_DB,
                                   TAG_HEIGHT, 20.2)
    assert pose_filter.accepted["rssi"] == accepted["rssi"] + 1
    # a position fix 3 m off with a 0.3 m sigma is rejected too
    assert not pose_filter.update_position_fix(pose[:2] + [3.0, 0.0], 0.09 * np.eye(2), 20.3)
    assert pose_filter.rejected["position_fix"] == 1


def test_gate_thresholds_are_chi_square_equivalents_of_3_sigma():
    assert chi2_gate(3.0, 1) == pytest.approx(9.0)
    assert chi2_gate(3.0, 2) == pytest.approx(-2.0 * math.log(1.0 - math.erf(3.0 / math.sqrt(2.0))))
    assert chi2_gate(3.0, 3) == pytest.approx(14.16, abs=0.01)


# --------------------------------------------------------------------------------------------
# Tight coupling with a single reader
# --------------------------------------------------------------------------------------------

def test_one_reader_tight_update_corrects_drift_along_the_reader_direction():
    """Driving straight away from the only reader in view (0.8 m -> 4.8 m), odometry over-reads by
    10 % (omni-wheel slip). A loose filter has no fix at all (the LS fix needs three readers) and
    dead-reckons; the tight filter pulls the error along the reader direction back. The wheel-noise
    slope is set to 0.5 to cover that slip: a white-noise process model lags a steady drift by
    about drift_rate * sqrt(R / (q f)), so a filter that trusts its odometry too much barely moves."""
    reader = 1
    direction = READERS[reader, :2] - np.array([3.0, 4.0])
    direction /= -np.linalg.norm(direction)  # unit vector pointing away from the reader
    start = np.array([3.9, 6.0, math.atan2(direction[1], direction[0])])
    with pytest.raises(LocalizationError, match=">= 3 readers"):
        least_squares_position(READERS[reader:reader + 1], [2.0], TAG_HEIGHT)
    config = PoseFilterConfig(wheel_noise_slope=0.5)
    final = {"loose": [], "tight": []}
    along = {"loose": [], "tight": []}
    for seed in range(3):
        rng = np.random.default_rng(seed)
        drive = Drive(start, (0.1, 0.0, 0.0), rng, scale=np.full(4, 1.10), noise=0.05)
        emulator = RssiEmulator(READERS, TRUE_A, TRUE_N, shadowing_db=SHADOWING_DB, rng=rng)
        filters = {name: PoseFilter(PARAMS, start, np.diag([0.01, 0.01, 1e-4]), config)
                   for name in ("loose", "tight")}
        for k in range(1, 4001):  # 40 s, 4 m
            previous, current = drive.step()
            for pose_filter in filters.values():
                pose_filter.predict(previous, current, drive.dt)
            if k % 20 == 0:
                feed_rssi(filters["tight"], emulator, drive.truth, drive.t, readers=[reader])
                for name, pose_filter in filters.items():
                    along[name].append((pose_filter.pose[:2] - drive.truth[:2]) @ direction)
        for name, pose_filter in filters.items():
            final[name].append(abs((pose_filter.pose[:2] - drive.truth[:2]) @ direction))
    assert filters["tight"].accepted["rssi"] > 180
    # measured: dead reckoning 0.40 m along the reader direction after 4 m, tight 0.02-0.16 m;
    # RMS over the run 0.23 m vs ~0.12 m
    assert np.mean(final["loose"]) > 0.35
    assert np.mean(final["tight"]) < 0.4 * np.mean(final["loose"])
    assert rms(along["tight"]) < 0.65 * rms(along["loose"])


# --------------------------------------------------------------------------------------------
# Long run: symmetric, positive definite, bounded
# --------------------------------------------------------------------------------------------

def test_one_hour_covariance_stays_symmetric_positive_definite_and_bounded():
    """1 h wandering, predicted at 10 Hz (the process noise is rate-independent, see above; 100 Hz
    for an hour would take ~25 s of test time), RSSI at 1 Hz with dropouts and multipath outliers,
    and two outages (10 min, then the last 15 min) that drive the position variance to its cap."""
    cap = 0.3
    config = PoseFilterConfig(max_position_std=cap)
    rng = np.random.default_rng(11)
    emulator = RssiEmulator(READERS, TRUE_A, TRUE_N, shadowing_db=SHADOWING_DB, dropout_prob=0.2,
                            outlier_prob=0.02, rng=rng)
    truth = np.array([2.5, 4.5, 0.0])
    pose_filter = PoseFilter(PARAMS, truth, np.diag([0.1, 0.1, 0.1]), config)
    dt, centre = 0.1, np.array([2.5, 4.5])
    omega_prev = np.zeros(4)
    errors = []
    for k in range(1, 36001):
        t = k * dt
        # wander around the centre: turn towards it, plus a random yaw rate
        to_centre = centre - truth[:2]
        bearing = wrap_angle(math.atan2(to_centre[1], to_centre[0]) - truth[2])
        twist = (0.2, 0.0, 0.5 * bearing + 0.2 * rng.standard_normal())
        omega_true = wheel_speeds_from_body_twist(twist, PARAMS)
        truth = rk2_step(truth, omega_true, omega_true, dt, PARAMS)
        omega = omega_true * WHEEL_SCALE + 0.05 * rng.standard_normal(4)
        pose_filter.predict(omega_prev, omega, dt)
        omega_prev = omega
        zigbee_on = not (1200.0 <= t < 1800.0 or t >= 2700.0)
        if zigbee_on and k % 10 == 0:
            feed_rssi(pose_filter, emulator, truth, t)
        if k % 50 == 0:
            P = pose_filter.covariance
            assert positive_definite(P)
            assert np.all(np.diag(P) <= np.array([cap ** 2, cap ** 2, math.pi ** 2]) * (1 + 1e-12))
            if zigbee_on and not 1800.0 <= t < 1900.0:
                errors.append(float(np.linalg.norm(pose_filter.pose[:2] - truth[:2])))
    P = pose_filter.covariance
    assert max(P[0, 0], P[1, 1]) == pytest.approx(cap ** 2)  # capped, not runaway
    assert positive_definite(P)
    # measured: ~0.16 m RMS while ZigBee is on
    assert rms(errors) < 0.3 and max(errors) < 1.0
    status = pose_filter.status(3600.0)
    assert status["mode"] == STATUS_ZIGBEE_TIMEOUT
    assert status["accepted"]["rssi"] > 4000 and status["rejected"]["rssi"] > 0


# --------------------------------------------------------------------------------------------
# Pose update, reset, bad input
# --------------------------------------------------------------------------------------------

def test_pose_update_wraps_the_heading_residual():
    pose_filter = PoseFilter(PARAMS, [0.0, 0.0, math.radians(179.0)], np.diag([0.1, 0.1, 0.1]))
    assert pose_filter.update_pose([0.0, 0.0, math.radians(-179.0)], np.diag([0.1, 0.1, 0.1]), 0.0)
    # halfway between 179 and -179 deg is 180 deg, not 0
    assert abs(wrap_angle(pose_filter.pose[2] - math.pi)) < 1e-9
    assert pose_filter.covariance[2, 2] == pytest.approx(0.05)


def test_reset_and_status_bookkeeping():
    pose_filter = PoseFilter(PARAMS, [0.0, 0.0, 0.0], np.eye(3) * 0.01)
    assert pose_filter.status(1.0)["mode"] == STATUS_OK
    assert pose_filter.status(2.5)["mode"] == STATUS_ZIGBEE_TIMEOUT
    assert pose_filter.update_position_fix([0.05, 0.0], np.eye(2) * 0.01, 3.0)
    status = pose_filter.status(4.0)
    assert status["mode"] == STATUS_OK and status["last_accepted"]["position_fix"] == 3.0
    assert status["zigbee_age"] == pytest.approx(1.0)
    pose_filter.reset([5.0, 6.0, 4.0], np.eye(3) * 0.2, t=10.0)
    assert np.allclose(pose_filter.pose, [5.0, 6.0, 4.0 - 2 * math.pi])
    assert pose_filter.status(11.0)["mode"] == STATUS_OK
    assert pose_filter.accepted["position_fix"] == 1


@pytest.mark.parametrize("call", [
    lambda f: f.predict([0, 0, 0, float("nan")], np.zeros(4), 0.01),
    lambda f: f.predict(np.zeros(4), np.zeros(4), 0.0),
    lambda f: f.predict(np.zeros(3), np.zeros(4), 0.01),
    lambda f: f.update_position_fix([1.0, float("nan")], np.eye(2), 0.0),
    lambda f: f.update_position_fix([1.0, 2.0], np.diag([1.0, -1.0]), 0.0),
    lambda f: f.update_position_fix([1.0, 2.0], [[1.0, 0.5], [0.0, 1.0]], 0.0),
    lambda f: f.update_position_fix([1.0, 2.0], np.eye(3), 0.0),
    lambda f: f.update_pose([1.0, 2.0], np.eye(3), 0.0),
    lambda f: f.update_rssi(READERS[0], CALIBRATIONS[0], float("nan"), 4.0, TAG_HEIGHT, 0.0),
    lambda f: f.update_rssi(READERS[0], CALIBRATIONS[0], -60.0, 0.0, TAG_HEIGHT, 0.0),
    lambda f: f.update_rssi(READERS[0], CALIBRATIONS[0], -60.0, 4.0, TAG_HEIGHT, float("inf")),
    lambda f: f.reset([0.0, 0.0, 0.0], -np.eye(3)),
    lambda f: PoseFilterConfig(gate_sigma=0.0),
    lambda f: PoseFilterConfig(wheel_noise_slope=-0.1),
])
def test_bad_input_raises(call):
    pose_filter = PoseFilter(PARAMS, [0.0, 0.0, 0.0], np.eye(3) * 0.01)
    with pytest.raises(ValueError):
        call(pose_filter)
