"""Each node of the graph SIGKILLed mid-run: what the survivors do, and what a restart brings back.

| killed | what must hold | test |
|---|---|---|
| controller | bridge watchdog: 0 V in ~100 ms, brakes, < 1 cm/s within 2 s | test/test_graph_faults.py::test_g_… |
| simulator | bridge flags it (FAULT_FLAGS.SIM_TIMEOUT, /diagnostics ERROR), controller flags its feedback timeout, both keep running; a restarted simulator (time jumps back to 0) is followed: encoders and odometry start over, the loop closes again | test_a_… |
| localizer (loose mode) | the EKF predicts only and says so; it is back to "ok" soon after a restarted localizer sends fixes again, its error bounded | test_b_… |
| EKF | the controller stops driving on the stale pose: feedback timeout, 0 V, the watchdog's brakes, < 1 cm/s | test_b_… |
| ZigBee emulator (fused, tight) | the EKF predicts only and says so, its covariance grows every period; the orchestrator's restart policy starts the emulator again and the EKF is back to "ok", its covariance shrinking | test_c_… |
| bridge (realtime) | the simulator's motor drivers time out (command_timeout_s, wall, from the death): 0 V and the brakes, counted; < 1 cm/s within 1.5 s of sim after the timeout; the controller flags its feedback timeout | test_d_… |

The graphs run on UDP over 127.0.0.1 (graph_helpers.sigkill_env says why). Measured numbers are
printed (pytest -s) with the prefix "[deaths]".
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
STOPPED_M_S = 0.01
D_KILL_AT_M_S = 0.17                # d kills the bridge once the robot is this fast (the line: 0.2 m/s)
# d at half speed, as test_controller_overrun: at 1.0 beside a test suite and two busy loops the
# bridge's last command answered 2.93 s of sim where the simulator was past 4 s, and the
# simulator's wall-clock command timeout never fired in the 3.9 s of sim the test watched after.
D_REAL_TIME_FACTOR = 0.5
D_TIMEOUT_SCHEDULING_S = 0.5        # d: the simulator's timer on a loaded machine, beyond command_timeout_s
D_BRAKE_STOP_MAX_S = 1.5            # d: from the command timeout to < 1 cm/s: 0.68-0.74 s measured
SIM_TIMEOUT_LOG = re.compile(r"\[ERROR\] \[(\d+\.\d+)\] \[simulator\]: no /sim/motor_voltage for .*? at t=(\d+\.\d+) s")
# Bounds near what was measured on bdd678d/2026-12-20 (RESULTS.md's run, then this branch's). The
# fused errors are lockstep runs, but where in the ZigBee noise a kill and a restart fall depends
# on wall-clock node start-ups, so they move by a few cm from run to run.
A_ODOM_GAP_MAX_M = 0.005            # a, odometry vs truth after the restart: 2.18, 2.23 mm; was 1 cm
B_PREDICTING_ERROR_MAX_M = 0.10     # b, localizer dead: 2.9, 2.8 cm while predicting; was 0.5 m
B_FUSED_AGAIN_ERROR_MAX_M = 0.10    # b, fusing again: 2.9, 2.8 cm in the second before the EKF dies; was 0.5 m
# b, loose mode: a fix (1 s of readings, stamped at their mean) is fused fix_delay_s (1 s) after its
# stamp and the next comes 1 s later, so a healthy loose EKF's ZigBee age runs 1.0-2.2 s (measured):
# the default 2 s timeout (for tight mode's 0.2 s readings) flickers to predict-only on a live localizer.
B_LOOSE_ZIGBEE_TIMEOUT_S = 3.0
C_UNTIL_OK_ERROR_MAX_M = 0.06       # c, emulator dead until ok: 2.2 cm (odometry alone is good here); was 0.3 m
C_FUSED_AGAIN_ERROR_MAX_M = 0.20    # c, 0-10 s after ok: 9.0 cm 5-10 s after, the tight EKF's noise level; was 0.3 m
# c: from the restart to "ok" in sim time, but the time is the emulator's start-up (a Python process
# importing rclpy: wall time) run at whatever rate lockstep reaches meanwhile: 4.0 s measured, a
# timing figure the bound leaves room for on a loaded machine (issue 19 point 2), not a tight one.
C_BACK_TO_OK_MAX_S = 30.0


def report(line: str) -> None:
    print(f"[deaths] {line}", flush=True)


def _speed(msg) -> float:
    from omniguide_ros.convert import odometry_to_state
    _, _, velocity = odometry_to_state(msg)
    return math.hypot(velocity[0], velocity[1])


def _stopped_after(speeds: dict[float, float], t0: float) -> float:
    """Sim seconds from t0 to the first speed below STOPPED_M_S after it (inf if none)."""
    stopped = [t for t in sorted(speeds) if t > t0 and speeds[t] < STOPPED_M_S]
    return stopped[0] - t0 if stopped else math.inf


def _truth_speed(probe) -> float:
    """The robot's speed in the latest ground truth the probe got (0 before any)."""
    received = probe.received("/sim/ground_truth")
    return _speed(received[-1][1]) if received else 0.0


