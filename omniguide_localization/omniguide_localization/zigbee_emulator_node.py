"""omniguide_localization zigbee_emulator: the ZigBee readers of Section 2.3 and the tag on the robot.

This node is the radio channel, so it may look at /sim/ground_truth: each reader reports the RSSI
of the tag through the log-distance law with its TRUE (A_i, n_i) (parameters of this node only; the
localizer and the EKF know only what ``./omniguide calibrate`` fitted), log-normal shadowing,
integer dBm, the -94 dBm sensitivity of Table 2.2, dropouts and multipath outliers, and the floor's
radio environment when its parameters ask for one (a fixed shadowing field per reader, fast fading,
per-reader bias: ``radio_environment.radio_channel_of``)
(:class:`omniguide_core.localization.radio.RssiEmulator`). Readings are emitted on the ground-truth stamps (sim
time) whenever a reader's period has elapsed (:class:`omniguide_core.localization.reading_schedule.ReadingSchedule`),
from a seeded generator, so a lockstep run repeats exactly; a resent period is not sampled twice.

Output: /zigbee/rssi as sensor_msgs/PointCloud, one message per stamp at which any reader reported.
Why this type: a set of RSSI readings is a set of located scalar measurements (each reading belongs
to a reader at a known place), which is exactly what PointCloud is, a standard message with points
plus named per-point channels: points = the positions of the readers that reported (frame 'map'),
channel 'rssi_dbm' = their readings, channel 'reader_id' = their index in the layout. It needs no
custom interface package (which these wheels cannot build), any ROS tool can record and plot it, and
a consumer can check each reading's position against its own layout.
"""
from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import PointCloud

from omniguide_core.localization.radio import RssiEmulator
from omniguide_core.localization.radio_environment import radio_channel_of
from omniguide_core.localization.reader_table import SITE_ROW, reader_rows, site_parameters_for
from omniguide_core.localization.reading_schedule import ReadingSchedule, outages_from_flat
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.node_params import ZIGBEE_EMULATOR
from omniguide_ros.convert import RejectedMessage, check_stamp, clock_now_s, odometry_to_state, sec_to_time, tally
from omniguide_ros.params import declare_and_read
from omniguide_ros.runtime import ConfigError, main_for, wall_timer

from .common import OK, RELIABLE, RSSI_TOPIC, WARN, make_diagnostics, make_rssi_cloud

SCHEMA = ZIGBEE_EMULATOR


class ZigbeeEmulatorNode(Node):
    def __init__(self) -> None:
        super().__init__("zigbee_emulator")
        p = declare_and_read(self, SCHEMA)
        self.p = p
        self.counters = {"stamps": 0, "messages": 0, "readings": 0, "missing": 0, "rejected_truth": 0, "resends": 0}
        if not p["enabled"]:
            self.get_logger().info("zigbee_emulator disabled (enabled: false)")
            return
        try:
            self.readers = reader_rows(p["readers"], 3, "readers")
            m = len(self.readers)
            site = reader_rows(p["site_readers"], SITE_ROW, "site_readers")
            A, n = site_parameters_for(self.readers, site, p["default_true_A"], p["default_true_n"])
            rates = p["reader_rates_hz"] if len(p["reader_rates_hz"]) > 1 or p["reader_rates_hz"][0] > 0 \
                else [p["rate_hz"]] * m
            if len(rates) != m:
                raise LocalizationError(f"'reader_rates_hz' has {len(rates)} rates for {m} readers")
            self.schedule = ReadingSchedule(rates, p["stagger"], outages_from_flat(p["outages"]))
            per_reading_db, environment = radio_channel_of(p["shadowing_db"], m, p["seed"],
                                                           p["shadowing_correlation_m"], p["fast_fading_db"],
                                                           p["reader_bias_db"])
            self.emulator = RssiEmulator(self.readers, A, n, shadowing_db=per_reading_db,
                                         sensitivity_dbm=p["sensitivity_dbm"], dropout_prob=p["dropout_prob"],
                                         outlier_prob=p["outlier_prob"], outlier_db=p["outlier_db"],
                                         rng=np.random.default_rng(p["seed"]), environment=environment)
        except LocalizationError as exc:
            raise ConfigError(str(exc)) from exc
        self.last_stamp: float | None = None
        self.pub = self.create_publisher(PointCloud, RSSI_TOPIC, RELIABLE)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(Odometry, "/sim/ground_truth", self.on_truth, RELIABLE)
        wall_timer(self, 1.0, self.publish_diagnostics)
        self.get_logger().info(
            f"zigbee_emulator ready: {m} readers at {self.readers.round(2).tolist()}, true A {A.tolist()}, "
            f"n {n.tolist()}, shadowing {p['shadowing_db']:g} dB, {rates[0]:g} Hz, dropouts {p['dropout_prob']:g}, "
            f"outliers {p['outlier_prob']:g} x {p['outlier_db']:g} dB, seed {p['seed']}, "
            + ("shadowing independent per reading" if environment is None else
               f"radio floor: shadowing field d_c {p['shadowing_correlation_m']:g} m, fast fading "
               f"{p['fast_fading_db']:g} dB, reader bias {np.round(environment.bias_db, 2).tolist()} dB"))

    def on_truth(self, msg: Odometry) -> None:
        try:
            stamp, pose, _ = odometry_to_state(msg)
        except RejectedMessage as exc:
            self.counters["rejected_truth"] += 1
            self.get_logger().warn(f"rejected ground truth: {exc}", throttle_duration_sec=1.0)
            return
        try:   # a period far ahead would make every later one look like a resend: no more readings
            check_stamp(stamp, clock_now_s(self))
        except RejectedMessage as exc:
            tally(self.counters, "rejected_truth_stamps")
            self.get_logger().warn(f"rejected ground truth: {exc}", throttle_duration_sec=1.0)
            return
        if self.last_stamp is not None and stamp <= self.last_stamp:
            if stamp == self.last_stamp:
                self.counters["resends"] += 1
            else:
                tally(self.counters, "late_truth")
            return    # a resent or late period: its readings were already drawn
        self.last_stamp = stamp
        self.counters["stamps"] += 1
        due = self.schedule.due(stamp)
        if not due:
            return
        samples = self.emulator.sample([pose[0], pose[1], self.p["tag_height"]])
        readings = [(i, float(samples[i][1])) for i in due if samples[i][1] is not None]
        self.counters["missing"] += len(due) - len(readings)
        if not readings:
            return
        self.counters["messages"] += 1
        self.counters["readings"] += len(readings)
        self.pub.publish(make_rssi_cloud(msg.header.stamp, self.readers, readings))

    def publish_diagnostics(self) -> None:
        level = OK if self.counters["stamps"] else WARN
        message = "ok" if self.counters["stamps"] else "no ground truth yet"
        stamp = sec_to_time(self.last_stamp or 0.0)
        self.pub_diag.publish(make_diagnostics(stamp, "omniguide_localization: zigbee_emulator", level, message,
                                               self.counters))


main = main_for(ZigbeeEmulatorNode)
