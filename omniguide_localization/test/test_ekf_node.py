"""The ekf node over DDS, in lockstep with this test (one /wheel_states, wait for its
/odometry/filtered): tight fusion of emulated RSSI while the robot circles inside the readers, a
20 s ZigBee silence (predict only: the covariance grows, /diagnostics says so) and reconvergence.
During the silence the robot also slips sideways (2.2 cm/s its wheels do not see), so dead reckoning
is 44 cm off when the readers come back."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from omniguide_core.localization.radio import RssiEmulator
from omniguide_core.localization.reading_schedule import ReadingSchedule
from omniguide_core.platform.kinematics import rotation, wheel_speeds_from_body_twist
from omniguide_core.platform.params import RobotParams

pytestmark = pytest.mark.ros

READERS = np.array([[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]])
TRUE_A, TRUE_N = [-48.0, -50.0, -52.0], [2.2, 2.5, 2.8]
TAG = 1.0
PERIOD = 0.01
ANSWER_TIMEOUT_S = 30.0         # per period; the EKF answers in ms, so only a failure waits this long
DURATION_S = 50.0
SILENCE = (15.0, 35.0)
TWIST = np.array([0.1, 0.0, 0.125])          # a 0.8 m circle about (3.0, 5.0)
START = np.array([3.8, 5.0, math.pi / 2])
SLIP = np.array([0.02, -0.01, 0.0])          # world velocity [m/s] the wheels do not see, while silent


def stamp_of(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def to_time(t: float):
    from builtin_interfaces.msg import Time
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def drive_ekf(context, launch, tools, name: str, twist, start, duration_s: float, active, slip=lambda t: None,
              omega_scale: float = 1.0, shadowing_db: float = 2.0, seed: int = 7, volts=None, spin=lambda t: 1.0,
              extra_params=None):
    """Start an ekf (tight, known start) under ``name`` and drive it in lockstep: the robot moves with
    the body ``twist`` from ``start`` (plus ``slip(t)`` world velocity the wheels do not see), its wheels
    reported x omega_scale x spin(t); readers ``active(t)`` report at 5 Hz; ``volts(t)`` (if given)
    published on /wheel_cmd before each wheel state (the voltages of the period it ends; None: nothing
    published), ``extra_params`` over the ekf's parameters. Returns
    (outputs, truths, diagnostics) with outputs [(stamp, pose, 3x3 covariance)]."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Point32
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import ChannelFloat32, JointState, PointCloud
    params = {"mode": "tight", "require_initial_pose": False, "initial_pose_guess": list(map(float, start)),
              "initial_std_guess": [0.05, 0.05, 0.03], "readers": READERS.ravel().tolist(),
              "calibrated_readers": [float(v) for r, a, n in zip(READERS, TRUE_A, TRUE_N) for v in (*r, a, n, 2.0)],
              "tag_height": TAG, "output_smoothing_s": 0.0, "use_sim_time": False, **(extra_params or {})}
    prefix = f"/{name}"
    ekf = launch("ekf", name, params, remaps=[f"/wheel_states:={prefix}/wheel_states",
                                              f"/zigbee/rssi:={prefix}/zigbee/rssi",
                                              f"/odometry/filtered:={prefix}/odometry/filtered",
                                              f"/diagnostics:={prefix}/diagnostics",
                                              f"/wheel_cmd:={prefix}/wheel_cmd"])
    node = rclpy.create_node(f"test_driver_{name}", context=context)
    spinner = tools.Spinner(node)
    outputs: list = []
    arrived = threading.Event()

    def on_output(msg):
        outputs.append((stamp_of(msg), np.array([msg.pose.pose.position.x, msg.pose.pose.position.y,
                                                 2.0 * math.atan2(msg.pose.pose.orientation.z, msg.pose.pose.orientation.w)]),
                        np.array(msg.pose.covariance).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]))
        arrived.set()

    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(Odometry, f"{prefix}/odometry/filtered", on_output, qos)
    spinner.collect(DiagnosticArray, f"{prefix}/diagnostics")
    pub_wheels = node.create_publisher(JointState, f"{prefix}/wheel_states", qos)
    pub_rssi = node.create_publisher(PointCloud, f"{prefix}/zigbee/rssi", qos)
    pub_cmd = node.create_publisher(JointState, f"{prefix}/wheel_cmd", qos)
    try:
        tools.wait_for_subscribers(pub_wheels, 1, tools.DISCOVERY_TIMEOUT_S, "the ekf (wheel states)")
        tools.wait_for_subscribers(pub_rssi, 1, tools.DISCOVERY_TIMEOUT_S, "the ekf (rssi)")
        if volts is not None:
            tools.wait_for_subscribers(pub_cmd, 1, tools.DISCOVERY_TIMEOUT_S, "the ekf (wheel commands)")
        twist = np.asarray(twist, dtype=float)
        omega = wheel_speeds_from_body_twist(twist, RobotParams()) * omega_scale
        emulator = RssiEmulator(READERS, TRUE_A, TRUE_N, shadowing_db=shadowing_db, rng=np.random.default_rng(seed))
        schedule = ReadingSchedule([5.0] * 3, stagger=True)
        truth = np.asarray(start, dtype=float).copy()
        truths = []
        for k in range(int(round(duration_s / PERIOD))):
            t = k * PERIOD
            if k:
                truth = truth + PERIOD * (rotation(truth[2] + 0.5 * PERIOD * twist[2]) @ twist)
                extra = slip(t)
                if extra is not None:
                    truth = truth + PERIOD * extra
            truths.append(truth.copy())
            due = [i for i in schedule.due(t) if i in active(t)]
            if due:
                sample = emulator.sample([truth[0], truth[1], TAG])
                readings = [(i, sample[i][1]) for i in due if sample[i][1] is not None]
                cloud = PointCloud()
                cloud.header.stamp, cloud.header.frame_id = to_time(t), "map"
                cloud.points = [Point32(x=float(READERS[i][0]), y=float(READERS[i][1]), z=float(READERS[i][2]))
                                for i, _ in readings]
                cloud.channels = [ChannelFloat32(name="rssi_dbm", values=[float(r) for _, r in readings]),
                                  ChannelFloat32(name="reader_id", values=[float(i) for i, _ in readings])]
                pub_rssi.publish(cloud)
            if volts is not None and volts(t) is not None:
                command = JointState(name=["wheel_1", "wheel_2", "wheel_3", "wheel_4"])
                command.header.stamp = to_time(t)
                command.effort = [float(v) for v in volts(t)]
                pub_cmd.publish(command)
            wheels = JointState(name=["wheel_1", "wheel_2", "wheel_3", "wheel_4"])
            wheels.header.stamp = to_time(t)
            wheels.position = [0.0] * 4
            wheels.velocity = [float(w) for w in omega * spin(t)]
            arrived.clear()
            count = len(outputs)
            pub_wheels.publish(wheels)
            if not arrived.wait(timeout=ANSWER_TIMEOUT_S) and len(outputs) == count:
                raise AssertionError(f"no /odometry/filtered for t={t:.2f} s; ekf log:\n{ekf.text()[-2000:]}")
            while len(outputs) == count:
                arrived.wait(timeout=0.01)
        tools.wait_for(lambda: any(d["stamp"] >= duration_s - 1.0 for d in
                                   tools.diagnostics_values(spinner.got(f"{prefix}/diagnostics"), "ekf")),
                       tools.EVENT_TIMEOUT_S, "the last diagnostics")
        diagnostics = tools.diagnostics_values(spinner.got(f"{prefix}/diagnostics"), "ekf")
    finally:
        spinner.close()
    code = ekf.stop()
    assert code == 0, ekf.text()[-2000:]
    return outputs, np.array(truths), diagnostics


