"""realism: the thesis_hall floor against the thesis's own experiments (issue 14, point 4), on the core.

The plant is the PyBullet plant with the scenario's imperfections, the odometry is dead reckoning
(2.14) from imperfect encoder counts with the NOMINAL parameters, closed by the adaptive controller
(omniguide_core.evaluation.plant_loop.simulate_on_plant, no ROS): the thesis's setup of 3.5.7, dead
reckoning from the known start.

Which error. The thesis does not say how it measured its 8.874 / 9.248 cm (thesis-notes: (a) the
dead-reckoned pose against the reference, what the controller saw, or (b) the robot on the floor).
This benchmark calibrates on (b), the ground truth against the time-indexed reference after the
scenario's transient (metrics.tracking_metrics mean_cm / std_cm, population std over time), because
only (b) carries the floor's drift, and reports (a) (``vs_feedback_mean_cm``) beside it.

* Calibration (Table 3.2: mean 8.874 cm, std 4.223 cm): ``experiment_line`` on ``plant.profile =
  thesis_hall``, seeds 1..10 (each seed a robot: its wheels, motors and mountings drawn from the
  profile's spreads). Passes when the seed-mean of the mean and of the std are each within +-20 %.
  The free parameters and how they were fitted: the comment above :func:`candidate_overrides`, ``--fit``.
* Prediction (Table 3.3: 9.248 / 5.086 cm): ``experiment_via_points`` the same way, NOT refitted.
* Static fixes (Fig. 2.9: 21.9 / 26.3 / 28.4 cm at its three positions): the thesis's pipeline
  (per-reader calibration (2.2)-(2.3) at the site, 20 readings per reader averaged (2.9), ranges
  (2.10), least squares (2.5)) under ``zigbee.profile = thesis_hall``: one site (shadowing field,
  reader biases) per seed, the calibration readings taken in the same field.
"""
from __future__ import annotations

import math
import time

import _common as common
import localization as loc
import numpy as np

from omniguide_core.evaluation.metrics import tracking_metrics
from omniguide_core.evaluation.plant_loop import simulate_on_plant
from omniguide_core.localization.radio import RssiEmulator, fit_log_distance
from omniguide_core.localization.radio_environment import RADIO_PROFILES
from omniguide_core.platform.realism import PLANT_PROFILES, THESIS_HALL_GEOMETRY_SCALE
from omniguide_core.platform.realism import THESIS_HALL_GEOMETRY_MID_RANGE as GEOMETRY_MID_RANGE
from omniguide_core.scenario.files import load_scenario

PROFILE = "thesis_hall"
SEEDS = tuple(range(1, 11))
QUICK_SEEDS = (1, 2)
TOLERANCE = 0.20
THESIS = {"experiment_line": {"mean_cm": 8.874, "std_cm": 4.223, "table": "3.2", "role": "calibration"},
          "experiment_via_points": {"mean_cm": 9.248, "std_cm": 5.086, "table": "3.3", "role": "prediction"}}
STATIC_SHADOWING_DB = 4.0       # the scenarios' zigbee.shadowing_db
# The field's std under the same radio profile otherwise: how small it must be for the thesis's figures.
STATIC_SWEEP_DB = (0.5, 1.0, 2.0)
STATIC_SWEEP_SEEDS = tuple(range(1, 21))
# The fit: two named free parameters, everything else at the profile's mid-range values.
# * radius_bias: the common shortfall of the effective wheel radius (tyre and roller compression),
#   an along-track scale error: its error grows with distance, std/mean about 0.48 on the line;
# * GEOMETRY_SCALE: one factor on the spreads that turn the robot (UMBmark's systematic errors:
#   radius_spread, mount_angle_spread, mount_radius_spread, axle_yaw_spread) from their mid-range
#   values (platform.realism.THESIS_HALL_GEOMETRY_MID_RANGE): a heading drift whose lateral error grows faster, std/mean ~0.62.
# Table 3.2's std/mean (0.476) needs both. ``--fit B,S [B,S ...]`` evaluates candidate points on
# the calibration seeds and prints the seed-means; the points tried are in docs/RESULTS.md.


def candidate_overrides(radius_bias: float, geometry_scale: float) -> tuple[str, ...]:
    return (f"plant.radius_bias={radius_bias!r}",
            *(f"plant.{k}={v * geometry_scale!r}" for k, v in GEOMETRY_MID_RANGE.items()))


