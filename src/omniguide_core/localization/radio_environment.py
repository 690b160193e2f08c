"""The floor as a radio sees it: spatially correlated shadowing per reader, fast fading per
reading, a bias per reader. Feeds :class:`~omniguide_core.localization.radio.RssiEmulator`
(``environment=``) on top of its log-distance law.

Shadowing. Real indoor shadowing is a fixed field over the floor, not a draw per reading: the same
spot behind the same shelf is always a few dB down, so averaging n readings at one place does not
shrink it. Each reader i has its own zero-mean stationary Gaussian field S_i(x, y) [dB] of std
sigma and Gudmundson's exponential correlation (M. Gudmundson, "Correlation model for shadow fading
in mobile radio systems", Electronics Letters 27(23), 1991)::

    E[S_i(p) S_i(q)] = sigma^2 exp(-|p - q| / d_c)

The fields of different readers are independent (their cross-correlation, e.g. F. Graziosi,
F. Santucci, IEEE Comm. Letters 6(3), 2002, is not modelled).

How it is sampled: the spectral representation (M. Shinozuka, G. Deodatis, "Simulation of
stochastic processes by spectral representation", Appl. Mech. Rev. 44(4), 1991), neither a grid
nor a Gaussian process::

    S(p) = sigma sqrt(2 / M) sum_j cos(k_j . p + phi_j),

with M wave vectors k_j drawn from the normalised 2-D spectral density of exp(-r / d_c),
a^2 / (2 pi (1 + a^2 |k|^2)^(3/2)) with a = d_c: |k| has the CDF 1 - 1 / sqrt(1 + a^2 |k|^2),
inverted in closed form, the direction and phi_j are uniform. Why this way: it is evaluated on
demand at any point of an unbounded floor (no floor size in the scenario, no grid, no interpolation
that would smooth the field between nodes), it costs O(M) per reading, it is exactly the same
field every time a (site, seed) is rebuilt, and its ensemble covariance is exactly
sigma^2 exp(-d / d_c) for any M. A Gaussian process conditioned on the points visited so far would
be exact too but costs O(n^2) per reading over a long tour. The price: each field is Gaussian only
by the central limit theorem over M terms, and one realisation's spatial correlation is the
empirical characteristic function of its M wave vectors, off exp(-d / d_c) by about
1 / sqrt(2 M) (0.02 at M = 1024).

Fast fading: multipath that changes over half a wavelength (6 cm at 2.4 GHz) or with people
walking by, so independent per reading, Gaussian in dB with std ``fast_fading_db``. Per-reader
bias: each reader's offset against the site calibration (a reader re-seated or a tag turned since
``./omniguide calibrate``, chip-to-chip RSSI offset), drawn once per (site, seed).

Profiles (:data:`RADIO_PROFILES`), the keys with their ideal value, a plausible range and sources:

======================  =====  ===============  ===========================================================
key                     ideal  range            where the range comes from
======================  =====  ===============  ===========================================================
shadowing_correlation_m 0      1 - 10 m         indoor shadow-fading decorrelation distances of 3-10 m in
                                                the WINNER II (IST-4-027756 D1.1.2, 2007, indoor office A1)
                                                and 3GPP TR 38.901 (InH-office) channel models; 0 keeps
                                                today's shadowing, independent per reading
fast_fading_db          0      1 - 5.6 dB       ~1 dB on a static 802.15.4 link (K. Srinivasan, P. Levis,
                                                "RSSI is under appreciated", EmNets 2006) up to 5.57 dB, the
                                                std of a Rayleigh (no line of sight) power in dB
reader_bias_db          0      0 - 3 dB         the CC2420 data sheet's absolute RSSI accuracy of +-6 dB,
                                                read as 3 sigma against a calibration done at the site
======================  =====  ===============  ===========================================================

The shadowing std itself is the scenario's ``zigbee.shadowing_db`` (4 dB, inside the 3-8 dB of the
same indoor models): ``ideal`` draws it per reading as today, ``thesis_hall`` makes it the field.
``thesis_hall`` is PROVISIONAL and UNCALIBRATED: mid-range values of the table, not yet checked
against the static fixes of Fig. 2.9 (issue 14, point 4).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping, Optional, Sequence

import numpy as np

from omniguide_core.localization.radio import LocalizationError

DEFAULT_FEATURES = 1024
# Stream [seed, FIELD_STREAM, ...] of a run's seed: reader i's field is [seed, 4, i]; the biases
# [seed, 4, BIAS_SUBSTREAM], the fast fading [seed, 4, FADING_SUBSTREAM]. (The model runner uses
# [seed, 0] for readings, [seed, 1] for faults, [seed, 3] for the start error.)
FIELD_STREAM = 4
BIAS_SUBSTREAM = 1000
FADING_SUBSTREAM = 1001


def shadowing_correlation(distance_m, correlation_m: float):
    """Gudmundson's correlation of a shadowing field between two points ``distance_m`` apart,
    exp(-d / d_c) (module docstring): a float for a float, an array for an array. The one model the
    field is drawn from here and the filters assume (ekf, pose_refinement, calibration)."""
    if np.ndim(distance_m) == 0:
        return math.exp(-float(distance_m) / correlation_m)
    return np.exp(-np.asarray(distance_m, dtype=float) / correlation_m)


def _non_negative(name: str, value: float) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise LocalizationError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(number) or number < 0.0:
        raise LocalizationError(f"{name} must be finite and >= 0, got {value!r}")
    return number


class ShadowingField:
    """One reader's shadowing S(x, y) [dB] over the floor: std ``sigma_db``, correlation
    exp(-d / ``correlation_m``), ``features`` spectral terms drawn from ``rng`` (module docstring)."""

    def __init__(self, sigma_db: float, correlation_m: float, rng: np.random.Generator,
                 features: int = DEFAULT_FEATURES) -> None:
        self.sigma_db = _non_negative("sigma_db", sigma_db)
        self.correlation_m = _non_negative("correlation_m", correlation_m)
        if self.correlation_m == 0.0:
            raise LocalizationError("correlation_m must be > 0 for a field (0 means independent per reading)")
        if not isinstance(rng, np.random.Generator):
            raise LocalizationError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        if isinstance(features, bool) or not isinstance(features, int) or features < 1:
            raise LocalizationError(f"features must be an integer >= 1, got {features!r}")
        u = rng.random(features)
        magnitude = np.sqrt(1.0 / np.square(1.0 - u) - 1.0) / self.correlation_m
        direction = rng.uniform(0.0, 2.0 * math.pi, features)
        self._k = np.column_stack([magnitude * np.cos(direction), magnitude * np.sin(direction)])
        self._phase = rng.uniform(0.0, 2.0 * math.pi, features)
        self._amplitude = self.sigma_db * math.sqrt(2.0 / features)

    def __call__(self, xy: Sequence[float] | np.ndarray) -> float | np.ndarray:
        """S at one point (x, y) [m] -> float, or at points (n, 2) -> (n,) [dB]."""
        points = np.asarray(xy, dtype=float)
        if points.shape[-1] != 2 or points.ndim > 2 or not np.all(np.isfinite(points)):
            raise LocalizationError(f"xy must be finite (2,) or (n, 2), got shape {points.shape}")
        values = self._amplitude * np.cos(points @ self._k.T + self._phase).sum(axis=-1)
        return float(values) if points.ndim == 1 else values


class RadioEnvironment:
    """What the floor adds to every reader's log-distance RSSI: its shadowing field (None: no
    field), its bias, and fast fading drawn per reading from ``fading_rng``."""

    def __init__(self, fields: Sequence[Optional[ShadowingField]], bias_db: Sequence[float],
                 fast_fading_db: float = 0.0, fading_rng: Optional[np.random.Generator] = None) -> None:
        self.fields = tuple(fields)
        self.bias_db = np.asarray(bias_db, dtype=float)
        if self.bias_db.shape != (len(self.fields),) or not np.all(np.isfinite(self.bias_db)):
            raise LocalizationError(f"bias_db must be {len(self.fields)} finite numbers, got {bias_db!r}")
        self.fast_fading_db = _non_negative("fast_fading_db", fast_fading_db)
        if self.fast_fading_db > 0.0 and not isinstance(fading_rng, np.random.Generator):
            raise LocalizationError("fast fading needs a numpy Generator (fading_rng)")
        self.fading_rng = fading_rng

    def static_offsets_db(self, tag_xyz: Sequence[float]) -> np.ndarray:
        """Field plus bias of every reader at the tag's floor position [dB]: what averaging keeps."""
        xy = np.asarray(tag_xyz, dtype=float)[:2]
        field = np.array([0.0 if f is None else f(xy) for f in self.fields])
        return field + self.bias_db

    def offsets_db(self, tag_xyz: Sequence[float]) -> np.ndarray:
        """One reading's offsets [dB]: the static ones plus a fresh fast fading per reader."""
        offsets = self.static_offsets_db(tag_xyz)
        if self.fast_fading_db > 0.0:
            offsets = offsets + self.fast_fading_db * self.fading_rng.standard_normal(len(self.fields))
        return offsets


