"""Figures of a run in the look of the thesis's Figs. 3.5-3.13, drawn from a RunRecord.

x-y trajectory (reference, truth, the controller's feedback), error time histories, the
adaptive estimate beta-hat against its true value, and the wheel voltages. Drawn with
matplotlib's object API on the Agg canvas: no display, no pyplot global state, safe to call
from a ROS node's thread. Axes are metres and seconds; errors are shown in the report units of
:mod:`omniguide_core.metrics` (cm, deg) so the pictures read like the thesis tables.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")  # why: never try to open a display, even if pyplot gets imported later
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from .metrics import (REPORT_CM_PER_M, REPORT_DEG_PER_RAD, RunRecord, distance_to_polyline, pose_error,
                      tracking_metrics, valid_rows)

_DPI = 120
_HEADING_ARROWS = 12
_COLORS = {"reference": "tab:red", "truth": "tab:blue", "feedback": "tab:green", "odom": "tab:orange",
           "fused": "tab:purple", "zigbee": "tab:gray"}


def _new_figure(rows: int, height_per_row: float = 2.2, width: float = 8.0) -> tuple[Figure, Sequence[Axes]]:
    figure = Figure(figsize=(width, max(3.5, rows * height_per_row)), dpi=_DPI, layout="constrained")
    axes = figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return figure, list(axes)


def _save(figure: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format="png", metadata={"Software": None})
    return path


def _shade_intervals(axis: Axes, t: np.ndarray, flags: np.ndarray, label: str | None, color: str) -> None:
    """Shade the time spans where ``flags`` is true (e.g. saturated command, transient)."""
    edges = np.diff(np.concatenate(([0], flags.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    for i, (first, last) in enumerate(zip(starts, ends)):
        axis.axvspan(t[first], t[last], color=color, alpha=0.15, lw=0, label=label if i == 0 else None)


def _shade_transient(axis: Axes, t: np.ndarray, transient_s: float) -> None:
    if transient_s > 0.0:
        axis.axvspan(t[0], t[0] + transient_s, color="0.85", alpha=0.5, lw=0, label="transient")


def _feedback_is_truth(record: RunRecord) -> bool:
    return bool(np.array_equal(record.feedback_pose, record.truth_pose))


def _heading_arrows(axis: Axes, pose: np.ndarray, color: str) -> None:
    picks = np.linspace(0, pose.shape[0] - 1, min(_HEADING_ARROWS, pose.shape[0])).astype(int)
    x, y, th = pose[picks].T
    axis.quiver(x, y, np.cos(th), np.sin(th), color=color, angles="xy", width=0.004, alpha=0.8, zorder=4)


def plot_trajectory(record: RunRecord, path: str | Path, *, title: str = "") -> Path:
    """x-y plane: reference, ground truth (with heading arrows) and the feedback estimate."""
    figure = Figure(figsize=(7.0, 7.0), dpi=_DPI, layout="constrained")
    axis = figure.add_subplot(1, 1, 1)
    reference = record.path_polyline()
    axis.plot(reference[:, 0], reference[:, 1], "--", color=_COLORS["reference"], lw=1.5, label="reference")
    axis.plot(record.truth_pose[:, 0], record.truth_pose[:, 1], color=_COLORS["truth"], lw=1.5, label="truth")
    if not _feedback_is_truth(record):
        axis.plot(record.feedback_pose[:, 0], record.feedback_pose[:, 1], ":", color=_COLORS["feedback"], lw=1.5,
                  label="feedback (controller's estimate)")
    _heading_arrows(axis, record.truth_pose, _COLORS["truth"])
    axis.plot(*record.truth_pose[0, :2], "o", color="k", ms=8, label="start", zorder=5)
    axis.plot(*record.truth_pose[-1, :2], "s", color="k", ms=6, mfc="none", label="end", zorder=5)
    axis.set_aspect("equal", adjustable="datalim")
    axis.set_xlabel("x [m]")
    axis.set_ylabel("y [m]")
    axis.grid(True, alpha=0.3)
    axis.legend(loc="best", fontsize="small")
    axis.set_title(title or "trajectory")
    return _save(figure, path)


def plot_errors(record: RunRecord, path: str | Path, *, title: str = "", transient_s: float = 0.0) -> Path:
    """x, y and heading errors (truth - reference) and the distances, against time."""
    error = pose_error(record.truth_pose, record.reference_pose)
    distance = np.hypot(error[:, 0], error[:, 1])
    cross_track = distance_to_polyline(record.truth_pose[:, :2], record.path_polyline())
    believed = np.hypot(*(record.feedback_pose[:, :2] - record.reference_pose[:, :2]).T)
    figure, axes = _new_figure(4)
    t = record.t
    axes[0].plot(t, error[:, 0] * REPORT_CM_PER_M, color=_COLORS["truth"])
    axes[0].set_ylabel("x error [cm]")
    axes[1].plot(t, error[:, 1] * REPORT_CM_PER_M, color=_COLORS["truth"])
    axes[1].set_ylabel("y error [cm]")
    axes[2].plot(t, error[:, 2] * REPORT_DEG_PER_RAD, color=_COLORS["truth"])
    axes[2].set_ylabel("heading error [deg]")
    axes[3].plot(t, distance * REPORT_CM_PER_M, color=_COLORS["truth"], zorder=3, label="time-indexed |p - p_ref|")
    axes[3].plot(t, cross_track * REPORT_CM_PER_M, color=_COLORS["reference"], lw=1.0, zorder=4,
                 label="cross-track (to path)")
    if not _feedback_is_truth(record):
        axes[3].plot(t, believed * REPORT_CM_PER_M, color=_COLORS["feedback"], lw=0.8, alpha=0.6, zorder=2,
                     label="feedback vs reference")
    axes[3].set_ylabel("distance [cm]")
    settled = (t - t[0]) >= transient_s
    if transient_s > 0.0 and np.any(settled):
        # why: the transient dwarfs the steady state; the panels above still show all of it
        top = np.max(np.r_[distance[settled], cross_track[settled], believed[settled]]) * REPORT_CM_PER_M
        axes[3].set_ylim(-0.05 * top, 1.25 * top if top > 0.0 else 1.0)
        axes[3].set_ylabel("distance [cm]\n(zoom: after transient)")
    axes[3].set_xlabel("t [s]")
    for axis in axes:
        _shade_transient(axis, t, transient_s)
        axis.axhline(0.0, color="k", lw=0.5)
        axis.grid(True, alpha=0.3)
    axes[3].legend(loc="upper right", fontsize="small")
    axes[0].set_title(title or "tracking errors (truth - reference)")
    return _save(figure, path)


def plot_beta_hat(record: RunRecord, path: str | Path, beta_true: float | None = None, *, title: str = "") -> Path:
    """The adaptive estimate beta-hat = (r/k)-hat (Section 3.4) against time, saturation shaded."""
    figure, axes = _new_figure(1, height_per_row=3.5)
    axis = axes[0]
    axis.plot(record.t, record.beta_hat, color=_COLORS["truth"], label="beta-hat")
    if beta_true is not None:
        axis.axhline(beta_true, color=_COLORS["reference"], ls="--", label=f"beta true = {beta_true:.4g}")
    _shade_intervals(axis, record.t, record.saturated, "command saturated", "tab:red")
    axis.set_xlabel("t [s]")
    axis.set_ylabel("beta = r / k [V/N]")
    axis.grid(True, alpha=0.3)
    axis.legend(loc="best", fontsize="small")
    axis.set_title(title or "adaptive estimate")
    return _save(figure, path)


def plot_voltages(record: RunRecord, path: str | Path, *, title: str = "",
                  voltage_limit: float | None = None) -> Path:
    """The four wheel voltage commands against time, saturation shaded."""
    figure, axes = _new_figure(1, height_per_row=3.5)
    axis = axes[0]
    for wheel in range(record.voltage.shape[1]):
        axis.plot(record.t, record.voltage[:, wheel], lw=1.0, label=f"u{wheel + 1}")
    if voltage_limit is not None:
        for sign in (1.0, -1.0):
            axis.axhline(sign * voltage_limit, color="k", ls="--", lw=0.8)
    _shade_intervals(axis, record.t, record.saturated, "saturated", "tab:red")
    axis.set_xlabel("t [s]")
    axis.set_ylabel("voltage [V]")
    axis.grid(True, alpha=0.3)
    axis.legend(loc="upper right", fontsize="small", ncol=5)
    axis.set_title(title or "wheel voltages")
    return _save(figure, path)


def _plot_estimate_error(axes: Sequence[Axes], record: RunRecord, name: str, estimate: np.ndarray) -> None:
    ok = valid_rows(estimate)
    error = np.full_like(estimate, np.nan)
    error[ok] = pose_error(estimate[ok], record.truth_pose[ok])
    axes[0].plot(record.t, np.hypot(error[:, 0], error[:, 1]) * REPORT_CM_PER_M, color=_COLORS[name], label=name)
    axes[1].plot(record.t, error[:, 2] * REPORT_DEG_PER_RAD, color=_COLORS[name], label=name)


def plot_localization(record: RunRecord, path: str | Path, *, title: str = "") -> Path:
    """Position and heading errors of odometry, fused estimate (2-sigma band) and ZigBee fixes."""
    figure, axes = _new_figure(2, height_per_row=3.0)
    for name, estimate in (("odom", record.odom_pose), ("fused", record.fused_pose)):
        if estimate is not None:
            _plot_estimate_error(axes, record, name, estimate)
    if record.fused_cov is not None:
        position_sigma = np.sqrt(record.fused_cov[:, 0, 0] + record.fused_cov[:, 1, 1])
        heading_sigma = np.sqrt(record.fused_cov[:, 2, 2])
        axes[0].fill_between(record.t, 0.0, 2.0 * position_sigma * REPORT_CM_PER_M, color=_COLORS["fused"],
                             alpha=0.15, lw=0, label="fused 2-sigma")
        axes[1].fill_between(record.t, -2.0 * heading_sigma * REPORT_DEG_PER_RAD,
                             2.0 * heading_sigma * REPORT_DEG_PER_RAD, color=_COLORS["fused"], alpha=0.15, lw=0)
    if record.zigbee_fix_t is not None:
        miss = record.zigbee_fix_xy - record.zigbee_truth_xy
        axes[0].plot(record.zigbee_fix_t, np.hypot(miss[:, 0], miss[:, 1]) * REPORT_CM_PER_M, "x",
                     color=_COLORS["zigbee"], label="ZigBee fix")
    axes[0].set_ylabel("position error [cm]")
    axes[1].set_ylabel("heading error [deg]")
    axes[1].set_xlabel("t [s]")
    for axis in axes:
        axis.grid(True, alpha=0.3)
        axis.legend(loc="upper right", fontsize="small")
    axes[0].set_title(title or "localization errors (estimate - truth)")
    return _save(figure, path)


def _titles(name: str, metrics: dict[str, Any], saturated_fraction: float) -> dict[str, str]:
    tracking = (f"mean {metrics['mean_cm']:.2f} cm, std {metrics['std_cm']:.2f} cm, "
                f"cross-track {metrics['cross_track_mean_cm']:.2f} cm")
    return {
        "trajectory": f"{name}: trajectory\n{tracking}",
        "errors": f"{name}: errors after {metrics['transient_s']:g} s transient\n{tracking}, "
                  f"heading rms {metrics['heading_rms_deg']:.2f} deg",
        "beta_hat": f"{name}: adaptive estimate beta-hat",
        "voltages": f"{name}: wheel voltages, saturated {100.0 * saturated_fraction:.1f} % of samples",
        "localization": f"{name}: localization errors",
    }


def write_all_plots(record: RunRecord, out_dir: str | Path, title: str, *, transient_s: float = 0.0,
                    beta_true: float | None = None, voltage_limit: float | None = None) -> list[Path]:
    """Write trajectory, errors, beta_hat, voltages (and localization if estimates exist) PNGs.

    ``title`` is the scenario name; the figure titles add the key tracking metrics.
    """
    out_dir = Path(out_dir)
    titles = _titles(title, tracking_metrics(record, transient_s), float(np.mean(record.saturated)))
    written = [
        plot_trajectory(record, out_dir / "trajectory.png", title=titles["trajectory"]),
        plot_errors(record, out_dir / "errors.png", title=titles["errors"], transient_s=transient_s),
        plot_beta_hat(record, out_dir / "beta_hat.png", beta_true, title=titles["beta_hat"]),
        plot_voltages(record, out_dir / "voltages.png", title=titles["voltages"], voltage_limit=voltage_limit),
    ]
    if record.has_estimates:
        written.append(plot_localization(record, out_dir / "localization.png", title=titles["localization"]))
    return written
