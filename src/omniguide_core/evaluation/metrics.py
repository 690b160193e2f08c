"""Tracking, control and localization metrics of a run, and the metrics document (JSON).

Every function here measures a :class:`~omniguide_core.evaluation.run_record.RunRecord` (numpy
arrays on the control-rate time base, SI units), to which a live ROS run and a bag replay both
reduce, so they give the same numbers; asynchronous streams are put on that time base with
:func:`~omniguide_core.evaluation.run_record.align_to` (zero-order hold).

The thesis reports tracking error as a mean and standard deviation in cm (Tables 3.2, 3.3)
without saying how it was measured (thesis-notes, "Figures"). We therefore report both the
time-indexed distance |p_truth(t) - p_ref(t)| and the cross-track distance from p_truth(t) to
the reference *path* (:mod:`~omniguide_core.evaluation.path_distance`), after a stated transient.
Internally everything is metres/radians; the report dictionaries carry the thesis's display units
in their key names (``_cm``, ``_deg``) and the conversion happens only where those dictionaries
are filled.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from omniguide_core.evaluation.path_distance import distance_to_polyline
from omniguide_core.evaluation.run_record import TIME_TOLERANCE_S, MetricsError, RunRecord, align_to, valid_rows
from omniguide_core.platform.kinematics import wrap_angle

# Display units of the report dictionaries (the thesis tables are in cm and degrees).
REPORT_CM_PER_M = 100.0
REPORT_DEG_PER_RAD = 180.0 / math.pi

# A period longer than this many nominal periods is a deadline miss.
MISSED_PERIOD_FACTOR = 1.5
# Significant digits kept in reports: stable JSON across numpy SIMD paths, far below noise.
_REPORT_SIGNIFICANT_DIGITS = 12


# --------------------------------------------------------------------------------------------
# Small numeric helpers
# --------------------------------------------------------------------------------------------

def pose_error(estimate: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Pose error estimate - reference, (n, 3) world frame, heading wrapped to (-pi, pi]."""
    error = np.array(estimate, dtype=float) - np.asarray(reference, dtype=float)
    error[:, 2] = wrap_angle(error[:, 2])
    return error


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def _report_float(value: float | None) -> float | None:
    """A JSON-safe float: non-finite becomes None, digits trimmed for byte-stable output."""
    if value is None:
        return None
    value = float(value)
    if not math.isfinite(value):
        return None
    return float(f"{value:.{_REPORT_SIGNIFICANT_DIGITS}g}")


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------

