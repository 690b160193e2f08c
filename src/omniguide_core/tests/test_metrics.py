"""Metrics and plots from synthetic records whose right answers are known in closed form."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from omniguide_core.evaluation.metrics import (
    build_metrics,
    control_metrics,
    localization_metrics,
    stamp_gaps,
    tracking_metrics,
    write_metrics_json,
)
from omniguide_core.evaluation.path_distance import distance_to_polyline
from omniguide_core.evaluation.plots import write_all_plots
from omniguide_core.evaluation.run_record import MetricsError, RunRecord, align_to
from omniguide_core.platform.kinematics import wrap_angle

RATE_HZ = 100.0


def _time_base(n: int, rate_hz: float = RATE_HZ) -> np.ndarray:
    return np.arange(n) / rate_hz


def _line_reference(t: np.ndarray, speed: float = 0.2) -> np.ndarray:
    """A 45-degree line at `speed` m/s, heading pi/4 (the thesis's 3.5.7 experiment shape)."""
    s = speed * t
    return np.column_stack((2.5 + s * math.cos(math.pi / 4), 1.0 + s * math.sin(math.pi / 4),
                            np.full_like(t, math.pi / 4)))


def _record(t: np.ndarray, reference: np.ndarray, truth: np.ndarray, **overrides) -> RunRecord:
    n = t.size
    fields = dict(t=t, truth_pose=truth, reference_pose=reference, feedback_pose=truth,
                  voltage=np.zeros((n, 4)), saturated=np.zeros(n, dtype=bool), beta_hat=np.full(n, 3.0))
    fields.update(overrides)
    return RunRecord(**fields)


def _scenario_info() -> dict:
    return {"name": "line", "seed": 7, "controller": "adaptive_backstepping", "feedback": "fused",
            "rate_hz": RATE_HZ, "transient_s": 1.0, "beta_true": 0.0508 / 0.015}


# ------------------------------------------------------------------------------------------
# Tracking
# ------------------------------------------------------------------------------------------

def test_constant_offset_of_3_cm_gives_mean_3_std_0_rms_3():
    t = _time_base(500)
    reference = _line_reference(t)
    offset = np.array([0.018, -0.024, 0.0])  # |offset| = 0.03 m
    m = tracking_metrics(_record(t, reference, reference + offset), transient_s=0.0)
    assert m["mean_cm"] == pytest.approx(3.0, abs=1e-9)
    assert m["std_cm"] == pytest.approx(0.0, abs=1e-9)
    assert m["rms_cm"] == pytest.approx(3.0, abs=1e-9)
    assert m["max_cm"] == pytest.approx(3.0, abs=1e-9)
    assert m["heading_rms_deg"] == pytest.approx(0.0, abs=1e-12)
    assert m["n_samples"] == 500


def test_cross_track_is_the_perpendicular_part_of_the_offset():
    t = _time_base(500)
    reference = np.column_stack((0.2 * t, np.zeros_like(t), np.zeros_like(t)))  # along +x
    truth = reference + np.array([0.018, 0.024, 0.0])  # 1.8 cm ahead, 2.4 cm to the left
    path = np.array([[-1.0, 0.0], [5.0, 0.0]])  # the path extends past both ends of the run
    m = tracking_metrics(_record(t, reference, truth, reference_path=path), transient_s=0.0)
    assert m["mean_cm"] == pytest.approx(3.0, abs=1e-9)
    assert m["cross_track_mean_cm"] == pytest.approx(2.4, abs=1e-9)
    assert m["cross_track_std_cm"] == pytest.approx(0.0, abs=1e-9)


def test_lagged_truth_on_the_path_has_zero_cross_track_but_a_time_indexed_error():
    radius, omega, lag = 1.0, 0.5, 0.5
    t = _time_base(2000)

    def circle(time):
        return np.column_stack((radius * np.cos(omega * time), radius * np.sin(omega * time),
                                wrap_angle(omega * time + math.pi / 2)))

    m = tracking_metrics(_record(t, circle(t), circle(t - lag)), transient_s=0.0)
    chord_cm = 2.0 * radius * math.sin(omega * lag / 2.0) * 100.0  # 24.94 cm
    assert m["mean_cm"] == pytest.approx(chord_cm, abs=1e-6)
    assert m["std_cm"] == pytest.approx(0.0, abs=1e-6)
    # polyline chords of a 5 mm step on a 1 m circle sag by 3e-6 m
    assert m["cross_track_mean_cm"] < 1e-3
    assert m["heading_rms_deg"] == pytest.approx(math.degrees(omega * lag), abs=1e-9)


def test_heading_error_wraps_across_pi():
    t = _time_base(100)
    reference = np.column_stack((np.zeros((100, 2)), np.full(100, math.pi - 0.01)))
    truth = np.column_stack((np.zeros((100, 2)), np.full(100, -math.pi + 0.01)))
    m = tracking_metrics(_record(t, reference, truth), transient_s=0.0)
    assert m["heading_rms_deg"] == pytest.approx(math.degrees(0.02), abs=1e-9)  # 1.146, not 358.9
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(1.5 * math.pi) == pytest.approx(-0.5 * math.pi)


def test_transient_is_excluded_including_its_boundary_sample():
    t = np.arange(1000) / 100.0
    t[200] = np.nextafter(2.0, 0.0)  # a stamp that float accumulation left one ulp short of 2 s
    reference = _line_reference(t)
    truth = reference.copy()
    truth[:200, 1] += 0.5   # 50 cm off during the first 2 s
    truth[200:, 1] += 0.01  # 1 cm after
    record = _record(t, reference, truth)
    after = tracking_metrics(record, transient_s=2.0)
    assert after["n_samples"] == 800
    assert after["mean_cm"] == pytest.approx(1.0, abs=1e-9)
    assert after["max_cm"] == pytest.approx(1.0, abs=1e-9)
    whole = tracking_metrics(record, transient_s=0.0)
    assert whole["mean_cm"] == pytest.approx((200 * 50.0 + 800 * 1.0) / 1000, abs=1e-9)  # 10.8
    with pytest.raises(MetricsError, match="no samples after a transient"):
        tracking_metrics(record, transient_s=20.0)


def test_feedback_error_is_what_the_controller_believes():
    t = _time_base(300)
    reference = _line_reference(t)
    truth = reference + np.array([0.05, 0.0, 0.0])
    feedback = reference + np.array([0.0, 0.01, 0.0])  # the estimate says 1 cm; truth is 5 cm off
    m = tracking_metrics(_record(t, reference, truth, feedback_pose=feedback), transient_s=0.0)
    assert m["vs_feedback_mean_cm"] == pytest.approx(1.0, abs=1e-9)
    assert m["mean_cm"] == pytest.approx(5.0, abs=1e-9)


def test_distance_to_polyline_matches_a_brute_force_over_unsimplified_segments():
    rng = np.random.default_rng(3)
    s = np.linspace(0.0, 2.0 * math.pi, 4001)
    polyline = np.column_stack((2.0 * (1 + np.cos(s)) * np.cos(s), 2.0 * (1 + np.cos(s)) * np.sin(s)))  # cardioid
    points = rng.uniform(-1.0, 4.5, size=(300, 2))
    expected = np.full(points.shape[0], np.inf)
    for a, b in zip(polyline[:-1], polyline[1:]):
        d = b - a
        u = np.clip((points - a) @ d / (d @ d), 0.0, 1.0)
        expected = np.minimum(expected, np.linalg.norm(points - a - u[:, None] * d, axis=1))
    assert np.max(np.abs(distance_to_polyline(points, polyline) - expected)) < 2e-6


# ------------------------------------------------------------------------------------------
# Control timing
# ------------------------------------------------------------------------------------------

def test_missed_periods_counted_from_gaps_in_the_time_base():
    t = list(_time_base(1000))
    del t[500:502]   # one gap of 3 periods: 2 missed
    del t[300]       # one gap of 2 periods: 1 missed
    t = np.array(t)
    t[100] += 0.004  # 1.4 periods of jitter then 0.6: on time
    n = t.size
    saturated = np.zeros(n, dtype=bool)
    saturated[:n // 4] = True
    beta_hat = np.linspace(2.0, 3.5, n)
    voltage = np.tile([3.0, -3.0, 4.0, -4.0], (n, 1))
    line = _line_reference(t)
    m = control_metrics(_record(t, line, line, saturated=saturated, beta_hat=beta_hat, voltage=voltage),
                        rate_hz=RATE_HZ, beta_true=3.2)
    assert m["missed_periods"] == 3
    assert m["achieved_rate_hz"] == pytest.approx((n - 1) / 9.99, rel=1e-12)  # 99.7 Hz
    assert m["saturated_fraction"] == pytest.approx(0.25, abs=1 / n)
    assert m["beta_hat_final"] == pytest.approx(3.5)
    assert m["beta_true"] == 3.2
    assert m["voltage_rms"] == pytest.approx(math.sqrt(12.5))
    assert m["voltage_max_abs"] == pytest.approx(4.0)


# ------------------------------------------------------------------------------------------
# Localization
# ------------------------------------------------------------------------------------------

def test_nan_estimate_rows_are_excluded_and_counted():
    t = _time_base(600)
    truth = _line_reference(t)
    fused = truth + np.array([0.02, 0.0, 0.01])
    fused[:100] = np.nan  # no estimate during the first second
    cov = np.tile(np.diag([0.02 ** 2, 1.0, 0.01 ** 2]), (600, 1, 1))
    cov[:100] = np.nan
    odom = truth + np.array([0.0, 0.05, 0.0])
    fix_t = np.array([1.0, 2.0, 3.0])
    fix_truth = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    fix_xy = fix_truth + np.array([[0.3, 0.0], [np.nan, np.nan], [0.0, -0.4]])
    record = _record(t, truth, truth, fused_pose=fused, fused_cov=cov, odom_pose=odom,
                     zigbee_fix_t=fix_t, zigbee_fix_xy=fix_xy, zigbee_truth_xy=fix_truth)
    m = localization_metrics(record, init={"init_position_error_cm": 12.5})
    assert (m["fused_samples"], m["fused_missing_samples"]) == (500, 100)
    assert m["fused_rms_cm"] == pytest.approx(2.0, abs=1e-9)
    assert m["fused_heading_rms_deg"] == pytest.approx(math.degrees(0.01), abs=1e-9)
    assert m["fused_nees_mean"] == pytest.approx(2.0, abs=1e-9)  # 1 sigma in x and in heading
    assert (m["odom_missing_samples"], m["odom_rms_cm"]) == (0, pytest.approx(5.0, abs=1e-9))
    assert (m["zigbee_fix_count"], m["zigbee_fix_missing"]) == (2, 1)
    assert m["zigbee_fix_rms_cm"] == pytest.approx(100.0 * math.sqrt((0.09 + 0.16) / 2), abs=1e-9)  # 35.36
    assert m["init_position_error_cm"] == 12.5


def test_align_to_holds_the_latest_earlier_sample():
    t_target = np.array([0.0, 0.1, 0.2, 0.3, 0.6])
    values = np.array([[1.0, 10.0], [2.0, 20.0]])
    out = align_to(t_target, np.array([0.05, 0.25]), values)
    assert np.all(np.isnan(out[0]))
    np.testing.assert_array_equal(out[1:], [[1, 10], [1, 10], [2, 20], [2, 20]])
    stale = align_to(t_target, np.array([0.05, 0.25]), values, max_age_s=0.1)
    assert np.all(np.isnan(stale[[0, 2, 4]])) and np.array_equal(stale[[1, 3]], [[1, 10], [2, 20]])
    exact = align_to(np.array([0.25]), np.array([0.05, 0.25]), values)
    np.testing.assert_array_equal(exact, [[2, 20]])  # a sample stamped at the target time counts


# ------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("change, message", [
    ({"truth_pose": np.zeros((9, 3))}, "truth_pose' must have shape"),
    ({"voltage": np.zeros((10, 3))}, "voltage' must have shape"),
    ({"t": np.r_[0.0, 0.0, np.arange(2, 10) / 100]}, "strictly increasing"),
    ({"beta_hat": np.r_[np.nan, np.ones(9)]}, "beta_hat' contains NaN"),
    ({"fused_pose": np.r_[[[0.0, np.nan, 0.0]], np.zeros((9, 3))]}, "partly NaN"),
    ({"odom_pose": np.r_[[[0.0, np.inf, 0.0]], np.zeros((9, 3))]}, "odom_pose' contains inf"),
    ({"zigbee_fix_t": np.array([1.0])}, "go together"),
    ({"fused_cov": np.zeros((10, 3, 3))}, "without 'fused_pose'"),
])
def test_malformed_records_are_refused_with_the_field_named(change, message):
    change = dict(change)
    t = change.pop("t", _time_base(10))
    line = _line_reference(_time_base(10))
    with pytest.raises(MetricsError, match=message):
        _record(t, line, line, **change)


