"""omniguide_localization ekf: wheel odometry fused with ZigBee (Section 2.4.3) on the core PoseFilter.

State (x, y, theta) in map. Each /wheel_states message (one per control period) predicts with the
previous and the current wheel speeds over dt from the stamps (the RK2 step (2.14), process noise
growing with wheel speed) and publishes /odometry/filtered (map -> base_link, pose and twist with
covariance) with the SAME stamp: in lockstep the controller steps on it. A resent period is answered
with the same message.

ZigBee updates, gated on the Mahalanobis distance (``gate_sigma``):
* ``mode: loose``: each /zigbee/pose fix, C = [I_2 0] (2.16)-(2.22);
* ``mode: tight``: each reading of /zigbee/rssi through h(x) = A_i - 10 n_i log10 |p - T_i|, one reader
  at a time, so it keeps correcting with fewer than three readers in view. Each reader's readings
  pass its health monitor first (localization.reader_health.ReaderHealth): a stuck reader, or one whose innovations stay
  biased while the others agree, is quarantined, and /diagnostics names it (level WARN).
A measurement is fused at its own stamp once the filter is ``fix_delay_s`` / ``rssi_delay_s`` past it
(:class:`omniguide_core.localization.lagged_filter.LaggedPoseFilter`), so the output does not depend on how
fast the ZigBee chain happened to deliver within that delay: lockstep runs repeat. A measurement
that comes later is still fused at its stamp, but the periods since went out without it: counted
in ``late`` on /diagnostics.

Before an initial pose, the filter dead-reckons from ``initial_pose_guess`` with a large covariance
and fuses nothing (the controller needs a pose to execute the initialization move). Resets: a
/localization/initial_pose (at the period of its stamp; one that comes after that period went out at
the next, counted in ``late_resets``), an RViz /initialpose and the /ekf/reset
service (back to the last initial pose). Without an accepted ZigBee update for ``zigbee_timeout_s``
the filter predicts only, and /diagnostics says so.

Wheel slip: the bridge's detector (omniguide_core.platform.wheel_slip.WheelSlipDetector) runs here too, on
/wheel_states and the voltages of /wheel_cmd (effort; the latest command is the one applied over
the period that ends at the next wheel state). While it says slipping, the filter predicts with the
last rolling wheel speeds and grows its covariance by the wheel motion it withholds
(PoseFilter.predict), and /diagnostics says so (WARN). Without any /wheel_cmd yet (a bag without
it) slip detection is off, and /diagnostics says that. A /wheel_cmd older than ``wheel_cmd_timeout_s``
(the bridge's watchdog: past it the bridge has put every motor at 0 V) is not what drives the
wheels: the detector is given 0 V, and the periods are counted (stale_wheel_cmd_periods).

A fleet: topic names are relative (``-r __ns:=/robot_1`` moves them) but /zigbee/rssi, the floor's
one reader network; a reading of a tag other than ``tag_id`` is another robot's, ignored and
counted (other_tag_messages), not a rejection. The output's child frame is frame_prefix + base_link.
"""
from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud
from std_srvs.srv import Trigger

from omniguide_core.localization.ekf import STATUS_OK, STATUS_WHEEL_SLIP, PoseFilter
from omniguide_core.localization.ekf_config import FusionError, PoseFilterConfig
from omniguide_core.localization.lagged_filter import CorrectionSmoother, LaggedPoseFilter, body_twist_covariance
from omniguide_core.localization.reader_health import READER_OK
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.node_params import EKF
from omniguide_core.platform.kinematics import world_velocity_from_wheel_speeds
from omniguide_core.platform.params import RobotParams
from omniguide_core.platform.wheel_slip import SlipDetectorError, WheelSlipDetector
from omniguide_ros.convert import (
    MAX_SCHEDULE_LEAD_S,
    MAX_STAMP_LEAD_S,
    RejectedMessage,
    StampGuard,
    bounded_vector,
    checked_covariance,
    checked_map_pose,
    clock_now_s,
    make_odometry,
    sec_to_time,
    time_to_sec,
)
from omniguide_ros.params import declare_and_read
from omniguide_ros.runtime import ConfigError, main_for, wall_timer

