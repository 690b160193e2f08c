"""physics: PyBulletPlant steps per second and its real-time factor at 1 kHz.

The plant (omniguide_core.platform.pybullet_plant) is stepped in DIRECT mode with the voltages of a
platform driving along a 45 deg line at 0.2 m/s (the feed-forward of the steady state), on one
pinned core. Also timed: the same stepping plus reading the state the simulator node publishes
every 10 ms (wheel angles and rates, traction, pose, velocity), and the core model's RK4 step
(OmniDynamics.step) that the model runner uses instead, for comparison.

Per control period (issue 15): the CPU time of one 10 ms period of physics as the simulator node
steps it, ``step(u, 10)`` (the command checked, clipped and dead-zoned once), against ten
``step(u)`` calls (how the node stepped before ec7d482; that commit's saving in the wheel step
itself is in both), on the ideal plant and on a
``thesis_hall`` robot (seed 1); the two paths alternate in one run and give the same physics to
the bit (src/omniguide_core/tests/test_plant_imperfections.py).
"""
from __future__ import annotations

import time

import _common as common
import numpy as np

from omniguide_core.platform.dynamics import OmniDynamics
from omniguide_core.platform.kinematics import wheel_speeds_from_world_velocity
from omniguide_core.platform.params import RobotParams
from omniguide_core.platform.pybullet_plant import PyBulletPlant
from omniguide_core.platform.realism import PLANT_PROFILES

PHYSICS_HZ = 1000.0
STATE_READ_EVERY = 10          # the simulator publishes once per 10 ms control period
PERIOD_REPEATS = 5             # alternating blocks of each path per profile; the median is reported


def cruise_voltage(params: RobotParams) -> np.ndarray:
    """Voltages holding 0.2 m/s at 45 deg in steady state: u = c omega / k (3.10 without load)."""
    omega = wheel_speeds_from_world_velocity(0.0, [0.1414, 0.1414, 0.0], params)
    return params.viscous_friction * omega / params.motor_gain


def time_pybullet(seconds: float, read_state: bool) -> dict:
    params = RobotParams()
    voltage = cruise_voltage(params)
    steps = int(seconds * PHYSICS_HZ)
    durations = np.empty(steps)
    clock = time.perf_counter_ns
    with PyBulletPlant(params, physics_hz=PHYSICS_HZ) as plant:
        plant.reset([0.0, 0.0, 0.0])
        began = time.perf_counter()
        for k in range(steps):
            t0 = clock()
            plant.step(voltage)
            if read_state and k % STATE_READ_EVERY == 0:
                _ = (plant.wheel_angles, plant.wheel_rates, plant.traction_forces, plant.pose, plant.world_velocity)
            durations[k] = clock() - t0
        wall = time.perf_counter() - began
        travelled = float(np.hypot(*plant.pose[:2]))
    step_us = common.percentiles(durations, 1e-3)
    return {"steps": steps, "wall_s": round(wall, 3), "steps_per_s": round(steps / wall, 1),
            "real_time_factor_at_1khz": round(steps / wall / PHYSICS_HZ, 2),
            "real_time_factor_at_median_step": round(1e6 / step_us["p50"] / PHYSICS_HZ, 2),
            "step_us": step_us, "travelled_m": round(travelled, 3)}


def time_rk4(seconds: float) -> dict:
    """The core model's RK4 step (wall time only: it is ~20 us, the timer would weigh on it)."""
    params = RobotParams()
    model = OmniDynamics(params)
    voltage = cruise_voltage(params)
    x = np.zeros(6)
    steps = int(seconds * PHYSICS_HZ)
    began = time.perf_counter()
    for _ in range(steps):
        x = model.step(x, voltage, 1.0 / PHYSICS_HZ)
    wall = time.perf_counter() - began
    return {"steps": steps, "wall_s": round(wall, 3), "steps_per_s": round(steps / wall, 1),
            "real_time_factor_at_1khz": round(steps / wall / PHYSICS_HZ, 2)}