# ------------------------------------------------------------------------------------------
# The metrics document
# ------------------------------------------------------------------------------------------

def _rich_arrays() -> dict:
    rng = np.random.default_rng(11)
    t = _time_base(400)
    reference = _line_reference(t)
    truth = reference + rng.normal(0.0, 0.01, size=(400, 3))
    fused = truth + rng.normal(0.0, 0.005, size=(400, 3))
    fused[:20] = np.nan
    return dict(t=t, reference=reference, truth=truth,
                overrides=dict(feedback_pose=np.where(np.isnan(fused), truth, fused), fused_pose=fused,
                               voltage=rng.normal(0.0, 5.0, size=(400, 4)),
                               saturated=rng.random(400) < 0.1, beta_hat=np.linspace(3.0, 3.4, 400)))


def test_build_metrics_has_the_agreed_keys_and_is_byte_deterministic(tmp_path):
    documents = []
    for _ in range(2):
        a = _rich_arrays()  # fresh arrays each time: same numbers, different objects
        record = _record(a["t"], a["reference"], a["truth"], **{k: v.copy() for k, v in a["overrides"].items()})
        documents.append(build_metrics(record, _scenario_info(), {"wall_s": 2.0, "mode": "model"}))
    assert json.dumps(documents[0], sort_keys=True) == json.dumps(documents[1], sort_keys=True)
    m = documents[0]
    for key in ("mean_cm", "std_cm", "rms_cm", "max_cm", "cross_track_mean_cm", "heading_rms_deg",
                "transient_s", "vs_feedback_mean_cm"):
        assert isinstance(m["tracking"][key], float), key
    for key in ("rate_hz", "achieved_rate_hz", "missed_periods", "saturated_fraction", "beta_hat_final",
                "beta_true"):
        assert key in m["control"], key
    assert m["run"] == {"sim_duration_s": 3.99, "wall_s": 2.0, "rtf": pytest.approx(1.995), "mode": "model"}
    assert m["scenario"] == {"name": "line", "seed": 7, "controller": "adaptive_backstepping", "feedback": "fused"}
    assert m["localization"]["fused_missing_samples"] == 20
    assert m["control"]["beta_true"] == pytest.approx(3.3866666667)
    written = write_metrics_json(tmp_path / "out" / "metrics.json", m)
    assert json.loads(written.read_text()) == json.loads(json.dumps(m))


