"""./omniguide bench [name ...] [--quick]: run the benchmarks in benchmarks/ and write RESULTS.md.

Each benchmark is its own process (``benchmarks/<name>.py --json OUT/<name>.json [--quick]``)
with a wall-time limit, so one that hangs cannot hold up the rest. RESULTS.md is generated
from the JSON documents in OUT (every benchmark module renders its own section): a full run
(not --quick) rewrites docs/RESULTS.md; a quick run writes OUT/RESULTS.md only.

The default set (BENCHMARKS) stays under 20 minutes. Opt-in benchmarks (OPT_IN: longer runs)
run only when named; those of BY_DURATION take ``--duration`` (simulated seconds) and get a
wall-time limit that follows it, the others a fixed one; their JSON in OUT gets a section like
any other.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

from .paths import repo_root

# In run order: the cheap core benchmarks first, the graph runs last.
BENCHMARKS = ("control_law", "physics", "localization", "loop", "cost", "accuracy")
# Wall-time limits [s]; they add up to under 20 minutes (3 with --quick). Each benchmark gets a budget a
# little below its limit and skips (and reports) the runs that would not fit, so a loaded machine
# gives fewer results rather than none.
LIMIT_S = {"control_law": 15, "physics": 15, "localization": 90, "loop": 110, "cost": 180, "accuracy": 770}
QUICK_LIMIT_S = {"control_law": 10, "physics": 10, "localization": 20, "loop": 35, "cost": 25, "accuracy": 80}
# Opt-in: run only when named. Each takes --duration S (default: its module's DEFAULT_DURATION_S,
# QUICK_DURATION_S with --quick); its limit is OPT_IN_WALL_PER_SIM_S per simulated second (a
# lockstep real-time factor of 0.5, a loaded machine) plus OPT_IN_STARTUP_S.
OPT_IN = ("long_run", "fused_graph", "reliability", "monte_carlo", "view_cost", "recorder", "executors",
          "loop_profile", "realism", "fleet", "stopped_reader", "fused_plant")
# Opt-in benchmarks whose length is simulated time (--duration); the others have a fixed limit.
BY_DURATION = ("long_run", "fused_graph")
LIMIT_S["reliability"], QUICK_LIMIT_S["reliability"] = 1800, 240   # the fault suite, once
LIMIT_S["monte_carlo"], QUICK_LIMIT_S["monte_carlo"] = 1500, 90     # every law's Monte Carlo on the model
LIMIT_S["view_cost"], QUICK_LIMIT_S["view_cost"] = 900, 300       # 3 (1) pairs of runs without/with the view
LIMIT_S["recorder"], QUICK_LIMIT_S["recorder"] = 400, 200         # 5 (2) rates, then 2 lockstep runs
LIMIT_S["executors"], QUICK_LIMIT_S["executors"] = 900, 300       # 2 (1) pairs of lockstep runs, 2 realtime
LIMIT_S["loop_profile"], QUICK_LIMIT_S["loop_profile"] = 600, 240  # 2 profiled lockstep runs (one per executor)
LIMIT_S["realism"], QUICK_LIMIT_S["realism"] = 1200, 300         # 2 experiments x 10 (2) seeds on the plant, the fixes
LIMIT_S["fleet"], QUICK_LIMIT_S["fleet"] = 1500, 900             # 3 fused fleets (1, 2, 2 robots)
LIMIT_S["stopped_reader"], QUICK_LIMIT_S["stopped_reader"] = 600, 300  # 2 (1) x (4 cases x 22 s + 2 x 40 s)
LIMIT_S["fused_plant"], QUICK_LIMIT_S["fused_plant"] = 900, 240  # 2 experiments x 10 (2) seeds x 2 filters on the plant
OPT_IN_WALL_PER_SIM_S = 2.0
OPT_IN_STARTUP_S = 300.0
MANIFEST = "bench_run.json"


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("bench", help="run the benchmarks (benchmarks/) and regenerate RESULTS.md")
    p.add_argument("names", nargs="*", metavar="name",
                   help=f"benchmarks to run (default: {', '.join(BENCHMARKS)}; opt-in, only when named: {', '.join(OPT_IN)})")
    p.add_argument("--quick", action="store_true", help="short versions (under 3 minutes in all)")
    p.add_argument("--duration", type=float, metavar="S",
                   help=f"simulated seconds for the opt-in benchmarks named ({', '.join(BY_DURATION)})")
    p.add_argument("--out", help="where the JSON goes (default runs/bench, runs/bench-quick with --quick)")
    p.add_argument("--report-only", action="store_true", help="only regenerate RESULTS.md from the JSON in --out")
    p.set_defaults(func=run_bench)


def benchmarks_dir() -> Path:
    return repo_root() / "benchmarks"


def run_bench(args: argparse.Namespace, extra: list[str]) -> int:
    names = list(args.names) or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS + OPT_IN]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {', '.join(unknown)} (known: {', '.join(BENCHMARKS + OPT_IN)})")
    if args.duration is not None and not any(n in BY_DURATION for n in names):
        raise ValueError(f"--duration is for the opt-in benchmarks ({', '.join(BY_DURATION)}); name one")
    # Absolute: the benchmarks run with benchmarks/ as their working directory and write their JSON
    # there, while the manifest and RESULTS.md are read from here (a relative --out split them).
    out = Path(args.out).resolve() if args.out else repo_root() / "runs" / ("bench-quick" if args.quick else "bench")
    out.mkdir(parents=True, exist_ok=True)
    command = "./omniguide bench" + "".join(f" {n}" for n in args.names) + (" --quick" if args.quick else "") \
        + (f" --duration {args.duration:g}" if args.duration is not None else "") + (f" --out {args.out}" if args.out else "")
    failures = 0
    if not args.report_only:
        manifest = _read_manifest(out)
        began = time.monotonic()
        run = {"command": command, "started": time.strftime("%Y-%m-%d %H:%M:%S %z"), "quick": args.quick}
        for name in names:
            code, wall = run_one(name, out, args.quick, args.duration if name in BY_DURATION else None)
            manifest.setdefault("benchmarks", {})[name] = {"exit_code": code, "wall_s": round(wall, 1)}
            failures += code != 0
        run.update({"wall_s": round(time.monotonic() - began, 1), "names": names})
        # A run of some benchmarks leaves the header's full run as it was and is listed after it.
        if set(names) == set(BENCHMARKS):
            manifest.update(run)
            # The full run supersedes earlier runs of its own benchmarks, not the opt-in ones.
            manifest["partial_runs"] = {key: partial for key, partial in manifest.get("partial_runs", {}).items()
                                        if not set(partial.get("names", key.split())) <= set(BENCHMARKS)}
        else:
            manifest.setdefault("partial_runs", {})[" ".join(names)] = run
        (out / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
        print(f"[bench] {len(names)} benchmark(s) in {run['wall_s']:.0f} s, {failures} failed", flush=True)
    target = out / "RESULTS.md" if args.quick else repo_root() / "docs" / "RESULTS.md"
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(render_results(out))
    print(f"[bench] wrote {target}", flush=True)
    return 1 if failures else 0


def wall_limit_s(name: str, quick: bool, duration_s: float | None = None) -> float:
    """The wall-time limit of one benchmark [s]; an opt-in one's follows its simulated duration."""
    if name not in BY_DURATION:
        return (QUICK_LIMIT_S if quick else LIMIT_S)[name]
    if duration_s is None:
        module = _module(name)
        duration_s = module.QUICK_DURATION_S if quick else module.DEFAULT_DURATION_S
    return round(OPT_IN_WALL_PER_SIM_S * duration_s + OPT_IN_STARTUP_S)


