"""The orchestrator under signals and node deaths.

* a: ``omniguide scenario run experiment_line --set controller.feedback=odom`` as users start it (a
  subprocess; dead reckoning, so the robot moves from period 0 without a pose initialization), sent
  SIGINT or SIGTERM a few simulated seconds into the run: it exits with the interrupted code, every node
  exits 0 without a traceback within STOP_GRACE_S, and the bag is finalized (no recovery
  needed) and holds the control loop gap-free from period 0 to the signal, and not much after.
  The sim time at the signal is the last /clock a probe node of the test had received.
* b: orchestrate.Graph on real node executables (the bridge, the localizer), SIGKILLed: a death
  is reported with its exit code and last log lines; the restart policy stops the graph or
  starts the node again (never after a configuration error, at most MAX_RESTARTS times), and a
  restarted localizer skips its start-up pose initialization. The policy is a CLI flag.

Measured numbers are printed (pytest -s) with the prefix "[shutdown]".
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import graph_helpers as gh  # noqa: E402

from omniguide_cli import orchestrate  # noqa: E402

pytestmark = [pytest.mark.ros]

SCENARIO = "experiment_line"
ODOM = ["--set", "controller.feedback=odom"]   # the thesis's dead reckoning: the robot moves from the start
GRAPH_UP_TIMEOUT_S = 180.0   # seven node processes starting: over 60 s seen with two suites and two busy loops beside
SIGNAL_AT_SIM_S = 3.0          # the run is well under way (the robot accelerates onto the line)
SIM_REACHES_TIMEOUT_S = 30.0
EXIT_WITHIN_S = 15.0           # the orchestrator's whole shutdown, its worst case escalations aside
EXIT_INTERRUPTED = 130         # __main__.py: an interrupted run (Ctrl-C, or SIGTERM alike)
PERIOD_NS = 10_000_000         # experiment_line closes its loop at 100 Hz
CONTROL_RATE_TOPICS = ["/clock", "/sim/wheel_states", "/wheel_states", "/odom", "/wheel_cmd"]
# Simulated time the loop may run on after the signal: the orchestrator SIGINTs the simulator at
# once, which stops after the callback it is in (measured: 0.00-0.02 s; before the nodes' own
# signal handling, 0.51 s once).
OVERRUN_BOUND_S = 0.5
NODE_READY_TIMEOUT_S = 30.0
ALIVE_AFTER_RESTART_S = 2.0


def report(line: str) -> None:
    print(f"[shutdown] {line}", flush=True)


# ------------------------------------------------------------------------------------------
# a: signals to a whole run
# ------------------------------------------------------------------------------------------

class SimClock:
    """The latest /clock a probe has received: the run's simulated time as seen from outside."""

    def __init__(self, probe: gh.Probe) -> None:
        from rosgraph_msgs.msg import Clock
        self.latest_ns = -1
        self.lock = threading.Lock()
        probe.on("/clock", Clock, self.on_clock)

    def on_clock(self, msg) -> None:
        with self.lock:
            self.latest_ns = max(self.latest_ns, msg.clock.sec * 10**9 + msg.clock.nanosec)

    def now_s(self) -> float:
        with self.lock:
            return self.latest_ns * 1e-9


