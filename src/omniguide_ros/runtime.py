"""Node start-up and clean shutdown, the same for every executable.

A node that is sent SIGINT or SIGTERM exits 0 without a traceback, and what it published before
reaches its readers: the signal ends the spin between two callbacks, the node waits (at most
FINAL_ACK_TIMEOUT_S) until its reliable readers have acknowledged every sample, then leaves.
rclpy's own handlers would shut the context down at once, and a sample written just before the
participant goes is then lost for some readers at random (seen: a bag missing the simulator's
last period, which the bridge had received). A configuration error (a missing, mistyped or
out-of-range parameter) stops the node at start with one line naming the parameter and exit code 2.

The executor is chosen by OMNIGUIDE_EXECUTOR (the orchestrator's ``--executor``): ``events``
(the default), rclpy.experimental.EventsExecutor, whose C++ event queue runs the callbacks without
a wait set, or ``single``, rclpy's SingleThreadedExecutor, which rebuilds a wait set in Python on
every turn (issue 15 measures both in one run: benchmarks/loop.py, benchmarks/cost.py,
benchmarks/executors.py).
"""
from __future__ import annotations

import os
import signal
import sys
import time
from typing import Callable

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

EXIT_CONFIG_ERROR = 2
EXECUTOR_ENV = "OMNIGUIDE_EXECUTOR"
EXECUTORS = ("single", "events")
DEFAULT_EXECUTOR = "events"
RCLError = _rclpy.RCLError
# How late a signal ends the spin: Python runs its handler only when the wait returns.
SIGNAL_POLL_S = 0.1
# Fast DDS readers acknowledge on the writer's heartbeat (every 3 s by default), so this often
# runs out; it still keeps the participant alive while the readers take in what was sent, and a
# stalled reader cannot hold the exit long (the orchestrator's grace is 5 s).
FINAL_ACK_TIMEOUT_S = 0.5


class ConfigError(ValueError):
    """A node parameter is missing, of the wrong type, or out of range."""


class StopRequest:
    """Set by SIGINT or SIGTERM; the spin loop ends at its next turn."""

    def __init__(self) -> None:
        self.signum: int | None = None
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self._request)

    def _request(self, signum, frame) -> None:
        self.signum = signum


def deliver_published(node: Node, timeout_s: float = FINAL_ACK_TIMEOUT_S) -> None:
    """Wait until every reliable reader has acknowledged what ``node`` published, ``timeout_s`` in all."""
    deadline = time.monotonic() + timeout_s
    for publisher in list(node.publishers):
        remaining = deadline - time.monotonic()
        if remaining <= 0.0:
            return
        try:
            publisher.wait_for_all_acked(Duration(seconds=remaining))
        except Exception:  # a publisher whose context or handle is gone has nothing left to deliver
            pass


def executor_choice(env: dict[str, str] | None = None) -> str:
    """The executor OMNIGUIDE_EXECUTOR names (ConfigError for an unknown one)."""
    name = (os.environ if env is None else env).get(EXECUTOR_ENV, "").strip() or DEFAULT_EXECUTOR
    if name not in EXECUTORS:
        raise ConfigError(f"{EXECUTOR_ENV}={name!r}: expected one of {', '.join(EXECUTORS)}")
    return name


def make_executor(name: str):
    if name == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def spin_until_stopped(node: Node, stop: StopRequest, executor_name: str = DEFAULT_EXECUTOR) -> None:
    executor = make_executor(executor_name)
    executor.add_node(node)
    try:
        while stop.signum is None and rclpy.ok():
            executor.spin_once(timeout_sec=SIGNAL_POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    if stop.signum is not None and rclpy.ok():
        deliver_published(node)


def run_node(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    stop = StopRequest()
    try:
        rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as exc:  # --ros-args rcl cannot parse, e.g. a missing or malformed --params-file
        print(f"[FATAL] configuration error: {exc}", file=sys.stderr, flush=True)
        return EXIT_CONFIG_ERROR
    node: Node | None = None
    code = 0
    try:
        try:
            executor_name = executor_choice()
            node = make_node()
        except ValueError as exc:  # ConfigError, ParameterError, ScenarioError ...
            print(f"[FATAL] configuration error: {exc}", file=sys.stderr, flush=True)
            return EXIT_CONFIG_ERROR
        spin_until_stopped(node, stop, executor_name)
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return code


def wall_timer(node: Node, period_s: float, callback: Callable[[], None]):
    """A timer on the steady (wall) clock, whatever use_sim_time says.

    Watchdogs and lockstep timeouts must keep running when simulated time stands still (a
    lockstep graph whose controller died does not advance /clock).
    """
    from rclpy.clock import Clock, ClockType
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def main_for(make_node: Callable[[], Node]) -> Callable[[], None]:
    """A console_scripts entry point for a node class."""
    def main() -> None:
        sys.exit(run_node(make_node))
    return main
