"""omniguide_core.localization: the ROS-free pieces the localization nodes run (no DDS here)."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from omniguide_core.localization.calibration import calibration_grid, fit_log_distance_trimmed, static_fix_errors
from omniguide_core.localization.ekf import PoseFilter
from omniguide_core.localization.fixes import FixWindow, TooFewReadersError, inlier_readings
from omniguide_core.localization.initialization import (
    GoalEvent,
    InitDone,
    InitFailed,
    InitSequencer,
    MoveRequest,
    PoseInitializer,
    compose_pose,
    initialization_time_bound,
)
from omniguide_core.localization.lagged_filter import CorrectionSmoother, LaggedPoseFilter
from omniguide_core.localization.radio import ReaderCalibration, RssiEmulator
from omniguide_core.localization.reader_table import calibrations_for, reader_rows, site_parameters_for
from omniguide_core.localization.reading_schedule import Outage, ReadingSchedule
from omniguide_core.localization.run_params import (
    localization_run_params,
    loose_fix_age_bound_s,
    zigbee_timeout_warning,
)
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.platform.kinematics import wheel_speeds_from_body_twist, wrap_angle
from omniguide_core.platform.params import RobotParams
from omniguide_core.scenario.assembly import trajectory_from_estimated_start
from omniguide_core.scenario.files import load_scenario

REPO = Path(__file__).resolve().parents[2]
PARAMS = RobotParams()
READERS = np.array([[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]])
TRUE_A = np.array([-48.0, -50.0, -52.0])
TRUE_N = np.array([2.2, 2.5, 2.8])
TAG = 1.0


def true_calibrations(rms: float = 4.0) -> list[ReaderCalibration]:
    return [ReaderCalibration(a, n, rms) for a, n in zip(TRUE_A, TRUE_N)]


def exact_rssi(xy, reader: int) -> float:
    d = np.linalg.norm(READERS[reader] - [xy[0], xy[1], TAG])
    return float(TRUE_A[reader] - 10.0 * TRUE_N[reader] * math.log10(d))


# --------------------------------------------------------------------------------------------
# Reader tables
# --------------------------------------------------------------------------------------------

def test_calibrations_are_looked_up_by_position_and_a_missing_one_is_an_error():
    rows = np.array([[4.00, 6.80, 0.74, -50.5, 2.4, 3.9], [0.47, 5.44, 0.75, -48.5, 2.1, 4.1],
                     [4.73, 3.13, 0.74, -52.5, 2.9, 4.0]])
    calibrations = calibrations_for(READERS, rows)
    assert [c.A for c in calibrations] == [-48.5, -50.5, -52.5]
    assert [c.residual_rms_db for c in calibrations] == [4.1, 3.9, 4.0]
    with pytest.raises(LocalizationError, match="no calibration"):
        calibrations_for(np.vstack([READERS, [[9.0, 9.0, 0.7]]]), rows)
    with pytest.raises(LocalizationError, match="multiple of 6"):
        reader_rows([1.0] * 7, 6, "calibrated_readers")


def test_site_parameters_fall_back_to_the_defaults_off_the_site():
    site = np.array([[0.47, 5.44, 0.75, -48.0, 2.2]])
    A, n = site_parameters_for(np.array([[0.47, 5.44, 0.75], [1.0, 1.0, 0.75]]), site, -60.0, 3.0)
    assert A.tolist() == [-48.0, -60.0] and n.tolist() == [2.2, 3.0]


# --------------------------------------------------------------------------------------------
# Reading schedule
# --------------------------------------------------------------------------------------------

def test_schedule_gives_each_reader_its_rate_staggered_and_silent_in_an_outage():
    schedule = ReadingSchedule([5.0, 5.0, 2.0], stagger=True, outages=[Outage(1, 4.0, 6.0)])
    times = {0: [], 1: [], 2: []}
    for k in range(1000):                      # 10 s of 100 Hz stamps
        t = k * 0.01
        for reader in schedule.due(t):
            times[reader].append(t)
    assert len(times[0]) == 50
    assert len(times[2]) == 20
    assert len(times[1]) == 50 - 10            # 2 s of outage at 5 Hz
    assert not any(4.0 <= t < 6.0 for t in times[1])
    assert np.allclose(np.diff(times[0]), 0.2)
    assert times[0][0] == 0.0 and abs(times[1][0] - 0.07) < 1e-9   # phase 1/3 of 0.2 s, on a 10 ms stamp


def test_schedule_catches_up_once_after_a_gap_in_the_stamps():
    schedule = ReadingSchedule([5.0], stagger=False)
    assert schedule.due(0.0) == [0]
    assert schedule.due(1.05) == [0]           # five periods missed: one reading, not five
    assert schedule.due(1.1) == []
    assert schedule.due(1.2) == [0]


# --------------------------------------------------------------------------------------------
# Fix windows (2.9), (2.10), (2.5)
# --------------------------------------------------------------------------------------------

def test_fix_window_of_exact_readings_is_exact_and_stamped_at_the_mean_time():
    window = FixWindow(READERS, true_calibrations(), TAG, window_size=3, max_span_s=2.0, sigma_db=np.full(3, 4.0))
    xy = (3.2, 5.1)
    fixes = [window.add(t, [(i, exact_rssi(xy, i)) for i in range(3)]) for t in (0.0, 0.2, 0.4)]
    assert fixes[:2] == [None, None]
    assert np.allclose(fixes[2].fix.xy, xy, atol=1e-6)
    assert fixes[2].t == pytest.approx(0.2)
    assert fixes[2].counts == (3, 3, 3)


def fix_stamp_gaps(window_size: int, max_span_s: float, dropout: float, seed: int, seconds: float = 120.0) -> np.ndarray:
    """The gaps between consecutive fix stamps of 3 staggered 5 Hz readers, each reading lost with
    probability ``dropout``, fed at a 100 Hz loop's stamps as the localizer is."""
    rng = np.random.default_rng(seed)
    window = FixWindow(READERS, true_calibrations(), TAG, window_size=window_size, max_span_s=max_span_s,
                       sigma_db=np.full(3, 4.0))
    schedule = ReadingSchedule([5.0] * 3, stagger=True)
    stamps = []
    for k in range(int(seconds * 100)):
        t = k / 100.0
        heard = [i for i in schedule.due(t) if rng.random() >= dropout]
        fix = window.add(t, [(i, exact_rssi((3.2, 5.1), i)) for i in heard]) if heard else None
        if fix is not None:
            stamps.append(fix.t)
    return np.diff(stamps)


