"""A graph run for the benchmarks: the orchestrator's pieces (orchestrate.Graph, the supervisor's
start gate, the run's params file) plus what ``run_graph_scenario`` does not expose:

* a probe in the supervisor's rclpy node that takes, for each /sim/wheel_states and
  /sim/motor_voltage message, the middleware's timestamps (rmw message info: when the publisher
  sent it, when this process's DDS reader received it; both the system clock, so one clock for
  every process on the machine), keyed by the header stamp. The command to the simulator carries
  the stamp of the wheel state it answers, so latency = received(command k) - sent(wheel state k):
  from the sim's sample to the command arriving (at the probe, which subscribes to it exactly as
  the simulator does). Python callback scheduling in the probe does not enter;
* CPU time per node process from /proc/<pid>/stat (utime + stime), sampled every 0.2 s (or
  ``cpu_sample_s``);
* optionally (``rss_sample_s``) the resident memory of every node process, VmRSS from
  /proc/<pid>/status, with the simulated time of each sample;
* optionally (``observe``) a benchmark's own probe, on the supervisor's node or on a ProbeNode beside it.

No bag is recorded. Needs the workspace built and sourced (./omniguide bench does that).
"""
from __future__ import annotations

import os
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import _common as common  # noqa: F401  (puts src/ on sys.path)
import yaml

from omniguide_cli import orchestrate, run_params
from omniguide_cli.process_stats import cpu_seconds
from omniguide_core.scenario.files import load_scenario
from omniguide_core.scenario.schema import scenario_to_dict

CPU_SAMPLE_S = 0.2
RSS_SAMPLE_S = 10.0
RSS_SETTLE_S = 60.0      # wall seconds after the start before the RSS a run starts from is taken
PROBE_TOPICS = ("/sim/wheel_states", "/sim/motor_voltage")


@contextmanager
def executor_env(executor: str):
    """Every node the runs inside start spins ``executor`` (OMNIGUIDE_EXECUTOR); restored after."""
    from omniguide_ros.runtime import EXECUTOR_ENV
    previous = os.environ.get(EXECUTOR_ENV)
    os.environ[EXECUTOR_ENV] = executor
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(EXECUTOR_ENV, None)
        else:
            os.environ[EXECUTOR_ENV] = previous


def cpu_ms_per_period(run: dict, node: str) -> float | None:
    """A node's CPU [ms] per control period of a run: /proc's CPU over the sampled window divided
    by the periods stepped in it (window x real-time factor x rate); None without the figures."""
    cpu = run["cpu"].get(node) or {}
    if not cpu.get("cpu_s") or not run.get("real_time_factor"):
        return None
    periods = cpu["window_s"] * run["real_time_factor"] * run["rate_hz"]
    return round(1e3 * cpu["cpu_s"] / periods, 3)


def graph_ready() -> tuple[bool, str]:
    """Whether the graph's executables can be found (the workspace is built and sourced)."""
    try:
        for package, executable in orchestrate.NODE_EXECUTABLES.values():
            orchestrate.find_executable(package, executable)
    except Exception as exc:  # GraphError, ImportError of ament_index
        return False, str(exc)
    return True, ""


def finished_as_skipped(name: str, args, began_wall: float, started: str) -> bool:
    """True when the graph cannot run here; the benchmark's document is then written as skipped,
    saying why, so that a bench run on an unbuilt workspace reports instead of failing."""
    ready, why = graph_ready()
    if not ready:
        common.finish(name, args, began_wall, started, {"skipped": f"the graph is not available: {why}"},
                      f"SKIPPED: {why}")
    return not ready


