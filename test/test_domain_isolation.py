"""claimed_ros_domain, the one place the test fixtures set and restore a module's DDS environment."""
from __future__ import annotations

import fcntl
import os

from omniguide_cli.dds import LOCK_DIR
from omniguide_cli.testing import claimed_ros_domain


def test_the_domain_is_set_with_localhost_discovery_then_everything_restored_and_released(monkeypatch):
    outer_domain = os.environ["ROS_DOMAIN_ID"]      # this module's, from the conftest fixture
    monkeypatch.setenv("ROS_STATIC_PEERS", "192.0.2.7")
    monkeypatch.setenv("ROS_LOCALHOST_ONLY", "1")
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    with claimed_ros_domain(int(outer_domain)) as domain:
        assert domain != int(outer_domain)           # held by the fixture: the next free id
        assert os.environ["ROS_DOMAIN_ID"] == str(domain)
        assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        assert "ROS_STATIC_PEERS" not in os.environ and "ROS_LOCALHOST_ONLY" not in os.environ
    assert os.environ["ROS_DOMAIN_ID"] == outer_domain
    assert os.environ["ROS_STATIC_PEERS"] == "192.0.2.7" and os.environ["ROS_LOCALHOST_ONLY"] == "1"
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ
    with open(LOCK_DIR / f"{domain}.lock", "w") as lock:    # released: another claim can take it
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
