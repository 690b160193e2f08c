"""Pose initialization, Steps 1-5 of Section 2.3.3.5, as the localizer node runs it. ROS-free.

* :func:`heading_from_straight_move`: the heading from the fixes along a straight move (2.6)-(2.8),
  as a total-least-squares line (erratum 8);
* :class:`PoseInitializer`: Steps 1-5 as a state machine (collect, move, collect, heading);
* :class:`InitSequencer`: the initializer with the straight move scheduled on the sim-time axis
  (:class:`GoalEvent`, :class:`InitDone`, :class:`InitFailed`), :func:`initialization_time_bound`
  (how long it may take) and :func:`check_init_move` (a sanity check of the move it saw);
* :data:`INITIALIZATION_STD`: the pose uncertainty the initialization hands the EKF.

The Gauss-Newton refinement over every reading of the sequence is
:mod:`omniguide_core.localization.pose_refinement`'s.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from omniguide_core.control.waypoints import minimum_jerk_duration
from omniguide_core.localization.fixes import PositionFix, least_squares_position
from omniguide_core.localization.pose_refinement import RefinedPose, refine_initial_pose
from omniguide_core.localization.radio import (
    MIN_RSSI_SIGMA_DB,
    ReaderCalibration,
    average_rssi,
    averaged_rssi_sigma,
    distance_from_rssi,
    distance_sigma_from_rssi,
)
from omniguide_core.localization.reading_schedule import _TIME_EPS
from omniguide_core.localization.validation import LocalizationError, finite_array, finite_scalar
from omniguide_core.platform.kinematics import wrap_angle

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
    P = finite_array("fixes", fixes, "an (n, 2) array of positions", 2)
    direction_body = finite_scalar("body_direction_rad", body_direction_rad)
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
        C = finite_array("fix_covariances", fix_covariances, "an (n, 2, 2) array", 3)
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
    calibration residual (floored at ``MIN_RSSI_SIGMA_DB``). ``static_db`` and ``correlation_m``, the
    site's static shadowing field (0: none): its std, which averaging at one spot does not shrink
    (:func:`averaged_rssi_sigma`), and its correlation distance (for the refinement, InitSequencer).
    """

    def __init__(self, readers, calibrations: Sequence[ReaderCalibration], tag_height: float,
                 n_samples: int = 20, move_distance: float = 1.0, move_body_direction: float = 0.0,
                 moving_window: Optional[int] = None, collect_timeout: float = 10.0,
                 sigma_db: Optional[float] = None, static_db: float = 0.0, correlation_m: float = 0.0) -> None:
        T = finite_array("readers", readers, "an (m, 3) array", 2)
        if T.shape[1] != 3 or T.shape[0] < 3:
            raise LocalizationError(f"readers must be (m >= 3, 3), got shape {T.shape}")
        if len(calibrations) != T.shape[0]:
            raise LocalizationError(f"{T.shape[0]} readers but {len(calibrations)} calibrations")
        if n_samples < 1 or (moving_window is not None and moving_window < 1):
            raise LocalizationError("n_samples and moving_window must be >= 1")
        if finite_scalar("move_distance", move_distance) <= 0.0:
            raise LocalizationError(f"move_distance must be > 0, got {move_distance}")
        self.readers = T
        self.calibrations = list(calibrations)
        self.tag_height = finite_scalar("tag_height", tag_height)
        self.n_samples = int(n_samples)
        self.moving_window = moving_window
        self.collect_timeout = finite_scalar("collect_timeout", collect_timeout)
        self.request = MoveRequest(finite_scalar("move_body_direction", move_body_direction),
                                   float(move_distance))
        self.sigma_db = np.array([max(MIN_RSSI_SIGMA_DB, c.residual_rms_db) if sigma_db is None
                                  else float(sigma_db) for c in self.calibrations])
        self.static_db = finite_scalar("static_db", static_db)
        self.correlation_m = finite_scalar("correlation_m", correlation_m)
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
        t = finite_scalar("t", t)
        idle = self.state in (InitState.AWAITING_MOVE, InitState.DONE) or (
            self.state is InitState.MOVING and self.moving_window is None)
        if idle or rssi is None:
            return
        self._window.samples[reader_index].append(finite_scalar("rssi", rssi))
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
                                                   averaged_rssi_sigma(self.sigma_db[i], len(samples), self.static_db)))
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


# [m, m, rad]: the std a ZigBee pose initialization (2.3.3.5) leaves, where a run on the core starts
# its filter without running one (runner's fused loop, fault_injection, the localization benchmark)
INITIALIZATION_STD = (0.05, 0.05, math.radians(2.0))


# --------------------------------------------------------------------------------------------
# Pose initialization (2.3.3.5) on the sim-time axis
# --------------------------------------------------------------------------------------------