def test_loose_fixes_are_a_window_apart_and_within_its_span_at_the_emulators_dropout():
    # No reading lost: one window (5 readings at 5 Hz) between stamps, 1.0 s, so ages up to 2.0 s
    # at fix_delay_s 1 s. The emulator's 5 % dropout: gaps up to 1.37 s (seeds 0-2), inside the
    # 2 s span the EKF's timeout is checked against; 30 %: up to 2.20 s, inside twice the span.
    assert fix_stamp_gaps(5, 2.0, 0.0, seed=0) == pytest.approx(np.ones(119), abs=1e-9)
    at_5 = max(fix_stamp_gaps(5, 2.0, 0.05, seed).max() for seed in range(3))
    at_30 = max(fix_stamp_gaps(5, 2.0, 0.3, seed).max() for seed in range(3))
    assert 1.25 < at_5 <= 1.5 and at_5 + 1.0 <= loose_fix_age_bound_s(2.0, 1.0), at_5
    assert 2.0 < at_30 <= 2.5, at_30


def test_a_loose_ekf_whose_zigbee_timeout_is_below_a_fix_age_is_warned_of():
    localizer = {"enabled": True, "window_max_span_s": 2.0}
    loose = {"enabled": True, "mode": "loose", "fix_delay_s": 1.0, "zigbee_timeout_s": 2.0}
    warning = zigbee_timeout_warning(loose, localizer)
    assert warning is not None and "= 3 s" in warning and "at least 3 s" in warning
    assert zigbee_timeout_warning({**loose, "zigbee_timeout_s": 3.0}, localizer) is None
    assert zigbee_timeout_warning({**loose, "mode": "tight"}, localizer) is None      # readings every 0.2 s
    assert zigbee_timeout_warning({"enabled": False}, {"enabled": False}) is None