def test_build_metrics_without_estimates_or_true_beta_writes_null_not_nan(tmp_path):
    t = _time_base(200)
    line = _line_reference(t)
    info = _scenario_info()
    del info["beta_true"]
    m = build_metrics(_record(t, line, line), info, {"wall_s": 0.5, "mode": "pybullet"})
    assert "localization" not in m
    assert m["control"]["beta_true"] is None
    text = write_metrics_json(tmp_path / "m.json", m).read_text()
    assert "NaN" not in text and '"beta_true": null' in text
    with pytest.raises(MetricsError, match="lacks required key 'wall_s'"):
        build_metrics(_record(t, line, line), info, {"mode": "model"})


def test_a_record_that_ends_within_its_transient_keeps_every_metric_but_the_tracking(tmp_path):
    """A fused run whose pose initialization was retried can spend its scenario on it: 7.07 s of
    record against a 15 s transient (seen under the thesis_hall radio). Its control and run figures
    still stand; the tracking says why it is unknown, and the pictures are still drawn."""
    t = _time_base(707)                                     # 7.07 s at 100 Hz
    line = _line_reference(t)
    m = build_metrics(_record(t, line, line), {**_scenario_info(), "transient_s": 15.0}, {"wall_s": 1.0, "mode": "lockstep"})
    assert m["tracking"] == {"transient_s": 15.0,
                             "unknown_because": "no samples after a transient of 15.0 s (record lasts 7.060 s)"}
    assert m["control"]["rate_hz"] == RATE_HZ and m["run"]["sim_duration_s"] == pytest.approx(7.06)
    assert "NaN" not in write_metrics_json(tmp_path / "m.json", m).read_text()
    files = write_all_plots(_record(t, line, line), tmp_path / "plots", "line", transient_s=15.0)
    assert [f.name for f in files] == ["trajectory.png", "errors.png", "beta_hat.png", "voltages.png"]
    for f in files:
        _assert_png(f)
    with pytest.raises(MetricsError, match="no samples after a transient"):   # asked for directly: refused
        tracking_metrics(_record(t, line, line), 15.0)


