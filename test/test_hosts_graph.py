"""The graph across emulated hosts (omniguide_cli.hosts): network namespaces on a switch of the
run's own, DDS discovering over it. Needs root; without it every test here FAILS saying so (a
set-up failure, not a skip), except the one that checks the refusal itself.

a: a lockstep run on dead reckoning split over robot and infra gives the one-host run's metrics
   exactly, and its topics really crossed the link; no namespace of the run is left after it.
b: the bridge's register socket bound to the robot's address serves a client on infra and
   refuses one from a third host, counted on the bridge's /diagnostics.
c: without the privilege, ``scenario run --hosts`` refuses in one line, exit 2, and makes nothing.
d: SIGINT mid-run: exit 130, every node exits 0, the run's namespaces are gone.
e: a run removes the namespaces of a dead run of its own prefix, and nothing else.
f: the robot's cable pulled for 1 s, 5 s and 30 s (--link-down) during a fused lockstep tour, the
   recorder on the robot: the loop there keeps running on odometry, the controller's feedback
   timeout and the bridge's watchdog stop the robot as for a dead EKF, the EKF is back to "ok"
   and its error bounded once the link returns, nothing NaN is recorded, and the bag's stamp gaps
   say what the outage cost (none for outages DDS's reliable history covers, the EKF's estimates
   for the 30 s one, past the 20 s participant lease).

Measured numbers are printed (pytest -s) with the prefix "[hosts]".
"""
from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import graph_helpers as gh  # noqa: E402

from omniguide_cli import hosts  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

RUN = ("controller.feedback=odom", "duration_s=8", "transient_s=2")
RUN_TIMEOUT_S = 900.0
# The recorder is on infra and the loop on robot: every loop topic of 8 s at 100 Hz crosses the
# link (the one-host run's bag of this run is about 2 MB); far less means they did not.
MIN_LINK_BYTES = 1_000_000
IDENT = 0x4F4D4E49
WATCHDOG_TIMEOUT_MS = 0x38


def report(line: str) -> None:
    print(f"[hosts] {line}", flush=True)


@pytest.fixture(scope="module")
def privileged():
    try:
        hosts.check_privilege()
    except hosts.HostsError as exc:
        pytest.fail(f"set-up: this machine does not let the tests make emulated hosts: {exc}")


def own_namespaces() -> list[str]:
    tag = f"{hosts.NAMESPACE_PREFIX}{os.getpid()}-"
    return [n for n in hosts.namespace_names() if n.startswith(tag)]


# ----------------------------------------------------------------------------------------- a
def test_a_two_hosts_give_the_one_host_metrics(privileged, graph_domain, tmp_path):
    one = gh.run_graph("experiment_line", tmp_path / "one", list(RUN), timeout_s=RUN_TIMEOUT_S)
    two = gh.run_graph("experiment_line", tmp_path / "two", list(RUN), timeout_s=RUN_TIMEOUT_S,
                       hosts=["robot,infra"])
    link = two["hosts"]["link_bytes"]
    report(f"a experiment_line odom 8 s: mean_cm {one['tracking']['mean_cm']!r} one host / "
           f"{two['tracking']['mean_cm']!r} two hosts; wall {one['run']['wall_s']:.1f} / {two['run']['wall_s']:.1f} s; "
           f"robot sent {link['robot']['tx_bytes']} B, infra sent {link['infra']['tx_bytes']} B over the link")
    assert "hosts" not in one
    assert two["hosts"]["hosts"]["robot"]["placed"] == ["simulator", "bridge", "controller"]
    assert two["hosts"]["hosts"]["infra"]["placed"][-1] == "recorder"
    assert link["robot"]["tx_bytes"] > MIN_LINK_BYTES and link["infra"]["rx_bytes"] > MIN_LINK_BYTES
    assert two["tracking"]["n_samples"] == one["tracking"]["n_samples"] > 0
    assert two["control"]["missed_periods"] == 0
    for section in ("tracking", "control", "localization"):
        assert two.get(section) == one.get(section), section
    codes = json.loads((tmp_path / "two" / "exit_codes.json").read_text())["exit_codes"]
    assert all(code == 0 for code in codes.values()), codes
    assert own_namespaces() == []


