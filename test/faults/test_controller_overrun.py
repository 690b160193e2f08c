"""The controller overruns its period in realtime mode: a scheduler stall or a GC pause, forced by
SIGSTOP/SIGCONT of the controller process (no test hook in the node).

Short stalls (30-80 ms, under the bridge's 100 ms watchdog) are overruns of 3-8 periods; one long
stall (300 ms) outlasts the watchdog. What must hold:

* after a stall the controller answers the newest feedback, not the backlog of periods that
  queued up while it was stopped (their commands would reach the plant periods late, a burst of
  stale voltages): the stalled periods get no command, and the controller counts them as missed;
* the long stall trips the bridge's watchdog: 0 V and the brakes, released when commands resume;
* nothing published is NaN; the robot tracks its line again within 2 s of the last stall.

Measured numbers are printed (pytest -s) with the prefix "[overrun]".
"""
from __future__ import annotations

import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import graph_helpers as gh  # noqa: E402

pytestmark = [pytest.mark.ros]

NODE_START_TIMEOUT_S = 90.0
SHORT_STALLS_S = (0.03, 0.05, 0.08, 0.04, 0.06, 0.08, 0.03, 0.07)
BETWEEN_STALLS_S = 0.5
LONG_STALL_S = 0.3
RECOVERY_S = 2.0
TRACKED_M = 0.005     # the line tracked (fault-free: ~1 mm)
FIRST_STALL_AT_SIM_S = 5.0


def report(line: str) -> None:
    print(f"[overrun] {line}", flush=True)


def _stall(pid: int, seconds: float) -> tuple[float, float]:
    """SIGSTOP ``pid`` for ``seconds``; (wall time stopped, wall time continued)."""
    os.kill(pid, signal.SIGSTOP)
    stopped = time.monotonic()
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)
    return stopped, time.monotonic()


def test_overrunning_controller_skips_its_backlog_trips_the_watchdog_on_a_long_stall_and_recovers(
        private_domain_env, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool
    from omniguide_ros.qos import LATCHED
    params_file, params = gh.scenario_params_file(
        "experiment_line", tmp_path, ["initial_pose=[0.0, 0.0, 0.7853982]", "transient_s=1",
                                      "controller.feedback=odom"],
        mode="realtime", edits={"simulator": {"duration_s": 0.0}})
    period = 1.0 / params["controller"]["rate_hz"]
    watchdog_s = params["bridge"]["watchdog_timeout_ms"] / 1000.0
    assert LONG_STALL_S > 2 * watchdog_s and max(SHORT_STALLS_S) < watchdog_s
    assert LONG_STALL_S < params["controller"]["feedback_timeout_s"]
    names = ["simulator", "bridge", "controller"]
    stalls: list[tuple[float, float]] = []
    with gh.quiet_domain(int(private_domain_env["ROS_DOMAIN_ID"])) as domain, \
            gh.Probe(domain, name="overrun_probe") as probe:
        env = dict(private_domain_env, ROS_DOMAIN_ID=str(domain))
        for topic, msg_type in (("/wheel_cmd", JointState),
                                ("/sim/motor_voltage", JointState), ("/sim/ground_truth", Odometry),
                                ("/controller/reference", Odometry), ("/controller/state", JointState),
                                ("/diagnostics", DiagnosticArray)):
            probe.record(topic, msg_type)
        probe.record("/sim/wheel_brake", Bool, LATCHED)
        with gh.wall_clock_bound(85.0, "the overrun test"), \
                gh.Nodes(tmp_path, params_file, env, names) as nodes:
            probe.wait_for_nodes(names, NODE_START_TIMEOUT_S)
            probe.wait_for_publishers("/clock", 1)
            assert probe.node.count_publishers("/clock") == 1, "another simulator joined this domain"
            probe.wait_for_subscribers("/wheel_cmd", 1)
            probe.wait_for_subscribers("/odom", 1)
            probe.wait_for_publishers("/sim/motor_voltage", 1)
            assert probe.call_trigger("/simulator/start").success
            gh.wait_for(lambda: gh.sim_time(probe) >= FIRST_STALL_AT_SIM_S, 30.0, "sim time 5 s")
            pid = nodes.process("controller").pid
            stalls_began_sim = gh.sim_time(probe)   # at most: the probe may lag
            for seconds in SHORT_STALLS_S:
                stalls.append(_stall(pid, seconds))
                time.sleep(BETWEEN_STALLS_S)
            stalls.append(_stall(pid, LONG_STALL_S))
            resumed = stalls[-1][1]
            end_sim = gh.sim_time(probe) + RECOVERY_S + 1.0
            gh.wait_for(lambda: gh.sim_time(probe) >= end_sim, 20.0, "the recovery")
            # The last round of /diagnostics from every node after the stalls.
            for name in ("omniguide_control", "omniguide_fpga_bridge", "omniguide_sim"):
                gh.wait_for(lambda: gh.diagnostic_values(
                    [(w, m) for w, m in probe.received("/diagnostics") if w > resumed + 1.0], name), 5.0,
                    f"/diagnostics of {name}")
            nodes.assert_alive()
            controller_log, bridge_log = nodes.log("controller"), nodes.log("bridge")
    # The probe (Python, in this process) can fall a second behind on a loaded machine: its receipt
    # times say little, so everything below is read from stamps and from each topic's own order.
    commands = [(w, gh.stamp_s(m)) for w, m in probe.received("/wheel_cmd")]
    after_start = [t for _, t in commands if t >= stalls_began_sim]
    gaps = [(round((b - a) / period) - 1, a, b) for a, b in zip(after_start, after_start[1:])]
    # The last command the probe had before SIGCONT was published before SIGSTOP; the long stall's
    # pair of commands follows it within the probe's lag (taken as < 0.5 s).
    long_continued = stalls[-1][1]
    before_stall = max(t for w, t in commands if w < long_continued)
    long_gap, long_before, long_after = max(g for g in gaps if before_stall <= g[1] <= before_stall + 0.5)

    # 1. After a stall the newest feedback is answered: the periods it queued are skipped (a backlog
    # replay would answer every one of them, late).
    report(f"long stall: {long_gap} periods skipped ({long_before:.2f} -> {long_after:.2f} s); the largest gaps "
           f"in the commands after the stalls began: {sorted((g for g, _, _ in gaps), reverse=True)[:2 * len(stalls)]} "
           f"({len(after_start)} commands, {round((after_start[-1] - after_start[0]) / period) + 1} periods)")
    assert long_gap >= 0.5 * LONG_STALL_S / period, "the controller replayed its backlog after the long stall"

    # 2. Counted: the controller's skipped and missed periods, the bridge's watchdog trip.
    diagnostics = probe.received("/diagnostics")
    control = gh.diagnostic_values(diagnostics, "omniguide_control")
    bridge = gh.diagnostic_values(diagnostics, "omniguide_fpga_bridge")
    sim = gh.diagnostic_values(diagnostics, "omniguide_sim")
    report(f"controller {control}; bridge watchdog_trips {bridge['watchdog_trips']}, brake_applications "
           f"{bridge['brake_applications']}; simulator {sim}")
    assert int(control["skipped_backlog"]) >= long_gap
    assert int(control["missed_periods"]) >= sum(g for g, _, _ in gaps)
    assert int(bridge["watchdog_trips"]) >= 1 and "watchdog: no /wheel_cmd" in bridge_log

    # 3. The long stall: 0 V for the periods it left unanswered, from the watchdog's timeout on; the
    # brakes on, and off again once commands resumed.
    zero = sorted(gh.stamp_s(m) for _, m in probe.received("/sim/motor_voltage")
                  if long_before < gh.stamp_s(m) < long_after and np.all(np.asarray(m.effort) == 0.0))
    brakes = [m.data for _, m in probe.received("/sim/wheel_brake")]
    report(f"long stall: periods {long_before:.2f}-{long_after:.2f} s unanswered; first 0 V at "
           f"{(zero[0] - long_before) * 1e3:.0f} ms (sim) after the last command before it; brake line {brakes}"
           if zero else f"long stall: no 0 V between {long_before:.2f} and {long_after:.2f} s; brake line {brakes}")
    assert zero and zero[0] - long_before >= watchdog_s - period
    # The brake line is latched with depth 1: a lagging probe may see only its last value.
    assert int(bridge["brake_applications"]) >= 1 and int(sim["brake_applications"]) >= 1
    assert brakes[-1] is False and sim["brake_applied"] == "False"

    # 4. Nothing NaN.
    for topic, field in (("/wheel_cmd", "effort"), ("/sim/motor_voltage", "effort"), ("/controller/state", "position")):
        assert all(np.all(np.isfinite(getattr(m, field))) for _, m in probe.received(topic)), topic

    # 5. Tracking: the truth against the reference, before the stalls and 2 s after the last.
    from omniguide_ros.convert import odometry_to_state
    truth = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/sim/ground_truth")}
    reference = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/controller/reference")}
    resumed_sim = long_after
    first_stall_sim = stalls_began_sim

    def error(t0: float, t1: float) -> float:
        gaps = [math.hypot(*(truth[t][:2] - reference[t][:2])) for t in reference if t0 <= t <= t1 and t in truth]
        assert len(gaps) > 50, (t0, t1)
        return max(gaps)

    before = error(first_stall_sim - 1.0, first_stall_sim)
    during = error(first_stall_sim, resumed_sim + RECOVERY_S)
    after = error(resumed_sim + RECOVERY_S, max(reference))
    report(f"tracking error (truth vs reference): max {before * 1000:.1f} mm in the 1 s before the stalls, "
           f"{during * 1000:.1f} mm during them and the {RECOVERY_S:g} s after, {after * 1000:.1f} mm from then on")
    assert after <= max(2.0 * before, TRACKED_M)
    assert "Traceback" not in controller_log
