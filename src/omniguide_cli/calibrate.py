"""./omniguide calibrate: the ZigBee calibration of 2.3.3.2, (2.1)-(2.3), for the localizer and the EKF.

The robot (the tag, at its height) is placed at the points of a grid inside the reader layout and
every reader's readings are collected there. This runs the reader model of the zigbee_emulator node
directly (:class:`omniguide_core.localization.radio.RssiEmulator` with the emulator's configured TRUE parameters
from config/localization.yaml, the same code the node samples), not the node graph: the result is
the same model, in a second instead of a simulated drive. (A_i, n_i) are fitted per reader by
least squares on [1, -10 log10 d] [A, n]^T = RSSI, (2.2)-(2.3) in dBm form, with readings more than
3 residual RMS off the curve dropped and the fit repeated (multipath excursions). The result is a
--params-file for the localizer and the EKF (they never see the true values), each fit's residual
is printed and the RSSI-distance curves are drawn in the look of Fig. 2.8.

``--out FILE`` (default: config/zigbee_calibration.yaml) is merged into, not replaced: a reader
surveyed now replaces the row at its position, a new one is added, and the readers not surveyed
again keep their rows (``--replace``: only this survey). A new floor gets a file of its own,
named by its scenario's ``zigbee.calibration``; the curves are then drawn next to that file.

``--static-check`` also measures the static fixes of 2.3.3.6 (three readers, the three test
positions, ``init_samples`` readings averaged) against the thesis's 22, 26 and 28 cm, and the
shadowing at which ours first exceed 30 cm.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import shlex
import sys
from pathlib import Path

import numpy as np

from omniguide_core.localization.calibration import calibration_grid, split_residual, static_fix_errors, survey
from omniguide_core.localization.radio import ReaderCalibration, RssiEmulator
from omniguide_core.localization.reader_table import (
    CALIBRATION_ROW,
    SITE_ROW,
    merge_calibration_rows,
    reader_rows,
    site_parameters_for,
)
from omniguide_core.platform.params import ParameterError, load_ros_params
from omniguide_core.scenario.schema import THESIS_READERS

from . import paths

# 2.3.3.6: the true positions and the thesis's estimates [m]; its errors are 22, 26 and 28 cm.
THESIS_TEST_POSITIONS = np.array([(0.175, 2.40), (0.70, 3.00), (1.25, 3.25)])
THESIS_ESTIMATES = np.array([(0.0, 2.268455), (0.4734, 3.1328), (1.102, 3.4916)])
STATIC_SWEEP_DB = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``calibrate`` verb (func(args, extra) -> int)."""
    p = subparsers.add_parser("calibrate", help="calibrate the ZigBee readers (2.3.3.2), merged into "
                                                "config/zigbee_calibration.yaml or --out FILE",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(paths.config_dir() / "zigbee_calibration.yaml"),
                   help="the --params-file to write, merged into if it exists: readers not surveyed now keep "
                        "their rows (default: config/zigbee_calibration.yaml)")
    p.add_argument("--replace", action="store_true",
                   help="write only the readers surveyed now, dropping the file's other rows")
    p.add_argument("--shadowing-db", type=float, default=4.0, help="shadowing std of one reading [dB] (default 4)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--readers", default=None,
                   help="JSON [[x, y, z], ...] of the readers to calibrate (default: every site reader of "
                        "config/localization.yaml)")
    p.add_argument("--spacing", type=float, default=0.5, help="grid spacing [m] (default 0.5)")
    p.add_argument("--margin", type=float, default=0.2, help="grid distance from the layout's edge [m] (default 0.2)")
    p.add_argument("--readings", type=int, default=20, help="readings per reader at each grid point (default 20)")
    p.add_argument("--figure", default=None,
                   help="where to draw the curves ('' = no figure; default docs/figures/fig2_8_calibration.png "
                        "for the shipped calibration, else next to --out)")
    p.add_argument("--static-check", action="store_true",
                   help="also measure the static fixes of 2.3.3.6 against the thesis's errors")
    p.add_argument("--trials", type=int, default=200, help="Monte Carlo trials of --static-check (default 200)")
    p.set_defaults(func=run)
    return p


def emulator_config() -> dict:
    return load_ros_params(paths.config_dir() / "localization.yaml", "zigbee_emulator")