# ----------------------------------------------------------------------------------------- b
def test_b_register_socket_serves_the_allowed_host_and_counts_the_refused_one(privileged, graph_domain, tmp_path,
                                                                                ros_env):
    plan = hosts.plan_network(["robot", "infra", "third"], graph_domain)
    robot, infra = str(plan.address("robot")), str(plan.address("infra"))
    params = gh.config_params_file(tmp_path / "bridge.yaml", "bridge",
                                   {"tcp_host": robot, "tcp_allow": [infra], "use_sim_time": False})
    env = dict(ros_env, ROS_DOMAIN_ID=str(graph_domain), **hosts.NETWORK_DDS_ENV)
    with hosts.EmulatedHosts(plan) as network:
        exe = gh.orchestrate.find_executable("omniguide_fpga_bridge", "bridge")
        log_path = tmp_path / "bridge.log"
        with open(log_path, "wb") as log:
            bridge = subprocess.Popen(network.command("robot", [str(exe), "--ros-args", "--params-file", str(params)]),
                                      env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            address = gh.wait_for(lambda: gh.register_socket_from_log(log_path.read_text(errors="replace")),
                                  60.0, "the bridge's register socket in its log")
            assert address[0] == robot
            with hosts.inside_namespace(plan.namespace("infra")):
                client = gh.RegisterClient(address)
            with client:
                assert client.read(0x00).value == IDENT
                assert client.write(WATCHDOG_TIMEOUT_MS, 250).value == 250
                assert client.read(WATCHDOG_TIMEOUT_MS).value == 250
            with hosts.inside_namespace(plan.namespace("third")):
                stranger = gh.RegisterClient(address)
            with stranger:
                assert stranger.send_raw(b"OG\x01\x01\x00\x00\x00\x00") == b""   # closed, unanswered
            refused = diagnostics_from(network, "infra", env)
            report(f"b register socket {address[0]}:{address[1]} on robot: infra read and wrote, third refused; "
                   f"bridge /diagnostics tcp_refused_clients {refused}")
            assert refused == "1"
        finally:
            bridge.send_signal(2)
            bridge.wait(timeout=15)
    assert bridge.returncode == 0, log_path.read_text(errors="replace")[-2000:]


def diagnostics_from(network: hosts.EmulatedHosts, host: str, env: dict[str, str]) -> str:
    """tcp_refused_clients of the bridge's /diagnostics, heard on ``host`` by a process of its own
    (Fast DDS takes a process's network interfaces once, at its first participant: this one has
    had participants in its own namespace already)."""
    done = subprocess.run(network.command(host, [sys.executable, "-m", "omniguide_cli", "topic", "echo", "/diagnostics",
                                                 "--once"]), env=env, capture_output=True, text=True, timeout=120)
    match = re.search(r"key: tcp_refused_clients\s+value: '(\d+)'", done.stdout)
    assert match, f"no tcp_refused_clients on /diagnostics (exit {done.returncode}): {done.stdout[-1500:]}{done.stderr[-500:]}"
    return match.group(1)


# ----------------------------------------------------------------------------------------- c
def test_c_without_the_privilege_hosts_are_refused_in_one_line(tmp_path, ros_env):
    before = set(hosts.namespace_names())
    began = time.monotonic()
    # root without any capability: what an unprivileged CI runner is
    done = subprocess.run(["setpriv", "--bounding-set", "-all", "--inh-caps", "-all", sys.executable, "-m",
                           "omniguide_cli", "scenario", "run", "experiment_line", "--out", str(tmp_path / "run"),
                           "--hosts", "robot,infra"], env=ros_env, capture_output=True, text=True, timeout=120)
    report(f"c without CAP_SYS_ADMIN: exit {done.returncode} after {time.monotonic() - began:.1f} s: {done.stderr.strip()}")
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "need root (CAP_SYS_ADMIN and CAP_NET_ADMIN)" in done.stderr
    assert set(hosts.namespace_names()) == before


# ----------------------------------------------------------------------------------------- d
def test_d_sigint_stops_the_graph_and_removes_the_hosts(privileged, graph_domain, tmp_path, ros_env):
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "omniguide_cli", "scenario", "run", "experiment_line", "--out", str(out),
                            "--set", "controller.feedback=odom", "--set", "duration_s=60", "--hosts", "robot,infra"],
                           env=dict(ros_env, OMNIGUIDE_DOMAIN_ID=str(graph_domain)),
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in run.stdout:
        lines.append(line)
        if "graph up" in line:
            break
    namespaces = hosts.plan_network(["robot", "infra"], graph_domain, pid=run.pid).namespaces()
    assert set(namespaces) <= set(hosts.namespace_names()), "".join(lines)
    time.sleep(2.0)
    run.send_signal(2)
    tail = run.communicate(timeout=120)[0]
    codes = json.loads((out / "exit_codes.json").read_text())["exit_codes"]
    report(f"d SIGINT: exit {run.returncode}, nodes {codes}")
    assert run.returncode == 130, "".join(lines) + tail
    assert all(code == 0 for code in codes.values()), codes
    assert not set(namespaces) & set(hosts.namespace_names())


