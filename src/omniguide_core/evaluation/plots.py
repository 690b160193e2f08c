"""Figures of a run in the look of the thesis's Figs. 3.5-3.13, drawn from a RunRecord.

x-y trajectory (reference, truth, the controller's feedback), error time histories, the
adaptive estimate beta-hat against its true value, and the wheel voltages. Drawn with
matplotlib's object API on the Agg canvas: no display, no pyplot global state, safe to call
from a ROS node's thread. Axes are metres and seconds; errors are shown in the report units of
:mod:`omniguide_core.evaluation.metrics` (cm, deg) so the pictures read like the thesis tables.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")  # why: never try to open a display, even if pyplot gets imported later
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from omniguide_core.evaluation.metrics import (
    REPORT_CM_PER_M,
    REPORT_DEG_PER_RAD,
    pose_error,
    tracking_metrics_or_unknown,
)
from omniguide_core.evaluation.path_distance import distance_to_polyline
from omniguide_core.evaluation.run_record import RunRecord, valid_rows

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


def plot_trajectory(record: RunRecord, path: str | Path, *, title: str = "", points: np.ndarray | None = None,
                    points_label: str = "via points") -> Path:
    """x-y plane: reference, ground truth (with heading arrows), the feedback estimate and, if given,
    marked ``points`` (k, 2) such as via points."""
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
    if points is not None:
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        axis.plot(points[:, 0], points[:, 1], "D", color=_COLORS["reference"], ms=7, mfc="none", mew=1.5,
                  label=points_label, zorder=6)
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
    if "unknown_because" in metrics:
        tracking = heading = f"tracking unknown: {metrics['unknown_because']}"
    else:
        tracking = (f"mean {metrics['mean_cm']:.2f} cm, std {metrics['std_cm']:.2f} cm, "
                    f"cross-track {metrics['cross_track_mean_cm']:.2f} cm")
        heading = f"{tracking}, heading rms {metrics['heading_rms_deg']:.2f} deg"
    return {
        "trajectory": f"{name}: trajectory\n{tracking}",
        "errors": f"{name}: errors after {metrics['transient_s']:g} s transient\n{heading}",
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
    titles = _titles(title, tracking_metrics_or_unknown(record, transient_s), float(np.mean(record.saturated)))
    written = [
        plot_trajectory(record, out_dir / "trajectory.png", title=titles["trajectory"]),
        plot_errors(record, out_dir / "errors.png", title=titles["errors"], transient_s=transient_s),
        plot_beta_hat(record, out_dir / "beta_hat.png", beta_true, title=titles["beta_hat"]),
        plot_voltages(record, out_dir / "voltages.png", title=titles["voltages"], voltage_limit=voltage_limit),
    ]
    if record.has_estimates:
        written.append(plot_localization(record, out_dir / "localization.png", title=titles["localization"]))
    return written


# --------------------------------------------------------------------------------------------
# The thesis experiments: Figs. 2.9 and 3.10-3.13
# --------------------------------------------------------------------------------------------

_ESTIMATE_STYLES = ({"marker": "x", "color": "tab:red"}, {"marker": ".", "color": "tab:blue"},
                    {"marker": "+", "color": "tab:green"})
_ARROWS_PER_CASE = 25


def pose_estimate_errors(true_pose: np.ndarray, estimates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error [m] and wrapped heading error [rad] of estimates (n, 3) of one true pose (3,)."""
    estimates = np.asarray(estimates, dtype=float).reshape(-1, 3)
    error = pose_error(estimates, np.broadcast_to(np.asarray(true_pose, dtype=float), estimates.shape))
    return np.hypot(error[:, 0], error[:, 1]), error[:, 2]


