"""The localizer node over DDS: a fix from valid readings; bad input makes no fix, only counted
rejections on /diagnostics (unknown reader, NaN, a reading away from its reader, a malformed
message, too few readers, collinear readers)."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytestmark = pytest.mark.ros

READERS = np.array([[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]])
TRUE_A, TRUE_N = [-48.0, -50.0, -52.0], [2.2, 2.5, 2.8]
LINE = np.array([[0.0, 0.0, 0.75], [2.0, 0.0, 0.75], [4.0, 0.0, 0.75]])
TAG = 1.0
XY = (3.2, 5.1)


def calibrated(readers) -> list[float]:
    return [float(v) for r, a, n in zip(readers, TRUE_A, TRUE_N) for v in (*r, a, n, 2.0)]


def params(readers) -> dict:
    return {"readers": [float(v) for v in np.ravel(readers)], "calibrated_readers": calibrated(readers),
            "tag_height": TAG, "window_size": 2, "window_max_span_s": 1.0, "auto_initialize": False,
            "use_sim_time": False}


def exact(readers, reader: int, xy=XY) -> float:
    d = np.linalg.norm(readers[reader] - [xy[0], xy[1], TAG])
    return float(TRUE_A[reader] - 10.0 * TRUE_N[reader] * math.log10(d))


def cloud(t: float, entries, channels=("rssi_dbm", "reader_id")):
    """entries: (point xyz, rssi, reader id)."""
    from geometry_msgs.msg import Point32
    from sensor_msgs.msg import ChannelFloat32, PointCloud
    msg = PointCloud()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int(round((t - int(t)) * 1e9))
    msg.header.frame_id = "map"
    msg.points = [Point32(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p, _, _ in entries]
    values = {"rssi_dbm": [float(r) for _, r, _ in entries], "reader_id": [float(i) for _, _, i in entries]}
    msg.channels = [ChannelFloat32(name=name, values=values[name]) for name in channels]
    return msg


def test_localizer_fixes_valid_readings_and_counts_every_kind_of_bad_input(context, launch, tools):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import PointCloud
    good = launch("localizer", "localizer_good", params(READERS))
    line = launch("localizer", "localizer_line", params(LINE),
                  remaps=["/zigbee/rssi:=/line/zigbee/rssi", "/zigbee/pose:=/line/zigbee/pose",
                          "/diagnostics:=/line/diagnostics"])
    node = rclpy.create_node("test_localizer_driver", context=context)
    spinner = tools.Spinner(node)
    try:
        spinner.collect(PoseWithCovarianceStamped, "/zigbee/pose")
        spinner.collect(PoseWithCovarianceStamped, "/line/zigbee/pose")
        spinner.collect(DiagnosticArray, "/diagnostics")
        spinner.collect(DiagnosticArray, "/line/diagnostics")
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        pub = node.create_publisher(PointCloud, "/zigbee/rssi", qos)
        pub_line = node.create_publisher(PointCloud, "/line/zigbee/rssi", qos)
        tools.wait_for_subscribers(pub, 1, tools.DISCOVERY_TIMEOUT_S, "the localizer")
        tools.wait_for_subscribers(pub_line, 1, tools.DISCOVERY_TIMEOUT_S, "the collinear localizer")

        valid = lambda t: cloud(t, [(READERS[i], exact(READERS, i), i) for i in range(3)])
        pub.publish(valid(0.0))
        pub.publish(valid(0.2))                                         # window of 2: a fix at t = 0.1
        pub.publish(cloud(0.4, [(READERS[0], exact(READERS, 0), 0),
                                (READERS[1], float("nan"), 1),          # NaN
                                (READERS[2], -60.0, 7),                 # unknown reader id
                                (READERS[2] + [1.0, 0.0, 0.0], -60.0, 2)]))   # not where reader 2 is
        pub.publish(cloud(0.5, [(READERS[0], -60.0, 0)], channels=("rssi_dbm",)))   # malformed
        for k in range(5):                      # reader 2 silent: the window closes at 1.4 s with 2 readers
            t = 0.6 + 0.2 * k
            pub.publish(cloud(t, [(READERS[0], exact(READERS, 0), 0), (READERS[1], exact(READERS, 1), 1)]))
        for k in range(4):
            t = 0.2 * k
            pub_line.publish(cloud(t, [(LINE[i], -55.0 - i, i) for i in range(3)]))

        def last(topic: str, suffix: str) -> dict:
            values = tools.diagnostics_values(spinner.got(topic), suffix)
            return values[-1] if values else {}

        try:
            tools.wait_for(lambda: last("/diagnostics", "localizer").get("no_fix_too_few_readers") == "1", 20.0,
                           "the localizer to report the window without enough readers")
        except AssertionError as exc:
            raise AssertionError(f"{exc}; last diagnostics {last('/diagnostics', 'localizer')}") from None
        tools.wait_for(lambda: int(last("/line/diagnostics", "localizer").get("no_fix_degenerate_geometry", 0)) >= 1,
                       20.0, "the collinear localizer to report the geometry")
        fixes = spinner.got("/zigbee/pose")
        assert len(fixes) == 1
        fix = fixes[0]
        assert fix.header.frame_id == "map"
        assert fix.header.stamp.sec == 0 and abs(fix.header.stamp.nanosec - 100_000_000) < 1000
        assert math.hypot(fix.pose.pose.position.x - XY[0], fix.pose.pose.position.y - XY[1]) < 1e-3
        covariance = np.array(fix.pose.covariance).reshape(6, 6)
        assert covariance[5, 5] >= 1e6                                  # a fix says nothing of the heading
        assert 0.0 < covariance[0, 0] < 1.0 and 0.0 < covariance[1, 1] < 1.0

        values = last("/diagnostics", "localizer")
        assert values["rejected_non_finite"] == "1"
        assert values["rejected_unknown_reader"] == "1"
        assert values["rejected_reader_position_mismatch"] == "1"
        assert values["rejected_malformed_message"] == "1"
        assert values["fixes"] == "1"
        assert values["level"] == 1                                     # WARN
        assert spinner.got("/line/zigbee/pose") == []
        line_values = last("/line/diagnostics", "localizer")
        assert line_values["fixes"] == "0" and "collinear" in line_values["last_problem"]
    finally:
        spinner.close()
    assert good.stop() == 0, good.text()[-2000:]
    assert line.stop() == 0, line.text()[-2000:]