def test_fix_window_refuses_too_few_readers_and_collinear_geometry():
    window = FixWindow(READERS, true_calibrations(), TAG, window_size=3, max_span_s=1.0, sigma_db=np.full(3, 4.0))
    with pytest.raises(TooFewReadersError):
        for t in np.arange(0.0, 1.2, 0.2):     # reader 2 silent: closes at 1 s with two readers
            window.add(float(t), [(0, -60.0), (1, -62.0)])
    line = np.array([[0.0, 0.0, 0.75], [2.0, 0.0, 0.75], [4.0, 0.0, 0.75]])
    collinear = FixWindow(line, true_calibrations(), TAG, window_size=1, max_span_s=1.0, sigma_db=np.full(3, 4.0))
    with pytest.raises(LocalizationError, match="collinear"):
        collinear.add(0.0, [(0, -55.0), (1, -56.0), (2, -57.0)])


def test_a_multipath_reading_is_left_out_of_the_window_mean():
    clean = [-60.0 + d for d in (-6, -4, -3, -2, -1, -1, 0, 0, 0, 1, 1, 2, 3, 4, 6, -5, 5, -2, 2, 0, 1, -1, 3, -3)]
    window = clean[:7] + [-40.0] + clean[7:]                 # a +20 dB multipath excursion among 25
    kept = inlier_readings(window, 4.0)
    assert kept == clean
    assert np.mean(window) - np.mean(clean) == pytest.approx(0.8, abs=0.05)   # what (2.9) alone would do
    assert inlier_readings(clean, 4.0) == clean            # 6 dB is within 3 sigma: nothing honest is lost


# --------------------------------------------------------------------------------------------
# Initialization (2.3.3.5) with the move on the sim-time axis
# --------------------------------------------------------------------------------------------

def _run_init(seed: int, move: bool, refine: bool, shadowing: float = 4.0, distance: float = 1.5):
    """Robot at (4, 5, 80 deg), 5 Hz readers; it executes the GoalEvent if ``move``."""
    rng = np.random.default_rng(seed)
    emulator = RssiEmulator(READERS, TRUE_A, TRUE_N, shadowing_db=shadowing, rng=rng)
    initializer = PoseInitializer(READERS, true_calibrations(max(shadowing, 1.0)), TAG, n_samples=25,
                                  move_distance=distance, collect_timeout=8.0)
    sequencer = InitSequencer(initializer, 0.2, 0.1, goal_lead_s=0.3, settle_s=1.0, refine=refine)
    start = np.array([4.0, 5.0, math.radians(80.0)])
    odometry_origin = np.array([0.0, 0.0, 0.0])      # odometry frame: the robot starts at its origin
    goal = None
    sequencer.start(0.0)
    for k in range(6000):
        t = k * 0.01
        travelled = 0.0
        if goal is not None and move:
            s = np.clip((t - goal.t_start) / goal.duration, 0.0, 1.0)
            travelled = distance * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
        truth = compose_pose(start, [travelled, 0.0, 0.0])
        events = sequencer.add_odometry(t, compose_pose(odometry_origin, [travelled, 0.0, 0.0]))
        if k % 20 == 0:
            samples = emulator.sample([truth[0], truth[1], TAG])
            events += sequencer.add(t, [(i, v) for i, v in samples if v is not None])
        for event in events:
            if isinstance(event, GoalEvent):
                goal = event
            elif isinstance(event, (InitDone, InitFailed)):
                return event, truth
    raise AssertionError("initialization did not finish in 60 s")


def test_initialization_with_exact_readings_finds_the_pose_at_the_end_of_the_move():
    done, truth = _run_init(0, move=True, refine=False, shadowing=0.0)
    assert isinstance(done, InitDone)
    # no shadowing: integer dBm only (up to 0.5 dB, a few % of range); measured 6 cm, 0.2 deg
    assert np.hypot(*(done.pose[:2] - truth[:2])) < 0.10
    assert abs(math.degrees(wrap_angle(done.pose[2] - truth[2]))) < 4.0


