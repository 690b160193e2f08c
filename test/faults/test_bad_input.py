"""Bad input on every subscribed topic of every node: rejected and counted, the node keeps running,
nothing it publishes holds a NaN or an inf.

Each node kind is started once for the module, on a DDS domain of its own, with a probe playing
its neighbours (and /clock: every node but the simulator runs on sim time). On each topic the probe
sends a battery: NaN, +-inf, empty and wrong-length arrays, huge values (1e12, 1e308), stamps
1e6 s ahead and negative ones, a past stamp, wrong frames where the node checks frames, then good
messages. The node must answer the good ones, show every rejection in its /diagnostics counters
(exactly: EXPECTED_COUNTERS), exit 0 on SIGINT, and every float field of every message it published
must be finite. Fixed-size arrays (the float64[36] covariances) cannot have a wrong length (rosidl
refuses them on assignment) and builtin_interfaces/Time holds integers only, so neither is sent.

What a bad stamp is, per node: a message stamped more than MAX_STAMP_LEAD_S (1 s) ahead of the
node's clock (sim time from /clock) is refused (once that clock has started: at 0 it has not, and nothing is ahead of it): the nodes only move forward in time, so one such
stamp accepted would make every later message look late (the bridge, the EKF, the controller and
the emulator stopped answering altogether). An event executed at its stamp (an initial pose) may
be MAX_SCHEDULE_LEAD_S (60 s) ahead. A negative stamp is no time of a graph that starts at 0. A
stamp older than the last one is late: counted, dropped (the bridge and the controller jump back and
start over beyond time_jump_back_s, 1 s; the batteries stay within that). Huge values beyond
MAX_ABS_STATE (1e9) are no physical state; volts are the exception: the bridge's DAC and the
simulator's amplifier clip them to their rails (counted: saturated_commands, clamped_voltages).

| node | topic | sent here | stamp rule | counters |
|---|---|---|---|---|
| simulator | /sim/motor_voltage | effort NaN, +-inf, [], 3 and 5 values; 1e12 and 1e308 V (clipped) | lockstep: only the awaited period is applied; a stamp after it (+1e6 s) or negative was never published: refused; an earlier one (0) is a resend's duplicate: ignored | rejected_voltages, rejected_voltage_stamps, stale_voltages, clamped_voltages |
| simulator | /sim/wheel_brake | nothing: std_msgs/Bool has no float and no stamp | | |
| bridge | /sim/wheel_states | position NaN, +-inf, [], 3 and 5 values, 1e12, 1e308; NaN velocity and effort (unused: accepted) | > 1 s ahead of /clock, or negative: refused; older than the last: late | rejected_wheel_states, rejected_wheel_stamps, late_wheel_states |
| bridge | /wheel_cmd | stamps only; the content (NaN, inf, lengths, absurd volts) is test_graph_faults.py f | > 1 s ahead of the last latched period (it would disarm the watchdog) or negative: refused; older: applied (the latest command sets the DACs) | rejected_command_stamps |
| controller | /odometry/filtered (/odom, /sim/ground_truth: the same callback, by `feedback`) | pose and twist NaN, +-inf, 1e12, 1e308; zero and huge quaternions | as the bridge's | rejected_feedback, rejected_feedback_stamps, late_feedback |
| controller | /localization/initial_pose | NaN, 1e12, frame odom, zero quaternion, asymmetric and NaN covariance | executed at its stamp: > 60 s ahead or negative refused; earlier: at the next period | rejected_initial_poses, rejected_initial_pose_stamps |
| controller | /goal_pose | NaN, inf, 1e12, 1e308, zero quaternion, frame odom | none for a map goal (RViz stamps wall time): the good goal is stamped +1e6 s | rejected_goals |
| zigbee_emulator | /sim/ground_truth | as the controller's feedback | as the bridge's | rejected_truth, rejected_truth_stamps, late_truth |
| localizer | /zigbee/rssi | stamps only; the content is omniguide_localization/test/test_localizer_node.py | as the bridge's | rejected_stamp, rejected_out_of_order |
| localizer | /odom (while it initializes) | as the controller's feedback | as the bridge's | rejected_odometry_invalid, rejected_odometry_stamp, rejected_odometry_out_of_order |
| ekf | /wheel_states | velocity NaN, +-inf, [], 3 and 5 values, 1e12, 1e308; NaN position (accepted: the angles only bridge a gap of more than 0.1 s, and NaN ones do not) | as the bridge's | rejected_wheel_states, rejected_wheel_states_stamp, late_wheel_states |
| ekf | /wheel_cmd | effort NaN, +-inf, [], 3 and 5 values, 1e12, 1e308, then a good one (its slip detector on from then) | none: the latest command is the voltage of the next period | rejected_wheel_cmd, wheel_slips |
| ekf (tight) | /zigbee/rssi | NaN, inf, 1e12 dBm, unknown reader, a point at 1e30 (Point32 is float32), no channels, lengths that disagree, frame odom | > 1 s ahead or negative: refused; older than history_s (3 s): the filter's too_old | rejected_rssi_* |
| ekf (loose) | /zigbee/pose | NaN, 1e12, inf and 1e308 covariance, frame odom, zero and asymmetric covariance | as /zigbee/rssi | rejected_fix_invalid, rejected_fix_stamp |
| ekf | /localization/initial_pose | as the controller's, and a negative-definite covariance | as the controller's | rejected_initial_pose_invalid, rejected_initial_pose_stamp |
| ekf | /initialpose | NaN, 1e12, 1e308 covariance, frame odom, zero quaternion | none: a reset now (RViz stamps wall time); the good one carries a wall-clock stamp | rejected_rviz_initialpose_invalid |

Measured numbers are printed (pytest -s) with the prefix "[bad input]".
"""
from __future__ import annotations

import array
import math
import os
import sys
import time
import zlib
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import graph_helpers as gh  # noqa: E402

pytestmark = [pytest.mark.ros]

NAN, INF = float("nan"), float("inf")
FUTURE_S = 1e6                    # how far ahead the future stamps are
NODE_START_TIMEOUT_S = 60.0       # generous: the machine may be shared
ANSWER_TIMEOUT_S = 10.0
COUNTERS_TIMEOUT_S = 6.0          # /diagnostics comes at 1 Hz
SCENARIO = "experiment_line"
FUSED = ["controller.feedback=fused"]   # the localization nodes get their parameters only in a fused run
ODOM = ["controller.feedback=odom"]     # the simulator's and the bridge's runs: no localization, no initialization
GOOD_VOLTS = [2.0, 2.0, 2.0, 2.0]       # every wheel the same way: the robot turns
POSE = (3.0, 5.0, 0.3)            # among the thesis's readers [m, m, rad]
STATUS = {"simulator": "omniguide_sim", "bridge": "omniguide_fpga_bridge", "controller": "omniguide_control",
          "zigbee_emulator": "omniguide_localization: zigbee_emulator",
          "localizer": "omniguide_localization: localizer", "ekf": "omniguide_localization: ekf"}


