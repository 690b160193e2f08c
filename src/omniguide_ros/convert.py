"""Message <-> numpy conversions. Poses are (x, y, theta) in metres and radians (REP-103)."""
from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, Quaternion
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

WHEEL_NAMES = ["wheel_1", "wheel_2", "wheel_3", "wheel_4"]


class RejectedMessage(ValueError):
    """An incoming message failed validation; the node counts it and carries on."""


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


def odometry_to_state(msg: Odometry) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp seconds, pose (3,), world velocity (3,)) from nav_msgs/Odometry, validated finite."""
    pose = msg_to_pose(msg.pose.pose)
    yaw = pose[2]
    c, s = math.cos(yaw), math.sin(yaw)
    u, v, w = msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.angular.z
    velocity = np.array([c * u - s * v, s * u + c * v, w])
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(velocity))):
        raise RejectedMessage("odometry with non-finite pose or twist")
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
