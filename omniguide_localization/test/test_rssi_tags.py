"""/zigbee/rssi's tag_id channel (omniguide_localization.common), on messages alone (no DDS):
absent = tag 0 (a bag from before tags), present = its value, malformed = the message rejected."""
from __future__ import annotations

import numpy as np
import pytest

from omniguide_core.localization.radio import ReaderCalibration

READERS = np.array([[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]])
READINGS = [(0, -60.0), (2, -65.0)]


class _Layout:
    readers = READERS
    calibrations = [ReaderCalibration(-50.0, 2.5)] * 3
    tolerance = 0.05


def cloud(tag_values=None, tag_id: int = 0):
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import ChannelFloat32

    from omniguide_localization.common import TAG_CHANNEL, make_rssi_cloud
    msg = make_rssi_cloud(Time(sec=1), READERS, READINGS, tag_id)
    if tag_values == "absent":
        msg.channels = [c for c in msg.channels if c.name != TAG_CHANNEL]
    elif tag_values is not None:
        msg.channels = [c for c in msg.channels if c.name != TAG_CHANNEL] + \
            [ChannelFloat32(name=TAG_CHANNEL, values=[float(v) for v in tag_values])]
    return msg


def test_make_rssi_cloud_carries_the_tag_one_value_per_point():
    msg = cloud(tag_id=3)
    channels = {c.name: list(c.values) for c in msg.channels}
    assert channels["tag_id"] == [3.0, 3.0]
    assert channels["reader_id"] == [0.0, 2.0] and channels["rssi_dbm"] == [-60.0, -65.0]
    assert {c.name: list(c.values) for c in cloud().channels}["tag_id"] == [0.0, 0.0]   # the single robot


def test_without_a_tag_id_channel_a_message_is_tag_0_and_parses_as_before():
    from omniguide_localization.common import parse_rssi_cloud, rssi_cloud_tag
    msg = cloud("absent")
    assert [c.name for c in msg.channels] == ["rssi_dbm", "reader_id"]
    assert rssi_cloud_tag(msg) == 0
    assert parse_rssi_cloud(msg, _Layout) == (READINGS, {})


def test_with_a_tag_id_channel_the_message_is_that_tag():
    from omniguide_localization.common import parse_rssi_cloud, rssi_cloud_tag
    for tag in (0, 1, 7):
        msg = cloud(tag_id=tag)
        assert rssi_cloud_tag(msg) == tag
        assert parse_rssi_cloud(msg, _Layout) == (READINGS, {})


@pytest.mark.parametrize("values", [[1.0], [1.0, 1.0, 1.0], [], [1.5, 1.5], [1.0, 2.0], [-1.0, -1.0],
                                    [float("nan")] * 2, [float("inf")] * 2],
                         ids=["short", "long", "empty", "not_integer", "two_tags", "negative", "nan", "inf"])
def test_a_malformed_tag_id_channel_rejects_the_message(values):
    from omniguide_localization.common import parse_rssi_cloud, rssi_cloud_tag
    msg = cloud(values)
    assert rssi_cloud_tag(msg) is None
    assert parse_rssi_cloud(msg, _Layout) == ([], {"malformed_message": 1})