def report(line: str) -> None:
    print(f"[bad input] {line}", flush=True)


# ------------------------------------------------------------------------------------------
# Every float of a message
# ------------------------------------------------------------------------------------------

def non_finite_fields(value: Any, path: str = "") -> list[str]:
    """Paths of the NaN and inf floats anywhere in a rosidl message (nested messages, arrays, sequences)."""
    if hasattr(value, "get_fields_and_field_types"):
        found = []
        for name in value.get_fields_and_field_types():
            found += non_finite_fields(getattr(value, name), f"{path}.{name}")
        return found
    if isinstance(value, (float, np.floating)):
        return [] if math.isfinite(value) else [f"{path} = {value}"]
    if isinstance(value, (list, tuple, array.array, np.ndarray)):
        found = []
        for i, item in enumerate(value):
            found += non_finite_fields(item, f"{path}[{i}]")
        return found
    return []


def set_field(msg: Any, path: str, value: Any) -> Any:
    """``msg`` with the field at ``path`` (e.g. 'pose.pose.position.x', 'pose.covariance[1]') set."""
    *parents, last = path.split(".")
    target = msg
    for name in parents:
        target = getattr(target, name)
    if last.endswith("]"):
        name, index = last[:-1].split("[")
        getattr(target, name)[int(index)] = value
    else:
        setattr(target, last, value)
    return msg


# ------------------------------------------------------------------------------------------
# Messages
# ------------------------------------------------------------------------------------------

def stamp(t: float):
    from omniguide_ros.convert import sec_to_time
    return sec_to_time(t)


def joint_state(t: float, position=None, velocity=None, effort=None):
    from omniguide_ros.convert import WHEEL_NAMES, make_joint_state
    msg = make_joint_state(stamp(t), "base_link", WHEEL_NAMES)
    msg.position, msg.velocity, msg.effort = ([float(v) for v in values or []]
                                              for values in (position, velocity, effort))
    return msg


def odometry(t: float, pose=POSE, frame: str = "map"):
    from omniguide_ros.convert import make_odometry
    return make_odometry(stamp(t), frame, "base_link", np.array(pose), np.zeros(3))


def pose_with_covariance(t: float, pose=POSE, frame: str = "map", std=(0.1, 0.1, 0.05)):
    from omniguide_localization.common import make_pose_with_covariance
    msg = make_pose_with_covariance(stamp(t), np.array(pose), np.diag(np.square(std)))
    msg.header.frame_id = frame
    return msg


def goal(t: float, pose, frame: str = "map"):
    from geometry_msgs.msg import PoseStamped

    from omniguide_ros.convert import pose_to_msg
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = stamp(t), frame
    msg.pose = pose_to_msg(np.array(pose))
    return msg


def clock(t: float):
    from rosgraph_msgs.msg import Clock
    return Clock(clock=stamp(t))


# Bad variants of an Odometry / a pose: (label, field path, value).
BAD_ODOMETRY = [("nan x", "pose.pose.position.x", NAN), ("inf vx", "twist.twist.linear.x", INF),
                ("-inf wz", "twist.twist.angular.z", -INF), ("1e12 x", "pose.pose.position.x", 1e12),
                ("1e308 vy", "twist.twist.linear.y", 1e308), ("zero quaternion", "pose.pose.orientation.w", 0.0),
                ("huge quaternion", "pose.pose.orientation.z", 1e308)]
BAD_INITIAL_POSE = [("nan x", "pose.pose.position.x", NAN), ("1e12 y", "pose.pose.position.y", 1e12),
                    ("frame odom", "header.frame_id", "odom"), ("zero quaternion", "pose.pose.orientation.w", 0.0),
                    ("asymmetric covariance", "pose.covariance[1]", 0.5),
                    ("nan covariance", "pose.covariance[7]", NAN)]
BAD_GOALS = [("nan x", "pose.position.x", NAN), ("inf y", "pose.position.y", INF),
             ("1e12 x", "pose.position.x", 1e12), ("1e308 y", "pose.position.y", 1e308),
             ("zero quaternion", "pose.orientation.w", 0.0), ("frame odom", "header.frame_id", "odom")]
BAD_ARRAYS = [("nan", [NAN, 0.1, 0.1, 0.1]), ("inf", [0.1, INF, 0.1, 0.1]), ("-inf", [0.1, 0.1, -INF, 0.1]),
              ("empty", []), ("3 values", [0.1, 0.1, 0.1]), ("5 values", [0.1] * 5),
              ("1e12", [0.1, 1e12, 0.1, 0.1]), ("1e308", [1e308, 0.1, 0.1, 0.1])]
BAD_STAMPS = [("+1e6 s", FUTURE_S), ("negative", None)]   # None: -1 s


def bad_stamp(offset: float | None, now: float) -> float:
    return -1.0 if offset is None else now + offset


# ------------------------------------------------------------------------------------------
# One node kind under test
# ------------------------------------------------------------------------------------------

@dataclass
class Run:
    """What one node did with its batteries; the tests judge it."""
    node: str
    diagnostics: dict[str, str]
    outputs: dict[str, list[Any]]
    alive_after: bool
    exit_codes: dict[str, int | None]
    answers: dict[str, bool]         # what the node had to answer after the bad input, and whether it did
    expected: dict[str, int]         # the counters it had to show
    facts: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0