# ----------------------------------------------------------------------------------------- e
def test_e_a_dead_runs_namespaces_are_removed_and_no_one_elses(privileged, graph_domain):
    gone = subprocess.Popen(["true"])
    gone.wait()   # its pid is free now (reused within this test: not in practice)
    stale = f"{hosts.NAMESPACE_PREFIX}{gone.pid}-{graph_domain}-robot"
    foreign = f"someone-{os.getpid()}-robot"
    hosts.ip("netns", "add", stale)
    hosts.ip("netns", "add", foreign)
    try:
        with hosts.EmulatedHosts(hosts.plan_network(["robot"], graph_domain)) as network:
            assert network.plan.namespace("robot") in hosts.namespace_names()
            assert stale not in hosts.namespace_names()
        assert foreign in hosts.namespace_names()
        assert not set(network.plan.namespaces()) & set(hosts.namespace_names())
    finally:
        for name in (stale, foreign):
            if name in hosts.namespace_names():
                hosts.ip("netns", "del", name)


# ----------------------------------------------------------------------------------------- f
LINK_PLACEMENT = ["robot:simulator,bridge,controller,recorder", "infra:zigbee_emulator,localizer,ekf"]
# After the ZigBee initialization (48.5 s of sim) the tour runs; each outage starts at a sim time.
# The third starts 12 s after the second: the second's recovery and the 2-10 s judged after it fit
# before it (at @66, 8 s after, they did not on a fast machine: recovered_window).
LINK_FAULTS = ["robot@52:1", "robot@58:5", "robot@70:30"]
LINK_RUN = ("duration_s=80",)
# A fault's down_sim_s and up_sim_s are the orchestrator's last /clock reading before it runs `ip link`;
# the loop goes on meanwhile, so the carrier changes a few periods later (2 measured, at rtf 0.48).
LINK_CLOCK_SLACK_S = 0.1
HISTORY_S = 10.0                 # the loop topics' reliable depth (omniguide_ros.qos, 1000) at 100 Hz
INFRA_TOPICS = {"/odometry/filtered", "/zigbee/rssi", "/zigbee/pose", "/localization/initial_pose"}
LEASE_S = 20.0                   # Fast DDS's default participant lease [wall s]: past it, the peer is gone
STOPPED_M_S = 0.01               # test_node_deaths': below 1 cm/s is stopped
STOP_WITHIN_S = 2.0              # sim s from the cable pulled to < 1 cm/s: 0.44 s measured (5 s outage)
# The estimate 2-10 s after the EKF is "ok" again, against the truth: 6.3, 8.9, 9.5 cm measured
# (museum_tour, 8c5f765; 406 cm after the 30 s outage before the EKF bridged gaps by the encoders).
RECOVERED_ERROR_MAX_M = 0.25
RECOVERED_FROM_S = (2.0, 10.0)   # after "ok"; cut short by the next outage (recovered_window)
# sim s from the link back to the EKF's "ok": 0.56, 0.58, 2.08 s measured. After the 30 s outage it
# is DDS's rediscovery (wall seconds) at whatever rate lockstep runs meanwhile: room for a fast one.
EKF_OK_WITHIN_S = 20.0


