"""The bag of a full-graph run: complete, consistent with each publisher's rate and counters, readable.

One short lockstep run of ``experiment_via_points`` on dead reckoning (every node of the graph as a separate
process, started by the orchestrator on this module's isolated DDS domain) records its bag with
the orchestrator's BagRecorder. The run uses the shipped config/ except for two wall-clock limits,
the simulator's lockstep timeout and the bridge's watchdog, raised to 30 s so that a busy machine
cannot change what is recorded (see config_with_load_proof_timeouts). The tests check, from the bag alone plus what the nodes say
on /diagnostics:

* every topic of the README's table that this graph publishes is in the bag, with its type;
* per-topic counts match each publisher's rate: every control-rate topic holds each period
  k * 10 ms, k = 0..duration * 100, exactly once plus resends (a simulator resend repeats a
  period's stamp, and the bridge and controller answer it again: duplicates are allowed, gaps
  are not); /diagnostics about 1 Hz (wall clock) from every node the run does not disable;
* header stamps never decrease along a topic (equal stamps are resends);
* zero loss: the bag's counts agree with the counters the simulator and the bridge publish on
  /diagnostics, snapshot by snapshot, and every node's answers match its inputs one for one;
* the bag opens in rosbags' AnyReader with no type registration and every message deserializes;
* ``omniguide report BAG --out X`` writes the live run's metrics.json byte for byte.

Measured numbers are printed with the prefix "[graph-bag]" (pytest -s).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SCENARIO = "experiment_via_points"
DURATION_S = 15.0
# Dead reckoning from the known start: the loop's topics alone (the fused default adds localization
# and its 48 s initialization, checked by the fused_graph benchmark and test_timing_faults).
OVERRIDES = [f"duration_s={DURATION_S:g}", "controller.feedback=odom"]
PERIOD_NS = 10_000_000                  # the 100 Hz control period
PERIODS = int(round(DURATION_S * 1e9 / PERIOD_NS))   # the simulator's final 'periods' counter
RUN_TIMEOUT_S = 900.0          # a hang detector, not a speed test: a busy 2-core machine runs at a fraction of real time
REPORT_TIMEOUT_S = 300.0   # the report of a 15 s bag: seconds; 90 s ran out beside two suites and two busy loops
README = Path(__file__).resolve().parents[1] / "README.md"
# The topics of README's table the loop publishes in every run (localization idles with odom feedback).
EXPECTED_TYPES = {
    "/clock": "rosgraph_msgs/msg/Clock",
    "/sim/wheel_states": "sensor_msgs/msg/JointState",
    "/sim/ground_truth": "nav_msgs/msg/Odometry",
    "/sim/motor_voltage": "sensor_msgs/msg/JointState",
    "/wheel_states": "sensor_msgs/msg/JointState",
    "/odom": "nav_msgs/msg/Odometry",
    "/wheel_cmd": "sensor_msgs/msg/JointState",
    "/controller/state": "sensor_msgs/msg/JointState",
    "/controller/reference": "nav_msgs/msg/Odometry",
    "/controller/path": "nav_msgs/msg/Path",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
CONTROL_RATE_TOPICS = ["/clock", "/sim/wheel_states", "/sim/ground_truth", "/sim/motor_voltage", "/wheel_states",
                       "/odom", "/wheel_cmd", "/controller/state", "/controller/reference"]
# DiagnosticStatus.name prefix of each node: "<package>: ..." (the localization nodes add their name).
DIAGNOSTIC_PREFIX = {"simulator": "omniguide_sim:", "bridge": "omniguide_fpga_bridge:", "controller": "omniguide_control:",
                     "zigbee_emulator": "omniguide_localization: zigbee", "localizer": "omniguide_localization: localizer",
                     "ekf": "omniguide_localization: ekf"}
DIAGNOSTIC_PERIOD_S = 1.0
DIAGNOSTIC_DELIVERY_JITTER_S = 0.5   # room for the recorder's receive delay to vary, at each end (0.3 s off in all, measured)


def report(line: str) -> None:
    print(f"[graph-bag] {line}", flush=True)


@contextmanager
def wall_clock_bound(seconds: float, what: str):
    """AssertionError in the main thread after ``seconds``; run_graph_scenario stops its nodes in a finally."""
    def expired(signum, frame):
        raise AssertionError(f"{what} still running after {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def graph_nodes() -> list[str]:
    """The nodes the orchestrator starts for a run."""
    from omniguide_cli import orchestrate
    return list(orchestrate.NODE_EXECUTABLES)


def active_graph_nodes() -> list[str]:
    """The nodes this run's parameters do not disable (``enabled: false``: localization without fused feedback)."""
    from omniguide_cli import run_params
    from omniguide_core.scenario.files import load_scenario
    scenario = load_scenario(SCENARIO, OVERRIDES)
    params = run_params.build_run_params(scenario, Path("scenario.yaml"), "lockstep")
    return [n for n in graph_nodes() if params.get(n, {}).get("enabled", True) is not False]


