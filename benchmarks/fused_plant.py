"""fused_plant: fused feedback on the thesis_hall plant and radio, on the core (issue 14, points 5-6).

The plant loop of benchmarks/realism.py (PyBullet plant with the scenario's imperfections, encoder
odometry, the adaptive controller; omniguide_core.evaluation.plant_loop.simulate_on_plant) with
``controller.feedback = fused``: the graph's localization half on the core (the readers at 5 Hz in
the site's radio floor, the ekf node's tight filter on the encoders' wheel speeds), both
``plant.profile`` and ``zigbee.profile`` thesis_hall, each seed a robot and a site. The site is
surveyed as a graph run surveys it (calibration.site_survey, its calibration and its
shadowing_model). Two filters on the same site and seed:

* ``modelled``: the filter a run now gets, a shadowing state per reader (the survey's static std and
  correlation distance, the per-reading part as the reading sigma);
* ``independent``: the filter of before, every reading independent with each reader's whole
  survey residual as its sigma.

Started as the model runner's fused loop is, from the true start plus an error drawn from
INITIALIZATION_STD (5 cm, 5 cm, 2 deg): the graph's ZigBee initialization (a metre off under the
field, README) is not run here. Errors against ground truth after the transient: fused position and
heading rms, tracking mean; ``odometry`` is the run's own dead reckoning from the known start.
"""
from __future__ import annotations

import dataclasses
import time

import _common as common
import numpy as np

from omniguide_core.evaluation.metrics import tracking_metrics
from omniguide_core.evaluation.plant_loop import radio_site_of_scenario, simulate_on_plant
from omniguide_core.localization.reader_table import rssi_sigmas
from omniguide_core.scenario.files import load_scenario

SCENARIOS = ("experiment_line", "experiment_via_points")
FILTERS = ("modelled", "independent")
SEEDS = tuple(range(1, 11))
QUICK_SEEDS = (1, 2)
PROFILE = ["plant.profile=thesis_hall", "zigbee.profile=thesis_hall", "controller.feedback=fused"]
# Issue 14's point 5 (on the graph, from an unknown start): what the rows are held against here.
TARGETS = {"fused_rms_cm": 10.0, "heading_rms_deg": 3.0, "tracking_mean_cm": 8.0}


def independent_site(site):
    """The same site with the filter of before: readings independent, each reader's whole residual."""
    config = dataclasses.replace(site.filter_config, shadowing_static_db=0.0, shadowing_correlation_m=0.0)
    return dataclasses.replace(site, filter_config=config, sigma_db=rssi_sigmas(site.calibrations))


def trial(job: tuple) -> dict:
    name, seed = job
    began = time.process_time()
    scenario = load_scenario(name, [*PROFILE, f"seed={seed}"])
    modelled = radio_site_of_scenario(scenario)
    out = {"scenario": name, "seed": seed, "static_db": modelled.filter_config.shadowing_static_db,
           "correlation_m": modelled.filter_config.shadowing_correlation_m,
           "per_reading_db": float(np.mean(modelled.sigma_db))}
    for label, site in (("modelled", modelled), ("independent", independent_site(modelled))):
        record = simulate_on_plant(scenario, radio_site=site)
        after = record.t >= scenario.transient_s
        error = record.feedback_pose[after] - record.truth_pose[after]
        heading = np.degrees(np.angle(np.exp(1j * error[:, 2])))
        odometry = record.odom_pose[after, :2] - record.truth_pose[after, :2]
        out[label] = {"fused_rms_cm": 100.0 * float(np.sqrt(np.mean(np.sum(error[:, :2] ** 2, axis=1)))),
                      "heading_rms_deg": float(np.sqrt(np.mean(heading ** 2))),
                      "tracking_mean_cm": tracking_metrics(record, scenario.transient_s)["mean_cm"],
                      "odometry_rms_cm": 100.0 * float(np.sqrt(np.mean(np.sum(odometry ** 2, axis=1))))}
    out["cpu_s"] = time.process_time() - began
    return out


def summarise(trials: list[dict]) -> dict:
    table = {}
    for name in SCENARIOS:
        rows = [t for t in trials if t["scenario"] == name]
        table[name] = {"seeds": [t["seed"] for t in rows]}
        for label in FILTERS:
            table[name][label] = {key: common.mean_std([t[label][key] for t in rows], 3)
                                  for key in (*TARGETS, "odometry_rms_cm")}
            table[name][label]["meets_targets"] = sum(all(t[label][k] <= v for k, v in TARGETS.items()) for t in rows)
            table[name][label]["beats_odometry"] = sum(t[label]["fused_rms_cm"] < t[label]["odometry_rms_cm"] for t in rows)
        table[name]["survey"] = {key: common.mean_std([t[key] for t in rows], 3)
                                 for key in ("static_db", "correlation_m", "per_reading_db")}
    return table


