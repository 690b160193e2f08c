"""ZigBee RSSI localization of Section 2.3.3, ROS-free, SI units (metres, dBm, radians).

Pieces, in the order of the thesis:

* the log-distance model and its calibration, (2.1)-(2.3) in dBm form (erratum 10);
* averaging a window of readings (2.9) and turning the mean into a distance (2.10);
* the least-squares position fix (2.4)-(2.5), solved in 2-D with the tag height known (erratum 9);
* the heading from a straight move (2.6)-(2.8), as a total-least-squares line (erratum 8);
* :class:`PoseInitializer`, Steps 1-5 of 2.3.3.5 as a state machine;
* :class:`RssiEmulator`, the reading model the reader-emulator node samples.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Iterable, Optional, Sequence

import numpy as np

from .kinematics import wrap_angle

LN10 = math.log(10.0)

# Table 2.2: readers and tags do not report anything weaker than this.
SENSITIVITY_DBM = -94.0

# least_squares_position refuses reader layouts whose LS matrix A of (2.5) has a condition number
# above this: the fix error along the weak direction is then ~cond times the distance error, which
# for 10 cm range errors is metres.
MAX_GEOMETRY_CONDITION = 1.0e3

# Floor on the per-reader distance sigma when it is estimated from the fix's own residuals (a
# noise-free fix would otherwise claim a zero covariance that no filter can use).
MIN_DISTANCE_SIGMA = 0.01  # [m]

# Weight, in degrees of freedom, of a stated distance sigma against the fix's own residuals.
PRIOR_DOF = 3.0

# Floor on the RSSI sigma taken from a calibration residual (a perfect calibration fit says
# nothing about the per-reading noise, and integer dBm quantization alone is ~0.3 dB).
MIN_RSSI_SIGMA_DB = 1.0


class LocalizationError(ValueError):
    """Bad input to, or a degenerate case of, the ZigBee localization. The message says which."""


class CalibrationError(LocalizationError):
    """The (distance, RSSI) calibration data cannot determine the log-distance model."""


# --------------------------------------------------------------------------------------------
# Input checking
# --------------------------------------------------------------------------------------------

def _finite_array(name: str, value, shape_hint: str, ndim: int) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise LocalizationError(f"{name} must be numeric {shape_hint}: {exc}") from exc
    if array.ndim != ndim:
        raise LocalizationError(f"{name} must be {shape_hint}, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise LocalizationError(f"{name} contains NaN or inf: {array}")
    return array


def _finite_scalar(name: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise LocalizationError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(number):
        raise LocalizationError(f"{name} must be finite, got {number}")
    return number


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
        _finite_scalar("A", self.A)
        if _finite_scalar("n", self.n) <= 0.0:
            raise CalibrationError(f"path-loss exponent n must be > 0, got {self.n}")
        if _finite_scalar("residual_rms_db", self.residual_rms_db) < 0.0:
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
    d = _finite_array("distances", distances, "a 1-D array", 1)
    rssi = _finite_array("rssi_dbm", rssi_values, "a 1-D array", 1)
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
    return float(np.mean(_finite_array("rssi samples", values, "a 1-D array", 1)))


def distance_from_rssi(rssi, calib: ReaderCalibration):
    """Invert the log-distance law: d = 10^((A - RSSI) / (10 n)) [m], (2.10) in dBm form."""
    value = np.asarray(rssi, dtype=float)
    if np.any(~np.isfinite(value)):
        raise LocalizationError(f"rssi must be finite, got {rssi}")
    d = np.power(10.0, (calib.A - value) / (10.0 * calib.n))
    return float(d) if d.ndim == 0 else d


def distance_sigma_from_rssi(distance, calib: ReaderCalibration, sigma_db: float):
    """First-order std of (2.10) for an RSSI std of sigma_db: sigma_d = d ln10 sigma_db / (10 n).

    The range error is proportional to the range: far readers are worth less.
    """
    return np.asarray(distance, dtype=float) * LN10 * sigma_db / (10.0 * calib.n)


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
    T = _finite_array("readers", readers, "an (m, 3) array of reader positions", 2)
    d = _finite_array("distances", distances, "an (m,) array", 1)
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
    z_tag = _finite_scalar("tag_height", tag_height)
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
# Heading from a straight move: (2.6)-(2.8) with erratum 8
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class HeadingFix:
    """Heading [rad, (-pi, pi]] from a straight move, its variance [rad^2], the travelled distance
    along the fitted line [m] and the RMS of the fixes' distances to that line [m]."""

    heading: float
    variance: float
    travel: float
    perpendicular_rms: float