def time_control_periods(periods: int) -> dict:
    """CPU ms per 10 ms control period of physics, step(u, 10) against 10 x step(u), per profile."""
    params = RobotParams()
    voltage = cruise_voltage(params)
    results = {}
    for profile in ("ideal", "thesis_hall"):
        imperfections = None if profile == "ideal" else PLANT_PROFILES[profile].draw(np.random.default_rng(1))
        with PyBulletPlant(params, physics_hz=PHYSICS_HZ, imperfections=imperfections) as plant:
            plant.reset([0.0, 0.0, 0.0])
            blocks: dict[str, list[float]] = {"batched": [], "single_steps": []}
            for _ in range(PERIOD_REPEATS):
                for path in blocks:
                    began = time.process_time()
                    for _ in range(periods):
                        if path == "batched":
                            plant.step(voltage, STATE_READ_EVERY)
                        else:
                            for _ in range(STATE_READ_EVERY):
                                plant.step(voltage)
                    blocks[path].append((time.process_time() - began) * 1e3 / periods)
        batched, single = (float(np.median(blocks[k])) for k in ("batched", "single_steps"))
        results[profile] = {"batched_ms": round(batched, 4), "single_steps_ms": round(single, 4),
                            "ratio": round(batched / single, 3), "periods_per_block": periods}
    return results


def main() -> None:
    args = common.arguments(__doc__.splitlines()[0])
    began, started = time.monotonic(), common.now_iso()
    cpu = common.pin_to_one_core()
    seconds = 3.0 if args.quick else 20.0
    results = {"pinned_cpu": cpu, "physics_hz": PHYSICS_HZ, "simulated_s": seconds,
               "pybullet_step": time_pybullet(seconds, read_state=False),
               "pybullet_step_and_publish_reads": time_pybullet(seconds, read_state=True),
               "core_rk4_step": time_rk4(min(seconds, 5.0)),
               "control_period_cpu": time_control_periods(40 if args.quick else 100)}
    plain = results["pybullet_step"]
    summary = (f"PyBulletPlant {plain['steps_per_s']:.0f} steps/s = real-time factor {plain['real_time_factor_at_1khz']:.1f} "
               f"at 1 kHz over the wall time, {plain['real_time_factor_at_median_step']:.1f} at the median step "
               f"({plain['step_us']['p50']:.0f} us, p99 {plain['step_us']['p99']:.0f} us); "
               f"core RK4 {results['core_rk4_step']['steps_per_s']:.0f} steps/s; a 10 ms period of thesis_hall "
               f"physics {results['control_period_cpu']['thesis_hall']['batched_ms']:.3f} ms CPU "
               f"(x{results['control_period_cpu']['thesis_hall']['ratio']:.2f} of ten single steps)")
    common.finish("physics", args, began, started, results, summary)


def render(document: dict) -> str:
    r = document["results"]
    rows = []
    for key, label in (("pybullet_step", "PyBulletPlant.step"),
                       ("pybullet_step_and_publish_reads", "PyBulletPlant.step + the simulator's state reads every 10 ms"),
                       ("core_rk4_step", "core model OmniDynamics.step (RK4), for comparison")):
        item = r[key]
        step = item.get("step_us", {})
        rows.append([label, item["steps_per_s"], item["real_time_factor_at_1khz"],
                     item.get("real_time_factor_at_median_step"), step.get("p50"), step.get("p99")])
    plain = r["pybullet_step"]
    periods = []
    if "control_period_cpu" in r:      # older runs' JSON has no such rows
        period_rows = [[profile, item["batched_ms"], item["single_steps_ms"], f"x{item['ratio']:.2f}"]
                       for profile, item in r["control_period_cpu"].items()]
        periods = ["", "CPU per 10 ms control period of physics (median of alternating blocks, one run): the simulator "
                   "node's `step(u, 10)` against ten `step(u)` calls (how it stepped before ec7d482; that commit's "
                   "saving in the wheel step itself is in both columns); the same physics to the bit.", "",
                   common.table(["plant", "step(u, 10) [ms]", "10 x step(u) [ms]", "new / old"], period_rows)]
    return "\n".join([
        f"{r['simulated_s']:g} s of simulated time at {r['physics_hz']:g} Hz, DIRECT mode, pinned to CPU {r['pinned_cpu']}.",
        "",
        common.table(["what", "steps/s (wall)", "real-time factor at 1 kHz (wall)", "real-time factor at the median step",
                      "step p50 [us]", "step p99 [us]"], rows),
        *periods,
        "",
        (f"The physics alone runs {plain['real_time_factor_at_1khz']:.1f}x faster than real time at 1 kHz over the "
         f"wall time ({plain['real_time_factor_at_median_step']:.1f}x at the median step, which other processes "
         "preempt less): it is not what limits the graph; the lockstep graph's real-time factor (see loop) is set "
         "by the message round trips between the Python nodes."),
    ])


def behind(document: dict) -> list[str]:
    plain = document["results"]["pybullet_step"]
    if plain["real_time_factor_at_1khz"] < 1.0:
        return [f"PyBullet runs at {plain['real_time_factor_at_1khz']:.2f}x real time at 1 kHz: slower than real time"]
    return []

if __name__ == "__main__":
    main()
