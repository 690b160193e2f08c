"""loop_profile: where a loop node's CPU goes in a period, by py-spy samples, on either executor.

Issue 15's "measure first": experiment_line on dead reckoning in lockstep (no bag), once per
executor (OMNIGUIDE_EXECUTOR single, then events, in one run on one machine). py-spy (a sampling
profiler, ``--nonblocking``: the node is never paused) attaches to the simulator, the bridge and
the controller as the simulation starts and samples their Python stacks until they exit; idle
samples (a thread blocked in a system call) are left out by py-spy, so the samples are where the
process was running or waiting for a core. Each sample goes to one share, by its frames:

* diagnostics: under a ``publish_diagnostics``; /clock: under rclpy's time_source (every node's
  use_sim_time subscription);
* publish: in rclpy's ``Publisher.publish`` (serialization and the DDS write);
* core physics: in ``omniguide_core.platform.pybullet_plant``; core other: the rest of
  ``omniguide_core`` (QEP, dead reckoning, the control law...);
* convert + validate: ``omniguide_ros`` (message to array, stamp and finiteness checks, message
  construction);
* node code: the node's own module (its callbacks' glue);
* executor take + dispatch: rclpy's executor below a callback's call (taking the message,
  deserializing it); executor wait set: the rest of rclpy's executor (building and waiting on
  the wait set); executor, native: the EventsExecutor's C++ (all of that, not told apart);
* other: whatever is left (threads of rclpy's signal handling, the interpreter's exit).

A share times the node's CPU per control period (utime + stime from /proc over the run, the
periods it stepped meanwhile) gives milliseconds per period. On a loaded machine a runnable
thread waiting for a core is sampled too: the shares stay meaningful, the CPU figure is /proc's.
"""
from __future__ import annotations

import shutil
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import _common as common
import _graph

SCENARIO = "experiment_line"
ODOM = "controller.feedback=odom"
EXECUTORS = ("single", "events")
LOOP_NODES = ("simulator", "bridge", "controller")
DEFAULT_DURATION_S = 20.0
QUICK_DURATION_S = 6.0
SAMPLE_RATE_HZ = 250
SHARES = ("executor wait set", "executor take + dispatch", "executor, native", "/clock", "convert + validate", "node code",
          "core physics", "core other", "publish", "diagnostics", "other")
NODE_MODULES = {"simulator": "omniguide_sim/", "bridge": "omniguide_fpga_bridge/", "controller": "omniguide_control/"}


def py_spy() -> str | None:
    """The py-spy beside this interpreter (the workspace's venv), or on PATH."""
    import sys
    beside = Path(sys.executable).parent / "py-spy"
    return str(beside) if beside.exists() else shutil.which("py-spy")


class Profilers:
    """One ``py-spy record`` per loop node, raw (collapsed) stacks to ``out/<node>.txt``."""

    def __init__(self, out: Path, nodes=LOOP_NODES) -> None:
        self.out, self.nodes = out, nodes
        self.processes: dict[str, subprocess.Popen] = {}

    def __call__(self, pids: dict[str, int]) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        for node in self.nodes:
            self.processes[node] = subprocess.Popen(
                [py_spy(), "record", "--pid", str(pids[node]), "--rate", str(SAMPLE_RATE_HZ), "--format", "raw",
                 "--nonblocking", "-o", str(self.out / f"{node}.txt")],
                stdout=subprocess.DEVNULL, stderr=open(self.out / f"{node}.err", "w"))
        time.sleep(1.0)     # attached before the first period (the simulator waits start_delay_s)

    def finish(self, timeout_s: float = 30.0) -> dict[str, Path]:
        """Each py-spy ends when its process does; one still running is stopped (it writes on SIGINT)."""
        for process in self.processes.values():
            try:
                process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                process.send_signal(signal.SIGINT)
                process.wait(timeout=timeout_s)
        return {node: self.out / f"{node}.txt" for node in self.processes}


def share_of(frames: list[str], node: str, executor_name: str) -> str:
    """The share a sample belongs to, from its frames (root first), as the module docstring says."""
    text = ";".join(frames)
    if "publish_diagnostics" in text:
        return "diagnostics"
    if "rclpy/time_source.py" in text:
        return "/clock"
    if "Publisher.publish (rclpy/publisher.py" in text:
        return "publish"
    if "omniguide_core/platform/pybullet_plant.py" in text:
        return "core physics"
    if "omniguide_core/" in text:
        return "core other"
    if any("omniguide_ros/" in f and "omniguide_ros/runtime.py" not in f for f in frames):
        return "convert + validate"      # the runtime (its spin) is below every sample: not this
    if NODE_MODULES[node] in text:
        return "node code"
    executor = [i for i, f in enumerate(frames) if "rclpy/executors.py" in f or "rclpy/experimental" in f]
    if executor:
        below = ";".join(frames[executor[0]:])
        return "executor take + dispatch" if ("_take" in below or "handler" in below or "take_message" in below) \
            else "executor wait set"
    if frames and "omniguide_ros/runtime.py" in frames[-1]:
        # In the runtime's spin call and no Python below: the EventsExecutor's C++ (wait, take,
        # deserialize, dispatch); on the SingleThreadedExecutor, the spin loop's own line.
        return "executor, native" if executor_name == "events" else "executor wait set"
    return "other"


