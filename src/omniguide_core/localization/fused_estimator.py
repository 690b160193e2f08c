"""The localization half of the graph on the core, one control period at a time. ROS-free.

* :class:`RadioSite`: what the emulator knows (the true radio) and what the EKF is given (the
  calibration, noise settings), from config (:func:`radio_site_from_config`) or from a run's node
  parameters (:func:`radio_site_from_run_params`: the radio floor of a realistic run too);
* :class:`FusedEstimator`: the readers (the zigbee_emulator node: the site's true radio, its rates,
  a :class:`~omniguide_core.localization.reader_faults.FaultSchedule`'s faults) and the ekf node's
  tight filter with its WheelSlipDetector. The model runner closes ``fused`` feedback on it; the
  fault-injection runs (:mod:`omniguide_core.evaluation.fault_injection`) measure it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from omniguide_core.localization.ekf import PoseFilter
from omniguide_core.localization.ekf_config import PoseFilterConfig
from omniguide_core.localization.radio import ReaderCalibration, RssiEmulator
from omniguide_core.localization.radio_environment import RadioEnvironment, radio_channel_of
from omniguide_core.localization.reader_faults import FaultSchedule, _FaultyReaders
from omniguide_core.localization.reader_table import (
    CALIBRATION_ROW,
    SITE_ROW,
    calibrations_for,
    reader_rows,
    rssi_sigmas,
    site_parameters_for,
)
from omniguide_core.localization.reading_schedule import ReadingSchedule
from omniguide_core.platform.params import RobotParams, load_ros_params
from omniguide_core.platform.wheel_slip import WheelSlipDetector

# --------------------------------------------------------------------------------------------
# The radio site: what the emulator knows (truth) and what the EKF is given (calibration)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RadioSite:
    """Readers (m, 3), their true (A, n), the calibration the EKF gets and its per-reading sigmas,
    the tag height, and the emulator's channel settings (RssiEmulator keyword arguments)."""

    readers: np.ndarray
    true_A: np.ndarray
    true_n: np.ndarray
    calibrations: tuple[ReaderCalibration, ...]
    sigma_db: np.ndarray
    tag_height: float
    rate_hz: float
    channel: dict
    filter_config: PoseFilterConfig
    slip_detector: dict = field(default_factory=dict)   # WheelSlipDetector keyword arguments
    environment: Optional[RadioEnvironment] = None       # the radio floor (fields, biases, fading); None: ideal


def _slip_detector_options(ekf: dict) -> dict:
    return {"window_s": ekf["slip_window_s"], "accel_margin": ekf["slip_accel_margin"],
            "residual": ekf["slip_residual"], "confirm_s": ekf["slip_confirm_s"],
            "residual_confirm_s": ekf["slip_residual_confirm_s"]}


def _channel_options(emulator: dict, shadowing_db: float) -> dict:
    return {"shadowing_db": float(shadowing_db), "sensitivity_dbm": float(emulator["sensitivity_dbm"]),
            "dropout_prob": float(emulator["dropout_prob"]), "outlier_prob": float(emulator["outlier_prob"]),
            "outlier_db": float(emulator["outlier_db"])}


def radio_site_from_config(config_dir: str | Path, readers, shadowing_db: float = 4.0,
                           rate_hz: float = 5.0, calibration: str | Path | None = None) -> RadioSite:
    """The site as the graph runs it: the zigbee_emulator's section of config/localization.yaml
    (true radio parameters, channel), the ekf's section (noise, gate, timeout, delays) and the ekf's
    calibration from ``calibration`` (default config/zigbee_calibration.yaml; a scenario's own:
    localization.calibration_file)."""
    config_dir = Path(config_dir)
    emulator = load_ros_params(config_dir / "localization.yaml", "zigbee_emulator")
    ekf = load_ros_params(config_dir / "localization.yaml", "ekf")
    calibration = Path(calibration) if calibration is not None else config_dir / "zigbee_calibration.yaml"
    emulator.update(readers=np.asarray(readers, dtype=float).ravel().tolist(), shadowing_db=float(shadowing_db),
                    rate_hz=float(rate_hz))
    ekf["calibrated_readers"] = load_ros_params(calibration, "ekf")["calibrated_readers"]
    return radio_site_from_run_params(emulator, ekf)


