"""ZigBee radio model of Section 2.3.3, ROS-free, SI units (metres, dBm, radians).

* the log-distance model and its calibration, (2.1)-(2.3) in dBm form (erratum 10):
  :class:`ReaderCalibration`, :func:`rssi_dbm`, :func:`fit_log_distance`;
* averaging a window of readings (2.9) and turning the mean into a distance and its sigma (2.10);
* :class:`RssiEmulator`, the reading model the reader-emulator node samples.

The position fix is :mod:`omniguide_core.localization.fixes`'s, the pose initialization
:mod:`omniguide_core.localization.initialization`'s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Optional

import numpy as np

from omniguide_core.localization.validation import LocalizationError, finite_array, finite_scalar

LN10 = math.log(10.0)

# Table 2.2: readers and tags do not report anything weaker than this.
SENSITIVITY_DBM = -94.0

# Floor on the RSSI sigma taken from a calibration residual (a perfect calibration fit says
# nothing about the per-reading noise, and integer dBm quantization alone is ~0.3 dB).
MIN_RSSI_SIGMA_DB = 1.0


class CalibrationError(LocalizationError):
    """The (distance, RSSI) calibration data cannot determine the log-distance model."""


# --------------------------------------------------------------------------------------------
# Log-distance model and calibration: (2.1)-(2.3), (2.10) in dBm form (erratum 10)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ReaderCalibration:
    """Log-distance parameters of one reader/tag pair: RSSI = A - 10 n log10(d).

    ``A`` is the RSSI at 1 m [dBm], ``n`` the path-loss exponent (> 0); ``residual_rms_db`` is the
    RMS of the fit residuals (an estimate of the per-reading shadowing when the calibration used
    single readings), ``n_samples`` the number of readings fitted.
    """

    A: float
    n: float
    residual_rms_db: float = 0.0
    n_samples: int = 0

    def __post_init__(self) -> None:
        finite_scalar("A", self.A)
        if finite_scalar("n", self.n) <= 0.0:
            raise CalibrationError(f"path-loss exponent n must be > 0, got {self.n}")
        if finite_scalar("residual_rms_db", self.residual_rms_db) < 0.0:
            raise CalibrationError(f"residual_rms_db must be >= 0, got {self.residual_rms_db}")


def rssi_dbm(distance, A: float, n: float):
    """The log-distance law (2.1) in dBm (erratum 10): RSSI = A - 10 n log10(d), d in metres."""
    d = np.asarray(distance, dtype=float)
    if np.any(~np.isfinite(d)) or np.any(d <= 0.0):
        raise LocalizationError(f"distance must be finite and > 0, got {distance}")
    return A - 10.0 * n * np.log10(d)


def fit_log_distance(distances, rssi_values) -> ReaderCalibration:
    """Least-squares fit of (A, n) to (distance, RSSI) pairs: (2.2)-(2.3) in dBm form.

    The thesis fits log10 RSSI = p - q log10 d on a positive RSSI (2.1); with RSSI already in dB the
    same linear least squares is [1, -10 log10 d_i] [A, n]^T = RSSI_i. Solved with an orthogonal
    factorization (numerically the same answer as (A^T A)^-1 A^T B, without squaring the condition
    number). Needs at least two distinct distances.
    """
    d = finite_array("distances", distances, "a 1-D array", 1)
    rssi = finite_array("rssi_dbm", rssi_values, "a 1-D array", 1)
    if d.shape != rssi.shape:
        raise CalibrationError(f"distances {d.shape} and rssi_dbm {rssi.shape} differ in length")
    if np.any(d <= 0.0):
        raise CalibrationError(f"distances must be > 0 m, got min {d.min()}")
    if np.unique(d).size < 2:
        raise CalibrationError("calibration needs readings at >= 2 distinct distances")
    design = np.column_stack([np.ones_like(d), -10.0 * np.log10(d)])
    (A, n), *_ = np.linalg.lstsq(design, rssi, rcond=None)
    if n <= 0.0:
        raise CalibrationError(f"fitted path-loss exponent n = {n:.3g} <= 0: RSSI does not fall "
                               "with distance in this data")
    residual = rssi - design @ np.array([A, n])
    return ReaderCalibration(A=float(A), n=float(n),
                             residual_rms_db=float(np.sqrt(np.mean(residual ** 2))),
                             n_samples=int(d.size))


def average_rssi(samples: Iterable[Optional[float]]) -> float:
    """Mean of a window of readings of one reader (2.9), in dBm.

    ``None`` marks a missing reading (dropout, below sensitivity) and is skipped; NaN is an error.
    Averaging in dB gives the median (not the mean) distance under log-normal shadowing, which is
    what (2.10) then inverts.
    """
    values = [s for s in samples if s is not None]
    if not values:
        raise LocalizationError("average_rssi: no valid readings in the window")
    return float(np.mean(finite_array("rssi samples", values, "a 1-D array", 1)))


def distance_from_rssi(rssi, calib: ReaderCalibration):
    """Invert the log-distance law: d = 10^((A - RSSI) / (10 n)) [m], (2.10) in dBm form."""
    value = np.asarray(rssi, dtype=float)
    if np.any(~np.isfinite(value)):
        raise LocalizationError(f"rssi must be finite, got {rssi}")
    d = np.power(10.0, (calib.A - value) / (10.0 * calib.n))
    return float(d) if d.ndim == 0 else d


def averaged_rssi_sigma(per_reading_db: float, readings: int, static_db: float = 0.0) -> float:
    """Std [dB] of the mean of ``readings`` readings at one spot (2.9): sqrt(static^2 + s^2 / n).
    Averaging shrinks the per-reading part only; the static part (a shadowing field, the same at the
    same spot, radio_environment) stays whole."""
    return math.sqrt(static_db * static_db + per_reading_db * per_reading_db / readings)


def distance_sigma_from_rssi(distance, calib: ReaderCalibration, sigma_db: float):
    """First-order std of (2.10) for an RSSI std of sigma_db: sigma_d = d ln10 sigma_db / (10 n).

    The range error is proportional to the range: far readers are worth less.
    """
    return np.asarray(distance, dtype=float) * LN10 * sigma_db / (10.0 * calib.n)


# --------------------------------------------------------------------------------------------
# RSSI emulation (for the reader emulator node and the tests)
# --------------------------------------------------------------------------------------------

class RssiEmulator:
    """Readings a set of ZigBee readers would report for a tag: log-distance law, shadowing,
    integer dBm, sensitivity floor, dropouts and multipath outliers.

    Per reading: RSSI = A_i - 10 n_i log10(|p - T_i|) + N(0, shadowing_db^2), plus with probability
    ``outlier_prob`` a multipath excursion of +-``outlier_db`` (random sign), rounded to an integer
    dBm; nothing is reported (None) below ``sensitivity_dbm`` (Table 2.2: -94 dBm) or with
    probability ``dropout_prob``. The shadowing is independent between readings: averaging n
    readings shrinks it by sqrt(n), which real, spatially correlated shadowing does not do; an
    ``environment`` (:class:`~omniguide_core.localization.radio_environment.RadioEnvironment`:
    a fixed shadowing field per reader, fast fading, per-reader bias) adds what the floor does,
    before the rounding. None (the default): today's readings, draw for draw.
    """

    def __init__(self, readers, A, n, shadowing_db: float = 4.0,
                 sensitivity_dbm: float = SENSITIVITY_DBM, dropout_prob: float = 0.0,
                 outlier_prob: float = 0.0, outlier_db: float = 20.0,
                 rng: Optional[np.random.Generator] = None, environment=None) -> None:
        self.readers = finite_array("readers", readers, "an (m, 3) array", 2)
        if self.readers.shape[1] != 3:
            raise LocalizationError(f"readers must be (m, 3), got shape {self.readers.shape}")
        m = self.readers.shape[0]
        self.A = np.broadcast_to(finite_array("A", np.atleast_1d(A), "(m,)", 1), (m,)).copy()
        self.n = np.broadcast_to(finite_array("n", np.atleast_1d(n), "(m,)", 1), (m,)).copy()
        if np.any(self.n <= 0.0):
            raise LocalizationError(f"path-loss exponents must be > 0, got {self.n}")
        for name, p in (("dropout_prob", dropout_prob), ("outlier_prob", outlier_prob)):
            if not 0.0 <= finite_scalar(name, p) <= 1.0:
                raise LocalizationError(f"{name} must be in [0, 1], got {p}")
        if finite_scalar("shadowing_db", shadowing_db) < 0.0:
            raise LocalizationError(f"shadowing_db must be >= 0, got {shadowing_db}")
        self.shadowing_db = float(shadowing_db)
        self.sensitivity_dbm = finite_scalar("sensitivity_dbm", sensitivity_dbm)
        self.dropout_prob = float(dropout_prob)
        self.outlier_prob = float(outlier_prob)
        self.outlier_db = finite_scalar("outlier_db", outlier_db)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.environment = environment

    def mean_rssi(self, tag_xyz) -> np.ndarray:
        """Noise-free RSSI of every reader [dBm] for a tag at tag_xyz (3,) [m]."""
        p = finite_array("tag_xyz", tag_xyz, "a (3,) position", 1)
        if p.shape != (3,):
            raise LocalizationError(f"tag_xyz must be a (3,) position, got shape {p.shape}")
        distance = np.maximum(np.linalg.norm(self.readers - p, axis=1), 1e-3)
        return rssi_dbm(distance, self.A, self.n)

    def sample(self, tag_xyz) -> list[tuple[int, Optional[int]]]:
        """One reading per reader: [(reader_index, integer dBm or None), ...]."""
        m = self.readers.shape[0]
        value = self.mean_rssi(tag_xyz) + self.shadowing_db * self.rng.standard_normal(m)
        if self.environment is not None:
            value = value + self.environment.offsets_db(tag_xyz)
        outlier = self.rng.random(m) < self.outlier_prob
        value += outlier * self.outlier_db * self.rng.choice((-1.0, 1.0), size=m)
        value = np.rint(value)
        missing = (self.rng.random(m) < self.dropout_prob) | (value < self.sensitivity_dbm)
        return [(i, None if missing[i] else int(value[i])) for i in range(m)]