def experiment_trial(job: tuple) -> dict:
    name, seed, overrides = job
    began = time.process_time()
    scenario = load_scenario(name, ["controller.feedback=odom", f"seed={seed}", f"plant.profile={PROFILE}", *overrides])
    record = simulate_on_plant(scenario)
    metrics = tracking_metrics(record, scenario.transient_s)
    drift = float(np.hypot(*(record.odom_pose[-1, :2] - record.truth_pose[-1, :2])))
    path = float(np.sum(np.hypot(*np.diff(record.truth_pose[:, :2], axis=0).T)))
    return {"scenario": name, "seed": seed, "overrides": list(overrides),
            "mean_cm": metrics["mean_cm"], "std_cm": metrics["std_cm"], "max_cm": metrics["max_cm"],
            "vs_feedback_mean_cm": metrics["vs_feedback_mean_cm"], "heading_rms_deg": metrics["heading_rms_deg"],
            "final_drift_cm": 100.0 * drift, "path_m": path, "drift_percent": 100.0 * drift / path,
            "cpu_s": time.process_time() - began}


def _calibrate_in_field(emulator: RssiEmulator, reader: int, rng: np.random.Generator):
    """(2.2)-(2.3) for one reader on readings at known distances along +x of it, in the site's field."""
    d, rssi = [], []
    for distance in loc.CALIBRATION_DISTANCES:
        tag = loc.READERS[reader] + np.array([distance, 0.0, 0.0])
        for _ in range(loc.CALIBRATION_READINGS):
            value = emulator.sample(tag)[reader][1]
            if value is not None:
                d.append(distance)
                rssi.append(value)
    return fit_log_distance(np.array(d), np.array(rssi))


def static_trial(seed: int, shadowing_db: float = STATIC_SHADOWING_DB) -> dict:
    """One site (fields, biases) of the thesis_hall radio: the Fig. 2.9 fixes by the thesis's pipeline."""
    reading_std, environment = RADIO_PROFILES[PROFILE].channel(shadowing_db, len(loc.READERS), seed)
    rng = np.random.default_rng([seed, 99])
    calibration_emulator = RssiEmulator(loc.READERS, loc.TRUE_A, loc.TRUE_N, shadowing_db=reading_std, rng=rng,
                                        environment=environment)
    calibrations = [_calibrate_in_field(calibration_emulator, i, rng) for i in range(len(loc.READERS))]
    sigma_db = max(1.0, float(np.mean([c.residual_rms_db for c in calibrations])))
    emulator = RssiEmulator(loc.READERS, loc.TRUE_A, loc.TRUE_N, shadowing_db=reading_std, rng=rng,
                            environment=environment, **loc.EMULATOR_NOISE)
    errors = {}
    for truth_xy in loc.FIG_2_9:
        tag = np.array([truth_xy[0], truth_xy[1], loc.TAG_HEIGHT])
        readings = [emulator.sample(tag) for _ in range(loc.READINGS_PER_FIX)]
        window = [[r[i][1] for r in readings if r[i][1] is not None] for i in range(len(loc.READERS))]
        fix = loc.ls_fix(window, calibrations, sigma_db)
        errors[f"{truth_xy[0]:g},{truth_xy[1]:g}"] = None if fix is None else 100.0 * float(np.hypot(*(fix.xy - truth_xy)))
    return {"seed": seed, "shadowing_db": shadowing_db, "errors_cm": errors}


def _sweep_trial(job: tuple) -> dict:
    return static_trial(job[1], job[0])


def summarise(trials: list[dict], name: str) -> dict:
    rows = [t for t in trials if t["scenario"] == name]
    out = {key: common.mean_std([t[key] for t in rows], 3)
           for key in ("mean_cm", "std_cm", "vs_feedback_mean_cm", "final_drift_cm", "drift_percent", "heading_rms_deg")}
    thesis = THESIS[name]
    out["thesis"] = thesis
    out["ratio"] = {k: round(out[k]["mean"] / thesis[k], 3) for k in ("mean_cm", "std_cm")}
    out["within_20_percent"] = all(abs(r - 1.0) <= TOLERANCE for r in out["ratio"].values())
    out["seeds"] = [t["seed"] for t in rows]
    out["per_seed"] = [{k: round(t[k], 3) for k in ("seed", "mean_cm", "std_cm", "final_drift_cm")} for t in rows]
    return out


