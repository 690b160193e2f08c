"""What the three localization nodes share: the reader layout parameters, the /zigbee/rssi message
and the pose-with-covariance and diagnostics messages. Conversions and validation only."""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point32, PoseWithCovarianceStamped
from sensor_msgs.msg import ChannelFloat32, PointCloud

from omniguide_core.localization.radio import ReaderCalibration
from omniguide_core.localization.reader_table import calibrations_for, reader_rows, rssi_sigmas
from omniguide_core.localization.validation import LocalizationError
from omniguide_ros.convert import covariance_3x3_to_6x6, pose_to_msg
from omniguide_ros.qos import LATCHED, RELIABLE  # noqa: F401  (the node modules import them from here)
from omniguide_ros.runtime import ConfigError

# The initial pose is state, not a stream: a node that starts (or subscribes) late still gets it.

# Topic names: relative, so that `--ros-args -r __ns:=/robot_1` moves a node into its robot's graph
# (in the root namespace each resolves to the absolute name it always had: "/zigbee/pose" ...),
# but for /zigbee/rssi, the reader network every robot of a floor shares (one emulator, its
# messages told apart by their tag_id channel).
RSSI_TOPIC = "/zigbee/rssi"
FIX_TOPIC = "zigbee/pose"
INITIAL_POSE_TOPIC = "localization/initial_pose"
DIAGNOSTICS_TOPIC = "diagnostics"
RSSI_CHANNEL = "rssi_dbm"
ID_CHANNEL = "reader_id"
TAG_CHANNEL = "tag_id"          # the tag's index in the emulator's tags; a message without it is tag 0

# A position fix says nothing about the heading: its yaw variance in the 6x6 covariance [rad^2].
UNKNOWN_VARIANCE = 1e6


class Layout:
    """Reader positions (m, 3), their calibrations and per-reading RSSI sigmas, from parameters."""

    def __init__(self, p: Mapping[str, Any]) -> None:
        try:
            self.readers = reader_rows(p["readers"], 3, "readers")
            if len(p["calibrated_readers"]) < 6:
                raise LocalizationError("parameter 'calibrated_readers' is empty: pass the calibration "
                                        "file (--params-file config/zigbee_calibration.yaml)")
            rows = reader_rows(p["calibrated_readers"], 6, "calibrated_readers")
            self.calibrations: list[ReaderCalibration] = calibrations_for(self.readers, rows)
        except LocalizationError as exc:
            raise ConfigError(str(exc)) from exc
        self.tag_height = float(p["tag_height"])
        self.tolerance = float(p["reader_position_tolerance_m"])
        self.sigma_db = rssi_sigmas(self.calibrations, p["rssi_sigma_db"])
        self.static_db = float(p["shadowing_static_db"])
        self.correlation_m = float(p["shadowing_correlation_m"])

    def describe(self) -> str:
        return ", ".join(f"#{i} ({r[0]:.2f}, {r[1]:.2f}, {r[2]:.2f}) A={c.A:.1f} n={c.n:.2f} sigma={s:.1f} dB"
                         for i, (r, c, s) in enumerate(zip(self.readers, self.calibrations, self.sigma_db))) \
            + (f"; static shadowing {self.static_db:.1f} dB over {self.correlation_m:.1f} m" if self.static_db > 0.0 else "")


# --------------------------------------------------------------------------------------------
# /zigbee/rssi: sensor_msgs/PointCloud, one point per reader that reported
# --------------------------------------------------------------------------------------------

def make_rssi_cloud(stamp, readers: np.ndarray, readings: Sequence[tuple[int, float]], tag_id: int = 0) -> PointCloud:
    """The readings of one stamp of one tag: points = the reporting readers' positions, channels
    rssi_dbm, reader_id (the reader's index in the layout) and tag_id (the tag's index, one value
    per point)."""
    msg = PointCloud()
    msg.header.stamp = stamp
    msg.header.frame_id = "map"
    msg.points = [Point32(x=float(readers[i][0]), y=float(readers[i][1]), z=float(readers[i][2])) for i, _ in readings]
    msg.channels = [ChannelFloat32(name=RSSI_CHANNEL, values=[float(r) for _, r in readings]),
                    ChannelFloat32(name=ID_CHANNEL, values=[float(i) for i, _ in readings]),
                    ChannelFloat32(name=TAG_CHANNEL, values=[float(tag_id)] * len(readings))]
    return msg


