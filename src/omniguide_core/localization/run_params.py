"""Run parameters of the three localization nodes (zigbee_emulator, localizer, ekf) for the
orchestrator: from config/localization.yaml, the site's calibration and the scenario. ROS-free.
"""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from omniguide_core.localization.calibration import (
    ReaderSurvey,
    ShadowingModel,
    shadowing_model,
    site_survey,
    survey_rows,
)
from omniguide_core.localization.initialization import MoveRequest, initialization_time_bound
from omniguide_core.localization.reader_table import CALIBRATION_ROW, calibrations_for, reader_rows
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.platform.params import FRAME_KEYS

# --------------------------------------------------------------------------------------------
# Run parameters of the three localization nodes (for the orchestrator)
# --------------------------------------------------------------------------------------------

LOCALIZATION_NODES = ("zigbee_emulator", "localizer", "ekf")
DEFAULT_CALIBRATION_FILE = "zigbee_calibration.yaml"


def calibration_file(config_dir: str | Path, scenario) -> Path:
    """The ZigBee calibration a scenario runs with: its ``zigbee.calibration`` (a site's own,
    resolved when the scenario was loaded), else config_dir/zigbee_calibration.yaml."""
    own = scenario.zigbee.calibration
    return Path(own) if own is not None else Path(config_dir) / DEFAULT_CALIBRATION_FILE


def use_site_survey(node_params: dict[str, dict], rows: np.ndarray, model: ShadowingModel) -> None:
    """The localizer and the EKF of a run calibrated by its site survey's ``rows`` (survey_rows) and
    told the static shadowing its ``model`` found (calibration.shadowing_model): both take its
    per-reading part as rssi_sigma_db, its static std and its correlation distance."""
    flat = [float(v) for v in np.asarray(rows, dtype=float).ravel()]
    for name in ("localizer", "ekf"):
        node_params[name]["calibrated_readers"] = list(flat)
        node_params[name]["rssi_sigma_db"] = float(model.per_reading_db)
        node_params[name]["shadowing_static_db"] = float(model.static_db)
        node_params[name]["shadowing_correlation_m"] = float(model.correlation_m)


def calibrate_by_site_survey(node_params: dict[str, dict],
                             emulator_params: dict) -> tuple[list[ReaderSurvey], np.ndarray, ShadowingModel]:
    """The localizer and the EKF of ``node_params`` calibrated by a survey of the floor the zigbee
    emulator of ``emulator_params`` builds (calibration.site_survey): (the surveys, the calibration
    rows, the shadowing model) it gave them."""
    readers, surveys = site_survey(emulator_params)
    rows, model = survey_rows(readers, surveys), shadowing_model(surveys)
    use_site_survey(node_params, rows, model)
    return surveys, rows, model


def localization_enabled(setting: object, feedback: str) -> bool:
    """config/localization.yaml's ``enabled``: 'auto' (with fused feedback), true or false."""
    if setting == "auto":
        return feedback == "fused"
    if isinstance(setting, bool):
        return setting
    raise LocalizationError(f"omniguide_localization.enabled must be auto, true or false, got {setting!r}")


def loose_fix_age_bound_s(window_max_span_s: float, fix_delay_s: float) -> float:
    """How old a loose-mode EKF's last ZigBee update gets between healthy fixes, to the window span [s].

    A fix is stamped at its window's readings' mean time (:class:`FixWindow`) and fused
    ``fix_delay_s`` after that stamp; a window closes once every reader has ``window_size``
    readings, at the latest ``window_max_span_s`` after it opened. Consecutive stamps are one window
    (window_size / rate, 1 s at the defaults) apart when no reading is lost, longer when some are:
    at the emulator's 5 % dropout up to 1.37 s, within the span (test_localization_core). Just
    before the next fix is fused the last is that gap + fix_delay_s old. Heavier loss goes beyond
    (30 %: gaps to 2.2 s; with mean-time stamps only twice the span bounds a gap)."""
    return float(window_max_span_s) + float(fix_delay_s)