def test_initialization_refuses_a_robot_that_did_not_move():
    failed, _ = _run_init(1, move=False, refine=False, shadowing=2.0)
    assert isinstance(failed, InitFailed)
    assert "did the robot move" in failed.reason


def test_refinement_beats_the_two_fix_line_of_the_thesis():
    thesis, refined = [], []
    for seed in range(6):
        done, truth = _run_init(seed, move=True, refine=True)
        assert isinstance(done, InitDone) and done.refined is not None
        thesis.append((np.hypot(*(done.result.pose[:2] - truth[:2])), abs(wrap_angle(done.result.pose[2] - truth[2]))))
        refined.append((np.hypot(*(done.pose[:2] - truth[:2])), abs(wrap_angle(done.pose[2] - truth[2]))))
    thesis, refined = np.array(thesis), np.array(refined)
    # measured (6 seeds, 4 dB): thesis 0.29 m / 8.9 deg mean, refined 0.11 m / 5.4 deg (worst 0.20 m / 12.8 deg)
    assert refined[:, 0].mean() < 0.6 * thesis[:, 0].mean()
    assert refined[:, 1].mean() < 0.7 * thesis[:, 1].mean()
    assert math.degrees(refined[:, 1].max()) < 15.0


def _init_in_arrival_order(order: str, goal: GoalEvent, seed: int = 3, lag: int = 50):
    """The refined initialization of a robot whose move follows ``goal``, its odometry (from 1 s
    before the first reading, as a node subscribed from the start gets it) and its readings fed
    in ``order``: each period's odometry before or after its readings, or ``lag`` periods late or early."""
    rng = np.random.default_rng(seed)
    emulator = RssiEmulator(READERS, TRUE_A, TRUE_N, shadowing_db=4.0, rng=rng)
    initializer = PoseInitializer(READERS, true_calibrations(4.0), TAG, n_samples=25, move_distance=1.5,
                                  collect_timeout=8.0)
    sequencer = InitSequencer(initializer, 0.2, 0.1, goal_lead_s=0.3, settle_s=1.0, refine=True)
    start = np.array([4.0, 5.0, math.radians(80.0)])
    ks = range(-100, 6000)

    def travelled(t):
        s = np.clip((t - goal.t_start) / goal.duration, 0.0, 1.0)
        return 1.5 * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    odometry = {k: compose_pose([0.3, -0.2, 0.1], [travelled(k * 0.01), 0.0, 0.0]) for k in ks}
    readings = {}
    for k in ks:
        if k >= 0 and k % 20 == 0:
            truth = compose_pose(start, [travelled(k * 0.01), 0.0, 0.0])
            readings[k] = [(i, v) for i, v in emulator.sample([truth[0], truth[1], TAG]) if v is not None]
    shift = {"lagging": -lag, "leading": lag}.get(order, 0)
    events, started = [], False
    for k in ks:
        feed_odometry = [k + shift] if k + shift in odometry else []
        steps = ([("odom", j) for j in feed_odometry] + [("rssi", k)] if order != "readings_first"
                 else [("rssi", k)] + [("odom", j) for j in feed_odometry])
        for kind, j in steps:
            if kind == "odom":
                events += sequencer.add_odometry(j * 0.01, odometry[j])
            elif j in readings:
                if not started:
                    sequencer.start(j * 0.01)
                    started = True
                events += sequencer.add(j * 0.01, readings[j])
        done = [e for e in events if isinstance(e, (InitDone, InitFailed))]
        if done:
            return [e for e in events if isinstance(e, GoalEvent)], done[0]
    raise AssertionError("initialization did not finish in 60 s")


