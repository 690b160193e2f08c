"""/cmd_vel, as ros2_controllers' omni_wheel_drive_controller takes it: the controller (no scenario
trajectory, dead reckoning from a known start) integrates body-frame TwistStamped commands into its
reference within goal_speed_mps / goal_accel_mps2, stops cmd_vel_timeout_s (0.5 s, sim time) after
the last one, and refuses (non-finite, wrong frame, stamps far off) or clamps (finite, beyond the
limits) bad ones, counting each on /diagnostics.

The probe plays a teleop at 20 Hz of simulated time: on each /sim/ground_truth of a 20 Hz grid it
publishes the command of a script, stamped with that period. The script drives a square of four
0.5 m legs at 0.1 m/s, strafing (+x, +y, -x, -y in the body frame, heading fixed): each leg streams
its velocity for 5 s then zero for 2 s (a leg is v times its streaming time long, to a period: the
acceleration and deceleration ramps are symmetric), the last one streams for 4.5 s and then stops
publishing, so the timeout ends it (0.5 s more at speed). Then a stream of huge commands (clamped to
0.2 m/s) and silence again.

The same script through the core's VelocityCommandReference, every command on time, is the ideal
reference; the measured ground truth is compared with it and with the controller's own reference.
Nothing here waits on wall-clock speed: every wait is for a sim-time event, with generous bounds.
"""
from __future__ import annotations

import importlib.util
import math
import threading
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location("graph_helpers", Path(__file__).with_name("graph_helpers.py"))
gh = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gh)

pytestmark = [pytest.mark.ros]

START = (1.0, 2.0, 0.0)
SPEED_LIMIT, ACCEL_LIMIT, TIMEOUT_S = 0.2, 0.1, 0.5
LEG_SPEED = 0.1
PERIODS_PER_S = 100
GRID = 5                                 # a command every 5th period: 20 Hz
TELEOP_MAX_LAG_S = 0.01                  # one period: period k+1 waits for the teleop to have handled k (less deadlocks: k itself is held)
LEG_PERIODS, STREAM_PERIODS, LAST_STREAM_PERIODS = 700, 500, 450
LEGS = [(LEG_SPEED, 0.0), (0.0, LEG_SPEED), (-LEG_SPEED, 0.0), (0.0, -LEG_SPEED)]
SQUARE_END = 3 * LEG_PERIODS + LAST_STREAM_PERIODS              # the last command of the square is before this
HUGE_START, HUGE_END = 3000, 3300                                # 3 s of (1e12, 0, 0) m/s
SCRIPT_END = 3800
BOUND_S = 900.0                          # wall-clock bound of each wait (a loaded machine ran the script in ~250 s)


def script(k: int):
    """The body twist published at period k of the script (k % GRID == 0), or None (silence)."""
    if k < 0:
        return None
    if k < 3 * LEG_PERIODS:
        leg, within = divmod(k, LEG_PERIODS)
        return (*LEGS[leg], 0.0) if within < STREAM_PERIODS else (0.0, 0.0, 0.0)
    if k < SQUARE_END:
        return (*LEGS[3], 0.0)
    if HUGE_START <= k < HUGE_END:
        return (1e12, 0.0, 0.0)
    return None


def ideal_reference() -> dict[int, np.ndarray]:
    """The pose of the core's VelocityCommandReference at every period of the script, each command
    taken at the period it is stamped for (the graph's commands can arrive a period or two later)."""
    from omniguide_core.control.laws import Reference
    from omniguide_core.control.velocity_command import TwistLimits, VelocityCommandReference
    limits = TwistLimits.from_planar(SPEED_LIMIT, ACCEL_LIMIT, 0.26)
    reference = VelocityCommandReference(Reference(np.array(START), np.zeros(3), np.zeros(3)), 0.0, limits, TIMEOUT_S)
    poses = {}
    for k in range(SCRIPT_END + 1):
        twist = script(k) if k % GRID == 0 else None
        if twist is not None:
            reference.command(twist, k / PERIODS_PER_S)
        poses[k] = reference.advance(k / PERIODS_PER_S).pose
    return poses