class Rig:
    """The node processes, and a probe on their domain that records their outputs and publishes
    their inputs (and /clock)."""

    def __init__(self, probe: gh.Probe, nodes: gh.Nodes, pubs: dict[str, Any], outputs: list[str]) -> None:
        self.probe, self.nodes, self.pubs, self.outputs = probe, nodes, pubs, outputs

    def send(self, topic: str, *msgs: Any) -> None:
        for msg in msgs:
            self.pubs[topic].publish(msg)

    def tick(self, t: float) -> None:
        self.pubs["/clock"].publish(clock(t))

    def stamps(self, topic: str) -> list[float]:
        return [gh.stamp_s(msg) for _, msg in self.probe.received(topic)]

    def has(self, topic: str, t: float) -> bool:
        return any(abs(s - t) < 1e-6 for s in self.stamps(topic))

    def wait_output(self, topic: str, t: float, what: str = "") -> None:
        gh.wait_for(lambda: self.alive() and self.has(topic, t), ANSWER_TIMEOUT_S,
                    f"{topic} stamped {t:.3f} s {what}".strip())

    def alive(self) -> bool:
        self.nodes.assert_alive()
        return True

    def latched(self, topic: str, msg: Any, sync: Callable[[], None]) -> None:
        """Publish on a latched topic (depth 1 at the node: a burst would overwrite all but the
        last), then ``sync``: two periods answered after it, so its callback has run before the next.

        Waiting for the acknowledgement instead costs a DDS heartbeat period (~3 s) per message;
        the periods published after it reach the node after it (one participant to another)."""
        self.pubs[topic].publish(msg)
        sync()
        sync()

    def finish(self, node: str, expected: dict[str, int], answers: dict[str, bool], began: float, **facts) -> Run:
        """Wait for /diagnostics to show ``expected`` (or time out), then stop the node (SIGINT)."""
        deadline = time.monotonic() + COUNTERS_TIMEOUT_S
        while time.monotonic() < deadline and not counters_match(self.diagnostics(node), expected):
            time.sleep(0.05)
        diagnostics = self.diagnostics(node)
        alive = all(self.nodes.alive(name) for name in self.nodes.graph.nodes)
        exit_codes = self.nodes.graph.stop()
        outputs = {topic: [msg for _, msg in self.probe.received(topic)] for topic in self.outputs}
        wall = time.monotonic() - began
        report(f"{node}: {wall:.1f} s, diagnostics {diagnostics}")
        return Run(node, diagnostics, outputs, alive, exit_codes, answers, expected, facts, wall)

    def diagnostics(self, node: str) -> dict[str, str]:
        return gh.diagnostic_values(self.probe.received("/diagnostics"), STATUS[node])


def counters_match(values: dict[str, str], expected: dict[str, int]) -> bool:
    return bool(values) and all(int(float(values.get(key, "0"))) == count for key, count in expected.items())


def latched_qos():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