def test_f_a_pulled_cable_stops_the_robot_and_the_ekf_recovers(privileged, graph_domain, tmp_path):
    out = tmp_path / "run"
    metrics = gh.run_graph("museum_tour", out, list(LINK_RUN), timeout_s=RUN_TIMEOUT_S, hosts=LINK_PLACEMENT,
                           link_faults=LINK_FAULTS)
    faults = metrics["hosts"]["link_faults"]
    codes = json.loads((out / "exit_codes.json").read_text())["exit_codes"]
    bag = read_link_bag(out / "bag")
    gaps = metrics["bag"]["stamp_gaps"]
    report(f"f link faults {faults}; stamp gaps {gaps}; missed periods {metrics['control']['missed_periods']}; "
           f"warnings {metrics['warnings']}")
    assert all(code == 0 for code in codes.values()), codes
    assert [(f["down_s"], "ended_by_run" in f) for f in faults] == [(1.0, False), (5.0, False), (30.0, False)]
    end_s = max(bag["truth"])
    assert faults[-1]["up_sim_s"] + 10.0 <= end_s, f"the run ended {end_s:.1f} s, too soon after the last outage"
    # The loop on the robot ran on through every outage: every period's odometry and truth, recorded there.
    assert "/odom" not in gaps and "/sim/ground_truth" not in gaps and "/wheel_states" not in gaps, gaps
    # The recorder (on the robot) lost nothing of the robot's topics (counted by DDS sequence numbers).
    # Of infra's, only what its writers sent around the outage past the lease before discovery had
    # matched them to the recorder again: no more than the topic's rate fills the bag's gap beyond
    # the outage (measured: 47 estimates and 20 readings lost where the gaps had room for 86 and 25;
    # under two busy loops 92 estimates, 2 readings and 1 ZigBee fix).
    lost = metrics["bag"]["lost_by_topic"]
    assert set(lost) <= INFRA_TOPICS, lost
    long_fault = faults[-1]
    for topic, count in lost.items():
        assert count <= losses_the_gap_allows(bag["stamps"][topic], long_fault, faults[0]["at_sim_s"]), \
            (topic, count, long_fault)
    assert metrics["control"]["missed_periods"] <= len(faults)        # 1 measured
    log = {name: (out / "logs" / f"{name}.log").read_text(errors="replace") for name in ("controller", "bridge")}
    assert log["controller"].count("silent for more than") >= len(faults), log["controller"][-2000:]
    assert log["bridge"].count("brakes applied") >= len(faults), log["bridge"][-2000:]
    fused_gap = gaps.get("/odometry/filtered", {"spans_s": []})["spans_s"]
    for fault, after in zip(faults, [*faults[1:], None]):
        down, up = fault["down_sim_s"], fault["up_sim_s"]
        within = [t for t in bag["truth"] if down <= t <= up]
        ok = ekf_ok_after(bag, up)
        t0, t1 = recovered_window(ok, after["down_sim_s"] if after else math.inf)
        recovered_error = max_error(bag, t0, t1)
        report(f"f {fault['down_s']:g} s outage: sim {down:.2f}-{up:.2f} s, {len(within)} periods; "
               f"EKF ok {ok - up:.2f} s after; fused error {t0 - ok:.2f}-{t1 - ok:.2f} s after that "
               f"{recovered_error * 100:.1f} cm")
        if up - down > STOP_WITHIN_S:      # the loop ran long enough in it to see the robot stop
            assert all(bag["speed"][t] < STOPPED_M_S for t in within if t >= down + STOP_WITHIN_S)
        assert ok - up <= EKF_OK_WITHIN_S
        assert recovered_error < RECOVERED_ERROR_MAX_M
        missing = [t for t in within if t not in bag["fused"]]
        if fault["down_s"] < LEASE_S and up - down < HISTORY_S:
            # Reliable and deep enough: DDS sent the EKF every wheel state once the link was back.
            assert missing == [], (fault, missing[:5])
        elif fault["down_s"] > LEASE_S:
            # Past the lease: the EKF never had those periods, and the robot's bag says so.
            assert len(missing) >= 0.9 * len(within)
            assert any(a <= down + LINK_CLOCK_SLACK_S and b >= up - LINK_CLOCK_SLACK_S for a, b in fused_gap), \
                (fault, fused_gap)
    assert any("/odometry/filtered lacks" in w for w in metrics["warnings"]), metrics["warnings"]
    assert bag["non_finite"] == 0