def rss_mib(pid: int) -> float | None:
    """Resident memory of a process (VmRSS) [MiB], None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0   # the kernel gives kB (KiB)
    except OSError:
        pass
    return None


@dataclass
class ProcessSampler:
    """Samples ``read(pid)`` of named processes every ``interval_s`` of wall time until stopped:
    (monotonic s, ``clock()`` (None without one), value) per sample."""

    pids: dict[str, int]
    read: Callable[[int], float | None]
    interval_s: float
    clock: Callable[[], float | None] | None = None
    samples: dict[str, list[tuple[float, float | None, float]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.samples = {name: [] for name in self.pids}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            clock = self.clock() if self.clock is not None else None
            for name, pid in self.pids.items():
                value = self.read(pid)
                if value is not None:
                    self.samples[name].append((now, clock, value))
            self._stop.wait(self.interval_s)


class CpuSampler(ProcessSampler):
    """CPU seconds of named processes (utime + stime)."""

    def __init__(self, pids: dict[str, int], interval_s: float = CPU_SAMPLE_S) -> None:
        super().__init__(pids, cpu_seconds, interval_s)

    def usage(self, window: tuple[float, float]) -> dict[str, dict]:
        """CPU per process over the samples inside ``window`` (monotonic seconds)."""
        result = {}
        for name, samples in self.samples.items():
            inside = [(s[0], s[2]) for s in samples if window[0] <= s[0] <= window[1]]
            if len(inside) < 2:
                result[name] = {"cpu_percent": None, "cpu_s": None}
                continue
            (t0, c0), (t1, c1) = inside[0], inside[-1]
            result[name] = {"cpu_percent": round(100.0 * (c1 - c0) / (t1 - t0), 1), "cpu_s": round(c1 - c0, 3),
                            "window_s": round(t1 - t0, 2)}
        return result


class RssSampler(ProcessSampler):
    """Resident memory [MiB] of named processes, with the simulated time (``clock``) of each sample."""

    def __init__(self, pids: dict[str, int], clock: Callable[[], float | None] | None = None,
                 interval_s: float = RSS_SAMPLE_S) -> None:
        super().__init__(pids, rss_mib, interval_s, clock)

    def figures(self, settled_after: float) -> dict[str, dict]:
        """Per process: RSS at the first sample at or after ``settled_after`` (monotonic s: past
        the imports and the first buffers), at the last one, the peak, and the least-squares growth
        in MiB per hour of wall time and, with a clock, per simulated hour, over the samples from
        ``settled_after`` on. With a clock, the samples after the one that first saw its last value
        are left out: the run was over and the processes were shutting down (freeing memory)."""
        result = {}
        for name, samples in self.samples.items():
            clocks = [s[1] for s in samples if s[1] is not None]
            if clocks:
                last = next(i for i, s in enumerate(samples) if s[1] == clocks[-1])
                samples = samples[:last + 1]
            settled = [s for s in samples if s[0] >= settled_after]
            if not settled:
                result[name] = {"samples": 0}
                continue
            walls, values = [s[0] for s in settled], [s[2] for s in settled]
            timed = [s for s in settled if s[1] is not None]
            per_wall_s = common.slope(walls, values)
            per_sim_s = common.slope([s[1] for s in timed], [s[2] for s in timed]) if timed else None
            result[name] = {"samples": len(settled), "start_mib": round(values[0], 1), "end_mib": round(values[-1], 1),
                            "peak_mib": round(max(values), 1), "first_mib": round(samples[0][2], 1),
                            "mib_per_wall_hour": None if per_wall_s is None else round(3600.0 * per_wall_s, 2) + 0.0,
                            "mib_per_sim_hour": None if per_sim_s is None else round(3600.0 * per_sim_s, 2) + 0.0,
                            "span_wall_s": round(walls[-1] - walls[0], 1)}
        return result


class ProbeNode:
    """An rclpy node of its own in the supervisor's context, spun by a single-threaded executor in
    a thread of its own: for a probe with many messages. The supervisor's multi-threaded executor
    took ~540 us of CPU per message (raw JointState at 450/s on this 2-core machine), a
    single-threaded one ~185 us. Callbacks run one at a time. ``close()`` before the supervisor's."""

    def __init__(self, supervisor_node, name: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        context = supervisor_node.context
        self.node = rclpy.create_node(name, context=context)
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except Exception:  # shutdown races end the spin; nothing to report
            pass

    def close(self) -> None:
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._thread.join(timeout=2.0)


class SimClock:
    """The simulator's 1 Hz /diagnostics (header stamp = simulated time) against their arrival:
    the real-time factor of a run without the per-period probe."""

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        self.samples: list[tuple[float, int]] = []
        self._subscription = node.create_subscription(DiagnosticArray, "/diagnostics", self._note, 10)

    def _note(self, msg, info) -> None:
        if any(status.name.startswith("omniguide_sim") for status in msg.status):
            self.samples.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, int(info["received_timestamp"])))

    def real_time_factor(self) -> float | None:
        running = [s for s in self.samples if s[0] > 0.0]
        if len(running) < 2:
            return None
        (t0, w0), (t1, w1) = running[0], running[-1]
        return round((t1 - t0) / ((w1 - w0) * 1e-9), 3) if w1 > w0 else None