@contextmanager
def rig(ros_env: dict[str, str], out: Path, names: list[str], params_file: Path,
        outputs: dict[str, type], inputs: dict[str, tuple[type, Any]], subscribed_later: tuple[str, ...] = ()):
    """``names`` started on a DDS domain of their own (claimed like conftest's private_domain_env),
    once they subscribe to every input but ``subscribed_later``."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock

    from omniguide_cli.dds import claim_domain_id
    domain, lock = claim_domain_id(zlib.crc32(f"{os.getpid()}:{__name__}:{names}".encode()))
    try:
        env = dict(ros_env, ROS_DOMAIN_ID=str(domain))
        with gh.Probe(domain, name="bad_input_probe") as probe:
            for topic, msg_type in {**outputs, "/diagnostics": DiagnosticArray}.items():
                probe.record(topic, msg_type)
            pubs = {topic: probe.publisher(topic, msg_type, qos) for topic, (msg_type, qos) in inputs.items()}
            if "simulator" not in names:
                pubs["/clock"] = probe.publisher("/clock", Clock)
            with gh.Nodes(out, params_file, env, names) as nodes:
                test_rig = Rig(probe, nodes, pubs, [*outputs, "/diagnostics"])
                gh.wait_for(lambda: test_rig.alive() and set(names) <= set(probe.node.get_node_names()),
                            NODE_START_TIMEOUT_S, f"nodes {names}")
                for topic, pub in pubs.items():
                    if topic in subscribed_later:
                        continue
                    gh.wait_for(lambda: test_rig.alive() and pub.get_subscription_count() >= 1,
                                NODE_START_TIMEOUT_S, f"a subscriber on {topic}")
                yield test_rig
    finally:
        lock.close()


def params_for(out: Path, overrides: list[str] = (), edits: dict | None = None) -> tuple[Path, dict]:
    return gh.scenario_params_file(SCENARIO, out, list(overrides), edits=edits)


# ------------------------------------------------------------------------------------------
# simulator: /sim/motor_voltage, answered period by period as the bridge would
# ------------------------------------------------------------------------------------------

def at_period(t: float) -> float:
    return t


def ahead(t: float) -> float:
    return t + FUTURE_S


def negative(t: float) -> float:
    return -1.0


def first_period(t: float) -> float:
    return 0.0


# One list of (effort, stamp of the period t) per period: the bad ones first, then (unless the bad
# one is applied: the clipped volts) the good answer.
SIM_SCRIPT = [
    [(GOOD_VOLTS, at_period)],
    [(GOOD_VOLTS, at_period)],
    *[[(effort, at_period), (GOOD_VOLTS, at_period)] for _, effort in BAD_ARRAYS[:6]],
    [(GOOD_VOLTS, ahead), (GOOD_VOLTS, at_period)],
    [(GOOD_VOLTS, negative), (GOOD_VOLTS, at_period)],
    [(GOOD_VOLTS, first_period), (GOOD_VOLTS, at_period)],
    [([1e12] * 4, at_period)],
    [([1e308] * 4, at_period)],
    [(GOOD_VOLTS, at_period)], [(GOOD_VOLTS, at_period)], [(GOOD_VOLTS, at_period)],
]


class LockstepBridge:
    """Answers each new /sim/wheel_states period with the next batch of SIM_SCRIPT."""

    def __init__(self, probe: gh.Probe, script) -> None:
        from sensor_msgs.msg import JointState
        self.script = list(script)
        self.answered: list[float] = []
        self.pub = probe.publisher("/sim/motor_voltage", JointState)
        probe.on("/sim/wheel_states", JointState, self.on_period)

    def on_period(self, msg) -> None:
        t = gh.stamp_s(msg)
        if t in self.answered or len(self.answered) >= len(self.script):
            return
        batch = self.script[len(self.answered)]
        self.answered.append(t)
        for effort, stamp_of in batch:
            self.pub.publish(joint_state(stamp_of(t), effort=effort))


@pytest.fixture(scope="module")
def simulator_run(ros_env, tmp_path_factory) -> Run:
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    out = tmp_path_factory.mktemp("simulator")
    # No timeout while the batteries run: a missed period would mean an answer was lost.
    params_file, _ = params_for(out, ODOM, edits={"simulator": {"autostart": False, "duration_s": 0.0,
                                                                "lockstep_timeout_s": 30.0}})
    began = time.monotonic()
    outputs = {"/sim/wheel_states": JointState, "/sim/ground_truth": Odometry, "/clock": Clock}
    with rig(ros_env, out, ["simulator"], params_file, outputs, {}) as r:
        bridge = LockstepBridge(r.probe, SIM_SCRIPT)
        gh.wait_for(lambda: r.alive() and bridge.pub.get_subscription_count() >= 1, NODE_START_TIMEOUT_S,
                    "the simulator on /sim/motor_voltage")
        r.probe.wait_for_publishers("/sim/wheel_states", 1)
        assert r.probe.call_trigger("/simulator/start").success
        gh.wait_for(lambda: r.alive() and len(bridge.answered) == len(SIM_SCRIPT), ANSWER_TIMEOUT_S,
                    "every period of the script answered")
        next_period = len(SIM_SCRIPT) * 0.01
        r.wait_output("/sim/wheel_states", next_period, "(the period after the script)")
        return r.finish("simulator", EXPECTED_COUNTERS["simulator"], {
            "the period after the bad voltages published": True}, began, answered=bridge.answered)


# ------------------------------------------------------------------------------------------
# bridge: /sim/wheel_states (the probe is the simulator) and the stamps of /wheel_cmd
# ------------------------------------------------------------------------------------------

BRIDGE_PERIOD_S = 0.01


WHEEL_RATE = 1.0   # rad/s on every wheel: the robot turns on the spot


def wheel_angles(k: int) -> list[float]:
    return [WHEEL_RATE * BRIDGE_PERIOD_S * k] * 4


@pytest.fixture(scope="module")
def bridge_run(ros_env, tmp_path_factory) -> Run:
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool
    out = tmp_path_factory.mktemp("bridge")
    params_file, _ = params_for(out, ODOM, edits={"bridge": {"tcp_enabled": False}})
    began = time.monotonic()
    outputs = {"/wheel_states": JointState, "/odom": Odometry, "/sim/motor_voltage": JointState,
               "/sim/wheel_brake": Bool}
    inputs = {"/sim/wheel_states": (JointState, None), "/wheel_cmd": (JointState, None)}
    with rig(ros_env, out, ["bridge"], params_file, outputs, inputs) as r:
        good: list[float] = []

        def period(k: int, *before, **fields) -> None:
            t = k * BRIDGE_PERIOD_S
            r.tick(t)
            r.send("/sim/wheel_states", *before, joint_state(t, position=wheel_angles(k), **fields))
            good.append(t)
            r.wait_output("/wheel_states", t)

        for k in range(3):
            period(k)
        t3 = 3 * BRIDGE_PERIOD_S
        period(3, *(joint_state(t3, position=values) for _, values in BAD_ARRAYS))
        period(4, *(joint_state(bad_stamp(offset, 4 * BRIDGE_PERIOD_S), position=wheel_angles(4))
                    for _, offset in BAD_STAMPS))
        period(5, joint_state(1 * BRIDGE_PERIOD_S, position=wheel_angles(1)))            # late
        period(6, velocity=[NAN, INF, 0.0, 0.0], effort=[NAN, -INF, 0.0, 0.0])         # unused fields
        for k in range(7, 10):
            period(k)
        last = good[-1]
        # The command side: the period at `last` waits for its command.
        r.send("/wheel_cmd", *(joint_state(bad_stamp(offset, last), effort=GOOD_VOLTS) for _, offset in BAD_STAMPS),
               joint_state(last, effort=GOOD_VOLTS), joint_state(good[2], effort=GOOD_VOLTS))
        r.wait_output("/sim/motor_voltage", good[2], "(the late command)")
        return r.finish("bridge", EXPECTED_COUNTERS["bridge"], {
            "/wheel_states for the last period": r.has("/wheel_states", last),
            "/sim/motor_voltage for the last period": r.has("/sim/motor_voltage", last)},
            began, good=good, commanded=[last, good[2]])


# ------------------------------------------------------------------------------------------
# controller: fused feedback, waiting for the initial pose (so it listens to all three topics)
# ------------------------------------------------------------------------------------------

CONTROL_PERIOD_S = 0.01


@pytest.fixture(scope="module")
def controller_run(ros_env, tmp_path_factory) -> Run:
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import JointState
    out = tmp_path_factory.mktemp("controller")
    # No scenario trajectory: after the initial pose the controller holds, and a goal is the only path.
    params_file, params = params_for(out, FUSED, edits={"controller": {"scenario_file": ""}})
    assert params["controller"]["wait_for_initial_pose"] and params["controller"]["feedback"] == "fused"
    began = time.monotonic()
    outputs = {"/wheel_cmd": JointState, "/controller/state": JointState, "/controller/reference": Odometry,
               "/controller/path": PathMsg}
    inputs = {"/odometry/filtered": (Odometry, None), "/goal_pose": (PoseStamped, None),
              "/localization/initial_pose": (PoseWithCovarianceStamped, latched_qos())}
    with rig(ros_env, out, ["controller"], params_file, outputs, inputs) as r:
        good: list[float] = []

        def next_t() -> float:
            return len(good) * CONTROL_PERIOD_S

        def period(*before) -> float:
            t = next_t()
            r.tick(t)
            r.send("/odometry/filtered", *before, odometry(t))
            good.append(t)
            r.wait_output("/wheel_cmd", t)
            return t

        for _ in range(3):
            period()
        period(*(set_field(odometry(next_t()), path, value) for _, path, value in BAD_ODOMETRY))
        period(*(odometry(bad_stamp(offset, next_t())) for _, offset in BAD_STAMPS))
        period(odometry(good[1]))                                                           # late
        # /localization/initial_pose, one at a time (latched, depth 1)
        for _, path, value in BAD_INITIAL_POSE:
            r.latched("/localization/initial_pose", set_field(pose_with_covariance(good[-1]), path, value), period)
        for _, offset in BAD_STAMPS:
            r.latched("/localization/initial_pose", pose_with_covariance(bad_stamp(offset, good[-1])), period)
        init_stamp = good[-1] + 5 * CONTROL_PERIOD_S
        r.latched("/localization/initial_pose", pose_with_covariance(init_stamp), period)
        while good[-1] < init_stamp + 2 * CONTROL_PERIOD_S:
            period()
        r.wait_output("/controller/state", good[-1], "(after the initial pose)")
        # /goal_pose in the map, now that the controller has an initial pose
        r.send("/goal_pose", *(set_field(goal(good[-1], POSE), path, value) for _, path, value in BAD_GOALS),
               goal(good[-1] + FUTURE_S, (POSE[0] + 0.3, POSE[1], POSE[2])))
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        while r.probe.count("/controller/path") < 1:
            assert time.monotonic() < deadline, "no /controller/path for the good goal"
            period()
        for _ in range(3):
            period()
        r.wait_output("/controller/state", good[-1])
        state_stamps = r.stamps("/controller/state")
        return r.finish("controller", EXPECTED_COUNTERS["controller"], {
            "/wheel_cmd for the last period": r.has("/wheel_cmd", good[-1]),
            "a path for the good goal": r.probe.count("/controller/path") >= 1},
            began, good=good, init_stamp=init_stamp, first_state=min(state_stamps))


# ------------------------------------------------------------------------------------------
# zigbee_emulator: /sim/ground_truth
# ------------------------------------------------------------------------------------------

TRUTH_PERIOD_S = 0.1


@pytest.fixture(scope="module")
def emulator_run(ros_env, tmp_path_factory) -> Run:
    return emulator_battery(ros_env, tmp_path_factory.mktemp("zigbee_emulator"), with_clock=True)


@pytest.fixture(scope="module")
def emulator_before_clock_run(ros_env, tmp_path_factory) -> Run:
    """The same battery with no /clock at all: which of a node's subscriptions the executor serves
    first is its choice, so a node must judge stamps before its first /clock too (check_stamp
    against the newest stamp on the topic). Judging nothing, an emulator took the +1e6 s stamp
    for its time and counted every good period after it late."""
    return emulator_battery(ros_env, tmp_path_factory.mktemp("zigbee_emulator_no_clock"), with_clock=False)


def emulator_battery(ros_env, out: Path, with_clock: bool) -> Run:
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud
    params_file, _ = params_for(out, FUSED)
    began = time.monotonic()
    with rig(ros_env, out, ["zigbee_emulator"], params_file, {"/zigbee/rssi": PointCloud},
             {"/sim/ground_truth": (Odometry, None)}) as r:
        good: list[float] = []

        def period(k: int, *before) -> float:
            t = k * TRUTH_PERIOD_S
            if with_clock:
                r.tick(t)
            r.send("/sim/ground_truth", *before, odometry(t))
            good.append(t)
            return t

        for k in range(3):
            period(k)
        t3 = 3 * TRUTH_PERIOD_S
        period(3, *(set_field(odometry(t3), path, value) for _, path, value in BAD_ODOMETRY))
        period(4, *(odometry(bad_stamp(offset, 4 * TRUTH_PERIOD_S)) for _, offset in BAD_STAMPS))
        period(5, odometry(1 * TRUTH_PERIOD_S))                                             # late
        for k in range(6, 14):   # every reader is due several times after the battery
            period(k)
        run = r.finish("zigbee_emulator", EXPECTED_COUNTERS["zigbee_emulator"], {}, began, good=good)
        run.answers["readings after the bad truth"] = any(gh.stamp_s(m) > 5 * TRUTH_PERIOD_S
                                                          for m in run.outputs["/zigbee/rssi"])
        return run


# ------------------------------------------------------------------------------------------
# localizer: the stamps of /zigbee/rssi, and /odom while it initializes
# ------------------------------------------------------------------------------------------

RSSI_PERIOD_S = 0.2


def rssi_cloud(t: float, readers: np.ndarray, calibrations, xy=POSE[:2], tag_height: float = 1.0):
    """Noise-free readings of every reader for a tag at ``xy``, by its calibrated law (2.1)."""
    from omniguide_localization.common import make_rssi_cloud
    readings = []
    for i, reader in enumerate(readers):
        distance = float(np.linalg.norm(reader - [xy[0], xy[1], tag_height]))
        readings.append((i, calibrations[i][0] - 10.0 * calibrations[i][1] * math.log10(distance)))
    return make_rssi_cloud(stamp(t), readers, readings)


def layout_of(params: dict) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """The readers and their calibrated (A, n), from a node's parameters."""
    readers = np.array(params["readers"]).reshape(-1, 3)
    rows = np.array(params["calibrated_readers"]).reshape(-1, 6)
    calibrations = [next((row[3], row[4]) for row in rows if np.allclose(row[:3], reader)) for reader in readers]
    return readers, calibrations


