"""Message <-> numpy conversions. Poses are (x, y, theta) in metres and radians (REP-103)."""
from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseWithCovarianceStamped, Quaternion
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

WHEEL_NAMES = ["wheel_1", "wheel_2", "wheel_3", "wheel_4"]


# Beyond this magnitude no number of a state this graph exchanges is physical (positions [m], speeds
# [m/s, rad/s], wheel angles [rad], variances; the 1e6 variances that say "unknown" stay below it),
# and the squares the controller and the filters form still fit a float: larger is corrupt input.
MAX_ABS_STATE = 1e9
# How far ahead of a node's clock (sim time from /clock, or wall time) an incoming stamp may be.
# A message can overtake the /clock of its own period (different topics are not ordered), by a
# period or two; one second is far beyond that, and a stamp further ahead would make every later
# message look late (the nodes only move forward in time).
MAX_STAMP_LEAD_S = 1.0
# How far ahead an event executed at its stamp (an initial pose) may be scheduled: the localizer
# stamps its initial pose init_publish_lead_s (2 s) ahead. Further is a stamp nobody meant.
MAX_SCHEDULE_LEAD_S = 60.0
# |q| of a unit quaternion, as sent in float64 or float32, is within this of 1.
QUATERNION_NORM_TOLERANCE = 0.01


class RejectedMessage(ValueError):
    """An incoming message failed validation; the node counts it and carries on."""


def tally(counters: dict[str, int], key: str) -> None:
    """One more ``key`` in a node's counters (a counter shows on /diagnostics once it happened)."""
    counters[key] = counters.get(key, 0) + 1