def heading_from_straight_move(fixes, body_direction_rad: float,
                               fix_covariances=None) -> HeadingFix:
    """Robot heading from position fixes taken while it translated along one body-frame direction.

    (2.6)-(2.8) fit y = m x + c by ordinary least squares. That fails for motion along y: all X_i
    are equal, C^T C in (2.8) is singular and the slope infinite; near it, OLS puts all the error
    in y and biases steep slopes; and a slope (even with m = tan theta, erratum 8) loses the
    direction of travel, so atan2 of it cannot give the quadrant. Here the line is the principal
    direction of the centred fixes (total least squares, any orientation) and its sign is the
    direction of travel: the sign of the least-squares trend of the along-line coordinate against
    fix order (for two fixes exactly first -> last). The robot's heading is that world direction
    minus the body-frame direction it was driven in (Step 5 of 2.3.3.5), wrapped to (-pi, pi].

    Heading variance: to first order the heading error is sum(s_k e_k) / sum(s_k^2), with s_k the
    centred along-line coordinates and e_k the fixes' errors across the line. With independent fixes
    of covariance C_k (``fix_covariances``, (n, 2, 2)) that is sum(s_k^2 n^T C_k n) / sum(s_k^2)^2
    (n the line normal); from the scatter about the line (n - 2 degrees of freedom) it is
    sigma_perp^2 / sum(s_k^2). The larger of the two is returned.
    """
    P = _finite_array("fixes", fixes, "an (n, 2) array of positions", 2)
    direction_body = _finite_scalar("body_direction_rad", body_direction_rad)
    if P.shape[1] != 2 or P.shape[0] < 2:
        raise LocalizationError(f"fixes must be (n >= 2, 2), got shape {P.shape}")
    centred = P - P.mean(axis=0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    if singular[0] <= 1e-12 * max(1.0, float(np.abs(P).max())):
        raise LocalizationError("fixes do not move: no direction of travel")
    u = vt[0]
    s = centred @ u
    order = np.arange(P.shape[0]) - 0.5 * (P.shape[0] - 1)
    trend = float(order @ s)
    if trend == 0.0:
        raise LocalizationError("direction of travel along the fitted line is ambiguous")
    if trend < 0.0:
        u, s = -u, -s
    normal = np.array([-u[1], u[0]])
    perpendicular = centred @ normal
    spread = float(s @ s)
    dof = P.shape[0] - 2
    variance = float(perpendicular @ perpendicular) / dof / spread if dof > 0 else 0.0
    if fix_covariances is not None:
        C = _finite_array("fix_covariances", fix_covariances, "an (n, 2, 2) array", 3)
        if C.shape != (P.shape[0], 2, 2):
            raise LocalizationError(f"fix_covariances must be ({P.shape[0]}, 2, 2), got {C.shape}")
        across = np.einsum("i,kij,j->k", normal, C, normal)
        variance = max(variance, float(s ** 2 @ across) / spread ** 2)
    return HeadingFix(
        heading=wrap_angle(math.atan2(u[1], u[0]) - direction_body),
        variance=variance,
        travel=float(s.max() - s.min()),
        perpendicular_rms=float(np.sqrt(np.mean(perpendicular ** 2))),
    )


# --------------------------------------------------------------------------------------------
# Real-time pose initialization: Steps 1-5 of 2.3.3.5
# --------------------------------------------------------------------------------------------

class InitState(enum.Enum):
    COLLECTING_START = "collecting readings at the start position"   # Steps 1-4
    AWAITING_MOVE = "waiting for the caller to start the straight move"
    MOVING = "straight move in progress"                              # Step 5
    COLLECTING_END = "collecting readings at the end position"        # Step 5
    DONE = "done"


@dataclass(frozen=True)
class MoveRequest:
    """What the controller must execute: a pure translation (no rotation) of ``distance`` metres
    along the body-frame direction ``body_direction`` [rad] (0 = forward, pi/2 = left)."""

    body_direction: float
    distance: float


@dataclass(frozen=True)
class PoseInitResult:
    """The initial pose (x, y, theta) at the END of the move (where the robot now stands), its 3x3
    covariance (position block from the end fix, heading variance from the line fit; their
    cross-covariance neglected) and the fixes it came from."""

    pose: np.ndarray
    covariance: np.ndarray
    t: float
    start_fix: PositionFix
    end_fix: PositionFix
    heading_fix: HeadingFix
    fixes: np.ndarray


@dataclass
class _Window:
    """Readings of every reader collected since the window opened."""

    n_readers: int
    t_open: float
    samples: list[list[float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.samples = [[] for _ in range(self.n_readers)]

    def counts(self) -> np.ndarray:
        return np.array([len(s) for s in self.samples])


class PoseInitializer:
    """Steps 1-5 of 2.3.3.5 as a deterministic state machine; the caller passes time and drives.

    1-4: standing still, collect ``n_samples`` readings per reader, average them (2.9), convert to
         ranges (2.10), least-squares fix (x0, y0) (2.5). Then :attr:`move_request` tells the caller
         to translate ``move_distance`` along ``move_body_direction``.
    5:   the caller calls :meth:`start_move`, executes the move, calls :meth:`finish_move`; readings
         fed during the move make extra fixes every ``moving_window`` readings per reader (optional,
         off by default); standing still again, ``n_samples`` more readings give the end fix; the
         line through all fixes gives the heading (:func:`heading_from_straight_move`).

    A fix is made once every reader has ``n_samples`` readings, or once at least three have and
    ``collect_timeout`` seconds have passed since the window opened (a silent reader does not block).
    ``sigma_db`` is the per-reading RSSI std used for the fix covariance; by default each reader's
    calibration residual (floored at ``MIN_RSSI_SIGMA_DB``).
    """

    def __init__(self, readers, calibrations: Sequence[ReaderCalibration], tag_height: float,
                 n_samples: int = 20, move_distance: float = 1.0, move_body_direction: float = 0.0,
                 moving_window: Optional[int] = None, collect_timeout: float = 10.0,
                 sigma_db: Optional[float] = None) -> None:
        T = _finite_array("readers", readers, "an (m, 3) array", 2)
        if T.shape[1] != 3 or T.shape[0] < 3:
            raise LocalizationError(f"readers must be (m >= 3, 3), got shape {T.shape}")
        if len(calibrations) != T.shape[0]:
            raise LocalizationError(f"{T.shape[0]} readers but {len(calibrations)} calibrations")
        if n_samples < 1 or (moving_window is not None and moving_window < 1):
            raise LocalizationError("n_samples and moving_window must be >= 1")
        if _finite_scalar("move_distance", move_distance) <= 0.0:
            raise LocalizationError(f"move_distance must be > 0, got {move_distance}")
        self.readers = T
        self.calibrations = list(calibrations)
        self.tag_height = _finite_scalar("tag_height", tag_height)
        self.n_samples = int(n_samples)
        self.moving_window = moving_window
        self.collect_timeout = _finite_scalar("collect_timeout", collect_timeout)
        self.request = MoveRequest(_finite_scalar("move_body_direction", move_body_direction),
                                   float(move_distance))
        self.sigma_db = np.array([max(MIN_RSSI_SIGMA_DB, c.residual_rms_db) if sigma_db is None
                                  else float(sigma_db) for c in self.calibrations])
        self.reset()

    def reset(self, t: float = 0.0) -> None:
        """Start over from Step 1."""
        self.state = InitState.COLLECTING_START
        self._window = _Window(len(self.readers), t)
        self._fixes: list[PositionFix] = []
        self.start_fix: Optional[PositionFix] = None
        self.result: Optional[PoseInitResult] = None

    @property
    def move_request(self) -> Optional[MoveRequest]:
        """The move to execute, while the state is AWAITING_MOVE (else None)."""
        return self.request if self.state is InitState.AWAITING_MOVE else None

    def add_rssi(self, t: float, reader_index: int, rssi: Optional[float]) -> None:
        """Feed one reading (None = nothing received). Advances the state when a window is full."""
        if not 0 <= reader_index < len(self.readers):
            raise LocalizationError(f"reader_index {reader_index} out of range 0..{len(self.readers) - 1}")
        t = _finite_scalar("t", t)
        idle = self.state in (InitState.AWAITING_MOVE, InitState.DONE) or (
            self.state is InitState.MOVING and self.moving_window is None)
        if idle or rssi is None:
            return
        self._window.samples[reader_index].append(_finite_scalar("rssi", rssi))
        self._advance(t)

    def start_move(self, t: float) -> None:
        if self.state is not InitState.AWAITING_MOVE:
            raise LocalizationError(f"start_move() in state {self.state.name}")
        self.state = InitState.MOVING
        self._window = _Window(len(self.readers), t)

    def finish_move(self, t: float) -> None:
        """The robot has stopped at the end of the move: collect the end fix."""
        if self.state is not InitState.MOVING:
            raise LocalizationError(f"finish_move() in state {self.state.name}")
        self.state = InitState.COLLECTING_END
        self._window = _Window(len(self.readers), t)

    def _advance(self, t: float) -> None:
        needed = self.moving_window if self.state is InitState.MOVING else self.n_samples
        if needed is None:
            return
        counts = self._window.counts()
        timed_out = t - self._window.t_open >= self.collect_timeout
        if not (np.all(counts >= needed) or (timed_out and np.sum(counts >= needed) >= 3)):
            return
        fix = self._fix_from_window(needed)
        self._window = _Window(len(self.readers), t)
        self._fixes.append(fix)
        if self.state is InitState.COLLECTING_START:
            self.start_fix = fix
            self.state = InitState.AWAITING_MOVE
        elif self.state is InitState.COLLECTING_END:
            self._finish(t, fix)

    def _fix_from_window(self, needed: int) -> PositionFix:
        used = [i for i, s in enumerate(self._window.samples) if len(s) >= needed]
        ranges, sigmas = [], []
        for i in used:
            samples = self._window.samples[i]
            d = distance_from_rssi(average_rssi(samples), self.calibrations[i])
            ranges.append(d)
            sigmas.append(distance_sigma_from_rssi(d, self.calibrations[i],
                                                   self.sigma_db[i] / math.sqrt(len(samples))))
        return least_squares_position(self.readers[used], ranges, self.tag_height,
                                      distance_sigma=np.array(sigmas))

    def _finish(self, t: float, end_fix: PositionFix) -> None:
        fixes = np.array([f.xy for f in self._fixes])
        heading = heading_from_straight_move(fixes, self.request.body_direction,
                                             np.array([f.covariance for f in self._fixes]))
        covariance = np.zeros((3, 3))
        covariance[:2, :2] = end_fix.covariance
        covariance[2, 2] = heading.variance
        self.result = PoseInitResult(
            pose=np.array([end_fix.xy[0], end_fix.xy[1], heading.heading]), covariance=covariance,
            t=float(t), start_fix=self.start_fix, end_fix=end_fix, heading_fix=heading, fixes=fixes)
        self.state = InitState.DONE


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
    readings shrinks it by sqrt(n), which real, spatially correlated shadowing does not do.
    """

    def __init__(self, readers, A, n, shadowing_db: float = 4.0,
                 sensitivity_dbm: float = SENSITIVITY_DBM, dropout_prob: float = 0.0,
                 outlier_prob: float = 0.0, outlier_db: float = 20.0,
                 rng: Optional[np.random.Generator] = None) -> None:
        self.readers = _finite_array("readers", readers, "an (m, 3) array", 2)
        if self.readers.shape[1] != 3:
            raise LocalizationError(f"readers must be (m, 3), got shape {self.readers.shape}")
        m = self.readers.shape[0]
        self.A = np.broadcast_to(_finite_array("A", np.atleast_1d(A), "(m,)", 1), (m,)).copy()
        self.n = np.broadcast_to(_finite_array("n", np.atleast_1d(n), "(m,)", 1), (m,)).copy()
        if np.any(self.n <= 0.0):
            raise LocalizationError(f"path-loss exponents must be > 0, got {self.n}")
        for name, p in (("dropout_prob", dropout_prob), ("outlier_prob", outlier_prob)):
            if not 0.0 <= _finite_scalar(name, p) <= 1.0:
                raise LocalizationError(f"{name} must be in [0, 1], got {p}")
        if _finite_scalar("shadowing_db", shadowing_db) < 0.0:
            raise LocalizationError(f"shadowing_db must be >= 0, got {shadowing_db}")
        self.shadowing_db = float(shadowing_db)
        self.sensitivity_dbm = _finite_scalar("sensitivity_dbm", sensitivity_dbm)
        self.dropout_prob = float(dropout_prob)
        self.outlier_prob = float(outlier_prob)
        self.outlier_db = _finite_scalar("outlier_db", outlier_db)
        self.rng = rng if rng is not None else np.random.default_rng()

    def mean_rssi(self, tag_xyz) -> np.ndarray:
        """Noise-free RSSI of every reader [dBm] for a tag at tag_xyz (3,) [m]."""
        p = _finite_array("tag_xyz", tag_xyz, "a (3,) position", 1)
        if p.shape != (3,):
            raise LocalizationError(f"tag_xyz must be a (3,) position, got shape {p.shape}")
        distance = np.maximum(np.linalg.norm(self.readers - p, axis=1), 1e-3)
        return rssi_dbm(distance, self.A, self.n)

    def sample(self, tag_xyz) -> list[tuple[int, Optional[int]]]:
        """One reading per reader: [(reader_index, integer dBm or None), ...]."""
        m = self.readers.shape[0]
        value = self.mean_rssi(tag_xyz) + self.shadowing_db * self.rng.standard_normal(m)
        outlier = self.rng.random(m) < self.outlier_prob
        value += outlier * self.outlier_db * self.rng.choice((-1.0, 1.0), size=m)
        value = np.rint(value)
        missing = (self.rng.random(m) < self.dropout_prob) | (value < self.sensitivity_dbm)
        return [(i, None if missing[i] else int(value[i])) for i in range(m)]
