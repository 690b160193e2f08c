"""The least-squares position fix of Section 2.3.3 and the fixes the localizer node makes. ROS-free.

* :func:`least_squares_position`: the fix (2.4)-(2.5), solved in 2-D with the tag height known
  (erratum 9), with its covariance and a chi-square consistency check;
* :func:`inlier_readings`, :func:`fix_from_readings`: a window of readings per reader -> ranges
  (2.10) -> a fix;
* :class:`FixWindow`: consecutive, non-overlapping averaging windows (2.9), each fix stamped at
  the mean reading time (:class:`StampedFix`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from omniguide_core.localization.radio import (
    ReaderCalibration,
    average_rssi,
    averaged_rssi_sigma,
    distance_from_rssi,
    distance_sigma_from_rssi,
)
from omniguide_core.localization.reading_schedule import _TIME_EPS
from omniguide_core.localization.validation import LocalizationError, finite_array, finite_scalar

# least_squares_position refuses reader layouts whose LS matrix A of (2.5) has a condition number
# above this: the fix error along the weak direction is then ~cond times the distance error, which
# for 10 cm range errors is metres.
MAX_GEOMETRY_CONDITION = 1.0e3

# Floor on the per-reader distance sigma when it is estimated from the fix's own residuals (a
# noise-free fix would otherwise claim a zero covariance that no filter can use).
MIN_DISTANCE_SIGMA = 0.01  # [m]

# Weight, in degrees of freedom, of a stated distance sigma against the fix's own residuals.
PRIOR_DOF = 3.0


# --------------------------------------------------------------------------------------------
# Least-squares position fix: (2.4)-(2.5) in 2-D with the tag height known (erratum 9)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PositionFix:
    """A ZigBee position fix: planar position [m], its 2x2 covariance [m^2], the RMS of the 3-D range
    residuals [m] and the number of readers used."""

    xy: np.ndarray
    covariance: np.ndarray
    residual_rms: float
    n_readers: int


def _check_readers(readers, distances) -> tuple[np.ndarray, np.ndarray]:
    T = finite_array("readers", readers, "an (m, 3) array of reader positions", 2)
    d = finite_array("distances", distances, "an (m,) array", 1)
    if T.shape[1] != 3:
        raise LocalizationError(f"readers must be (m, 3), got shape {T.shape}")
    if T.shape[0] != d.shape[0]:
        raise LocalizationError(f"{T.shape[0]} readers but {d.shape[0]} distances")
    if T.shape[0] < 3:
        raise LocalizationError(f"a 2-D fix needs >= 3 readers, got {T.shape[0]}")
    if np.any(d <= 0.0):
        raise LocalizationError(f"distances must be > 0 m, got {d}")
    return T, d


def planar_distance_squared(distances: np.ndarray, reader_heights: np.ndarray,
                            tag_height: float) -> np.ndarray:
    """rho_i^2 = d_i^2 - (z_i - z_tag)^2, clipped at 0 (erratum 9).

    A range shorter than the height difference (noise) means the tag is right below the reader.
    """
    return np.maximum(distances ** 2 - (reader_heights - tag_height) ** 2, 0.0)


def least_squares_position(readers, distances, tag_height: float,
                           distance_sigma=None) -> PositionFix:
    """Planar position from reader ranges: (2.4)-(2.5) solved in 2-D with the tag height known.

    With the readers at nearly equal heights (Fig. 2.7: 74-75 cm) the z column of A in (2.5) is
    almost zero, so z is unobservable and three readers give only two equations in (x, y, z)
    (erratum 9). We therefore take the tag height as known, replace each range by its planar part
    rho_i^2 = d_i^2 - (z_i - z_tag)^2 and solve the thesis's differenced system

        2 (x_1 - x_i) x + 2 (y_1 - y_i) y = rho_i^2 - rho_1^2 + x_1^2 - x_i^2 + y_1^2 - y_i^2,

    i = 2..m, by linear least squares. Readers whose A matrix has condition number above
    ``MAX_GEOMETRY_CONDITION`` (collinear or coincident in the plane) are refused.

    Covariance: the first-order covariance of this very estimator,
    A^+ D Sigma_d D^T A^+^T, with D = d B / d d (the 2 d_i terms) and A^+ = (A^T A)^-1 A^T the LS
    normal-matrix solution. Sigma_d = diag(distance_sigma^2) when given (scalar or per reader),
    scaled by (PRIOR_DOF + chi2) / (PRIOR_DOF + m - 2), chi2 of the 3-D range residuals in their
    own (rank m - 2) covariance, so a range far off its sigma widens the fix; otherwise the range
    sigma is estimated from the residuals alone, sqrt(chi2(sigma = 1) / (m - 2)), floored at
    ``MIN_DISTANCE_SIGMA``.
    """
    T, d = _check_readers(readers, distances)
    z_tag = finite_scalar("tag_height", tag_height)
    m = T.shape[0]
    rho2 = planar_distance_squared(d, T[:, 2], z_tag)
    x, y = T[:, 0], T[:, 1]

    A = 2.0 * np.column_stack([x[0] - x[1:], y[0] - y[1:]])
    singular = np.linalg.svd(A, compute_uv=False)
    if singular[-1] <= singular[0] / MAX_GEOMETRY_CONDITION:
        cond = math.inf if singular[-1] == 0.0 else singular[0] / singular[-1]
        raise LocalizationError(f"readers are (nearly) collinear in the plane: condition number of "
                                f"the LS matrix {cond:.3g} > {MAX_GEOMETRY_CONDITION:g}")
    B = rho2[1:] - rho2[0] + x[0] ** 2 - x[1:] ** 2 + y[0] ** 2 - y[1:] ** 2
    A_pinv = np.linalg.solve(A.T @ A, A.T)
    xy = A_pinv @ B

    offset = np.column_stack([xy - T[:, :2], np.full(m, z_tag) - T[:, 2]])
    predicted = np.sqrt(np.sum(offset ** 2, axis=1))
    residual = d - predicted
    residual_rms = float(np.sqrt(np.mean(residual ** 2)))

    # d rho_i^2 / d d_i = 2 d_i, except where the clip at 0 is active.
    drho2 = np.where(rho2 > 0.0, 2.0 * d, 0.0)
    D = np.zeros((m - 1, m))
    D[:, 0] = -drho2[0]
    D[np.arange(m - 1), np.arange(1, m)] = drho2[1:]
    J = A_pinv @ D                                   # d xy / d d
    range_jacobian = offset[:, :2] / np.maximum(predicted, 1e-9)[:, None]
    residual_map = np.eye(m) - range_jacobian @ J    # d residual / d d, rank m - 2
    sigma = _distance_sigmas(distance_sigma, residual, residual_map)
    covariance = J @ (J.T * sigma[:, None] ** 2)
    covariance = 0.5 * (covariance + covariance.T)
    return PositionFix(xy=xy, covariance=covariance, residual_rms=residual_rms, n_readers=m)


def _residual_chi2(residual: np.ndarray, residual_map: np.ndarray, sigma: np.ndarray) -> float:
    """Chi-square of the range residuals in their own covariance M diag(sigma^2) M^T (rank m - 2).

    The residuals of the 2-D fix are not m independent errors: 2 degrees of freedom went into the
    position, so only the m - 2 largest eigen-directions of that covariance are used.
    """
    covariance = (residual_map * sigma ** 2) @ residual_map.T
    eigenvalues, eigenvectors = np.linalg.eigh(0.5 * (covariance + covariance.T))
    dof = residual.size - 2
    kept_values, kept_vectors = eigenvalues[-dof:], eigenvectors[:, -dof:]
    projected = kept_vectors.T @ residual
    return float(np.sum(projected ** 2 / np.maximum(kept_values, 1e-300)))


def _distance_sigmas(distance_sigma, residual: np.ndarray, residual_map: np.ndarray) -> np.ndarray:
    m = residual.size
    dof = m - 2
    if distance_sigma is None:
        estimate = math.sqrt(_residual_chi2(residual, residual_map, np.ones(m)) / dof)
        return np.full(m, max(estimate, MIN_DISTANCE_SIGMA))
    sigma = np.broadcast_to(np.asarray(distance_sigma, dtype=float), (m,)).copy()
    if np.any(~np.isfinite(sigma)) or np.any(sigma <= 0.0):
        raise LocalizationError(f"distance_sigma must be finite and > 0, got {distance_sigma}")
    # Pool the stated sigma (worth PRIOR_DOF degrees of freedom) with the residual evidence: the
    # factor has mean 1 when the stated sigma is right, and grows with a gross range error. (A plain
    # max(1, chi2/dof) would inflate on average: with 3 readers dof = 1.)
    chi2 = _residual_chi2(residual, residual_map, sigma)
    return sigma * math.sqrt((PRIOR_DOF + chi2) / (PRIOR_DOF + dof))


# --------------------------------------------------------------------------------------------
# Position fixes from averaging windows: (2.9), (2.10), (2.5)
# --------------------------------------------------------------------------------------------

# Readings further than this many sigma from their window's median are multipath, not shadowing.
OUTLIER_SIGMA = 3.0


def inlier_readings(samples: Sequence[float], sigma_db: float, k_sigma: float = OUTLIER_SIGMA) -> list[float]:
    """The readings of one window within k_sigma * sigma_db of the window median.

    (2.9) averages every reading; one 20 dB multipath excursion among 25 readings then moves the
    mean by 0.8 dB, a 7 % range error. The median is not moved by it, so readings far from it are
    left out of the mean (all are kept if that would leave none)."""
    values = np.asarray(list(samples), dtype=float)
    if values.size < 3:
        return values.tolist()
    keep = np.abs(values - np.median(values)) <= k_sigma * sigma_db
    return values[keep].tolist() if np.any(keep) else values.tolist()


def fix_from_readings(readers: np.ndarray, calibrations: Sequence[ReaderCalibration],
                      samples: Sequence[Sequence[float]], tag_height: float,
                      sigma_db: np.ndarray, static_db: float = 0.0) -> PositionFix:
    """Steps 2-4 of 2.3.3.5 on one window: mean RSSI per reader (2.9) over the window's inliers
    (:func:`inlier_readings`), range (2.10), LS fix (2.5).

    ``samples[i]`` are reader i's readings; readers with none are left out. Each range's sigma is
    the first-order one of (2.10) for the window mean, sqrt(static_db^2 + sigma_db^2 / count)
    (:func:`~omniguide_core.localization.radio.averaged_rssi_sigma`).
    """
    used = [i for i, s in enumerate(samples) if len(s) > 0]
    if len(used) < 3:
        raise TooFewReadersError(f"a 2-D fix needs readings from >= 3 readers, got {len(used)}")
    ranges, sigmas = [], []
    for i in used:
        kept = inlier_readings(samples[i], sigma_db[i])
        d = distance_from_rssi(average_rssi(kept), calibrations[i])
        ranges.append(d)
        sigmas.append(distance_sigma_from_rssi(d, calibrations[i], averaged_rssi_sigma(sigma_db[i], len(kept), static_db)))
    return least_squares_position(np.asarray(readers)[used], ranges, tag_height, distance_sigma=np.array(sigmas))


class TooFewReadersError(LocalizationError):
    """A window closed with readings from fewer readers than a 2-D fix needs."""


@dataclass(frozen=True)
class StampedFix:
    """A fix and the mean time of the readings it came from [s] (the moment it describes)."""

    t: float
    fix: PositionFix
    counts: tuple[int, ...]


class FixWindow:
    """Consecutive, non-overlapping averaging windows (independent fixes for the filter).

    A window closes when every reader has ``window_size`` readings, or once it has been open
    ``max_span_s`` (a silent reader does not block it; then every reader with at least one reading
    is used). Closing with fewer than ``min_readers`` readers, or on a degenerate geometry, gives no
    fix: :meth:`add` raises LocalizationError and the next window starts.
    """

    def __init__(self, readers: np.ndarray, calibrations: Sequence[ReaderCalibration], tag_height: float,
                 window_size: int, max_span_s: float, sigma_db: np.ndarray, min_readers: int = 3,
                 static_db: float = 0.0) -> None:
        if window_size < 1 or max_span_s <= 0.0 or min_readers < 3:
            raise LocalizationError("window_size >= 1, max_span_s > 0 and min_readers >= 3 are required")
        self.readers = np.asarray(readers, dtype=float)
        self.calibrations = list(calibrations)
        self.tag_height = float(tag_height)
        self.window_size = int(window_size)
        self.max_span_s = float(max_span_s)
        self.sigma_db = np.asarray(sigma_db, dtype=float)
        self.min_readers = int(min_readers)
        self.static_db = float(static_db)
        self._open()

    def _open(self) -> None:
        self._samples: list[list[float]] = [[] for _ in range(len(self.readers))]
        self._times: list[float] = []
        self._t_open: Optional[float] = None

    def add(self, t: float, readings: Sequence[tuple[int, float]]) -> Optional[StampedFix]:
        """Feed the readings of one stamp; the fix when this closes the window, else None."""
        if self._t_open is None:
            self._t_open = t
        for reader, rssi in readings:
            self._samples[reader].append(float(rssi))
            self._times.append(float(t))
        full = all(len(s) >= self.window_size for s in self._samples)
        if not (full or t - self._t_open >= self.max_span_s - _TIME_EPS):
            return None
        samples, times = self._samples, self._times
        self._open()
        reporting = sum(1 for s in samples if s)
        if reporting < self.min_readers:
            raise TooFewReadersError(f"window closed with readings from {reporting} readers, "
                                    f"a fix needs >= {self.min_readers}")
        fix = fix_from_readings(self.readers, self.calibrations, samples, self.tag_height, self.sigma_db, self.static_db)
        return StampedFix(t=float(np.mean(times)), fix=fix, counts=tuple(len(s) for s in samples))