def test_the_refined_initialization_is_the_same_in_any_arrival_order_of_its_two_topics():
    # The move the sequencer asks for is fixed by the readings' stamps; take it from a first run.
    probe = InitSequencer(PoseInitializer(READERS, true_calibrations(4.0), TAG, n_samples=25, move_distance=1.5,
                                          collect_timeout=8.0), 0.2, 0.1, goal_lead_s=0.3, settle_s=1.0)
    rng = np.random.default_rng(3)
    emulator = RssiEmulator(READERS, TRUE_A, TRUE_N, shadowing_db=4.0, rng=rng)
    probe.start(0.0)
    goal = next(e for k in range(0, 2000, 20) for e in probe.add(k * 0.01, [
        (i, v) for i, v in emulator.sample([4.0, 5.0, TAG]) if v is not None]) if isinstance(e, GoalEvent))
    results = {order: _init_in_arrival_order(order, goal)
               for order in ("odometry_first", "readings_first", "lagging", "leading")}
    for order, (goals, done) in results.items():
        assert [(g.t_start, g.duration, tuple(g.relative)) for g in goals] == \
            [(goal.t_start, goal.duration, tuple(goal.relative))], order
        assert isinstance(done, InitDone) and done.refined is not None, (order, done)
    reference = results["odometry_first"][1]
    for order, (_, done) in results.items():
        assert done.result.t == reference.result.t, order
        # the stamp it is published at: the last reading's, whichever topic completed it
        assert done.t_ready == reference.result.t, order
        np.testing.assert_array_equal(done.pose, reference.pose, err_msg=order)
        np.testing.assert_array_equal(done.covariance, reference.covariance, err_msg=order)


# --------------------------------------------------------------------------------------------
# The lagged filter: measurements fused at their stamps
# --------------------------------------------------------------------------------------------

def _drive(lagged: LaggedPoseFilter, steps: int, omega, start: int = 0, hook=None) -> None:
    for k in range(start, start + steps):
        if hook:
            hook(k)
        lagged.step(k * 0.01, omega)


def _fix_update(xy, t):
    covariance = np.diag([0.04, 0.04])
    return lambda f: f.update_position_fix(np.asarray(xy), covariance, t)


def test_a_measurement_counts_at_its_stamp_however_late_it_arrives_within_the_delay():
    omega = wheel_speeds_from_body_twist((0.2, 0.05, 0.1), PARAMS)
    results = []
    for arrival in (40, 45, 50):                     # stamped at period 40, delay 10 periods: due at period 50
        lagged = LaggedPoseFilter(PoseFilter(PARAMS, [0, 0, 0], np.eye(3) * 0.01), delay_s=0.1, history_s=1.0)
        _drive(lagged, 100, omega, hook=lambda k, a=arrival, f=lagged: f.add(0.40, _fix_update([0.1, 0.05], 0.40))
               if k == a else None)
        results.append((lagged.pose, lagged.covariance))
        assert lagged.late == 0
    for pose, covariance in results[1:]:
        assert np.array_equal(pose, results[0][0]) and np.array_equal(covariance, results[0][1])
    # and it is the same as fusing at period 40 directly
    direct = PoseFilter(PARAMS, [0, 0, 0], np.eye(3) * 0.01)
    for k in range(1, 100):
        direct.predict(omega, omega, 0.01)
        if k == 40:
            direct.update_position_fix(np.array([0.1, 0.05]), np.diag([0.04, 0.04]), 0.40)
    assert np.allclose(results[0][0], direct.pose, atol=1e-12)
    assert np.allclose(results[0][1], direct.covariance, atol=1e-12)


def test_a_measurement_arriving_after_its_due_period_is_fused_at_its_stamp_and_counted_late():
    omega = wheel_speeds_from_body_twist((0.2, 0.05, 0.1), PARAMS)
    runs = {}
    for arrival in (50, 51, 70):                     # due at period 50: 51 and 70 come after it went out
        lagged = LaggedPoseFilter(PoseFilter(PARAMS, [0, 0, 0], np.eye(3) * 0.01), delay_s=0.1, history_s=1.0)
        outputs = []
        _drive(lagged, 100, omega, hook=lambda k, a=arrival, f=lagged: (
            f.add(0.40, _fix_update([0.1, 0.05], 0.40)) if k == a else None, outputs.append(f.pose)))
        runs[arrival] = (lagged.late, lagged.pose, np.array(outputs))
    assert [runs[a][0] for a in (50, 51, 70)] == [0, 1, 1]
    # the final estimate is the same (fused at its stamp), the periods between went out without it
    assert np.allclose(runs[70][1], runs[50][1], atol=1e-12)
    assert np.max(np.abs(runs[70][2][52:70] - runs[50][2][52:70])) > 1e-4