def readers_to_calibrate(args: argparse.Namespace, config: dict) -> np.ndarray:
    if args.readers:
        try:
            readers = np.asarray(json.loads(args.readers), dtype=float)
        except (json.JSONDecodeError, ValueError, TypeError) as exc:
            raise ValueError(f"--readers must be JSON [[x, y, z], ...]: {exc}") from exc
        if readers.ndim != 2 or readers.shape[1] != 3 or len(readers) < 1 or not np.all(np.isfinite(readers)):
            raise ValueError(f"--readers must be a list of [x, y, z] triples, got {args.readers}")
        return readers
    return reader_rows(config["site_readers"], SITE_ROW, "site_readers")[:, :3]


def make_emulator(readers: np.ndarray, config: dict, shadowing_db: float, rng: np.random.Generator) -> RssiEmulator:
    site = reader_rows(config["site_readers"], SITE_ROW, "site_readers")
    A, n = site_parameters_for(readers, site, config.get("default_true_A", -50.0), config.get("default_true_n", 2.5))
    return RssiEmulator(readers, A, n, shadowing_db=shadowing_db,
                        sensitivity_dbm=config.get("sensitivity_dbm", -94.0),
                        dropout_prob=config.get("dropout_prob", 0.0), outlier_prob=config.get("outlier_prob", 0.0),
                        outlier_db=config.get("outlier_db", 20.0), rng=rng)


def run(args: argparse.Namespace, extra: list[str] | None = None) -> int:
    if args.readings < 1 or args.spacing <= 0.0 or args.shadowing_db < 0.0 or args.seed < 0:
        raise ValueError("--readings >= 1, --spacing > 0, --shadowing-db >= 0 and --seed >= 0 are required")
    config = emulator_config()
    tag_height = float(config.get("tag_height", 1.0))
    readers = readers_to_calibrate(args, config)
    layout = readers if len(readers) >= 3 else reader_rows(config["site_readers"], SITE_ROW, "site_readers")[:, :3]
    grid = calibration_grid(layout, args.spacing, args.margin)
    emulator = make_emulator(readers, config, args.shadowing_db, np.random.default_rng(args.seed))
    results = survey(emulator, grid, tag_height, args.readings)

    print(f"calibrated {len(readers)} readers at {len(grid)} grid points ({args.spacing:g} m spacing inside the "
          f"layout), {args.readings} readings per reader each, shadowing {args.shadowing_db:g} dB, seed {args.seed}")
    # The residual told apart (calibration.split_residual): what stays at a point, what each reading adds.
    print(f"{'reader':>6} {'x':>6} {'y':>6} {'z':>5} {'A fit':>7} {'n fit':>6} {'resid':>6} {'static':>7} "
          f"{'reading':>8} {'kept':>10} {'(true A':>8} {'n)':>5}")
    for i, (result, reader) in enumerate(zip(results, readers)):
        fit, keep = result.fit, result.keep
        split = split_residual(result) if args.readings > 1 else None
        parts = f"{split.static_db:5.2f}dB {split.per_reading_db:6.2f}dB" if split else f"{'-':>7} {'-':>8}"
        print(f"{i:>6} {reader[0]:6.2f} {reader[1]:6.2f} {reader[2]:5.2f} {fit.A:7.2f} {fit.n:6.3f} "
              f"{fit.residual_rms_db:5.2f}dB {parts} {int(keep.sum()):>5}/{keep.size:<5}"
              f"{emulator.A[i]:8.1f} {emulator.n[i]:5.2f}")
    out = Path(args.out)
    surveyed = calibration_rows(readers, [r.fit for r in results])
    earlier: list[str] = []
    if out.exists() and not args.replace:
        existing, earlier = read_calibration(out)
        rows, status = merge_calibration_rows(existing, surveyed)
        print(f"merged into {out}: {status.count('replaced')} readers re-surveyed, {status.count('added')} added, "
              f"{status.count('kept')} kept as they were")
    else:
        rows, status = surveyed, ["added"] * len(surveyed)
    write_calibration(out, rows, status, args, len(grid), earlier)
    print(f"wrote {out}")
    figure = figure_path(args.figure, out)
    if figure is not None:
        draw_curves(figure, readers, results)
        print(f"wrote {figure}")
    if args.static_check:
        static_check(args, config, tag_height)
    return 0