def _finite_scalar(name: str, value: Any, minimum: float | None = None, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise MetricsError(f"'{name}' must be a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise MetricsError(f"'{name}' must be finite, got {value}")
    if minimum is not None and (value < minimum or (strict and value == minimum)):
        raise MetricsError(f"'{name}' must be {'>' if strict else '>='} {minimum}, got {value}")
    return value


class NoSamplesAfterTransient(MetricsError):
    """A record that ends before its transient does (a fused run whose pose initialization was
    retried spends the scenario's time on it): nothing to judge the tracking by."""


def after_transient(record: RunRecord, transient_s: float) -> np.ndarray:
    """Mask of samples with t - t[0] >= transient_s; raises NoSamplesAfterTransient if none remain."""
    transient_s = _finite_scalar("transient_s", transient_s, minimum=0.0)
    mask = (record.t - record.t[0]) >= transient_s - TIME_TOLERANCE_S
    if not np.any(mask):
        raise NoSamplesAfterTransient(f"no samples after a transient of {transient_s} s "
                                      f"(record lasts {record.duration_s:.3f} s)")
    return mask


def tracking_metrics_or_unknown(record: RunRecord, transient_s: float) -> dict[str, Any]:
    """tracking_metrics, or for a record that ends within its transient only ``transient_s`` and
    ``unknown_because`` (the reason): the rest of a run's metrics still stand."""
    try:
        return tracking_metrics(record, transient_s)
    except NoSamplesAfterTransient as exc:
        return {"transient_s": float(transient_s), "unknown_because": str(exc)}


def tracking_metrics(record: RunRecord, transient_s: float) -> dict[str, float | int]:
    """Tracking error of the ground truth against the reference, after ``transient_s``.

    mean/std/rms/max: time-indexed distance |p_truth(t) - p_ref(t)|; cross_track_*: distance
    from p_truth(t) to the reference path; heading: wrapped theta_truth - theta_ref.
    vs_feedback: |p_feedback(t) - p_ref(t)|, the error the controller believes in. Standard
    deviations are population (ddof = 0).
    """
    mask = after_transient(record, transient_s)
    error = pose_error(record.truth_pose[mask], record.reference_pose[mask])
    distance = np.hypot(error[:, 0], error[:, 1])
    cross_track = distance_to_polyline(record.truth_pose[mask, :2], record.path_polyline())
    believed = record.feedback_pose[mask, :2] - record.reference_pose[mask, :2]
    cm = REPORT_CM_PER_M
    return {
        "mean_cm": float(np.mean(distance)) * cm,
        "std_cm": float(np.std(distance)) * cm,
        "rms_cm": _rms(distance) * cm,
        "max_cm": float(np.max(distance)) * cm,
        "cross_track_mean_cm": float(np.mean(cross_track)) * cm,
        "cross_track_std_cm": float(np.std(cross_track)) * cm,
        "heading_rms_deg": _rms(error[:, 2]) * REPORT_DEG_PER_RAD,
        "vs_feedback_mean_cm": float(np.mean(np.hypot(believed[:, 0], believed[:, 1]))) * cm,
        "transient_s": float(transient_s),
        "n_samples": int(np.count_nonzero(mask)),
    }


def missed_periods(t: np.ndarray, rate_hz: float) -> int:
    """Control periods missed: a gap of g nominal periods (g > 1.5) misses round(g) - 1 of them."""
    periods = np.diff(t) * rate_hz
    late = periods[periods > MISSED_PERIOD_FACTOR]
    return int(np.sum(np.rint(late) - 1.0))


def control_metrics(record: RunRecord, rate_hz: float, beta_true: float | None = None) -> dict[str, Any]:
    """Timing, saturation and adaptation figures of a run.

    achieved_rate_hz = (n - 1) / (t[-1] - t[0]); beta is r / k of Section 3.4 (erratum 6);
    ``beta_true`` may be None when unknown (hardware).
    """
    rate_hz = _finite_scalar("rate_hz", rate_hz, minimum=0.0, strict=True)
    if beta_true is not None:
        beta_true = _finite_scalar("beta_true", beta_true, minimum=0.0, strict=True)
    duration = record.duration_s
    return {
        "rate_hz": rate_hz,
        "achieved_rate_hz": (record.n - 1) / duration if duration > 0.0 else None,
        "missed_periods": missed_periods(record.t, rate_hz),
        "saturated_fraction": float(np.mean(record.saturated)),
        "beta_hat_final": float(record.beta_hat[-1]),
        "beta_true": beta_true,
        "voltage_rms": _rms(record.voltage),
        "voltage_max_abs": float(np.max(np.abs(record.voltage))),
    }


def _estimate_errors(prefix: str, estimate: np.ndarray, truth: np.ndarray) -> dict[str, float | int]:
    ok = valid_rows(estimate)
    result: dict[str, float | int] = {f"{prefix}_samples": int(np.count_nonzero(ok)),
                                      f"{prefix}_missing_samples": int(np.count_nonzero(~ok))}
    if np.any(ok):
        error = pose_error(estimate[ok], truth[ok])
        result[f"{prefix}_rms_cm"] = _rms(np.hypot(error[:, 0], error[:, 1])) * REPORT_CM_PER_M
        result[f"{prefix}_heading_rms_deg"] = _rms(error[:, 2]) * REPORT_DEG_PER_RAD
    return result


def normalized_estimation_error_squared(error: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """NEES e^T P^-1 e per sample; its mean is 3 for a consistent 3-state filter."""
    solved = np.linalg.solve(cov, error[:, :, None])[:, :, 0]
    return np.einsum("ni,ni->n", error, solved)


def initialization_errors(t_init: float, pose_init: Any, t_truth: Any, truth_pose: Any) -> dict[str, float]:
    """The pose initialization (2.3.3.5) against ground truth: when it took effect (seconds from the
    first truth sample) and its position [cm] and heading [deg] errors against the truth then."""
    truth_then = align_to([t_init], t_truth, truth_pose)[0]
    if not np.all(np.isfinite(truth_then)):
        raise MetricsError(f"no ground truth at or before the initial pose's stamp {t_init}")
    error = pose_error(np.asarray(pose_init, dtype=float)[None, :], truth_then[None, :])[0]
    return {"init_time_s": float(t_init - np.min(np.asarray(t_truth, dtype=float))),
            "init_error_cm": float(math.hypot(error[0], error[1]) * REPORT_CM_PER_M),
            "init_heading_error_deg": float(abs(math.degrees(error[2])))}


def localization_metrics(record: RunRecord, init: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Estimate errors against ground truth over the whole run (rows with estimates only).

    ``init`` entries (e.g. ``init_position_error_cm`` of the ZigBee static fix) pass through;
    their keys must start with ``init_``.
    """
    result: dict[str, Any] = {}
    if record.fused_pose is not None:
        result.update(_estimate_errors("fused", record.fused_pose, record.truth_pose))
        if record.fused_cov is not None and result["fused_samples"] > 0:
            ok = valid_rows(record.fused_pose)
            error = pose_error(record.fused_pose[ok], record.truth_pose[ok])
            try:
                result["fused_nees_mean"] = float(np.mean(normalized_estimation_error_squared(error, record.fused_cov[ok])))
            except np.linalg.LinAlgError as exc:
                raise MetricsError("'fused_cov' has a singular covariance on a row with an estimate") from exc
    if record.odom_pose is not None:
        result.update(_estimate_errors("odom", record.odom_pose, record.truth_pose))
    if record.zigbee_fix_t is not None:
        ok = valid_rows(record.zigbee_fix_xy)
        result["zigbee_fix_count"] = int(np.count_nonzero(ok))
        result["zigbee_fix_missing"] = int(np.count_nonzero(~ok))
        if np.any(ok):
            error = record.zigbee_fix_xy[ok] - record.zigbee_truth_xy[ok]
            result["zigbee_fix_rms_cm"] = _rms(np.hypot(error[:, 0], error[:, 1])) * REPORT_CM_PER_M
    for key, value in (init or {}).items():
        if not str(key).startswith("init_"):
            raise MetricsError(f"localization init entry '{key}' must be named 'init_...'")
        result[str(key)] = _finite_scalar(str(key), value)
    return result


# --------------------------------------------------------------------------------------------
# The metrics document
# --------------------------------------------------------------------------------------------

def _report(value: Any) -> Any:
    """Recursively turn numbers into JSON-safe, byte-stable values."""
    if isinstance(value, Mapping):
        return {str(k): _report(v) for k, v in value.items()}
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return _report_float(value)
    return value


def _required(info: Mapping[str, Any], section: str, key: str) -> Any:
    if key not in info:
        raise MetricsError(f"'{section}' lacks required key '{key}' (has: {', '.join(sorted(info))})")
    return info[key]


def _required_text(info: Mapping[str, Any], section: str, key: str) -> str:
    value = _required(info, section, key)
    if not isinstance(value, str) or not value:
        raise MetricsError(f"'{section}.{key}' must be a non-empty string, got {value!r}")
    return value


def build_metrics(record: RunRecord, scenario_info: Mapping[str, Any], run_info: Mapping[str, Any],
                  localization_init: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The metrics document of one run: tracking, control, run, scenario (and localization).

    scenario_info needs: name, seed, controller, feedback, rate_hz, transient_s; optional
    beta_true. run_info needs: wall_s (> 0), mode. Same arrays and info give a byte-identical
    ``json.dumps(..., sort_keys=True)`` (wall_s aside, which the caller measures).
    """
    seed = _required(scenario_info, "scenario_info", "seed")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise MetricsError(f"'scenario_info.seed' must be an integer, got {seed!r}")
    wall_s = _finite_scalar("run_info.wall_s", _required(run_info, "run_info", "wall_s"), minimum=0.0, strict=True)
    metrics: dict[str, Any] = {
        "tracking": tracking_metrics_or_unknown(record, _required(scenario_info, "scenario_info", "transient_s")),
        "control": control_metrics(record, _required(scenario_info, "scenario_info", "rate_hz"),
                                   scenario_info.get("beta_true")),
        "run": {
            "sim_duration_s": record.duration_s,
            "wall_s": wall_s,
            "rtf": record.duration_s / wall_s,
            "mode": _required_text(run_info, "run_info", "mode"),
        },
        "scenario": {
            "name": _required_text(scenario_info, "scenario_info", "name"),
            "seed": int(seed),
            "controller": _required_text(scenario_info, "scenario_info", "controller"),
            "feedback": _required_text(scenario_info, "scenario_info", "feedback"),
        },
    }
    if record.has_estimates or localization_init:
        metrics["localization"] = localization_metrics(record, localization_init)
    return _report(metrics)


def metrics_json(metrics: Mapping[str, Any]) -> str:
    """Canonical JSON text of a metrics document (sorted keys, no NaN)."""
    return json.dumps(_report(metrics), sort_keys=True, indent=2, allow_nan=False) + "\n"


def write_metrics_json(path: str | Path, metrics: Mapping[str, Any]) -> Path:
    """Write the metrics document as canonical JSON; returns the path written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(metrics_json(metrics), encoding="utf-8")
    return path


def stamp_gaps(stamps_s: np.ndarray, period_s: float) -> dict[str, Any] | None:
    """The periods a per-period stream lacks between its first and last stamp: each gap's span
    (the stamps either side) and the periods missing in it; None when nothing is missing.

    A gap is a step of more than 1.5 periods (a stamp rounded to the ns is never that far off);
    ``missing_periods`` counts the periods strictly between the two stamps. What a bag recorded
    on one side of a link says the other side never sent (an EKF that got no wheel states)."""
    t = np.unique(np.asarray(stamps_s, dtype=float))
    steps = np.diff(t)
    where = np.flatnonzero(steps > 1.5 * period_s)
    if where.size == 0:
        return None
    missing = np.rint(steps[where] / period_s).astype(int) - 1
    return {"gaps": int(where.size), "missing_periods": int(missing.sum()),
            "spans_s": [[round(float(t[i]), 6), round(float(t[i + 1]), 6)] for i in where]}