def test_a_measurement_older_than_the_history_is_dropped():
    omega = np.zeros(4)
    lagged = LaggedPoseFilter(PoseFilter(PARAMS, [0, 0, 0], np.eye(3) * 0.01), delay_s=0.1, history_s=0.5)
    _drive(lagged, 200, omega)
    before = lagged.pose
    lagged.add(0.5, _fix_update([1.0, 1.0], 0.5))
    _drive(lagged, 1, omega, start=200)
    assert lagged.too_old == 1
    assert np.array_equal(lagged.pose, before)


def test_a_scheduled_reset_happens_at_its_period_and_discards_older_measurements():
    omega = wheel_speeds_from_body_twist((0.1, 0.0, 0.0), PARAMS)
    lagged = LaggedPoseFilter(PoseFilter(PARAMS, [0, 0, 0], np.eye(3)), delay_s=0.1, history_s=1.0)
    _drive(lagged, 50, omega)
    lagged.schedule_reset(0.7, [5.0, 6.0, 1.0], np.eye(3) * 1e-3)
    lagged.add(0.6, _fix_update([0.0, 0.0], 0.6))         # before the reset: discarded
    _drive(lagged, 20, omega, start=50)                   # periods 0.50 .. 0.69
    assert lagged.t_reset is None and lagged.pose[0] < 1.0
    _drive(lagged, 1, omega, start=70)
    assert lagged.t_reset == pytest.approx(0.70)
    assert np.array_equal(lagged.pose, [5.0, 6.0, 1.0])
    assert lagged.discarded_before_reset == 1 and lagged.late_resets == 0
    lagged.schedule_reset(0.70, [1.0, 1.0, 0.0], np.eye(3) * 1e-3)   # its period went out: at the next
    _drive(lagged, 1, omega, start=71)
    assert lagged.t_reset == pytest.approx(0.71) and lagged.late_resets == 1


# --------------------------------------------------------------------------------------------
# Output smoothing
# --------------------------------------------------------------------------------------------

def test_smoothed_output_follows_a_correction_with_its_time_constant_and_no_jump():
    omega = wheel_speeds_from_body_twist((0.2, 0.0, 0.0), PARAMS)
    smoother = CorrectionSmoother(PARAMS, time_constant_s=0.5)
    pose_filter = PoseFilter(PARAMS, [0, 0, 0], np.eye(3) * 1e-4)
    smoother.reset(pose_filter.pose)
    gaps, steps = [], []
    previous = smoother.pose.copy()
    for k in range(1, 301):
        pose_filter.predict(omega, omega, 0.01)
        if k == 100:
            pose_filter.reset(pose_filter.pose + [0.0, 0.10, 0.0], pose_filter.covariance, 1.0)  # a 10 cm correction
        out = smoother.step(pose_filter.pose, omega, omega, 0.01)
        gaps.append(pose_filter.pose[1] - out[1])
        steps.append(np.hypot(*(out[:2] - previous[:2])))
        previous = out
    gaps = np.array(gaps)
    assert abs(gaps[98]) < 1e-12                          # no correction yet: the same dead reckoning
    assert gaps[149] == pytest.approx(0.10 * math.exp(-0.5 / 0.5), rel=0.02)   # 0.5 s after: 1/e left
    assert max(steps) < 0.2 * 0.01 + 0.10 * 0.021        # per period: the motion plus 2 % of the gap


# --------------------------------------------------------------------------------------------
# Calibration and static fixes
# --------------------------------------------------------------------------------------------

def test_calibration_grid_stays_inside_the_reader_triangle():
    grid = calibration_grid(READERS, 0.5, margin=0.2)
    assert len(grid) > 10
    hull = READERS[:, :2]
    for p in grid:
        signs = [(b - a)[0] * (p - a)[1] - (b - a)[1] * (p - a)[0] for a, b in zip(hull, np.roll(hull, -1, axis=0))]
        assert all(s > 0 for s in signs) or all(s < 0 for s in signs)


