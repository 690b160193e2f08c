"""Reader calibration of Section 2.3.3.6 on the core: a grid of calibration points inside the reader
layout, the readings there, a trimmed log-distance fit per reader (:func:`survey`, what
``./omniguide calibrate`` runs), a run's survey of its own site (:func:`site_survey_rows`), and the
static-fix Monte Carlo. ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from omniguide_core.localization.fixes import fix_from_readings
from omniguide_core.localization.radio import SENSITIVITY_DBM, ReaderCalibration, RssiEmulator, fit_log_distance
from omniguide_core.localization.radio_environment import RadioEnvironment, radio_channel_of, shadowing_correlation
from omniguide_core.localization.reader_table import (
    SITE_ROW,
    match_readers,
    reader_rows,
    rssi_sigmas,
    site_parameters_for,
)
from omniguide_core.localization.validation import LocalizationError

# The survey of config/zigbee_calibration.yaml (its header): a 0.5 m grid 0.2 m inside the layout,
# 20 readings per reader at each point.
SURVEY_SPACING_M = 0.5
SURVEY_MARGIN_M = 0.2
SURVEY_READINGS = 20
# A run's survey of its own site draws its readings from [seed, SURVEY_STREAM] and its fast fading
# from [seed, SURVEY_STREAM, 1]: none of the run's own streams (radio_environment's header).
SURVEY_STREAM = 5

# --------------------------------------------------------------------------------------------
# Calibration (2.1)-(2.3) on a grid, and the static fixes of 2.3.3.6
# --------------------------------------------------------------------------------------------

def calibration_grid(readers: np.ndarray, spacing: float, margin: float = 0.0) -> np.ndarray:
    """Grid points (k, 2) [m] inside the convex hull of the readers' plan positions, at least
    ``margin`` from its edges: where the robot stands while the readers are calibrated."""
    xy = np.asarray(readers, dtype=float)[:, :2]
    if spacing <= 0.0 or len(xy) < 3:
        raise LocalizationError("calibration_grid needs spacing > 0 and >= 3 readers")
    hull = _convex_hull(xy)
    if len(hull) < 3:
        raise LocalizationError("the readers are collinear: there is no layout interior to calibrate in")
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    gx = np.arange(lo[0] + spacing / 2, hi[0], spacing)
    gy = np.arange(lo[1] + spacing / 2, hi[1], spacing)
    points = np.array([(x, y) for x in gx for y in gy])
    inside = np.array([_inside_margin(p, hull, margin) for p in points]) if len(points) else np.zeros(0, bool)
    return points[inside]


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise hull (monotone chain)."""
    pts = sorted(map(tuple, points))

    def cross(o, a, b) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-12:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-12:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _inside_margin(p: np.ndarray, hull: np.ndarray, margin: float) -> bool:
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        edge = b - a
        # signed distance to the left of edge a->b (inside, for a counter-clockwise hull)
        if (edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0])) / np.linalg.norm(edge) < margin:
            return False
    return True


