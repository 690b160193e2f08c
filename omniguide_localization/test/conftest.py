"""Fixtures for the localization node tests: a DDS domain of their own, nodes as subprocesses.

Each test module claims a ROS_DOMAIN_ID (a lock file in the same directory the workspace tests
use, so concurrent runs never share one) and sets localhost-only discovery before any rclpy.init;
the nodes under test run from the source tree as subprocesses with the same environment, and
are stopped with SIGINT (they must exit 0) at the end of the module.
"""
from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
SOURCE_PATHS = [REPO / "src", REPO / "omniguide_localization", REPO / "omniguide_control"]
NODE_MODULES = {
    "zigbee_emulator": "omniguide_localization.zigbee_emulator_node",
    "localizer": "omniguide_localization.localizer_node",
    "ekf": "omniguide_localization.ekf_node",
    "controller": "omniguide_control.controller_node",
}


from omniguide_cli.testing import claimed_ros_domain  # noqa: E402  (the one claim and environment)
from omniguide_core.node_params import NODES  # noqa: E402


@pytest.fixture(scope="module")
def ros_domain(request):
    with claimed_ros_domain(1 + (os.getpid() + zlib.crc32(request.module.__name__.encode())) % 100) as domain:
        yield domain


@pytest.fixture(scope="module")
def context(ros_domain):
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    yield ctx
    ctx.try_shutdown()


# A node's answer to what a test sent (an output, a diagnostics message, a service reply): milliseconds
# when all is well; a starved process on a busy 2-core machine can stall for seconds, so a failure
# waits this long and a pass never depends on how fast the machine is.
EVENT_TIMEOUT_S = 60.0


class NodeProcess:
    def __init__(self, process: subprocess.Popen, log: Path) -> None:
        self.process = process
        self.log = log

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def stop(self, timeout: float = EVENT_TIMEOUT_S) -> int:
        """SIGINT, then the exit code; a node exits in about a second, so only a hang waits ``timeout``."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        return self.process.returncode


@pytest.fixture(scope="module")
def launch(ros_domain, tmp_path_factory):
    """launch(kind, name, params, remaps=()) -> NodeProcess; every one is stopped after the module."""
    started: list[NodeProcess] = []
    directory = tmp_path_factory.mktemp("nodes")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(p) for p in SOURCE_PATHS] + [env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"

    def start(kind: str, name: str, params: dict, remaps=()) -> NodeProcess:
        """``params`` over the schema's defaults: a node wants every key of its schema."""
        params_file = directory / f"{name}.yaml"
        complete = {**copy.deepcopy(dict(NODES[kind].defaults)), **params}
        params_file.write_text(yaml.safe_dump({name: {"ros__parameters": complete}}))
        log = directory / f"{name}.log"
        code = f"import sys; from {NODE_MODULES[kind]} import main; main()"
        argv = [sys.executable, "-c", code, "--ros-args", "--params-file", str(params_file), "-r", f"__node:={name}"]
        for remap in remaps:
            argv += ["-r", remap]
        with open(log, "wb") as out:
            process = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT)
        node = NodeProcess(process, log)
        started.append(node)
        return node

    yield start
    for node in started:
        node.stop()


class Spinner:
    """Spin an rclpy node on a thread; collect messages per topic."""

    def __init__(self, node) -> None:
        from rclpy.executors import SingleThreadedExecutor
        self.node = node
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self.stop_flag = threading.Event()
        self.lock = threading.Lock()
        self.messages: dict[str, list] = {}
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop_flag.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.02)
            except Exception:
                if self.stop_flag.is_set():
                    return
                raise

    def collect(self, msg_type, topic: str, qos=None):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        qos = qos or QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.messages[topic] = []

        def store(msg, topic=topic):
            with self.lock:
                self.messages[topic].append(msg)
        return self.node.create_subscription(msg_type, topic, store, qos)

    def got(self, topic: str) -> list:
        with self.lock:
            return list(self.messages[topic])

    def close(self) -> None:
        self.stop_flag.set()
        self.thread.join(timeout=5)
        self.executor.remove_node(self.node)
        self.node.destroy_node()


def wait_for(predicate, timeout: float, what: str, period: float = 0.01) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(period)


# A node launched here imports rclpy, numpy and its core before it subscribes: seconds on a quiet
# machine, over 30 s seen with two test suites and two busy loops on the 2 cores. Only a failure waits this long.
DISCOVERY_TIMEOUT_S = 120.0


def wait_for_subscribers(publisher, count: int, timeout: float, what: str) -> None:
    wait_for(lambda: publisher.get_subscription_count() >= count, timeout, f"{what} to subscribe")


def diagnostics_values(messages: list, name_suffix: str) -> list[dict]:
    """Key/value dicts (plus 'level', 'message') of the statuses whose name ends with name_suffix."""
    out = []
    for msg in messages:
        for status in msg.status:
            if status.name.endswith(name_suffix):
                values = {kv.key: kv.value for kv in status.values}
                values["level"], values["message"] = int.from_bytes(status.level, "little") \
                    if isinstance(status.level, bytes) else int(status.level), status.message
                values["stamp"] = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                out.append(values)
    return out


@pytest.fixture(scope="module")
def tools():
    import types
    return types.SimpleNamespace(Spinner=Spinner, wait_for=wait_for, wait_for_subscribers=wait_for_subscribers,
                                 diagnostics_values=diagnostics_values, DISCOVERY_TIMEOUT_S=DISCOVERY_TIMEOUT_S,
                                 EVENT_TIMEOUT_S=EVENT_TIMEOUT_S)