class Probe:
    """Middleware send/receive times of the loop's messages, by header stamp (first copy only)."""

    def __init__(self, node) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node = node
        self.sent: dict[str, dict[int, int]] = {topic: {} for topic in PROBE_TOPICS}
        self.received: dict[str, dict[int, int]] = {topic: {} for topic in PROBE_TOPICS}
        self.compute_us: list[float] = []
        self.controller_missed: int | None = None
        self._subscriptions = [node.create_subscription(JointState, topic, self._note(topic), qos)
                               for topic in PROBE_TOPICS]
        self._subscriptions.append(node.create_subscription(JointState, "/controller/state", self._state, qos))

    def _note(self, topic: str):
        sent, received = self.sent[topic], self.received[topic]

        def callback(msg, info) -> None:
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if stamp not in received:
                received[stamp] = int(info["received_timestamp"])
                sent[stamp] = int(info["source_timestamp"])
        return callback

    def _state(self, msg) -> None:
        values = dict(zip(msg.name, msg.position))
        if "compute_us" in values:
            self.compute_us.append(values["compute_us"])
        if "missed_periods" in values:
            self.controller_missed = int(values["missed_periods"])

    def matched(self) -> bool:
        return all(self.node.count_publishers(topic) > 0 for topic in PROBE_TOPICS)


def loop_figures(probe: Probe, rate_hz: float, mode: str) -> dict:
    """Latency, achieved rates and missed periods from the middleware timestamps.

    The simulator stamps every period, so a gap in the wheel-state stamps the probe holds is a
    message the PROBE lost (its Python executor fell behind), not a missed period: such periods
    are counted in ``probe_lost`` and left out. Missed periods, among the periods the probe saw:
    never answered, plus (realtime only: lockstep waits for the answer) answered after the
    simulator had sent the next period, so applied a period late."""
    state_sent = probe.sent["/sim/wheel_states"]
    command_received = probe.received["/sim/motor_voltage"]
    stamps = sorted(state_sent)
    if len(stamps) < 3:
        return {"periods": len(stamps)}
    period_ns = 1e9 / rate_hz
    expected = int(round((stamps[-1] - stamps[0]) / period_ns)) + 1
    latencies, late, unanswered = [], 0, 0
    for i, stamp in enumerate(stamps):
        answer = command_received.get(stamp)
        if answer is None:
            unanswered += 1
            continue
        latencies.append((answer - state_sent[stamp]) * 1e-9)
        next_is_adjacent = i + 1 < len(stamps) and stamps[i + 1] - stamp < 1.5 * period_ns
        if mode == "realtime" and next_is_adjacent and answer > state_sent[stamps[i + 1]]:
            late += 1
    wall_span = (state_sent[stamps[-1]] - state_sent[stamps[0]]) * 1e-9
    sim_span = (stamps[-1] - stamps[0]) * 1e-9
    return {"periods": expected, "seen_by_probe": len(stamps), "probe_lost": expected - len(stamps),
            "answered": len(latencies), "unanswered": unanswered, "late": late,
            "missed_periods": unanswered + late,
            "latency_ms": common.percentiles(latencies, 1e3),
            "sim_rate_hz": round((expected - 1) / wall_span, 1) if wall_span > 0 else None,
            "command_rate_hz": round(len(command_received) / wall_span, 1) if wall_span > 0 else None,
            "real_time_factor": round(sim_span / wall_span, 3) if wall_span > 0 else None,
            "controller_compute_us": common.percentiles(probe.compute_us),
            "controller_missed_periods": probe.controller_missed}