def fit(seeds, candidates: list[tuple[float, float]]) -> list[dict]:
    """Seed-means of Table 3.2's two figures at each candidate (radius_bias, geometry scale)."""
    out = []
    for radius_bias, scale in candidates:
        trials = common.pool_map(experiment_trial, [("experiment_line", s, candidate_overrides(radius_bias, scale))
                                              for s in seeds])
        row = {"radius_bias": radius_bias, "geometry_scale": scale, "seeds": len(trials),
               "mean_cm": round(float(np.mean([t["mean_cm"] for t in trials])), 3),
               "std_cm": round(float(np.mean([t["std_cm"] for t in trials])), 3)}
        print(row, flush=True)
        out.append(row)
    return out


def main() -> None:
    args = common.arguments(__doc__.splitlines()[0], lambda p: p.add_argument(
        "--fit", nargs="+", metavar="B,S", help="evaluate candidate (radius_bias, geometry scale) points on Table 3.2"))
    began, started = time.monotonic(), common.now_iso()
    seeds = QUICK_SEEDS if args.quick else SEEDS
    if args.fit:
        fit(seeds, [tuple(float(v) for v in point.split(",")) for point in args.fit])
        return
    deadline = common.Deadline(args.budget_s)
    # seed by seed, both experiments: a run stopped at the budget still covers both
    jobs = [(name, seed, ()) for seed in seeds for name in THESIS]
    keep = 0.0 if args.budget_s is None else 0.1 * args.budget_s     # the static fixes take ~1 s a site
    trials = common.pool_map(experiment_trial, jobs, deadline, keep_s=keep)
    static = common.pool_map(static_trial, list(seeds), deadline)
    sweep_seeds = STATIC_SWEEP_SEEDS[:2] if args.quick else STATIC_SWEEP_SEEDS
    sweep = common.pool_map(_sweep_trial, [(db, seed) for db in STATIC_SWEEP_DB for seed in sweep_seeds], deadline)
    experiments = {name: summarise(trials, name) for name in THESIS}
    static_table = {}
    for truth_xy, thesis_xy in loc.FIG_2_9.items():
        key = f"{truth_xy[0]:g},{truth_xy[1]:g}"
        values = [s["errors_cm"][key] for s in static if s["errors_cm"][key] is not None]
        static_table[key] = {**common.percentiles(values, digits=1), "failed": len(static) - len(values),
                             "thesis_cm": round(100 * float(np.hypot(*(np.array(thesis_xy) - truth_xy))), 1)}
    sweep_table = {}
    for db in STATIC_SWEEP_DB:
        rows = [t for t in sweep if t["shadowing_db"] == db]
        sweep_table[f"{db:g}"] = {key: common.percentiles([t["errors_cm"][key] for t in rows
                                                           if t["errors_cm"][key] is not None], digits=1)
                                  for key in (rows[0]["errors_cm"] if rows else {})}
    profile = PLANT_PROFILES[PROFILE]
    results = {"profile": PROFILE, "seeds": list(seeds), "tolerance": TOLERANCE,
               "runs_done": len(trials), "runs_planned": len(jobs),
               "free_parameters": {"radius_bias": profile.radius_bias,
                                   "geometry_scale": THESIS_HALL_GEOMETRY_SCALE,
                                   **{k: getattr(profile, k) for k in GEOMETRY_MID_RANGE}},
               "experiments": experiments, "static": static_table, "static_sweep": sweep_table,
               "static_shadowing_db": STATIC_SHADOWING_DB,
               "cpu_s_per_run": common.mean_std([t["cpu_s"] for t in trials], 1)}
    line, via = experiments["experiment_line"], experiments["experiment_via_points"]
    summary = (f"thesis_hall, {len(seeds)} seeds, dead reckoning from the known start: line mean {line['mean_cm']['mean']:.2f} "
               f"/ std {line['std_cm']['mean']:.2f} cm (Table 3.2: 8.874 / 4.223, x{line['ratio']['mean_cm']:.2f} / "
               f"x{line['ratio']['std_cm']:.2f}, {'within' if line['within_20_percent'] else 'OUTSIDE'} +-20 %); "
               f"via points (prediction) {via['mean_cm']['mean']:.2f} / {via['std_cm']['mean']:.2f} cm (Table 3.3: "
               f"9.248 / 5.086); static fixes median "
               + ", ".join(f"{v.get('p50', math.nan):.0f}" for v in static_table.values()) + " cm (Fig. 2.9: 21.9, 26.3, 28.4)")
    common.finish("realism", args, began, started, results, summary)


