"""omniguide_localization localizer: ZigBee position fixes and the global pose initialization (2.3.3).

Fixes: consecutive windows of ``window_size`` readings per reader are averaged (2.9), turned into
ranges with the calibrated (A_i, n_i) (2.10) and solved by least squares (2.5)
(:class:`omniguide_core.localization.fixes.FixWindow`); each fix goes out on /zigbee/pose as
PoseWithCovarianceStamped (map, stamped at the mean time of its readings, covariance from the
geometry and the residual, yaw variance huge: a fix has no heading).

Initialization (2.3.3.5), at start (``auto_initialize``) and on the /localizer/initialize service:
stand still for ``init_samples`` readings per reader, command a straight move of
``init_move_distance_m`` THROUGH THE CONTROLLER (a /goal_pose in frame 'base_link', i.e. relative to
the robot, stamped with the sim time it should start), wait for it (its known duration plus
``init_settle_s``), stand still again, heading from the fixes and the commanded direction; with
``init_refine`` every reading of the procedure and the /odom motion refine that pose
(:func:`omniguide_core.localization.pose_refinement.refine_initial_pose`). The result goes out on
/localization/initial_pose (latched), stamped ``init_publish_lead_s`` after the last reading so that
the EKF and the controller both act on it at that same sim-time period.

Bad input never makes a pose: malformed messages, unknown reader ids, readings away from their
reader, NaN, fewer than three readers, collinear geometry, a move the fixes did not see are all
counted by reason and reported on /diagnostics.

A fleet: topic names are relative (``-r __ns:=/robot_1`` moves them) but /zigbee/rssi, the floor's
one reader network; a message of a tag other than ``tag_id`` is another robot's, ignored and
counted (other_tag_messages), not a rejection. The goal's frame is frame_prefix + base_link.
"""
from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import PointCloud
from std_srvs.srv import Trigger

from omniguide_core.localization.fixes import FixWindow, TooFewReadersError
from omniguide_core.localization.initialization import GoalEvent, InitDone, InitFailed, InitSequencer, PoseInitializer
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.node_params import LOCALIZER
from omniguide_ros.convert import (
    RejectedMessage,
    StampGuard,
    clock_now_s,
    odometry_to_state,
    pose_to_msg,
    sec_to_time,
    time_to_sec,
)
from omniguide_ros.params import declare_and_read
from omniguide_ros.runtime import ConfigError, main_for, wall_timer

from .common import (
    DIAGNOSTICS_TOPIC,
    ERROR,
    FIX_TOPIC,
    INITIAL_POSE_TOPIC,
    LATCHED,
    OK,
    RELIABLE,
    RSSI_TOPIC,
    WARN,
    Layout,
    add_counts,
    make_diagnostics,
    make_fix_message,
    make_pose_with_covariance,
    parse_rssi_cloud,
    rssi_cloud_tag,
)

SCHEMA = LOCALIZER
NODE_NAME = "omniguide_localization: localizer"