def zigbee_timeout_warning(ekf: dict, localizer: dict) -> str | None:
    """Why a loose-mode EKF's zigbee_timeout_s would say predict-only between healthy fixes, or None."""
    if not ekf.get("enabled") or ekf.get("mode") != "loose" or "window_max_span_s" not in localizer:
        return None
    bound = loose_fix_age_bound_s(localizer["window_max_span_s"], ekf["fix_delay_s"])
    timeout = float(ekf["zigbee_timeout_s"])
    if timeout >= bound:
        return None
    return (f"ekf.zigbee_timeout_s {timeout:g} s is below a loose-mode fix's age between healthy fixes, up to "
            f"localizer.window_max_span_s {localizer['window_max_span_s']:g} s + ekf.fix_delay_s "
            f"{ekf['fix_delay_s']:g} s = {bound:g} s: the EKF will say 'predict-only (zigbee timeout)' while "
            f"fixes arrive; set it to at least {bound:g} s")


def localization_run_params(config_dir: str | Path, scenario, robot: dict, goal_speed_mps: float,
                            goal_accel_mps2: float) -> tuple[dict[str, dict], float]:
    """ros__parameters of zigbee_emulator, localizer and ekf for a run, and the extra sim time the
    initialization needs.

    From config/localization.yaml (each node's section; the ``omniguide_localization`` section says
    when the nodes run), the calibration (:func:`calibration_file`: the scenario's
    ``zigbee.calibration`` or config/zigbee_calibration.yaml, what ``./omniguide calibrate`` fitted:
    the localizer and the EKF see only that) and the scenario's zigbee section (readers,
    shadowing_db, rate_hz) and seed. Disabled, each node gets ``enabled: false`` and idles. Every scenario reader
    must have a calibration (else LocalizationError saying how to make one).
    """
    from omniguide_core.platform.params import load_ros_params
    config_dir = Path(config_dir)
    path = config_dir / "localization.yaml"
    general = load_ros_params(path, "omniguide_localization")
    enabled = localization_enabled(general.get("enabled", "auto"), scenario.controller.feedback)
    if not enabled:
        return {name: {"enabled": False} for name in LOCALIZATION_NODES}, 0.0
    zigbee = scenario.zigbee
    readers = [float(v) for reader in zigbee.readers for v in reader]
    calibration_path = calibration_file(config_dir, scenario)
    calibration = load_ros_params(calibration_path, "localizer")
    rows = reader_rows(calibration.get("calibrated_readers", []), CALIBRATION_ROW, f"{calibration_path}: calibrated_readers")
    try:
        calibrations_for(np.array(zigbee.readers), rows)
    except LocalizationError as exc:
        raise LocalizationError(f"{exc}: e.g. ./omniguide calibrate --readers '{[list(r) for r in zigbee.readers]}' "
                                f"--out {calibration_path}") from exc
    layout = {"readers": readers, "calibrated_readers": [float(v) for v in rows.ravel()]}
    emulator = {**load_ros_params(path, "zigbee_emulator"), "enabled": True, "readers": readers,
                "shadowing_db": float(zigbee.shadowing_db), "rate_hz": float(zigbee.rate_hz),
                "seed": int(scenario.seed)}
    for key in ("outages", "reader_rates_hz", "site_readers"):   # rcl wants one type per list: [-1, 50.0] is not
        if key in emulator:
            emulator[key] = [float(v) for v in emulator[key]]
    for key in ("tag_height",):
        layout[key] = float(emulator.get(key, 1.0))
    localizer = {**load_ros_params(path, "localizer"), **calibration, **layout, "enabled": True,
                 "goal_speed_mps": float(goal_speed_mps), "goal_accel_mps2": float(goal_accel_mps2),
                 **{key: robot[key] for key in FRAME_KEYS if key in robot}}   # its goals' base_link
    ekf = {**robot, **load_ros_params(path, "ekf"), **load_ros_params(calibration_path, "ekf"), **layout,
           "enabled": True}
    extra = 0.0
    if general.get("extend_duration", True) and localizer.get("auto_initialize", True):
        request = MoveRequest(float(localizer.get("init_move_direction_rad", 0.0)),
                              float(localizer.get("init_move_distance_m", 1.5)))
        extra = initialization_time_bound(int(localizer.get("init_samples", 25)), float(zigbee.rate_hz), request,
                                          goal_speed_mps, goal_accel_mps2, float(localizer.get("init_goal_lead_s", 0.3)),
                                          float(localizer.get("init_settle_s", 1.0)),
                                          float(localizer.get("init_collect_timeout_s", 8.0)))
        extra += float(localizer.get("init_publish_lead_s", 0.3))
    # no shared list objects: yaml.safe_dump would write them as anchors, which rcl refuses
    nodes = {"zigbee_emulator": emulator, "localizer": localizer, "ekf": ekf}
    return {name: copy.deepcopy(params) for name, params in nodes.items()}, extra