def plot_static_pose_estimates(path: str | Path, readers_xy: np.ndarray, true_poses: np.ndarray,
                               estimates: dict[str, list[np.ndarray]], *, reported_xy: np.ndarray | None = None,
                               threshold_m: float | None = None, title: str = "") -> Path:
    """Fig. 2.9: pose estimates of many trials at each true pose, on the map and as error CDFs.

    ``true_poses`` (k, 3); ``estimates`` maps a pipeline name to k arrays (n_i, 3) of estimates;
    ``reported_xy`` (k, 2) the thesis's single estimate at each pose; ``threshold_m`` a claimed bound
    drawn on the CDFs. Legend entries carry each case's median position and |heading| errors.
    """
    true_poses = np.asarray(true_poses, dtype=float).reshape(-1, 3)
    figure = Figure(figsize=(13.0, 6.5), dpi=_DPI, layout="constrained")
    ax_map, ax_cdf = figure.subplots(1, 2, gridspec_kw={"width_ratios": [1.1, 1.0]})
    readers_xy = np.asarray(readers_xy, dtype=float).reshape(-1, 2)
    ax_map.plot(readers_xy[:, 0], readers_xy[:, 1], "k^", ms=9, label="readers")
    for (name, per_case), style in zip(estimates.items(), _ESTIMATE_STYLES):
        for k, (truth, cloud) in enumerate(zip(true_poses, per_case)):
            cloud = np.asarray(cloud, dtype=float).reshape(-1, 3)
            position, heading = pose_estimate_errors(truth, cloud)
            label = (f"{name} at ({truth[0]:g}, {truth[1]:g}): median {np.median(position) * REPORT_CM_PER_M:.0f} cm, "
                     f"|heading| {np.median(np.abs(heading)) * REPORT_DEG_PER_RAD:.0f} deg (n={len(cloud)})")
            ax_map.scatter(cloud[:, 0], cloud[:, 1], s=14, alpha=0.45, lw=0.9, label=name if k == 0 else None,
                           **style)
            few = cloud[:_ARROWS_PER_CASE]
            ax_map.quiver(few[:, 0], few[:, 1], np.cos(few[:, 2]), np.sin(few[:, 2]), color=style["color"],
                          angles="xy", scale_units="xy", scale=4.0, width=0.002, alpha=0.5)
            ax_cdf.plot(np.sort(position) * REPORT_CM_PER_M, np.linspace(0.0, 1.0, position.size),
                        color=style["color"], ls=("-", "--", ":")[k % 3], label=label)
    ax_map.plot(true_poses[:, 0], true_poses[:, 1], "o", ms=14, mfc="none", mec="k", mew=2, label="true position")
    ax_map.quiver(true_poses[:, 0], true_poses[:, 1], np.cos(true_poses[:, 2]), np.sin(true_poses[:, 2]),
                  color="k", angles="xy", scale_units="xy", scale=2.0, width=0.005, label="true heading")
    if reported_xy is not None:
        reported_xy = np.asarray(reported_xy, dtype=float).reshape(-1, 2)
        ax_map.plot(reported_xy[:, 0], reported_xy[:, 1], "kX", ms=11, label="thesis's estimate (Fig. 2.9)")
        misses = np.hypot(*(reported_xy - true_poses[:, :2]).T) * REPORT_CM_PER_M
        ax_cdf.plot(misses, np.full(misses.size, 0.02), "kX", ms=9, clip_on=False,
                    label="thesis's errors: " + " / ".join(f"{m:.1f}" for m in misses) + " cm")
    # why: a few far-off fixes would squeeze the curves into the left edge
    p95 = max(np.percentile(pose_estimate_errors(truth, cloud)[0], 95.0)
              for per_case in estimates.values() for truth, cloud in zip(true_poses, per_case) if len(cloud))
    ax_cdf.set_xlim(0.0, 1.1 * p95 * REPORT_CM_PER_M)
    if threshold_m is not None:
        ax_cdf.axvline(threshold_m * REPORT_CM_PER_M, color="0.3", ls="-.", lw=1.0,
                       label=f"thesis bound {threshold_m * REPORT_CM_PER_M:g} cm")
    ax_map.set_aspect("equal", adjustable="datalim")
    ax_map.set(xlabel="x [m]", ylabel="y [m]", title="(a) estimates (first arrows show the estimated heading)")
    ax_cdf.set(xlabel="position error [cm]", ylabel="fraction of trials",
               title="(b) position error CDF (to the largest 95th percentile)", ylim=(0.0, 1.0))
    for axis in (ax_map, ax_cdf):
        axis.grid(True, alpha=0.3)
    ax_map.legend(loc="lower right", fontsize="x-small")
    ax_cdf.legend(loc="lower right", fontsize="x-small")
    figure.suptitle(title or "static pose estimates")
    return _save(figure, path)


def snapshot_indices(t: np.ndarray, times: Sequence[float]) -> np.ndarray:
    """Index of the last sample at or before each time (clipped to the record)."""
    t = np.asarray(t, dtype=float)
    return np.clip(np.searchsorted(t, np.asarray(times, dtype=float), side="right") - 1, 0, t.size - 1)


def _draw_robot(axis: Axes, pose: np.ndarray, radius: float, color: str) -> None:
    """The platform as its wheel circle, its four wheels and its heading."""
    x, y, theta = pose
    ring = np.linspace(0.0, 2.0 * np.pi, 60)
    axis.plot(x + radius * np.cos(ring), y + radius * np.sin(ring), color=color, lw=1.0)
    wheels = theta + np.arange(4) * np.pi / 2.0
    axis.plot(x + radius * np.cos(wheels), y + radius * np.sin(wheels), "s", color=color, ms=4)
    axis.plot([x, x + radius * np.cos(theta)], [y, y + radius * np.sin(theta)], color=color, lw=2.0)


