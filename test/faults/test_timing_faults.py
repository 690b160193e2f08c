"""Timing faults on the wire: the EKF's wheel states dropped, delayed and reordered.

A relay in the test's probe stands between the bridge's /wheel_states and the EKF (remapped to
/faulty/wheel_states): of every wheel-state message, 10 % are dropped, 10 % held back and sent
after the next one (delayed a period and reordered), the rest forwarded at once (seeded). The
EKF (tight, started from the known pose) must keep publishing, count the late ones, and keep its
error against the ground truth bounded; it is compared with the dead reckoning of the same run,
which got every message.

Other timing faults: /clock jumping back (a restarted simulator or bag) is
test_node_deaths.py::test_a_…; a stalled controller in lockstep is the watchdog of
test/test_graph_faults.py. Measured numbers are printed (pytest -s) with the prefix "[timing]".
"""
from __future__ import annotations

import random
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import graph_helpers as gh  # noqa: E402

pytestmark = [pytest.mark.ros]

DROP, DELAY = 0.10, 0.10
SIM_S = 20.0
START = [1.0, 4.0, 0.7853982]     # inside the thesis's readers' triangle
# The fused error is the ZigBee fixes' noise, and when the EKF fuses a fix against the wheel states
# depends on the relay's (wall-clock) lag: near one run's figure, not bit-exact.
FUSED_ERROR_MAX_M = 0.12          # measured 6.1 cm max on bdd678d/2026-12-20 (5.0 cm in the run README quoted); was 0.3 m
HEADING_ERROR_MAX_DEG = 3.0       # measured 1.21 deg max on bdd678d/2026-12-20 (both runs); was 5 deg


class FaultyLink:
    """Forwards /wheel_states to /faulty/wheel_states, dropping and reordering some (seeded)."""

    def __init__(self, probe: gh.Probe, seed: int = 7) -> None:
        from sensor_msgs.msg import JointState
        self.rng = random.Random(seed)
        self.lock = threading.Lock()
        self.held = None
        self.counts = {"received": 0, "dropped": 0, "delayed": 0, "reordered": 0, "forwarded": 0}
        self.sent: list[float] = []     # the stamps forwarded, in the order they went out
        self.pub = probe.publisher("/faulty/wheel_states", JointState)
        probe.on("/wheel_states", JointState, self.on_message)

    def on_message(self, msg) -> None:
        with self.lock:
            self.counts["received"] += 1
            draw = self.rng.random()
            held, self.held = self.held, None
            if draw < DROP:
                self.counts["dropped"] += 1
            elif draw < DROP + DELAY and held is None:
                self.counts["delayed"] += 1
                self.held = msg
            else:
                self._send(msg)
                if held is not None:
                    self.counts["reordered"] += 1
            if held is not None:     # the one held back goes out now: after a later one, unless that was dropped
                self._send(held)

    def _send(self, msg) -> None:
        self.pub.publish(msg)
        self.counts["forwarded"] += 1
        self.sent.append(gh.stamp_s(msg))

    def in_order_and_late(self, until_s: float) -> tuple[set[float], list[float]]:
        """What the EKF's rule (a stamp not after the last one it used is refused) makes of the
        forwarded stamps up to ``until_s``: the stamps it must answer, and the ones it must refuse."""
        in_order, late, last = set(), [], -1.0
        with self.lock:
            sent = list(self.sent)
        for stamp in sent:
            if stamp > last:
                last = stamp
                if stamp <= until_s:
                    in_order.add(stamp)
            elif stamp < last and stamp <= until_s:
                late.append(stamp)
        return in_order, late