@pytest.fixture(scope="module")
def lockstep_run(context, launch, tools):
    """The robot circles inside the readers; silence (and a sideways slip) from 15 s to 35 s."""
    silent = lambda t: SILENCE[0] <= t < SILENCE[1]
    return drive_ekf(context, launch, tools, "ekf_silence", TWIST, START, DURATION_S,
                     active=lambda t: () if silent(t) else (0, 1, 2), slip=lambda t: SLIP if silent(t) else None)


def test_every_period_gets_one_estimate_with_its_own_stamp(lockstep_run):
    outputs, truths, _ = lockstep_run
    stamps = np.array([t for t, _, _ in outputs])
    assert len(stamps) == len(truths)
    assert np.allclose(stamps, np.arange(len(truths)) * PERIOD, atol=1e-9)


def test_silence_grows_the_covariance_says_predict_only_and_then_reconverges(lockstep_run):
    outputs, truths, diagnostics = lockstep_run
    t = np.array([s for s, _, _ in outputs])
    pose = np.array([p for _, p, _ in outputs])
    std = np.array([math.sqrt(c[0, 0] + c[1, 1]) for _, _, c in outputs])
    error = np.hypot(*(pose[:, :2] - truths[:, :2]).T)

    def mean_in(values, a, b):
        return float(np.mean(values[(t >= a) & (t < b)]))

    before = mean_in(error, 10.0, 15.0)
    silent = (t >= SILENCE[0] + 0.2) & (t < SILENCE[1])           # the last readings fused by 15.1 s
    assert np.all(np.diff(std[silent]) > 0.0)
    at_end = std[np.argmin(np.abs(t - SILENCE[1] + PERIOD))]
    assert at_end > 2.0 * mean_in(std, 10.0, 15.0)
    drift = error[np.argmin(np.abs(t - SILENCE[1] + PERIOD))]
    assert drift > 0.3 > 3.0 * before                             # dead reckoning alone: the slip is all error
    # measured: 3.2 cm before, 39.5 cm (std 6 -> 14 cm) at the end of the silence, 15 cm 8-10 s after it and
    # 9 cm 12-15 s after (the slip is outside the filter's noise model: it blames part of it on the heading)
    after = mean_in(error, SILENCE[1] + 8.0, SILENCE[1] + 10.0)
    assert after < 0.5 * drift
    assert mean_in(error, SILENCE[1] + 12.0, SILENCE[1] + 15.0) < 0.3 * drift
    assert mean_in(std, SILENCE[1] + 8.0, SILENCE[1] + 10.0) < 1.5 * mean_in(std, 10.0, 15.0)
    modes = [(d["stamp"], d["message"]) for d in diagnostics]
    assert any(SILENCE[0] + 2.0 <= s <= SILENCE[1] and m == "predict-only (zigbee timeout)" for s, m in modes), modes
    assert any(s > SILENCE[1] and m == "ok" for s, m in modes), modes
    assert not any(10.0 <= s < SILENCE[0] and m != "ok" for s, m in modes), modes


