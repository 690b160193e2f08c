"""The bridge node applies the encoders' imperfections (issue 14) as the core does: with
``encoder_noise_counts`` and ``encoder_max_rate_hz`` set, the wheel angles it decodes are
counts_to_wheel_angle of ImperfectEncoders.read on the same shaft angles and the same jitter
stream (the run's ``seed``), period for period; the ideal defaults decode the counts unchanged.
The node is built in-process and its callback called directly (no discovery, no timing)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros

CONFIG = Path(__file__).resolve().parents[1] / "config"
PERIOD = 0.01
OMEGA = np.array([2.0, -3.0, 4.0, -3.0])       # rad/s at the wheels: 7.6e3, 1.15e4, 1.53e4 counts/s
RATE_LIMIT = 1.2e4                             # counts/s: wheel 3 (index 2) loses counts every period, the others not
NOISE_COUNTS = 0.8
SEED = 5


def bridge_node(tmp_path: Path, overrides: dict):
    import rclpy
    import yaml

    from omniguide_fpga_bridge.bridge_node import BridgeNode
    extra = tmp_path / "bridge_overrides.yaml"
    extra.write_text(yaml.safe_dump({"bridge": {"ros__parameters": overrides}}))
    rclpy.init(args=["--ros-args", "--params-file", str(CONFIG / "robot.yaml"), "--params-file",
                     str(CONFIG / "bridge.yaml"), "--params-file", str(extra)])
    return BridgeNode()


def joint_state(t: float, position):
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header
    ns = int(round(t * 1e9))
    return JointState(header=Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9)),
                      name=["wheel_1", "wheel_2", "wheel_3", "wheel_4"], position=list(position))


def decoded_angles(bridge, periods: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """(shaft angles fed, wheel angles the bridge published) over ``periods`` periods."""
    shafts, decoded = [], []
    for k in range(periods):
        shaft = OMEGA * (k * PERIOD) + 0.3
        bridge.on_wheel_states(joint_state(1.0 + k * PERIOD, shaft))
        shafts.append(shaft)
        decoded.append(list(bridge.last_outputs[0].position))
    return np.array(shafts), np.array(decoded)


@pytest.mark.parametrize("imperfect", [True, False], ids=["imperfect", "ideal"])
def test_the_bridge_decodes_what_the_cores_imperfect_encoders_report(imperfect, tmp_path):
    import rclpy

    from omniguide_core.platform.params import RobotParams
    from omniguide_core.scenario.realism import seeded_encoder_rng
    from omniguide_core.sopc.encoder_errors import EncoderImperfections, ImperfectEncoders
    from omniguide_core.sopc.qep import counts_to_wheel_angle, shaft_angle_to_counts
    overrides = {"encoder_noise_counts": NOISE_COUNTS, "encoder_max_rate_hz": RATE_LIMIT, "seed": SEED} \
        if imperfect else {"seed": SEED}
    bridge = bridge_node(tmp_path, overrides)
    try:
        assert bridge.encoder_errors.is_ideal is not imperfect
        shafts, decoded = decoded_angles(bridge)
        lost = bridge.encoders.lost_counts
    finally:
        bridge.close()
        bridge.destroy_node()
        rclpy.shutdown()
    params = RobotParams()
    errors = EncoderImperfections(NOISE_COUNTS, RATE_LIMIT) if imperfect else EncoderImperfections()
    encoders = ImperfectEncoders(errors, seeded_encoder_rng(SEED) if imperfect else None)
    expected = np.array([counts_to_wheel_angle(encoders.read(np.asarray(shaft_angle_to_counts(s, params)), PERIOD),
                                               params) for s in shafts])
    assert np.array_equal(decoded, expected)
    if imperfect:
        # 1.53e4 counts/s against 1.2e4 allowed: 32.8 counts lost in each of the 59 periods that move
        per_period = OMEGA[2] * PERIOD * params.counts_per_wheel_rev / (2 * np.pi) - RATE_LIMIT * PERIOD
        assert lost[2] == pytest.approx(59 * per_period, abs=59)
        assert lost[0] == lost[1] == lost[3] == 0
    else:
        assert not lost.any()