@dataclass(frozen=True)
class RadioRealism:
    """A radio profile (see the module docstring for each key)."""

    shadowing_correlation_m: float = 0.0
    fast_fading_db: float = 0.0
    reader_bias_db: float = 0.0
    features: int = DEFAULT_FEATURES

    def __post_init__(self) -> None:
        for name in ("shadowing_correlation_m", "fast_fading_db", "reader_bias_db"):
            _non_negative(name, getattr(self, name))

    @property
    def is_ideal(self) -> bool:
        return self.shadowing_correlation_m == 0.0 and self.fast_fading_db == 0.0 and self.reader_bias_db == 0.0

    def channel(self, shadowing_db: float, readers: int, seed: int) -> tuple[float, Optional[RadioEnvironment]]:
        """(the emulator's own per-reading shadowing std, the environment) for a site of ``readers``
        readers and a run's ``seed``. Ideal: (shadowing_db, None), today's emulator. With a
        correlation distance the shadowing moves from the per-reading draw into the fields."""
        return radio_channel_of(shadowing_db, readers, seed, self.shadowing_correlation_m, self.fast_fading_db,
                                self.reader_biases(readers, seed), self.features)

    def reader_biases(self, readers: int, seed: int) -> np.ndarray:
        """Each reader's offset [dB] at the site of a run's ``seed`` (zeros when the profile has none)."""
        return self.reader_bias_db * np.random.default_rng([seed, FIELD_STREAM, BIAS_SUBSTREAM]).standard_normal(readers)