@pytest.fixture(scope="module")
def localizer_run(ros_env, tmp_path_factory) -> Run:
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud
    out = tmp_path_factory.mktemp("localizer")
    params_file, params = params_for(out, FUSED)
    assert params["localizer"]["auto_initialize"] and params["localizer"]["init_refine"]
    readers, calibrations = layout_of(params["localizer"])
    began = time.monotonic()
    outputs = {"/zigbee/pose": PoseWithCovarianceStamped, "/goal_pose": PoseStamped,
               "/localization/initial_pose": PoseWithCovarianceStamped}
    inputs = {"/zigbee/rssi": (PointCloud, None), "/odom": (Odometry, None)}
    with rig(ros_env, out, ["localizer"], params_file, outputs, inputs, subscribed_later=("/odom",)) as r:
        good: list[float] = []

        def period(k: int, *before) -> float:
            t = k * RSSI_PERIOD_S
            r.tick(t)
            r.send("/zigbee/rssi", *before, rssi_cloud(t, readers, calibrations))
            good.append(t)
            return t

        period(0)   # the first readings start the initialization (the localizer takes /odom until it is done)
        gh.wait_for(lambda: r.alive() and r.pubs["/odom"].get_subscription_count() >= 1, ANSWER_TIMEOUT_S,
                    "the localizer on /odom")
        for k in (1, 2):
            period(k)
        t3 = 3 * RSSI_PERIOD_S
        period(3, *(rssi_cloud(bad_stamp(offset, t3), readers, calibrations) for _, offset in BAD_STAMPS))
        period(4, rssi_cloud(1 * RSSI_PERIOD_S, readers, calibrations))                    # out of order
        odom = [odometry(t, frame="odom") for t in good]
        odom += [set_field(odometry(good[-1], frame="odom"), path, value) for _, path, value in BAD_ODOMETRY]
        odom += [odometry(bad_stamp(offset, good[-1]), frame="odom") for _, offset in BAD_STAMPS]
        odom += [odometry(good[1], frame="odom")]                                          # out of order
        r.send("/odom", *odom)
        for k in range(5, 11):   # two fixes' worth of windows (window_size 5)
            period(k)
            r.send("/odom", odometry(good[-1], frame="odom"))
        run = r.finish("localizer", EXPECTED_COUNTERS["localizer"], {}, began, good=good)
        run.answers["a fix after the bad stamps"] = any(gh.stamp_s(m) > 4 * RSSI_PERIOD_S
                                                        for m in run.outputs["/zigbee/pose"])
        return run


# ------------------------------------------------------------------------------------------
# ekf: /wheel_states, /zigbee/rssi (tight) or /zigbee/pose (loose), both initial poses
# ------------------------------------------------------------------------------------------

EKF_PERIOD_S = 0.05
WHEEL_SPEEDS = [0.5, -0.5, 0.5, -0.5]


