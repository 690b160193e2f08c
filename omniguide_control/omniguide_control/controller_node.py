"""omniguide_control controller: the adaptive backstepping law (3.43)/(3.49) as a node.

Steps once per control period, triggered by the feedback message for that period (the way the
thesis's 1 kHz ISR is triggered by the timer that latches the QEP counters), so the graph runs
the same in lockstep and in real time. A feedback message with the stamp already answered is a
simulator resend: the last command is published again, unchanged. After a stall of this node (an
overrun: a GC pause, a scheduler stall) only the newest queued feedback is answered; the periods
queued behind it have passed and are counted (skipped_backlog, missed_periods), not replayed.

Feedback: ``odom`` (/odom, dead reckoning from the bridge), ``fused`` (/odometry/filtered, the EKF),
or ``truth`` (/sim/ground_truth, for evaluation only). If feedback stops for longer than
``feedback_timeout_s`` (wall) the node commands 0 V and says so (counted: feedback_timeouts),
instead of driving on a stale pose.

Goals: a /goal_pose in frame 'map' replaces the trajectory at once; one in frame 'base_link' is
relative to the robot: it is composed with the feedback pose of the first period at or after its
stamp (a sender can schedule it in sim time) and executed from there.

Velocity mode: a geometry_msgs/TwistStamped on /cmd_vel (body frame vx, vy, wz, as ros2_controllers'
omni_wheel_drive_controller takes it) takes over from whatever is tracked (a scenario trajectory, a
goal or the held pose) at the next period, from that reference's pose and velocity, and is integrated
into the reference (omniguide_core.control.velocity_command.VelocityCommandReference) within goal_speed_mps and
goal_accel_mps2 (yaw: the same at the wheel rims, / base_radius), tracked by the same law. The
latest command counts. After ``cmd_vel_timeout_s`` (sim time, from the command's stamp; a zero stamp
is taken as its arrival) without a newer one the reference decelerates to rest within the limits
and the robot holds there; the trajectory it took over from does not resume. A /goal_pose ends the
velocity mode (the goal starts from the reference), a later /cmd_vel starts it again. Refused and
counted: a non-finite vx, vy or wz, a frame other than base_link (or unset), a stamp more than 1 s
ahead of the clock, negative, or already older than the timeout; a finite command beyond the limits
is clamped (direction kept) and counted. While waiting for the initial pose, /cmd_vel is ignored
(counted): the initialization commands its own move.

Initialization protocol (``wait_for_initial_pose``, set when the feedback is the fused estimate,
whose frame is arbitrary until the ZigBee initialization of 2.3.3.5 has run): hold position and
execute relative goals only, publishing neither /controller/state nor /controller/reference (the
feedback frame is not yet the map). At the first period at or after the stamp of the first
/localization/initial_pose (the EKF resets at that same period), the scenario trajectory starts,
with t0 = that stamp and waypoints/tours starting from the estimated pose. A later initial pose (a
re-initialization) makes the robot hold at its new estimated pose.
"""
from __future__ import annotations

import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import JointState

from omniguide_core.control.laws import PlatformState, Reference
from omniguide_core.control.trajectory import TrajectoryError
from omniguide_core.control.velocity_command import TwistLimits, VelocityCommandReference, command_expired, limit_twist
from omniguide_core.localization.initialization import compose_pose
from omniguide_core.node_params import CONTROLLER
from omniguide_core.platform.params import ControllerGains, RobotParams
from omniguide_core.scenario.assembly import (
    make_controller,
    make_goal_trajectory,
    make_trajectory,
    trajectory_from_estimated_start,
)
from omniguide_core.stamps import StampOrder, order_of
from omniguide_ros.convert import (
    MAX_SCHEDULE_LEAD_S,
    WHEEL_NAMES,
    RejectedMessage,
    StampGuard,
    checked_map_pose,
    checked_pose,
    clock_now_s,
    make_joint_state,
    make_odometry,
    odometry_to_state,
    pose_to_msg,
    sec_to_time,
    tally,
    time_to_sec,
)
from omniguide_ros.params import declare_and_read
from omniguide_ros.qos import LATCHED, LOOP_QOS_DEPTH, RELIABLE
from omniguide_ros.runtime import main_for, wall_timer