def command_line(args: argparse.Namespace) -> str:
    parts = ["./omniguide", "calibrate", "--shadowing-db", f"{args.shadowing_db:g}", "--seed", str(args.seed),
             "--spacing", f"{args.spacing:g}", "--margin", f"{args.margin:g}", "--readings", str(args.readings)]
    if args.readers:
        parts += ["--readers", shlex.quote(args.readers)]
    return " ".join(parts)


def figure_path(figure: str | None, out: Path) -> Path | None:
    """Where to draw the curves: as given ('' = nowhere); by default Fig. 2.8's place for the shipped
    calibration, else beside ``out`` (a site's own survey must not redraw the shipped figure)."""
    if figure is not None:
        return Path(figure) if figure else None
    if out.resolve() == (paths.config_dir() / "zigbee_calibration.yaml").resolve():
        return paths.repo_root() / "docs" / "figures" / "fig2_8_calibration.png"
    return out.with_name(f"{out.stem}_curves.png")


def calibration_rows(readers: np.ndarray, fits: list[ReaderCalibration]) -> np.ndarray:
    """One [x, y, z, A, n, residual_db] row per reader, rounded as the file writes them (so a row
    kept by a later merge is the same number again)."""
    return np.array([[round(float(r[0]), 4), round(float(r[1]), 4), round(float(r[2]), 4), round(f.A, 4),
                      round(f.n, 5), round(f.residual_rms_db, 4)] for r, f in zip(readers, fits)])


GENERATED_BY = re.compile(r"`(\./omniguide calibrate[^`]*)`")


def read_calibration(path: Path) -> tuple[np.ndarray, list[str]]:
    """The rows of an existing calibration file (its localizer's, which must equal its ekf's) and
    the calibrate command lines its header names."""
    try:
        localizer = load_ros_params(path, "localizer").get("calibrated_readers")
        ekf = load_ros_params(path, "ekf").get("calibrated_readers")
    except ParameterError as exc:
        raise ValueError(f"{path} is not a calibration file ({exc}); --replace overwrites it") from exc
    if localizer is None or localizer != ekf:
        raise ValueError(f"{path} is not a calibration file (no calibrated_readers, or the localizer's and the ekf's "
                         "differ); --replace overwrites it")
    rows = reader_rows(localizer, CALIBRATION_ROW, f"{path}: calibrated_readers")
    commands = [m.group(1) for line in path.read_text().splitlines() if line.startswith("#")
                for m in GENERATED_BY.finditer(line)]
    return rows, list(dict.fromkeys(commands))


def write_calibration(path: Path, rows: np.ndarray, status: list[str], args: argparse.Namespace,
                      n_points: int, earlier: list[str] = ()) -> None:
    """The --params-file of ``rows`` [x, y, z, A, n, residual_db], each with its ``status`` ('kept':
    from the file as it was; 'replaced', 'added': this survey)."""
    body_rows = ",\n".join(f"      {r[0]:.4f}, {r[1]:.4f}, {r[2]:.4f}, {r[3]:.4f}, {r[4]:.5f}, {r[5]:.4f}"
                           for r in rows)
    this_run = command_line(args)
    history = "".join(f"# earlier: `{c}`\n" for c in earlier if c != this_run)
    merged = ""
    if "kept" in status:
        kept = [f"({r[0]:g}, {r[1]:g})" for r, s in zip(rows, status) if s == "kept"]
        merged = (f"# Merged: this run surveyed {len(status) - len(kept)} readers; {len(kept)} rows kept from the "
                  f"file as it was: {', '.join(kept)}.\n")
    header = (
        f"# ZigBee reader calibration, GENERATED by `{this_run}`\n"
        "# (src/omniguide_cli/calibrate.py; do not edit, re-run it). The tag stood at "
        f"{n_points} points of a {args.spacing:g} m grid inside the\n"
        f"# reader layout, {args.readings} readings per reader at each, emulated directly with the zigbee_emulator's\n"
        "# configured true parameters (config/localization.yaml); (A, n) fitted per reader by (2.2)-(2.3) in dBm\n"
        "# form with a 3-sigma trim. Rows: [x, y, z (m), A (dBm at 1 m), n, residual RMS (dB)]; the residual is\n"
        "# the per-reading RSSI sigma the localizer and the EKF use. Readers are matched by position.\n"
        + merged + history)
    body = ""
    for node in ("localizer", "ekf"):
        body += f"{node}:\n  ros__parameters:\n    calibrated_readers: [\n{body_rows}]\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + body)