def read_link_bag(bag_dir: Path) -> dict:
    """From the robot's bag: truth pose and speed, fused pose, the EKF's status changes, and the
    count of non-finite floats in everything the loop and the EKF published."""
    import math

    import numpy as np

    from omniguide_cli.bag import read_messages
    topics = read_messages(bag_dir, ["/sim/ground_truth", "/odometry/filtered", "/odom", "/wheel_cmd",
                                     "/sim/motor_voltage", "/wheel_states", "/diagnostics", *INFRA_TOPICS])
    truth, speed, fused, statuses, non_finite = {}, {}, {}, [], 0
    stamps = {topic: sorted(gh.stamp_s(msg) for _, msg in topics[topic]) for topic in INFRA_TOPICS}
    for topic in ("/sim/ground_truth", "/odometry/filtered", "/odom"):
        for _, msg in topics[topic]:
            t = round(gh.stamp_s(msg), 3)
            p, v = msg.pose.pose.position, msg.twist.twist.linear
            values = [p.x, p.y, *msg.pose.covariance, v.x, v.y, *msg.twist.covariance]
            non_finite += sum(not math.isfinite(x) for x in values)
            if topic == "/sim/ground_truth":
                truth[t], speed[t] = np.array([p.x, p.y]), math.hypot(v.x, v.y)
            elif topic == "/odometry/filtered":
                fused[t] = np.array([p.x, p.y])
    for topic in ("/wheel_cmd", "/sim/motor_voltage", "/wheel_states"):
        for _, msg in topics[topic]:
            non_finite += sum(not math.isfinite(x) for x in (*msg.position, *msg.velocity, *msg.effort))
    for _, msg in topics["/diagnostics"]:
        for status in msg.status:
            if status.name == "omniguide_localization: ekf":
                statuses.append((gh.stamp_s(msg), status.message))
    return {"truth": truth, "speed": speed, "fused": fused, "ekf": statuses, "non_finite": non_finite, "stamps": stamps}


RATE_WINDOW_S = 3.0              # the tour before the first outage (it starts at 48.5 s), for a topic's rate


def losses_the_gap_allows(stamps: list[float], fault: dict, first_outage_s: float) -> int:
    """How many messages of one topic the bag's gap around ``fault`` has room for beyond the outage
    itself: the topic's rate (over RATE_WINDOW_S before ``first_outage_s``) times the stretch the gap
    reaches before the cable was pulled and after it was back, plus the clock slack."""
    import math
    rate = sum(1 for t in stamps if first_outage_s - RATE_WINDOW_S <= t < first_outage_s) / RATE_WINDOW_S
    down, up = fault["down_sim_s"], fault["up_sim_s"]
    before = max((t for t in stamps if t <= down + LINK_CLOCK_SLACK_S), default=down)
    after = min((t for t in stamps if t >= up - LINK_CLOCK_SLACK_S), default=up)
    beyond_s = max(0.0, down - before) + max(0.0, after - up)
    return math.ceil(rate * (beyond_s + LINK_CLOCK_SLACK_S)) + 1


def recovered_window(ok: float, next_down: float) -> tuple[float, float]:
    """Sim times to judge the estimate in after the EKF's "ok": RECOVERED_FROM_S after it, cut
    where the next outage cuts the robot's recorder off the EKF (its last second at least). The
    outages last wall seconds, so their sim spans and the EKF's recovery follow the machine's
    speed: on a fast one (lockstep at 1.5x real time) "ok" came 2.7 s after the 5 s outage, and
    2-10 s after it lay inside the 30 s outage that began 4 s later."""
    end = min(ok + RECOVERED_FROM_S[1], next_down - LINK_CLOCK_SLACK_S)
    assert end - ok >= 1.0, f"the EKF was ok at {ok:.2f} s, too late to judge before the next outage at {next_down:.2f} s"
    return max(ok, min(ok + RECOVERED_FROM_S[0], end - 1.0)), end


def max_error(bag: dict, t0: float, t1: float) -> float:
    import numpy as np
    errors = [float(np.hypot(*(bag["fused"][t] - bag["truth"][t]))) for t in bag["truth"]
              if t0 <= t <= t1 and t in bag["fused"]]
    assert errors, f"no fused estimate between {t0:.2f} and {t1:.2f} s"
    return max(errors)


def ekf_ok_after(bag: dict, t: float) -> float:
    """The stamp of the EKF's first "ok" at or after ``t``."""
    later = [(stamp, message) for stamp, message in bag["ekf"] if stamp >= t]
    ok = [stamp for stamp, message in later if message == "ok"]
    assert ok, f"the EKF is not ok after {t:.2f} s: {later[:5]}"
    return ok[0]