def readme_topic_types() -> dict[str, str]:
    """topic -> pkg/msg/Type from README's topic table (rows "| `/topic` | pkg/Type ... |")."""
    types = {}
    for match in re.finditer(r"^\| `(/[^`]+)` \| ([a-z_]+)/([A-Za-z0-9]+)", README.read_text(), re.MULTILINE):
        types[match.group(1)] = f"{match.group(2)}/msg/{match.group(3)}"
    return types


def stamp_ns(msg) -> int:
    stamp = msg.clock if hasattr(msg, "clock") else msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def period_of(stamp: int) -> int:
    """The control period index of a stamp; AssertionError when it is off the 10 ms grid."""
    k = int(round(stamp / PERIOD_NS))
    assert abs(stamp - k * PERIOD_NS) < PERIOD_NS // 100, f"stamp {stamp} ns is off the {PERIOD_NS} ns grid"
    return k


# How long the simulator waits for a period's answer, and the bridge for a command, in this module's
# run: far beyond any delay a busy machine causes (the shipped 2 s and 100 ms are wall-clock limits).
LOAD_PROOF_TIMEOUT_S = 30.0


def config_with_load_proof_timeouts(target: Path) -> Path:
    """A copy of config/ whose lockstep timeout and bridge watchdog are LOAD_PROOF_TIMEOUT_S.

    Both are wall-clock limits. With the shipped ones a controller answer delayed by a busy machine
    trips the watchdog (or the simulator steps on 0 V): the bridge answers the period with 0 V and
    the late command arrives with an older stamp. The counts and stamps this module checks would
    then depend on the machine's load; what those limits do is tested where they are the subject
    (test_graph_faults, test/faults).
    """
    import yaml

    from omniguide_cli.paths import config_dir
    shutil.copytree(config_dir(), target)
    for name, node, key, value in (("simulator", "simulator", "lockstep_timeout_s", LOAD_PROOF_TIMEOUT_S),
                                   ("bridge", "bridge", "watchdog_timeout_ms", int(1000 * LOAD_PROOF_TIMEOUT_S))):
        path = target / f"{name}.yaml"
        document = yaml.safe_load(path.read_text())
        document[node]["ros__parameters"][key] = value
        path.write_text(yaml.safe_dump(document, sort_keys=False))
    return target


@pytest.fixture(scope="module")
def run(ros_domain, tmp_path_factory):
    """(out dir, metrics, {topic: [(log time, msg)]}) of one graph run with its bag."""
    from omniguide_cli import orchestrate
    from omniguide_cli.bag import read_messages
    out = tmp_path_factory.mktemp("graph_bag")
    config = config_with_load_proof_timeouts(tmp_path_factory.mktemp("config") / "config")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("OMNIGUIDE_DOMAIN_ID", str(ros_domain))
        patch.setenv("OMNIGUIDE_CONFIG_DIR", str(config))
        patch.setenv("MPLBACKEND", "Agg")
        with wall_clock_bound(RUN_TIMEOUT_S, f"graph run of {SCENARIO}"):
            metrics, _ = orchestrate.run_graph_scenario(SCENARIO, out, OVERRIDES, record_bag=True)
    codes = json.loads((out / "exit_codes.json").read_text())["exit_codes"]
    # The run's processes: the active nodes and the recorder (its own process, as ros2 bag record).
    assert codes == {n: 0 for n in [*active_graph_nodes(), orchestrate.RECORDER]}, \
        f"exit codes {codes}; logs in {out / 'logs'}"
    messages = read_messages(out / "bag", None)
    report(f"run: {metrics['run']['sim_duration_s']} s simulated in {metrics['run']['wall_s']:.1f} s wall; bag "
           + ", ".join(f"{t} {len(m)}" for t, m in sorted(messages.items())))
    return out, metrics, messages