def test_trimmed_fit_is_not_tilted_by_multipath_outliers():
    rng = np.random.default_rng(5)
    d = np.repeat(np.linspace(0.5, 6.0, 40), 25)
    rssi = -50.0 - 25.0 * np.log10(d) + 2.0 * rng.standard_normal(d.size)
    far = d > 4.0
    rssi[far & (rng.random(d.size) < 0.2)] -= 25.0       # one-sided excursions at long range
    fit, keep = fit_log_distance_trimmed(d, rssi)
    from omniguide_core.localization.radio import fit_log_distance
    plain = fit_log_distance(d, rssi)
    assert abs(fit.n - 2.5) < 0.05 < abs(plain.n - 2.5)
    assert fit.residual_rms_db < 2.3 < plain.residual_rms_db
    assert keep.sum() < d.size


def test_static_fix_error_grows_with_the_shadowing():
    positions = [(0.175, 2.40), (0.70, 3.00)]
    mean = {}
    for sigma in (0.5, 4.0):
        emulator = RssiEmulator(READERS, TRUE_A, TRUE_N, shadowing_db=sigma, rng=np.random.default_rng(1))
        errors = static_fix_errors(emulator, true_calibrations(max(sigma, 1.0)), positions, TAG, 25, 20)
        assert np.all(np.isfinite(errors))
        mean[sigma] = float(np.mean(errors))
    # measured: 0.12 m at 0.5 dB (integer dBm and a poor geometry outside the readers' triangle), 0.7 m at 4 dB
    assert mean[0.5] < 0.2
    assert mean[4.0] > 3.0 * mean[0.5]


# --------------------------------------------------------------------------------------------
# Run parameters and the trajectory from an estimated start
# --------------------------------------------------------------------------------------------

def test_run_params_follow_the_feedback_and_refuse_uncalibrated_readers():
    config = REPO / "config"
    path = str(config / "scenarios" / "experiment_via_points.yaml")
    off, extra = localization_run_params(config, load_scenario(path, ["controller.feedback=odom"]), {}, 0.2, 0.1)
    assert extra == 0.0 and all(params == {"enabled": False} for params in off.values())
    fused = load_scenario(path)
    assert fused.controller.feedback == "fused"     # the file's, and the default
    on, extra = localization_run_params(config, fused, {"wheel_radius": 0.0508}, 0.2, 0.1)
    assert on["ekf"]["readers"] == [v for r in fused.zigbee.readers for v in r]
    assert on["zigbee_emulator"]["seed"] == fused.seed and on["zigbee_emulator"]["shadowing_db"] == 4.0
    assert "site_readers" not in on["localizer"] and "site_readers" not in on["ekf"]   # truth stays in the emulator
    assert on["ekf"]["initial_pose_guess"] != list(fused.initial_pose)
    assert 20.0 < extra < 60.0
    odd = dataclasses.replace(fused, zigbee=dataclasses.replace(fused.zigbee, readers=((1, 1, 0.7), (5, 1, 0.7), (3, 6, 0.7))))
    with pytest.raises(LocalizationError, match="calibrate --readers"):
        localization_run_params(config, odd, {}, 0.2, 0.1)


def test_waypoint_trajectory_starts_from_the_estimated_pose():
    scenario_file = REPO / "config" / "scenarios" / "experiment_via_points.yaml"
    trajectory = trajectory_from_estimated_start(scenario_file, [4.1, 6.4, 1.5])
    start = trajectory.sample(0.0).pose
    assert np.allclose(start[:2], [4.1, 6.4])
    assert np.allclose(trajectory.sample(trajectory.duration + 1.0).pose[:2], [4.0, 10.0])


def test_compose_pose_and_the_time_bound():
    assert np.allclose(compose_pose([1.0, 2.0, math.pi / 2], [1.5, 0.0, 0.0]), [1.0, 3.5, math.pi / 2])
    request = MoveRequest(0.0, 1.5)
    bound = initialization_time_bound(25, 5.0, request, 0.2, 0.1, 0.3, 1.0, 8.0)
    # two 8 s windows (collect timeout), 14.06 s move (1.875 * 1.5 / 0.2), lead and settling
    assert bound == pytest.approx(2 * 8.0 + 0.3 + 1.875 * 1.5 / 0.2 + 1.0)
