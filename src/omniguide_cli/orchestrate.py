"""The orchestration script: start the node graph for a scenario, run it to its end, stop it cleanly.

Each node is its own process, started through the executable ``ros2 run`` would use
(``install/<pkg>/lib/<pkg>/<exe>``, found through the ament index), with its parameters from a
per-run ``--params-file`` generated from ``config/*.yaml`` and the scenario
(:mod:`omniguide_cli.run_params`). The graph runs on a private ROS_DOMAIN_ID with discovery
limited to localhost. The bag recorder is a process of its own too (``omniguide bag record``, as
``ros2 bag record`` is); in lockstep it paces the loop (/recorder/progress, the simulator's
recorder_max_lag_s), so a busy machine slows the run down and loses nothing. This process hosts the start gate: it waits until every node is up and the
recorder has matched every loop topic, then tells the simulator to start (std_srvs/Trigger on
/simulator/start).

A node that dies is reported with its exit code and the last lines of its log; the restart
policy (``stop`` the graph, or ``restart`` the node) decides what happens next.
"""
from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import yaml

from omniguide_core.scenario.files import load_scenario
from omniguide_core.scenario.schema import scenario_to_dict

from .dds import claim_domain_id, node_transport_env
from .hosts import (
    NETWORK_DDS_ENV,
    EmulatedHosts,
    HostsError,
    LinkFaultSchedule,
    inside_namespace,
    open_hosts,
    parse_hosts,
    parse_link_faults,
)
from .progress import Progress
from .run_params import build_run_params, pace_by_recorder, relax_watchdog_for_lockstep, write_params_file

NODE_EXECUTABLES = {
    "simulator": ("omniguide_sim", "simulator"),
    "bridge": ("omniguide_fpga_bridge", "bridge"),
    "controller": ("omniguide_control", "controller"),
    # ZigBee localization and fusion: they idle (enabled: false) unless the run fuses (build_run_params)
    "zigbee_emulator": ("omniguide_localization", "zigbee_emulator"),
    "localizer": ("omniguide_localization", "localizer"),
    "ekf": ("omniguide_localization", "ekf"),
}
STOP_GRACE_S = 5.0            # SIGINT -> SIGTERM
ESCALATION_GRACE_S = 2.0      # SIGTERM -> SIGKILL, and SIGKILL -> given up
STOP_POLL_S = 0.02
# A node that keeps dying is a fault to report, not one to hide behind restarts.
MAX_RESTARTS = 3
EXIT_CONFIG_ERROR = 2         # omniguide_ros.runtime: a node refusing its parameters fails again
# -p overrides for a node started again mid-run (restart policy "restart"). A restart joins a run
# under way, so what a node does once at the start of a run must not happen again: the
# localizer's start-up pose initialization (2.3.3.5) commands a move on /goal_pose, which in the
# middle of the route would pull the robot off it.
RESTART_OVERRIDES: dict[str, dict[str, Any]] = {"localizer": {"auto_initialize": False}}
STARTUP_TIMEOUT_S = 60.0
RECORDER = "recorder"
# The recorder stops last and drains what its readers hold (at most bag.cli.DRAIN_MAX_S), then
# finalizes the bag: more than a node's grace.
RECORDER_STOP_GRACE_S = 30.0
# Per-period topics of the localization nodes: the recorder must hold them before the start too.
LOCALIZATION_TOPICS = {"ekf": ["/odometry/filtered"], "zigbee_emulator": ["/zigbee/rssi"],
                       "localizer": ["/zigbee/pose"]}


class GraphError(RuntimeError):
    """A node failed to start or died; the message carries its exit code and last log lines."""


@dataclasses.dataclass
class NodeProcess:
    name: str
    package: str
    executable: str
    log_path: Path
    process: subprocess.Popen | None = None
    restarts: int = 0
    command: list[str] | None = None    # not a ROS package executable (the recorder)
    # A fleet's node: its ROS name (name is the process's), parameters and remappings
    node_name: str | None = None
    params_file: Path | None = None
    ros_args: tuple[str, ...] = ()

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except FileNotFoundError:
            return "(no log)"