def read_profile(path: Path, node: str, executor_name: str, n_leaves: int = 8) -> tuple[Counter, list]:
    """Samples per share from py-spy's raw output (one 'frame;frame;... count' line per stack), and
    the functions most samples ended in (the leaf frame), for the reader of the JSON."""
    shares: Counter = Counter()
    leaves: Counter = Counter()
    if not path.exists():
        return shares, []
    for line in path.read_text(errors="replace").splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        frames = stack.split(";")
        shares[share_of(frames, node, executor_name)] += int(count)
        leaves[frames[-1]] += int(count)
    return shares, leaves.most_common(n_leaves)


def profiled_run(executor: str, duration_s: float, out: Path) -> dict:
    profilers = Profilers(out / "py-spy")
    with _graph.executor_env(executor):
        run = _graph.run(SCENARIO, [f"duration_s={duration_s:g}", "transient_s=1.0", ODOM], out / "graph",
                         "lockstep", wall_limit_s=20 * duration_s + 60, probe=False, on_start=profilers)
    files = profilers.finish()
    row = {"executor": executor, "rtf": run["real_time_factor"], "run_wall_s": run["run_wall_s"], "nodes": {}}
    for node, path in files.items():
        cpu_ms = _graph.cpu_ms_per_period(run, node)
        samples, leaves = read_profile(path, node, executor)
        total = sum(samples.values())
        row["nodes"][node] = {
            "samples": total, "cpu_ms_per_period": cpu_ms,
            "share_percent": {s: round(100.0 * samples[s] / total, 1) for s in SHARES} if total else {},
            "ms_per_period": ({s: round(cpu_ms * samples[s] / total, 3) for s in SHARES}
                              if total and cpu_ms is not None else {}),
            "top_leaves": leaves}
    print(f"[bench] loop_profile: {executor}: rtf {row['rtf']}, " + ", ".join(
        f"{n} {v['cpu_ms_per_period']} ms/period ({v['samples']} samples)" for n, v in row["nodes"].items()),
        flush=True)
    return row


def main() -> None:
    args = common.arguments(__doc__.splitlines()[0], lambda p: p.add_argument("--duration", type=float, default=None))
    began, started = time.monotonic(), common.now_iso()
    if _graph.finished_as_skipped("loop_profile", args, began, started):
        return
    if py_spy() is None:
        common.finish("loop_profile", args, began, started, {"skipped": "py-spy is not installed"},
                      "SKIPPED: py-spy is not installed")
        return
    duration = args.duration or (QUICK_DURATION_S if args.quick else DEFAULT_DURATION_S)
    out = Path(args.json).parent / "loop_profile_runs" if args.json else Path("/tmp/omniguide_bench/loop_profile_runs")
    rows = [profiled_run(e, duration, out / e) for e in EXECUTORS]
    results = {"scenario": SCENARIO, "duration_s": duration, "sample_rate_hz": SAMPLE_RATE_HZ, "runs": rows}
    common.finish("loop_profile", args, began, started, results, summary_of(results))


def summary_of(results: dict) -> str:
    parts = []
    for row in results["runs"]:
        for node, v in row["nodes"].items():
            shares = v["share_percent"]
            biggest = sorted(shares, key=shares.get, reverse=True)[:2]
            parts.append(f"{row['executor']} {node} {v['cpu_ms_per_period']} ms: "
                         + ", ".join(f"{s} {shares[s]}%" for s in biggest))
    return "; ".join(parts)


def render(document: dict) -> str:
    r = document["results"]
    lines = [f"{r['scenario']} on dead reckoning, lockstep {r['duration_s']:g} s, no bag; py-spy at "
             f"{r['sample_rate_hz']} Hz on each loop node; ms of CPU per 100 Hz period by share "
             "(the node's /proc CPU per period times its share of the samples):", "",
             "| executor | node | CPU ms/period | " + " | ".join(SHARES) + " |",
             "|---|---|---|" + "---|" * len(SHARES)]
    for row in r["runs"]:
        for node, v in row["nodes"].items():
            ms = v["ms_per_period"]
            lines.append(f"| {row['executor']} | {node} | {v['cpu_ms_per_period']} | "
                         + " | ".join(f"{ms.get(s, '')} ({v['share_percent'].get(s, '')} %)" for s in SHARES) + " |")
    return "\n".join(lines)


def behind(document: dict) -> list[str]:
    return [f"{row['executor']} {node}: {v['cpu_ms_per_period']} ms of CPU per period (issue 15's target: 0.5), "
            f"{v['ms_per_period'].get('core physics', 0) + v['ms_per_period'].get('core other', 0):.3f} ms of it the core"
            for row in document["results"]["runs"] for node, v in row["nodes"].items()
            if (v["cpu_ms_per_period"] or 0) > 0.5]


if __name__ == "__main__":
    main()
