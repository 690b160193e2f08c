"""Reader calibration of Section 2.3.3.6 on the core: a grid of calibration points inside the reader
layout, the readings there, a trimmed log-distance fit per reader (:func:`survey`, what
``./omniguide calibrate`` runs), a run's survey of its own site (:func:`site_survey_rows`), and the
static-fix Monte Carlo. ROS-free.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from omniguide_core.localization.fixes import fix_from_readings
from omniguide_core.localization.radio import SENSITIVITY_DBM, ReaderCalibration, RssiEmulator, fit_log_distance
from omniguide_core.localization.radio_environment import RadioEnvironment, radio_channel_of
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
                         readings_per_position: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per reader, the (3-D distance, RSSI) pairs the emulator reports with the tag at each position
    (missing readings left out)."""
    m = len(emulator.readers)
    d: list[list[float]] = [[] for _ in range(m)]
    rssi: list[list[float]] = [[] for _ in range(m)]
    for x, y in positions:
        tag = np.array([x, y, tag_height])
        ranges = np.linalg.norm(emulator.readers - tag, axis=1)
        for _ in range(readings_per_position):
            for i, value in emulator.sample(tag):
                if value is not None:
                    d[i].append(float(ranges[i]))
                    rssi[i].append(float(value))
    return [(np.array(a), np.array(b)) for a, b in zip(d, rssi)]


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


def survey(emulator: RssiEmulator, grid: np.ndarray, tag_height: float,
           readings: int) -> list[tuple[ReaderCalibration, np.ndarray, np.ndarray, np.ndarray]]:
    """(2.2)-(2.3) per reader on a survey: the tag at every ``grid`` point, ``readings`` readings per
    reader there, the trimmed fit. Per reader: (fit, distances, RSSI, mask of the readings kept)."""
    results = []
    for d, rssi in calibration_readings(emulator, grid, tag_height, readings):
        fit, keep = fit_log_distance_trimmed(d, rssi)
        results.append((fit, d, rssi, keep))
    return results


def survey_layout(readers: np.ndarray, site_xyz: np.ndarray) -> np.ndarray:
    """Whose layout a survey's grid fills: the site table's readers (where the shipped calibration
    was surveyed: ./omniguide calibrate surveys them all) when every reader to calibrate is one of
    them, else the readers' own (a new floor), or the site's if they are fewer than three."""
    if len(readers) < 3 or all(index is not None for index in match_readers(readers, site_xyz)):
        return np.asarray(site_xyz, dtype=float)
    return np.asarray(readers, dtype=float)


def site_survey_rows(emulator_params: Mapping[str, Any], readings: int = SURVEY_READINGS,
                     spacing_m: float = SURVEY_SPACING_M, margin_m: float = SURVEY_MARGIN_M) -> np.ndarray:
    """The calibration rows [x, y, z, A, n, residual RMS] of a run's survey of its own site.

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
    fits = [fit for fit, *_ in survey(emulator, grid, float(p.get("tag_height", 1.0)), readings)]
    return np.array([[*reader, fit.A, fit.n, fit.residual_rms_db] for reader, fit in zip(readers, fits)])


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