def main() -> None:
    args = common.arguments(__doc__.splitlines()[0])
    began, started = time.monotonic(), common.now_iso()
    seeds = QUICK_SEEDS if args.quick else SEEDS
    jobs = [(name, seed) for seed in seeds for name in SCENARIOS]
    trials = common.pool_map(trial, jobs, common.Deadline(args.budget_s))
    table = summarise(trials)
    results = {"seeds": list(seeds), "runs_done": len(trials), "runs_planned": len(jobs), "targets": TARGETS,
               "scenarios": table, "per_run": trials, "cpu_s_per_job": common.mean_std([t["cpu_s"] for t in trials], 1)}
    parts = []
    for name, row in table.items():
        m, i = row["modelled"], row["independent"]
        parts.append(f"{name} fused rms {m['fused_rms_cm']['mean']:.1f} cm modelled vs {i['fused_rms_cm']['mean']:.1f} "
                     f"independent (odometry {m['odometry_rms_cm']['mean']:.1f}), heading {m['heading_rms_deg']['mean']:.2f} "
                     f"vs {i['heading_rms_deg']['mean']:.2f} deg")
    summary = f"thesis_hall plant and radio, {len(seeds)} seeds, from a 5 cm / 2 deg start error: " + "; ".join(parts)
    common.finish("fused_plant", args, began, started, results, summary)


def render(document: dict) -> str:
    r = document["results"]
    rows = []
    for name, row in r["scenarios"].items():
        n = len(row["seeds"])
        for label in FILTERS:
            f = row[label]
            rows.append([name, label, *(f"{f[k]['mean']:.2f} ± {f[k]['std']:.2f}" for k in (*TARGETS, "odometry_rms_cm")),
                         f"{f['meets_targets']} / {n}", f"{f['beats_odometry']} / {n}"])
    survey = "; ".join(f"{name}: static {row['survey']['static_db']['mean']:.2f} dB, per reading "
                       f"{row['survey']['per_reading_db']['mean']:.2f} dB, correlation {row['survey']['correlation_m']['mean']:.2f}"
                       f" ± {row['survey']['correlation_m']['std']:.2f} m" for name, row in r["scenarios"].items())
    return "\n".join([
        f"Fused feedback on the `thesis_hall` plant and radio, on the core, seeds {r['seeds'][0]}-{r['seeds'][-1]} (each a "
        "robot and a site, surveyed as a graph run surveys it), started from the true start plus an INITIALIZATION_STD "
        "error (the graph's ZigBee initialization is not run here: under the field it leaves about a metre, README). "
        "`modelled`: the filter a run now gets (a shadowing state per reader from the survey); `independent`: the "
        "filter of before on the same site. Mean ± std over seeds; the targets are issue 14's point 5 (fused rms "
        f"<= {TARGETS['fused_rms_cm']:g} cm, heading <= {TARGETS['heading_rms_deg']:g} deg, tracking < "
        f"{TARGETS['tracking_mean_cm']:g} cm), which asks them on the graph from an unknown start.",
        "",
        common.table(["scenario", "filter", "fused rms [cm]", "heading rms [deg]", "tracking mean [cm]",
                      "odometry rms [cm]", "seeds meeting the targets", "fused better than odometry"], rows),
        "",
        f"What the surveys found (mean over seeds): {survey}.",
    ])


def behind(document: dict) -> list[str]:
    out = []
    for name, row in document["results"]["scenarios"].items():
        m, n = row["modelled"], len(row["seeds"])
        if m["meets_targets"] < n:
            out.append(f"fused on the thesis_hall plant and radio, {name}: {m['meets_targets']} of {n} seeds meet issue 14's "
                       f"point 5 (fused rms {m['fused_rms_cm']['mean']:.1f} cm, heading {m['heading_rms_deg']['mean']:.2f} deg, "
                       f"tracking {m['tracking_mean_cm']['mean']:.1f} cm), even from a 5 cm start error")
        if m["beats_odometry"] < n:
            out.append(f"fused on the thesis_hall plant and radio, {name}: worse than odometry alone in "
                       f"{n - m['beats_odometry']} of {n} seeds ({m['fused_rms_cm']['mean']:.1f} against "
                       f"{m['odometry_rms_cm']['mean']:.1f} cm)")
    return out


if __name__ == "__main__":
    main()
