"""DDS transports on one host: the recorder's (dds.udp_loopback_env), UDP on 127.0.0.1 only where
the graph is on one host with rmw_fastrtps's own transports, left alone everywhere else; and the
graph's nodes' (dds.node_transport_env, OMNIGUIDE_TRANSPORT / --transport), the same profile for
udp, nothing for shm. ROS-free."""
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


# ------------------------------------------------------------------------------------------
# The graph's transport (OMNIGUIDE_TRANSPORT)
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("value, name", [(None, "shm"), ("", "shm"), ("shm", "shm"), ("udp", "udp"), (" udp ", "udp")])
def test_the_graph_transport_is_shared_memory_unless_udp_is_asked(value, name):
    env = dict(ONE_HOST) if value is None else {**ONE_HOST, dds.TRANSPORT_ENV: value}
    assert dds.graph_transport(env) == name


def test_an_unknown_transport_is_refused_naming_the_variable_and_the_choices():
    with pytest.raises(ValueError, match=r"OMNIGUIDE_TRANSPORT='tcp': expected one of shm, udp"):
        dds.graph_transport({dds.TRANSPORT_ENV: "tcp"})


def test_udp_puts_the_nodes_on_the_loopback_profile_written_beside_the_logs(tmp_path):
    changes = dds.node_transport_env({**ONE_HOST, dds.TRANSPORT_ENV: "udp"}, tmp_path)
    profile = tmp_path / dds.NODE_PROFILE_NAME
    assert changes == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)}
    assert profile.read_text() == dds.UDP_LOOPBACK_PROFILE


@pytest.mark.parametrize("extra", [
    {},                                                                                    # shm, the default
    {dds.TRANSPORT_ENV: "udp", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"},
    {dds.TRANSPORT_ENV: "udp", "FASTDDS_BUILTIN_TRANSPORTS": "SHM"},                       # the user's own
    {dds.TRANSPORT_ENV: "udp", "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"},
], ids=["shm", "hosts", "users-transports", "cyclonedds"])
def test_shm_hosts_another_rmw_or_the_users_transports_leave_the_nodes_alone(tmp_path, extra):
    assert dds.node_transport_env({**ONE_HOST, **extra}, tmp_path) == {}
    assert list(tmp_path.iterdir()) == []


def test_the_graph_gives_its_nodes_the_transport_and_the_caller_keeps_its_environment(tmp_path):
    from omniguide_cli.orchestrate import Graph
    env = {**ONE_HOST, dds.TRANSPORT_ENV: "udp"}
    graph = Graph(tmp_path, tmp_path / "params.yaml", env, nodes={})
    assert graph.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert graph.env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(tmp_path / "logs" / dds.NODE_PROFILE_NAME)
    assert env == {**ONE_HOST, dds.TRANSPORT_ENV: "udp"}        # the start gate's range stays LOCALHOST
    assert Graph(tmp_path / "shm", tmp_path / "params.yaml", dict(ONE_HOST), nodes={}).env == ONE_HOST


def test_the_cli_refuses_a_bad_transport_before_anything_starts(tmp_path, capsys, monkeypatch):
    from omniguide_cli.__main__ import main
    monkeypatch.setenv(dds.TRANSPORT_ENV, "tcp")
    assert main(["scenario", "run", "experiment_line", "--out", str(tmp_path / "run")]) == 2
    assert "OMNIGUIDE_TRANSPORT='tcp': expected one of shm, udp" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