class LocalizerNode(Node):
    def __init__(self) -> None:
        super().__init__("localizer")
        p = declare_and_read(self, SCHEMA)
        self.p = p
        self.counters: dict[str, int] = {"messages": 0, "readings": 0, "fixes": 0, "init_attempts": 0,
                                         "init_done": 0, "init_failed": 0, "other_tag_messages": 0}
        # frame_prefix: robot.yaml's (FRAME_NAMES), "" = the single robot's frames
        self.base_frame = p["frame_prefix"] + "base_link"
        self.rejected: dict[str, int] = {}
        self.no_fix: dict[str, int] = {}
        if not p["enabled"]:
            self.get_logger().info("localizer disabled (enabled: false)")
            return
        self.layout = Layout(p)
        try:
            self.window = FixWindow(self.layout.readers, self.layout.calibrations, self.layout.tag_height,
                                    p["window_size"], p["window_max_span_s"], self.layout.sigma_db,
                                    static_db=self.layout.static_db)
            self.sequencer = self._make_sequencer() if len(self.layout.readers) >= 3 else None
        except LocalizationError as exc:
            raise ConfigError(str(exc)) from exc
        self.last_stamp: float | None = None
        self.stamps = StampGuard()
        self.start_requested = p["auto_initialize"] and self.sequencer is not None
        self.attempts_left = p["init_max_attempts"]
        self.state = "idle"
        self.last_problem = ""
        self.last_fix: tuple | None = None
        self.last_init: dict | None = None

        self.pub_fix = self.create_publisher(PoseWithCovarianceStamped, FIX_TOPIC, RELIABLE)
        self.pub_goal = self.create_publisher(PoseStamped, "goal_pose", RELIABLE)
        self.pub_initial = self.create_publisher(PoseWithCovarianceStamped, INITIAL_POSE_TOPIC, LATCHED)
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(PointCloud, RSSI_TOPIC, self.on_rssi, RELIABLE)
        # /odom is a 100 Hz stream: taken until an initialization is done. From the start, not from
        # the first reading, so its first samples do not hang on discovery (lockstep repeats).
        self.odom_subscription = None
        if self.sequencer is not None and p["init_refine"]:
            self.start_odometry()
        self.create_service(Trigger, "localizer/initialize", self.on_initialize)
        wall_timer(self, 1.0, self.publish_diagnostics)
        self.get_logger().info(f"localizer ready: {self.layout.describe()}; window {p['window_size']}, "
                               f"auto_initialize {p['auto_initialize']}")

    def _make_sequencer(self) -> InitSequencer:
        p = self.p
        initializer = PoseInitializer(self.layout.readers, self.layout.calibrations, self.layout.tag_height,
                                      n_samples=p["init_samples"], move_distance=p["init_move_distance_m"],
                                      move_body_direction=p["init_move_direction_rad"],
                                      collect_timeout=p["init_collect_timeout_s"], sigma_db=None,
                                      static_db=self.layout.static_db, correlation_m=self.layout.correlation_m)
        initializer.sigma_db = self.layout.sigma_db.copy()
        return InitSequencer(initializer, p["goal_speed_mps"], p["goal_accel_mps2"], p["init_goal_lead_s"],
                             p["init_settle_s"], refine=p["init_refine"], sigma_db=self.layout.sigma_db)

    # -- input ------------------------------------------------------------------------------
    def on_rssi(self, msg: PointCloud) -> None:
        # Another robot's tag (the reader network is shared): not ours, neither used nor a rejection,
        # and before the stamp checks (that robot's sim time is not this one's). A malformed tag_id
        # (None) goes on to parse_rssi_cloud, which rejects it.
        tag = rssi_cloud_tag(msg)
        if tag is not None and tag != self.p["tag_id"]:
            self.counters["other_tag_messages"] += 1
            return
        stamp = time_to_sec(msg.header.stamp)
        try:   # a stamp far ahead would put every later reading out of order: no fix, no initialization
            self.stamps.check(RSSI_TOPIC, stamp, clock_now_s(self))
        except RejectedMessage as exc:
            add_counts(self.rejected, {"stamp": 1})
            self.get_logger().warn(f"rejected /zigbee/rssi: {exc}", throttle_duration_sec=1.0)
            return
        if self.last_stamp is not None and stamp < self.last_stamp:
            add_counts(self.rejected, {"out_of_order": 1})
            return
        readings, rejected = parse_rssi_cloud(msg, self.layout)
        self.counters["messages"] += 1
        if rejected:
            add_counts(self.rejected, rejected)
            self.last_problem = f"t={stamp:.2f}: rejected readings {rejected}"
            self.get_logger().warn(self.last_problem, throttle_duration_sec=1.0)
        self.last_stamp = stamp
        if not readings:
            return
        self.counters["readings"] += len(readings)
        self.fix_step(msg.header.stamp, stamp, readings)
        self.init_step(stamp, readings)

    def on_odom(self, msg: Odometry) -> None:
        if self.sequencer is None:
            return
        try:
            stamp, pose, _ = odometry_to_state(msg)
        except RejectedMessage as exc:
            add_counts(self.rejected, {"odometry_invalid": 1})
            self.get_logger().warn(f"rejected /odom: {exc}", throttle_duration_sec=1.0)
            return
        try:   # a stamp far ahead would end the wait for the odometry at once, on motion never seen
            self.stamps.check("odom", stamp, clock_now_s(self))
        except RejectedMessage as exc:
            add_counts(self.rejected, {"odometry_stamp": 1})
            self.get_logger().warn(f"rejected /odom: {exc}", throttle_duration_sec=1.0)
            return
        if self.sequencer.odometry and stamp < self.sequencer.odometry[-1][0]:
            add_counts(self.rejected, {"odometry_out_of_order": 1})
            return
        self.handle_events(self.sequencer.add_odometry(stamp, pose), stamp)

    def on_initialize(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.sequencer is None:
            response.success, response.message = False, "initialization needs >= 3 readers"
            return response
        self.start_requested = True
        self.attempts_left = self.p["init_max_attempts"]
        response.success = True
        response.message = "initialization starts with the next readings" + \
            (" (the running one is abandoned)" if self.sequencer.active else "")
        return response

    # -- fixes ------------------------------------------------------------------------------
    def fix_step(self, ros_stamp, stamp: float, readings: list[tuple[int, float]]) -> None:
        try:
            stamped = self.window.add(stamp, readings)
        except TooFewReadersError as exc:
            self.count_no_fix("too_few_readers", stamp, exc)
            return
        except LocalizationError as exc:
            self.count_no_fix("degenerate_geometry", stamp, exc)
            return
        if stamped is None:
            return
        self.counters["fixes"] += 1
        self.last_fix = (stamped.t, stamped.fix.xy, stamped.fix.residual_rms)
        self.pub_fix.publish(make_fix_message(sec_to_time(stamped.t), stamped.fix.xy, stamped.fix.covariance))

    def count_no_fix(self, reason: str, stamp: float, exc: Exception) -> None:
        add_counts(self.no_fix, {reason: 1})
        self.last_problem = f"t={stamp:.2f}: no fix ({reason}): {exc}"
        self.get_logger().warn(self.last_problem, throttle_duration_sec=2.0)

    # -- initialization ---------------------------------------------------------------------
    def init_step(self, stamp: float, readings: list[tuple[int, float]]) -> None:
        if self.sequencer is None:
            return
        if self.start_requested:
            self.start_requested = False
            self.counters["init_attempts"] += 1
            self.attempts_left -= 1
            self.sequencer.start(stamp)
            if self.p["init_refine"]:
                self.start_odometry()    # again after an initialization was done (a service call)
            self.state = "standing (start window)"
            self.get_logger().info(f"pose initialization started at t={stamp:.2f} s")
        self.handle_events(self.sequencer.add(stamp, readings), stamp)

    def handle_events(self, events: list, stamp: float) -> None:
        for event in events:
            if isinstance(event, GoalEvent):
                self.publish_goal(event)
            elif isinstance(event, InitDone):
                self.publish_initial_pose(event, stamp)
            elif isinstance(event, InitFailed):
                self.counters["init_failed"] += 1
                self.last_problem = f"t={stamp:.2f}: initialization failed: {event.reason}"
                self.get_logger().error(self.last_problem)
                if self.attempts_left > 0:
                    self.start_requested = True
                    self.state = "retrying"
                else:
                    self.state = "failed"
                    self.stop_odometry()

    def start_odometry(self) -> None:
        if self.odom_subscription is None:
            self.odom_subscription = self.create_subscription(Odometry, self.p["odom_topic"], self.on_odom, RELIABLE)

    def stop_odometry(self) -> None:
        if self.odom_subscription is not None:
            self.destroy_subscription(self.odom_subscription)
            self.odom_subscription = None

    def publish_goal(self, event: GoalEvent) -> None:
        goal = PoseStamped()
        goal.header.stamp = sec_to_time(event.t_start)
        goal.header.frame_id = self.base_frame   # relative to the robot: the controller composes it
        goal.pose = pose_to_msg(event.relative)
        self.pub_goal.publish(goal)
        self.state = "moving"
        self.get_logger().info(f"initialization move: {np.round(event.relative[:2], 3).tolist()} m in base_link "
                               f"from t={event.t_start:.2f} s ({event.duration:.1f} s)")

    def publish_initial_pose(self, done: InitDone, stamp: float) -> None:
        # By the stamps alone: the message that completed it (the last reading, or the odometry
        # catching up with it) is whichever topic the executor served first, and a stamp one
        # odometry period later would move the EKF's reset, so a lockstep run would not repeat.
        t_pub = done.t_ready + self.p["init_publish_lead_s"]
        pose, covariance = done.pose, done.covariance
        self.pub_initial.publish(make_pose_with_covariance(sec_to_time(t_pub), pose, covariance))
        self.counters["init_done"] += 1
        self.state = "initialized"
        self.stop_odometry()
        thesis = done.result
        self.last_init = {
            "init_t": t_pub, "init_x": pose[0], "init_y": pose[1], "init_theta": pose[2],
            "init_position_std": math.sqrt(covariance[0, 0] + covariance[1, 1]),
            "init_heading_std_deg": math.degrees(math.sqrt(covariance[2, 2])),
            "init_thesis_x": thesis.pose[0], "init_thesis_y": thesis.pose[1], "init_thesis_theta": thesis.pose[2],
            "init_refined": done.refined is not None,
        }
        if done.refine_error:
            self.last_problem = f"t={stamp:.2f}: {done.refine_error}"
            self.get_logger().warn(self.last_problem)
        self.get_logger().info(
            f"initial pose at t={t_pub:.2f} s: ({pose[0]:.3f}, {pose[1]:.3f}, {math.degrees(pose[2]):.1f} deg), "
            f"std {self.last_init['init_position_std']:.3f} m / {self.last_init['init_heading_std_deg']:.1f} deg "
            f"(thesis method: ({thesis.pose[0]:.3f}, {thesis.pose[1]:.3f}, {math.degrees(thesis.pose[2]):.1f} deg))")
        self.publish_diagnostics()

    # -- diagnostics ------------------------------------------------------------------------
    def publish_diagnostics(self) -> None:
        values: dict = {**self.counters, "init_state": self.state}
        values.update({f"rejected_{k}": v for k, v in self.rejected.items()})
        values.update({f"no_fix_{k}": v for k, v in self.no_fix.items()})
        values["rejected_total"] = sum(self.rejected.values())
        values["no_fix_total"] = sum(self.no_fix.values())
        if self.last_fix is not None:
            values.update({"last_fix_t": self.last_fix[0], "last_fix_x": self.last_fix[1][0],
                           "last_fix_y": self.last_fix[1][1], "last_fix_residual_m": self.last_fix[2]})
        if self.last_init is not None:
            values.update(self.last_init)
        if self.last_problem:
            values["last_problem"] = self.last_problem
        if self.state == "failed":
            level, message = ERROR, "initialization failed"
        elif values["rejected_total"] or values["no_fix_total"]:
            level, message = WARN, f"{values['rejected_total']} readings rejected, {values['no_fix_total']} windows without a fix"
        else:
            level, message = OK, self.state
        stamp = sec_to_time(self.last_stamp or 0.0)
        self.pub_diag.publish(make_diagnostics(stamp, NODE_NAME, level, message, values))


main = main_for(LocalizerNode)