def draw_curves(path: Path, readers: np.ndarray, results) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    m = len(results)
    cols = min(m, 4)
    rows = math.ceil(m / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.2 * rows), squeeze=False)
    rng = np.random.default_rng(0)
    for i, result in enumerate(results):
        fit, d, rssi, keep = result.fit, result.distances, result.rssi, result.keep
        ax = axes[i // cols][i % cols]
        shown = rng.choice(d.size, size=min(d.size, 600), replace=False)
        ax.scatter(d[shown][keep[shown]], rssi[shown][keep[shown]], s=4, alpha=0.35, color="tab:blue",
                   label="readings")
        if np.any(~keep[shown]):
            ax.scatter(d[shown][~keep[shown]], rssi[shown][~keep[shown]], s=6, marker="x", color="tab:red",
                       label="trimmed")
        curve = np.linspace(max(d.min(), 0.1), d.max(), 200)
        ax.plot(curve, fit.A - 10.0 * fit.n * np.log10(curve), color="black", lw=1.6,
                label=f"A={fit.A:.1f} dBm, n={fit.n:.2f}")
        ax.set_title(f"({chr(ord('a') + i)}) Reader {i + 1} at ({readers[i][0]:.2f}, {readers[i][1]:.2f}) m",
                     fontsize=9)
        ax.set_xlabel("distance [m]")
        ax.set_ylabel("RSSI [dBm]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    for j in range(m, rows * cols):
        axes[j // cols][j % cols].axis("off")
    fig.suptitle("Calibration curves RSSI = A - 10 n log10 d (cf. Fig. 2.8); residual RMS "
                 + ", ".join(f"{r.fit.residual_rms_db:.1f}" for r in results) + " dB", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def static_check(args: argparse.Namespace, config: dict, tag_height: float) -> None:
    """Static fixes at the thesis's positions (thesis layout, readers calibrated the same way)."""
    localizer = load_ros_params(paths.config_dir() / "localization.yaml", "localizer")
    n_samples = int(localizer.get("init_samples", 25))
    readers = np.array(THESIS_READERS)
    site = reader_rows(config["site_readers"], SITE_ROW, "site_readers")[:, :3]
    grid = calibration_grid(site if len(site) >= 3 else readers, args.spacing, args.margin)
    thesis_errors = np.hypot(*(THESIS_ESTIMATES - THESIS_TEST_POSITIONS).T)
    print(f"\nstatic fixes of 2.3.3.6 (thesis layout, {n_samples} readings averaged per reader, "
          f"{args.trials} trials): mean [median] error per position")
    print("  thesis: " + ", ".join(f"{100 * e:.0f} cm" for e in thesis_errors))
    first_over = None
    for sigma in sorted(set(STATIC_SWEEP_DB) | {args.shadowing_db}):
        rng = np.random.default_rng(args.seed + 1000)
        emulator = make_emulator(readers, config, sigma, rng)
        fits = [r.fit for r in survey(emulator, grid, tag_height, args.readings)]
        errors = static_fix_errors(emulator, fits, THESIS_TEST_POSITIONS, tag_height, n_samples, args.trials)
        mean, median = np.nanmean(errors, axis=0), np.nanmedian(errors, axis=0)
        mark = " <- --shadowing-db" if sigma == args.shadowing_db else ""
        print(f"  {sigma:4.1f} dB: " + ", ".join(f"{100 * a:5.1f} [{100 * b:5.1f}] cm" for a, b in zip(mean, median))
              + f"   worst mean {100 * mean.max():5.1f} cm{mark}")
        if first_over is None and mean.max() > 0.30:
            first_over = sigma
    print(f"  the worst position's mean error first exceeds 30 cm at {first_over} dB" if first_over is not None
          else "  no swept shadowing exceeds 30 cm")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="omniguide")
    add_parser(parser.add_subparsers(dest="verb", required=True))
    args = parser.parse_args(["calibrate", *(sys.argv[1:] if argv is None else argv)])
    return run(args, [])


if __name__ == "__main__":
    sys.exit(main())
