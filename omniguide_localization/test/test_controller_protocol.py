"""The controller's initialization protocol over DDS (wait_for_initial_pose), in lockstep with this
test: hold and publish no state while the feedback frame is arbitrary, execute a base_link goal
from its stamp relative to the feedback pose, ignore map goals, then start the scenario from the
initial pose at the period of its stamp."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.ros

HOLD = (2.0, 3.0, 0.5)            # the feedback (the EKF's prior frame) while initializing
ESTIMATE = (5.0, 6.0, 1.0)        # the initial pose, and the feedback once the EKF has reset to it
GOAL_STAMP, INIT_STAMP, LAST = 0.5, 2.0, 2.6


def to_time(t: float):
    from builtin_interfaces.msg import Time
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_of(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def xy_yaw(pose) -> tuple[float, float, float]:
    return pose.position.x, pose.position.y, 2.0 * math.atan2(pose.orientation.z, pose.orientation.w)


@pytest.fixture(scope="module")
def protocol_run(context, launch, tools, tmp_path_factory):
    import rclpy
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry, Path
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from omniguide_ros.convert import pose_to_msg
    scenario = tmp_path_factory.mktemp("scenario") / "short_route.yaml"
    scenario.write_text(yaml.safe_dump({
        "name": "short_route", "duration_s": 10.0, "initial_pose": [0.0, 0.0, 0.0],
        "trajectory": {"type": "waypoints", "waypoints": [[6.0, 6.5]], "speed_limit_mps": 0.2,
                       "accel_limit_mps2": 0.1}}))
    controller = launch("controller", "controller", {
        "feedback": "fused", "wait_for_initial_pose": True, "scenario_file": str(scenario),
        "feedback_timeout_s": 5.0, "use_sim_time": False})
    node = rclpy.create_node("test_protocol_driver", context=context)
    spinner = tools.Spinner(node)
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    commands: list = []
    arrived = threading.Event()

    def on_command(msg):
        commands.append((stamp_of(msg), list(msg.effort)))
        arrived.set()

    node.create_subscription(JointState, "/wheel_cmd", on_command, reliable)
    spinner.collect(JointState, "/controller/state")
    spinner.collect(Odometry, "/controller/reference")
    spinner.collect(Path, "/controller/path", latched)
    pub_feedback = node.create_publisher(Odometry, "/odometry/filtered", reliable)
    pub_goal = node.create_publisher(PoseStamped, "/goal_pose", 10)
    pub_initial = node.create_publisher(PoseWithCovarianceStamped, "/localization/initial_pose", latched)
    paths_before_init = []
    try:
        tools.wait_for_subscribers(pub_feedback, 1, tools.DISCOVERY_TIMEOUT_S, "the controller")
        tools.wait_for_subscribers(pub_goal, 1, tools.DISCOVERY_TIMEOUT_S, "the controller (goals)")
        for k in range(int(round(LAST / 0.01)) + 1):
            t = k * 0.01
            if k == 10:
                goal = PoseStamped()
                goal.header.stamp, goal.header.frame_id = to_time(GOAL_STAMP), "base_link"
                goal.pose = pose_to_msg(np.array([1.0, 0.0, 0.0]))
                pub_goal.publish(goal)
            if k == 20:
                ignored = PoseStamped()
                ignored.header.stamp, ignored.header.frame_id = to_time(0.2), "map"
                ignored.pose = pose_to_msg(np.array([9.0, 9.0, 0.0]))
                pub_goal.publish(ignored)
            if k == 100:
                paths_before_init = spinner.got("/controller/path")
                initial = PoseWithCovarianceStamped()
                initial.header.stamp, initial.header.frame_id = to_time(INIT_STAMP), "map"
                initial.pose.pose = pose_to_msg(np.array(ESTIMATE))
                pub_initial.publish(initial)
            feedback = Odometry()
            feedback.header.stamp, feedback.header.frame_id, feedback.child_frame_id = to_time(t), "map", "base_link"
            feedback.pose.pose = pose_to_msg(np.array(ESTIMATE if t >= INIT_STAMP - 1e-9 else HOLD))
            arrived.clear()
            count = len(commands)
            pub_feedback.publish(feedback)
            tools.wait_for(lambda: len(commands) > count, tools.EVENT_TIMEOUT_S, f"/wheel_cmd for t={t:.2f}", period=0.001)
        tools.wait_for(lambda: any(abs(stamp_of(m) - LAST) < 1e-6 for m in spinner.got("/controller/state")),
                       tools.EVENT_TIMEOUT_S,
                       "the last state")
        result = {"commands": commands, "states": spinner.got("/controller/state"),
                  "references": spinner.got("/controller/reference"), "paths_before_init": paths_before_init}
    finally:
        spinner.close()
    assert controller.stop() == 0, controller.text()[-2000:]
    return result


def test_nothing_is_evaluated_before_the_initial_pose(protocol_run):
    assert len(protocol_run["commands"]) == int(round(LAST / 0.01)) + 1       # a command every period
    state_stamps = sorted(stamp_of(m) for m in protocol_run["states"])
    assert state_stamps[0] == pytest.approx(INIT_STAMP)                        # the period of its stamp
    assert all(stamp_of(m) >= INIT_STAMP - 1e-9 for m in protocol_run["references"])


def test_a_base_link_goal_is_composed_with_the_feedback_and_a_map_goal_is_ignored(protocol_run):
    paths = protocol_run["paths_before_init"]
    assert paths, "no /controller/path for the relative goal"
    end = xy_yaw(paths[-1].poses[-1].pose)
    expected = (HOLD[0] + math.cos(HOLD[2]), HOLD[1] + math.sin(HOLD[2]), HOLD[2])
    assert np.allclose(end, expected, atol=1e-6)
    start_stamp = stamp_of(paths[-1].poses[0])
    assert all(not np.allclose(xy_yaw(p.poses[-1].pose)[:2], (9.0, 9.0)) for p in paths)
    # the goal trajectory is laid from its stamp: at rest before GOAL_STAMP, moving after
    commands = dict(protocol_run["commands"])
    before = max(abs(v) for t, u in commands.items() if t < GOAL_STAMP - 1e-9 for v in u)
    after = max(abs(v) for t, u in commands.items() if GOAL_STAMP + 0.3 <= t < INIT_STAMP for v in u)
    assert before < 0.05 < after
    assert start_stamp <= GOAL_STAMP + 1e-6


def test_the_scenario_starts_from_the_estimated_pose_at_the_initial_pose_stamp(protocol_run):
    references = sorted(protocol_run["references"], key=stamp_of)
    first = references[0]
    assert stamp_of(first) == pytest.approx(INIT_STAMP)
    assert np.allclose(xy_yaw(first.pose.pose), ESTIMATE, atol=1e-6)
    last = xy_yaw(references[-1].pose.pose)
    direction = np.array([6.0 - ESTIMATE[0], 6.5 - ESTIMATE[1]])
    moved = np.array(last[:2]) - ESTIMATE[:2]
    assert moved @ direction > 0.0                 # on its way to the waypoint from the estimate
