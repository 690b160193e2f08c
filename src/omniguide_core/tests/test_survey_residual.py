"""calibration.split_residual: a survey's residual told apart into what stays at a point (a
shadowing field) and what each reading adds (fading), by a one-way random-effects ANOVA. ROS-free."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omniguide_core.localization import calibration as cal
from omniguide_core.localization.radio import ReaderCalibration, RssiEmulator
from omniguide_core.localization.radio_environment import radio_channel_of
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.scenario.schema import THESIS_READERS

A, N = -50.0, 2.5
# The shipped site's seven readers (config/localization.yaml, site_readers): the survey's layout.
SITE_LAYOUT = np.array([*THESIS_READERS, (0.5, 3.0, 0.75), (7.0, 3.0, 0.74), (7.0, 11.0, 0.74), (0.5, 11.0, 0.75)])
POINTS, READINGS = 200, 20


def synthetic_survey(static_db: float, reading_db: float, seed: int = 7) -> cal.ReaderSurvey:
    """RSSI on the exact log-distance curve plus a static offset per point and noise per reading."""
    rng = np.random.default_rng(seed)
    point = np.repeat(np.arange(POINTS), READINGS)
    distances = np.repeat(rng.uniform(1.0, 6.0, POINTS), READINGS)
    rssi = A - 10.0 * N * np.log10(distances) + np.repeat(static_db * rng.standard_normal(POINTS), READINGS) \
        + reading_db * rng.standard_normal(POINTS * READINGS)
    fit = ReaderCalibration(A=A, n=N, residual_rms_db=math.hypot(static_db, reading_db))
    return cal.ReaderSurvey(fit, distances, rssi, np.ones(rssi.size, dtype=bool), point)


def test_a_known_static_and_per_reading_noise_are_recovered_within_their_sampling_error():
    """sigma_s 2 dB, sigma_w 3 dB, 200 points of 20 readings. The within mean square has 3800
    degrees of freedom: sd(s_w) ~ s_w / sqrt(2 * 3800) = 0.034 dB. The between mean square
    (k s_s^2 + s_w^2 = 89) has 199: sd ~ 89 sqrt(2 / 199) = 8.9, so sd(s_s^2) ~ 0.45 and
    sd(s_s) ~ 0.11 dB. Bounds: 3 sd."""
    for seed in range(5):
        split = cal.split_residual(synthetic_survey(2.0, 3.0, seed))
        assert split.points == POINTS and split.readings == READINGS
        assert split.per_reading_db == pytest.approx(3.0, abs=3 * 0.034)
        assert split.static_db == pytest.approx(2.0, abs=3 * 0.11)


def test_no_static_part_comes_out_near_zero_and_all_static_has_no_per_reading_part():
    # around 0 the between mean square is s_w^2 = 16 with 199 degrees of freedom: sd 16 sqrt(2 / 199)
    # = 1.6, so sd(s_s^2) ~ 0.08 and 3 sd of it is a static part of sqrt(0.24) = 0.49 dB.
    for seed in range(5):
        assert cal.split_residual(synthetic_survey(0.0, 4.0, seed)).static_db < 0.49
    # all static, 3 dB: the between mean square k s_s^2 = 180 (199 dof) has sd 18, so sd(s_s) ~ 0.15 dB
    frozen = cal.split_residual(synthetic_survey(3.0, 0.0))
    assert frozen.per_reading_db < 1e-12 and frozen.static_db == pytest.approx(3.0, abs=0.45)


def test_a_survey_without_repeated_readings_is_refused():
    one = synthetic_survey(1.0, 1.0)
    first = np.unique(one.point, return_index=True)[1]
    single = cal.ReaderSurvey(one.fit, one.distances[first], one.rssi[first], one.keep[first], one.point[first])
    with pytest.raises(LocalizationError, match="repeated reading"):
        cal.split_residual(single)


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_a_site_survey_in_a_field_finds_the_fading_per_reading_and_the_field_at_its_points(seed):
    """The thesis's three readers surveyed like the shipped file in the thesis_hall radio (a 4 dB
    field correlated over 3 m, 2 dB of fading, biases): the per-reading part is the fading (measured
    1.97-2.04 dB, seeds 1-5), the static part what the fit leaves of the field over the site's
    area (2.17-3.79 dB): the fit's A and n take its large-scale part. The ideal radio (4 dB a
    reading): static 0.00-0.30 dB, per reading 3.86-4.03 dB (the 3-sigma trim takes a little)."""
    readers = np.array(THESIS_READERS)
    A_true, n_true = np.array([-48.0, -50.0, -52.0]), np.array([2.2, 2.5, 2.8])
    grid = cal.calibration_grid(SITE_LAYOUT, cal.SURVEY_SPACING_M, cal.SURVEY_MARGIN_M)     # 208 points
    std, env = radio_channel_of(4.0, 3, seed, 3.0, 2.0, [1.0, -2.0, 0.5])
    field = cal.survey(RssiEmulator(readers, A_true, n_true, shadowing_db=std, rng=np.random.default_rng(seed),
                                    environment=env), grid, 1.0, READINGS)
    ideal = cal.survey(RssiEmulator(readers, A_true, n_true, shadowing_db=4.0, rng=np.random.default_rng(seed)),
                       grid, 1.0, READINGS)
    for surveyed in field:
        split = cal.split_residual(surveyed)
        assert split.per_reading_db == pytest.approx(2.0, rel=0.06)
        assert 1.5 < split.static_db < 4.5
    for surveyed in ideal:
        split = cal.split_residual(surveyed)
        assert split.per_reading_db == pytest.approx(4.0, rel=0.04)
        assert split.static_db < 0.6


def test_the_survey_note_warns_of_a_static_part_above_1_db_only():
    quiet_note, quiet_warning = cal.survey_note([synthetic_survey(0.0, 4.0, seed) for seed in range(3)])
    assert quiet_warning is None
    assert quiet_note.startswith("3 readers surveyed at 200 points of their own site; residual dB: 4.0 (")
    field_note, field_warning = cal.survey_note([synthetic_survey(0.0, 4.0), synthetic_survey(2.0, 3.0)])
    assert "(2.0 static, 3.0 per reading)" in field_note
    assert field_warning.startswith("the site's readings carry a static part of up to 2.0 dB (a shadowing field)")