def radio_channel_of(shadowing_db: float, readers: int, seed: int, correlation_m: float = 0.0,
                     fast_fading_db: float = 0.0, bias_db: Sequence[float] = (0.0,),
                     features: int = DEFAULT_FEATURES) -> tuple[float, Optional[RadioEnvironment]]:
    """(the emulator's own per-reading shadowing std, the environment) for concrete values: the
    fields are drawn from the run's ``seed`` (streams of the module header), ``bias_db`` is one
    offset per reader or one for all. The zigbee emulator node's parameters are these values;
    :meth:`RadioRealism.channel` draws the biases and calls it. All ideal: (shadowing_db, None)."""
    bias = np.broadcast_to(np.asarray(bias_db, dtype=float), (readers,)) if np.size(bias_db) == 1 \
        else np.asarray(bias_db, dtype=float)
    if bias.shape != (readers,):
        raise LocalizationError(f"reader_bias_db must be one value per reader ({readers}) or one for all, "
                                f"got {len(bias)}")
    correlation_m = _non_negative("shadowing_correlation_m", correlation_m)
    fast_fading_db = _non_negative("fast_fading_db", fast_fading_db)
    if correlation_m == 0.0 and fast_fading_db == 0.0 and not np.any(bias):
        return float(shadowing_db), None
    correlated = correlation_m > 0.0 and shadowing_db > 0.0
    fields = [ShadowingField(shadowing_db, correlation_m, np.random.default_rng([seed, FIELD_STREAM, i]), features)
              if correlated else None for i in range(readers)]
    environment = RadioEnvironment(fields, bias, fast_fading_db,
                                   np.random.default_rng([seed, FIELD_STREAM, FADING_SUBSTREAM]))
    return (0.0 if correlated else float(shadowing_db)), environment


THESIS_HALL_RADIO = RadioRealism(shadowing_correlation_m=3.0, fast_fading_db=2.0, reader_bias_db=2.0)
"""PROVISIONAL, UNCALIBRATED: mid-range values of the module docstring's table."""

RADIO_PROFILES: Mapping[str, RadioRealism] = MappingProxyType({"ideal": RadioRealism(), "thesis_hall": THESIS_HALL_RADIO})
DEFAULT_RADIO_PROFILE = "ideal"
