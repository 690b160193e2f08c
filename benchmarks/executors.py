"""executors: the loop nodes on rclpy's SingleThreadedExecutor against rclpy.experimental.EventsExecutor.

The same graph, old and new, in one run on one machine (issue 15): OMNIGUIDE_EXECUTOR=single or
events for every node process. Lockstep: experiment_line on dead reckoning, no bag, in pairs whose
order alternates (single, events, events, single, ...) so a change of the machine's load hits both;
per run the real-time factor and each loop node's CPU per simulated control period (utime + stime
from /proc over the run, divided by the periods stepped meanwhile). Realtime at 200 Hz: the missed
periods and the loop latency the orchestrator's probe sees (benchmarks/_graph.py). The figure is
the median per executor and the ratio events / single.
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path

import _common as common
import _graph

SCENARIO = "experiment_line"
ODOM = "controller.feedback=odom"
EXECUTORS = ("single", "events")
LOOP_NODES = ("simulator", "bridge", "controller")
DEFAULT_DURATION_S = 20.0
QUICK_DURATION_S = 6.0
DEFAULT_PAIRS = 2
QUICK_PAIRS = 1
REALTIME_RATE_HZ = 200
REALTIME_S = 10.0


def lockstep_run(executor: str, duration_s: float, out: Path) -> dict:
    with _graph.executor_env(executor):
        run = _graph.run(SCENARIO, [f"duration_s={duration_s:g}", "transient_s=1.0", ODOM], out, "lockstep",
                         wall_limit_s=20 * duration_s + 60, probe=False)
    row = {"executor": executor, "rtf": run["real_time_factor"], "run_wall_s": run["run_wall_s"],
           "cpu_ms_per_period": {node: _graph.cpu_ms_per_period(run, node) for node in LOOP_NODES}}
    print(f"[bench] executors: lockstep {row}", flush=True)
    return row


def realtime_run(executor: str, seconds: float, out: Path) -> dict:
    with _graph.executor_env(executor):
        run = _graph.run(SCENARIO, [f"duration_s={seconds:g}", "transient_s=1.0",
                                    f"controller.rate_hz={REALTIME_RATE_HZ}", ODOM], out, "realtime",
                         wall_limit_s=3 * seconds + 30)
    loop = run.get("loop", {})
    row = {"executor": executor, "rate_hz": REALTIME_RATE_HZ, "sim_rate_hz": loop.get("sim_rate_hz"),
           "missed_periods": loop.get("missed_periods"), "periods": loop.get("periods"),
           "latency_ms": loop.get("latency_ms"),
           "cpu_ms_per_period": {node: _graph.cpu_ms_per_period(run, node) for node in LOOP_NODES}}
    print(f"[bench] executors: realtime {REALTIME_RATE_HZ} Hz {row['executor']}: missed {row['missed_periods']} "
          f"of {row['periods']}, latency {row['latency_ms']}", flush=True)
    return row


def medians(rows: list[dict]) -> dict:
    by = {}
    for executor in EXECUTORS:
        mine = [r for r in rows if r["executor"] == executor]
        by[executor] = {"rtf": round(statistics.median(r["rtf"] for r in mine), 3),
                        "cpu_ms_per_period": {n: round(statistics.median(r["cpu_ms_per_period"][n] for r in mine), 3)
                                              for n in LOOP_NODES}}
    by["ratio_events_over_single"] = {
        "rtf": round(by["events"]["rtf"] / by["single"]["rtf"], 3),
        "cpu_ms_per_period": {n: round(by["events"]["cpu_ms_per_period"][n] / by["single"]["cpu_ms_per_period"][n], 3)
                              for n in LOOP_NODES}}
    return by


def main() -> None:
    args = common.arguments(__doc__.splitlines()[0], lambda p: p.add_argument("--duration", type=float, default=None))
    began, started = time.monotonic(), common.now_iso()
    if _graph.finished_as_skipped("executors", args, began, started):
        return
    duration = args.duration or (QUICK_DURATION_S if args.quick else DEFAULT_DURATION_S)
    pairs = QUICK_PAIRS if args.quick else DEFAULT_PAIRS
    out = Path(args.json).parent / "executors_runs" if args.json else Path("/tmp/omniguide_bench/executors_runs")
    rows = []
    for pair in range(pairs):
        order = EXECUTORS if pair % 2 == 0 else EXECUTORS[::-1]
        rows += [lockstep_run(e, duration, out / f"lockstep_{pair}_{e}") for e in order]
    realtime = [realtime_run(e, REALTIME_S, out / f"realtime_{e}") for e in EXECUTORS]
    results = {"scenario": SCENARIO, "duration_s": duration, "pairs": pairs, "lockstep": rows,
               "median": medians(rows), "realtime": realtime}
    common.finish("executors", args, began, started, results, summary_of(results))


def summary_of(results: dict) -> str:
    m, realtime = results["median"], results["realtime"]
    return (f"lockstep rtf single {m['single']['rtf']} events {m['events']['rtf']} "
               f"(x{m['ratio_events_over_single']['rtf']}); CPU per period events/single "
               + ", ".join(f"{n} x{m['ratio_events_over_single']['cpu_ms_per_period'][n]}" for n in LOOP_NODES)
               + "; realtime 200 Hz missed " + ", ".join(f"{r['executor']} {r['missed_periods']}/{r['periods']}"
                                                         for r in realtime))


def render(document: dict) -> str:
    r = document["results"]
    m = r["median"]
    lines = [f"{r['scenario']} on dead reckoning, lockstep {r['duration_s']:g} s, no bag, {r['pairs']} pair(s) of runs "
             "in alternating order; medians:", "",
             "| executor | real-time factor | simulator ms/period | bridge ms/period | controller ms/period |",
             "|---|---|---|---|---|"]
    for executor in EXECUTORS:
        cpu = m[executor]["cpu_ms_per_period"]
        lines.append(f"| {executor} | {m[executor]['rtf']} | {cpu['simulator']} | {cpu['bridge']} | {cpu['controller']} |")
    ratio = m["ratio_events_over_single"]
    lines.append(f"| events / single | x{ratio['rtf']} | x{ratio['cpu_ms_per_period']['simulator']} | "
                 f"x{ratio['cpu_ms_per_period']['bridge']} | x{ratio['cpu_ms_per_period']['controller']} |")
    lines += ["", f"Realtime at {REALTIME_RATE_HZ} Hz, {REALTIME_S:g} s:", "",
              "| executor | sim achieved [Hz] | missed / periods | latency p50 [ms] | p99 [ms] |", "|---|---|---|---|---|"]
    for row in r["realtime"]:
        lat = row.get("latency_ms") or {}
        lines.append(f"| {row['executor']} | {row['sim_rate_hz']} | {row['missed_periods']} / {row['periods']} | "
                     f"{lat.get('p50')} | {lat.get('p99')} |")
    return "\n".join(lines)


def behind(document: dict) -> list[str]:
    m = document["results"]["median"]
    items = [f"{n}: {m['events']['cpu_ms_per_period'][n]} ms of CPU per 100 Hz period on the EventsExecutor "
             "(issue 15's target: 0.5)" for n in LOOP_NODES if (m["events"]["cpu_ms_per_period"][n] or 0) > 0.5]
    return items


if __name__ == "__main__":
    main()