def calibration_readings(emulator: RssiEmulator, positions: np.ndarray, tag_height: float,
                         readings_per_position: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per reader, the (3-D distance, RSSI, index of the position) of every reading the emulator
    reports with the tag at each position (missing readings left out)."""
    m = len(emulator.readers)
    d: list[list[float]] = [[] for _ in range(m)]
    rssi: list[list[float]] = [[] for _ in range(m)]
    point: list[list[int]] = [[] for _ in range(m)]
    for j, (x, y) in enumerate(positions):
        tag = np.array([x, y, tag_height])
        ranges = np.linalg.norm(emulator.readers - tag, axis=1)
        for _ in range(readings_per_position):
            for i, value in emulator.sample(tag):
                if value is not None:
                    d[i].append(float(ranges[i]))
                    rssi[i].append(float(value))
                    point[i].append(j)
    return [(np.array(a), np.array(b), np.array(c, dtype=int)) for a, b, c in zip(d, rssi, point)]


def fit_log_distance_trimmed(distances, rssi_values, k_sigma: float = 3.0,
                             iterations: int = 3) -> tuple[ReaderCalibration, np.ndarray]:
    """(2.2)-(2.3) by :func:`fit_log_distance`, refitted without readings more than k_sigma residual
    RMS off the curve (multipath excursions would otherwise tilt the line and inflate the residual
    the filters use as the shadowing sigma). Returns the fit and the mask of readings kept."""
    d = np.asarray(distances, dtype=float)
    rssi = np.asarray(rssi_values, dtype=float)
    keep = np.ones(d.size, dtype=bool)
    calib = fit_log_distance(d, rssi)
    for _ in range(iterations):
        residual = rssi - (calib.A - 10.0 * calib.n * np.log10(d))
        new_keep = np.abs(residual) <= k_sigma * max(calib.residual_rms_db, 1e-9)
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
        calib = fit_log_distance(d[keep], rssi[keep])
    return calib, keep


@dataclass(frozen=True)
class ReaderSurvey:
    """One reader's survey: its fit, and per reading the distance [m], the RSSI [dBm], whether the
    trimmed fit kept it and the index of the survey point it was taken at; ``grid``, the survey
    points (x, y) [m] those indices name, when known."""

    fit: ReaderCalibration
    distances: np.ndarray
    rssi: np.ndarray
    keep: np.ndarray
    point: np.ndarray
    grid: Optional[np.ndarray] = None


def survey(emulator: RssiEmulator, grid: np.ndarray, tag_height: float, readings: int) -> list[ReaderSurvey]:
    """(2.2)-(2.3) per reader on a survey: the tag at every ``grid`` point, ``readings`` readings per
    reader there, the trimmed fit."""
    results = []
    for d, rssi, point in calibration_readings(emulator, grid, tag_height, readings):
        fit, keep = fit_log_distance_trimmed(d, rssi)
        results.append(ReaderSurvey(fit, d, rssi, keep, point, np.asarray(grid, dtype=float)[:, :2]))
    return results


@dataclass(frozen=True)
class ResidualSplit:
    """A survey's residual about its fit [dB], told apart: ``static_db``, what stays the same at a
    point (a shadowing field: averaging there does not shrink it), and ``per_reading_db``, what
    changes from reading to reading (fading); over ``points`` points of ``readings`` readings each
    (the mean count)."""

    static_db: float
    per_reading_db: float
    points: int
    readings: float


def split_residual(reader: ReaderSurvey) -> ResidualSplit:
    """The one-way random-effects analysis of variance of the kept readings' residuals, grouped by
    survey point: the within-point mean square estimates the per-reading variance s_w^2, and the
    variance of the point means is the static variance plus s_w^2 / k (k readings a point), so
    s_static^2 = (MS_between - MS_within) / k0 with k0 the unbalanced-design mean count
    (N - sum k_j^2 / N) / (J - 1), clipped at 0. Why it matters: a fix from n readings averaged at
    one spot has an RSSI error of variance s_static^2 + s_w^2 / n, not (s_static^2 + s_w^2) / n."""
    _, groups = _residual_groups(reader)
    residual = np.concatenate(groups)
    counts = np.array([g.size for g in groups], dtype=float)
    n, points = float(counts.sum()), len(groups)
    if points < 2 or n - points < 1:
        raise LocalizationError(f"a residual split needs >= 2 points and a repeated reading, got {points} points, "
                                f"{int(n)} readings")
    means = np.array([g.mean() for g in groups])
    within = sum(float(np.sum((g - g.mean()) ** 2)) for g in groups) / (n - points)
    between = float(np.sum(counts * (means - residual.mean()) ** 2)) / (points - 1)
    k0 = (n - float(np.sum(counts ** 2)) / n) / (points - 1)
    return ResidualSplit(math.sqrt(max(0.0, (between - within) / k0)), math.sqrt(within), points, n / points)


def _residual_groups(reader: ReaderSurvey) -> tuple[np.ndarray, list[np.ndarray]]:
    """(the survey points' indices, the kept readings' residuals about the fit at each) [dB]."""
    fit, kept = reader.fit, reader.keep
    residual = reader.rssi[kept] - (fit.A - 10.0 * fit.n * np.log10(reader.distances[kept]))
    points = np.unique(reader.point[kept])
    return points, [residual[reader.point[kept] == j] for j in points]


# The correlation distances tried by shadowing_correlation_m [m]: 0.1 m to 30 m, 2 % apart.
CORRELATION_CANDIDATES_M = np.geomspace(0.1, 30.0, 290)


def shadowing_correlation_m(surveys: Sequence[ReaderSurvey]) -> float:
    """The field's correlation distance d_c [m] that the surveys' variogram fits, pooled over readers.

    Each survey point's mean residual m_j is the field there plus the fading averaged over its k_j
    readings, so half the squared difference of two points h apart has the expectation
    gamma(h) = sigma^2 (1 - exp(-h / d_c)) + s_w^2 (1/k_j + 1/k_l) / 2 (Gudmundson's model with the
    fading as its nugget; s_w from :func:`split_residual`). With the nugget taken off, every pair of
    every reader enters a least-squares fit of sigma_i^2 (1 - exp(-h / d_c)): per reader its sill
    sigma_i^2 in closed form, d_c the one of CORRELATION_CANDIDATES_M with the least squared error.
    Pairs further apart than half the survey's extent are left out (too few, and the fit's own
    trend has eaten into them)."""
    terms = []
    for reader in surveys:
        if reader.grid is None:
            raise LocalizationError("a correlation distance needs each survey's grid (calibration.survey)")
        points, groups = _residual_groups(reader)
        xy = reader.grid[points]
        means = np.array([g.mean() for g in groups])
        counts = np.array([g.size for g in groups], dtype=float)
        fading_sq = split_residual(reader).per_reading_db ** 2
        first, second = np.triu_indices(len(points), k=1)
        h = np.hypot(*(xy[first] - xy[second]).T)
        near = h <= 0.5 * h.max()
        gamma = 0.5 * (means[first] - means[second]) ** 2 \
            - 0.5 * fading_sq * (1.0 / counts[first] + 1.0 / counts[second])
        terms.append((h[near], gamma[near]))
    if not terms or sum(len(h) for h, _ in terms) < 2:
        raise LocalizationError("a correlation distance needs surveys of >= 2 points")

    def squared_error(d_c: float) -> float:
        total = 0.0
        for h, gamma in terms:
            shape = 1.0 - shadowing_correlation(h, d_c)
            sill = max(0.0, float(shape @ gamma) / float(shape @ shape))
            total += float(np.sum((gamma - sill * shape) ** 2))
        return total

    return float(min(CORRELATION_CANDIDATES_M, key=squared_error))


@dataclass(frozen=True)
class ShadowingModel:
    """The radio as the filters model it, from a site survey: the static part's std
    ``static_db`` and the per-reading part's ``per_reading_db`` [dB] (root mean square over the
    readers of :func:`split_residual`) and the static part's correlation distance
    ``correlation_m`` [m] (:func:`shadowing_correlation_m`)."""

    static_db: float
    per_reading_db: float
    correlation_m: float


def shadowing_model(surveys: Sequence[ReaderSurvey]) -> ShadowingModel:
    """The :class:`ShadowingModel` a site survey finds."""
    splits = [split_residual(s) for s in surveys]
    return ShadowingModel(float(np.sqrt(np.mean([p.static_db ** 2 for p in splits]))),
                          float(np.sqrt(np.mean([p.per_reading_db ** 2 for p in splits]))),
                          shadowing_correlation_m(surveys))


def survey_layout(readers: np.ndarray, site_xyz: np.ndarray) -> np.ndarray:
    """Whose layout a survey's grid fills: the site table's readers (where the shipped calibration
    was surveyed: ./omniguide calibrate surveys them all) when every reader to calibrate is one of
    them, else the readers' own (a new floor), or the site's if they are fewer than three."""
    if len(readers) < 3 or all(index is not None for index in match_readers(readers, site_xyz)):
        return np.asarray(site_xyz, dtype=float)
    return np.asarray(readers, dtype=float)


def site_survey(emulator_params: Mapping[str, Any], readings: int = SURVEY_READINGS,
                spacing_m: float = SURVEY_SPACING_M, margin_m: float = SURVEY_MARGIN_M) -> tuple[np.ndarray, list[ReaderSurvey]]:
    """(the readers (m, 3), their surveys) of a run's survey of its own site: its calibration rows
    are :func:`survey_rows` of them.

    2.3.3.1: "the calibration model must be done for each tag at an actual environment". A radio
    floor that is not ideal (shadowing fields, reader biases: radio_environment) differs from site
    to site, and each run's seed is a site, so a calibration surveyed elsewhere would leave its
    biases and the mean of its fields in every range. This is :func:`survey` on the grid of the
    shipped calibration (:func:`survey_layout`), in the very floor the zigbee emulator node will build from
    ``emulator_params`` (its parameters for the run: readers, site table, tag height, shadowing,
    seed, fields, fading, biases, dropouts): the fields and biases are the node's, the readings and
    the fast fading are drawn from streams of their own (SURVEY_STREAM)."""
    p = emulator_params
    readers = reader_rows(p["readers"], 3, "readers")
    site = reader_rows(p["site_readers"], SITE_ROW, "site_readers")
    A, n = site_parameters_for(readers, site, p["default_true_A"], p["default_true_n"])
    seed = int(p["seed"])
    reading_std, environment = radio_channel_of(float(p["shadowing_db"]), len(readers), seed,
                                                float(p.get("shadowing_correlation_m", 0.0)),
                                                float(p.get("fast_fading_db", 0.0)), p.get("reader_bias_db", [0.0]))
    if environment is not None:
        environment = RadioEnvironment(environment.fields, environment.bias_db, environment.fast_fading_db,
                                       np.random.default_rng([seed, SURVEY_STREAM, 1]))
    emulator = RssiEmulator(readers, A, n, shadowing_db=reading_std,
                            sensitivity_dbm=float(p.get("sensitivity_dbm", SENSITIVITY_DBM)),
                            dropout_prob=float(p.get("dropout_prob", 0.0)), outlier_prob=float(p.get("outlier_prob", 0.0)),
                            outlier_db=float(p.get("outlier_db", 20.0)), rng=np.random.default_rng([seed, SURVEY_STREAM]),
                            environment=environment)
    grid = calibration_grid(survey_layout(readers, site[:, :3]), spacing_m, margin_m)
    return readers, survey(emulator, grid, float(p.get("tag_height", 1.0)), readings)


def survey_rows(readers: np.ndarray, surveys: Sequence[ReaderSurvey]) -> np.ndarray:
    """Calibration rows [x, y, z, A, n, residual RMS] of surveyed readers."""
    return np.array([[*reader, s.fit.A, s.fit.n, s.fit.residual_rms_db] for reader, s in zip(readers, surveys)])


def site_survey_rows(emulator_params: Mapping[str, Any], **survey_options: Any) -> np.ndarray:
    """The calibration rows of a run's survey of its own site (:func:`site_survey`)."""
    return survey_rows(*site_survey(emulator_params, **survey_options))


