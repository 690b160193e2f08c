"""loop: the graph's control loop, measured from outside the nodes.

* Latency: from the simulator's /sim/wheel_states sample of period k to the /sim/motor_voltage
  command for period k (the same header stamp), both as a probe in the orchestrator sees them on
  one clock (benchmarks/_graph.py). One Python callback hop on each end is included.
* Realtime mode at controller.rate_hz = 100, 200, 500, 1000 Hz (the simulator's period follows
  the control rate): the achieved simulator and command rates, and missed periods = periods
  never answered + answers that arrived after the next period had started (applied a period
  late), among the periods the probe saw (the probe, Python in the orchestrator, loses messages
  itself when it falls behind; those are counted apart and left out).
* Lockstep: the whole graph's real-time factor (simulated seconds per wall second), no bag.

Scenario: experiment_line (adaptive law, odom feedback, 24 V), cut to a short run.
"""
from __future__ import annotations

import time
from pathlib import Path

import _common as common
import _graph

SCENARIO = "experiment_line"
ODOM = "controller.feedback=odom"   # the loop alone: fused (the default) adds localization and its initialization
RATES_HZ = (100, 200, 500, 1000)
GRAPH_STARTUP_S = 8.0          # start, discovery, stop of one graph run (idle 2-core machine)


def main() -> None:
    args = common.arguments(__doc__.splitlines()[0])
    began, started = time.monotonic(), common.now_iso()
    out = Path(args.json).parent / "loop_runs" if args.json else Path("/tmp/omniguide_bench/loop_runs")
    if _graph.finished_as_skipped("loop", args, began, started):
        return
    rates = (100,) if args.quick else RATES_HZ
    duration = 4.0 if args.quick else 10.0
    realtime, skipped = [], []
    deadline = common.Deadline(args.budget_s)
    lock_duration = 6.0 if args.quick else 20.0
    lockstep_reserve = lock_duration / 1.2 + GRAPH_STARTUP_S
    for rate in rates:
        if not deadline.allows(duration + GRAPH_STARTUP_S + lockstep_reserve):
            skipped.append(f"realtime {rate} Hz")
            continue
        overrides = [f"duration_s={duration}", "transient_s=1.0", f"controller.rate_hz={rate}", ODOM]
        run = _graph.run(SCENARIO, overrides, out / f"realtime_{rate}hz", "realtime", wall_limit_s=3 * duration + 10)
        realtime.append(run)
        loop = run.get("loop", {})
        print(f"[bench] realtime {rate} Hz: latency p50 {loop.get('latency_ms', {}).get('p50')} ms, "
              f"sim {loop.get('sim_rate_hz')} Hz, missed {loop.get('missed_periods')}", flush=True)
    lockstep = _graph.run(SCENARIO, [f"duration_s={lock_duration}", "transient_s=1.0", ODOM], out / "lockstep_100hz",
                          "lockstep", wall_limit_s=10 * lock_duration)
    results = {"scenario": SCENARIO, "realtime": realtime, "lockstep": lockstep, "skipped_for_time": skipped}
    lock_loop = lockstep.get("loop", {})
    if not realtime:
        common.finish("loop", args, began, started, results,
                      f"realtime not run (time budget); lockstep real-time factor {lock_loop.get('real_time_factor')}")
        return
    first = realtime[0]["loop"]
    fastest = realtime[-1]["loop"]
    summary = (f"realtime {realtime[0]['rate_hz']:g} Hz: latency p50 {first['latency_ms']['p50']:.2f} ms "
               f"p99 {first['latency_ms']['p99']:.2f} ms, missed {first['missed_periods']}; "
               f"{realtime[-1]['rate_hz']:g} Hz: achieved {fastest['sim_rate_hz']} Hz, missed {fastest['missed_periods']} "
               f"of {fastest['periods']}; lockstep real-time factor {lock_loop.get('real_time_factor')}")
    common.finish("loop", args, began, started, results, summary)


