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

Tags (``tags``, :class:`omniguide_core.localization.tag_radios.TagRadios`): one emulator in the root
namespace serves a fleet, tag k riding on robot ``tags[k]``'s /<robot>/sim/ground_truth ("" = the
emulator's own namespace's sim/ground_truth, the single robot). The radio floor is the site's,
built once from ``seed``; each tag has its own schedule, last stamp and generator (``tag_seeds``;
tag 0 of the default draws exactly what the one-tag emulator drew), and its readings carry
channel 'tag_id' = k. Diagnostics count per tag too (stamps_tag_k, messages_tag_k, readings_tag_k).

Output: /zigbee/rssi as sensor_msgs/PointCloud, one message per stamp at which any reader reported.
Why this type: a set of RSSI readings is a set of located scalar measurements (each reading belongs
to a reader at a known place), which is exactly what PointCloud is, a standard message with points
plus named per-point channels: points = the positions of the readers that reported (frame 'map'),
channel 'rssi_dbm' = their readings, channel 'reader_id' = their index in the layout, channel
'tag_id' = the tag's index (one value per point). It needs no
custom interface package (which these wheels cannot build), any ROS tool can record and plot it, and
a consumer can check each reading's position against its own layout.
"""
from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import PointCloud

from omniguide_core.localization.reader_table import SITE_ROW, reader_rows, site_parameters_for
from omniguide_core.localization.reading_schedule import outages_from_flat
from omniguide_core.localization.tag_radios import NEW, RESEND, TagRadio, TagRadios
from omniguide_core.localization.validation import LocalizationError
from omniguide_core.node_params import ZIGBEE_EMULATOR
from omniguide_ros.convert import RejectedMessage, StampGuard, clock_now_s, odometry_to_state, sec_to_time, tally
from omniguide_ros.params import declare_and_read
from omniguide_ros.runtime import ConfigError, main_for, wall_timer

from .common import DIAGNOSTICS_TOPIC, OK, RELIABLE, RSSI_TOPIC, WARN, make_diagnostics, make_rssi_cloud

SCHEMA = ZIGBEE_EMULATOR
PER_TAG_COUNTERS = ("stamps", "messages", "readings")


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
            # The site's radio floor once (from seed), each tag's schedule and generator its own.
            self.radios = TagRadios(self.readers, A, n, tags=p["tags"], tag_seeds=p["tag_seeds"], seed=p["seed"],
                                    rates_hz=rates, stagger=p["stagger"], outages=outages_from_flat(p["outages"]),
                                    tag_height=p["tag_height"], shadowing_db=p["shadowing_db"],
                                    sensitivity_dbm=p["sensitivity_dbm"], dropout_prob=p["dropout_prob"],
                                    outlier_prob=p["outlier_prob"], outlier_db=p["outlier_db"],
                                    correlation_m=p["shadowing_correlation_m"], fast_fading_db=p["fast_fading_db"],
                                    bias_db=p["reader_bias_db"])
        except LocalizationError as exc:
            raise ConfigError(str(exc)) from exc
        environment = self.radios.environment
        for tag in self.radios:
            self.counters.update({f"{key}_tag_{tag.index}": 0 for key in PER_TAG_COUNTERS})
        self.stamps = StampGuard()
        self.pub = self.create_publisher(PointCloud, RSSI_TOPIC, RELIABLE)
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        for tag in self.radios:
            self.create_subscription(Odometry, tag.topic, lambda msg, tag=tag: self.on_truth(msg, tag), RELIABLE)
        wall_timer(self, 1.0, self.publish_diagnostics)
        tags = ", ".join(f"{tag.index}: {tag.name or '(own namespace)'} on {tag.topic}, seed {tag.seed}"
                         for tag in self.radios)
        self.get_logger().info(
            f"zigbee_emulator ready: {m} readers at {self.readers.round(2).tolist()}, true A {A.tolist()}, "
            f"n {n.tolist()}, shadowing {p['shadowing_db']:g} dB, {rates[0]:g} Hz, dropouts {p['dropout_prob']:g}, "
            f"outliers {p['outlier_prob']:g} x {p['outlier_db']:g} dB, seed {p['seed']}, "
            + ("shadowing independent per reading" if environment is None else
               f"radio floor: shadowing field d_c {p['shadowing_correlation_m']:g} m, fast fading "
               f"{p['fast_fading_db']:g} dB, reader bias {np.round(environment.bias_db, 2).tolist()} dB")
            + f"; tags {tags}")

    def on_truth(self, msg: Odometry, tag: TagRadio) -> None:
        try:
            stamp, pose, _ = odometry_to_state(msg)
        except RejectedMessage as exc:
            self.counters["rejected_truth"] += 1
            self.get_logger().warn(f"rejected ground truth: {exc}", throttle_duration_sec=1.0)
            return
        # A period far ahead would make every later one look like a resend: no more readings. In a
        # fleet this node runs on the wall clock (use_sim_time false: each robot's lockstep has its
        # own /robot_N/clock), and check_stamp refuses only stamps ahead of the clock (or negative):
        # sim stamps, which start at 0, are never ahead of a wall clock, so none is refused.
        try:
            self.stamps.check(tag.topic, stamp, clock_now_s(self))
        except RejectedMessage as exc:
            tally(self.counters, "rejected_truth_stamps")
            self.get_logger().warn(f"rejected ground truth: {exc}", throttle_duration_sec=1.0)
            return
        step = tag.step(stamp, pose[:2])
        if step.kind != NEW:
            if step.kind == RESEND:
                self.counters["resends"] += 1
            else:
                tally(self.counters, "late_truth")
            return    # a resent or late period: its readings were already drawn
        self.counters["stamps"] += 1
        self.counters[f"stamps_tag_{tag.index}"] += 1
        self.counters["missing"] += step.missing
        if not step.readings:
            return
        self.counters["messages"] += 1
        self.counters["readings"] += len(step.readings)
        self.counters[f"messages_tag_{tag.index}"] += 1
        self.counters[f"readings_tag_{tag.index}"] += len(step.readings)
        self.pub.publish(make_rssi_cloud(msg.header.stamp, self.readers, step.readings, tag.index))

    def publish_diagnostics(self) -> None:
        silent = [tag for tag in self.radios if not self.counters[f"stamps_tag_{tag.index}"]]
        level = OK if not silent else WARN
        message = "ok" if not silent else "no ground truth yet" + (
            "" if len(self.radios) == 1 else ": " + ", ".join(f"tag {t.index} ({t.topic})" for t in silent))
        stamps = [tag.last_stamp for tag in self.radios if tag.last_stamp is not None]
        stamp = sec_to_time(max(stamps) if stamps else 0.0)
        # rssi_subscribers: the readers /zigbee/rssi's writer has matched. Discovery matches each side
        # on its own, so this (not a subscriber's publisher count) tells a listener it will be sent to.
        values = {**self.counters, "rssi_subscribers": self.pub.get_subscription_count()}
        self.pub_diag.publish(make_diagnostics(stamp, "omniguide_localization: zigbee_emulator", level, message,
                                               values))


main = main_for(ZigbeeEmulatorNode)
