"""The pose filter's settings: :class:`PoseFilterConfig` (noise, gating, timeout, bounds, the
reader monitor) and :class:`FusionError`, what the filter raises on bad input. ROS-free."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

# The wheel-speed noise sigma = a + b |omega| is stated as the std of the wheel-speed error
# averaged over this interval. Treating the error as white, its per-step variance is
# sigma^2 * (NOISE_REFERENCE_INTERVAL / dt): the covariance growth is then the same at any rate.
NOISE_REFERENCE_INTERVAL = 1.0  # [s]


class FusionError(ValueError):
    """Bad input to the pose filter: wrong shape, NaN/inf, non-positive period or covariance."""


@dataclass(frozen=True)
class PoseFilterConfig:
    """Noise, gating, timeout and bounds of :class:`PoseFilter` (SI units).

    wheel_noise_floor, wheel_noise_slope: a [rad/s] and b [-] of the wheel-speed error std
        sigma_i = a + b |omega_i|, averaged over NOISE_REFERENCE_INTERVAL (slip grows with speed).
    process_noise_floor: (x, y, theta) random-walk densities [m/sqrt(s), m/sqrt(s), rad/sqrt(s)]
        added even at standstill, so P stays positive definite.
    gate_sigma: gate in sigmas. A scalar innovation is accepted when |y| / sqrt(S) <= gate_sigma; a
        k-dimensional one when y^T S^-1 y is below the chi-square quantile of the same probability
        (3 sigma = 99.73 %: 9.0, 11.8, 14.2 for k = 1, 2, 3).
    zigbee_timeout: seconds without an accepted ZigBee update after which status() reports
        'predict-only (zigbee timeout)'.
    max_position_std, max_heading_std: caps on sqrt(P_xx), sqrt(P_yy) [m] and sqrt(P_thth) [rad].
        A capped variance scales its row and column (correlations kept, P stays PD). Beyond pi the
        heading is simply unknown; 100 m is far beyond any building the readers cover.
    reader_window, reader_min_readings, stuck_readings, reader_bias_limit, reader_release_limit:
        the per-reader monitor (:class:`ReaderHealth`): its window of normalized innovations, how
        many it needs before it judges, how many identical readings in a row mean a stuck reader,
        and the |median normalized innovation| beyond which a reader is quarantined and below which
        it is readmitted. reader_quarantine: False = judge and count, but fuse every reading anyway.
    slip_withheld_std: while a wheel slips, the std of the withheld wheel motion's error, as a
        fraction of that motion over NOISE_REFERENCE_INTERVAL (:meth:`PoseFilter.predict`).
    shadowing_static_db, shadowing_correlation_m: the site's static shadowing (a field over the
        floor, radio_environment) as the filter models it: each reader heard gets a state of its
        own, its offset [dB] at the tag's place, of std ``shadowing_static_db``, first-order
        Gauss-Markov in the distance travelled with correlation distance
        ``shadowing_correlation_m`` (Gudmundson's exp(-d / d_c)); the tight update's sigma_db is
        then the per-reading part only. Both 0 (the default): readings independent, no such state.
        From the site survey (calibration.split_residual, calibration.shadowing_correlation).
    """

    wheel_noise_floor: float = 0.05
    wheel_noise_slope: float = 0.1
    process_noise_floor: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)
    gate_sigma: float = 3.0
    zigbee_timeout: float = 2.0
    max_position_std: float = 100.0
    max_heading_std: float = math.pi
    # 4 s at 5 Hz. The median of 20 N(0, 1) innovations has a std of 0.28: 2.0 is 7 of them, far
    # beyond calibration error; a +20 dB bias reads about 5.
    reader_window: int = 20
    reader_min_readings: int = 10
    # Integer dBm with >= 1 dB of shadowing: 10 equal readings in a row happen with p < 3e-4 (< 1e-9
    # at the 4 dB of the site), while a hung reader repeats itself for ever.
    stuck_readings: int = 10
    reader_bias_limit: float = 2.0
    reader_release_limit: float = 1.0
    reader_quarantine: bool = True
    # The robot's true motion in a slip lies between coasting on its last rolling speeds and what
    # the spinning wheels report. Half the gap as one sigma keeps the wheels' version at 2 sigma,
    # inside the 3-sigma gate. Measured on test_sensor_faults' slip bursts (fused max error):
    # 0.14 m at 0.25 (the wheels' version at 4 sigma, beyond the gate), 0.155 m at 0.5, 0.26 m at
    # 1.0, 0.41 m at 2.0; inflating the wheel noise instead while keeping the wheels' motion did
    # worse than nothing (0.50, 0.61, 0.83 m at x100, x1e3, x1e4 against 0.42 m).
    slip_withheld_std: float = 0.5
    shadowing_static_db: float = 0.0
    shadowing_correlation_m: float = 0.0

    @property
    def models_shadowing(self) -> bool:
        """Whether each reader gets a shadowing state (both its std and its distance set)."""
        return self.shadowing_static_db > 0.0 and self.shadowing_correlation_m > 0.0

    @classmethod
    def from_ekf_params(cls, p) -> "PoseFilterConfig":
        """The filter's settings from the ekf node's parameters (config/localization.yaml's section)."""
        return cls(wheel_noise_floor=p["wheel_noise_floor"], wheel_noise_slope=p["wheel_noise_slope"],
                   process_noise_floor=tuple(p["process_noise_floor"]), gate_sigma=p["gate_sigma"],
                   zigbee_timeout=p["zigbee_timeout_s"], max_position_std=p["max_position_std"],
                   max_heading_std=p["max_heading_std"], slip_withheld_std=p["slip_withheld_std"],
                   shadowing_static_db=p.get("shadowing_static_db", 0.0),
                   shadowing_correlation_m=p.get("shadowing_correlation_m", 0.0))

    def __post_init__(self) -> None:
        for f in fields(self):
            values = getattr(self, f.name)
            for value in (values if isinstance(values, tuple) else (values,)):
                if not math.isfinite(float(value)) or float(value) < 0.0:
                    raise FusionError(f"PoseFilterConfig.{f.name} must be finite and >= 0, got {values!r}")
        for name in ("gate_sigma", "zigbee_timeout", "max_position_std", "max_heading_std", "reader_bias_limit",
                     "reader_window", "reader_min_readings", "stuck_readings"):
            if getattr(self, name) <= 0.0:
                raise FusionError(f"PoseFilterConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("reader_window", "reader_min_readings", "stuck_readings"):
            if getattr(self, name) != int(getattr(self, name)):
                raise FusionError(f"PoseFilterConfig.{name} must be a whole number, got {getattr(self, name)}")
        if self.reader_release_limit > self.reader_bias_limit or self.reader_min_readings > self.reader_window:
            raise FusionError("PoseFilterConfig: need reader_release_limit <= reader_bias_limit and "
                              "reader_min_readings <= reader_window")
        if len(self.process_noise_floor) != 3:
            raise FusionError("PoseFilterConfig.process_noise_floor must have 3 entries (x, y, theta)")
