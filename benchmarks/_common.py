"""What every benchmark shares: the machine it ran on, timing statistics, the JSON document and
the one-line summary.

A benchmark script is ``python benchmarks/<name>.py [--quick] [--json PATH]``. It builds one
JSON document ``{"benchmark", "quick", "machine", "started", "wall_s", "results", "summary"}``,
writes it to PATH (or prints it), and prints the one-line summary last. Its module also has
``render(document) -> str``, the Markdown section docs/RESULTS.md shows for it.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO / "src") not in sys.path:
    sys.path.insert(0, str(REPO / "src"))


# ------------------------------------------------------------------------------ the machine

def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def ram_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass
    return None


def load_average() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


_LOAD_AT_START = load_average()


def machine() -> dict[str, Any]:
    """nproc, CPU model, RAM, and the load average when the benchmark started and now (the
    machine may be shared)."""
    return {"nproc": os.cpu_count(), "cpu_model": cpu_model(), "ram_gib": ram_gib(),
            "python": platform.python_version(), "load_average_at_start": _LOAD_AT_START,
            "load_average_1_5_15": load_average()}


def pin_to_one_core() -> int:
    """Pin this process to one CPU (the last one it may use); returns its number."""
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


# ------------------------------------------------------------------------------ statistics

def percentiles(values: Sequence[float], scale: float = 1.0, digits: int = 3) -> dict[str, float | int]:
    """n, p50, p90, p99, max and mean of ``values`` times ``scale``."""
    array = np.asarray(values, dtype=float) * scale
    if array.size == 0:
        return {"n": 0}
    p50, p90, p99 = np.percentile(array, [50, 90, 99])
    return {"n": int(array.size), "p50": round(float(p50), digits), "p90": round(float(p90), digits),
            "p99": round(float(p99), digits), "max": round(float(array.max()), digits),
            "mean": round(float(array.mean()), digits)}


def mean_std(values: Sequence[float], digits: int = 4) -> dict[str, float | int]:
    """n, mean and sample std (ddof = 1; 0 for a single value), min and max."""
    array = np.asarray(values, dtype=float)
    std = float(np.std(array, ddof=1)) if array.size > 1 else 0.0
    return {"n": int(array.size), "mean": round(float(array.mean()), digits), "std": round(std, digits),
            "min": round(float(array.min()), digits), "max": round(float(array.max()), digits)}


def slope(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Least-squares slope dy/dx of a straight line through the points; None for fewer than 3
    points or no spread in x."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if xs.size < 3 or np.ptp(xs) == 0.0:
        return None
    return float(np.polyfit(xs, ys, 1)[0])


def time_calls_us(call: Callable[[int], object], count: int, repeats: int) -> dict[str, float | int]:
    """Per-call time [us] of ``call(i)`` for i in range(count), each call timed on its own,
    ``repeats`` passes; percentiles over every call (the timer's own cost, ~0.1 us, included)."""
    clock = time.perf_counter_ns
    samples = np.empty(count * repeats)
    j = 0
    for _ in range(repeats):
        for i in range(count):
            began = clock()
            call(i)
            samples[j] = clock() - began
            j += 1
    return percentiles(samples, scale=1e-3)


def batch_median_us(call: Callable[[int], object], count: int, repeats: int) -> float:
    """Median over ``repeats`` batches of the mean per-call time [us] of ``count`` calls in a row
    (no per-call timer overhead)."""
    clock = time.perf_counter_ns
    means = []
    for _ in range(repeats):
        began = clock()
        for i in range(count):
            call(i)
        means.append((clock() - began) / count)
    return round(float(np.median(means)) * 1e-3, 3)


# ------------------------------------------------------------------------------ the document

def arguments(description: str, extra: Callable[[argparse.ArgumentParser], None] | None = None) -> argparse.Namespace:
    """--quick, --json, --budget-s, and what ``extra`` adds to the parser (a benchmark's own options)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--quick", action="store_true", help="a short version (bench --quick)")
    parser.add_argument("--json", help="write the JSON document here instead of printing it")
    parser.add_argument("--budget-s", type=float, default=None,
                        help="wall-time budget: runs that would not fit are skipped and reported as skipped")
    if extra is not None:
        extra(parser)
    return parser.parse_args()


class Deadline:
    """A wall-time budget: whether a step estimated to take ``seconds`` still fits."""

    def __init__(self, budget_s: float | None) -> None:
        self.budget_s = budget_s
        self._began = time.monotonic()

    def left(self) -> float:
        return math.inf if self.budget_s is None else self.budget_s - (time.monotonic() - self._began)

    def allows(self, seconds: float) -> bool:
        return self.left() >= seconds


def collect_until(results, deadline: Deadline, keep_s: float = 0.0) -> list:
    """Items of a multiprocessing ``imap(..., chunksize=1)`` iterator (with larger chunks imap returns a
    plain generator, which has no timeout) until it ends or only ``keep_s`` of
    the deadline's budget is left (the caller then terminates the pool)."""
    import multiprocessing
    collected = []
    while True:
        wait = None if deadline.budget_s is None else max(0.0, deadline.left() - keep_s)
        try:
            collected.append(results.next(timeout=wait))
        except (StopIteration, multiprocessing.TimeoutError):
            return collected


def pool_map(function, jobs, deadline: Deadline | None = None, keep_s: float = 0.0) -> list:
    """``function`` over ``jobs`` on two processes, in order, until the deadline (less ``keep_s``)."""
    import multiprocessing
    workers = max(1, min(2, len(os.sched_getaffinity(0))))
    with multiprocessing.get_context("fork").Pool(workers) as pool:
        done = collect_until(pool.imap(function, jobs, chunksize=1), deadline or Deadline(None), keep_s)
        pool.terminate()
    return done


def finish(name: str, args: argparse.Namespace, began_wall: float, started: str,
           results: dict[str, Any], summary: str) -> dict[str, Any]:
    """Write/print the document and print the summary line; returns the document."""
    document = {"benchmark": name, "quick": bool(args.quick), "started": started,
                "wall_s": round(time.monotonic() - began_wall, 2), "machine": machine(),
                "results": _plain(results), "summary": summary}
    text = json.dumps(document, indent=2, allow_nan=False)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    else:
        print(text)
    print(f"{name}: {summary}", flush=True)
    return document


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _plain(value: Any) -> Any:
    """JSON-ready: numpy scalars to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(float(value)) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


# ------------------------------------------------------------------------------ Markdown helpers

def table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def cell(v: Any) -> str:
        if v is None:
            return "n/a"
        if isinstance(v, float):
            return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
        return str(v)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)