FEEDBACK_TOPICS = {"odom": "odom", "fused": "odometry/filtered", "truth": "sim/ground_truth"}
STATE_NAMES = ["error_x", "error_y", "error_theta", "beta_hat", "saturated", "lyapunov",
               "compute_us", "missed_periods", "rejected_feedback"]
SCHEMA = CONTROLLER
BACKLOG_SETTLE_S = 0.002   # after a stall, the middleware hands a backlog over in chunks about this far apart


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller")
        p = declare_and_read(self, SCHEMA)
        self.p = p
        self.base_frame = p["frame_prefix"] + "base_link"
        self.nominal = RobotParams.from_mapping({k: p[k] for k in RobotParams.__dataclass_fields__}, section="controller")
        self.gains = ControllerGains(kp=tuple(p["kp"]), k=tuple(p["k"]), gamma=p["gamma"], rate_hz=p["rate_hz"],
                                     beta_band=tuple(p["beta_band"]),
                                     adaptation_deadzone=p["adaptation_deadzone"])
        self.period = self.gains.period
        self.controller = make_controller(p["controller_type"], self.nominal, self.gains,
                                          voltage_limit=self.nominal.voltage_limit if p["saturation"] else None,
                                          beta_hat_initial_ratio=p["beta_hat_initial_ratio"])
        self.waiting_for_initial_pose = bool(p["wait_for_initial_pose"])
        self.trajectory = make_trajectory(p["scenario_file"]) if p["scenario_file"] and not self.waiting_for_initial_pose \
            else None
        self.pending_relative_goal: tuple[float, np.ndarray] | None = None   # (start stamp, goal in base_link)
        self.pending_initial_pose: tuple[float, np.ndarray] | None = None    # (stamp, estimated pose)
        self.trajectory_builder: TrajectoryBuilder | None = None
        self.t0: float | None = None            # stamp of the first feedback: trajectory time 0
        self.last_stamp: float | None = None
        self.stamps = StampGuard()
        self.last_command: JointState | None = None
        self.last_feedback_wall = time.monotonic()
        self.hold_pose: np.ndarray | None = None
        self.cmd_vel_limits = TwistLimits.from_planar(p["goal_speed_mps"], p["goal_accel_mps2"],
                                                      self.nominal.base_radius)
        self.velocity_mode: VelocityCommandReference | None = None
        self.pending_cmd_vel: tuple[np.ndarray, float] | None = None   # (limited body twist, stamp)
        self.timed_out = False
        self.counters = {"steps": 0, "missed_periods": 0, "rejected_feedback": 0, "duplicates": 0,
                         "time_jumps_back": 0}

        self.pub_cmd = self.create_publisher(JointState, "wheel_cmd", RELIABLE)
        self.pub_state = self.create_publisher(JointState, "controller/state", RELIABLE)
        self.pub_ref = self.create_publisher(Odometry, "controller/reference", RELIABLE)
        self.pub_path = self.create_publisher(Path, "controller/path", LATCHED)
        self.sub_feedback = self.create_subscription(Odometry, FEEDBACK_TOPICS[p["feedback"]], self.on_feedback,
                                                     RELIABLE)
        self.create_subscription(PoseStamped, "goal_pose", self.on_goal, 10)
        self.create_subscription(TwistStamped, "cmd_vel", self.on_cmd_vel, 10)
        if self.waiting_for_initial_pose:
            self.create_subscription(PoseWithCovarianceStamped, "localization/initial_pose", self.on_initial_pose,
                                     LATCHED)
        wall_timer(self, 0.05, self.watch_feedback)
        self.pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        wall_timer(self, 1.0, self.publish_diagnostics)
        self.get_logger().info(
            f"controller ready: {p['controller_type']} at {p['rate_hz']:g} Hz, feedback={p['feedback']} "
            f"({FEEDBACK_TOPICS[p['feedback']]}), K={list(self.gains.k)}, Kp={list(self.gains.kp)}, "
            f"saturation={'%g V' % self.nominal.voltage_limit if p['saturation'] else 'off (model mode)'}"
            + (", waiting for /localization/initial_pose" if self.waiting_for_initial_pose else ""))

    # -- reference --------------------------------------------------------------------------
    def reference_at(self, t: float, pose: np.ndarray) -> Reference:
        if self.pending_cmd_vel is not None:
            self.take_cmd_vel(t, pose)
        if self.velocity_mode is not None:
            timeouts = self.velocity_mode.timeouts
            sample = self.velocity_mode.advance(t)
            if self.velocity_mode.timeouts > timeouts:
                tally(self.counters, "cmd_vel_timeouts")
                self.get_logger().info(f"/cmd_vel silent for {self.p['cmd_vel_timeout_s']:g} s at t={t:.2f} s: "
                                       f"stopping")
            return Reference(sample.pose, sample.velocity, sample.acceleration)
        return self.planned_reference(t, pose)

    def planned_reference(self, t: float, pose: np.ndarray) -> Reference:
        """The trajectory's reference at ``t``, or the held pose."""
        if self.trajectory is None:
            if self.hold_pose is None:
                self.hold_pose = pose.copy()
            return Reference(self.hold_pose, np.zeros(3), np.zeros(3))
        sample = self.trajectory.sample(t - self.t0)
        return Reference(sample.pose, sample.velocity, sample.acceleration)

    def on_goal(self, msg: PoseStamped) -> None:
        # The stamp of a goal in the map does not matter (RViz stamps wall time); one in base_link
        # starts at the first period at or after it, so a sender can schedule it.
        try:
            goal = checked_pose(msg.pose, "/goal_pose")
            if msg.header.frame_id not in ("map", "", self.base_frame):   # no tf here: other frames cannot be used
                raise RejectedMessage(f"/goal_pose in frame '{msg.header.frame_id}', not 'map' or '{self.base_frame}'")
        except RejectedMessage as exc:
            tally(self.counters, "rejected_goals")
            self.get_logger().warn(f"rejected: {exc}", throttle_duration_sec=1.0)
            return
        if msg.header.frame_id == self.base_frame:
            self.pending_relative_goal = (time_to_sec(msg.header.stamp), goal)
            return
        if self.waiting_for_initial_pose:
            self.get_logger().warn("goal in the map ignored: no initial pose yet (relative goals only)")
            return
        if self.last_stamp is None or self.t0 is None:
            self.get_logger().warn("goal ignored: no feedback yet")
            return
        self.pending_cmd_vel = None    # older than this goal
        start = self.reference_at(self.last_stamp, self.hold_pose if self.hold_pose is not None else goal).pose
        self.end_velocity_mode()
        self.trajectory = make_goal_trajectory(start, goal, start_time=self.last_stamp - self.t0,
                                               speed_limit=self.p["goal_speed_mps"],
                                               accel_limit=self.p["goal_accel_mps2"])
        self.get_logger().info(f"new goal {np.round(goal, 3).tolist()}: {self.trajectory.duration:.1f} s move")
        self.publish_path()

    def start_relative_goal(self, stamp: float, pose: np.ndarray) -> None:
        """The pending base_link goal, composed with this period's feedback pose, from here."""
        relative = self.pending_relative_goal[1]
        self.pending_relative_goal = None
        goal = compose_pose(pose, relative)
        start = self.reference_at(stamp, pose).pose
        self.end_velocity_mode()
        self.trajectory = make_goal_trajectory(start, goal, start_time=stamp - self.t0,
                                               speed_limit=self.p["goal_speed_mps"],
                                               accel_limit=self.p["goal_accel_mps2"])
        self.get_logger().info(f"relative goal {np.round(relative, 3).tolist()} -> {np.round(goal, 3).tolist()}: "
                               f"{self.trajectory.duration - (stamp - self.t0):.1f} s move")
        self.publish_path()

    def on_cmd_vel(self, msg: TwistStamped) -> None:
        # Converted and checked here, integrated at the next period (reference_at).
        try:
            if msg.header.frame_id not in ("", self.base_frame):
                raise RejectedMessage(f"/cmd_vel in frame '{msg.header.frame_id}', not '{self.base_frame}'")
            twist, clamped = limit_twist([msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z],
                                         self.cmd_vel_limits)
        except (RejectedMessage, TrajectoryError) as exc:
            tally(self.counters, "rejected_cmd_vel")
            self.get_logger().warn(f"rejected /cmd_vel: {exc}", throttle_duration_sec=1.0)
            return
        now = clock_now_s(self)
        stamp = time_to_sec(msg.header.stamp)
        if msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0:
            stamp = now        # as omni_wheel_drive_controller: an unstamped command is stamped on arrival
        try:
            self.stamps.check("/cmd_vel", stamp, now)
            if command_expired(stamp, now, self.p["cmd_vel_timeout_s"]):
                raise RejectedMessage(f"stamp {stamp:.9g} s is older than cmd_vel_timeout_s "
                                      f"({now - stamp:.6g} s before the clock)")
        except RejectedMessage as exc:
            tally(self.counters, "rejected_cmd_vel_stamps")
            self.get_logger().warn(f"rejected /cmd_vel: {exc}", throttle_duration_sec=1.0)
            return
        if clamped:
            tally(self.counters, "clamped_cmd_vel")
            self.get_logger().warn(f"/cmd_vel beyond the limits ({self.cmd_vel_limits.speed_mps:g} m/s, "
                                   f"{self.cmd_vel_limits.yaw_rate_radps:.3g} rad/s): clamped to "
                                   f"{np.round(twist, 4).tolist()}", throttle_duration_sec=1.0)
        if self.waiting_for_initial_pose:
            tally(self.counters, "ignored_cmd_vel")
            self.get_logger().warn("/cmd_vel ignored: no initial pose yet", throttle_duration_sec=1.0)
            return
        tally(self.counters, "cmd_vel")
        self.pending_cmd_vel = (twist, stamp)

    def take_cmd_vel(self, stamp: float, pose: np.ndarray) -> None:
        """The pending /cmd_vel into the velocity mode, started at this period from the tracked reference."""
        twist, command_stamp = self.pending_cmd_vel
        self.pending_cmd_vel = None
        if self.velocity_mode is None:
            start = self.planned_reference(stamp, pose)
            self.velocity_mode = VelocityCommandReference(start, stamp, self.cmd_vel_limits,
                                                          self.p["cmd_vel_timeout_s"])
            self.trajectory = None
            self.hold_pose = None
            self.get_logger().info(f"/cmd_vel at t={stamp:.2f} s: velocity mode from "
                                   f"{np.round(start.pose, 3).tolist()}")
        self.velocity_mode.command(twist, command_stamp)

    def end_velocity_mode(self) -> None:
        self.velocity_mode = None
        self.pending_cmd_vel = None

    def on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        try:   # what the EKF refuses too: the two must start from the same initial poses
            pose, _ = checked_map_pose(msg, "/localization/initial_pose")
        except RejectedMessage as exc:
            tally(self.counters, "rejected_initial_poses")
            self.get_logger().warn(f"rejected: {exc}", throttle_duration_sec=1.0)
            return
        try:   # it starts the scenario at its stamp: one far ahead would hold the robot until then
            stamp = self.stamps.check("/localization/initial_pose", time_to_sec(msg.header.stamp), clock_now_s(self),
                                      MAX_SCHEDULE_LEAD_S)
        except RejectedMessage as exc:
            tally(self.counters, "rejected_initial_pose_stamps")
            self.get_logger().warn(f"rejected: /localization/initial_pose {exc}", throttle_duration_sec=1.0)
            return
        self.pending_initial_pose = (stamp, pose)
        if self.waiting_for_initial_pose and self.p["scenario_file"]:
            # Planning a waypoint route takes seconds: start now, the message comes ahead of its stamp.
            self.trajectory_builder = TrajectoryBuilder(self.p["scenario_file"], pose)

    def apply_initial_pose(self, stamp: float, pose: np.ndarray) -> None:
        """Start the scenario (first initial pose) or hold (a re-initialization), at this period:
        the first at or after the message's stamp, where the EKF resets to the same pose."""
        t_init, estimate = self.pending_initial_pose
        self.pending_initial_pose = None
        self.pending_relative_goal = None
        self.end_velocity_mode()
        if np.hypot(*(pose[:2] - estimate[:2])) > self.p["initial_pose_match_m"]:
            self.get_logger().warn(f"feedback {np.round(pose, 3).tolist()} is not the initial pose "
                                   f"{np.round(estimate, 3).tolist()}: has the EKF not reset to it?")
        if self.waiting_for_initial_pose:
            self.waiting_for_initial_pose = False
            self.t0 = t_init
            builder, self.trajectory_builder = self.trajectory_builder, None
            self.trajectory = builder.result() if builder is not None else None   # waits if still planning
            self.last_feedback_wall = time.monotonic()    # the wait was ours, not the feedback's
            self.hold_pose = None if self.trajectory is not None else estimate.copy()
            self.get_logger().info(f"initial pose at t={t_init:.2f} s: ({estimate[0]:.3f}, {estimate[1]:.3f}, "
                                   f"{np.degrees(estimate[2]):.1f} deg): scenario trajectory starts")
        else:
            self.trajectory = None
            self.hold_pose = estimate.copy()
            self.get_logger().info(f"re-initialized at t={stamp:.2f} s: holding at {np.round(estimate, 3).tolist()}")
        self.publish_path()

    def publish_path(self) -> None:
        if self.trajectory is None or self.t0 is None:
            return
        path = Path()
        path.header.frame_id = "map"
        path.header.stamp = sec_to_time(self.last_stamp or 0.0)
        horizon = self.trajectory.duration if np.isfinite(self.trajectory.duration) else 120.0
        for t in np.linspace(0.0, horizon, self.p["path_points"]):
            ps = PoseStamped()
            ps.header.frame_id = "map"
            ps.header.stamp = sec_to_time(self.t0 + t)
            ps.pose = pose_to_msg(self.trajectory.sample(t).pose)
            path.poses.append(ps)
        self.pub_path.publish(path)

    # -- the control step -------------------------------------------------------------------
    def on_feedback(self, msg: Odometry) -> None:
        # After a stall of this node (a GC pause, a scheduler stall: an overrun) the periods it
        # missed are queued behind this message. Their time has passed: answering each would send
        # the plant a burst of stale commands. Every message is checked and counted; only the
        # newest is answered, and the skipped periods count as missed.
        states = [s for s in map(self.checked_feedback, [msg, *self.queued_feedback()]) if s is not None]
        if not states:
            return
        newest = states[-1]
        for stamp, _, _ in states[:-1]:
            if stamp != newest[0]:
                self.count_superseded(stamp)
        self.answer_feedback(*newest)

    def queued_feedback(self) -> list[Odometry]:
        """The feedback messages queued behind the one being handled. A backlog reaches the reader
        in chunks after a stall, so once one is found, wait briefly for the rest."""
        queued: list[Odometry] = []
        while len(queued) < LOOP_QOS_DEPTH and (more := self.take_feedback()):
            queued += more
            time.sleep(BACKLOG_SETTLE_S)
        return queued

    def take_feedback(self) -> list[Odometry]:
        """Every feedback message the reader holds, taken as the executor would take them (rclpy has
        no public call for it)."""
        taken: list[Odometry] = []
        with self.sub_feedback.handle:
            while len(taken) < LOOP_QOS_DEPTH and (info := self.sub_feedback.handle.take_message(Odometry, False)):
                taken.append(info[0])
        return taken

    def checked_feedback(self, msg: Odometry) -> tuple[float, np.ndarray, np.ndarray] | None:
        try:
            stamp, pose, velocity = odometry_to_state(msg)
        except RejectedMessage as exc:
            self.counters["rejected_feedback"] += 1
            self.get_logger().warn(f"rejected feedback: {exc}", throttle_duration_sec=1.0)
            return None
        try:   # a period far ahead would make every later one look late: no command for them
            self.stamps.check("feedback", stamp, clock_now_s(self))
        except RejectedMessage as exc:
            tally(self.counters, "rejected_feedback_stamps")
            self.get_logger().warn(f"rejected feedback: {exc}", throttle_duration_sec=1.0)
            return None
        return stamp, pose, velocity

    def count_superseded(self, stamp: float) -> None:
        """A checked feedback message with a newer one behind it: late, or a skipped period."""
        order = order_of(stamp, self.last_stamp, self.p["time_jump_back_s"])
        if order is StampOrder.LATE:
            tally(self.counters, "late_feedback")
        elif order is not StampOrder.RESEND:
            tally(self.counters, "skipped_backlog")

    def answer_feedback(self, stamp: float, pose: np.ndarray, velocity: np.ndarray) -> None:
        self.last_feedback_wall = time.monotonic()
        self.timed_out = False
        if order_of(stamp, self.last_stamp, self.p["time_jump_back_s"]) is StampOrder.JUMP_BACK:
            self.counters["time_jumps_back"] += 1
            self.get_logger().warn(f"time jumped back from {self.last_stamp:.3f} s to {stamp:.3f} s "
                                   f"(a restarted simulator or bag): the trajectory starts over")
            self.last_stamp = self.t0 = None
            self.end_velocity_mode()
        if self.last_stamp is not None and stamp <= self.last_stamp + 0.5 * self.period:
            if stamp == self.last_stamp and self.last_command is not None:
                self.counters["duplicates"] += 1
                self.pub_cmd.publish(self.last_command)  # a resend of this period: same answer
            elif stamp < self.last_stamp:
                tally(self.counters, "late_feedback")
            return
        if self.t0 is None:
            self.t0 = stamp
            self.publish_path()
        elif stamp - self.last_stamp > 1.5 * self.period:
            self.counters["missed_periods"] += int(round((stamp - self.last_stamp) / self.period)) - 1
        self.last_stamp = stamp
        if self.pending_initial_pose is not None and stamp >= self.pending_initial_pose[0] - 1e-6:
            self.apply_initial_pose(stamp, pose)
        if self.pending_relative_goal is not None and stamp >= self.pending_relative_goal[0] - 1e-6:
            self.start_relative_goal(stamp, pose)
        self.step(stamp, pose, velocity)

    def step(self, stamp: float, pose: np.ndarray, velocity: np.ndarray) -> None:
        reference = self.reference_at(stamp, pose)
        began = time.perf_counter()
        out = self.controller.step(PlatformState(pose, velocity), reference, self.period)
        compute_us = (time.perf_counter() - began) * 1e6
        self.counters["steps"] += 1
        ros_stamp = sec_to_time(stamp)
        self.last_command = make_joint_state(ros_stamp, self.base_frame, WHEEL_NAMES, effort=out.voltage)
        self.pub_cmd.publish(self.last_command)
        if self.waiting_for_initial_pose:
            return    # the feedback frame is not the map yet: nothing to evaluate
        self.pub_ref.publish(make_odometry(ros_stamp, "map", self.base_frame + "_reference", reference.pose, reference.velocity))
        values = [*out.tracking_error, out.beta_hat, float(out.saturated), out.lyapunov, compute_us,
                  self.counters["missed_periods"], self.counters["rejected_feedback"]]
        self.pub_state.publish(make_joint_state(ros_stamp, "", STATE_NAMES, position=values))

    def publish_diagnostics(self) -> None:
        status = DiagnosticStatus(name="omniguide_control: controller", hardware_id="controller")
        status.level = DiagnosticStatus.WARN if self.timed_out else DiagnosticStatus.OK
        status.message = "feedback timeout: commanding 0 V" if self.timed_out else "ok"
        status.values = [KeyValue(key=k, value=str(v)) for k, v in self.counters.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)

    def watch_feedback(self) -> None:
        if self.last_stamp is None or self.timed_out:
            return
        if time.monotonic() - self.last_feedback_wall > self.p["feedback_timeout_s"]:
            self.timed_out = True
            tally(self.counters, "feedback_timeouts")
            self.get_logger().error(f"feedback {FEEDBACK_TOPICS[self.p['feedback']]} silent for more than "
                                    f"{self.p['feedback_timeout_s']} s: commanding 0 V")
            self.last_command = make_joint_state(sec_to_time(self.last_stamp), self.base_frame, WHEEL_NAMES,
                                                 effort=np.zeros(4))
            self.pub_cmd.publish(self.last_command)


class TrajectoryBuilder:
    """The scenario trajectory from an estimated start, planned on a worker thread."""

    def __init__(self, scenario_file: str, start_pose: np.ndarray) -> None:
        self._result = None
        self._error: Exception | None = None
        self._thread = threading.Thread(target=self._run, args=(scenario_file, start_pose.copy()), daemon=True)
        self._thread.start()

    def _run(self, scenario_file: str, start_pose: np.ndarray) -> None:
        try:
            self._result = trajectory_from_estimated_start(scenario_file, start_pose)
        except Exception as exc:   # reported by result(), in the node's thread
            self._error = exc

    def result(self):
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._result


main = main_for(ControllerNode)
