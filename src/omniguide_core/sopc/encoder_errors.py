"""What a real encoder chain adds to :func:`~omniguide_core.sopc.qep.shaft_angle_to_counts`:
edge jitter and counts lost at speed. ROS-free; the bridge's encoder side calls
:meth:`ImperfectEncoders.read` on the counts of each period (:func:`encoder_parameters` are its
parameters).

* ``noise_counts``: the std [counts] of the edge-position error of a reading (line-pitch error,
  disc eccentricity, edge jitter), drawn per reading and rounded to whole counts. It does not
  accumulate: the next reading is off by its own draw, so it is velocity noise, not drift.
* ``max_count_rate_hz``: the count rate the chain can follow. The 3-stage glitch filter of 4.3.2
  on its 1 MHz clock passes a level only after 3 us, about 3.3e5 edges/s; a worn encoder's
  response frequency can be far lower. Beyond the limit the edges of a period that do not fit are
  lost for good, so the count (and the odometry) falls behind: drift.

Ranges: noise 0-1 count (engineering estimate: optical incremental encoders resolve their lines to
a fraction of a count; 1 count is 0.26 mrad at the wheel); the rate limit 1e4 - 3.3e5 counts/s.
The thesis's experiments at 0.2 m/s need 1.5e4 counts/s (3.94 rad/s x 24000 / 2 pi), below even
a poor encoder, so ``thesis_hall`` loses no counts there. Both default to the ideal chain.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from omniguide_core.sopc.errors import SopcError

FILTER_LIMITED_RATE_HZ = 1.0e6 / 3.0     # one edge per 3 samples of the 1 MHz glitch filter (4.3.2)


@dataclass(frozen=True)
class EncoderImperfections:
    """Edge jitter [counts, std] and the count rate [counts/s] beyond which counts are lost."""

    noise_counts: float = 0.0
    max_count_rate_hz: Optional[float] = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise_counts) and self.noise_counts >= 0.0):
            raise SopcError(f"'noise_counts' must be finite and >= 0, got {self.noise_counts!r}")
        if self.max_count_rate_hz is not None and not (math.isfinite(self.max_count_rate_hz)
                                                       and self.max_count_rate_hz > 0.0):
            raise SopcError(f"'max_count_rate_hz' must be finite and > 0, got {self.max_count_rate_hz!r}")

    @property
    def is_ideal(self) -> bool:
        return self.noise_counts == 0.0 and self.max_count_rate_hz is None


class ImperfectEncoders:
    """The counts a set of imperfect encoders reports, period by period."""

    def __init__(self, imperfections: EncoderImperfections, rng: Optional[np.random.Generator] = None,
                 channels: int = 4) -> None:
        if imperfections.noise_counts > 0.0 and not isinstance(rng, np.random.Generator):
            raise SopcError("encoder noise needs a numpy Generator ('rng')")
        self.imperfections = imperfections
        self.rng = rng
        self._previous: Optional[np.ndarray] = None
        self._lost = np.zeros(channels, dtype=np.int64)

    @property
    def lost_counts(self) -> np.ndarray:
        """Counts lost so far per channel (signed: lost forward counts are positive)."""
        return self._lost.copy()

    def read(self, true_counts: np.ndarray, dt: float) -> np.ndarray:
        """The reported counts (int64) for the true counts of this period, ``dt`` [s] after the last."""
        true_counts = np.asarray(true_counts, dtype=np.int64)
        if true_counts.shape != self._lost.shape:
            raise SopcError(f"'true_counts' must have shape {self._lost.shape}, got {true_counts.shape}")
        limit = self.imperfections.max_count_rate_hz
        if limit is not None and self._previous is not None:
            if not (math.isfinite(dt) and dt > 0.0):
                raise SopcError(f"'dt' must be finite and > 0, got {dt!r}")
            step = true_counts - self._previous
            # + a millionth of a count: a dt taken from nanosecond stamps (the bridge's) is 1e-12 s
            # short of the period, which must not cost a whole count when limit x period is whole
            allowed = int(math.floor(limit * dt + 1e-6))
            self._lost += step - np.clip(step, -allowed, allowed)
        self._previous = true_counts
        counts = true_counts - self._lost
        if self.imperfections.noise_counts > 0.0:
            counts = counts + np.rint(self.imperfections.noise_counts * self.rng.standard_normal(counts.shape)).astype(np.int64)
        return counts


def encoder_parameters(imperfections: EncoderImperfections) -> dict[str, float]:
    """The bridge's parameters for ``imperfections``; ``encoder_max_rate_hz`` 0 stands for no limit."""
    return {"encoder_noise_counts": float(imperfections.noise_counts),
            "encoder_max_rate_hz": float(imperfections.max_count_rate_hz or 0.0)}


def encoders_from_parameters(values) -> EncoderImperfections:
    """The encoder chain the bridge's parameters describe (the inverse of :func:`encoder_parameters`)."""
    return EncoderImperfections(noise_counts=float(values["encoder_noise_counts"]),
                                max_count_rate_hz=float(values["encoder_max_rate_hz"]) or None)


THESIS_HALL_ENCODERS = EncoderImperfections(noise_counts=0.3, max_count_rate_hz=FILTER_LIMITED_RATE_HZ)
"""PROVISIONAL, UNCALIBRATED: a third of a count of jitter, the glitch filter's rate limit."""

ENCODER_PROFILES = {"ideal": EncoderImperfections(), "thesis_hall": THESIS_HALL_ENCODERS}
"""By the scenario's ``plant.profile``: the encoders belong to the robot the plant section describes."""