def move_duration(request: MoveRequest, speed_limit: float, accel_limit: float) -> float:
    """How long the controller's rest-to-rest goal move takes (the one its /goal_pose builds)."""
    return minimum_jerk_duration(request.distance, speed_limit, accel_limit)


def relative_goal(request: MoveRequest) -> np.ndarray:
    """The move as a goal in the robot's own frame: (dx, dy, dtheta = 0)."""
    return np.array([request.distance * math.cos(request.body_direction),
                     request.distance * math.sin(request.body_direction), 0.0])


def compose_pose(pose: Sequence[float], relative: Sequence[float]) -> np.ndarray:
    """pose (+) relative in SE(2): a goal given in the robot's frame, expressed in the world."""
    x, y, theta = (float(v) for v in pose)
    dx, dy, dtheta = (float(v) for v in relative)
    c, s = math.cos(theta), math.sin(theta)
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy, wrap_angle(theta + dtheta)])


def initialization_time_bound(n_samples: int, rate_hz: float, request: MoveRequest, speed_limit: float,
                              accel_limit: float, goal_lead_s: float, settle_s: float,
                              collect_timeout_s: float) -> float:
    """Upper bound on the sim time Steps 1-5 take: two standing windows, the lead before the move,
    the move and the settling after it. A window needs n_samples / rate (25 % more for dropouts, one
    period for the stagger), or closes at its collect timeout when a reader stays silent."""
    window = max(1.25 * n_samples / rate_hz + 1.0 / rate_hz, collect_timeout_s)
    return 2.0 * window + goal_lead_s + move_duration(request, speed_limit, accel_limit) + settle_s


def check_init_move(result: PoseInitResult, request: MoveRequest, k_sigma: float = 4.0) -> None:
    """Refuse an initialization whose fixes did not see the commanded move.

    The start and end fixes must be ``request.distance`` apart along the fitted line within
    k_sigma of their combined along-line std (a robot that did not move, or moved elsewhere, fails:
    its heading would be noise). Raises LocalizationError naming the numbers.
    """
    displacement = result.end_fix.xy - result.start_fix.xy
    u = np.array([math.cos(result.heading_fix.heading + request.body_direction),
                  math.sin(result.heading_fix.heading + request.body_direction)])
    along = float(displacement @ u)
    sigma = math.sqrt(float(u @ (result.start_fix.covariance + result.end_fix.covariance) @ u))
    if abs(along - request.distance) > k_sigma * sigma:
        raise LocalizationError(f"initialization saw a move of {along:.2f} m along the fitted line, "
                                f"commanded {request.distance:.2f} m (+-{k_sigma:g} x {sigma:.2f} m): "
                                "did the robot move?")


@dataclass(frozen=True)
class GoalEvent:
    """Command the move: a goal ``relative`` to the robot, to start at sim time ``t_start``."""

    t_start: float
    relative: np.ndarray
    duration: float


@dataclass(frozen=True)
class InitDone:
    """Steps 1-5 finished: the thesis's result and, when refinement ran, the refined pose (what to
    publish). ``pose``/``covariance`` are the ones to use; ``refine_error`` says why refinement did
    not run, if it did not. ``t_ready``: the stamp the pose was complete at, a function of the
    stamps alone (the last reading's, or, when the odometry never came, the stamp of the reading
    that gave up on it), never of which topic's message happened to arrive first."""

    result: PoseInitResult
    refined: Optional["RefinedPose"]
    t_ready: float
    refine_error: Optional[str] = None

    @property
    def pose(self) -> np.ndarray:
        return self.refined.pose if self.refined is not None else self.result.pose

    @property
    def covariance(self) -> np.ndarray:
        return self.refined.covariance if self.refined is not None else self.result.covariance


@dataclass(frozen=True)
class InitFailed:
    reason: str