# ------------------------------------------------------------------------------------------
# Plots
# ------------------------------------------------------------------------------------------

def _assert_png(path, min_bytes: int = 8000) -> None:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path.name
    assert len(data) > min_bytes, (path.name, len(data))


def test_plots_write_non_empty_png_files(tmp_path):
    a = _rich_arrays()
    n = a["t"].size
    cov = np.tile(np.eye(3) * 1e-4, (n, 1, 1))
    cov[:20] = np.nan
    record = _record(a["t"], a["reference"], a["truth"], fused_cov=cov, odom_pose=a["truth"] + 0.02,
                     zigbee_fix_t=np.array([1.0, 2.0]), zigbee_fix_xy=np.array([[3.0, 1.5], [3.2, 1.7]]),
                     zigbee_truth_xy=np.array([[2.8, 1.3], [3.1, 1.9]]), **a["overrides"])
    files = write_all_plots(record, tmp_path / "plots", "line", transient_s=1.0, beta_true=3.39, voltage_limit=24.0)
    assert [f.name for f in files] == ["trajectory.png", "errors.png", "beta_hat.png", "voltages.png",
                                       "localization.png"]
    for f in files:
        _assert_png(f)
    plain = write_all_plots(_record(a["t"], a["reference"], a["truth"]), tmp_path / "plain", "line")
    assert [f.name for f in plain] == ["trajectory.png", "errors.png", "beta_hat.png", "voltages.png"]
    for f in plain:
        _assert_png(f)


