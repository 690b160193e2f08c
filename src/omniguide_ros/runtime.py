"""Node start-up and clean shutdown, the same for every executable.

A node that is sent SIGINT or SIGTERM exits 0 without a traceback: rclpy's signal handlers
shut the context down and ``spin`` raises ExternalShutdownException, which ends the loop.
A configuration error (a missing, mistyped or out-of-range parameter) stops the node at start
with one line naming the parameter and exit code 2.
"""
from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

EXIT_CONFIG_ERROR = 2
RCLError = _rclpy.RCLError


class ConfigError(ValueError):
    """A node parameter is missing, of the wrong type, or out of range."""


def run_node(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    try:
        rclpy.init(args=sys.argv if args is None else args)
    except RCLError as exc:  # --ros-args rcl cannot parse, e.g. a missing or malformed --params-file
        print(f"[FATAL] configuration error: {exc}", file=sys.stderr, flush=True)
        return EXIT_CONFIG_ERROR
    node: Node | None = None
    code = 0
    try:
        try:
            node = make_node()
        except ValueError as exc:  # ConfigError, ParameterError, ScenarioError ...
            print(f"[FATAL] configuration error: {exc}", file=sys.stderr, flush=True)
            return EXIT_CONFIG_ERROR
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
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