def test_resets_initial_pose_at_its_stamp_rviz_now_and_the_service_back_to_the_last(context, launch, tools):
    """Before an initial pose the EKF dead-reckons from its guess; /localization/initial_pose resets it
    at the period of its stamp, /initialpose (RViz) at the next period, /ekf/reset back to the last one."""
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from omniguide_ros.convert import covariance_3x3_to_6x6, pose_to_msg
    ekf = launch("ekf", "ekf_resets", {"mode": "loose", "initial_pose_guess": [0.0, 0.0, 0.0],
                                        "output_smoothing_s": 1.0, "use_sim_time": False},
                 remaps=["/wheel_states:=/r/wheel_states", "/odometry/filtered:=/r/odometry/filtered",
                         "/localization/initial_pose:=/r/localization/initial_pose", "/initialpose:=/r/initialpose",
                         "/ekf/reset:=/r/ekf/reset", "/diagnostics:=/r/diagnostics", "/zigbee/pose:=/r/zigbee/pose"])
    node = rclpy.create_node("test_ekf_resets", context=context)
    spinner = tools.Spinner(node)
    try:
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        spinner.collect(Odometry, "/r/odometry/filtered")
        pub_wheels = node.create_publisher(JointState, "/r/wheel_states", reliable)
        pub_initial = node.create_publisher(PoseWithCovarianceStamped, "/r/localization/initial_pose", latched)
        pub_rviz = node.create_publisher(PoseWithCovarianceStamped, "/r/initialpose", 10)
        reset = node.create_client(Trigger, "/r/ekf/reset")
        tools.wait_for_subscribers(pub_wheels, 1, tools.DISCOVERY_TIMEOUT_S, "the ekf")
        tools.wait_for_subscribers(pub_rviz, 1, tools.DISCOVERY_TIMEOUT_S, "the ekf (/initialpose)")
        # Matched before it is sent: a latched pose that reached the EKF only after its stamp's period
        # would be applied late (a loaded machine's discovery is slower than 30 periods here).
        tools.wait_for_subscribers(pub_initial, 1, tools.DISCOVERY_TIMEOUT_S, "the ekf (/localization/initial_pose)")
        tools.wait_for(reset.service_is_ready, tools.DISCOVERY_TIMEOUT_S, "/ekf/reset")
        omega = wheel_speeds_from_body_twist((0.1, 0.0, 0.0), RobotParams())

        def pose_message(t: float, pose) -> PoseWithCovarianceStamped:
            msg = PoseWithCovarianceStamped()
            msg.header.stamp, msg.header.frame_id = to_time(t), "map"
            msg.pose.pose = pose_to_msg(np.array(pose))
            msg.pose.covariance = covariance_3x3_to_6x6(np.diag([0.01, 0.01, 0.001]))
            return msg

        def period(k: int):
            count = len(spinner.got("/r/odometry/filtered"))
            wheels = JointState(name=["wheel_1", "wheel_2", "wheel_3", "wheel_4"])
            wheels.header.stamp, wheels.velocity = to_time(k * PERIOD), [float(w) for w in omega]
            pub_wheels.publish(wheels)
            tools.wait_for(lambda: len(spinner.got("/r/odometry/filtered")) > count, tools.EVENT_TIMEOUT_S, f"output {k}", period=0.001)
            out = spinner.got("/r/odometry/filtered")[-1]
            return stamp_of(out), np.array([out.pose.pose.position.x, out.pose.pose.position.y])

        outputs = [period(k) for k in range(50)]
        assert outputs[-1][1][0] == pytest.approx(0.1 * 0.49, abs=1e-3)      # dead reckoning from [0, 0, 0]
        pub_initial.publish(pose_message(0.80, [5.0, 6.0, 0.0]))              # ahead of its stamp
        outputs += [period(k) for k in range(50, 100)]
        by_stamp = dict((round(t, 2), xy) for t, xy in outputs)
        assert by_stamp[0.79][0] < 1.0
        assert np.allclose(by_stamp[0.80], [5.0, 6.0], atol=1e-9)             # exactly at its period
        assert by_stamp[0.99][0] == pytest.approx(5.0 + 0.1 * 0.19, abs=1e-3)
        pub_rviz.publish(pose_message(12345.0, [1.0, 2.0, 0.0]))              # RViz: its stamp is not ours
        # the EKF says when it took it (a wait for that event, not a sleep): the next period applies it
        tools.wait_for(lambda: "reset from /initialpose to (1.000, 2.000" in ekf.text(), tools.EVENT_TIMEOUT_S, "the /initialpose reset")
        t, xy = period(100)
        assert np.allclose(xy, [1.0, 2.0], atol=1e-9)
        future = reset.call_async(Trigger.Request())
        tools.wait_for(future.done, tools.EVENT_TIMEOUT_S, "the /ekf/reset answer")
        assert future.result().success
        t, xy = period(101)
        assert np.allclose(xy, [1.0, 2.0], atol=1e-9)                          # the last initial pose: RViz's
    finally:
        spinner.close()
    assert ekf.stop() == 0, ekf.text()[-2000:]


