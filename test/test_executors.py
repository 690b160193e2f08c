"""The nodes' executor is selectable (issue 15): OMNIGUIDE_EXECUTOR / ``--executor`` picks rclpy's
SingleThreadedExecutor (``single``) or rclpy.experimental.EventsExecutor (``events``, the default).
Whichever runs, a node exits 0 on SIGINT and a lockstep run gives the same metrics, bit for bit.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import graph_helpers as gh  # noqa: E402

from omniguide_ros.runtime import DEFAULT_EXECUTOR, EXECUTOR_ENV, ConfigError, executor_choice  # noqa: E402

RUN = ("controller.feedback=odom", "duration_s=6", "transient_s=2")   # 600 lockstep periods, the 24 V start included


def test_the_executor_is_chosen_by_name_and_a_bad_name_is_refused():
    assert executor_choice({}) == DEFAULT_EXECUTOR == "events"
    assert executor_choice({EXECUTOR_ENV: "events"}) == "events"
    assert executor_choice({EXECUTOR_ENV: " "}) == "events"
    assert executor_choice({EXECUTOR_ENV: "single"}) == "single"
    with pytest.raises(ConfigError, match="OMNIGUIDE_EXECUTOR='threads'"):
        executor_choice({EXECUTOR_ENV: "threads"})


ECHO_NODE = textwrap.dedent("""
    import sys
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from omniguide_ros.runtime import run_node

    class Echo(Node):
        def __init__(self):
            super().__init__("executor_echo")
            self.pub = self.create_publisher(JointState, "/echo_out", 10)
            self.create_subscription(JointState, "/echo_in", self.pub.publish, 10)
            self.spinning = False
            self.create_timer(0.01, self.first_turn)
            print("ready", flush=True)

        def first_turn(self):
            if not self.spinning:
                self.spinning = True
                print("spinning", flush=True)

    sys.exit(run_node(Echo))
""")


@pytest.mark.ros
@pytest.mark.parametrize("executor", ["single", "events", "threads"])
def test_a_node_on_either_executor_exits_0_on_sigint_and_a_bad_one_exits_2(ros_env, executor):
    env = dict(ros_env, **{EXECUTOR_ENV: executor})
    proc = subprocess.Popen([sys.executable, "-c", ECHO_NODE], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        if executor == "threads":
            _, err = proc.communicate(timeout=120)
            assert proc.returncode == 2 and "[FATAL] configuration error: OMNIGUIDE_EXECUTOR='threads'" in err
            return
        assert proc.stdout.readline().strip() == "ready"
        # The executor ran a timer callback: the signal ends the spin, it does not find the node starting.
        assert proc.stdout.readline().strip() == "spinning"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.ros
@pytest.mark.slow
def test_a_lockstep_run_on_the_events_executor_gives_the_same_metrics(graph_domain, tmp_path, monkeypatch):
    metrics = {}
    for executor in ("single", "events"):
        monkeypatch.setenv(EXECUTOR_ENV, executor)
        metrics[executor] = gh.run_graph("experiment_line", tmp_path / executor, RUN, timeout_s=900.0)
    single, events = metrics["single"], metrics["events"]
    print(f"[executors] tracking single {single['tracking']} events {events['tracking']}")
    assert single["control"]["simulator_periods"] == events["control"]["simulator_periods"] == 600
    for section in ("tracking", "localization"):
        assert events[section] == single[section], section
    assert events["control"]["missed_periods"] == 0 and events["bag"]["lost_messages"] == 0
