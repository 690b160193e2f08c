"""The orchestrator's own rclpy node: the start gate of a run.

It waits until every node of the graph is visible and, when the run is recorded, until the
recorder (its own process, ``omniguide bag record --progress``) says it is ready: every loop
topic matched, announced by its first latched /recorder/progress. Then it calls the simulator's
~/start service, so the bag holds the run from its first period. At the end it waits until the
recorder has gone quiet (its progress is re-sent while it writes), so the last period's answers
are in the bag before the nodes are stopped.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from omniguide_ros.qos import LATCHED

# The loop's topics: the run does not start before the recorder holds each of them.
LOOP_TOPICS = ["/clock", "/sim/wheel_states", "/sim/ground_truth", "/sim/motor_voltage", "/wheel_states",
               "/odom", "/wheel_cmd", "/controller/state", "/controller/reference"]
PROGRESS_TOPIC = "/recorder/progress"


def namespace_ros_args(namespace: str) -> list[str]:
    """The remappings that put a node in a fleet robot's ``namespace`` ('/robot_1'): its relative
    names, and /clock (each robot's lockstep simulator is a clock of its own). [] for '' or '/'."""
    namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return ["-r", f"__ns:={namespace}", "-r", f"/clock:={namespace}/clock"] if namespace else []


class Supervisor:
    def __init__(self, expected_nodes: list[str], recorded: bool, domain_id: int | None = None,
                 watch_clock: bool = True, namespace: str = "") -> None:
        """``namespace``: a fleet robot's ('/robot_1'): the nodes, the recorder and the clock waited
        for are that robot's."""
        self.context = rclpy.Context()
        ros_args = namespace_ros_args(namespace)
        rclpy.init(args=["--ros-args", *ros_args] if ros_args else None, context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("omniguide_supervisor", context=self.context)
        prefix = self.node.get_namespace().rstrip("/")
        self.expected_nodes = [f"{prefix}/{name}" for name in expected_nodes]
        self.recorded = recorded
        self.progress_s: float | None = None
        self.progress_wall: float | None = None
        self.clock_s: float | None = None
        if recorded:
            self.node.create_subscription(Clock, PROGRESS_TOPIC.lstrip("/"), self._on_progress, LATCHED)
        elif watch_clock:   # for the progress line only: best effort, so the simulator never waits for it
            self.node.create_subscription(Clock, "/clock", self._on_clock,
                                          QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # shutdown races end the spin; nothing to report
            pass

    def _on_progress(self, msg: Clock) -> None:
        self.progress_s = msg.clock.sec + msg.clock.nanosec * 1e-9
        self.progress_wall = time.monotonic()

    def _on_clock(self, msg: Clock) -> None:
        self.clock_s = msg.clock.sec + msg.clock.nanosec * 1e-9

    def sim_time(self) -> float | None:
        """The run's simulated time as far as this process knows (what the bag holds, when recorded)."""
        return self.progress_s if self.recorded else self.clock_s

    def missing(self) -> list[str]:
        names = {namespace.rstrip("/") + "/" + name for name, namespace in self.node.get_node_names_and_namespaces()}
        missing = [n for n in self.expected_nodes if n not in names]
        if self.recorded and self.progress_s is None:
            missing.append("the recorder's readiness (/recorder/progress)")
        return missing

    def wait_for_nodes(self, timeout: float, check: Callable[[], None]) -> None:
        deadline = time.monotonic() + timeout
        client = self.node.create_client(Trigger, "simulator/start")
        while True:
            check()
            missing = self.missing()
            if not missing and client.service_is_ready():
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"graph not up after {timeout:.0f} s; still missing: {', '.join(missing) or '/simulator/start'}")
            time.sleep(0.1)
        self.start_client = client

    def start_simulation(self, timeout: float = 10.0) -> None:
        future = self.start_client.call_async(Trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError("the simulator did not answer /simulator/start")
            time.sleep(0.01)

    def settle(self, quiet_s: float, max_s: float = 10.0, tick: Callable[[], None] = lambda: None) -> None:
        """Let the last messages of the run reach the recorder: wait until it has written nothing
        but housekeeping for ``quiet_s`` (its progress stops coming; a loaded machine can take
        longer than any fixed pause), at most ``max_s``. ``tick`` runs at every look."""
        began = time.monotonic()
        deadline = began + max_s
        while time.monotonic() < deadline:
            time.sleep(0.05)
            tick()
            last = self.progress_wall if self.recorded and self.progress_wall is not None else began
            if time.monotonic() - max(last, began) >= quiet_s:
                return

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=2.0)
