"""Shared helpers for the tests that run the node graph (test_graph_*.py).

* :func:`run_graph` - the orchestrator's run_graph_scenario under a hard wall-clock bound;
* :func:`scenario_params_file` - the --params-file the orchestrator would write, with per-node edits;
* :func:`config_params_file` - the --params-file of one node run by hand from config/, with edits;
* :class:`Nodes` - start some of the installed node executables (the orchestrator's Graph) and stop them;
* :func:`start_node_process` - start one node on its own (start-up refusals);
* :class:`Probe` - an rclpy node of the test's own, in its own context on a given domain, that
  records topics (with wall receive times) and publishes;
* :func:`start_loop` - wait until the started nodes are wired, then /simulator/start;
* register-socket and /diagnostics helpers.

The test modules import this file by path (pytest runs with --import-mode=importlib).
"""
from __future__ import annotations

import fcntl
import re
import signal
import socket
import subprocess
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

import yaml

from omniguide_cli import orchestrate, run_params
from omniguide_cli.dds import NODE_PROFILE_NAME, TRANSPORT_ENV
from omniguide_core.scenario.files import load_scenario
from omniguide_core.scenario.schema import scenario_to_dict
from omniguide_core.sopc.protocol import (
    OP_READ,
    OP_WRITE,
    RESPONSE_LENGTH,
    Request,
    Response,
    decode_response,
    encode_request,
)


class GraphTimeout(AssertionError):
    """A graph run did not finish within its wall-clock bound."""


# ------------------------------------------------------------------------------------------
# Waiting
# ------------------------------------------------------------------------------------------

def wait_for(predicate: Callable[[], Any], timeout_s: float, what: str | Callable[[], str],
             period_s: float = 0.02) -> Any:
    """Poll ``predicate`` until it returns something truthy (returned); AssertionError after the
    timeout, naming ``what`` (a callable is called then, to say what the graph showed at that moment)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what() if callable(what) else what}")
        time.sleep(period_s)


@contextmanager
def wall_clock_bound(seconds: float, what: str) -> Iterator[None]:
    """Raise GraphTimeout in the main thread if the block runs longer than ``seconds``.

    run_graph_scenario stops its node processes in a ``finally``, so an exception raised inside
    its polling loop still shuts the graph down.
    """
    def expired(signum, frame):
        raise GraphTimeout(f"{what} still running after {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


# ------------------------------------------------------------------------------------------
# Whole runs through the orchestrator
# ------------------------------------------------------------------------------------------

def run_graph(scenario: str, out: Path, overrides: list[str] = (), timeout_s: float = 900.0,
              record_bag: bool = True, hosts: list[str] | None = None, link_faults: list[str] = ()) -> dict:
    """metrics of run_graph_scenario(scenario, out, overrides) (on emulated ``hosts``, as --hosts
    spells them, with ``link_faults`` as --link-down does); GraphTimeout after ``timeout_s``."""
    with wall_clock_bound(timeout_s, f"graph run of {scenario} {list(overrides)}"):
        metrics, _ = orchestrate.run_graph_scenario(scenario, out, list(overrides), record_bag=record_bag,
                                                    hosts=hosts, link_faults=list(link_faults))
    return metrics


def run_model(scenario: str, overrides: list[str] = ()) -> dict:
    """The core model runner's metrics for the same scenario (no pictures: they cost seconds)."""
    from omniguide_core.evaluation.metrics import build_metrics
    from omniguide_core.evaluation.runner import scenario_info, simulate
    from omniguide_core.platform.params import RobotParams
    sc = load_scenario(scenario, list(overrides))
    nominal = RobotParams()
    began = time.perf_counter()
    record = simulate(sc, nominal)
    return build_metrics(record, scenario_info(sc, nominal),
                         {"wall_s": time.perf_counter() - began, "mode": "model"})


# ------------------------------------------------------------------------------------------
# Single nodes
# ------------------------------------------------------------------------------------------

def scenario_params_file(scenario: str, out: Path, overrides: list[str] = (), mode: str = "lockstep",
                         edits: dict[str, dict[str, Any]] | None = None) -> tuple[Path, dict]:
    """out/params.yaml as the orchestrator builds it for ``scenario``, then ``edits`` per node."""
    out.mkdir(parents=True, exist_ok=True)
    sc = load_scenario(scenario, list(overrides))
    scenario_file = out / "scenario.yaml"
    scenario_file.write_text(yaml.safe_dump(scenario_to_dict(sc), sort_keys=False))
    params = run_params.build_run_params(sc, scenario_file, mode)
    for node, changes in (edits or {}).items():
        params[node].update(changes)
    path = out / "params.yaml"
    run_params.write_params_file(path, params)
    return path, params