def test_without_wheel_cmd_slip_detection_is_off_and_says_so(lockstep_run):
    _, _, diagnostics = lockstep_run
    assert diagnostics and all(d["slip_detection"] == "off (no /wheel_cmd)" for d in diagnostics)
    assert all(d["slip_periods"] == "0" and d["wheel_slip"] == "False" for d in diagnostics)


def test_while_the_wheels_spin_on_a_wet_patch_the_estimate_withholds_their_motion(context, launch, tools):
    """From 2 s to 3 s the wheels report 3x the robot's motion under full voltage (the chassis goes on
    at its speed): the ekf's slip detector (on /wheel_cmd) flags it within 40 ms, the filter predicts
    with the speeds from before, /diagnostics says so (WARN), and the estimate does not follow the
    wheels' extra 0.2 m."""
    from omniguide_core.localization.ekf import STATUS_WHEEL_SLIP
    params = RobotParams()
    start, twist, duration, burst = np.array([3.0, 5.0, 0.0]), np.array([0.1, 0.0, 0.0]), 5.0, (2.0, 3.0)
    steady = params.viscous_friction * wheel_speeds_from_body_twist(twist, params) / params.motor_gain
    full = params.voltage_limit * steady / np.max(np.abs(steady))
    wet = lambda t: burst[0] <= t < burst[1]
    outputs, truths, diagnostics = drive_ekf(context, launch, tools, "ekf_wheel_slip", twist, start, duration,
                                             active=lambda t: (0, 1, 2), volts=lambda t: full if wet(t) else steady,
                                             spin=lambda t: 3.0 if wet(t) else 1.0)
    pose = np.array([p for _, p, _ in outputs])
    error = np.hypot(*(pose[:, :2] - truths[:, :2]).T)
    end_of_burst = int(round(burst[1] / PERIOD))
    during = [d for d in diagnostics if STATUS_WHEEL_SLIP in d["message"]]
    final = diagnostics[-1]
    print(f"\n  ekf wheel slip: error at the burst's end {error[end_of_burst]:.3f} m, max {error.max():.3f} m, "
          f"slip periods {final['slip_periods']}, slips {final['wheel_slips']}, messages {[d['message'] for d in during]}")
    assert final["slip_detection"] == "on" and final["wheel_slip"] == "False"
    assert int(final["wheel_slips"]) == 1
    assert 95 <= int(final["slip_periods"]) <= 102               # 1 s at 100 Hz, less the detection delay
    assert during and all(d["level"] == 1 for d in during)         # WARN while it slips
    # dead reckoning: 0.2 m off by 3 s. Measured: 0.006 m at the burst's end; afterwards the readers
    # move the estimate within the covariance the withheld motion left (max 0.086 m)
    assert error[end_of_burst] < 0.02
    assert error.max() < 0.12
    assert final["message"] == "ok"


