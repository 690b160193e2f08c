"""fleet: what a robot of a fleet costs, and how far one infrastructure host scales.

Three lockstep runs of ``experiment_line`` on fused feedback (the ZigBee initialization first),
robot 2 on a line of its own (``scenario run --robots``, omniguide_cli.fleet): one robot, two
robots at the scenario's 5 readings per second per reader, and two robots at 20. Each node's CPU
time (user + system, /proc) is read while it runs; per robot they are divided by its simulated
seconds. The emulator's, the localizer's and the EKF's CPU time are then split into a cost per
control period (ground truth in, wheel states in) and a cost per reading, from the two fleets that
differ only in the reading rate (a least-squares line through their points, one per node and
robot). From those costs: how many robots one core of an infrastructure host serves in real time
with the ZigBee side of every robot on it (emulator, localizer, EKF, as ``--hosts robot,infra``
places them), for a number of readers and a reading rate. Lockstep CPU time includes the lockstep
handshakes a real-time run does not have, so the estimate is on the safe side.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import _common as common
import numpy as np

from omniguide_cli import fleet, orchestrate

SCENARIO = "experiment_line"
DEFAULT_DURATION_S = 20.0
QUICK_DURATION_S = 4.0
ROBOT_2_ELSEWHERE = ["2:initial_pose=[1.0,3.0,0.0]", "2:trajectory.start=[1.0,3.0]"]
CONTROL_RATE_HZ = 100.0
INFRA_NODES = ("localizer", "ekf")
SCALE_READERS = (3, 10, 30)
SCALE_RATES_HZ = (5.0, 20.0)


def one_fleet(out: Path, robots: int, duration_s: float, rate_hz: float) -> dict:
    overrides = [f"duration_s={duration_s:g}", "transient_s=1", f"zigbee.rate_hz={rate_hz:g}"]
    began = time.monotonic()
    metrics = fleet.run_fleet(SCENARIO, out, robots, overrides, ROBOT_2_ELSEWHERE[:2 * (robots >= 2)])
    readings = metrics["readings_by_tag"]
    row = {"robots": robots, "rate_hz": rate_hz, "wall_s": round(time.monotonic() - began, 1),
           "readings_by_tag": readings, "emulator_cpu_s": metrics["cost"]["zigbee_emulator_cpu_s"],
           "per_robot": {}}
    for name, cost in metrics["cost"]["per_robot"].items():
        summary = metrics["per_robot"][name]
        row["per_robot"][name] = {
            "sim_s": cost["sim_s"], "wall_s": cost["wall_s"], "cpu_s": cost["cpu_s"],
            "cpu_s_per_sim_s": cost["cpu_s_per_sim_s"], "cpu_s_by_node": cost["cpu_s_by_node"],
            "fused_rms_cm": (summary.get("localization") or {}).get("fused_rms_cm"),
            "tracking_rms_cm": (summary.get("tracking") or {}).get("rms_cm"),
            "lost_messages": summary["bag"]["lost_messages"]}
    for sub in out.glob("robot_*/bag"):
        import shutil
        shutil.rmtree(sub, ignore_errors=True)
    return row


def split_costs(rows: list[dict]) -> dict:
    """Per node of the ZigBee side: CPU seconds per simulated second of one robot as a line in the
    readings per simulated second of that robot's tag (least squares over every robot of every
    fleet of two; the emulator's time shared equally by its robots): the intercept is the per-period work
    (100 Hz of wheel states, ground truth, /clock), the slope the cost of one reading."""
    points: dict[str, list[tuple[float, float]]] = {name: [] for name in (*INFRA_NODES, "zigbee_emulator")}
    for row in rows:
        if row["robots"] < 2:
            continue   # alone, a robot's nodes contend less for the 2 cores: not the fleets' line
        for k, (_name, robot) in enumerate(sorted(row["per_robot"].items())):
            readings_per_s = float(row["readings_by_tag"].get(str(k), 0)) / robot["sim_s"]
            for node in INFRA_NODES:
                points[node].append((readings_per_s, robot["cpu_s_by_node"][node] / robot["sim_s"]))
            points["zigbee_emulator"].append((readings_per_s, row["emulator_cpu_s"] / row["robots"] / robot["sim_s"]))
    costs = {}
    for node, samples in points.items():
        x = np.array([[1.0, q] for q, _ in samples])
        y = np.array([c for _, c in samples])
        (base, per_reading), *_ = np.linalg.lstsq(x, y, rcond=None)
        costs[node] = {"cpu_s_per_sim_s": round(float(base), 4), "us_per_reading": round(float(per_reading) * 1e6, 1),
                       "points": len(samples)}
    return costs


def robots_per_core(costs: dict, readers: int, rate_hz: float) -> float:
    """Robots whose ZigBee side (their tag in the emulator, their localizer and EKF) one core runs in
    real time: one core is one CPU second per second."""
    per_robot = sum(cost["cpu_s_per_sim_s"] + max(cost["us_per_reading"], 0.0) * 1e-6 * readers * rate_hz
                    for cost in costs.values())
    return 1.0 / per_robot


def main() -> None:
    began, started = time.monotonic(), common.now_iso()
    args = common.arguments(__doc__.splitlines()[0], lambda p: (
        p.add_argument("--duration", type=float, default=None, help="simulated seconds after the initialization")))
    duration = args.duration or (QUICK_DURATION_S if args.quick else DEFAULT_DURATION_S)
    if not orchestrate.graph_available():
        common.finish("fleet", args, began, started, {"skipped": "the graph is not available"}, "SKIPPED")
        return
    out = common.REPO / "runs" / "bench" / "fleet"
    rows = []
    for robots, rate in ((1, 5.0), (2, 5.0), (2, 20.0)):
        row = one_fleet(out / f"{robots}_robots_{rate:g}hz", robots, duration, rate)
        rows.append(row)
        print(f"[fleet] {json.dumps(row)}", flush=True)
    costs = split_costs(rows)
    scale = {f"{m} readers at {r:g} Hz": round(robots_per_core(costs, m, r), 1)
             for m in SCALE_READERS for r in SCALE_RATES_HZ}
    alone = rows[0]["per_robot"]["robot_1"]
    pair = rows[1]["per_robot"]
    results = {"scenario": SCENARIO, "feedback": "fused", "duration_s": duration, "rows": rows,
               "infra_costs": costs, "robots_per_infra_core": scale, "load_average": common.load_average()}
    summary = (f"{SCENARIO} fused, {duration:g} s after the initialization: one robot {alone['cpu_s_per_sim_s']:.2f} CPU s "
               f"per simulated s alone, {pair['robot_1']['cpu_s_per_sim_s']:.2f} / {pair['robot_2']['cpu_s_per_sim_s']:.2f} "
               f"in a fleet of 2 (fused {pair['robot_1']['fused_rms_cm']:.2f} / {pair['robot_2']['fused_rms_cm']:.2f} cm); "
               f"one infra core: {scale['3 readers at 5 Hz']:g} robots at 3 readers x 5 Hz, "
               f"{scale['30 readers at 20 Hz']:g} at 30 x 20 Hz")
    common.finish("fleet", args, began, started, results, summary)


def render(document: dict) -> str:
    r = document["results"]
    if "skipped" in r:
        return f"Skipped: {r['skipped']}\n"
    lines = [f"{SCENARIO} on fused feedback, {r['duration_s']:g} s after the ZigBee initialization, lockstep, "
             "`scenario run --robots N` (robot 2 on a line of its own); CPU time per node from /proc.", "",
             "| robots | readings per reader [Hz] | robot | simulated [s] | wall [s] | CPU s per simulated s | "
             "fused rms [cm] | lost |", "|---|---|---|---|---|---|---|---|"]
    for row in r["rows"]:
        for name, robot in sorted(row["per_robot"].items()):
            lines.append(f"| {row['robots']} | {row['rate_hz']:g} | {name} | {robot['sim_s']:.1f} | {robot['wall_s']:.1f} | "
                         f"{robot['cpu_s_per_sim_s']:.2f} | {robot['fused_rms_cm']:.2f} | {robot['lost_messages']} |")
    lines += ["", "CPU seconds by node (per robot) and the shared emulator's:", ""]
    for row in r["rows"]:
        nodes = "; ".join(f"{name}: " + ", ".join(f"{n} {c:.1f}" for n, c in sorted(robot["cpu_s_by_node"].items()))
                          for name, robot in sorted(row["per_robot"].items()))
        lines.append(f"- {row['robots']} robot(s) at {row['rate_hz']:g} Hz: {nodes}; zigbee_emulator "
                     f"{row['emulator_cpu_s']} (readings by tag {row['readings_by_tag']})")
    lines += ["", "The ZigBee side's costs per robot, a line fitted over the robots of the two fleets: CPU s per "
                  "simulated s without readings (the 100 Hz work) and per reading (a negative slope is noise, taken as 0):", "",
              "| node | CPU s per simulated s | us per reading | points |", "|---|---|---|---|"]
    for node, cost in r["infra_costs"].items():
        lines.append(f"| {node} | {cost['cpu_s_per_sim_s']:g} | {cost['us_per_reading']:g} | {cost['points']} |")
    lines += ["", "Robots one core of an infrastructure host serves in real time at 100 Hz (emulator, localizer and EKF "
                  "of every robot on it):", "", "| readers x rate | robots per core |", "|---|---|"]
    for key, value in r["robots_per_infra_core"].items():
        lines.append(f"| {key} | {value:g} |")
    return "\n".join(lines) + "\n"


def behind(document: dict) -> list[str]:
    r = document["results"]
    if "skipped" in r:
        return [f"not measured: fleet ({r['skipped']})"]
    lost = [f"{row['robots']} robots {name}" for row in r["rows"] for name, robot in row["per_robot"].items()
            if robot["lost_messages"]]
    return [f"bag messages lost in {', '.join(lost)}"] if lost else []


if __name__ == "__main__":
    main()