class InitSequencer:
    """Steps 1-5 of 2.3.3.5 with the move scheduled in sim time: the fix at the start, a
    :class:`GoalEvent` ``goal_lead_s`` later, the end window once the move (its known duration) and
    ``settle_s`` have passed, then :class:`InitDone` or :class:`InitFailed`. Feed every stamp's
    readings with :meth:`add` (and, to refine, the odometry with :meth:`add_odometry`); time is the
    stamps, so the sequence repeats exactly.

    With ``refine`` the result waits for the odometry to reach the end of the last window, then
    :func:`refine_initial_pose` runs on every reading since :meth:`start` (with the initializer's
    ``static_db`` and ``correlation_m``, the site's static field, when both are set); if no odometry comes within
    ``odometry_wait_s`` of readings, the thesis's result is returned unrefined (and says why).

    Feed the odometry before :meth:`start` too: the last ``odometry_history_s`` are kept, and
    :meth:`start` takes those from ``odometry_lead_s`` before its stamp. Two topics arrive in an
    order the scheduler picks; this way the odometry a refinement uses is fixed by the stamps alone,
    and a lockstep run repeats on a busy machine as on a quiet one. For the same reason
    ``odometry_wait_s`` is long: a node behind on both topics takes one message of each per turn,
    and a reading message spans many more stamps than an odometry one, so the readings run ahead.
    """

    def __init__(self, initializer: PoseInitializer, speed_limit: float, accel_limit: float,
                 goal_lead_s: float, settle_s: float, refine: bool = False, sigma_db=None,
                 odometry_wait_s: float = 10.0, gate_sigma: float = 3.0, odometry_history_s: float = 10.0,
                 odometry_lead_s: float = 0.1) -> None:
        self.initializer = initializer
        self.request = initializer.request
        self.duration = move_duration(self.request, speed_limit, accel_limit)
        self.goal_lead_s = float(goal_lead_s)
        self.settle_s = float(settle_s)
        self.refine = bool(refine)
        self.sigma_db = initializer.sigma_db if sigma_db is None else np.asarray(sigma_db, dtype=float)
        self.odometry_wait_s = float(odometry_wait_s)
        self.gate_sigma = float(gate_sigma)
        self.odometry_history_s = float(odometry_history_s)
        self.odometry_lead_s = float(odometry_lead_s)
        if not 0.0 <= self.odometry_lead_s < self.odometry_history_s:
            raise ValueError("need 0 <= odometry_lead_s < odometry_history_s")
        self.active = False
        self.t_move_end: Optional[float] = None
        self._result: Optional[PoseInitResult] = None
        self.readings: list[tuple[float, int, float]] = []
        self.odometry: list[tuple[float, np.ndarray]] = []

    def start(self, t: float) -> None:
        self.initializer.reset(t)
        self.active = True
        self.t_move_end = None
        self._result = None
        self.readings = []
        self.odometry = [(s, pose) for s, pose in self.odometry if s >= t - self.odometry_lead_s - _TIME_EPS]

    def add_odometry(self, t: float, pose) -> list:
        """An odometry pose (any fixed frame) at stamp t; may complete a waiting refinement. Before
        :meth:`start` it is kept for ``odometry_history_s``."""
        if not self.odometry or t > self.odometry[-1][0] + _TIME_EPS:
            self.odometry.append((float(t), np.asarray(pose, dtype=float).copy()))
        if not self.active:
            while self.odometry[0][0] < t - self.odometry_history_s:
                self.odometry.pop(0)
            return []
        if self._result is not None and t + _TIME_EPS >= self._result.t:
            return [self._finish()]
        return []

    def add(self, t: float, readings: Sequence[tuple[int, float]]) -> list:
        if not self.active:
            return []
        if self._result is not None:        # waiting for the odometry to catch up
            if t - self._result.t >= self.odometry_wait_s:
                return [self._finish(no_odometry_at=t)]
            return []
        events: list = []
        init = self.initializer
        if init.state is InitState.MOVING and t + _TIME_EPS >= self.t_move_end:
            init.finish_move(t)
        self.readings.extend((float(t), int(i), float(r)) for i, r in readings)
        try:
            for reader, rssi in readings:
                init.add_rssi(t, reader, rssi)
        except LocalizationError as exc:   # a degenerate window: start over rather than guess
            self.start(t)
            return [InitFailed(f"fix failed: {exc}")]
        if init.move_request is not None:
            t_start = t + self.goal_lead_s
            init.start_move(t_start)
            self.t_move_end = t_start + self.duration + self.settle_s
            events.append(GoalEvent(t_start, relative_goal(self.request), self.duration))
        elif init.result is not None:
            try:
                check_init_move(init.result, self.request)
            except LocalizationError as exc:
                self.active = False
                return events + [InitFailed(str(exc))]
            self._result = init.result
            if not self.refine:
                events.append(self._finish())
            elif self.odometry and self.odometry[-1][0] + _TIME_EPS >= self._result.t:
                events.append(self._finish())
        return events

    def _finish(self, no_odometry_at: Optional[float] = None) -> InitDone:
        result, self._result = self._result, None
        self.active = False
        if not self.refine:
            return InitDone(result, None, result.t)
        if no_odometry_at is not None:
            return InitDone(result, None, no_odometry_at,
                            f"no odometry up to t={result.t:.2f} s: thesis result unrefined")
        try:
            t_odom = np.array([t for t, _ in self.odometry])
            poses = np.array([p for _, p in self.odometry])
            reading = np.array(self.readings)
            refined = refine_initial_pose(result.pose, result.t, t_odom, poses, reading[:, 0],
                                          reading[:, 1].astype(int), reading[:, 2], self.initializer.readers,
                                          self.initializer.calibrations, self.sigma_db,
                                          self.initializer.tag_height, gate_sigma=self.gate_sigma,
                                          static_db=self.initializer.static_db,
                                          correlation_m=self.initializer.correlation_m)
        except LocalizationError as exc:
            return InitDone(result, None, result.t, f"refinement failed: {exc}")
        return InitDone(result, refined, result.t)
