"""monte_carlo: the accuracy benchmark's core-model Monte Carlo for every controller.

Opt-in (``./omniguide bench monte_carlo``, about 10 minutes on 2 cores): Tables 3.2 and 3.3 as
mean +- std over 20 seeds for controller in {kinematic, backstepping, adaptive} x feedback in
{odom, fused} x plant in {nominal, k 40 % low, payload +30 kg}, on both experiments: the runs,
seeds and metrics of benchmarks/accuracy.py (whose default run does the adaptive law only, to
stay within the 20 minutes of ``./omniguide bench``). Truth feedback has no Monte Carlo there or
here: on the model it is odom's to 0.002 cm.
"""
from __future__ import annotations

import time

import _common as common
import accuracy

ORDER = ("adaptive", "backstepping", "kinematic")    # the thesis's law first; the budget cuts the last


def main() -> None:
    args = common.arguments(__doc__.splitlines()[0])
    began, started = time.monotonic(), common.now_iso()
    model = accuracy.run_model(args.quick, common.Deadline(args.budget_s),
                               mc_controllers=ORDER[:1] if args.quick else ORDER, deterministic=False)
    print(f"[bench] monte_carlo: {model['runs']} of {model['runs_planned']} runs in {model['wall_s']} s", flush=True)
    results = {"thesis": accuracy.THESIS, "model": model}
    common.finish("monte_carlo", args, began, started, results, _summary(results))


def _cell(model: dict, scenario: str, controller: str, feedback: str, plant: str = "nominal") -> dict | None:
    return model["monte_carlo"].get(f"{scenario}/{controller}/{feedback}/{plant}")


def _summary(results: dict) -> str:
    model = results["model"]
    parts = []
    for scenario in accuracy.SCENARIOS:
        cells = [(law, _cell(model, scenario, law, "fused")) for law in ORDER]
        values = ", ".join(f"{law} {c['mean_cm']['mean']:.2f} ± {c['mean_cm']['std']:.2f}" for law, c in cells if c)
        if values:
            parts.append(f"{scenario} fused, nominal: {values} cm (n={cells[0][1]['mean_cm']['n'] if cells[0][1] else 0})")
    return (f"{model['runs']} of {model['runs_planned']} runs; " + "; ".join(parts)
            + f" (thesis {results['thesis']['experiment_line']['mean_cm']} / "
              f"{results['thesis']['experiment_via_points']['mean_cm']} cm)")


def render(document: dict) -> str:
    r = document["results"]
    model = r["model"]
    lines = [f"Core model (as the accuracy benchmark: RK4 at {model['physics_hz']:g} Hz, exact wheel speeds, fused = the "
             f"EKF on the scenario's ZigBee readers). {len(model['seeds'])} seeds per cell, each perturbing the start pose "
             f"(and, fused, drawing the readings and the initialization error); mean ± std over seeds of the run's mean "
             f"tracking error [cm] after the transient. {model['runs']} of {model['runs_planned']} runs on "
             f"{model['workers']} workers in {model['wall_s']:g} s"
             + (" (**stopped at the time budget**: the n per cell says how many seeds made it)."
                if model.get("stopped_at_deadline") else ".")]
    for scenario in accuracy.SCENARIOS:
        thesis = r["thesis"][scenario]
        rows = []
        for law in ORDER:
            for feedback in accuracy.MC_FEEDBACKS:
                for plant in accuracy.PLANTS:
                    c = _cell(model, scenario, law, feedback, plant)
                    if c is None:
                        rows.append([law, feedback, plant, "not run (time budget)", "", "", ""])
                        continue
                    rows.append([law, feedback, plant, accuracy.plus_minus(c["mean_cm"]), accuracy.plus_minus(c["cross_track_mean_cm"]),
                                 accuracy.plus_minus(c["whole_mean_cm"]),
                                 accuracy.plus_minus(c["fused_rms_cm"]) if "fused_rms_cm" in c else ""])
        lines += ["", f"**{scenario}** (thesis Table {thesis['table']}: mean {thesis['mean_cm']} cm, std {thesis['std_cm']} cm):",
                  "", common.table(["controller", "feedback", "plant", "t-idx mean after", "x-track mean after",
                                    "t-idx mean whole", "fused rms after"], rows)]
    lines += ["", _reading(r)]
    return "\n".join(lines)


def _reading(r: dict) -> str:
    model = r["model"]
    parts = []
    for scenario in accuracy.SCENARIOS:
        fused = [c["mean_cm"]["mean"] for law in ORDER for plant in accuracy.PLANTS
                 if (c := _cell(model, scenario, law, "fused", plant))]
        odom = [c["mean_cm"]["mean"] for law in ORDER for plant in accuracy.PLANTS
                if (c := _cell(model, scenario, law, "odom", plant))]
        if fused and odom:
            parts.append(f"{scenario}: on fused feedback every law and plant gives {min(fused):.3g}-{max(fused):.3g} cm, "
                         f"on odom {min(odom):.2g}-{max(odom):.2g} cm")
    return ("Reading: " + "; ".join(parts) + ". With fused feedback the loop follows the EKF's estimate, so the "
            "tracking error is the localization error, whichever law closes the loop; the laws and the plant mismatches "
            "differ only on odometry, where the model is nearly exact." if parts else "Reading: no complete rows.")


def behind(document: dict) -> list[str]:
    r = document["results"]
    model = r["model"]
    items = []
    wanted = len(model["seeds"])
    for name, c in model["monte_carlo"].items():
        thesis = r["thesis"][name.split("/")[0]]["mean_cm"]
        if c["mean_cm"]["mean"] > thesis:
            items.append(f"{name} on the model: mean error {c['mean_cm']['mean']:.2f} ± {c['mean_cm']['std']:.2f} cm "
                         f"(n={c['mean_cm']['n']}), above the thesis's {thesis} cm")
        if c["mean_cm"]["n"] < wanted:
            items.append(f"not measured: {name}: {c['mean_cm']['n']} of {wanted} seeds (time budget)")
    return items


if __name__ == "__main__":
    main()