def stamps(messages, topic: str) -> list[int]:
    return [stamp_ns(m) for _, m in messages[topic]]


def diagnostics_of(messages, node: str) -> list[tuple[int, dict[str, str]]]:
    """[(log time, {key: value})] of the node's DiagnosticStatus entries, in recorded order."""
    prefix = DIAGNOSTIC_PREFIX[node]
    return [(log_time, {kv.key: kv.value for kv in status.values})
            for log_time, msg in messages.get("/diagnostics", []) for status in msg.status
            if status.name.startswith(prefix)]


def resends(messages) -> int:
    """The simulator's final resend counter (its last /diagnostics is sent after the last period)."""
    final = diagnostics_of(messages, "simulator")[-1][1]
    assert int(final["periods"]) == PERIODS, f"the simulator's last diagnostics is not its final one: {final}"
    return int(final["resends"])


# ------------------------------------------------------------------------------------------
# Topics, rates, stamps
# ------------------------------------------------------------------------------------------

def test_every_expected_topic_is_recorded_with_its_type(run):
    out, _, messages = run
    from omniguide_cli.bag import bag_info
    recorded = {t.name: t.type for t in bag_info(out / "bag").topics}
    readme = readme_topic_types()
    report(f"recorded topics {sorted(recorded)}")
    assert {t: readme.get(t) for t in EXPECTED_TYPES} == EXPECTED_TYPES, "README's topic table changed: update EXPECTED_TYPES"
    missing = sorted(set(EXPECTED_TYPES) - set(recorded))
    assert not missing, f"topics not in the bag: {missing}; recorded: {sorted(recorded)}"
    # Every recorded topic the README lists (the expected ones and any other) has the README's type.
    wrong = {t: (recorded[t], readme[t]) for t in recorded if t in readme and recorded[t] != readme[t]}
    assert not wrong, f"recorded type != README type: {wrong}"
    empty = [t for t in EXPECTED_TYPES if not messages.get(t)]
    assert not empty, f"topics in the bag with no message: {empty}"


def test_the_run_was_a_clean_lockstep_run(run):
    """No missed period, no watchdog trip: otherwise stamps repeat and reorder and the checks below would not hold."""
    _, metrics, messages = run
    sim = diagnostics_of(messages, "simulator")[-1][1]
    trips = max(int(v["watchdog_trips"]) for _, v in diagnostics_of(messages, "bridge"))
    report(f"simulator final counters {sim}; bridge watchdog trips {trips}; controller missed periods "
           f"{metrics['control']['missed_periods']}")
    assert metrics["run"]["mode"] == "lockstep"
    assert int(sim["missed_periods"]) == 0, "the simulator applied 0 V for want of an answer (the loop was too slow)"
    assert trips == 0, "the bridge's watchdog tripped: a command took longer than its timeout (machine overloaded?)"
    assert metrics["control"]["missed_periods"] == 0


def test_control_rate_topics_hold_every_period_once_plus_resends(run):
    _, metrics, messages = run
    assert metrics["run"]["sim_duration_s"] == pytest.approx(DURATION_S)
    n_resends = resends(messages)
    rows = []
    for topic in CONTROL_RATE_TOPICS:
        periods = [period_of(s) for s in stamps(messages, topic)]
        distinct = sorted(set(periods))
        duplicates = len(periods) - len(distinct)
        rows.append(f"{topic} {len(periods)} ({duplicates} repeated)")
        assert distinct == list(range(PERIODS + 1)), (
            f"{topic}: periods {distinct[:3]}..{distinct[-3:]}, {len(distinct)} distinct, "
            f"want 0..{PERIODS} each once; missing {sorted(set(range(PERIODS + 1)) - set(distinct))[:10]}")
        # Repeats: one per simulator resend down the chain, plus the controller's 0 V answer when
        # feedback stops after the last period (and the bridge's forwarding of it).
        assert duplicates <= n_resends + 1, f"{topic}: {duplicates} repeated stamps for {n_resends} resends"
    report(f"counts (duration {DURATION_S:g} s x 100 Hz + 1 = {PERIODS + 1}; {n_resends} resends): " + ", ".join(rows))
    assert len(messages["/controller/path"]) == 1     # once, for the scenario's trajectory


