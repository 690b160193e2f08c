"""The zigbee_emulator node over DDS: readings on the ground-truth stamps at each reader's rate,
at the readers' positions, integer dBm around the log-distance law, silent in an outage, a resent
period not sampled twice, and the same seed giving the same readings."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytestmark = pytest.mark.ros

READERS = np.array([[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]])
SITE = [0.47, 5.44, 0.75, -48.0, 2.2, 4.00, 6.80, 0.74, -50.0, 2.5, 4.73, 3.13, 0.74, -52.0, 2.8]
TAG = 1.0
ROBOT_XY = (3.0, 5.0)
PERIODS = 300                                  # 3 s of 100 Hz ground truth


def params(seed: int, **extra) -> dict:
    return {"readers": READERS.ravel().tolist(), "site_readers": SITE, "tag_height": TAG, "shadowing_db": 3.0,
            "dropout_prob": 0.0, "outlier_prob": 0.0, "rate_hz": 5.0, "seed": seed, "use_sim_time": False, **extra}


def drive(context, tools, prefix: str) -> list:
    """Publish PERIODS ground-truth messages (period 100 sent twice: a lockstep resend) and return
    the /zigbee/rssi messages as (stamp, ids, rssi, points), all the emulator says it sent."""
    import time

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud
    node = rclpy.create_node(f"test_emulator_driver_{prefix.strip('/')}", context=context)
    spinner = tools.Spinner(node)

    def emulator_says(predicate):
        """Whether some /diagnostics of the emulator satisfies ``predicate`` (1 Hz, wall clock)."""
        return any(predicate(v) for v in tools.diagnostics_values(spinner.got("/diagnostics"), "zigbee_emulator"))
    try:
        spinner.collect(PointCloud, f"{prefix}/zigbee/rssi")
        spinner.collect(DiagnosticArray, "/diagnostics")
        pub = node.create_publisher(Odometry, f"{prefix}/sim/ground_truth",
                                    QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        tools.wait_for_subscribers(pub, 1, tools.DISCOVERY_TIMEOUT_S, "the emulator")
        # The emulator's /zigbee/rssi writer has matched this reader: nothing it sends is lost.
        tools.wait_for(lambda: emulator_says(lambda v: int(v["rssi_subscribers"]) >= 1), tools.EVENT_TIMEOUT_S,
                       "the emulator's /zigbee/rssi writer to match this subscription")
        sequence = list(range(PERIODS))
        sequence.insert(101, 100)              # a resend of period 100
        for k in sequence:
            msg = Odometry()
            msg.header.frame_id, msg.child_frame_id = "map", "base_link"
            msg.header.stamp.sec, msg.header.stamp.nanosec = k // 100, (k % 100) * 10_000_000
            msg.pose.pose.position.x, msg.pose.pose.position.y = ROBOT_XY
            msg.pose.pose.orientation.w = 1.0
            pub.publish(msg)
            time.sleep(0.002)
        # Every period taken (the resend counted as one), then every reading the emulator counted.
        tools.wait_for(lambda: emulator_says(lambda v: int(v["stamps"]) + int(v["resends"]) == len(sequence)),
                       tools.EVENT_TIMEOUT_S,
                       f"the emulator's diagnostics to count {len(sequence)} ground-truth messages")
        sent = max(int(v["readings"]) for v in tools.diagnostics_values(spinner.got("/diagnostics"),
                                                                       "zigbee_emulator"))
        tools.wait_for(lambda: sum(len(m.points) for m in spinner.got(f"{prefix}/zigbee/rssi")) >= sent, tools.EVENT_TIMEOUT_S,
                       f"the {sent} readings the emulator sent")
        out = []
        for m in spinner.got(f"{prefix}/zigbee/rssi"):
            channels = {c.name: list(c.values) for c in m.channels}
            out.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, [int(i) for i in channels["reader_id"]],
                        channels["rssi_dbm"], [(p.x, p.y, p.z) for p in m.points], m.header.frame_id))
        assert sum(len(ids) for _, ids, *_ in out) == sent, (len(out), sent)
        return out
    finally:
        spinner.close()


@pytest.fixture(scope="module")
def runs(context, launch, tools):
    outage = [1.0, 1.0, 1.4]                    # reader 1 silent for 0.4 s: 2 readings less
    results = {}
    for prefix, seed in (("/a", 11), ("/b", 11), ("/c", 12)):
        node = launch("zigbee_emulator", f"emulator{prefix.strip('/')}", params(seed, outages=outage),
                      remaps=[f"/sim/ground_truth:={prefix}/sim/ground_truth", f"/zigbee/rssi:={prefix}/zigbee/rssi"])
        results[prefix] = drive(context, tools, prefix)
        assert node.stop() == 0, node.text()[-2000:]
    return results


def test_readings_come_at_each_readers_rate_on_the_truth_stamps(runs):
    messages = runs["/a"]
    per_reader = {i: [t for t, ids, _, _, _ in messages for j in ids if j == i] for i in range(3)}
    assert len(per_reader[0]) == 15 and len(per_reader[2]) == 15          # 5 Hz for 3 s
    assert len(per_reader[1]) == 13                                        # 0.4 s outage
    assert not any(1.0 <= t < 1.4 for t in per_reader[1])
    assert np.allclose(np.diff(per_reader[0]), 0.2, atol=1e-6)
    stamps = [t for t, _, _, _, _ in messages]
    assert all(abs(t * 100 - round(t * 100)) < 1e-6 for t in stamps)      # on the 10 ms truth stamps
    assert len(set(stamps)) == len(stamps)                                  # the resend drew nothing


def test_readings_are_integer_dbm_at_the_readers_positions_around_the_law(runs):
    A, n = [-48.0, -50.0, -52.0], [2.2, 2.5, 2.8]
    values = {i: [] for i in range(3)}
    for _, ids, rssi, points, frame in runs["/a"]:
        assert frame == "map"
        for i, r, p in zip(ids, rssi, points):
            assert np.allclose(p, READERS[i], atol=1e-6)
            assert r == int(r)
            values[i].append(r)
    for i in range(3):
        d = np.linalg.norm(READERS[i] - [ROBOT_XY[0], ROBOT_XY[1], TAG])
        mean = A[i] - 10 * n[i] * math.log10(d)
        # 13-15 readings of 3 dB shadowing: the mean within 4 standard errors
        assert abs(np.mean(values[i]) - mean) < 4 * 3.0 / math.sqrt(len(values[i])) + 0.5
        assert 1.0 < np.std(values[i]) < 6.0


def test_the_same_seed_gives_the_same_readings(runs):
    assert runs["/a"] == runs["/b"]
    assert [r for _, _, r, _, _ in runs["/a"]] != [r for _, _, r, _, _ in runs["/c"]]


def test_tag_0_of_a_two_tag_emulator_gives_the_one_tag_readings(runs, context, launch, tools):
    """tags ["", "robot_2"]: tag 0 rides on this namespace's sim/ground_truth with the run's seed and
    draws exactly what the one-tag emulator of run /a drew (robot_2's ground truth stays silent)."""
    node = launch("zigbee_emulator", "emulator_tags", params(11, outages=[1.0, 1.0, 1.4], tags=["", "robot_2"],
                                                              tag_seeds=[-1]),
                  remaps=["/sim/ground_truth:=/t/sim/ground_truth", "/zigbee/rssi:=/t/zigbee/rssi"])
    assert drive(context, tools, "/t") == runs["/a"]
    assert node.stop() == 0, node.text()[-2000:]
    assert "1: robot_2 on /robot_2/sim/ground_truth, seed 12" in node.text()