def test_a_wheel_cmd_older_than_the_watchdog_is_taken_for_0_v_so_a_shove_is_not_slip(context, launch, tools):
    """The controller dies at 2 s with 24 V on the motors; the bridge's watchdog puts them at 0 V. From
    2.5 s to 3.5 s someone pushes the robot at three times its speed: the wheels roll with it. An ekf
    that trusted the last /wheel_cmd would see wheels outrunning a 24 V rolling robot, call it slip and
    withhold the motion the wheels measure; this one takes the stale command for 0 V, and follows."""
    params = RobotParams()
    start, twist, duration, shove = np.array([3.0, 5.0, 0.0]), np.array([0.1, 0.0, 0.0]), 5.0, (2.5, 3.5)
    steady = params.viscous_friction * wheel_speeds_from_body_twist(twist, params) / params.motor_gain
    full = params.voltage_limit * steady / np.max(np.abs(steady))
    pushed = lambda t: shove[0] <= t < shove[1]
    runs = {}
    for name, extra in (("ekf_stale_cmd", None), ("ekf_trusting_cmd", {"wheel_cmd_timeout_s": 1000.0})):
        outputs, truths, diagnostics = drive_ekf(
            context, launch, tools, name, twist, start, duration, active=lambda t: (0, 1, 2),
            volts=lambda t: full if t < 2.0 else None, spin=lambda t: 3.0 if pushed(t) else 1.0,
            slip=lambda t: np.array([0.2, 0.0, 0.0]) if pushed(t) else None, extra_params=extra)
        pose = np.array([p for _, p, _ in outputs])
        runs[name] = (np.hypot(*(pose[:, :2] - np.asarray(truths)[:, :2]).T), diagnostics[-1])
    error, final = runs["ekf_stale_cmd"]
    trusting_error, trusting = runs["ekf_trusting_cmd"]
    end_of_shove = int(round(shove[1] / PERIOD))
    print(f"\n  stale /wheel_cmd: error at the shove's end {error[end_of_shove]:.3f} m (trusting the last command: "
          f"{trusting_error[end_of_shove]:.3f} m, slips {trusting['wheel_slips']}); stale periods "
          f"{final['stale_wheel_cmd_periods']}")
    assert int(final["wheel_slips"]) == 0 and int(final["slip_periods"]) == 0
    # every period from 2.1 s (the last command at 1.99 s plus the 0.1 s watchdog) to the last diagnostics
    stale_expected = (final["stamp"] - 2.09) / PERIOD
    assert abs(int(final["stale_wheel_cmd_periods"]) - stale_expected) <= 2, (final["stamp"], stale_expected)
    assert error[end_of_shove] < 0.05                  # measured 0.018 m
    # the contrast: the same run with the watchdog out of the picture withholds the shove
    assert int(trusting["wheel_slips"]) >= 1 and trusting_error[end_of_shove] > 0.1