def time_to_sec(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def sec_to_time(t: float) -> Time:
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def yaw_to_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def quaternion_to_yaw(q: Quaternion) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def pose_to_msg(pose: np.ndarray) -> Pose:
    msg = Pose()
    msg.position.x, msg.position.y = float(pose[0]), float(pose[1])
    msg.orientation = yaw_to_quaternion(float(pose[2]))
    return msg


def msg_to_pose(msg: Pose) -> np.ndarray:
    return np.array([msg.position.x, msg.position.y, quaternion_to_yaw(msg.orientation)])


def covariance_3x3_to_6x6(cov3: np.ndarray) -> list[float]:
    """(x, y, yaw) covariance into ROS's row-major 6x6 (x, y, z, roll, pitch, yaw)."""
    full = np.zeros((6, 6))
    idx = [0, 1, 5]
    full[np.ix_(idx, idx)] = cov3
    # z, roll, pitch are not estimated on a planar robot: a large variance says so.
    for i in (2, 3, 4):
        full[i, i] = 1e6
    return full.ravel().tolist()


def covariance_6x6_to_3x3(cov: list[float] | np.ndarray) -> np.ndarray:
    full = np.asarray(cov, dtype=float).reshape(6, 6)
    idx = [0, 1, 5]
    return full[np.ix_(idx, idx)]


def make_odometry(stamp: Time, frame_id: str, child_frame_id: str, pose: np.ndarray,
                  world_velocity: np.ndarray, pose_cov: np.ndarray | None = None,
                  twist_cov: np.ndarray | None = None) -> Odometry:
    """nav_msgs/Odometry; the twist is expressed in child_frame_id (body frame) as REP-105 says."""
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose = pose_to_msg(pose)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    vx, vy, wz = world_velocity
    msg.twist.twist.linear.x = float(c * vx + s * vy)
    msg.twist.twist.linear.y = float(-s * vx + c * vy)
    msg.twist.twist.angular.z = float(wz)
    if pose_cov is not None:
        msg.pose.covariance = covariance_3x3_to_6x6(pose_cov)
    if twist_cov is not None:
        msg.twist.covariance = covariance_3x3_to_6x6(twist_cov)
    return msg


def clock_now_s(node) -> float:
    """The node's clock in seconds: sim time (/clock) with use_sim_time, else wall time."""
    return node.get_clock().now().nanoseconds * 1e-9


def check_stamp(stamp_s: float, now_s: float, max_lead_s: float = MAX_STAMP_LEAD_S,
                newest_s: float | None = None) -> float:
    """``stamp_s``, unless it is negative (no time of a graph whose clock starts at 0) or more than
    ``max_lead_s`` ahead of ``now_s``, the receiving node's clock: RejectedMessage then.

    A clock still at 0 has not started: rclpy reads 0 until a node's first /clock, and which of a
    node's subscriptions is served first is the executor's choice. Refusing by that 0 would lose
    every message beyond 1 s until the first /clock (CI saw an EKF lose 0.4 s of wheel states so);
    judging nothing would take a far-future stamp for the node's time, every later message then
    late (seen on the events executor). So before the clock, a stamp is judged against
    ``newest_s``, the newest one the node accepted on that topic (:class:`StampGuard` keeps it):
    a topic's stamps step from period to period. Only a first message before any /clock cannot be
    judged."""
    if stamp_s < 0.0:
        raise RejectedMessage(f"negative stamp {stamp_s:.9g} s")
    if now_s > 0.0:
        reference, what = now_s, "the clock"
    elif newest_s is not None:
        reference, what = newest_s, "the newest stamp on its topic (no /clock yet)"
    else:
        return stamp_s
    if stamp_s > reference + max_lead_s:
        raise RejectedMessage(f"stamp {stamp_s:.9g} s is {stamp_s - reference:.6g} s ahead of {what} "
                              f"(at most {max_lead_s:g} s)")
    return stamp_s


class StampGuard:
    """:func:`check_stamp` per topic (or any key), each judged against the node's clock and the
    newest stamp accepted under its key."""

    def __init__(self) -> None:
        self.newest: dict[str, float] = {}

    def check(self, key: str, stamp_s: float, now_s: float, max_lead_s: float = MAX_STAMP_LEAD_S) -> float:
        check_stamp(stamp_s, now_s, max_lead_s, self.newest.get(key))
        if stamp_s > self.newest.get(key, -1.0):
            self.newest[key] = stamp_s
        return stamp_s


def bounded_vector(values, length: int, what: str, limit: float = MAX_ABS_STATE) -> np.ndarray:
    """finite_vector, and no value beyond +-limit, else RejectedMessage."""
    array = finite_vector(values, length, what)
    if np.any(np.abs(array) > limit):
        raise RejectedMessage(f"{what}: value beyond +-{limit:g} in {array.tolist()}")
    return array


def checked_pose(msg: Pose, what: str) -> np.ndarray:
    """(x, y, theta) of a Pose whose position is finite and within MAX_ABS_STATE and whose
    orientation is a unit quaternion, else RejectedMessage."""
    position = [msg.position.x, msg.position.y, msg.position.z]
    bounded_vector(position, 3, f"{what} position")
    q = msg.orientation
    norm = math.hypot(q.x, q.y, q.z, q.w)
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:   # also False for a NaN
        raise RejectedMessage(f"{what} orientation: not a unit quaternion (|q| = {norm:.6g})")
    return msg_to_pose(msg)


def checked_covariance(values, what: str) -> np.ndarray:
    """The (x, y, yaw) block of a row-major 6x6 covariance that is finite, within MAX_ABS_STATE and
    symmetric, else RejectedMessage."""
    full = bounded_vector(values, 36, what).reshape(6, 6)
    if not np.allclose(full, full.T):
        raise RejectedMessage(f"{what}: not symmetric")
    return covariance_6x6_to_3x3(full)


def checked_map_pose(msg: PoseWithCovarianceStamped, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(pose (3,), (x, y, yaw) covariance (3, 3)) of a pose with covariance in the map (frame 'map',
    or unset): checked_pose, checked_covariance and positive semi-definite, else RejectedMessage."""
    if msg.header.frame_id not in ("map", ""):
        raise RejectedMessage(f"{what} in frame '{msg.header.frame_id}', not 'map'")
    pose = checked_pose(msg.pose.pose, what)
    covariance = checked_covariance(msg.pose.covariance, f"{what} covariance")
    if np.min(np.linalg.eigvalsh(covariance)) < 0.0:
        raise RejectedMessage(f"{what} covariance: not positive semi-definite")
    return pose, covariance


def odometry_to_state(msg: Odometry) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp seconds, pose (3,), world velocity (3,)) from nav_msgs/Odometry; RejectedMessage
    unless the pose passes checked_pose and the planar twist is finite and within MAX_ABS_STATE."""
    pose = checked_pose(msg.pose.pose, "odometry pose")
    u, v, w = bounded_vector([msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.angular.z],
                             3, "odometry twist")
    c, s = math.cos(pose[2]), math.sin(pose[2])
    velocity = np.array([c * u - s * v, s * u + c * v, w])
    return time_to_sec(msg.header.stamp), pose, velocity


def make_joint_state(stamp: Time, frame_id: str, names: list[str], position=None, velocity=None,
                     effort=None) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = [float(v) for v in position] if position is not None else []
    msg.velocity = [float(v) for v in velocity] if velocity is not None else []
    msg.effort = [float(v) for v in effort] if effort is not None else []
    return msg


def finite_vector(values, length: int, what: str) -> np.ndarray:
    """Validate an incoming array: right length and finite, else RejectedMessage."""
    array = np.asarray(values, dtype=float)
    if array.shape != (length,):
        raise RejectedMessage(f"{what}: expected {length} values, got {array.size}")
    if not np.all(np.isfinite(array)):
        raise RejectedMessage(f"{what}: non-finite value in {array.tolist()}")
    return array