REMOVE = object()   # an edit of config_params_file: leave the key out


def config_params_file(path: Path, node: str, edits: dict[str, Any] | None = None) -> Path:
    """One --params-file with what ``ros2 run`` gets from config/ for ``node`` (robot.yaml's
    ``/**`` section, then the node's own from each of its files), ``edits`` applied to whichever
    section holds the key (new keys go to the node's); REMOVE drops a key."""
    from omniguide_cli.paths import config_dir
    from omniguide_core.node_params import NODE_CONFIG_FILES
    sections: dict[str, dict[str, Any]] = {"/**": {}, node: {}}
    for file in NODE_CONFIG_FILES[node]:
        document = yaml.safe_load((config_dir() / file).read_text())
        for name in sections:
            sections[name].update(document.get(name, {}).get("ros__parameters", {}))
    for key, value in (edits or {}).items():
        section = sections["/**"] if key in sections["/**"] else sections[node]
        if value is REMOVE:
            section.pop(key)
        else:
            section[key] = value
    path.write_text(yaml.safe_dump({name: {"ros__parameters": values} for name, values in sections.items()},
                                   sort_keys=False))
    return path


def sigkill_env(base: dict[str, str], domain: int) -> dict[str, str]:
    """The environment of a graph whose test SIGKILLs one of its nodes: ``domain``, and the nodes on
    UDP over 127.0.0.1 (dds.TRANSPORT_ENV). On shared memory, a node killed while it holds the mutex
    of one of its ports holds every writer to that port 1 s a push (Fast DDS's boost lock timeout,
    more likely the busier the machine: bench stopped_reader's killed cases). That is the
    middleware's, not what these tests check: what the survivors do."""
    return {**base, "ROS_DOMAIN_ID": str(domain), TRANSPORT_ENV: "udp"}


def environ_of(pid: int) -> dict[str, str]:
    """A running process's environment, from /proc."""
    items = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(item.decode(errors="replace").split("=", 1) for item in items if b"=" in item)


def assert_on_udp(nodes: "Nodes", name: str) -> None:
    """``name`` was started on the UDP profile (sigkill_env)."""
    profile = environ_of(nodes.process(name).pid).get("FASTRTPS_DEFAULT_PROFILES_FILE", "")
    assert profile.endswith(NODE_PROFILE_NAME), f"{name} is not on the UDP profile ({profile!r})"


class Nodes:
    """Some of the graph's node processes (orchestrate.Graph), started from their installed executables."""

    def __init__(self, out: Path, params_file: Path, env: dict[str, str], names: list[str]) -> None:
        wanted = {name: orchestrate.NODE_EXECUTABLES[name] for name in names}
        self.graph = orchestrate.Graph(out, params_file, env, nodes=wanted)

    def __enter__(self) -> "Nodes":
        self.graph.start()
        return self

    def __exit__(self, *exc) -> None:
        self.graph.stop()

    def process(self, name: str) -> subprocess.Popen:
        return self.graph.nodes[name].process

    def log(self, name: str) -> str:
        return self.graph.nodes[name].log_path.read_text(errors="replace")

    def alive(self, name: str) -> bool:
        return self.process(name).poll() is None

    def assert_alive(self) -> None:
        for name, node in self.graph.nodes.items():
            assert node.process.poll() is None, f"{name} died ({node.process.returncode}):\n{node.tail(30)}"