def find_executable(package: str, executable: str) -> Path:
    """lib/<pkg>/<exe> of an installed package, found the way ``ros2 run`` finds it."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError as exc:
        raise GraphError(f"package '{package}' not found in the ament index (is the workspace built "
                         f"and install/setup.sh sourced?)") from exc
    path = prefix / "lib" / package / executable
    if not os.access(path, os.X_OK):
        raise GraphError(f"executable '{executable}' not found in package '{package}' ({path})")
    return path


def graph_available() -> bool:
    try:
        for package, executable in NODE_EXECUTABLES.values():
            find_executable(package, executable)
        return True
    except (GraphError, ImportError):
        return False


def private_ros_env() -> tuple[dict[str, str], object | None]:
    """The graph's environment: its own domain id (OMNIGUIDE_DOMAIN_ID, else one claimed with a
    lock file, held until the returned lock is closed) and localhost-only discovery."""
    env = dict(os.environ)
    lock = None
    if env.get("OMNIGUIDE_DOMAIN_ID"):
        domain_id = int(env["OMNIGUIDE_DOMAIN_ID"])
    else:
        domain_id, lock = claim_domain_id(random.Random().randrange(1000))
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env.get("OMNIGUIDE_DISCOVERY_RANGE", "LOCALHOST")
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["PYTHONUNBUFFERED"] = "1"
    return env, lock


def started_nodes(node_params: dict[str, dict[str, Any]]) -> dict[str, tuple[str, str]]:
    """The nodes a run starts: those its parameters do not disable (localization without fused
    feedback idles as ``enabled: false`` and is not started at all)."""
    return {name: exe for name, exe in NODE_EXECUTABLES.items() if node_params[name].get("enabled", True)}


# ------------------------------------------------------------------------------------------
# The graph
# ------------------------------------------------------------------------------------------

class Graph:
    """The node processes of one run, and their clean start and stop."""

    def __init__(self, out_dir: Path, params_file: Path, env: dict[str, str], restart_policy: str = "stop",
                 nodes: dict[str, tuple[str, str]] | None = None,
                 place: Callable[[str, list[str]], list[str]] | None = None) -> None:
        if restart_policy not in ("stop", "restart"):
            raise ValueError(f"restart policy must be 'stop' or 'restart', got '{restart_policy}'")
        self.out_dir = out_dir
        self.params_file = params_file
        (out_dir / "logs").mkdir(parents=True, exist_ok=True)
        # the nodes' transport (OMNIGUIDE_TRANSPORT); its profile, if any, is kept with the logs
        self.env = {**env, **node_transport_env(env, out_dir / "logs")}
        self.restart_policy = restart_policy
        self.place = place or (lambda name, command: command)   # (node, command) -> the command on its host
        self.nodes = {name: NodeProcess(name, pkg, exe, out_dir / "logs" / f"{name}.log")
                      for name, (pkg, exe) in (NODE_EXECUTABLES if nodes is None else nodes).items()}
        self.events: list[str] = []
        self.stop_s: dict[str, float] = {}   # node -> seconds from its SIGINT to its exit
        self._interrupted_at: dict[str, float] = {}

    def add_node(self, name: str, package: str, executable: str, node_name: str, params_file: Path,
                 ros_args: Sequence[str]) -> None:
        """A node under another ROS name than its process's ``name`` (a fleet's /robot_1/ekf)."""
        self.nodes[name] = NodeProcess(name, package, executable, self.out_dir / "logs" / f"{name}.log",
                                       node_name=node_name, params_file=params_file, ros_args=tuple(ros_args))

    def add_process(self, name: str, command: list[str]) -> None:
        """A process of the graph that is not a package's node executable (the recorder)."""
        self.nodes[name] = NodeProcess(name, "", "", self.out_dir / "logs" / f"{name}.log", command=command)

    def node_command(self, node: NodeProcess, restart: bool = False) -> list[str]:
        if node.command is not None:
            return list(node.command)
        exe = find_executable(node.package, node.executable)
        command = [str(exe), "--ros-args", "--params-file", str(node.params_file or self.params_file),
                   "-r", f"__node:={node.node_name or node.name}", *node.ros_args]
        if restart:
            for key, value in RESTART_OVERRIDES.get(node.name, {}).items():
                command += ["-p", f"{key}:={json.dumps(value)}"]   # JSON scalars are YAML ones
        return command

    def start_node(self, node: NodeProcess, restart: bool = False) -> None:
        command = self.place(node.name, self.node_command(node, restart))
        log = open(node.log_path, "ab")
        # A session of its own: a Ctrl-C in the terminal reaches only the orchestrator, which
        # stops the nodes in order (clock first) and finalizes the bag.
        node.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                        start_new_session=True)
        log.close()

    def start(self) -> None:
        for node in self.nodes.values():
            self.start_node(node)

    def dead_nodes(self) -> list[NodeProcess]:
        return [n for n in self.nodes.values() if n.process is not None and n.process.poll() is not None]

    def report_death(self, node: NodeProcess) -> str:
        code = node.process.returncode if node.process else None
        text = f"node '{node.name}' exited with code {code}; last log lines:\n{node.tail()}"
        self.events.append(f"{time.strftime('%H:%M:%S')} {node.name} exited {code}")
        return text

    def handle_deaths(self, expected: set[str] = frozenset()) -> None:
        """Raise GraphError for a node that died unexpectedly, or restart it if the policy says so."""
        for node in self.dead_nodes():
            if node.name in expected:
                continue
            message = self.report_death(node)
            print(f"[omniguide] {message}", file=sys.stderr, flush=True)
            if self.restart_policy == "restart" and self.restartable(node):
                node.restarts += 1
                overrides = " ".join(f"-p {k}:={json.dumps(v)}" for k, v in RESTART_OVERRIDES.get(node.name, {}).items())
                self.events.append(f"{time.strftime('%H:%M:%S')} restarting {node.name} (#{node.restarts})"
                                   + (f" with {overrides}" if overrides else ""))
                self.start_node(node, restart=True)
            else:
                raise GraphError(message)

    @staticmethod
    def restartable(node: NodeProcess) -> bool:
        # A configuration error fails the same way on every start; a new recorder could not
        # append to the bag.
        return (node.process.returncode != EXIT_CONFIG_ERROR and node.restarts < MAX_RESTARTS
                and node.command is None)

    def running(self) -> list[NodeProcess]:
        return [n for n in self.nodes.values() if n.process and n.process.poll() is None]

    def interrupt(self, names: list[str]) -> None:
        """SIGINT the named nodes (those running) without waiting; ``stop`` waits for them too."""
        for node in self.running():
            if node.name in names and node.name not in self._interrupted_at:
                node.process.send_signal(signal.SIGINT)
                self._interrupted_at[node.name] = time.monotonic()
                self.stop_s.pop(node.name, None)

    def stop(self, names: list[str] | None = None, grace_s: float = STOP_GRACE_S) -> dict[str, int | None]:
        """SIGINT every node (or those named; but those interrupted already), wait up to
        ``grace_s``, then SIGTERM and SIGKILL what is left; each exit is timed from its SIGINT in
        ``stop_s``. Returns every node's exit code."""
        self.interrupt([n.name for n in self.running() if names is None or n.name in names])
        pending = [self.nodes[name] for name in self._interrupted_at]
        pending = self._wait_for_exits(pending, grace_s)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for node in pending:
                self.events.append(f"{node.name} did not stop in time: {sig.name}")
                node.process.send_signal(sig)
            pending = self._wait_for_exits(pending, ESCALATION_GRACE_S)
        self._interrupted_at.clear()
        return {n.name: (n.process.returncode if n.process else None) for n in self.nodes.values()}

    def note_exits(self) -> None:
        """Time the exit of each interrupted node that has left since the last look."""
        for name, since in self._interrupted_at.items():
            if name not in self.stop_s and self.nodes[name].process.poll() is not None:
                self.stop_s[name] = round(time.monotonic() - since, 3)

    def _wait_for_exits(self, pending: list[NodeProcess], timeout_s: float) -> list[NodeProcess]:
        """Poll until each of ``pending`` has exited or ``timeout_s`` has passed; those still running."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.note_exits()
            pending = [n for n in pending if n.process.poll() is None]
            if not pending or time.monotonic() > deadline:
                return pending
            time.sleep(STOP_POLL_S)


def start_gate(env: dict[str, str], expected_nodes: list[str], recorded: bool, watch_clock: bool = True,
               namespace: str | None = None, robot_namespace: str = ""):
    """The supervisor.Supervisor of a run: an rclpy node in this process, on the run's domain
    (``env`` from private_ros_env), that waits for ``expected_nodes`` (and, when ``recorded``,
    for the recorder's readiness), starts the sim and sees the recorder go quiet at the end. Its
    ``node`` may host more subscriptions (probes). ``namespace``: the network namespace of the
    emulated host it joins (its DDS sockets are made there); ``robot_namespace``: a fleet robot's
    ROS namespace, whose nodes, recorder and clock it waits for and starts."""
    # rcl reads the discovery range (and Fast DDS its transports) from the environment at init;
    # the domain id is passed explicitly.
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    from .supervisor import Supervisor
    with _environment_for_init(env, ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTDDS_BUILTIN_TRANSPORTS")), \
            (inside_namespace(namespace) if namespace else nullcontext()):
        return Supervisor(expected_nodes, recorded, domain_id=int(env["ROS_DOMAIN_ID"]), watch_clock=watch_clock,
                          namespace=robot_namespace)


@contextmanager
def _environment_for_init(env: dict[str, str], keys: Sequence[str]) -> Iterator[None]:
    """``keys`` as ``env`` has them (or absent) in os.environ for the block only."""
    saved = {key: os.environ.get(key) for key in keys}
    try:
        for key in keys:
            _set_or_drop(os.environ, key, env.get(key))
        yield
    finally:
        for key, value in saved.items():
            _set_or_drop(os.environ, key, value)


def _set_or_drop(environ, key: str, value: str | None) -> None:
    if value is None:
        environ.pop(key, None)
    else:
        environ[key] = value


def recorder_command(bag_dir: Path, nodes: list[str], paced: bool) -> list[str]:
    """``omniguide bag record`` of every topic into ``bag_dir``, as the run's recorder process."""
    from .supervisor import LOOP_TOPICS
    ready = list(LOOP_TOPICS) + [t for name in nodes for t in LOCALIZATION_TOPICS.get(name, [])]
    command = [sys.executable, "-m", "omniguide_cli.bag", "record", "-a", "-o", str(bag_dir),
               "--node-name", RECORDER, "--exact-node-name", "--diagnostics", "--ready-topics", *ready]
    return command + (["--progress"] if paced else [])


def _raise_keyboard_interrupt(signum, frame) -> None:
    """SIGTERM stops a run the way Ctrl-C does: the graph is stopped and the bag finalized."""
    raise KeyboardInterrupt


def _stopping_already(signum, frame) -> None:
    # A second Ctrl-C must not cut the shutdown short: the nodes run in sessions of their own, so
    # only this process stops them, and only it can finalize the bag. The shutdown is bounded
    # (STOP_GRACE_S, then SIGTERM and SIGKILL).
    print(f"[omniguide] {signal.Signals(signum).name}: stopping the graph already", file=sys.stderr, flush=True)


def _hold_signals() -> dict[int, Any]:
    """Let SIGINT and SIGTERM no longer interrupt this process; the previous handlers."""
    return {sig: signal.signal(sig, _stopping_already) for sig in (signal.SIGINT, signal.SIGTERM)}


def _refuse_view_on_hosts(view) -> None:
    if view is not None:
        raise HostsError("--view serves the graph from this host's loopback, which --hosts leaves; run without --view")


def run_hosts(hosts: Sequence[str] | None, view, nodes: list[str], env: dict[str, str],
              domain_lock) -> EmulatedHosts | None:
    """The run's emulated hosts, created, with ``env`` set to discover across them; None on one host.
    On failure the run's domain id is released: nothing else of the run exists yet."""
    if hosts is None:
        return None
    try:
        _refuse_view_on_hosts(view)
        network = open_hosts(hosts, list(NODE_EXECUTABLES), nodes, int(env["ROS_DOMAIN_ID"]))
    except BaseException:
        if domain_lock is not None:
            domain_lock.close()
        raise
    env.update(NETWORK_DDS_ENV)
    print("[omniguide] hosts: " + ", ".join(
        f"{host} {info['address']} ({', '.join(info['placed']) or 'nothing placed'})"
        for host, info in network.describe().items()), flush=True)
    return network


def close_hosts(network: EmulatedHosts | None) -> dict | None:
    """Remove the run's hosts; what the run's metrics say of them (placement, bytes over each link)."""
    if network is None:
        return None
    try:
        return {"hosts": network.describe(), "link_bytes": network.link_bytes()}
    except HostsError as exc:
        return {"hosts": network.describe(), "link_bytes": None, "error": str(exc)}
    finally:
        network.remove()


def _run_in_fresh_process(scenario_ref: str, out: Path, overrides, record_bag: bool, mode, restart_policy: str,
                          view, executor, hosts: Sequence[str], link_faults: Sequence[str] = ()) -> tuple[dict, list[Path]]:
    """The same run by ``omniguide scenario run`` in a process of its own. Fast DDS lists the
    network interfaces once per process, at its first participant: one made before in this
    process would leave the start gate blind to the hosts' network."""
    _refuse_view_on_hosts(view)
    command = [sys.executable, "-m", "omniguide_cli", "scenario", "run", str(scenario_ref), "--out", str(out),
               "--mode", mode or "lockstep", "--restart-policy", restart_policy, "--hosts", *hosts]
    command += [f"--set={item}" for item in overrides] + (["--no-bag"] if not record_bag else [])
    command += ["--executor", executor] if executor else []
    command += [f"--link-down={fault}" for fault in link_faults]
    child = subprocess.Popen(command, env=dict(os.environ))
    try:
        code = child.wait()
    except BaseException:
        child.send_signal(signal.SIGINT)   # it stops its graph, finalizes the bag, removes its hosts
        child.wait()
        raise
    if code != 0:
        raise GraphError(f"the run on emulated hosts exited {code}; logs in {out / 'logs'}")
    metrics = json.loads((out / "metrics.json").read_text())
    return metrics, sorted(out.glob("*.png"))


def run_graph_scenario(scenario_ref: str, out: Path, overrides: list[str] = (), record_bag: bool = True,
                       mode: str | None = None, restart_policy: str = "stop",
                       view: tuple[str, int] | None = None, executor: str | None = None,
                       hosts: Sequence[str] | None = None, first_dds_use: bool = False,
                       link_faults: Sequence[str] = ()) -> tuple[dict, list[Path]]:
    """Run the node graph on a scenario; write out/metrics.json, pictures, logs and out/bag.
    ``view``: (host, port) of a live Foxglove view (omniguide_cli.view) served beside the run.
    ``executor``: the nodes' rclpy executor (omniguide_ros.runtime.EXECUTORS), else OMNIGUIDE_EXECUTOR's.
    ``hosts``: the nodes placed on emulated hosts, as ``--hosts`` spells it (omniguide_cli.hosts);
    None runs them all here. ``first_dds_use``: no DDS participant has been made in this process
    yet (the CLI's case); else a run on hosts is made in a fresh process (_run_in_fresh_process).
    ``link_faults``: outages of the hosts' links, as ``--link-down`` spells them (HOST@SIM_S:DOWN_S)."""
    if link_faults and hosts is None:
        raise HostsError("--link-down pulls a host's cable: it needs --hosts")
    # refused before anything is made, as a bad placement is
    planned_faults = parse_link_faults(link_faults, parse_hosts(hosts, list(NODE_EXECUTABLES))) if link_faults else []
    if hosts is not None and not first_dds_use:
        return _run_in_fresh_process(scenario_ref, out, overrides, record_bag, mode, restart_policy, view,
                                     executor, hosts, link_faults)
    scenario = load_scenario(scenario_ref, list(overrides))
    if scenario.robots:
        raise ValueError(f"scenario {scenario.name} is a fleet of {len(scenario.robots)} robots: "
                         "'omniguide scenario run' runs it (omniguide_cli.fleet.run_fleet), one robot's graph cannot")
    out.mkdir(parents=True, exist_ok=True)
    mode = mode or getattr(scenario, "mode", None) or "lockstep"
    scenario_file = out / "scenario.yaml"
    scenario_file.write_text(yaml.safe_dump(scenario_to_dict(scenario), sort_keys=False))
    params_file = out / "params.yaml"
    node_params = build_run_params(scenario, scenario_file, mode)
    if mode == "lockstep":
        relax_watchdog_for_lockstep(node_params)
    pace_by_recorder(node_params, mode, record_bag)
    write_params_file(params_file, node_params)
    env, domain_lock = private_ros_env()
    if executor is not None:
        from omniguide_ros.runtime import EXECUTOR_ENV
        env[EXECUTOR_ENV] = executor
    bag_dir = out / "bag" if record_bag else None
    if bag_dir is not None and bag_dir.exists():
        import shutil
        shutil.rmtree(bag_dir)
    nodes = started_nodes(node_params)
    network = run_hosts(hosts, view, list(nodes), env, domain_lock)
    faults = LinkFaultSchedule(planned_faults, network.set_link) if network else None
    graph = Graph(out, params_file, env, restart_policy=restart_policy, nodes=nodes,
                  place=network.node_command if network else None)
    if bag_dir is not None:
        # Every topic recorded (the recorder's own /recorder/progress and /diagnostics too).
        graph.add_process(RECORDER, recorder_command(bag_dir, list(graph.nodes), paced=True))
    try:
        supervisor = start_gate(env, list(graph.nodes), recorded=bag_dir is not None,
                                namespace=network.namespace_of(RECORDER) if network else None)
    except BaseException:
        close_hosts(network)
        raise
    previous_sigterm = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    # Explicitly, as ros2 launch does: a process started with SIGINT ignored (a background job of
    # a script inherits SIG_IGN, and Python then installs no KeyboardInterrupt) must still stop
    # the graph and finalize the bag on SIGINT.
    previous_sigint = signal.signal(signal.SIGINT, signal.default_int_handler)
    interrupted = None
    began = time.monotonic()
    wall_run_s = 0.0
    view_process = None
    try:
        if view is not None:   # outside the Graph: the view may die, the run goes on
            from .view import start_view_process
            view_process = start_view_process(env, host=view[0], port=view[1], log_path=out / "logs" / "view.log")
        print(f"[omniguide] scenario {scenario.name}: starting {', '.join(graph.nodes)} "
              f"(ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, {mode}); logs in {out / 'logs'}", flush=True)
        graph.start()
        supervisor.wait_for_nodes(timeout=STARTUP_TIMEOUT_S, check=graph.handle_deaths)
        total_s = float(node_params["simulator"]["duration_s"])
        print(f"[omniguide] graph up after {time.monotonic() - began:.1f} s: running "
              f"{total_s:g} s of simulated time", flush=True)
        run_began = time.monotonic()
        supervisor.start_simulation()
        sim = graph.nodes["simulator"]
        progress = Progress(total_s)
        while sim.process.poll() is None:
            graph.handle_deaths(expected={"simulator"})
            sim_s = supervisor.sim_time()
            progress.update(sim_s)
            if faults is not None:
                faults.tick(sim_s, time.monotonic() - run_began)
            time.sleep(0.05)
        progress.close()
        wall_run_s = time.monotonic() - run_began
        if sim.process.returncode != 0:
            raise GraphError(graph.report_death(sim))
    except KeyboardInterrupt:
        interrupted = time.monotonic()
        print("[omniguide] interrupted: stopping the graph", file=sys.stderr, flush=True)
    finally:
        _hold_signals()
        shutdown_began = interrupted or time.monotonic()
        # The clock first: the loop ends at a period boundary (an interrupted run's bag ends at the
        # signal, not STOP_GRACE_S of simulated time later), and the other nodes answer its last
        # period (the settle) before they are stopped.
        graph.interrupt(["simulator"])
        supervisor.settle(0.3, tick=graph.note_exits)
        graph.stop([name for name in graph.nodes if name != RECORDER])
        # The recorder last: it drains what its readers still hold, then finalizes the bag.
        exit_codes = graph.stop(grace_s=RECORDER_STOP_GRACE_S)
        if view_process is not None:
            from .view import stop_view_process
            stop_view_process(view_process)
        shutdown_s = time.monotonic() - shutdown_began
        supervisor.close()
        if faults is not None:
            faults.restore()
            for fault in faults.pending:
                print(f"[omniguide] WARNING: --link-down {fault.host}@{fault.at_sim_s:g}:{fault.down_s:g} never "
                      "came: the run ended first", file=sys.stderr, flush=True)
        hosts_info = close_hosts(network)
        if hosts_info is not None and faults is not None and faults.events:
            hosts_info["link_faults"] = faults.events
        signal.signal(signal.SIGINT, previous_sigint)
        signal.signal(signal.SIGTERM, previous_sigterm)
        if domain_lock is not None:
            domain_lock.close()
        # stop_s: each node's SIGINT to its exit; shutdown_s: the signal (or the run's end) to the
        # last node's exit, the settle for the recorder included.
        (out / "exit_codes.json").write_text(json.dumps(
            {"exit_codes": exit_codes, "events": graph.events, "stop_s": graph.stop_s,
             "shutdown_s": round(shutdown_s, 3)}, indent=2))
    if interrupted is not None:
        raise KeyboardInterrupt
    run_info = {"wall_s": wall_run_s or (time.monotonic() - began), "mode": mode,
                "exit_codes": exit_codes, "bag": str(bag_dir) if bag_dir else None}
    if hosts_info is not None:
        run_info["hosts"] = hosts_info
    if bag_dir is None:
        return {"run": run_info}, []
    from .report import report_from_bag
    return report_from_bag(bag_dir, out, scenario=scenario, run_info=run_info)