# A static part above this in a surveyed site is worth a warning: the localizer and the EKF model it
# (shadowing_model), but a field of metres cannot be told from the pose over the initialization's
# short move, so the initial pose, and the run with it, carries it.
STATIC_WARNING_DB = 1.0


def survey_note(surveys: Sequence[ReaderSurvey]) -> tuple[str, Optional[str]]:
    """(what a site survey found, a warning or None): each reader's residual and its split."""
    splits = [split_residual(s) for s in surveys]
    parts = ", ".join(f"{s.fit.residual_rms_db:.1f} ({p.static_db:.1f} static, {p.per_reading_db:.1f} per reading)"
                      for s, p in zip(surveys, splits))
    note = f"{len(surveys)} readers surveyed at {splits[0].points} points of their own site; residual dB: {parts}"
    worst = max(p.static_db for p in splits)
    if worst <= STATIC_WARNING_DB:
        return note, None
    return note, (f"the site's readings carry a static part of up to {worst:.1f} dB (a shadowing field) that averaging at "
                  "one spot does not shrink; the localizer and the EKF model it, but the pose initialization's short "
                  "move cannot tell such a field from the pose: expect the initial pose, and the fused run with it, "
                  "to be off by about a metre (issue 14)")


def static_fix_errors(emulator: RssiEmulator, calibrations: Sequence[ReaderCalibration], positions,
                      tag_height: float, n_samples: int, trials: int) -> np.ndarray:
    """Monte Carlo of the static fix of 2.3.3.6: per trial and position, n_samples readings per
    reader averaged (2.9), ranges (2.10), LS fix (2.5); returns the position errors (trials, k) [m]
    (NaN where no fix was possible)."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    sigma = rssi_sigmas(calibrations)
    errors = np.full((trials, len(positions)), np.nan)
    for trial in range(trials):
        for k, (x, y) in enumerate(positions):
            samples: list[list[float]] = [[] for _ in calibrations]
            for _ in range(n_samples):
                for i, value in emulator.sample([x, y, tag_height]):
                    if value is not None:
                        samples[i].append(value)
            try:
                fix = fix_from_readings(emulator.readers, calibrations, samples, tag_height, sigma)
            except LocalizationError:
                continue
            errors[trial, k] = float(np.hypot(*(fix.xy - (x, y))))
    return errors