def render(document: dict) -> str:
    r = document["results"]
    if "skipped" in r:
        return f"Not measured: {r['skipped']}."
    rows = []
    for run in r["realtime"]:
        loop = run["loop"]
        lat = loop["latency_ms"]
        rows.append([f"{run['rate_hz']:g}", loop["sim_rate_hz"], loop["command_rate_hz"], lat["p50"], lat["p99"],
                     lat["max"], f"{loop['missed_periods']} / {loop['periods']}",
                     f"{loop['unanswered']} / {loop['late']}", loop["probe_lost"], loop["real_time_factor"]])
    lock = r["lockstep"]
    lock_loop = lock["loop"]
    lines = [
        f"Scenario {r['scenario']} (adaptive, odom feedback), realtime mode, {r['realtime'][0]['duration_s']:g} s "
        "per rate; latency = /sim/wheel_states of period k to /sim/motor_voltage of period k, both seen by a probe "
        "in the orchestrator.",
        "",
        common.table(["control rate [Hz]", "sim achieved [Hz]", "commands [Hz]", "latency p50 [ms]",
                      "p99 [ms]", "max [ms]", "missed / periods", "unanswered / late", "lost by the probe",
                      "real-time factor"],
                     rows),
        "",
        _verdict(r["realtime"]),
        "",
        *([f"**Not run (time budget)**: {', '.join(r['skipped_for_time'])}.", ""] if r.get("skipped_for_time") else []),
        (f"Lockstep ({lock['duration_s']:g} s simulated, no bag): real-time factor {lock_loop['real_time_factor']} "
         f"(simulated seconds per wall second), loop latency p50 {lock_loop['latency_ms']['p50']:.2f} ms; the "
         f"controller's own step took {lock_loop['controller_compute_us'].get('p50')} us at the median "
         f"(compute_us on /controller/state). The startup of the graph took {lock['startup_s']:g} s."),
    ]
    return "\n".join(lines)


def _verdict(runs: list[dict]) -> str:
    parts = []
    for run in runs:
        loop = run["loop"]
        rate = run["rate_hz"]
        period_ms = 1e3 / rate
        achieved = loop["sim_rate_hz"] or 0.0
        ok = loop["missed_periods"] == 0 and achieved >= 0.98 * rate
        periods = loop["latency_ms"]["p99"] / period_ms
        share = f"{periods:.0%} of a period" if periods < 2 else f"{periods:.0f} periods"
        parts.append(f"{rate:g} Hz {'holds' if ok else 'does NOT hold'} (achieved {achieved:g} Hz, "
                     f"{loop['missed_periods']} missed, p99 latency {loop['latency_ms']['p99']:.2f} ms = {share})")
    return "Verdict: " + "; ".join(parts) + "."


def behind(document: dict) -> list[str]:
    r = document["results"]
    if "skipped" in r:
        return [f"not measured: {r['skipped']}"]
    items = []
    for run in r["realtime"]:
        loop = run["loop"]
        rate = run["rate_hz"]
        if loop["missed_periods"] or (loop["sim_rate_hz"] or 0.0) < 0.98 * rate:
            items.append(f"realtime at {rate:g} Hz is not held: the simulator achieved {loop['sim_rate_hz']} Hz and "
                         f"{loop['missed_periods']} of {loop['periods']} periods were missed (unanswered "
                         f"{loop['unanswered']}, answered after the next period began {loop['late']}); "
                         f"latency p99 {loop['latency_ms'].get('p99')} ms")
    items += [f"not measured: {case} (time budget)" for case in r.get("skipped_for_time", [])]
    lock = r["lockstep"]["loop"]
    if (lock.get("real_time_factor") or 0.0) < 1.0:
        items.append(f"the lockstep graph runs slower than real time (factor {lock['real_time_factor']})")
    return items

if __name__ == "__main__":
    main()