def run(scenario_name: str, overrides: list[str], out: Path, mode: str, wall_limit_s: float,
        probe: bool = True, log=print, cpu_sample_s: float = CPU_SAMPLE_S, rss_sample_s: float | None = None,
        observe: Callable[[Any, dict], Any] | None = None,
        on_start: Callable[[dict[str, int]], Any] | None = None) -> dict:
    """One run of the graph; returns loop figures (with ``probe``), CPU per node and wall times.

    ``rss_sample_s``: also the resident memory of every process (``rss``: RssSampler.figures,
    settled 60 s after the start). ``observe(node, node_params)``: called with the supervisor's
    rclpy node and the run's parameters before the graph starts; it returns a probe whose
    ``results()`` (a JSON-ready dict, called after the run) goes into ``observed``, and whose
    ``sim_time()``, if it has one, stamps the RSS samples, and whose ``close()``, if it has one,
    is called after the graph has stopped and before the supervisor closes. ``on_start(pids)``:
    called with the node processes' pids as the simulation starts (a profiler attaches then). The
    per-period loop probe keeps every stamp: leave it off (``probe=False``) on long runs."""
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(scenario_name, overrides)
    scenario_file = out / "scenario.yaml"
    scenario_file.write_text(yaml.safe_dump(scenario_to_dict(scenario), sort_keys=False))
    params_file = out / "params.yaml"
    node_params = run_params.build_run_params(scenario, scenario_file, mode)
    if mode == "lockstep":
        run_params.relax_watchdog_for_lockstep(node_params)
    run_params.write_params_file(params_file, node_params)
    env, _domain_lock = orchestrate.private_ros_env()   # the lock holds the domain id for this run
    graph = orchestrate.Graph(out, params_file, env, nodes=orchestrate.started_nodes(node_params))
    supervisor = orchestrate.start_gate(env, list(graph.nodes), recorded=False, watch_clock=False)
    the_probe = Probe(supervisor.node) if probe else None
    observer = observe(supervisor.node, node_params) if observe is not None else None
    sim_clock = SimClock(supervisor.node)
    sampler = rss = None
    began = time.monotonic()
    result: dict = {"scenario": scenario.name, "overrides": list(overrides), "mode": mode,
                    "rate_hz": scenario.controller_gains().rate_hz, "duration_s": scenario.duration_s,
                    "sim_duration_s": node_params["simulator"]["duration_s"], "domain_id": env["ROS_DOMAIN_ID"]}
    try:
        graph.start()
        supervisor.wait_for_nodes(timeout=orchestrate.STARTUP_TIMEOUT_S, check=graph.handle_deaths)
        while the_probe is not None and not the_probe.matched():
            graph.handle_deaths()
            if time.monotonic() - began > orchestrate.STARTUP_TIMEOUT_S:
                raise TimeoutError("probe not matched to the loop's publishers")
            time.sleep(0.05)
        pids = {name: node.process.pid for name, node in graph.nodes.items()}
        pids["orchestrator+probe" if probe or observer is not None else "orchestrator"] = os.getpid()
        sampler = CpuSampler(pids, cpu_sample_s)
        sampler.start()
        if rss_sample_s is not None:
            rss = RssSampler(pids, getattr(observer, "sim_time", None), rss_sample_s)
            rss.start()
        result["startup_s"] = round(time.monotonic() - began, 2)
        run_began = time.monotonic()
        if on_start is not None:
            on_start({name: node.process.pid for name, node in graph.nodes.items()})
        supervisor.start_simulation()
        sim = graph.nodes["simulator"]
        while sim.process.poll() is None:
            graph.handle_deaths(expected={"simulator"})
            if time.monotonic() - run_began > wall_limit_s:
                result["timed_out"] = True
                log(f"[bench] {scenario.name}: wall limit {wall_limit_s:g} s reached, stopping the graph")
                break
            time.sleep(0.05)
        run_ended = time.monotonic()
        result["run_wall_s"] = round(run_ended - run_began, 2)
        result["sim_exit_code"] = sim.process.poll()
    finally:
        for running in (sampler, rss):
            if running is not None:
                running.stop()
        supervisor.settle(0.3)
        graph.stop()
        if hasattr(observer, "close"):
            observer.close()
        supervisor.close()
    # the simulator waits start_delay_s before its first period: leave that out of the CPU window
    window = (run_began + 0.6, run_ended)
    result["cpu"] = sampler.usage(window) if sampler is not None else {}
    result["real_time_factor"] = sim_clock.real_time_factor()
    if the_probe is not None:
        result["loop"] = loop_figures(the_probe, result["rate_hz"], mode)
    if rss is not None:
        result["rss"] = rss.figures(run_began + RSS_SETTLE_S)
    if observer is not None:
        result["observed"] = observer.results()
    return result