def fix(t: float, frame: str = "map"):
    from omniguide_localization.common import make_fix_message
    msg = make_fix_message(stamp(t), np.array(POSE[:2]), np.eye(2) * 0.04)
    msg.header.frame_id = frame
    return msg


def bad_clouds(t: float, readers: np.ndarray, calibrations) -> list[tuple[str, Any]]:
    """(reason counted, cloud) for /zigbee/rssi: each cloud has one thing wrong."""
    def changed(change: Callable[[Any], None]):
        msg = rssi_cloud(t, readers, calibrations)
        change(msg)
        return msg

    def value(channel: int, index: int, v: float):
        return lambda msg: msg.channels[channel].values.__setitem__(index, v)

    return [("non_finite", changed(value(0, 0, NAN))), ("non_finite", changed(value(0, 1, INF))),
            ("rssi_out_of_range", changed(value(0, 2, 1e12))), ("unknown_reader", changed(value(1, 0, 7.0))),
            ("reader_position_mismatch", changed(lambda msg: setattr(msg.points[1], "x", 1e30))),
            ("malformed_message", changed(lambda msg: setattr(msg, "channels", []))),
            ("malformed_message", changed(lambda msg: setattr(msg.channels[0], "values", [-60.0]))),
            ("malformed_message", changed(lambda msg: setattr(msg.header, "frame_id", "odom")))]


BAD_FIXES = [("nan x", "pose.pose.position.x", NAN), ("1e12 y", "pose.pose.position.y", 1e12),
             ("inf variance", "pose.covariance[0]", INF), ("1e308 covariance", "pose.covariance[7]", 1e308),
             ("frame odom", "header.frame_id", "odom"), ("zero variance", "pose.covariance[0]", 0.0),
             ("asymmetric covariance", "pose.covariance[1]", 0.01)]
BAD_RVIZ_POSES = [("nan x", "pose.pose.position.x", NAN), ("1e12 x", "pose.pose.position.x", 1e12),
                  ("1e308 covariance", "pose.covariance[0]", 1e308), ("frame odom", "header.frame_id", "odom"),
                  ("zero quaternion", "pose.pose.orientation.w", 0.0)]
NEGATIVE_DEFINITE = ("negative-definite covariance", "pose.covariance[0]", -1.0)


def ekf_battery(ros_env, out: Path, mode: str) -> Run:
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState, PointCloud
    # Fusing from the guess at once: the measurement batteries need no initial pose first.
    params_file, params = params_for(out, FUSED, edits={"ekf": {"mode": mode, "require_initial_pose": False}})
    readers, calibrations = layout_of(params["ekf"])
    measurement = "/zigbee/rssi" if mode == "tight" else "/zigbee/pose"
    began = time.monotonic()
    inputs = {"/wheel_states": (JointState, None),
              measurement: (PointCloud if mode == "tight" else PoseWithCovarianceStamped, None),
              "/localization/initial_pose": (PoseWithCovarianceStamped, latched_qos()),
              "/initialpose": (PoseWithCovarianceStamped, None), "/wheel_cmd": (JointState, None)}
    with rig(ros_env, out, ["ekf"], params_file, {"/odometry/filtered": Odometry}, inputs) as r:
        good: list[float] = []

        def period(*before, **fields) -> float:
            t = len(good) * EKF_PERIOD_S
            r.tick(t)
            r.send("/wheel_states", *before, joint_state(t, velocity=WHEEL_SPEEDS, **fields))
            good.append(t)
            r.wait_output("/odometry/filtered", t)
            return t

        for _ in range(3):
            period()
        t = len(good) * EKF_PERIOD_S
        period(*(joint_state(t, velocity=values) for _, values in BAD_ARRAYS))
        t = len(good) * EKF_PERIOD_S
        period(*(joint_state(bad_stamp(offset, t), velocity=WHEEL_SPEEDS) for _, offset in BAD_STAMPS))
        period(joint_state(good[1], velocity=WHEEL_SPEEDS))                                # late
        period(position=[NAN, INF, 1e308, 0.0])                                            # unused field
        now = good[-1]
        if mode == "tight":
            r.send(measurement, *(cloud for _, cloud in bad_clouds(now, readers, calibrations)),
                   *(rssi_cloud(bad_stamp(offset, now), readers, calibrations) for _, offset in BAD_STAMPS),
                   rssi_cloud(now, readers, calibrations))
        else:
            r.send(measurement, *(set_field(fix(now), path, value) for _, path, value in BAD_FIXES),
                   *(fix(bad_stamp(offset, now)) for _, offset in BAD_STAMPS), fix(now))
        for _ in range(3):
            period()
        for _, path, value in [*BAD_INITIAL_POSE, NEGATIVE_DEFINITE]:
            r.latched("/localization/initial_pose", set_field(pose_with_covariance(good[-1]), path, value), period)
        for _, offset in BAD_STAMPS:
            r.latched("/localization/initial_pose", pose_with_covariance(bad_stamp(offset, good[-1])), period)
        reset_pose = (1.0, 2.0, -0.5)
        init_stamp = good[-1] + 2 * EKF_PERIOD_S
        r.latched("/localization/initial_pose", pose_with_covariance(init_stamp, reset_pose), period)
        r.send("/initialpose", *(set_field(pose_with_covariance(0.0), path, value) for _, path, value in BAD_RVIZ_POSES),
               pose_with_covariance(time.time(), reset_pose))   # RViz: a wall-clock stamp
        # late, so that the slip detector runs for 3 periods only: WHEEL_SPEEDS fight each other (all
        # kinematic residual), which it would call a slip after slip_residual_confirm_s
        r.send("/wheel_cmd", *(joint_state(good[-1], effort=values) for _, values in BAD_ARRAYS),
               joint_state(good[-1], effort=GOOD_VOLTS))
        for _ in range(3):
            period()
        estimates = {gh.stamp_s(m): m for _, m in r.probe.received("/odometry/filtered")}
        first_reset = min(s for s in estimates if s >= init_stamp - 1e-6)
        reset_xy = (estimates[first_reset].pose.pose.position.x, estimates[first_reset].pose.pose.position.y)
        return r.finish("ekf", EXPECTED_COUNTERS[f"ekf_{mode}"], {
            "/odometry/filtered for the last period": r.has("/odometry/filtered", good[-1]),
            "the good initial pose applied at its period": bool(np.allclose(reset_xy, reset_pose[:2], atol=0.05))},
            began, good=good)


@pytest.fixture(scope="module")
def ekf_tight_run(ros_env, tmp_path_factory) -> Run:
    return ekf_battery(ros_env, tmp_path_factory.mktemp("ekf_tight"), "tight")


