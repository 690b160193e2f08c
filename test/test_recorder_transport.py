"""The recorder's transport on one host (dds.udp_loopback_env): UDP on 127.0.0.1 only where the
graph is on one host with rmw_fastrtps's own transports; left alone everywhere else."""
from __future__ import annotations

import os
from pathlib import Path
from xml.etree import ElementTree

import pytest

from omniguide_cli import dds

PROFILE = Path("/tmp/profile.xml")
ONE_HOST = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "7"}


def test_one_host_reads_over_udp_on_loopback_from_the_profile():
    assert dds.udp_loopback_env(ONE_HOST, PROFILE) == {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "FASTRTPS_DEFAULT_PROFILES_FILE": str(PROFILE)}
    assert dds.udp_loopback_env({**ONE_HOST, "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}, PROFILE)


@pytest.mark.parametrize("extra", [
    {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"},   # --hosts
    {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT"},
    {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"},
    {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"},
    {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"},
    {"FASTDDS_BUILTIN_TRANSPORTS": "SHM"},
    {"ROS_STATIC_PEERS": "192.0.2.7"},
], ids=lambda e: ",".join(e))
def test_across_hosts_another_rmw_or_the_users_own_transports_are_left_alone(extra):
    assert dds.udp_loopback_env({**ONE_HOST, **extra}, PROFILE) == {}
    assert dds.udp_loopback_env({}, PROFILE) == {}      # no range set: Fast DDS's subnet default


def test_the_profile_takes_udp_on_127_0_0_1_only_and_no_builtin_transport():
    root = ElementTree.fromstring(dds.UDP_LOOPBACK_PROFILE)
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    descriptors = root.findall(".//d:transport_descriptor", ns)
    assert [d.findtext("d:type", namespaces=ns) for d in descriptors] == ["UDPv4"]
    assert [a.text for a in root.findall(".//d:interfaceWhiteList/d:address", ns)] == ["127.0.0.1"]
    participant = root.find(".//d:participant", ns)
    assert participant.get("is_default_profile") == "true"
    assert participant.findtext(".//d:useBuiltinTransports", namespaces=ns) == "false"


def test_read_over_udp_loopback_updates_the_environment_and_writes_the_profile(tmp_path):
    # A copy, not os.environ: the change would reach every later test's subprocesses.
    environ = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "7"}
    changes = dds.read_over_udp_loopback(environ, tmp_path)
    profile = Path(environ["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert changes["ROS_AUTOMATIC_DISCOVERY_RANGE"] == environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert profile.parent == tmp_path and profile.read_text() == dds.UDP_LOOPBACK_PROFILE
    assert dds.read_over_udp_loopback(environ, tmp_path) == {}      # a second call: that profile stands
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ
