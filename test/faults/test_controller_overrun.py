"""The controller overruns its period in realtime mode: a scheduler stall or a GC pause, forced by
SIGSTOP/SIGCONT of the controller process (no test hook in the node).

Realtime at half speed (a 10 ms period in 20 ms of wall time): short stalls (30-80 ms, under the
bridge's 100 ms watchdog) are overruns of 1.5-4 periods; one long stall (300 ms, 15 periods)
outlasts the watchdog. What must hold:

* after a stall the controller answers the newest feedback, not the backlog of periods that
  queued up while it was stopped (their commands would reach the plant periods late, a burst of
  stale voltages): the stalled periods get no command, and the controller counts them as missed;
* the simulator counts the periods it stepped on an older voltage (late_voltage_periods);
* the long stall trips the bridge's watchdog: 0 V and the brakes, released when commands resume;
* nothing published is NaN; the robot tracks its line again 2 s after the last stall (within 5 mm
  when the controller answered nearly every period since, 5 cm when the machine stalled it too).

Measured numbers are printed (pytest -s) with the prefix "[overrun]".
"""
from __future__ import annotations

import math
import os
import re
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
# Half speed: a 10 ms period takes 20 ms of wall time, which a loaded 2-core machine holds (at 1.0 it
# stepped over half the periods on an older voltage, with no stall of ours).
REAL_TIME_FACTOR = 0.5
SHORT_STALLS_S = (0.03, 0.05, 0.08, 0.04, 0.06, 0.08, 0.03, 0.07)
BETWEEN_STALLS_S = 0.5
LONG_STALL_S = 0.3
RECOVERY_S = 2.0
# Tracking, not lost, from RECOVERY_S after the last stall. A realtime run on a loaded machine: the
# machine stalls every node now and then (and the realtime loop with them), which alone has cost
# 4 cm, so the bound depends on whether the controller answered every period of that stretch.
TRACKED_CLEAN_M = 0.005     # the controller answered (nearly) every period from the long stall's end on:
#                             measured 1.4 mm (RESULTS.md's run), 1.3 mm (2 periods unanswered) and 1.4 mm
#                             (6, at most 2 in a row) on bdd678d/2026-12-20 at load 7; was 5 cm
TRACKED_M = 0.05            # the machine stalled the controller there too (not the test's stalls)
CLEAN_UNANSWERED = 10       # "nearly": at most this many periods unanswered, ...
CLEAN_GAP = 3               # ... none of them more than this many in a row
FIRST_STALL_AT_SIM_S = 5.0


def report(line: str) -> None:
    print(f"[overrun] {line}", flush=True)


def _stall(pid: int, seconds: float) -> tuple[float, float]:
    """SIGSTOP ``pid`` for ``seconds``; (system time stopped, system time continued), the clock of
    the nodes' log lines."""
    os.kill(pid, signal.SIGSTOP)
    stopped = time.time()
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)
    return stopped, time.time()


WATCHDOG_LOG = re.compile(r"\[ERROR\] \[(\d+\.\d+)\] \[bridge\]: watchdog: no /wheel_cmd")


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
        mode="realtime", edits={"simulator": {"duration_s": 0.0, "real_time_factor": REAL_TIME_FACTOR}})
    period = 1.0 / params["controller"]["rate_hz"]       # of sim time
    wall_period = period / REAL_TIME_FACTOR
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
            gh.start_loop(probe, names, subscribers=("/odom",), nodes_timeout_s=NODE_START_TIMEOUT_S)
            gh.wait_for(lambda: gh.sim_time(probe) >= FIRST_STALL_AT_SIM_S, 30.0, "sim time 5 s")
            pid = nodes.process("controller").pid
            stalls_began_sim = gh.sim_time(probe)   # at most: the probe may lag
            for seconds in SHORT_STALLS_S:
                stalls.append(_stall(pid, seconds))
                time.sleep(BETWEEN_STALLS_S)
            stalls.append(_stall(pid, LONG_STALL_S))
            resumed = time.monotonic()
            resumed_sim = gh.sim_time(probe)   # at most, as stalls_began_sim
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
    commands = sorted({gh.stamp_s(m) for _, m in probe.received("/wheel_cmd")})
    after_start = [t for t in commands if t >= stalls_began_sim]
    gaps = [round((b - a) / period) - 1 for a, b in zip(after_start, after_start[1:])]
    stalled_periods = sum(round(d / wall_period) for d in (*SHORT_STALLS_S, LONG_STALL_S))

    # 1. After a stall the newest feedback is answered and the periods it queued are skipped: a
    # backlog replay would answer every period, late, and leave no gap at all. (A loaded machine
    # stalls the nodes too, which adds gaps: the bound is on what the test's stalls must leave.)
    report(f"{sum(gaps)} periods skipped after the stalls began ({stalled_periods} stalled), the largest gaps: "
           f"{sorted(gaps, reverse=True)[:2 * len(stalls)]} ({len(after_start)} commands, "
           f"{round((after_start[-1] - after_start[0]) / period) + 1} periods)")
    assert sum(gaps) >= 0.5 * stalled_periods, "the controller replayed its backlog after the stalls"

    # 2. Counted: the controller's skipped and missed periods, the bridge's watchdog trip.
    diagnostics = probe.received("/diagnostics")
    control = gh.diagnostic_values(diagnostics, "omniguide_control")
    bridge = gh.diagnostic_values(diagnostics, "omniguide_fpga_bridge")
    sim = gh.diagnostic_values(diagnostics, "omniguide_sim")
    report(f"controller {control}; bridge watchdog_trips {bridge['watchdog_trips']}, brake_applications "
           f"{bridge['brake_applications']}; simulator {sim}")
    assert int(control["skipped_backlog"]) >= 0.5 * stalled_periods
    # Its counters as of its last /diagnostics (stamped with its clock): the gaps up to then.
    counted_until = max(gh.stamp_s(m) for _, m in diagnostics
                        if any(st.name.startswith("omniguide_control") for st in m.status))
    assert int(control["missed_periods"]) >= sum(
        round((b - a) / period) - 1 for a, b in zip(after_start, after_start[1:]) if b <= counted_until)
    assert int(bridge["watchdog_trips"]) >= 1 and "watchdog: no /wheel_cmd" in bridge_log
    # The simulator steps on: every short stall's periods ran on an older voltage (the long one's
    # too, until the watchdog's 0 V, stamped for the current period, came).
    assert int(sim["late_voltage_periods"]) >= 0.5 * sum(round(d / wall_period) - 1 for d in SHORT_STALLS_S)

    # 3. The long stall trips the watchdog (logged on the system clock, as the stalls are): 0 V and
    # the brakes, off again once commands resumed.
    long_stopped, long_continued = stalls[-1]
    trips = [float(t) - long_stopped for t in WATCHDOG_LOG.findall(bridge_log)
             if long_stopped <= float(t) <= long_continued + 0.5]
    zero = sum(np.all(np.asarray(m.effort) == 0.0) for _, m in probe.received("/sim/motor_voltage")
               if gh.stamp_s(m) >= stalls_began_sim)
    brakes = [m.data for _, m in probe.received("/sim/wheel_brake")]
    report(f"long stall: watchdog tripped {[round(t * 1e3) for t in trips]} ms after SIGSTOP; {zero} periods at 0 V "
           f"after the stalls began; brake line {brakes}")
    assert trips and trips[0] >= watchdog_s - wall_period
    assert zero >= 1
    # The brake line is latched with depth 1: a lagging reader (the probe; the simulator too, on a
    # loaded machine, when the trip came late and commands resumed at once) may see only its last value.
    assert int(bridge["brake_applications"]) >= 1
    assert brakes[-1] is False and sim["brake_applied"] == "False"

    # 4. Nothing NaN.
    for topic, field in (("/wheel_cmd", "effort"), ("/sim/motor_voltage", "effort"), ("/controller/state", "position")):
        assert all(np.all(np.isfinite(getattr(m, field))) for _, m in probe.received(topic)), topic

    # 5. Tracking: the truth against the reference, before the stalls and 2 s after the last.
    from omniguide_ros.convert import odometry_to_state
    truth = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/sim/ground_truth")}
    reference = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/controller/reference")}
    first_stall_sim = stalls_began_sim

    def error(t0: float, t1: float) -> float:
        distances = [math.hypot(*(truth[t][:2] - reference[t][:2])) for t in reference if t0 <= t <= t1 and t in truth]
        assert len(distances) > 50, (t0, t1)
        return max(distances)

    before = error(first_stall_sim - 1.0, first_stall_sim)
    during = error(first_stall_sim, resumed_sim + RECOVERY_S)
    after = error(resumed_sim + RECOVERY_S, max(reference))
    # Periods the controller left unanswered after the long stall's gap, the largest (stamps are
    # exact; the probe's resumed_sim may lag): the machine's stalls, not the test's.
    long_gap_end = max(zip(after_start, after_start[1:]), key=lambda pair: pair[1] - pair[0])[1]
    recovery = [t for t in after_start if t >= long_gap_end]
    recovery_gaps = [round((b - a) / period) - 1 for a, b in zip(recovery, recovery[1:])]
    unanswered = sum(recovery_gaps)
    clean = unanswered <= CLEAN_UNANSWERED and max(recovery_gaps, default=0) <= CLEAN_GAP
    bound = TRACKED_CLEAN_M if clean else TRACKED_M
    report(f"tracking error (truth vs reference): max {before * 1000:.1f} mm in the 1 s before the stalls, "
           f"{during * 1000:.1f} mm during them and the {RECOVERY_S:g} s after, {after * 1000:.1f} mm from then on "
           f"({unanswered} periods unanswered after the stalls, at most {max(recovery_gaps, default=0)} in a row: "
           f"bound {bound * 1000:g} mm)")
    assert after <= bound
    assert "Traceback" not in controller_log