def test_initialization_errors_are_against_the_truth_at_the_initial_pose_stamp():
    from omniguide_core.evaluation.metrics import initialization_errors
    t_truth = np.arange(0.0, 50.0, 0.01) + 2.0                     # the run's truth starts at 2 s
    truth = np.column_stack([0.1 * t_truth, np.zeros_like(t_truth), np.full_like(t_truth, 3.1)])
    at = 40.005                                                   # between two truth samples: the one before holds
    held = truth[np.searchsorted(t_truth, at, side="right") - 1]
    pose = held + np.array([0.3, 0.4, 0.1])
    pose[2] = (pose[2] + np.pi) % (2 * np.pi) - np.pi             # wraps across +-pi: still 0.1 rad
    errors = initialization_errors(at, pose, t_truth, truth)
    assert errors["init_time_s"] == pytest.approx(38.005)
    assert errors["init_error_cm"] == pytest.approx(50.0)
    assert errors["init_heading_error_deg"] == pytest.approx(np.degrees(0.1))
    with pytest.raises(MetricsError):
        initialization_errors(1.0, pose, t_truth, truth)          # before any truth


def test_stamp_gaps_count_the_periods_a_stream_lacks():
    stamps = np.round(np.concatenate([np.arange(0.0, 1.0, 0.01), np.arange(1.5, 2.0, 0.01), [2.03]]), 2)
    assert stamp_gaps(stamps, 0.01) == {"gaps": 2, "missing_periods": 50 + 3, "spans_s": [[0.99, 1.5], [1.99, 2.03]]}
    assert stamp_gaps(np.round(np.arange(0.0, 5.0, 0.01), 2), 0.01) is None   # every period: none
    assert stamp_gaps(np.array([0.0, 0.01, 0.01, 0.02]), 0.01) is None       # a resend is no gap