@pytest.fixture(scope="module")
def ekf_loose_run(ros_env, tmp_path_factory) -> Run:
    return ekf_battery(ros_env, tmp_path_factory.mktemp("ekf_loose"), "loose")


# ------------------------------------------------------------------------------------------
# What each node must have counted
# ------------------------------------------------------------------------------------------

N_BAD_ARRAYS, N_BAD_STAMPS, N_BAD_ODOMETRY = len(BAD_ARRAYS), len(BAD_STAMPS), len(BAD_ODOMETRY)
EKF_COMMON = {"rejected_wheel_states": N_BAD_ARRAYS, "rejected_wheel_states_stamp": N_BAD_STAMPS,
              "late_wheel_states": 1, "resends": 0,
              "rejected_initial_pose_invalid": len(BAD_INITIAL_POSE) + 1, "rejected_initial_pose_stamp": N_BAD_STAMPS,
              "rejected_rviz_initialpose_invalid": len(BAD_RVIZ_POSES), "resets": 2,
              "rejected_wheel_cmd": N_BAD_ARRAYS, "wheel_slips": 0}
EXPECTED_COUNTERS: dict[str, dict[str, int]] = {
    "simulator": {"rejected_voltages": 6, "rejected_voltage_stamps": 2, "stale_voltages": 1, "clamped_voltages": 2,
                  "missed_periods": 0, "periods": len(SIM_SCRIPT)},
    "bridge": {"rejected_wheel_states": N_BAD_ARRAYS, "rejected_wheel_stamps": N_BAD_STAMPS, "late_wheel_states": 1,
               "periods": 10, "rejected_command_stamps": N_BAD_STAMPS, "commands": 2, "rejected_commands": 0},
    "controller": {"rejected_feedback": N_BAD_ODOMETRY, "rejected_feedback_stamps": N_BAD_STAMPS, "late_feedback": 1,
                   "rejected_initial_poses": len(BAD_INITIAL_POSE), "rejected_initial_pose_stamps": N_BAD_STAMPS,
                   "rejected_goals": len(BAD_GOALS)},
    "zigbee_emulator": {"rejected_truth": N_BAD_ODOMETRY, "rejected_truth_stamps": N_BAD_STAMPS, "late_truth": 1,
                        "resends": 0, "stamps": 14},
    "localizer": {"messages": 11, "rejected_stamp": N_BAD_STAMPS, "rejected_out_of_order": 1,
                  "rejected_odometry_invalid": N_BAD_ODOMETRY, "rejected_odometry_stamp": N_BAD_STAMPS,
                  "rejected_odometry_out_of_order": 1, "rejected_total": 2 * N_BAD_STAMPS + N_BAD_ODOMETRY + 2},
    "ekf_tight": {**EKF_COMMON, "rejected_rssi_non_finite": 2, "rejected_rssi_rssi_out_of_range": 1,
                  "rejected_rssi_unknown_reader": 1, "rejected_rssi_reader_position_mismatch": 1,
                  "rejected_rssi_malformed_message": 3, "rejected_rssi_stamp": N_BAD_STAMPS},
    "ekf_loose": {**EKF_COMMON, "rejected_fix_invalid": len(BAD_FIXES), "rejected_fix_stamp": N_BAD_STAMPS},
}
RUNS = ["simulator_run", "bridge_run", "controller_run", "emulator_run", "emulator_before_clock_run",
        "localizer_run", "ekf_tight_run", "ekf_loose_run"]


# ------------------------------------------------------------------------------------------
# Every node
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("run_name", RUNS)
def test_the_node_survives_and_answers_good_input_after_bad(request, run_name):
    run: Run = request.getfixturevalue(run_name)
    report(f"{run.node}: alive {run.alive_after}, exit codes {run.exit_codes}, answers {run.answers}")
    assert run.alive_after
    assert all(code == 0 for code in run.exit_codes.values()), run.exit_codes
    assert run.diagnostics, "no /diagnostics after the batteries"
    assert run.answers and all(run.answers.values()), run.answers


@pytest.mark.parametrize("run_name", RUNS)
def test_every_rejection_is_counted_by_reason(request, run_name):
    run: Run = request.getfixturevalue(run_name)
    expected = run.expected
    got = {key: int(float(run.diagnostics.get(key, "0"))) for key in expected}
    assert got == expected, {key: (got[key], want) for key, want in expected.items() if got[key] != want}


@pytest.mark.parametrize("run_name", RUNS)
def test_nothing_published_holds_a_nan_or_an_inf(request, run_name):
    run: Run = request.getfixturevalue(run_name)
    counts = {topic: len(msgs) for topic, msgs in run.outputs.items()}
    report(f"{run.node}: messages recorded {counts}")
    bad = {topic: found[:3] for topic, msgs in run.outputs.items()
           for found in [[f for msg in msgs for f in non_finite_fields(msg)]] if found}
    assert not bad, bad
    assert sum(counts.values()) > counts.get("/diagnostics", 0), "the node published nothing but /diagnostics"


# ------------------------------------------------------------------------------------------
# What the bad input must not have done
# ------------------------------------------------------------------------------------------

def test_simulator_steps_once_per_period_on_the_good_or_clipped_voltage(simulator_run):
    """Every period was answered once, and stepped on (missed_periods 0): a refused voltage never
    stood in for the good one that followed it, and the clipped ones were applied."""
    answered = simulator_run.facts["answered"]
    assert answered == pytest.approx([0.01 * k for k in range(len(SIM_SCRIPT))], abs=1e-9)
    truth = simulator_run.outputs["/sim/ground_truth"]
    speed = max(math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y) for m in truth)
    turn_rate = max(abs(m.twist.twist.angular.z) for m in truth)
    report(f"simulator: peak ground speed {speed:.4f} m/s, turn rate {turn_rate:.4f} rad/s over {len(truth)} periods")
    assert 0.0 < turn_rate < 5.0 and speed < 0.1   # the voltages were applied, at the 24 V rails, not at 1e308 V