def plot_trajectory_snapshots(record: RunRecord, path: str | Path, times: Sequence[float], *,
                              robot_radius: float, title: str = "") -> Path:
    """Fig. 3.10: the run in panels, each up to one of ``times`` (the last panel the whole run):
    reference path, the reference point and the robot (wheel circle, wheels, heading) at that time."""
    picks = snapshot_indices(record.t, times)
    columns = 3
    rows = int(np.ceil(len(picks) / columns))
    figure = Figure(figsize=(4.2 * columns, 4.2 * rows), dpi=_DPI, layout="constrained")
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    reference = record.path_polyline()
    truth = record.truth_pose
    margin = 2.0 * robot_radius
    lower = np.minimum(truth[:, :2].min(axis=0), record.reference_pose[:, :2].min(axis=0)) - margin
    upper = np.maximum(truth[:, :2].max(axis=0), record.reference_pose[:, :2].max(axis=0)) + margin
    for panel, (axis, k) in enumerate(zip(axes, picks)):
        axis.plot(reference[:, 0], reference[:, 1], "--", color=_COLORS["reference"], lw=1.2, label="reference")
        axis.plot(truth[:k + 1, 0], truth[:k + 1, 1], color=_COLORS["truth"], lw=1.5, label="robot (truth)")
        axis.plot(*record.reference_pose[k, :2], "o", color=_COLORS["reference"], ms=6, label="reference now")
        _draw_robot(axis, truth[k], robot_radius, _COLORS["truth"])
        distance = float(np.hypot(*(truth[k, :2] - record.reference_pose[k, :2]))) * REPORT_CM_PER_M
        axis.set_title(f"({chr(ord('a') + panel)}) t = {record.t[k] - record.t[0]:.1f} s, "
                       f"|p - p_ref| = {distance:.1f} cm", fontsize="small")
        axis.set_xlim(lower[0], upper[0])
        axis.set_ylim(lower[1], upper[1])
        axis.set_aspect("equal", adjustable="box")
        axis.grid(True, alpha=0.3)
    for axis in axes[len(picks):]:
        axis.set_visible(False)
    axes[0].legend(loc="best", fontsize="x-small")
    figure.supxlabel("x [m]")
    figure.supylabel("y [m]")
    figure.suptitle(title or "trajectory snapshots")
    return _save(figure, path)


def _component(pose: np.ndarray, row: int) -> np.ndarray:
    """x or y [m], or the heading unwrapped [deg] (a wrap at +-180 deg is not a motion)."""
    return np.unwrap(pose[:, 2]) * REPORT_DEG_PER_RAD if row == 2 else pose[:, row]


def plot_time_histories(record: RunRecord, path: str | Path, *, title: str = "", transient_s: float = 0.0) -> Path:
    """Figs. 3.11 and 3.13: x, y, theta of the robot, its reference and the controller's feedback
    (left) and the errors truth - reference (right) against time."""
    figure = Figure(figsize=(12.0, 8.0), dpi=_DPI, layout="constrained")
    axes = figure.subplots(3, 2, sharex=True)
    t = record.t - record.t[0]
    error = pose_error(record.truth_pose, record.reference_pose)
    show_feedback = not _feedback_is_truth(record)
    names = (("x [m]", "x error [cm]", REPORT_CM_PER_M), ("y [m]", "y error [cm]", REPORT_CM_PER_M),
             ("theta [deg]", "theta error [deg]", REPORT_DEG_PER_RAD))
    for row, (state_label, error_label, scale) in enumerate(names):
        axes[row, 0].plot(t, _component(record.reference_pose, row), "--", color=_COLORS["reference"],
                          label="reference")
        axes[row, 0].plot(t, _component(record.truth_pose, row), color=_COLORS["truth"], label="robot (truth)")
        if show_feedback:
            axes[row, 0].plot(t, _component(record.feedback_pose, row), ":", color=_COLORS["feedback"],
                              label="feedback")
        axes[row, 0].set_ylabel(state_label)
        axes[row, 0].ticklabel_format(axis="y", useOffset=False)   # why: "+9e1" hides the heading's value
        axes[row, 1].plot(t, error[:, row] * scale, color=_COLORS["truth"])
        axes[row, 1].axhline(0.0, color="k", lw=0.5)
        axes[row, 1].set_ylabel(error_label)
    for axis in axes.ravel():
        _shade_transient(axis, t, transient_s)
        axis.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    axes[2, 0].set_xlabel("t [s]")
    axes[2, 1].set_xlabel("t [s]")
    figure.suptitle(title or "time histories")
    return _save(figure, path)