@pytest.mark.parametrize("node", active_graph_nodes())
def test_every_active_node_publishes_diagnostics_at_1hz(run, node):
    _, metrics, messages = run
    entries = diagnostics_of(messages, node)
    names = sorted({s.name for _, m in messages.get("/diagnostics", []) for s in m.status})
    assert entries, f"no /diagnostics status from the {node} ('{DIAGNOSTIC_PREFIX[node]}...'); seen: {names}"
    log_times = np.array([t for t, _ in entries], dtype=float) / 1e9   # the recorder logs wall time
    intervals = np.diff(log_times)
    report(f"/diagnostics from the {node}: {len(entries)} over {log_times[-1] - log_times[0]:.1f} s, "
           f"interval median {np.median(intervals):.3f} s, max {intervals.max():.3f} s "
           f"(run {metrics['run']['wall_s']:.1f} s wall)")
    assert len(entries) >= 0.8 * metrics["run"]["wall_s"] / DIAGNOSTIC_PERIOD_S
    # The node's wall timer sets the rate; the recorder's receive times add its delivery delay at
    # both ends of the span, so the count of intervals matches the span within that, not per interval.
    span_s = log_times[-1] - log_times[0]
    assert abs((len(entries) - 1) * DIAGNOSTIC_PERIOD_S - span_s) <= 2 * DIAGNOSTIC_DELIVERY_JITTER_S, (
        len(entries), span_s)


def test_header_stamps_never_decrease_along_a_topic(run):
    _, _, messages = run
    repeated = {}
    for topic in CONTROL_RATE_TOPICS + ["/controller/path"]:
        s = np.array(stamps(messages, topic))
        assert np.all(np.diff(s) >= 0), f"{topic}: header stamp decreases at message {int(np.argmin(np.diff(s))) + 1}"
        repeated[topic] = int(np.sum(np.diff(s) == 0))
    for node in active_graph_nodes():   # /diagnostics: per node (several nodes share the topic)
        per_node = [stamp_ns(m) for _, m in messages["/diagnostics"]
                    if any(st.name.startswith(DIAGNOSTIC_PREFIX[node]) for st in m.status)]
        assert np.all(np.diff(per_node) >= 0), f"/diagnostics of the {node}: header stamp decreases"
    report("equal consecutive stamps (resends, the final 0 V answer): " +
           ", ".join(f"{t} {n}" for t, n in repeated.items()))


# ------------------------------------------------------------------------------------------
# Zero loss
# ------------------------------------------------------------------------------------------

def count_up_to(messages, topic: str, last_period: int) -> int:
    """Messages of ``topic`` stamped at periods <= last_period (resends included)."""
    return sum(1 for s in stamps(messages, topic) if period_of(s) <= last_period)


def test_bag_counts_equal_the_simulators_counters(run):
    """At each /diagnostics snapshot the simulator has published periods 0..P once each plus R resends."""
    _, _, messages = run
    snapshots = [(int(v["periods"]), int(v["resends"])) for _, v in diagnostics_of(messages, "simulator")]
    running = [(p, r) for p, r in snapshots if p > 0]   # periods = 0: before the start gate, nothing sent yet
    assert len(running) >= 3 and running[-1][0] == PERIODS, f"simulator snapshots {snapshots}"
    for p, r in running:
        for topic in ("/clock", "/sim/wheel_states", "/sim/ground_truth"):
            assert count_up_to(messages, topic, p) == p + 1 + r, (
                f"{topic}: the simulator had sent {p + 1 + r} messages up to period {p}, the bag holds "
                f"{count_up_to(messages, topic, p)}")
    report(f"simulator snapshots (periods, resends) {running}: bag counts equal at each")


def test_bag_counts_equal_the_bridges_counters(run):
    """At each snapshot the bridge has decoded periods 0..P-1 and received C commands, all in the bag."""
    _, _, messages = run
    snapshots = [(int(v["periods"]), int(v["commands"]), int(v["watchdog_trips"]))
                 for _, v in diagnostics_of(messages, "bridge")]
    running = [s for s in snapshots if s[0] > 0]
    assert len(running) >= 3, f"bridge snapshots {snapshots}"
    for p, c, trips in running:
        assert trips == 0, f"the bridge's watchdog tripped ({trips}) in a lockstep run"
        last = p - 1   # the period the bridge is working on
        for topic in ("/wheel_states", "/odom"):
            distinct = {period_of(s) for s in stamps(messages, topic) if period_of(s) <= last}
            assert distinct == set(range(p)), f"{topic}: the bridge had sent periods 0..{last}, bag misses some"
        # Its command for period `last` may still be on the way; every earlier one has arrived.
        done, with_last = count_up_to(messages, "/wheel_cmd", last - 1), count_up_to(messages, "/wheel_cmd", last)
        assert done <= c <= with_last, f"bridge received {c} commands by period {last}; bag holds {done}..{with_last}"
    report(f"bridge snapshots (periods, commands, trips) {running}: bag counts consistent at each")