def corner_periods() -> dict[str, int]:
    """Where the robot stands still: before the square, after each leg, after the timeout."""
    return {"start": 0, "leg 1": LEG_PERIODS, "leg 2": 2 * LEG_PERIODS, "leg 3": 3 * LEG_PERIODS,
            "leg 4": HUGE_START - 10}


def twist_msg(stamp_s: float | None, vx=0.0, vy=0.0, wz=0.0, frame="base_link", sec=None):
    from geometry_msgs.msg import TwistStamped

    from omniguide_ros.convert import sec_to_time
    msg = TwistStamped()
    msg.header.frame_id = frame
    if sec is not None:
        msg.header.stamp.sec = sec
    elif stamp_s is not None:
        msg.header.stamp = sec_to_time(stamp_s)
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z = float(vx), float(vy), float(wz)
    return msg


class Teleop:
    """Publishes the script's commands from the probe's /sim/ground_truth callback once ``start`` is set.

    It paces the lockstep simulator as a recorder does (/recorder/progress, the simulator's
    ``recorder_max_lag_s``): after each ground truth it has handled it reports that period, so the
    loop never runs more than TELEOP_MAX_LAG_S of simulated time ahead of it, and a busy machine
    cannot make its commands stale (seen without: 32 stale stamps and 2 extra timeouts at load 7).
    """

    def __init__(self, probe) -> None:
        from geometry_msgs.msg import TwistStamped
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock

        from omniguide_ros.qos import LATCHED
        self.pub = probe.publisher("/cmd_vel", TwistStamped)
        self.progress = probe.publisher("/recorder/progress", Clock, LATCHED)
        self.progress.publish(Clock())            # period 0 may go out
        self.lock = threading.Lock()
        self.k0: int | None = None
        self.sent: list[tuple[int, tuple]] = []
        probe.on("/sim/ground_truth", Odometry, self.on_truth)

    def start(self, k0: int) -> None:
        with self.lock:
            self.k0 = k0

    def on_truth(self, msg) -> None:
        from rosgraph_msgs.msg import Clock
        try:
            self._answer(msg)
        finally:
            self.progress.publish(Clock(clock=msg.header.stamp))

    def _answer(self, msg) -> None:
        with self.lock:
            if self.k0 is None:
                return
            period = round(gh.stamp_s(msg) * PERIODS_PER_S)
            k = period - self.k0
            if k % GRID or any(done == k for done, _ in self.sent[-1:]):
                return
            twist = script(k)
            if twist is None:
                return
            self.pub.publish(twist_msg(period / PERIODS_PER_S, *twist))
            self.sent.append((k, twist))


def controller_counters(probe) -> dict[str, int]:
    values = gh.diagnostic_values(probe.received("/diagnostics"), "omniguide_control")
    return {key: int(float(value)) for key, value in values.items()}


def wait_for_counters(probe, expected: dict[str, int], what: str) -> dict[str, int]:
    def matched():
        got = controller_counters(probe)
        return got if all(got.get(key, 0) == value for key, value in expected.items()) else None
    try:
        return gh.wait_for(matched, 30.0, what)
    except AssertionError:
        raise AssertionError(f"{what}: expected {expected}, /diagnostics says {controller_counters(probe)}") from None