def _diag_status(probe, prefix: str, since_wall: float = 0.0):
    """The latest DiagnosticStatus named ``prefix``… received after ``since_wall``."""
    for wall, msg in reversed(probe.received("/diagnostics")):
        if wall < since_wall:
            break
        for status in msg.status:
            if status.name.startswith(prefix):
                return status
    return None


def _call_until_answered(probe, service: str, attempts: int = 10) -> None:
    """The dead server's endpoints linger in the graph (until their DDS lease ends): a request
    sent before the new server is discovered goes nowhere, so ask again."""
    for _ in range(attempts):
        try:
            assert probe.call_trigger(service, timeout_s=3.0).success
            return
        except AssertionError:   # wait_for's timeout
            continue
    raise AssertionError(f"{service} never answered")


def _kill(nodes, name: str) -> float:
    gh.assert_on_udp(nodes, name)
    process = nodes.process(name)
    os.kill(process.pid, signal.SIGKILL)
    assert process.wait(timeout=5) == -signal.SIGKILL
    return time.monotonic()


# ------------------------------------------------------------------------------------------
# a: the simulator dies, then comes back with its clock at 0
# ------------------------------------------------------------------------------------------

def test_a_dead_simulator_is_flagged_by_the_survivors_and_a_restarted_one_is_followed(private_domain_env, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    params_file, params = gh.scenario_params_file(
        "experiment_line", tmp_path, ["initial_pose=[0.0, 0.0, 0.7853982]", "transient_s=1",
                                     "controller.feedback=odom"],   # no EKF in this graph
        edits={"simulator": {"duration_s": 0.0}})
    sim_timeout_s = params["bridge"]["sim_timeout_s"]
    names = ["simulator", "bridge", "controller"]
    with gh.quiet_domain(int(private_domain_env["ROS_DOMAIN_ID"])) as domain, \
            gh.Probe(domain, name="deaths_probe_a") as probe:
        env = gh.sigkill_env(private_domain_env, domain)     # the nodes on UDP: its docstring
        for topic, msg_type in (("/wheel_cmd", JointState), ("/odom", Odometry), ("/sim/ground_truth", Odometry),
                                ("/diagnostics", DiagnosticArray)):
            probe.record(topic, msg_type)
        with gh.Nodes(tmp_path, params_file, env, names) as nodes:
            gh.start_loop(probe, names, nodes_timeout_s=NODE_START_TIMEOUT_S)
            gh.wait_for(lambda: gh.sim_time(probe) >= 3.0, 30.0, "sim time 3 s")
            killed_at = _kill(nodes, "simulator")
            time_at_kill = gh.sim_time(probe)
            # The survivors: flagged within sim_timeout_s (+ a diagnostics period), still running.
            gh.wait_for(lambda: (s := _diag_status(probe, "omniguide_fpga_bridge:", killed_at)) is not None
                        and s.message.startswith("simulator silent"), sim_timeout_s + 5.0, "bridge flags the sim")
            bridge_flagged_after = time.monotonic() - killed_at
            gh.wait_for(lambda: (s := _diag_status(probe, "omniguide_control:", killed_at)) is not None
                        and s.message.startswith("feedback timeout"), 5.0, "controller flags its feedback")
            bridge_status = _diag_status(probe, "omniguide_fpga_bridge:", killed_at)
            assert nodes.alive("bridge") and nodes.alive("controller")
            # The simulator comes back (as the orchestrator's restart policy would start it).
            restarted_at = time.monotonic()
            nodes.graph.start_node(nodes.graph.nodes["simulator"])
            gh.wait_for(lambda: nodes.log("simulator").count("simulator ready") == 2, NODE_START_TIMEOUT_S,
                        "the new simulator")
            _call_until_answered(probe, "/simulator/start")
            gh.wait_for(lambda: any(w > restarted_at and gh.stamp_s(m) >= 3.0 for w, m in probe.received("/wheel_cmd")),
                        60.0, "3 s of the restarted run answered")
            nodes.assert_alive()
            bridge_log, controller_log = nodes.log("bridge"), nodes.log("controller")
    bridge_values = {kv.key: kv.value for kv in bridge_status.values}
    assert bridge_status.level == DiagnosticStatus.ERROR and bridge_values["sim_silent"] == "True"
    assert int(bridge_values["fault_flags"]) & 0x10, "FAULT_FLAGS.SIM_TIMEOUT latched"
    assert "the simulator is silent" in bridge_log
    assert "time jumped back" in bridge_log and "time jumped back" in controller_log
    # After the restart: odometry started over at the new start pose and tracks the new truth.
    truth = {gh.stamp_s(m): m for w, m in probe.received("/sim/ground_truth") if w > restarted_at}
    odom = {gh.stamp_s(m): m for w, m in probe.received("/odom") if w > restarted_at}
    common = sorted(set(truth) & set(odom))
    from omniguide_ros.convert import odometry_to_state
    gap = max(np.hypot(*(odometry_to_state(odom[t])[1][:2] - odometry_to_state(truth[t])[1][:2])) for t in common)
    commands_after = [gh.stamp_s(m) for w, m in probe.received("/wheel_cmd") if w > restarted_at]
    report(f"a simulator killed at sim {time_at_kill:.2f} s: bridge flagged it after {bridge_flagged_after:.1f} s "
           f"(sim_timeout_s {sim_timeout_s:g}); restarted: {len(commands_after)} commands from sim "
           f"{min(commands_after):.2f} s, odometry vs truth over {len(common)} periods: max {gap * 1000:.2f} mm")
    assert bridge_flagged_after <= sim_timeout_s + 2.0
    assert min(commands_after) < 0.05, "the restarted run is answered from its first periods"
    assert len(common) > 250 and gap < A_ODOM_GAP_MAX_M


FUSED_START = [1.0, 4.0, 0.7853982]   # inside the thesis's readers' triangle


def fused_line_params(tmp_path, ekf: dict | None = None):
    """experiment_line on fused feedback with the EKF started at the true pose (no ZigBee
    initialization: these tests are about a node dying, not about finding the start)."""
    return gh.scenario_params_file(
        "experiment_line", tmp_path, [f"initial_pose={FUSED_START}", "transient_s=1", "controller.feedback=fused"],
        edits={"simulator": {"duration_s": 0.0},
               "controller": {"wait_for_initial_pose": False},
               "localizer": {"auto_initialize": False},
               "ekf": {"require_initial_pose": False, "initial_pose_guess": FUSED_START,
                       "initial_std_guess": [0.05, 0.05, 0.02], **(ekf or {})}})


def record_fused_topics(probe) -> None:
    """What tests b and c read: the commands, the fused estimate against the truth, the localizer's
    fixes, the diagnostics."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    for topic, msg_type in (("/wheel_cmd", JointState), ("/odometry/filtered", Odometry),
                            ("/sim/ground_truth", Odometry), ("/diagnostics", DiagnosticArray),
                            ("/zigbee/pose", PoseWithCovarianceStamped)):
        probe.record(topic, msg_type)


EKF_STATUS = "omniguide_localization: ekf"
LOCALIZER_STATUS = "omniguide_localization: localizer"


def _status_text(probe, prefix: str) -> str:
    """A DiagnosticStatus as a line for a failure message: level, message, key values."""
    status = _diag_status(probe, prefix)
    if status is None:
        return f"no {prefix} status received"
    return f"level {status.level} {status.message!r} " + ", ".join(f"{kv.key}={kv.value}" for kv in status.values)


def _wait_for_restarted_localizer(probe, nodes, restarted_wall: float) -> None:
    """The restarted localizer up (its second 'localizer ready'), then its first fix at the probe.

    Its start-up is a Python process importing rclpy: wall time, which a loaded machine stretches
    (hence the node start-up timeout), so it is waited for on its own; each step's failure says what
    the localizer had logged and said."""
    def localizer_log_tail() -> str:
        return "localizer log:\n" + "\n".join(nodes.log("localizer").splitlines()[-15:])

    gh.wait_for(lambda: not nodes.alive("localizer") or nodes.log("localizer").count("localizer ready") >= 2,
                NODE_START_TIMEOUT_S, lambda: f"the restarted localizer's start-up; {localizer_log_tail()}")
    assert nodes.alive("localizer"), f"the restarted localizer exited; {localizer_log_tail()}"
    gh.wait_for(lambda: any(wall > restarted_wall for wall, _ in probe.received("/zigbee/pose")), 60.0,
                lambda: f"a fix from the restarted localizer; its latest status: "
                        f"{_status_text(probe, LOCALIZER_STATUS)}; {localizer_log_tail()}")


# ------------------------------------------------------------------------------------------
# b: the localizer dies and comes back, then the EKF dies
# ------------------------------------------------------------------------------------------

def test_b_dead_localizer_means_predict_only_until_it_returns_and_a_dead_ekf_stops_the_robot(
        private_domain_env, tmp_path):
    params_file, params = fused_line_params(tmp_path, {"mode": "loose", "zigbee_timeout_s": B_LOOSE_ZIGBEE_TIMEOUT_S})
    zigbee_timeout_s = params["ekf"]["zigbee_timeout_s"]
    names = ["simulator", "bridge", "controller", "zigbee_emulator", "localizer", "ekf"]
    with gh.quiet_domain(int(private_domain_env["ROS_DOMAIN_ID"])) as domain, \
            gh.Probe(domain, name="deaths_probe_b") as probe:
        env = gh.sigkill_env(private_domain_env, domain)     # the nodes on UDP: its docstring
        record_fused_topics(probe)
        with gh.Nodes(tmp_path, params_file, env, names) as nodes:
            gh.start_loop(probe, names, nodes_timeout_s=NODE_START_TIMEOUT_S)
            gh.wait_for(lambda: gh.sim_time(probe) >= 4.0, 60.0, "sim time 4 s")
            _kill(nodes, "localizer")
            killed_sim = gh.sim_time(probe)

            def ekf_says(text: str) -> bool:
                status = _diag_status(probe, EKF_STATUS)
                return status is not None and status.message == text

            gh.wait_for(lambda: ekf_says("predict-only (zigbee timeout)"), 60.0, "the EKF predicts only")
            predict_only_sim = gh.sim_time(probe)
            assert nodes.alive("ekf") and nodes.alive("controller")
            nodes.graph.start_node(nodes.graph.nodes["localizer"])
            restarted_wall = time.monotonic()   # the probe's receive clock
            restarted_sim = gh.sim_time(probe) if probe.received("/sim/ground_truth") else math.nan
            _wait_for_restarted_localizer(probe, nodes, restarted_wall)
            gh.wait_for(lambda: gh.sim_time(probe) > restarted_sim + 1.0 and ekf_says("ok"), 60.0,
                        lambda: f"the EKF fusing again; its latest status: {_status_text(probe, EKF_STATUS)}")
            back_sim = gh.sim_time(probe)
            # Now the EKF dies: the controller must not drive on its last pose.
            ekf_killed_wall = _kill(nodes, "ekf")
            gh.wait_for(lambda: (s := _diag_status(probe, "omniguide_control:", ekf_killed_wall)) is not None
                        and s.message.startswith("feedback timeout"), 60.0, "the controller's feedback timeout")
            # Its death in sim time is its last estimate's stamp: the probe's own view of the loop
            # (its latest ground truth) lags the loop by however busy the machine is.
            ekf_killed_sim = gh.stamp_s(probe.received("/odometry/filtered")[-1][1])
            gh.wait_for(lambda: gh.sim_time(probe) >= ekf_killed_sim + 2.5, 60.0, "2.5 s of sim after the EKF died")
            assert nodes.alive("controller") and nodes.alive("bridge") and nodes.alive("simulator")
            controller_log, bridge_log = nodes.log("controller"), nodes.log("bridge")
    from omniguide_ros.convert import odometry_to_state
    truth = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/sim/ground_truth")}
    fused = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/odometry/filtered")}

    def fused_error(t0: float, t1: float) -> float:
        errors = [np.hypot(*(fused[t][:2] - truth[t][:2])) for t in fused if t0 <= t <= t1 and t in truth]
        return float(np.max(errors)) if errors else math.nan

    speeds = {gh.stamp_s(m): _speed(m) for _, m in probe.received("/sim/ground_truth")}
    v_at_kill = speeds[min(speeds, key=lambda t: abs(t - ekf_killed_sim))]
    stopped_after = _stopped_after(speeds, ekf_killed_sim)
    report(f"b localizer killed at sim {killed_sim:.2f} s; EKF predict-only at {predict_only_sim:.2f} s "
           f"(zigbee_timeout_s {zigbee_timeout_s:g}); localizer restarted at {restarted_sim:.2f} s, EKF ok at "
           f"{back_sim:.2f} s; fused error max {fused_error(1.0, killed_sim) * 100:.1f} cm before, "
           f"{fused_error(killed_sim, back_sim) * 100:.1f} cm while predicting, "
           f"{fused_error(back_sim - 1.0, ekf_killed_sim) * 100:.1f} cm after")
    report(f"b EKF killed after its last estimate at sim {ekf_killed_sim:.2f} s, at {v_at_kill:.3f} m/s: below "
           f"1 cm/s {stopped_after:.2f} s (sim) later")
    assert predict_only_sim - killed_sim <= zigbee_timeout_s + 3.0   # the timeout plus a fix window and a diagnostic period
    assert fused_error(killed_sim, back_sim) < B_PREDICTING_ERROR_MAX_M
    assert fused_error(back_sim - 1.0, ekf_killed_sim) < B_FUSED_AGAIN_ERROR_MAX_M
    assert "silent for more than" in controller_log and "brakes applied" in bridge_log
    assert v_at_kill > 0.1 and stopped_after <= 2.0
    assert all(v < STOPPED_M_S for t, v in speeds.items() if t >= ekf_killed_sim + 2.0)


# ------------------------------------------------------------------------------------------
# c: the ZigBee reader emulator dies on a fused run; the orchestrator's restart policy brings it back
# ------------------------------------------------------------------------------------------

def _position_std(msg) -> float:
    """The fused estimate's position std: sqrt of the x and y variances summed."""
    return math.sqrt(msg.pose.covariance[0] + msg.pose.covariance[7])


def _pose_covariance_det(msg) -> float:
    """det of the (x, y, yaw) block of the pose covariance: the filter's det P."""
    index = [0, 1, 5]
    return float(np.linalg.det(np.asarray(msg.pose.covariance).reshape(6, 6)[np.ix_(index, index)]))


def test_c_dead_zigbee_emulator_means_predict_only_with_growing_covariance_until_the_restarted_one_reads(
        private_domain_env, tmp_path):
    params_file, params = fused_line_params(tmp_path)
    zigbee_timeout_s = params["ekf"]["zigbee_timeout_s"]
    names = ["simulator", "bridge", "controller", "zigbee_emulator", "ekf"]
    with gh.quiet_domain(int(private_domain_env["ROS_DOMAIN_ID"])) as domain, \
            gh.Probe(domain, name="deaths_probe_c") as probe:
        env = gh.sigkill_env(private_domain_env, domain)     # the nodes on UDP: its docstring
        record_fused_topics(probe)
        with gh.Nodes(tmp_path, params_file, env, names) as nodes:
            nodes.graph.restart_policy = "restart"   # what `--restart-policy restart` gives the orchestrator

            def ekf_status(since_wall: float = 0.0) -> str:
                status = _diag_status(probe, EKF_STATUS, since_wall)
                return status.message if status is not None else ""

            gh.start_loop(probe, names, nodes_timeout_s=NODE_START_TIMEOUT_S)
            gh.wait_for(lambda: gh.sim_time(probe) >= 8.0 and ekf_status().startswith("ok"), 90.0,
                        "sim time 8 s, the EKF fusing")
            killed_wall = _kill(nodes, "zigbee_emulator")
            killed_sim = gh.sim_time(probe)
            gh.wait_for(lambda: ekf_status(killed_wall) == "predict-only (zigbee timeout)", 60.0,
                        "the EKF predicts only")
            predict_only_sim = gh.sim_time(probe)
            gh.wait_for(lambda: gh.sim_time(probe) >= predict_only_sim + 3.0, 60.0, "3 s of predicting")
            restarted_sim = gh.sim_time(probe)
            restarted_wall = time.monotonic()
            nodes.graph.handle_deaths()             # the orchestrator's supervision step: restart it
            assert nodes.alive("zigbee_emulator") and nodes.graph.nodes["zigbee_emulator"].restarts == 1
            gh.wait_for(lambda: ekf_status(restarted_wall).startswith("ok"), 90.0, "the EKF fusing again")
            back_sim = gh.sim_time(probe)
            gh.wait_for(lambda: gh.sim_time(probe) >= back_sim + 10.0, 90.0, "10 s of fusing again")
            nodes.assert_alive()
            events = list(nodes.graph.events)
    from omniguide_ros.convert import odometry_to_state
    truth = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/sim/ground_truth")}
    fused = {gh.stamp_s(m): m for _, m in probe.received("/odometry/filtered")}
    std = {t: _position_std(m) for t, m in fused.items()}
    error = {t: float(np.hypot(*(odometry_to_state(m)[1][:2] - truth[t][:2]))) for t, m in fused.items() if t in truth}

    def at(series: dict, t: float) -> float:
        return series[min(series, key=lambda s: abs(s - t))]

    def worst(series: dict, t0: float, t1: float) -> float:
        return max(v for t, v in series.items() if t0 <= t <= t1)

    # det F = 1: with nothing fused every prediction multiplies det P by more than 1. The position
    # variance alone may dip while a correlated heading error unwinds (test_sensor_faults saw it too).
    det = {t: _pose_covariance_det(m) for t, m in fused.items()}
    predicting = sorted(t for t in det if predict_only_sim <= t <= restarted_sim)
    growth = [det[b] > det[a] for a, b in zip(predicting, predicting[1:])]
    std_kill, std_restart, std_back = at(std, killed_sim), at(std, restarted_sim), at(std, back_sim + 10.0)
    det_kill, det_restart, det_back = at(det, killed_sim), at(det, restarted_sim), at(det, back_sim + 10.0)
    report(f"c zigbee emulator killed at sim {killed_sim:.2f} s; EKF predict-only by {predict_only_sim:.2f} s "
           f"(zigbee_timeout_s {zigbee_timeout_s:g}); position std {std_kill * 100:.1f} cm at the kill, "
           f"{std_restart * 100:.1f} cm at the restart, det P x{det_restart / det_kill:.2f} (growing in {sum(growth)} "
           f"of {len(growth)} predicted periods); restarted at {restarted_sim:.2f} s, EKF ok at {back_sim:.2f} s, "
           f"std {std_back * 100:.1f} cm and det P x{det_back / det_restart:.3f} 10 s later; "
           f"error max {worst(error, killed_sim - 5.0, killed_sim) * 100:.1f} cm in the 5 s before the kill, "
           f"{worst(error, killed_sim, back_sim) * 100:.1f} cm until ok, {at(error, restarted_sim) * 100:.1f} cm "
           f"at the restart, {worst(error, back_sim, back_sim + 5.0) * 100:.1f} cm 0-5 s and "
           f"{worst(error, back_sim + 5.0, back_sim + 10.0) * 100:.1f} cm 5-10 s after ok; "
           f"events {events}")
    assert predict_only_sim - killed_sim <= zigbee_timeout_s + 2.0   # the timeout plus a diagnostics period
    assert len(predicting) > 200 and all(growth), "det P grows every period while predicting"
    assert det_restart > 1.5 * det_kill
    assert any("restarting zigbee_emulator (#1)" in e for e in events)
    assert back_sim - restarted_sim <= C_BACK_TO_OK_MAX_S
    # det P, not the position std: fusing again first pins the heading, and the position std may sit
    # at the filter's steady level (12-13 cm at 4 dB, tight) above the one it had at the restart
    # (seen in CI: 12.0 -> 13.0 cm while det P fell x0.34).
    assert det_back < det_restart
    # Odometry alone is good on this line: the error need not grow while predicting, and fusing
    # again brings it back to the readers' noise level, not below it.
    assert worst(error, killed_sim, back_sim) < C_UNTIL_OK_ERROR_MAX_M
    assert worst(error, back_sim, back_sim + 10.0) < C_FUSED_AGAIN_ERROR_MAX_M


# ------------------------------------------------------------------------------------------
# d: the bridge (the SoPC) dies in realtime: the motor drivers must not keep driving
# ------------------------------------------------------------------------------------------

def test_d_dead_bridge_times_the_simulators_motor_drivers_out_to_0_v_and_the_brakes(private_domain_env, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    params_file, params = gh.scenario_params_file(
        "experiment_line", tmp_path, ["initial_pose=[0.0, 0.0, 0.7853982]", "transient_s=1",
                                      "controller.feedback=odom"],
        mode="realtime", edits={"simulator": {"duration_s": 0.0, "real_time_factor": D_REAL_TIME_FACTOR}})
    command_timeout_s = params["simulator"]["command_timeout_s"]
    names = ["simulator", "bridge", "controller"]
    with gh.quiet_domain(int(private_domain_env["ROS_DOMAIN_ID"])) as domain, \
            gh.Probe(domain, name="deaths_probe_d") as probe:
        env = gh.sigkill_env(private_domain_env, domain)     # the nodes on UDP: its docstring
        for topic, msg_type in (("/sim/ground_truth", Odometry), ("/diagnostics", DiagnosticArray),
                                ("/sim/motor_voltage", JointState)):
            probe.record(topic, msg_type)
        with gh.Nodes(tmp_path, params_file, env, names) as nodes:
            gh.start_loop(probe, names, nodes_timeout_s=NODE_START_TIMEOUT_S)
            # A robot moving on the line, past its start-up, however slowly a loaded machine's realtime
            # loop got it there (CI: 0.08 m/s at 3.92 s of sim; quiet: 0.26 m/s at 3.94 s).
            gh.wait_for(lambda: gh.sim_time(probe) >= 4.0 and _truth_speed(probe) > D_KILL_AT_M_S, 60.0,
                        f"sim time 4 s and {D_KILL_AT_M_S} m/s")
            killed_wall = _kill(nodes, "bridge")
            killed_system = time.time()       # the clock of the nodes' log lines
            killed_sim = gh.sim_time(probe)   # the probe's clock: it may lag; the last command says (below)
            gh.wait_for(lambda: (s := _diag_status(probe, "omniguide_control:", killed_wall)) is not None
                        and s.message.startswith("feedback timeout"), 60.0, "the controller's feedback timeout")
            controller_values = {kv.key: kv.value for kv in _diag_status(probe, "omniguide_control:", killed_wall).values}
            gh.wait_for(lambda: gh.sim_time(probe) >= killed_sim + 3.0, 30.0, "3 s of sim after the bridge died")
            settled_wall = time.monotonic()
            sim_status = gh.wait_for(lambda: _diag_status(probe, "omniguide_sim:", settled_wall), 5.0,
                                     "the simulator's diagnostics")
            assert nodes.alive("simulator") and nodes.alive("controller")
            sim_log, controller_log = nodes.log("simulator"), nodes.log("controller")
    sim_values = {kv.key: kv.value for kv in sim_status.values}
    # The bridge died after its last command: that command's stamp is the period of the kill, on the
    # simulator's clock (the probe's /clock may lag). The bridge stamps each command with the wheel
    # state it answers.
    killed_sim = max(gh.stamp_s(m) for _, m in probe.received("/sim/motor_voltage"))
    speeds = {gh.stamp_s(m): _speed(m) for _, m in probe.received("/sim/ground_truth")}
    v_at_kill = speeds[min(speeds, key=lambda t: abs(t - killed_sim))]
    # Each in the clock that defines it: the timeout is wall time from the death (the log line's
    # system clock), the brakes' stop is physics, sim time from the timeout. A loaded machine's
    # bridge answers periods behind the simulator, so from the last command's stamp to the stop
    # is that lag as well (seen: 2.14 s, with 0.95 s on a quieter machine).
    timeouts = SIM_TIMEOUT_LOG.findall(sim_log)
    assert len(timeouts) == 1, sim_log[-2000:]
    timeout_after_s = float(timeouts[0][0]) - killed_system
    timeout_sim = float(timeouts[0][1])
    brake_stop_s = _stopped_after(speeds, timeout_sim)
    report(f"d bridge killed at sim {killed_sim:.2f} s at {v_at_kill:.3f} m/s; the simulator's command timeout "
           f"{timeout_after_s:.3f} s (wall) after the kill, at sim {timeout_sim:.2f} s; below 1 cm/s {brake_stop_s:.2f} s "
           f"(sim) after it (command_timeout_s {command_timeout_s:g}, real-time factor {D_REAL_TIME_FACTOR:g}); "
           f"simulator: {sim_status.message}, "
           f"command_timeouts {sim_values['command_timeouts']}, brake_applied {sim_values['brake_applied']}")
    assert v_at_kill > 0.15
    # silent since the last voltage, which came before the kill: 0.43-0.51 s measured
    assert 0.0 < timeout_after_s <= command_timeout_s + D_TIMEOUT_SCHEDULING_S
    assert timeout_sim >= killed_sim
    assert brake_stop_s <= D_BRAKE_STOP_MAX_S
    assert all(v < STOPPED_M_S for t, v in speeds.items() if t >= timeout_sim + D_BRAKE_STOP_MAX_S)
    assert sim_values["command_timeouts"] == "1" and sim_values["brake_applied"] == "True"
    assert "command timeout" in sim_status.message
    assert "silent for more than" in controller_log and controller_values["feedback_timeouts"] == "1"