def render(document: dict) -> str:
    r = document["results"]
    rows = []
    for name, e in r["experiments"].items():
        t = e["thesis"]
        rows.append([f"{name} ({t['role']}, Table {t['table']})", f"{t['mean_cm']:g} / {t['std_cm']:g}",
                     f"{e['mean_cm']['mean']:.2f} ± {e['mean_cm']['std']:.2f} / {e['std_cm']['mean']:.2f} ± {e['std_cm']['std']:.2f}",
                     f"x{e['ratio']['mean_cm']:.2f} / x{e['ratio']['std_cm']:.2f}",
                     "yes" if e["within_20_percent"] else "**no**",
                     f"{e['vs_feedback_mean_cm']['mean']:.2f}",
                     f"{e['final_drift_cm']['mean']:.1f} ({e['drift_percent']['mean']:.2f} %)"])
    static_rows = [[k, v["thesis_cm"], f"{v.get('p50', math.nan):.1f}", f"{v.get('p90', math.nan):.1f}",
                    v.get("n"), v["failed"]] for k, v in r["static"].items()]
    free = ", ".join(f"{k} {v:.4g}" for k, v in r["free_parameters"].items())
    return "\n".join([
        f"Profile `{r['profile']}`, seeds {r['seeds'][0]}-{r['seeds'][-1]} (one robot drawn per seed), dead reckoning "
        "from the known start on the PyBullet plant (the thesis's setup of 3.5.7). Error: ground truth against the "
        "time-indexed reference after the scenario's transient, mean and std over time per run, then mean ± std over "
        f"seeds; the controller's own error (against its dead-reckoned feedback) beside it. Fitted: {free} "
        "(radius_bias and one scale on the geometric spreads, `python benchmarks/realism.py --fit B,S ...`); everything "
        "else at the profile's mid-range values.",
        "",
        common.table(["experiment", "thesis mean / std [cm]", "here mean / std [cm]", "here / thesis",
                      "within ±20 %", "vs feedback [cm]", "final drift [cm] (% of path)"], rows),
        "",
        f"Static ZigBee fixes by the thesis's pipeline under the `{r['profile']}` radio (one site per seed: "
        "shadowing field, reader biases; calibrated at the site), position error [cm]:",
        "",
        common.table(["true position [m]", "thesis (Fig. 2.9)", "median", "p90", "n", "failed"], static_rows),
        "",
        f"The same with a weaker field (its std; the scenarios' is {r.get('static_shadowing_db', 4.0):g} dB), median "
        "position error [cm] over 20 sites:",
        "",
        common.table(["field std [dB]", *r["static"].keys()],
                     [[db, *[row.get(k, {}).get("p50") for k in r["static"]]] for db, row in r.get("static_sweep", {}).items()]),
    ])


def behind(document: dict) -> list[str]:
    r = document["results"]
    out = []
    for name, e in r["experiments"].items():
        if not e["within_20_percent"]:
            out.append(f"realism: {name} on thesis_hall ({e['thesis']['role']}): mean / std {e['mean_cm']['mean']:.2f} / "
                       f"{e['std_cm']['mean']:.2f} cm against Table {e['thesis']['table']}'s {e['thesis']['mean_cm']:g} / "
                       f"{e['thesis']['std_cm']:g} cm (x{e['ratio']['mean_cm']:.2f} / x{e['ratio']['std_cm']:.2f})")
    for key, v in r["static"].items():
        if v.get("p50", 0.0) > 2 * v["thesis_cm"]:
            out.append(f"realism: static fix at {key} under the thesis_hall radio: {v['p50']:.0f} cm median against "
                       f"the {v['thesis_cm']:g} cm of Fig. 2.9")
    return out


if __name__ == "__main__":
    main()