def child_pids(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (the node processes of an orchestrator)."""
    children = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            children.append(int(stat.parent.name))
    return children


class Orchestrator:
    """``python -m omniguide_cli scenario run SCENARIO --set controller.feedback=odom --out OUT``, its
    stdout and stderr in files."""

    def __init__(self, env: dict[str, str], out: Path) -> None:
        self.out = out
        self.stdout_path = out.parent / f"{out.name}.stdout"
        self.stderr_path = out.parent / f"{out.name}.stderr"
        with open(self.stdout_path, "wb") as stdout, open(self.stderr_path, "wb") as stderr:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "omniguide_cli", "scenario", "run", SCENARIO, *ODOM, "--out", str(out)],
                env=env, stdout=stdout, stderr=stderr)

    def __enter__(self) -> "Orchestrator":
        return self

    def __exit__(self, *exc) -> None:
        """A failed test must not leave a graph behind (its nodes run in sessions of their own)."""
        if self.process.poll() is not None:
            return
        nodes = child_pids(self.process.pid)
        self.process.send_signal(signal.SIGINT)
        try:
            self.process.wait(timeout=EXIT_WITHIN_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=5)
            for pid in nodes:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def wait_for_output(self, text: str, timeout_s: float) -> None:
        def seen() -> bool:
            assert self.process.poll() is None, \
                f"orchestrator exited ({self.process.returncode}) before '{text}':\n{self.stderr()[-3000:]}"
            return text in self.stdout()
        gh.wait_for(seen, timeout_s, f"'{text}' from the orchestrator", period_s=0.1)


def period_indices(messages: list, topic: str) -> list[int]:
    """Distinct control periods (stamp / 10 ms) of a topic's messages, ascending."""
    stamps = [(msg.clock if topic == "/clock" else msg.header.stamp) for _, msg in messages]
    return sorted({round((s.sec * 10**9 + s.nanosec) / PERIOD_NS) for s in stamps})


def holes(periods: list[int]) -> list[tuple[int, int]]:
    return [(a, b) for a, b in zip(periods, periods[1:]) if b != a + 1]


def run_nodes(out: Path) -> list[str]:
    """The processes of a recorded run: the nodes the run's params.yaml does not disable
    (localization idles on odom feedback), and the recorder."""
    params = yaml.safe_load((out / "params.yaml").read_text())
    return [name for name in orchestrate.NODE_EXECUTABLES
            if params[name]["ros__parameters"].get("enabled", True) is not False] + [orchestrate.RECORDER]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_every_node_cleanly_and_the_bag_ends_at_the_signal(sig, private_domain_env, tmp_path):
    from omniguide_cli.bag import bag_info, read_messages
    out = tmp_path / "run"
    with gh.quiet_domain(int(private_domain_env["ROS_DOMAIN_ID"])) as domain, \
            gh.Probe(domain, name="shutdown_test_clock") as probe:
        env = dict(private_domain_env, ROS_DOMAIN_ID=str(domain), OMNIGUIDE_DOMAIN_ID=str(domain),
                   MPLBACKEND="Agg")
        clock = SimClock(probe)
        with Orchestrator(env, out) as run:
            run.wait_for_output("graph up after", GRAPH_UP_TIMEOUT_S)
            up_at = time.monotonic()
            gh.wait_for(lambda: clock.now_s() >= SIGNAL_AT_SIM_S, SIM_REACHES_TIMEOUT_S,
                        f"sim time {SIGNAL_AT_SIM_S} s")
            at_signal_s = clock.now_s()
            signalled = time.monotonic()
            run.process.send_signal(sig)
            try:
                code = run.process.wait(timeout=EXIT_WITHIN_S)
            except subprocess.TimeoutExpired:
                raise AssertionError(f"orchestrator still running {EXIT_WITHIN_S} s after {sig.name}") from None
            exit_s = time.monotonic() - signalled
    stderr = run.stderr()
    assert code == EXIT_INTERRUPTED, f"exit code {code} after {sig.name}:\n{stderr[-3000:]}"
    assert "interrupted: stopping the graph" in stderr
    assert "Traceback" not in stderr, stderr[-3000:]

    summary = json.loads((out / "exit_codes.json").read_text())
    nodes = run_nodes(out)
    assert summary["exit_codes"] == {name: 0 for name in nodes}, summary
    for name in nodes:
        log = (out / "logs" / f"{name}.log").read_text(errors="replace")
        assert "Traceback" not in log, f"{name} log:\n{log[-3000:]}"
    assert not [e for e in summary["events"] if "did not stop in time" in e], summary["events"]
    assert sorted(summary["stop_s"]) == sorted(nodes)
    assert max(summary["stop_s"].values()) < orchestrate.STOP_GRACE_S, summary["stop_s"]
    assert summary["shutdown_s"] < orchestrate.STOP_GRACE_S, summary

    bag = out / "bag"
    assert (bag / "metadata.yaml").exists(), "bag not finalized"
    assert not list(bag.glob("*.orig"))
    info = bag_info(bag, recover=False)
    assert info.recovery is None
    messages = read_messages(bag, CONTROL_RATE_TOPICS, recover=False)
    counts = {topic: len(messages[topic]) for topic in CONTROL_RATE_TOPICS}
    periods = {topic: period_indices(messages[topic], topic) for topic in CONTROL_RATE_TOPICS}
    signal_period = round(at_signal_s * 1e9 / PERIOD_NS)
    last_clock_s = periods["/clock"][-1] * PERIOD_NS * 1e-9
    sim_rate = at_signal_s / (signalled - up_at)
    report(f"{sig.name}: sim {at_signal_s:.2f} s at the signal ({sim_rate:.2f} x wall since 'graph up'), "
           f"orchestrator exit {code} after {exit_s:.2f} s; shutdown {summary['shutdown_s']:.2f} s, "
           f"node stops {summary['stop_s']}; last /clock {last_clock_s:.2f} s "
           f"(+{last_clock_s - at_signal_s:.2f} s); messages {counts}; distinct periods "
           f"{ {t: len(p) for t, p in periods.items()} }")
    for topic, seen in periods.items():
        assert seen and seen[0] == 0, f"{topic} does not start at period 0: {seen[:3]}"
        assert not holes(seen), f"{topic} misses periods: {holes(seen)[:5]}"
        assert signal_period <= seen[-1] <= signal_period + OVERRUN_BOUND_S * 1e9 / PERIOD_NS, \
            f"{topic} ends at period {seen[-1]}, the signal came at {signal_period}"
    # Each period's chain: the sim's /clock and wheel states, the bridge's decode, the controller's
    # answer to it (the last /odom may be stopped before its command).
    assert len(periods["/sim/wheel_states"]) == len(periods["/clock"])
    assert len(periods["/wheel_states"]) == len(periods["/odom"])
    assert len(periods["/odom"]) - len(periods["/wheel_cmd"]) in (0, 1), periods


# ------------------------------------------------------------------------------------------
# b: deaths and the restart policy (orchestrate.Graph)
# ------------------------------------------------------------------------------------------

def graph_of(tmp_path: Path, env: dict[str, str], names: list[str], policy: str,
             overrides: list[str] = (), edits: dict | None = None) -> orchestrate.Graph:
    """A Graph of the named nodes on the run parameters the orchestrator writes for SCENARIO."""
    params_file, _ = gh.scenario_params_file(SCENARIO, tmp_path, list(overrides), edits=edits)
    return orchestrate.Graph(tmp_path, params_file, env, restart_policy=policy,
                             nodes={name: orchestrate.NODE_EXECUTABLES[name] for name in names})


def log_of(graph: orchestrate.Graph, name: str) -> str:
    return graph.nodes[name].log_path.read_text(errors="replace")


def wait_for_log(graph: orchestrate.Graph, name: str, text: str, count: int = 1) -> None:
    gh.wait_for(lambda: log_of(graph, name).count(text) >= count, NODE_READY_TIMEOUT_S,
                f"{count} x '{text}' in {name}'s log")


def kill(graph: orchestrate.Graph, name: str) -> int:
    process = graph.nodes[name].process
    os.kill(process.pid, signal.SIGKILL)
    assert process.wait(timeout=5) == -signal.SIGKILL
    return process.pid


def cmdline(pid: int) -> list[str]:
    return [part.decode() for part in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0") if part]


def cmdline_args(graph: orchestrate.Graph, name: str) -> list[str]:
    return list(graph.nodes[name].process.args)


def test_b_stop_policy_reports_the_death_with_exit_code_and_last_log_lines(private_domain_env, tmp_path):
    graph = graph_of(tmp_path, private_domain_env, ["bridge"], "stop")
    try:
        graph.start()
        wait_for_log(graph, "bridge", "bridge ready")
        kill(graph, "bridge")
        with pytest.raises(orchestrate.GraphError) as raised:
            graph.handle_deaths()
    finally:
        graph.stop()
    message = str(raised.value)
    report(f"stop policy: {message.splitlines()[0]} ... {message.splitlines()[-1].strip()[:100]}; events {graph.events}")
    assert "node 'bridge' exited with code -9" in message
    assert "bridge ready" in message.split("last log lines:", 1)[1]
    assert graph.nodes["bridge"].restarts == 0
    assert any("bridge exited -9" in e for e in graph.events)


def test_b_restart_policy_starts_a_killed_node_again_and_the_localizer_without_initializing(
        private_domain_env, tmp_path):
    # Fused feedback: the localizer runs (with auto_initialize true in its parameters).
    graph = graph_of(tmp_path, private_domain_env, ["bridge", "localizer"], "restart",
                     overrides=["controller.feedback=fused"])
    try:
        graph.start()
        wait_for_log(graph, "bridge", "bridge ready")
        wait_for_log(graph, "localizer", "localizer ready")
        assert "auto_initialize True" in log_of(graph, "localizer")
        killed = {name: kill(graph, name) for name in ("bridge", "localizer")}
        graph.handle_deaths()
        pids = {name: graph.nodes[name].process.pid for name in killed}
        time.sleep(ALIVE_AFTER_RESTART_S)
        alive = {name: graph.nodes[name].process.poll() is None for name in killed}
        localizer_command = cmdline(pids["localizer"])   # read once the exec is long done
        wait_for_log(graph, "localizer", "localizer ready", count=2)
        ready_lines = [line for line in log_of(graph, "localizer").splitlines() if "localizer ready" in line]
    finally:
        graph.stop()
    report(f"restart policy: killed {killed}, restarted as {pids}, alive after {ALIVE_AFTER_RESTART_S:g} s "
           f"{alive}; events {graph.events}")
    assert all(pids[name] != killed[name] for name in killed)
    assert alive == {"bridge": True, "localizer": True}
    assert {name: node.restarts for name, node in graph.nodes.items()} == {"bridge": 1, "localizer": 1}
    assert any("restarting bridge (#1)" in e for e in graph.events), graph.events
    assert any("restarting localizer (#1) with -p auto_initialize:=false" in e for e in graph.events), graph.events
    # The override is on the restarted process's command line, and the node took it.
    assert localizer_command[-2:] == ["-p", "auto_initialize:=false"], localizer_command
    assert "-p" not in cmdline_args(graph, "bridge")
    assert "auto_initialize True" in ready_lines[0] and "auto_initialize False" in ready_lines[1], ready_lines


def test_b_restart_policy_does_not_restart_a_node_refusing_its_configuration(private_domain_env, tmp_path):
    graph = graph_of(tmp_path, private_domain_env, ["bridge"], "restart", edits={"bridge": {"rate_hzz": 1.0}})
    try:
        graph.start()
        process = graph.nodes["bridge"].process
        code = process.wait(timeout=NODE_READY_TIMEOUT_S)
        with pytest.raises(orchestrate.GraphError) as raised:
            graph.handle_deaths()
    finally:
        graph.stop()
    message = str(raised.value)
    report(f"configuration error under restart: {message.splitlines()[0]}; events {graph.events}")
    assert code == orchestrate.EXIT_CONFIG_ERROR
    assert "node 'bridge' exited with code 2" in message
    assert "unknown parameter 'rate_hzz'" in message
    assert graph.nodes["bridge"].process is process and graph.nodes["bridge"].restarts == 0
    assert not [e for e in graph.events if "restarting" in e]


def test_b_restart_policy_gives_up_after_max_restarts(private_domain_env, tmp_path):
    graph = graph_of(tmp_path, private_domain_env, ["bridge"], "restart")
    try:
        graph.start()
        for _ in range(orchestrate.MAX_RESTARTS):
            kill(graph, "bridge")
            graph.handle_deaths()
        kill(graph, "bridge")
        with pytest.raises(orchestrate.GraphError) as raised:
            graph.handle_deaths()
    finally:
        graph.stop()
    report(f"after {orchestrate.MAX_RESTARTS} restarts: {str(raised.value).splitlines()[0]}")
    assert "exited with code -9" in str(raised.value)
    assert graph.nodes["bridge"].restarts == orchestrate.MAX_RESTARTS
    assert len([e for e in graph.events if "restarting bridge" in e]) == orchestrate.MAX_RESTARTS


@pytest.mark.parametrize("verb", [["scenario", "run", SCENARIO], ["demo", "--scenario", SCENARIO]])
def test_b_restart_policy_is_a_cli_flag(verb, tmp_path, monkeypatch):
    from omniguide_cli import __main__ as cli
    from omniguide_cli import report as report_module
    policies = []

    def fake_run(scenario, out, overrides=(), record_bag=True, mode=None, restart_policy="stop", **options):
        policies.append(restart_policy)
        return {}, []

    monkeypatch.setattr(orchestrate, "run_graph_scenario", fake_run)
    monkeypatch.setattr(orchestrate, "graph_available", lambda: True)
    monkeypatch.setattr(report_module, "print_summary", lambda *args: None)
    out = ["--out", str(tmp_path)]
    assert cli.main([*verb, *out]) == 0
    assert cli.main([*verb, *out, "--restart-policy", "restart"]) == 0
    assert policies == ["stop", "restart"]
    with pytest.raises(SystemExit) as refused:
        cli.main([*verb, *out, "--restart-policy", "sometimes"])
    assert refused.value.code == 2