def run_one(name: str, out: Path, quick: bool, duration_s: float | None = None) -> tuple[int, float]:
    """Run benchmarks/<name>.py in its own process group; kill it past its wall-time limit."""
    script = benchmarks_dir() / f"{name}.py"
    limit = wall_limit_s(name, quick, duration_s)
    budget = limit - max(5.0, 0.1 * limit)
    command = [sys.executable, str(script), "--json", str(out / f"{name}.json"), "--budget-s", f"{budget:g}"] \
        + (["--quick"] if quick else []) + (["--duration", f"{duration_s:g}"] if duration_s is not None else [])
    env = dict(os.environ)
    env.setdefault("MPLBACKEND", "Agg")
    print(f"[bench] {name} (limit {limit} s)", flush=True)
    (out / f"{name}.json").unlink(missing_ok=True)      # no stale result if this run fails
    began = time.monotonic()
    process = subprocess.Popen(command, cwd=benchmarks_dir(), env=env, start_new_session=True)
    try:
        code = _wait_with_heartbeat(process, name, limit, began)
    except subprocess.TimeoutExpired:
        print(f"[bench] {name} exceeded {limit} s: stopped", file=sys.stderr, flush=True)
        os.killpg(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        code = 124
    return code, time.monotonic() - began


HEARTBEAT_S = 30.0


def _wait_with_heartbeat(process: subprocess.Popen, name: str, limit: float, began: float) -> int:
    """process.wait(timeout=limit), saying every HEARTBEAT_S that the benchmark is still running."""
    while True:
        left = limit - (time.monotonic() - began)
        if left <= 0:
            raise subprocess.TimeoutExpired(process.args, limit)
        try:
            return process.wait(timeout=min(HEARTBEAT_S, left))
        except subprocess.TimeoutExpired:
            if time.monotonic() - began < limit:
                print(f"[bench] {name}: running for {time.monotonic() - began:.0f} s (limit {limit:g} s)", flush=True)


# ------------------------------------------------------------------------------ RESULTS.md

def _read_manifest(out: Path) -> dict:
    try:
        return json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError):
        return {}