def radio_site_from_run_params(emulator: dict, ekf: dict) -> RadioSite:
    """The site as a run's zigbee_emulator and ekf nodes have it, from their ros__parameters
    (localization.run_params.localization_run_params, with scenario.realism's radio floor and, for a
    site of its own, the survey's calibration): the emulator's true radio and floor (its fields and
    biases from the run's seed, as the node builds them: radio_channel_of), the EKF's calibration
    and settings."""
    readers = reader_rows(emulator["readers"], 3, "readers")
    A, n = site_parameters_for(readers, reader_rows(emulator["site_readers"], SITE_ROW, "site_readers"),
                               emulator["default_true_A"], emulator["default_true_n"])
    reading_std, environment = radio_channel_of(
        float(emulator["shadowing_db"]), len(readers), int(emulator["seed"]),
        float(emulator.get("shadowing_correlation_m", 0.0)), float(emulator.get("fast_fading_db", 0.0)),
        emulator.get("reader_bias_db", [0.0]))
    calibrations = calibrations_for(readers, reader_rows(ekf["calibrated_readers"], CALIBRATION_ROW, "calibrated_readers"))
    return RadioSite(readers, A, n, tuple(calibrations), rssi_sigmas(calibrations, ekf["rssi_sigma_db"]),
                     float(emulator["tag_height"]), float(emulator["rate_hz"]), _channel_options(emulator, reading_std),
                     PoseFilterConfig.from_ekf_params(ekf), _slip_detector_options(ekf), environment)


class FusedEstimator:
    """The localization half of the graph, one control period at a time: the readers (the
    zigbee_emulator node: the site's true radio, its rates, a FaultSchedule's faults) and the ekf
    node's tight filter with its WheelSlipDetector. Readings draw from stream [seed, 0], faults
    from [seed, 1], a radio floor's fast fading from [seed, 6]."""

    def __init__(self, site: RadioSite, params: RobotParams, pose, covariance, dt: float, seed: int = 0,
                 faults: FaultSchedule = FaultSchedule(), config: Optional[PoseFilterConfig] = None,
                 slip_detection: bool = True, t: float = 0.0) -> None:
        self.site = site
        self.dt = float(dt)
        self.emulator = RssiEmulator(site.readers, site.true_A, site.true_n, rng=np.random.default_rng([seed, 0]),
                                     environment=_fresh_fading(site.environment, seed), **site.channel)
        self.schedule = ReadingSchedule([site.rate_hz] * len(site.readers), stagger=True)
        self.faulty = _FaultyReaders(faults, np.random.default_rng([seed, 1]))
        self.filter = PoseFilter(params, pose, covariance, config or site.filter_config, t=float(t))
        self.slip = WheelSlipDetector(params, 1.0 / self.dt, **site.slip_detector) if slip_detection else None
        self._omega_prev: Optional[np.ndarray] = None

    def step(self, t: float, omega, voltage_before, truth_pose) -> np.ndarray:
        """Period at ``t``: the wheel speeds ``omega`` [rad/s] measured now, after the voltages
        ``voltage_before`` [V] of the period that led to them, with the tag at ``truth_pose``.
        Returns the filter's pose."""
        omega = np.asarray(omega, dtype=float)
        if self.slip is not None:
            self.slip.update(omega, voltage_before)
        if self._omega_prev is not None:
            self.filter.predict(self._omega_prev, omega, self.dt, self.slip.grip_speeds if self.slip is not None else None)
        self._omega_prev = omega
        _read(self.filter, self.emulator, self.schedule, self.faulty, self.site, truth_pose, float(t))
        return self.filter.pose


def _fresh_fading(environment: Optional[RadioEnvironment], seed: int) -> Optional[RadioEnvironment]:
    """The site's floor with its fast fading drawn from a stream of this estimator's own, [seed, 6]."""
    if environment is None:
        return None
    return RadioEnvironment(environment.fields, environment.bias_db, environment.fast_fading_db,
                            np.random.default_rng([seed, 6]))


def _read(pose_filter: PoseFilter, emulator: RssiEmulator, schedule: ReadingSchedule, faulty: _FaultyReaders,
          site: RadioSite, truth: np.ndarray, t: float) -> None:
    """The zigbee_emulator node's step (the due readers of one stamp) and the ekf node's tight update."""
    due = schedule.due(t)
    if not due:
        return
    samples = emulator.sample([truth[0], truth[1], site.tag_height])
    for i in due:
        value = faulty.report(i, t, samples[i][1])
        if value is not None:
            pose_filter.update_rssi(site.readers[i], site.calibrations[i], value, site.sigma_db[i],
                                    site.tag_height, t)