def test_one_reader_in_view_corrects_the_drift_a_fix_could_not(context, launch, tools):
    """Wheels reading 10 % high, only reader 3 (4.73, 3.13) in view while the robot drives away from it:
    no position fix is possible (the loose filter would dead-reckon), the tight filter keeps correcting
    the range to the reader, here the along-track error."""
    start, twist, duration = np.array([4.73, 4.0, math.pi / 2]), np.array([0.1, 0.0, 0.0]), 30.0
    outputs, truths, diagnostics = drive_ekf(context, launch, tools, "ekf_one_reader", twist, start, duration,
                                             active=lambda t: (2,), omega_scale=1.10)
    pose = np.array([p for _, p, _ in outputs])
    error = np.hypot(*(pose[:, :2] - truths[:, :2]).T)
    dead_reckoning = 0.10 * 0.1 * np.arange(len(truths)) * PERIOD          # 10 % of the distance travelled
    last = slice(-300, None)                                                # the last 3 s
    # measured: dead reckoning 28.5 cm off over the last 3 s, tight with the one reader 15.7 cm (a 10 %
    # speed bias is a ramp the filter follows with a lag; its wheel-noise model does not expect a bias)
    assert np.mean(dead_reckoning[last]) > 0.28
    assert np.mean(error[last]) < 0.65 * np.mean(dead_reckoning[last])
    final = diagnostics[-1]
    assert int(final["accepted_rssi"]) > 100 and final["message"] == "ok"


def test_readings_of_another_tag_are_ignored_and_counted_not_rejected(context, launch, tools):
    """An EKF of tag_id 1 on the shared reader network: the test's readings carry no tag_id
    channel (tag 0), so none is fused (predict-only after the ZigBee timeout) and each message is
    counted in other_tag_messages, none as a rejection."""
    duration = 4.0
    outputs, _, diagnostics = drive_ekf(context, launch, tools, "ekf_tag_1", TWIST, START, duration,
                                        active=lambda t: (0, 1, 2), extra_params={"tag_id": 1})
    schedule = ReadingSchedule([5.0] * 3, stagger=True)
    cloud_stamps = [k * PERIOD for k in range(int(round(duration / PERIOD))) if schedule.due(k * PERIOD)]
    final = diagnostics[-1]
    # every cloud published before the last diagnostics' period (0.5 s of slack for the executor's order)
    published_by = sum(1 for t in cloud_stamps if t <= final["stamp"] - 0.5)
    assert published_by <= int(final["other_tag_messages"]) <= len(cloud_stamps) == 60
    assert not [k for k in final if k.startswith("rejected_")], final
    assert int(final.get("accepted_rssi", 0)) == 0
    assert final["message"] == "predict-only (zigbee timeout)"
    assert len(outputs) == int(round(duration / PERIOD))