def test_a_square_by_cmd_vel_the_timeout_and_bad_commands(tmp_path, ros_domain, ros_env):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from omniguide_ros.convert import odometry_to_state

    params_file, _ = gh.scenario_params_file(
        "via_points_example", tmp_path,
        [f"initial_pose=[{START[0]}, {START[1]}, {START[2]}]", "controller.feedback=odom"],
        edits={"simulator": {"duration_s": 0.0, "autostart": False, "recorder_max_lag_s": TELEOP_MAX_LAG_S},
               "bridge": {"watchdog_timeout_ms": 500},     # lockstep: a stalled machine is not a dead controller
               "controller": {"scenario_file": "", "goal_speed_mps": SPEED_LIMIT, "goal_accel_mps2": ACCEL_LIMIT,
                              "cmd_vel_timeout_s": TIMEOUT_S}})
    names = ["simulator", "bridge", "controller"]
    with gh.quiet_domain(ros_domain) as domain, gh.Probe(domain, name="cmd_vel_probe") as probe:
        env = dict(ros_env, ROS_DOMAIN_ID=str(domain))
        for topic, kind in (("/sim/ground_truth", Odometry), ("/controller/reference", Odometry),
                            ("/wheel_cmd", JointState), ("/diagnostics", DiagnosticArray)):
            probe.record(topic, kind)
        teleop = Teleop(probe)
        with gh.Nodes(tmp_path, params_file, env, names) as nodes:
            gh.start_loop(probe, names, subscribers=("/odom", "/cmd_vel"))
            gh.wait_for(lambda: gh.sim_time(probe) > 1.0, BOUND_S, "1 s of holding")

            # Bad commands while the robot holds: none may move it.
            now = gh.sim_time(probe)
            bad = [twist_msg(now, vx=math.nan), twist_msg(now, vy=math.inf), twist_msg(now, wz=-math.inf),
                   twist_msg(now, vx=0.1, wz=math.nan), twist_msg(now, vx=0.1, frame="odom")]
            bad_stamps = [twist_msg(now + 1e6, vx=0.1), twist_msg(None, vx=0.1, sec=-5),
                          twist_msg(now - 2.0 * TIMEOUT_S, vx=0.1)]   # older than the timeout on arrival
            cmd_pub = probe.publisher("/cmd_vel", TwistStamped)
            for msg in bad + bad_stamps:
                cmd_pub.publish(msg)
            battery = {"rejected_cmd_vel": len(bad), "rejected_cmd_vel_stamps": len(bad_stamps)}
            wait_for_counters(probe, battery, "the bad commands counted")
            held_from = gh.sim_time(probe)
            gh.wait_for(lambda: gh.sim_time(probe) > held_from + 1.0, BOUND_S, "1 s more of holding")

            # The script, from a period of the 20 Hz grid a little ahead.
            k0 = GRID * math.ceil((gh.sim_time(probe) + 0.3) * PERIODS_PER_S / GRID)
            teleop.start(k0)
            gh.wait_for(lambda: gh.sim_time(probe) > (k0 + SCRIPT_END) / PERIODS_PER_S, BOUND_S,
                        "the square, the timeout and the huge commands")
            n_good = sum(1 for k, _ in teleop.sent if k < SQUARE_END)
            n_huge = sum(1 for k, _ in teleop.sent if k >= HUGE_START)
            counters = wait_for_counters(probe, {**battery, "cmd_vel": n_good + n_huge, "clamped_cmd_vel": n_huge,
                                                 "cmd_vel_timeouts": 2}, "every command counted")
            nodes.assert_alive()

    truth = {round(gh.stamp_s(m) * PERIODS_PER_S): odometry_to_state(m) for _, m in probe.received("/sim/ground_truth")}
    reference = {round(gh.stamp_s(m) * PERIODS_PER_S): odometry_to_state(m)
                 for _, m in probe.received("/controller/reference")}
    ideal = ideal_reference()
    print(f"[cmd_vel] commands sent {len(teleop.sent)} ({n_good} square, {n_huge} huge), controller counters "
          f"{ {k: v for k, v in counters.items() if 'cmd_vel' in k} }")

    # Before the script: the bad commands moved nothing.
    before = [truth[k][1] for k in truth if k < k0]
    drift = max(np.hypot(*(p[:2] - np.array(START[:2]))) for p in before)
    print(f"[cmd_vel] held through the bad commands: drift {1000 * drift:.3f} mm")
    assert drift < 2e-3

    # The square: each corner at rest, against the ideal reference.
    for name, k in corner_periods().items():
        t_pose, expected = truth[k0 + k][1], ideal[k]
        error = float(np.hypot(*(t_pose[:2] - expected[:2])))
        heading = math.degrees(math.remainder(t_pose[2] - START[2], 2 * math.pi))
        print(f"[cmd_vel] {name}: truth ({t_pose[0]:.4f}, {t_pose[1]:.4f}) m, {heading:+.3f} deg; ideal "
              f"({expected[0]:.4f}, {expected[1]:.4f}); error {1000 * error:.2f} mm")
        assert error < 0.012, name
        assert abs(heading) < 0.5, name
    final_k = k0 + HUGE_START - 10
    final_truth, final_reference = truth[final_k][1], reference[final_k][1]
    closure = float(np.hypot(*(final_truth[:2] - np.array(START[:2]))))
    tracking = float(np.hypot(*(final_truth[:2] - final_reference[:2])))
    print(f"[cmd_vel] square closed: {1000 * closure:.2f} mm from the start (ideal "
          f"{1000 * float(np.hypot(*(ideal[HUGE_START - 10][:2] - np.array(START[:2])))):.2f} mm: the last leg "
          f"ends by the timeout); truth vs the controller's reference {1000 * tracking:.2f} mm")
    assert tracking < 0.005
    assert closure < 0.015

    square = [(k, v) for k, (_, _, v) in truth.items() if k0 <= k < k0 + HUGE_START]
    peak = max(float(np.hypot(*v[:2])) for _, v in square)
    print(f"[cmd_vel] square: peak ground speed {peak:.4f} m/s (commanded {LEG_SPEED})")
    assert peak < LEG_SPEED * 1.05

    # The timeout: the reference holds its speed cmd_vel_timeout_s past the last command, then slows down.
    last_command = k0 + max(k for k, _ in teleop.sent if k < SQUARE_END)
    slowing = min(k for k, (_, _, v) in reference.items()
                  if k > last_command and np.hypot(*v[:2]) < LEG_SPEED - 1e-9)
    at_rest = min(k for k, (_, _, v) in reference.items() if k > last_command and not np.any(v))
    settled = min(k for k, (_, _, v) in truth.items() if k > at_rest and np.hypot(*v[:2]) < 0.002)
    print(f"[cmd_vel] timeout: the reference slows {(slowing - last_command) / PERIODS_PER_S:.2f} s after the last "
          f"command, at rest {(at_rest - last_command) / PERIODS_PER_S:.2f} s after it; the robot below 2 mm/s "
          f"{(settled - last_command) / PERIODS_PER_S:.2f} s after it")
    assert (slowing - last_command) / PERIODS_PER_S == pytest.approx(TIMEOUT_S + 0.01, abs=1e-6)
    stop_s = TIMEOUT_S + 0.01 + LEG_SPEED / ACCEL_LIMIT     # the first stale period, then the deceleration
    assert (at_rest - last_command) / PERIODS_PER_S == pytest.approx(stop_s, abs=0.011)
    assert (settled - last_command) / PERIODS_PER_S < TIMEOUT_S + LEG_SPEED / ACCEL_LIMIT + 2.0
    rest = [truth[k][1] for k in range(settled, k0 + HUGE_START) if k in truth]
    creep = max(float(np.hypot(*(p[:2] - rest[0][:2]))) for p in rest)
    print(f"[cmd_vel] held after the stop: moved {1000 * creep:.3f} mm over {len(rest) / PERIODS_PER_S:.1f} s")
    assert creep < 1e-3

    # The huge commands: clamped to the speed limit, and stopped by the timeout again.
    huge_reference = max(float(np.hypot(*v[:2])) for k, (_, _, v) in reference.items() if k >= k0 + HUGE_START)
    huge_truth = max(float(np.hypot(*v[:2])) for k, (_, _, v) in truth.items() if k >= k0 + HUGE_START)
    end_speed = float(np.hypot(*truth[max(truth)][2][:2]))
    print(f"[cmd_vel] 1e12 m/s commanded: reference peak {huge_reference:.6f} m/s, ground {huge_truth:.4f} m/s "
          f"(limit {SPEED_LIMIT}); {end_speed * 1000:.2f} mm/s at the end")
    assert huge_reference == pytest.approx(SPEED_LIMIT, abs=1e-9)
    assert huge_truth < SPEED_LIMIT * 1.05
    assert end_speed < 0.002

    # Nothing non-finite was commanded.
    efforts = np.array([m.effort for _, m in probe.received("/wheel_cmd")])
    assert efforts.size and np.all(np.isfinite(efforts))