def test_every_node_answers_each_input_once(run):
    """Zero loss along the chain: each message a node receives is answered by exactly one message."""
    _, _, messages = run
    n = {t: len(messages[t]) for t in CONTROL_RATE_TOPICS}
    report(f"chain counts {n}")
    # bridge: one /wheel_states and one /odom per /sim/wheel_states it got (a resend is answered
    # again). The simulator resends a period the chain left unanswered: a first period sent before
    # the bridge's subscription had matched (seen on a loaded machine) reached the bag but not the
    # bridge, so the bridge may be short by at most the simulator's resends.
    n_resends = resends(messages)
    assert n["/sim/wheel_states"] == n["/clock"] == n["/sim/ground_truth"]
    assert n["/wheel_states"] == n["/odom"]
    assert n["/sim/wheel_states"] - n_resends <= n["/wheel_states"] <= n["/sim/wheel_states"], \
        f"{n['/wheel_states']} bridge answers for {n['/sim/wheel_states']} periods sent ({n_resends} resends)"
    # controller: one /wheel_cmd per /odom, plus at most its 0 V answer once feedback stopped
    extra = n["/wheel_cmd"] - n["/odom"]
    assert extra in (0, 1), f"{n['/wheel_cmd']} commands for {n['/odom']} feedback messages"
    if extra:
        last_stamp, last = stamp_ns(messages["/wheel_cmd"][-1][1]), messages["/wheel_cmd"][-1][1]
        assert period_of(last_stamp) == PERIODS and not np.any(np.asarray(last.effort)), \
            "the extra command is not the 0 V answer to silent feedback after the last period"
    assert n["/controller/state"] == n["/controller/reference"] == PERIODS + 1   # one per new period
    # bridge: one /sim/motor_voltage per /wheel_cmd (no watchdog trips: checked above)
    assert n["/sim/motor_voltage"] == n["/wheel_cmd"]


# ------------------------------------------------------------------------------------------
# Readability and the report
# ------------------------------------------------------------------------------------------

def test_bag_opens_in_anyreader_without_registration_and_every_message_deserializes(run):
    from rosbags.highlevel import AnyReader

    from omniguide_cli.bag import bag_info
    out, _, _ = run
    info = bag_info(out / "bag")
    counts: dict[str, int] = {}
    with AnyReader([out / "bag"]) as reader:   # no typestore given: the embedded definitions are used
        assert all(c.msgdef.data for c in reader.connections), "a connection without its message definition"
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
    report(f"AnyReader: {sum(counts.values())} messages on {len(counts)} topics deserialized; {info.size_bytes} bytes")
    assert counts == {t.name: t.count for t in info.topics if t.count}
    assert sum(counts.values()) == info.message_count


def test_report_from_the_bag_reproduces_the_live_metrics_byte_for_byte(run, tmp_path):
    """``./omniguide report DIR/bag --out X``: the launcher execs ``python -m omniguide_cli`` with this env."""
    out, _, _ = run
    env = dict(os.environ, MPLBACKEND="Agg")
    src = str(Path(__file__).resolve().parents[1] / "src")
    env["PYTHONPATH"] = os.pathsep.join([src, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    result = subprocess.run([sys.executable, "-m", "omniguide_cli", "report", str(out / "bag"), "--out", str(tmp_path)],
                            env=env, capture_output=True, text=True, timeout=REPORT_TIMEOUT_S)
    assert result.returncode == 0, f"report failed ({result.returncode}): {result.stderr[-2000:]}"
    live, again = (out / "metrics.json").read_bytes(), (tmp_path / "metrics.json").read_bytes()
    report(f"report: metrics.json {len(live)} bytes live, {len(again)} from the bag, identical: {live == again}")
    assert again == live
