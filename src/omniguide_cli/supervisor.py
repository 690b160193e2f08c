"""The orchestrator's own rclpy node: the start gate and the bag recorder of a run.

It waits until every node of the graph is visible and the recorder's subscription to every
loop topic has matched its publisher, then calls the simulator's ~/start service, so the bag holds the run
from its first period.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Callable

import rclpy
from rclpy.executors import MultiThreadedExecutor
from std_srvs.srv import Trigger

# The loop's topics: the run does not start before the recorder holds each of them.
LOOP_TOPICS = ["/clock", "/sim/wheel_states", "/sim/ground_truth", "/sim/motor_voltage", "/wheel_states",
               "/odom", "/wheel_cmd", "/controller/state", "/controller/reference"]


HOUSEKEEPING_TOPICS = frozenset({"/diagnostics", "/rosout", "/parameter_events"})
# The recorder sees its own side of a match only; the publisher's side (it must have the
# recorder's reader before it sends, the topics being volatile) completes in the publisher's
# process a moment later. Without this margin a loaded machine lost a run's first 14 periods.
MATCH_MARGIN_S = 0.5


class Supervisor:
    def __init__(self, bag_dir: Path | None, expected_nodes: list[str], expected_topics: list[str] | None = None,
                 domain_id: int | None = None) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("omniguide_supervisor", context=self.context)
        self.expected_nodes = expected_nodes
        self.expected_topics = LOOP_TOPICS if expected_topics is None else expected_topics
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        self.recorder = None
        if bag_dir is not None:
            from .bag import BagRecorder
            self.recorder = BagRecorder(self.node, bag_dir, topics=None)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # shutdown races end the spin; nothing to report
            pass

    def missing(self) -> list[str]:
        names = set(self.node.get_node_names())
        missing = [n for n in self.expected_nodes if n not in names]
        if self.recorder is not None:
            matched = self.recorder.matched()
            missing += [t for t in self.expected_topics if t not in matched]
        return missing

    def wait_for_nodes(self, timeout: float, check: Callable[[], None]) -> None:
        deadline = time.monotonic() + timeout
        client = self.node.create_client(Trigger, "/simulator/start")
        while True:
            check()
            missing = self.missing()
            if not missing and client.service_is_ready():
                if self.recorder is not None:
                    time.sleep(MATCH_MARGIN_S)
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

    def settle(self, quiet_s: float, max_s: float = 5.0, tick: Callable[[], None] = lambda: None) -> None:
        """Let the last messages of the run reach the recorder: wait until nothing new has arrived
        for ``quiet_s`` (a loaded machine can take longer than any fixed pause), at most ``max_s``.
        ``tick`` runs at every look (the orchestrator times node exits meanwhile)."""
        if self.recorder is None:
            time.sleep(quiet_s)
            tick()
            return
        deadline = time.monotonic() + max_s
        last = self._loop_counts()
        quiet_since = time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.05)
            tick()
            now = self._loop_counts()
            if now != last:
                last, quiet_since = now, time.monotonic()
            elif time.monotonic() - quiet_since >= quiet_s:
                return

    def _loop_counts(self) -> dict[str, int]:
        # Periodic housekeeping topics never go quiet; only the loop's traffic tells the run is over.
        return {t: n for t, n in self.recorder.counts.items() if t not in HOUSEKEEPING_TOPICS}

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.stop()
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=2.0)