def _module(name: str) -> ModuleType:
    """benchmarks/<name>.py as a module (for its render() and behind())."""
    directory = str(benchmarks_dir())
    if directory not in sys.path:
        sys.path.insert(0, directory)
    spec = importlib.util.spec_from_file_location(f"omniguide_benchmark_{name}", benchmarks_dir() / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def render_results(out: Path) -> str:
    manifest = _read_manifest(out)
    documents = {}
    for name in BENCHMARKS + OPT_IN:
        path = out / f"{name}.json"
        if path.exists():
            documents[name] = json.loads(path.read_text())
    first = next(iter(documents.values()), None)
    machine = first["machine"] if first else {}
    lines = ["# Benchmark results", "",
             f"Generated by `{manifest.get('command', './omniguide bench')}` from `{_relative(out)}/*.json`; do not edit "
             "by hand (`./omniguide bench --report-only` regenerates this file from the JSON).", "",
             f"- Machine: {machine.get('nproc')} CPUs ({machine.get('cpu_model')}), {machine.get('ram_gib')} GiB RAM, "
             f"Python {machine.get('python')}. The machine was shared with other test runs: the load average is "
             "given per benchmark; timings are medians.",
             f"- Date: {manifest.get('started', 'unknown')}; total wall time {manifest.get('wall_s', 'n/a')} s "
             f"for {', '.join(manifest.get('names', documents))}."]
    for run in manifest.get("partial_runs", {}).values():
        lines.append(f"- Later, `{run['command']}`: {run['started']}, {run['wall_s']} s.")
    lines.append("")
    lines += ["## Summary", ""]
    for name, document in documents.items():
        quick = " (quick)" if document.get("quick") else ""
        lines.append(f"- **{name}**{quick}: {document['summary']}")
    behind, missing = [], []
    for name, document in documents.items():
        module = _module(name)
        if hasattr(module, "behind"):
            for item in module.behind(document):
                (missing if item.startswith("not measured") else behind).append(f"- {name}: {item}")
    lines += ["", "## Where we are behind the thesis or a target", ""] + (behind or ["- nothing found"])
    if missing:
        lines += ["", "## Not measured", ""] + missing
    runs = manifest.get("benchmarks", {})
    absent = [n for n in BENCHMARKS if n not in documents]
    if absent:
        lines += ["", "## No results", ""]
        for name in absent:
            code = runs.get(name, {}).get("exit_code")
            why = ("not run yet" if code is None else
                   f"stopped at its wall-time limit after {runs[name]['wall_s']} s" if code == 124 else
                   f"failed with exit code {code} after {runs[name]['wall_s']} s")
            lines.append(f"- **{name}**: {why}")
    for name, document in documents.items():
        m = document["machine"]
        lines += ["", f"## {name}", "",
                  f"_{document['started']}, {document['wall_s']} s wall, load average (1/5/15 min) "
                  f"{m.get('load_average_1_5_15')}{', quick' if document.get('quick') else ''}. "
                  f"Source: benchmarks/{name}.py._", "", _module(name).render(document)]
    return "\n".join(lines) + "\n"


def _relative(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(repo_root().resolve()))
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    """``python -m omniguide_cli.bench ...`` until the verb is wired into __main__."""
    parser = argparse.ArgumentParser(prog="omniguide")
    add_parser(parser.add_subparsers(dest="verb", required=True))
    args = parser.parse_args(["bench", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args, [])


if __name__ == "__main__":
    sys.exit(main())