def test_dropped_delayed_and_reordered_wheel_states_leave_the_ekf_running_and_bounded(private_domain_env, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry

    from omniguide_ros.convert import odometry_to_state
    params_file, params = gh.scenario_params_file(
        # fused feedback gives the localization nodes their parameters; the controller runs on odom
        "experiment_line", tmp_path, [f"initial_pose={START}", "transient_s=1", "controller.feedback=fused"],
        edits={"simulator": {"duration_s": 0.0},
               "controller": {"feedback": "odom", "wait_for_initial_pose": False},
               "ekf": {"mode": "tight", "require_initial_pose": False,
                       "initial_pose_guess": START, "initial_std_guess": [0.05, 0.05, 0.02]}})
    names = ["simulator", "bridge", "controller", "zigbee_emulator"]
    with gh.quiet_domain(int(private_domain_env["ROS_DOMAIN_ID"])) as domain, \
            gh.Probe(domain, name="timing_probe") as probe:
        env = dict(private_domain_env, ROS_DOMAIN_ID=str(domain))
        for topic, msg_type in (("/odometry/filtered", Odometry), ("/odom", Odometry),
                                ("/sim/ground_truth", Odometry), ("/diagnostics", DiagnosticArray)):
            probe.record(topic, msg_type)
        link = FaultyLink(probe)
        ekf = gh.start_node_process("ekf", params_file, env, ["-r", "__node:=ekf", "-r", "/wheel_states:=/faulty/wheel_states"])
        try:
            with gh.Nodes(tmp_path, params_file, env, names) as nodes:
                gh.start_loop(probe, names + ["ekf"], subscribers=("/faulty/wheel_states",), nodes_timeout_s=90.0)

                gh.wait_for(lambda: gh.sim_time(probe) >= SIM_S, 120.0, f"{SIM_S:g} s of sim")
                # Every estimate up to SIM_S is in (one after it is: the relay and DDS keep the order).
                gh.wait_for(lambda: any(gh.stamp_s(m) > SIM_S for _, m in probe.received("/odometry/filtered")),
                            60.0, f"an estimate after {SIM_S:g} s")
                # The EKF's counters once it has used two in-order messages after SIM_S: every late one
                # up to SIM_S is counted in them.
                expected_periods = len(link.in_order_and_late(SIM_S)[0]) + 2
                gh.wait_for(lambda: int(gh.diagnostic_values(probe.received("/diagnostics"), "omniguide_localization: ekf")
                                        .get("periods", "0")) >= expected_periods, 10.0, "the EKF's diagnostics")
                diag = gh.diagnostic_values(probe.received("/diagnostics"), "omniguide_localization: ekf")
                late_sent = len(link.in_order_and_late(float("inf"))[1])     # read after diag: not fewer
                nodes.assert_alive()
                assert ekf.poll() is None, "the EKF died"
        finally:
            ekf.send_signal(2)
            ekf_output, _ = ekf.communicate(timeout=10)
    assert ekf.returncode == 0, ekf_output[-2000:]
    truth = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/sim/ground_truth")}
    fused = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/odometry/filtered")}
    odom = {gh.stamp_s(m): odometry_to_state(m)[1] for _, m in probe.received("/odom")}
    stamps = sorted(t for t in fused if t in truth and t <= SIM_S)
    fused_err = np.array([np.hypot(*(fused[t][:2] - truth[t][:2])) for t in stamps])
    heading_err = np.array([abs(np.angle(np.exp(1j * (fused[t][2] - truth[t][2])))) for t in stamps])
    # The bridge's odometry starts at the scenario's pose in odom = map here; it saw every period.
    odom_err = np.array([np.hypot(*(odom[t][:2] - truth[t][:2])) for t in stamps if t in odom])
    in_order, late = link.in_order_and_late(SIM_S)
    answered = {t for t in fused if t <= SIM_S}
    gh_report = (f"link {link.counts}; EKF periods {diag.get('periods')}, late {diag.get('late_wheel_states')}; "
                 f"up to {SIM_S:g} s: {len(in_order)} in-order messages, {len(answered)} estimates "
                 f"({len(answered - in_order)} not forwarded in order, {len(in_order - answered)} missing), "
                 f"{len(late)} late; {len(stamps)} estimates over {SIM_S:g} s; fused error mean {fused_err.mean() * 100:.1f} cm, "
                 f"max {fused_err.max() * 100:.1f} cm, heading max {np.degrees(heading_err.max()):.2f} deg; "
                 f"dead reckoning (every message) max {odom_err.max() * 100:.2f} cm")
    print(f"[timing] {gh_report}", flush=True)
    assert link.counts["dropped"] > 0.05 * link.counts["received"] and link.counts["delayed"] > 0.05 * link.counts["received"]
    # Every message that came in order got an estimate, and nothing else did: exactly, up to SIM_S
    # (the relay's draws are seeded and see every message; the EKF answers by stamp order alone).
    assert answered == in_order, (sorted(answered - in_order)[:10], sorted(in_order - answered)[:10])
    # Every reordered one was late and refused: counted by the EKF once it had used the messages
    # after it, and not more than the relay had sent out of order when the counters were read.
    assert len(late) <= int(diag["late_wheel_states"]) <= late_sent, (len(late), diag["late_wheel_states"], late_sent)
    assert len(stamps) >= 0.75 * SIM_S * 100
    # A lost period or two is integrated over the next one's interval (a gap over 0.1 s would follow the
    # encoders' angles: test_hosts_graph f): the estimate stays in the fix noise.
    assert fused_err.max() < FUSED_ERROR_MAX_M and np.degrees(heading_err.max()) < HEADING_ERROR_MAX_DEG
    assert not np.any(np.isnan(fused_err))