def rssi_cloud_tag(msg: PointCloud) -> int | None:
    """The tag of a /zigbee/rssi message: its tag_id channel's value (one per point, all the same
    non-negative integer); 0 without a tag_id channel (a bag from before tags), or with an empty
    one on an empty message; None when the channel is malformed (parse_rssi_cloud rejects it)."""
    values = next((list(c.values) for c in msg.channels if c.name == TAG_CHANNEL), None)
    if values is None or (not values and not msg.points):
        return 0
    if len(values) != len(msg.points):
        return None
    first = values[0]
    if not math.isfinite(first) or first != int(first) or first < 0 or any(v != first for v in values):
        return None
    return int(first)


def parse_rssi_cloud(msg: PointCloud, layout: Layout) -> tuple[list[tuple[int, float]], dict[str, int]]:
    """Valid (reader index, RSSI dBm) pairs of a /zigbee/rssi message, and the rejections by reason.

    A malformed message (missing channel, lengths that disagree, a tag_id channel that is not one
    non-negative integer per point: :func:`rssi_cloud_tag`) is rejected whole; otherwise each
    reading is checked on its own: an id that is not an integer index of the layout, a point that is
    not where that reader is, a non-finite or impossible RSSI.
    """
    rejected: dict[str, int] = {}
    channels = {c.name: list(c.values) for c in msg.channels}
    n = len(msg.points)
    if RSSI_CHANNEL not in channels or ID_CHANNEL not in channels or \
            len(channels[RSSI_CHANNEL]) != n or len(channels[ID_CHANNEL]) != n or msg.header.frame_id not in ("map", "") \
            or rssi_cloud_tag(msg) is None:
        return [], {"malformed_message": 1}
    valid: list[tuple[int, float]] = []
    seen: set[int] = set()
    for point, rssi, reader_id in zip(msg.points, channels[RSSI_CHANNEL], channels[ID_CHANNEL]):
        reason = _reading_problem(point, rssi, reader_id, layout, seen)
        if reason:
            rejected[reason] = rejected.get(reason, 0) + 1
            continue
        seen.add(int(reader_id))
        valid.append((int(reader_id), float(rssi)))
    return valid, rejected


def _reading_problem(point, rssi: float, reader_id: float, layout: Layout, seen: set[int]) -> str:
    if not (math.isfinite(rssi) and math.isfinite(reader_id)):
        return "non_finite"
    if reader_id != int(reader_id) or not 0 <= int(reader_id) < len(layout.readers):
        return "unknown_reader"
    if int(reader_id) in seen:
        return "duplicate_reader"
    position = np.array([point.x, point.y, point.z], dtype=float)
    if not np.all(np.isfinite(position)):
        return "non_finite"
    if np.linalg.norm(position - layout.readers[int(reader_id)]) > layout.tolerance:
        return "reader_position_mismatch"
    if not -150.0 <= rssi <= 30.0:
        return "rssi_out_of_range"
    return ""


# --------------------------------------------------------------------------------------------
# Poses and diagnostics
# --------------------------------------------------------------------------------------------

def make_pose_with_covariance(stamp, pose: np.ndarray, covariance3: np.ndarray) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = "map"
    msg.pose.pose = pose_to_msg(pose)
    msg.pose.covariance = covariance_3x3_to_6x6(covariance3)
    return msg


def make_fix_message(stamp, xy: np.ndarray, covariance2: np.ndarray) -> PoseWithCovarianceStamped:
    """A position fix: heading 0 with a huge yaw variance (a fix has no heading)."""
    covariance3 = np.zeros((3, 3))
    covariance3[:2, :2] = covariance2
    covariance3[2, 2] = UNKNOWN_VARIANCE
    return make_pose_with_covariance(stamp, np.array([xy[0], xy[1], 0.0]), covariance3)


def make_diagnostics(stamp, name: str, level: int, message: str, values: Mapping[str, Any]) -> DiagnosticArray:
    status = DiagnosticStatus(name=name, hardware_id="zigbee", level=level, message=message)
    status.values = [KeyValue(key=str(k), value=_format(v)) for k, v in values.items()]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp
    return msg


def _format(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_format(float(v)) if isinstance(v, (float, np.floating)) else str(v) for v in value) + "]"
    return str(value)


def add_counts(total: dict[str, int], more: Mapping[str, int], prefix: str = "") -> None:
    for key, count in more.items():
        total[prefix + key] = total.get(prefix + key, 0) + count


OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