def start_node_process(node: str, params_file: Path, env: dict[str, str],
                       ros_args: list[str] = ()) -> subprocess.Popen:
    """The installed executable of ``node`` with ``params_file`` (then ``ros_args``: remaps, ...),
    its output (text) on stdout."""
    package, executable = orchestrate.NODE_EXECUTABLES[node]
    exe = orchestrate.find_executable(package, executable)
    return subprocess.Popen([str(exe), "--ros-args", "--params-file", str(params_file), *ros_args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


# ------------------------------------------------------------------------------------------
# The probe node
# ------------------------------------------------------------------------------------------

class Probe:
    """An rclpy node in a context of its own on ``domain_id``, spun on a background thread.

    ``record(topic, type)`` keeps every message as (wall receive time, message); callbacks
    given to ``on(topic, type, cb)`` run on the spin thread. Use as a context manager.
    """

    def __init__(self, domain_id: int, name: str = "graph_test_probe") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(domain_id),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages: dict[str, list[tuple[float, Any]]] = {}
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def __enter__(self) -> "Probe":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException
        try:
            while not self._stop.is_set() and self.context.ok():
                self.executor.spin_once(timeout_sec=0.02)
        except ExternalShutdownException:
            pass

    def record(self, topic: str, msg_type: type, qos=None) -> None:
        self.messages.setdefault(topic, [])

        def keep(msg) -> None:
            with self.lock:
                self.messages[topic].append((time.monotonic(), msg))

        self.node.create_subscription(msg_type, topic, keep, qos or self.qos)

    def on(self, topic: str, msg_type: type, callback: Callable[[Any], None], qos=None) -> None:
        self.node.create_subscription(msg_type, topic, callback, qos or self.qos)

    def publisher(self, topic: str, msg_type: type, qos=None):
        return self.node.create_publisher(msg_type, topic, qos or self.qos)

    def received(self, topic: str) -> list[tuple[float, Any]]:
        with self.lock:
            return list(self.messages[topic])

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.messages[topic])

    def wait_for_nodes(self, names: list[str], timeout_s: float = 30.0) -> None:
        wait_for(lambda: set(names) <= set(self.node.get_node_names()), timeout_s, f"nodes {names}")

    def wait_for_subscribers(self, topic: str, count: int, timeout_s: float = 30.0) -> None:
        wait_for(lambda: self.node.count_subscribers(topic) >= count, timeout_s,
                 f"{count} subscriber(s) on {topic}")

    def wait_for_publishers(self, topic: str, count: int, timeout_s: float = 30.0) -> None:
        wait_for(lambda: self.node.count_publishers(topic) >= count, timeout_s,
                 f"{count} publisher(s) on {topic}")

    def call_trigger(self, service: str, timeout_s: float = 10.0) -> Any:
        from std_srvs.srv import Trigger
        client = self.node.create_client(Trigger, service)
        wait_for(client.service_is_ready, timeout_s, f"service {service}")
        future = client.call_async(Trigger.Request())
        wait_for(future.done, timeout_s, f"an answer from {service}")
        return future.result()


# ------------------------------------------------------------------------------------------
# Starting the loop
# ------------------------------------------------------------------------------------------

LOOP_SUBSCRIBERS = ("/wheel_cmd",)            # the bridge's, in every graph that has a simulator
LOOP_PUBLISHERS = ("/sim/motor_voltage",)     # the bridge's


def start_loop(probe: Probe, names: list[str], subscribers: tuple[str, ...] = (),
               publishers: tuple[str, ...] = (), nodes_timeout_s: float = 90.0) -> None:
    """Wait until the nodes ``names`` run and the loop is wired, then call /simulator/start.

    Wired: a single /clock publisher, and the bridge's /wheel_cmd subscription and
    /sim/motor_voltage publisher plus each of ``subscribers`` and ``publishers`` matched by a node
    other than the probe (the probe's own subscription to a topic it records would otherwise
    satisfy the wait). A start before then runs the first periods with their readers undiscovered.
    """
    probe.wait_for_nodes(names, nodes_timeout_s)
    probe.wait_for_publishers("/clock", 1)
    # A second /clock is another simulator on this domain, which would drive this test's nodes too.
    assert probe.node.count_publishers("/clock") == 1, "another simulator joined this domain"
    for topic in (*LOOP_SUBSCRIBERS, *subscribers):
        _wait_for_other_endpoint(probe, probe.node.get_subscriptions_info_by_topic, topic, "subscriber")
    for topic in (*LOOP_PUBLISHERS, *publishers):
        _wait_for_other_endpoint(probe, probe.node.get_publishers_info_by_topic, topic, "publisher")
    assert probe.call_trigger("/simulator/start").success


def _wait_for_other_endpoint(probe: Probe, endpoints_on: Callable[[str], list], topic: str, kind: str,
                             timeout_s: float = 30.0) -> None:
    own = probe.node.get_name()
    wait_for(lambda: any(e.node_name != own for e in endpoints_on(topic)), timeout_s,
             f"a {kind} on {topic} besides the probe")


# ------------------------------------------------------------------------------------------
# A domain nobody else uses
# ------------------------------------------------------------------------------------------

LOCK_DIR = Path(tempfile.gettempdir()) / "omniguide-dds-domains"   # conftest.py's domain locks
DOMAIN_IDS = range(1, 101)
DISCOVERY_LISTEN_S = 1.5


def foreign_nodes(domain_id: int, listen_s: float = DISCOVERY_LISTEN_S) -> list[str]:
    """The nodes another process runs on ``domain_id`` (listened for ``listen_s``)."""
    with Probe(domain_id, name="graph_test_domain_check") as probe:
        time.sleep(listen_s)
        return sorted(n for n in probe.node.get_node_names() if n != "graph_test_domain_check")


@contextmanager
def quiet_domain(preferred: int) -> Iterator[int]:
    """``preferred`` (already claimed by conftest) if no other process has nodes on it, else the
    first other domain that is both unclaimed (conftest's lock files) and quiet, claimed meanwhile.

    The lock files only keep conftest users apart; a graph started by hand or by the
    orchestrator's own random pick can sit on any domain, and would join a test's graph.
    """
    if not foreign_nodes(preferred):
        yield preferred
        return
    LOCK_DIR.mkdir(exist_ok=True)
    for offset in range(1, len(DOMAIN_IDS)):
        domain = DOMAIN_IDS[(preferred - DOMAIN_IDS[0] + offset) % len(DOMAIN_IDS)]
        with open(LOCK_DIR / f"{domain}.lock", "w") as lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue
            if foreign_nodes(domain):
                continue
            yield domain
            return
    raise AssertionError("no quiet DDS domain in 1..100")


# ------------------------------------------------------------------------------------------
# Messages
# ------------------------------------------------------------------------------------------

def stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def sim_time(probe: "Probe") -> float:
    """The stamp of the latest /sim/ground_truth the probe recorded (-1 before the first)."""
    truth = probe.received("/sim/ground_truth")
    return stamp_s(truth[-1][1]) if truth else -1.0


def diagnostic_values(messages: list[tuple[float, Any]], name_prefix: str) -> dict[str, str]:
    """The key/values of the latest DiagnosticStatus whose name starts with ``name_prefix``."""
    for _, msg in reversed(messages):
        for status in msg.status:
            if status.name.startswith(name_prefix):
                return {kv.key: kv.value for kv in status.values}
    return {}


def bag_diagnostics(out: Path, name_prefix: str) -> dict[str, str]:
    """The last /diagnostics key/values of ``name_prefix`` recorded in out/bag."""
    from omniguide_cli.bag import read_messages
    return diagnostic_values(read_messages(out / "bag", ["/diagnostics"])["/diagnostics"], name_prefix)


# ------------------------------------------------------------------------------------------
# The bridge's register socket
# ------------------------------------------------------------------------------------------

REGISTER_SOCKET_LOG = re.compile(r"register socket (\d+\.\d+\.\d+\.\d+):(\d+)")


def register_socket_from_log(log_text: str) -> tuple[str, int] | None:
    match = REGISTER_SOCKET_LOG.search(log_text)
    return (match.group(1), int(match.group(2))) if match else None


class RegisterClient:
    """A PC-side client of the bridge's TCP register protocol (frames from omniguide_core.sopc)."""

    def __init__(self, address: tuple[str, int], timeout_s: float = 5.0) -> None:
        self.sock = socket.create_connection(address, timeout=timeout_s)
        self.seq = 0

    def __enter__(self) -> "RegisterClient":
        return self

    def __exit__(self, *exc) -> None:
        self.sock.close()

    def send_raw(self, data: bytes) -> bytes:
        """Send bytes; the response frame (RESPONSE_LENGTH bytes), b'' if the server closed first."""
        self.sock.sendall(data)
        reply = b""
        while len(reply) < RESPONSE_LENGTH:
            chunk = self.sock.recv(RESPONSE_LENGTH - len(reply))
            if not chunk:
                break
            reply += chunk
        return reply

    def request(self, op: int, offset: int, value: int | None = None) -> Response:
        self.seq = (self.seq + 1) & 0xFF
        return decode_response(self.send_raw(encode_request(Request(op=op, seq=self.seq, offset=offset, value=value))))

    def read(self, offset: int) -> Response:
        return self.request(OP_READ, offset)

    def write(self, offset: int, value: int) -> Response:
        return self.request(OP_WRITE, offset, value)

    def closed_by_peer(self, timeout_s: float = 2.0) -> bool:
        self.sock.settimeout(timeout_s)
        try:
            return self.sock.recv(1) == b""
        except ConnectionResetError:
            return True
        except socket.timeout:
            return False