def test_bridge_outputs_one_period_per_good_wheel_state_and_commands_only_latched_periods(bridge_run):
    good = bridge_run.facts["good"]
    for topic in ("/wheel_states", "/odom"):
        stamps = [gh.stamp_s(m) for m in bridge_run.outputs[topic]]
        assert stamps == pytest.approx(good, abs=1e-9), topic
    commanded = sorted(gh.stamp_s(m) for m in bridge_run.outputs["/sim/motor_voltage"])
    assert commanded == pytest.approx(sorted(bridge_run.facts["commanded"]), abs=1e-9)
    # The decoded speeds are those of the good angles alone (within a QEP count per window): a bad
    # angle latched would have made a jump of up to 2^17 counts.
    speeds = np.array([m.velocity for m in bridge_run.outputs["/wheel_states"][1:]])
    odom = bridge_run.outputs["/odom"][-1].pose.pose.position
    report(f"bridge: wheel speeds {speeds.min():.4f}..{speeds.max():.4f} rad/s, odometry at "
           f"({odom.x:.4f}, {odom.y:.4f}) m after {len(good)} good periods")
    assert np.max(np.abs(speeds - WHEEL_RATE)) < 0.05
    assert math.hypot(odom.x - 2.5, odom.y - 1.0) < 0.01    # the scenario's start: it turns on the spot


def test_controller_answers_exactly_the_good_feedback_and_starts_at_the_good_initial_pose(controller_run):
    good = controller_run.facts["good"]
    assert sorted(set(gh.stamp_s(m) for m in controller_run.outputs["/wheel_cmd"])) == pytest.approx(good, abs=1e-9)
    first_after = min(t for t in good if t >= controller_run.facts["init_stamp"] - 1e-6)
    assert controller_run.facts["first_state"] == pytest.approx(first_after, abs=1e-9)
    paths = controller_run.outputs["/controller/path"]
    assert len(paths) == 1, "a path for each accepted goal: only the good one"
    end = paths[0].poses[-1].pose.position
    assert (end.x, end.y) == pytest.approx((POSE[0] + 0.3, POSE[1]), abs=1e-6)


@pytest.mark.parametrize("run_name", ["emulator_run", "emulator_before_clock_run"])
def test_emulator_reads_only_on_good_truth_stamps(request, run_name):
    emulator_run: Run = request.getfixturevalue(run_name)
    good = set(round(t, 6) for t in emulator_run.facts["good"])
    stamps = [round(gh.stamp_s(m), 6) for m in emulator_run.outputs["/zigbee/rssi"]]
    report(f"zigbee_emulator ({run_name}): {len(stamps)} /zigbee/rssi messages on {len(good)} good stamps")
    assert stamps and set(stamps) <= good


def test_ekf_estimates_once_per_good_period(ekf_tight_run, ekf_loose_run):
    for run in (ekf_tight_run, ekf_loose_run):
        stamps = [gh.stamp_s(m) for m in run.outputs["/odometry/filtered"]]
        assert stamps == pytest.approx(run.facts["good"], abs=1e-9)


def test_ekf_slip_detection_runs_on_the_good_wheel_cmd_after_the_bad(ekf_tight_run, ekf_loose_run):
    for run in (ekf_tight_run, ekf_loose_run):
        assert run.diagnostics["slip_detection"] == "on"
        assert run.diagnostics["wheel_slip"] == "False" and run.diagnostics["slip_periods"] == "0"


# ------------------------------------------------------------------------------------------
# The checks themselves (no graph)
# ------------------------------------------------------------------------------------------

def test_the_walker_finds_a_non_finite_float_at_any_depth():
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import ChannelFloat32, PointCloud
    assert non_finite_fields(odometry(1.0)) == []
    assert non_finite_fields(set_field(odometry(1.0), "pose.covariance[35]", NAN)) == [".pose.covariance[35] = nan"]
    assert non_finite_fields(joint_state(1.0, effort=[0.0, -INF])) == [".effort[1] = -inf"]
    cloud = PointCloud(channels=[ChannelFloat32(name="rssi_dbm", values=[1.0, INF])])
    assert non_finite_fields(cloud) == [".channels[0].values[1] = inf"]
    path = PathMsg(poses=[PoseStamped(), set_field(PoseStamped(), "pose.orientation.z", NAN)])
    assert non_finite_fields(path) == [".poses[1].pose.orientation.z = nan"]


def test_the_shared_checks_refuse_what_the_batteries_send():
    from omniguide_ros.convert import (
        MAX_SCHEDULE_LEAD_S,
        RejectedMessage,
        StampGuard,
        bounded_vector,
        check_stamp,
        checked_map_pose,
        odometry_to_state,
    )
    assert check_stamp(5.5, 5.0) == 5.5
    for stamp_s, now in ((-1.0, 5.0), (5.0 + FUTURE_S, 5.0), (6.01, 5.0)):
        with pytest.raises(RejectedMessage):
            check_stamp(stamp_s, now)
    assert check_stamp(60.0, 1.0, MAX_SCHEDULE_LEAD_S) == 60.0
    # a clock at 0 has not started (no /clock yet): a stamp is judged against the topic's newest,
    # and a node's first message, with neither, cannot be judged
    assert check_stamp(5.0 + FUTURE_S, 0.0) == 5.0 + FUTURE_S
    assert check_stamp(5.9, 0.0, newest_s=5.0) == 5.9
    with pytest.raises(RejectedMessage, match="newest stamp"):
        check_stamp(5.0 + FUTURE_S, 0.0, newest_s=5.0)
    with pytest.raises(RejectedMessage, match="the clock"):     # once the clock runs, the clock judges
        check_stamp(7.0, 5.0, newest_s=6.5)
    guard = StampGuard()
    assert [guard.check("/a", t, 0.0) for t in (0.0, 0.1, 0.2)] == [0.0, 0.1, 0.2]
    with pytest.raises(RejectedMessage):
        guard.check("/a", 0.3 + FUTURE_S, 0.0)
    assert guard.newest == {"/a": 0.2}                       # a refused stamp does not move it
    assert guard.check("/a", 0.1, 0.0) == 0.1 and guard.newest == {"/a": 0.2}   # late: the node's call
    assert guard.check("/b", 0.5 + FUTURE_S, 0.0) == 0.5 + FUTURE_S   # each key its own
    for _, values in BAD_ARRAYS:
        with pytest.raises(RejectedMessage):
            bounded_vector(values, 4, "wheels")
    t, pose, velocity = odometry_to_state(odometry(2.0))
    assert t == 2.0 and pose == pytest.approx(POSE) and velocity == pytest.approx(np.zeros(3))
    for _label, path, value in BAD_ODOMETRY:
        with pytest.raises(RejectedMessage):
            odometry_to_state(set_field(odometry(2.0), path, value))
    assert checked_map_pose(pose_with_covariance(2.0), "pose")[0] == pytest.approx(POSE)
    for _label, path, value in [*BAD_INITIAL_POSE, NEGATIVE_DEFINITE]:
        with pytest.raises(RejectedMessage):
            checked_map_pose(set_field(pose_with_covariance(2.0), path, value), "pose")
