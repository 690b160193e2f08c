"""Shared fixtures for the workspace-level tests: an isolated DDS world per test module.

Every test module gets its own ROS_DOMAIN_ID (derived from the pytest pid and the module name,
then claimed with a lock file so that two concurrent runs on one machine never share one) and
localhost-only discovery. Both are set in os.environ BEFORE anything in the module calls
rclpy.init, and ``ros_env`` hands the same environment to subprocesses.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import zlib
from contextlib import contextmanager
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
from omniguide_cli.dds import LOCK_DIR  # noqa: E402,F401
from omniguide_cli.dds import claim_domain_id as _claim_domain_id  # noqa: E402
from omniguide_cli.testing import claimed_ros_domain  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def ros_domain(request):
    """This module's domain id; os.environ carries it (and LOCALHOST discovery) meanwhile."""
    module = request.module.__name__
    seed = zlib.crc32(f"{os.getpid()}:{module}".encode())
    with claimed_ros_domain(seed) as domain:
        yield domain


@pytest.fixture(scope="module")
def graph_domain(ros_domain):
    """Graphs started by the orchestrator join this module's isolated domain (or, if a process
    outside the test run's domain locks sits on it, another quiet one)."""
    if str(REPO / "test") not in sys.path:
        sys.path.insert(0, str(REPO / "test"))
    import graph_helpers
    with graph_helpers.quiet_domain(ros_domain) as domain, pytest.MonkeyPatch.context() as patch:
        patch.setenv("OMNIGUIDE_DOMAIN_ID", str(domain))
        patch.setenv("ROS_DOMAIN_ID", str(domain))   # the orchestrator's start gate joins it too
        patch.setenv("MPLBACKEND", "Agg")
        yield domain


@pytest.fixture(scope="module")
def ros_env(ros_domain) -> dict[str, str]:
    """The environment for subprocesses: this module's domain, and src/ importable."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture
def private_domain_env(request, ros_env):
    """A subprocess environment on a domain of its own, for one test.

    For tests that SIGKILL a node: the dead participant's endpoints stay in the graph of its
    domain until their lease runs out (Fast DDS: 20 s) and would fool later tests there.
    """
    seed = zlib.crc32(f"{os.getpid()}:{request.node.nodeid}".encode())
    domain, lock = _claim_domain_id(seed)
    try:
        yield dict(ros_env, ROS_DOMAIN_ID=str(domain))
    finally:
        lock.close()


@pytest.fixture(scope="module")
def rclpy_context(ros_domain):
    """An rclpy context of its own on this module's domain (never the global default one)."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    yield context
    context.try_shutdown()


@contextmanager
def spinning(*nodes):
    """Spin ``nodes`` (one context) on one background thread for the duration of the block."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    node = nodes[0]
    executor = SingleThreadedExecutor(context=node.context)
    for n in nodes:
        executor.add_node(n)
    stop = threading.Event()

    def spin():
        try:
            while not stop.is_set() and node.context.ok():
                executor.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            pass

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield executor
    finally:
        stop.set()
        thread.join(timeout=5)
        for n in nodes:
            executor.remove_node(n)


def wait_for(predicate, timeout_s: float, what: str, period_s: float = 0.02) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(period_s)


# A plain rclpy publisher run as a subprocess: JointState and Odometry on a fixed wall-clock
# schedule, each carrying its sequence number (JointState.position[0], Odometry z), and
# optionally a latched std_msgs/String (said on a first JSON line). It waits until each data topic has --wait-subs
# subscribers, publishes, waits for every message to be acknowledged, then prints one JSON line.
PUBLISHER = r'''
import argparse, json, sys, time
import rclpy
from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from builtin_interfaces.msg import Time

ap = argparse.ArgumentParser()
ap.add_argument("--duration", type=float, default=3.0)
ap.add_argument("--js-hz", type=int, default=200)
ap.add_argument("--odom-every", type=int, default=2, help="one Odometry every N JointStates")
ap.add_argument("--wait-subs", type=int, default=1)
ap.add_argument("--latched", action="store_true")
ap.add_argument("--forever", action="store_true")
a = ap.parse_args()
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # SIGINT: KeyboardInterrupt, then report
node = rclpy.create_node("test_publisher")
qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
js_pub = node.create_publisher(JointState, "/joint_states", qos)
odom_pub = node.create_publisher(Odometry, "/odom", qos)
if a.latched:
    latched = node.create_publisher(String, "/latched",
                                    QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(String(data="hello latched"))
    print(json.dumps({"latched": True}), flush=True)
deadline = time.monotonic() + 20.0
while a.wait_subs and time.monotonic() < deadline and not (
        js_pub.get_subscription_count() >= a.wait_subs and odom_pub.get_subscription_count() >= a.wait_subs):
    time.sleep(0.01)
print(json.dumps({"ready": True}), flush=True)
period = 1.0 / a.js_hz
n_ticks = int(round(a.duration * a.js_hz))
js = JointState(name=["seq", "wheel_1"])
odom = Odometry()
odom.header.frame_id, odom.child_frame_id = "odom", "base_link"
t0 = time.monotonic()
wall0 = time.time()
counts = {"/joint_states": 0, "/odom": 0}
js_stamps_ns = []    # when each JointState went out, by the clock that stamped it
i = 0
try:
    while a.forever or i < n_ticks:
        target = t0 + i * period
        while (now := time.monotonic()) < target:
            time.sleep(target - now)
        ns = time.time_ns()
        stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        js.header.stamp = stamp
        js.position = [float(counts["/joint_states"]), 0.5]
        js_pub.publish(js)
        js_stamps_ns.append(ns)
        counts["/joint_states"] += 1
        if i % a.odom_every == 0:
            odom.header.stamp = stamp
            odom.pose.pose.position.z = float(counts["/odom"])
            odom_pub.publish(odom)
            counts["/odom"] += 1
        i += 1
except KeyboardInterrupt:
    pass
for pub in (js_pub, odom_pub):
    pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5))
print(json.dumps({"counts": counts, "wall_start": wall0, "period": period, "js_stamps_ns": js_stamps_ns}),
      flush=True)
node.destroy_node()
rclpy.try_shutdown()
'''


def start_publisher(env: dict[str, str], *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", PUBLISHER, *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def publisher_result(proc: subprocess.Popen, timeout_s: float) -> dict:
    """The publisher's final JSON line (it exits on its own after --duration)."""
    out, err = proc.communicate(timeout=timeout_s)
    assert proc.returncode == 0, f"publisher failed ({proc.returncode}): {err[-2000:]}"
    lines = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return next(line for line in lines if "counts" in line)


def omniguide_cli(module: str, *args: str) -> list[str]:
    """argv running one of the tooling modules standalone (python -m omniguide_cli.<module>)."""
    return [sys.executable, "-m", f"omniguide_cli.{module}", *args]


@pytest.fixture(scope="module")
def publishers(ros_env):
    """start(*args) -> Popen of the test publisher; whatever is still running is killed after."""
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> subprocess.Popen:
        proc = start_publisher(ros_env, *args)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)


@pytest.fixture(scope="module")
def ros_tools():
    """The helpers above for test modules (importlib import mode cannot import conftest)."""
    import types
    return types.SimpleNamespace(spinning=spinning, wait_for=wait_for, start_publisher=start_publisher,
                                 publisher_result=publisher_result, cli=omniguide_cli)
