"""The EKF node's filter around :class:`~omniguide_core.localization.ekf.PoseFilter`. ROS-free.

* :class:`LaggedPoseFilter`: the PoseFilter with a short history, so a measurement is fused at its
  own stamp whatever its transport delay, and every output depends only on measurements stamped
  at least ``delay`` earlier (lockstep runs stay deterministic);
* :class:`CorrectionSmoother`: the published pose eased towards the filter's after a correction;
* :func:`wheel_speed_sigma`, :func:`body_twist_covariance`: the odometry noise the node reports.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from omniguide_core.localization.ekf import PoseFilter
from omniguide_core.localization.ekf_config import PoseFilterConfig
from omniguide_core.localization.reading_schedule import _TIME_EPS
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.platform.kinematics import body_wheel_matrices, wrap_angle
from omniguide_core.platform.params import RobotParams

# --------------------------------------------------------------------------------------------
# The pose filter with a short history: measurements fused at their own stamps
# --------------------------------------------------------------------------------------------

# Wheel periods further apart than this are a gap (a link down, a node stalled), not a period or
# two lost: the speeds at its ends say nothing of the motion in it. Interpolating them over a
# 21 s outage put the estimate 2.4 m off (test_hosts_graph f); the encoders counted through it.
WHEEL_GAP_S = 0.1

@dataclass
class _Snapshot:
    t: float
    omega: np.ndarray
    state: np.ndarray             # PoseFilter.state: the pose, then any shadowing states
    covariance: np.ndarray
    grip_speeds: Optional[np.ndarray] = None     # set while a wheel slipped (PoseFilter.predict)
    angles: Optional[np.ndarray] = None          # the encoders' wheel angles [rad], when known
    gap_speeds: Optional[np.ndarray] = None      # the encoders' mean speeds over a gap before it


def _speeds_into(previous: _Snapshot, current: _Snapshot) -> tuple[np.ndarray, np.ndarray]:
    """The wheel speeds at the start and end of the prediction from ``previous`` to ``current``."""
    if current.gap_speeds is not None:
        return current.gap_speeds, current.gap_speeds
    return previous.omega, current.omega


@dataclass(order=True)
class _Pending:
    t: float
    order: int
    apply: Callable[[PoseFilter], bool] = field(compare=False)


class LaggedPoseFilter:
    """A :class:`PoseFilter` stepped once per wheel period, that fuses each measurement at its stamp.

    A measurement stamped s is held until the period with stamp >= s + ``delay_s``; then the filter
    returns to the last period at or before s (kept for ``history_s``), fuses it there and predicts
    forward again with the recorded wheel speeds. So the estimate at period t depends exactly on the
    measurements stamped <= t - delay_s, whatever order and latency they arrived with (provided they
    arrived within delay_s): a lockstep run repeats bit for bit. One that arrives after the period
    it was due at is still fused at its stamp, but the periods since went out without it: counted
    in ``late`` (a lockstep run with late measurements need not repeat). A measurement older than
    the history is dropped and counted in ``too_old``.

    A reset (initial pose) can be scheduled at a stamp: it takes effect at the first period at or
    after it, and measurements stamped before it are discarded. One scheduled after its period went
    out takes effect at the next period, counted in ``late_resets``: the estimates published in
    between had no reset, so a lockstep run with a late reset need not repeat either.
    """

    def __init__(self, pose_filter: PoseFilter, delay_s: float, history_s: float) -> None:
        if not (math.isfinite(delay_s) and delay_s >= 0.0 and math.isfinite(history_s) and history_s > delay_s):
            raise LocalizationError(f"need 0 <= delay_s < history_s, got {delay_s}, {history_s}")
        self.filter = pose_filter
        self.delay_s = float(delay_s)
        self.history_s = float(history_s)
        self._history: list[_Snapshot] = []
        self._pending: list[_Pending] = []
        self._count = 0
        self._scheduled_reset: Optional[tuple[float, np.ndarray, np.ndarray]] = None
        self.t_reset: Optional[float] = None
        self.too_old = 0
        self.late = 0
        self.late_resets = 0
        self.discarded_before_reset = 0
        self.replayed_periods = 0
        self.gaps = 0

    @property
    def t(self) -> Optional[float]:
        return self._history[-1].t if self._history else None

    @property
    def pose(self) -> np.ndarray:
        return self.filter.pose

    @property
    def covariance(self) -> np.ndarray:
        return self.filter.covariance

    def add(self, t: float, apply: Callable[[PoseFilter], bool]) -> None:
        """Queue a measurement stamped t; ``apply(filter)`` fuses it (e.g. update_position_fix)."""
        if not math.isfinite(t):
            raise LocalizationError(f"measurement stamp must be finite, got {t}")
        newest_reset = self._scheduled_reset[0] if self._scheduled_reset is not None else self.t_reset
        if newest_reset is not None and t < newest_reset - _TIME_EPS:
            self.discarded_before_reset += 1
            return
        if self.t is not None and t + self.delay_s <= self.t + _TIME_EPS:   # its period went out without it
            self.late += 1
        self._count += 1
        bisect.insort(self._pending, _Pending(float(t), self._count, apply))

    def schedule_reset(self, t: Optional[float], pose, covariance) -> None:
        """Reset to (pose, covariance) at the first period with stamp >= t (None: the next period)."""
        if t is not None and self.t is not None and t <= self.t + _TIME_EPS:
            self.late_resets += 1
        self._scheduled_reset = (-math.inf if t is None else float(t), np.asarray(pose, dtype=float),
                                 np.asarray(covariance, dtype=float))

    def reset_now(self, pose, covariance) -> None:
        """Reset at the last period (or at t = 0 before the first)."""
        t = self.t if self.t is not None else 0.0
        self._reset(t, pose, covariance)

    def _reset(self, t: float, pose, covariance) -> None:
        self.filter.reset(pose, covariance, t)
        self.t_reset = t
        last = self._history[-1] if self._history else None
        self._history = [_Snapshot(t, last.omega if last else np.zeros(4), *self.filter.state,
                                   angles=last.angles if last else None)]
        kept = [p for p in self._pending if p.t >= t - _TIME_EPS]
        self.discarded_before_reset += len(self._pending) - len(kept)
        self._pending = kept

    def step(self, t: float, omega, grip_speeds=None, angles=None) -> None:
        """One wheel period: predict to t with the previous and current wheel speeds (with
        ``grip_speeds`` while a wheel slips: PoseFilter.predict), apply a due reset, then fuse every
        measurement that is due. ``angles``: the encoders' wheel angles [rad] (unwrapped), if known:
        across a gap of more than WHEEL_GAP_S they give the mean speeds the robot moved with, which
        the prediction over the gap uses instead of the speeds at its ends (counted in ``gaps``)."""
        omega = np.asarray(omega, dtype=float)
        angles = None if angles is None else np.asarray(angles, dtype=float)
        current = _Snapshot(t, omega, *self.filter.state, grip_speeds,
                            angles if angles is not None and np.all(np.isfinite(angles)) else None)
        if self._history:
            last = self._history[-1]
            if t <= last.t:
                raise LocalizationError(f"wheel period stamps must increase: {t} after {last.t}")
            if t - last.t > WHEEL_GAP_S and last.angles is not None and current.angles is not None:
                current.gap_speeds = (current.angles - last.angles) / (t - last.t)
                self.gaps += 1
            self.filter.predict(*_speeds_into(last, current), t - last.t, grip_speeds)
        current.state, current.covariance = self.filter.state
        self._history.append(current)
        if self._scheduled_reset is not None and t + _TIME_EPS >= self._scheduled_reset[0]:
            _, pose, covariance = self._scheduled_reset
            self._scheduled_reset = None
            self._reset(t, pose, covariance)
        self._fuse_due(t)
        while len(self._history) > 1 and self._history[1].t <= t - self.history_s:
            self._history.pop(0)

    def _fuse_due(self, t: float) -> None:
        due_count = bisect.bisect_right([p.t for p in self._pending], t - self.delay_s + _TIME_EPS)
        if due_count == 0:
            return
        due, self._pending = self._pending[:due_count], self._pending[due_count:]
        times = [s.t for s in self._history]
        usable = [p for p in due if p.t >= times[0] - _TIME_EPS]
        self.too_old += len(due) - len(usable)
        if not usable:
            return
        start = max(0, bisect.bisect_right(times, usable[0].t + _TIME_EPS) - 1)
        snapshot = self._history[start]
        self.filter.restore_state(snapshot.state, snapshot.covariance)   # not reset: a refused reading must not restart the timeout
        queue = list(usable)
        slip_periods = self.filter.slip_periods           # a replayed period is no new slip period
        for i in range(start, len(self._history)):
            if i > start:
                previous, current = self._history[i - 1], self._history[i]
                self.filter.predict(*_speeds_into(previous, current), current.t - previous.t, current.grip_speeds)
                self.replayed_periods += 1
            next_t = self._history[i + 1].t if i + 1 < len(self._history) else math.inf
            while queue and queue[0].t < next_t - _TIME_EPS:
                queue.pop(0).apply(self.filter)
            self._history[i].state, self._history[i].covariance = self.filter.state
        self.filter.slip_periods = slip_periods


class CorrectionSmoother:
    """The pose to publish: the odometry increment every period, plus a first-order share of the
    gap to the filter's estimate, so measurement corrections arrive over ``time_constant_s``.

    The thesis's controller is stiff (k = 0.015 Nm/V: a 5 mm step in its feedback asks for tens of
    volts), so the EKF's steps at each ZigBee update would keep its voltages saturated. Here
    pose(k) = g(k) + (1 - exp(-dt / tau)) (x_hat(k) - g(k)), g(k) = the RK2 step (2.14) from pose(k-1)
    with this period's wheel speeds: continuous feedback, and the estimate itself unchanged (the gap
    decays to zero when the filter stops correcting). A reset jumps (the controller expects it).
    ``time_constant_s`` = 0 publishes the filter's estimate as is.
    """

    def __init__(self, params: RobotParams, time_constant_s: float) -> None:
        if not (math.isfinite(time_constant_s) and time_constant_s >= 0.0):
            raise LocalizationError(f"time_constant_s must be >= 0, got {time_constant_s}")
        self.params = params
        self.tau = float(time_constant_s)
        self.pose: Optional[np.ndarray] = None

    def reset(self, pose) -> None:
        self.pose = np.asarray(pose, dtype=float).copy()

    def step(self, estimate, omega_prev, omega_now, dt: float) -> np.ndarray:
        estimate = np.asarray(estimate, dtype=float)
        if self.pose is None or self.tau == 0.0 or dt <= 0.0:
            self.pose = estimate.copy()
            return self.pose.copy()
        from omniguide_core.localization.dead_reckoning import rk2_step
        predicted = rk2_step(self.pose, omega_prev, omega_now, dt, self.params)
        gap = estimate - predicted
        gap[2] = wrap_angle(gap[2])
        self.pose = predicted + (1.0 - math.exp(-dt / self.tau)) * gap
        self.pose[2] = wrap_angle(self.pose[2])
        return self.pose.copy()


def wheel_speed_sigma(omega, config: PoseFilterConfig) -> np.ndarray:
    """Per-wheel speed error std a + b |omega| [rad/s], the noise model of PoseFilterConfig."""
    return config.wheel_noise_floor + config.wheel_noise_slope * np.abs(np.asarray(omega, dtype=float))


def body_twist_covariance(omega, params: RobotParams, config: PoseFilterConfig) -> np.ndarray:
    """Covariance of the body twist r Q# omega (3x3) for independent wheel-speed errors."""
    J = params.wheel_radius * body_wheel_matrices(params.arrangement_angle, params.base_radius)[1]
    return (J * wheel_speed_sigma(omega, config) ** 2) @ J.T