from .common import (
    DIAGNOSTICS_TOPIC,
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
    parse_rssi_cloud,
    rssi_cloud_tag,
)

SCHEMA = EKF
NODE_NAME = "omniguide_localization: ekf"
STATUS_UNINITIALIZED = "not initialized (dead reckoning from the guess)"
SLIP_DETECTION_OFF = "off (no /wheel_cmd)"


class EkfNode(Node):
    def __init__(self) -> None:
        super().__init__("ekf")
        p = declare_and_read(self, SCHEMA)
        self.p = p
        self.counters: dict[str, int] = {"periods": 0, "resends": 0, "late_wheel_states": 0, "resets": 0,
                                         "measurements_before_init": 0, "wheel_slips": 0,
                                         "stale_wheel_cmd_periods": 0, "other_tag_messages": 0}
        # frame_prefix: robot.yaml's (FRAME_NAMES), "" = the single robot's frames; "map" is the floor's, unprefixed
        self.base_frame = p["frame_prefix"] + "base_link"
        self.rejected: dict[str, int] = {}
        if not p["enabled"]:
            self.get_logger().info("ekf disabled (enabled: false)")
            return
        self.params = RobotParams.from_mapping({k: p[k] for k in RobotParams.__dataclass_fields__}, section="ekf")
        self.layout = Layout(p) if p["mode"] == "tight" else None
        try:
            self.config = PoseFilterConfig.from_ekf_params(p)
            self.guess = (np.asarray(p["initial_pose_guess"], dtype=float),
                          np.diag(np.square(np.asarray(p["initial_std_guess"], dtype=float))))
            delay = p["rssi_delay_s"] if p["mode"] == "tight" else p["fix_delay_s"]
            self.filter = LaggedPoseFilter(PoseFilter(self.params, *self.guess, self.config), delay, p["history_s"])
            self.smoother = CorrectionSmoother(self.params, p["output_smoothing_s"])
            self.slip_watch = WheelSlipDetector(self.params, p["control_rate_hz"], window_s=p["slip_window_s"],
                                                accel_margin=p["slip_accel_margin"], residual=p["slip_residual"],
                                                confirm_s=p["slip_confirm_s"],
                                                residual_confirm_s=p["slip_residual_confirm_s"])
        except (FusionError, LocalizationError, SlipDetectorError) as exc:
            raise ConfigError(str(exc)) from exc
        self.initialized = not p["require_initial_pose"]
        self.last_initial = self.guess
        self.last_stamp: float | None = None
        self.stamps = StampGuard()
        self.last_omega = np.zeros(4)
        self.last_reset_applied: float | None = None
        self.last_output: Odometry | None = None
        self.wheel_cmd_volts: np.ndarray | None = None      # None: no /wheel_cmd yet, slip detection off
        self.wheel_cmd_stamp = -math.inf
        self.reported_slip = False
        self.status_mode = STATUS_UNINITIALIZED if not self.initialized else STATUS_OK

        self.pub_odom = self.create_publisher(Odometry, "odometry/filtered", RELIABLE)
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(JointState, "wheel_states", self.on_wheel_states, RELIABLE)
        self.create_subscription(JointState, "wheel_cmd", self.on_wheel_cmd, RELIABLE)
        if p["mode"] == "loose":
            self.create_subscription(PoseWithCovarianceStamped, FIX_TOPIC, self.on_fix, RELIABLE)
        else:
            self.create_subscription(PointCloud, RSSI_TOPIC, self.on_rssi, RELIABLE)
        self.create_subscription(PoseWithCovarianceStamped, INITIAL_POSE_TOPIC, self.on_initial_pose, LATCHED)
        self.create_subscription(PoseWithCovarianceStamped, "initialpose", self.on_rviz_initial_pose, 10)
        self.create_service(Trigger, "ekf/reset", self.on_reset)
        wall_timer(self, 1.0, self.publish_diagnostics)
        self.get_logger().info(
            f"ekf ready: mode {p['mode']}, gate {p['gate_sigma']:g} sigma, zigbee timeout {p['zigbee_timeout_s']:g} s, "
            f"wheel noise {p['wheel_noise_floor']:g} + {p['wheel_noise_slope']:g} |omega|, guess {p['initial_pose_guess']}"
            + (f"; {self.layout.describe()}" if self.layout else ""))

    # -- prediction and output ----------------------------------------------------------------
    def on_wheel_states(self, msg: JointState) -> None:
        try:
            omega = bounded_vector(msg.velocity, 4, "/wheel_states velocity")
        except RejectedMessage as exc:
            add_counts(self.rejected, {"wheel_states": 1})
            self.get_logger().warn(f"rejected: {exc}", throttle_duration_sec=1.0)
            return
        stamp = time_to_sec(msg.header.stamp)
        # a period far ahead would make every later one late: the estimate would stop there
        if self._refuse_bad_stamp(stamp, "/wheel_states", "wheel_states_stamp"):
            return
        if self.last_stamp is not None and stamp <= self.last_stamp:
            if stamp == self.last_stamp and self.last_output is not None:
                self.counters["resends"] += 1
                self.pub_odom.publish(self.last_output)     # a resend of this period: the same answer
            else:
                self.counters["late_wheel_states"] += 1
            return
        grip_speeds = self.watch_slip(stamp, omega)
        # the encoders' angles bridge a gap in the wheel states (LaggedPoseFilter.step); unused
        # otherwise, so a message without them (or with NaN) is still a period
        angles = msg.position if len(msg.position) == 4 else None
        self.filter.step(stamp, omega, grip_speeds, angles)
        omega = omega if grip_speeds is None else grip_speeds   # the output trusts what the filter trusted
        covariance = self.filter.covariance
        if self.last_stamp is None or self.filter.t_reset != self.last_reset_applied:
            self.last_reset_applied = self.filter.t_reset
            self.smoother.reset(self.filter.pose)          # a reset is meant to jump
            pose = self.filter.pose
        else:
            pose = self.smoother.step(self.filter.pose, self.last_omega, omega, stamp - self.last_stamp)
        self.last_stamp = stamp
        self.last_omega = omega
        self.counters["periods"] += 1
        velocity = world_velocity_from_wheel_speeds(pose[2], omega, self.params)
        self.last_output = make_odometry(msg.header.stamp, "map", self.base_frame, pose, velocity, pose_cov=covariance,
                                         twist_cov=body_twist_covariance(omega, self.params, self.config))
        self.pub_odom.publish(self.last_output)
        self.watch_status(stamp)

    def on_wheel_cmd(self, msg: JointState) -> None:
        try:
            volts = bounded_vector(msg.effort, 4, "/wheel_cmd effort")
        except RejectedMessage as exc:
            add_counts(self.rejected, {"wheel_cmd": 1})
            self.get_logger().warn(f"rejected: {exc}", throttle_duration_sec=1.0)
            return
        stamp = time_to_sec(msg.header.stamp)
        if self._refuse_bad_stamp(stamp, "/wheel_cmd", "wheel_cmd_stamp"):
            return
        self.wheel_cmd_volts, self.wheel_cmd_stamp = volts, max(stamp, self.wheel_cmd_stamp)

    def applied_volts(self, stamp: float) -> np.ndarray:
        """The voltages over the period ending at ``stamp``: the last /wheel_cmd's, or 0 V once it is
        older than the bridge's watchdog."""
        if stamp - self.wheel_cmd_stamp <= self.p["wheel_cmd_timeout_s"]:
            return self.wheel_cmd_volts
        self.counters["stale_wheel_cmd_periods"] += 1
        self.get_logger().warn(f"t={stamp:.2f} s: /wheel_cmd is {stamp - self.wheel_cmd_stamp:.2f} s old: "
                               "the slip detector assumes the watchdog's 0 V", throttle_duration_sec=5.0)
        return np.zeros(4)

    def watch_slip(self, stamp: float, omega: np.ndarray) -> np.ndarray | None:
        """The slip detector's period; the grip speeds to predict with while a wheel slips."""
        if self.wheel_cmd_volts is None:
            return None
        was_slipping = self.slip_watch.slipping
        if self.slip_watch.update(omega, self.applied_volts(stamp)):
            self.counters["wheel_slips"] += 1
            self.get_logger().warn(f"t={stamp:.2f} s: wheel slip: speeds {np.round(omega, 2).tolist()} rad/s, "
                                   f"predicting with {np.round(self.slip_watch.grip_speeds, 2).tolist()}")
        elif was_slipping and not self.slip_watch.slipping:
            self.get_logger().info(f"t={stamp:.2f} s: wheel slip over")
        return self.slip_watch.grip_speeds

    def watch_status(self, stamp: float) -> None:
        initialized = self.filter.t_reset is not None or not self.p["require_initial_pose"]
        mode = self.filter.filter.mode(stamp) if initialized else STATUS_UNINITIALIZED
        if self.slip_watch.slipping != self.reported_slip:
            self.reported_slip = self.slip_watch.slipping
            self.publish_diagnostics()
        if mode != self.status_mode:
            self.status_mode = mode
            if mode == STATUS_OK:
                self.get_logger().info(f"t={stamp:.2f} s: {mode}")
            else:
                self.get_logger().warn(f"t={stamp:.2f} s: {mode}")
            self.publish_diagnostics()

    def _refuse_bad_stamp(self, stamp: float, topic: str, counter: str,
                          max_lead_s: float = MAX_STAMP_LEAD_S) -> bool:
        """True (counted as rejected_<counter>, warned) when check_stamp refuses ``stamp``."""
        try:
            self.stamps.check(topic, stamp, clock_now_s(self), max_lead_s)
        except RejectedMessage as exc:
            add_counts(self.rejected, {counter: 1})
            self.get_logger().warn(f"rejected {topic}: {exc}", throttle_duration_sec=1.0)
            return True
        return False

    # -- measurements -------------------------------------------------------------------------
    def on_fix(self, msg: PoseWithCovarianceStamped) -> None:
        stamp = time_to_sec(msg.header.stamp)
        try:
            xy = bounded_vector([msg.pose.pose.position.x, msg.pose.pose.position.y], 2, "/zigbee/pose position")
            covariance = checked_covariance(msg.pose.covariance, "/zigbee/pose covariance")[:2, :2]
            if msg.header.frame_id != "map" or np.min(np.linalg.eigvalsh(covariance)) <= 0.0:
                raise RejectedMessage("/zigbee/pose not in map or its covariance not positive definite")
        except RejectedMessage as exc:
            add_counts(self.rejected, {"fix_invalid": 1})
            self.get_logger().warn(f"rejected: {exc}", throttle_duration_sec=1.0)
            return
        # a fix far ahead would wait for its period, never fused
        if self._refuse_bad_stamp(stamp, FIX_TOPIC, "fix_stamp"):
            return
        if not self.initialized:
            self.counters["measurements_before_init"] += 1
            return
        self.filter.add(stamp, lambda f: f.update_position_fix(xy, covariance, stamp))

    def on_rssi(self, msg: PointCloud) -> None:
        # Another robot's tag (the reader network is shared): not ours, neither fused nor a rejection,
        # and before the stamp check (that robot's sim time is not this one's). A malformed tag_id
        # (None) goes on to parse_rssi_cloud, which rejects it.
        tag = rssi_cloud_tag(msg)
        if tag is not None and tag != self.p["tag_id"]:
            self.counters["other_tag_messages"] += 1
            return
        stamp = time_to_sec(msg.header.stamp)
        # a reading far ahead would wait for its period, never fused
        if self._refuse_bad_stamp(stamp, RSSI_TOPIC, "rssi_stamp"):
            return
        readings, rejected = parse_rssi_cloud(msg, self.layout)
        if rejected:
            add_counts(self.rejected, rejected, "rssi_")
        if not readings:
            return
        if not self.initialized:
            self.counters["measurements_before_init"] += len(readings)
            return
        layout = self.layout
        for reader, rssi in readings:
            self.filter.add(stamp, lambda f, i=reader, r=rssi: f.update_rssi(
                layout.readers[i], layout.calibrations[i], r, layout.sigma_db[i], layout.tag_height, stamp))

    # -- resets -------------------------------------------------------------------------------
    def initial_pose_from(self, msg: PoseWithCovarianceStamped, source: str):
        try:
            pose, covariance = checked_map_pose(msg, source)
        except RejectedMessage as exc:
            add_counts(self.rejected, {f"{source}_invalid": 1})
            self.get_logger().warn(f"rejected: {exc}", throttle_duration_sec=1.0)
            return None
        floors = np.array([self.p["initial_position_std_min_m"]] * 2 + [self.p["initial_heading_std_min_rad"]])
        for i in range(3):
            covariance[i, i] = max(covariance[i, i], floors[i] ** 2)
        return pose, covariance

    def on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        initial = self.initial_pose_from(msg, "initial_pose")
        if initial is None:
            return
        stamp = time_to_sec(msg.header.stamp)
        # the reset happens at its stamp: one far ahead would discard every measurement until then
        if self._refuse_bad_stamp(stamp, INITIAL_POSE_TOPIC, "initial_pose_stamp", MAX_SCHEDULE_LEAD_S):
            return
        self.schedule_reset(stamp, *initial, f"/localization/initial_pose stamped {stamp:.2f} s")

    def on_rviz_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        initial = self.initial_pose_from(msg, "rviz_initialpose")
        if initial is not None:
            self.schedule_reset(None, *initial, "/initialpose")     # now: RViz stamps wall time

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.schedule_reset(None, *self.last_initial, "/ekf/reset")
        response.success = True
        response.message = f"reset to {np.round(self.last_initial[0], 3).tolist()} at the next period"
        return response

    def schedule_reset(self, stamp: float | None, pose: np.ndarray, covariance: np.ndarray, source: str) -> None:
        self.filter.schedule_reset(stamp, pose, covariance)
        self.last_initial = (pose, covariance)
        self.initialized = True
        self.counters["resets"] += 1
        self.get_logger().info(f"reset from {source} to ({pose[0]:.3f}, {pose[1]:.3f}, {math.degrees(pose[2]):.1f} deg), "
                               f"std {np.sqrt(np.diag(covariance)).round(3).tolist()}")

    # -- diagnostics ----------------------------------------------------------------------------
    def publish_diagnostics(self) -> None:
        f = self.filter
        values: dict = {"mode": self.p["mode"], "initialized": self.initialized, "status": self.status_mode,
                        **self.counters}
        values.update({f"rejected_{k}": v for k, v in self.rejected.items()})
        quarantined: list[str] = []
        if self.last_stamp is not None:
            status = f.filter.status(self.last_stamp)
            values["zigbee_age_s"] = status["zigbee_age"] if self.initialized else float("nan")
            values.update({f"accepted_{k}": v for k, v in status["accepted"].items()})
            values.update({f"gated_{k}": v for k, v in status["rejected"].items()})
            values["position_std_m"] = status["position_std"]
            values["heading_std_deg"] = math.degrees(status["heading_std"])
            values["x"], values["y"], values["theta"] = (float(v) for v in f.pose)
            for reader, health in status["readers"].items():
                values.update({f"reader {reader} {key}": value for key, value in health.items()})
            for reader, (offset_db, std_db) in f.filter.shadowing.items():    # when the field is modelled
                values[f"reader {reader} shadowing_db"] = offset_db
                values[f"reader {reader} shadowing_std_db"] = std_db
            quarantined = [f"{reader} {h['state']}" for reader, h in status["readers"].items()
                           if h["state"] != READER_OK]
        values.update({"too_old": f.too_old, "late": f.late, "late_resets": f.late_resets,
                       "discarded_before_reset": f.discarded_before_reset,
                       "replayed_periods": f.replayed_periods, "wheel_gaps": f.gaps, "slip_periods": f.filter.slip_periods,
                       "wheel_slip": self.slip_watch.slipping,
                       "slip_detection": "on" if self.wheel_cmd_volts is not None else SLIP_DETECTION_OFF})
        slipping = self.slip_watch.slipping
        level = OK if self.status_mode == STATUS_OK and not quarantined and not slipping else WARN
        message = (self.status_mode + (f"; {STATUS_WHEEL_SLIP}" if slipping else "")
                   + (f"; quarantined: {', '.join(quarantined)}" if quarantined else ""))
        stamp = sec_to_time(self.last_stamp or 0.0)
        self.pub_diag.publish(make_diagnostics(stamp, NODE_NAME, level, message, values))


main = main_for(EkfNode)
