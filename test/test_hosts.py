"""The emulated hosts' plan without root: the --hosts spelling, the address plan, the namespace
names and which leftovers a run may clean up (omniguide_cli.hosts). The namespaces themselves
are made by test/test_hosts_graph.py, which needs root."""
from __future__ import annotations

import ipaddress

import pytest

from omniguide_cli.hosts import (
    DEFAULT_PLACEMENT,
    NAMESPACE_PREFIX,
    HostsError,
    LinkFault,
    LinkFaultSchedule,
    Placement,
    parse_hosts,
    parse_link_faults,
    plan_network,
    stale_namespaces,
)
from omniguide_cli.orchestrate import NODE_EXECUTABLES

NODES = list(NODE_EXECUTABLES)


@pytest.mark.parametrize("tokens", [["robot,infra"], ["robot", "infra"], ["infra,robot"]])
def test_bare_hosts_get_the_default_placement(tokens):
    placement = parse_hosts(tokens, NODES)
    assert placement.hosts == DEFAULT_PLACEMENT
    assert [placement.host_of(n) for n in ("simulator", "bridge", "controller")] == ["robot"] * 3
    assert [placement.host_of(n) for n in ("zigbee_emulator", "localizer", "ekf", "recorder")] == ["infra"] * 4


def test_an_explicit_placement_is_taken_as_spelt_and_the_recorder_goes_last_unless_placed():
    placement = parse_hosts(["robot:simulator,bridge", "brain:controller,ekf", "infra:zigbee_emulator,localizer"], NODES)
    assert list(placement.hosts) == ["robot", "brain", "infra"]
    assert placement.host_of("controller") == "brain" and placement.host_of("recorder") == "infra"
    assert placement.nodes_on("infra") == ["zigbee_emulator", "localizer", "recorder"]
    placed = parse_hosts(["robot:simulator,bridge,controller,recorder", "infra:ekf"], NODES)
    assert placed.host_of("recorder") == "robot" and placed.nodes_on("infra") == ["ekf"]
    # one token with spaces (a Python caller's single string) reads the same
    assert parse_hosts(["robot:simulator,bridge,controller infra:ekf"], NODES).hosts == \
        parse_hosts(["robot:simulator,bridge,controller", "infra:ekf"], NODES).hosts


@pytest.mark.parametrize("tokens, says", [
    ([], "at least one host"),
    (["robot,lab"], "without node lists the hosts are robot,infra"),
    (["robot"], "without node lists"),
    (["robot:simulator", "infra"], "every host its nodes"),
    (["robot:simulator,bridge", "infra:bridge"], "node 'bridge' placed on both 'robot' and 'infra'"),
    (["robot:simulator,brige"], "unknown node 'brige'"),
    (["robot:simulator", "robot:bridge"], "host 'robot' given twice"),
    (["Robot:simulator"], "host name 'Robot'"),
    (["switch:simulator"], "not 'switch'"),
    (["a-b:simulator"], "host name 'a-b'"),
])
def test_a_placement_that_cannot_work_is_refused_saying_why(tokens, says):
    with pytest.raises(HostsError) as info:
        parse_hosts(tokens, NODES)
    assert says in str(info.value)


def test_every_node_a_run_starts_must_be_placed():
    placement = parse_hosts(["robot:simulator,bridge", "infra:ekf"], NODES)
    placement.check_covers(["simulator", "bridge", "recorder"])   # the recorder goes last
    with pytest.raises(HostsError, match="places no host for controller"):
        placement.check_covers(["simulator", "bridge", "controller"])


def test_the_address_plan_gives_each_host_its_own_address_on_the_runs_own_slash_24():
    plan = plan_network(["robot", "infra", "third"], domain_id=42, pid=1234)
    assert plan.subnet == ipaddress.IPv4Network("10.213.42.0/24")
    addresses = [plan.address(h) for h in plan.hosts]
    assert [str(a) for a in addresses] == ["10.213.42.1", "10.213.42.2", "10.213.42.3"]
    assert all(a in plan.subnet for a in addresses) and len(set(addresses)) == 3
    assert [plan.namespace(h) for h in plan.hosts] == \
        ["omniguide-1234-42-robot", "omniguide-1234-42-infra", "omniguide-1234-42-third"]
    assert plan.switch == "omniguide-1234-42-switch"
    # interface names must fit Linux's 15 characters; the switch's ports are per host
    assert {len(plan.switch_port(h)) for h in plan.hosts} <= set(range(1, 16))
    assert len({plan.switch_port(h) for h in plan.hosts}) == 3
    other_run = plan_network(["robot", "infra"], domain_id=43, pid=1234)
    assert not set(other_run.namespaces()) & set(plan.namespaces())
    assert other_run.subnet != plan.subnet


def test_a_domain_id_that_does_not_fit_the_subnet_is_refused():
    with pytest.raises(HostsError, match="does not fit"):
        plan_network(["robot"], domain_id=300)


def test_only_this_modules_namespaces_of_dead_runs_count_as_stale():
    names = [f"{NAMESPACE_PREFIX}111-5-robot", f"{NAMESPACE_PREFIX}111-5-switch", f"{NAMESPACE_PREFIX}222-6-infra",
             "omniguide-robot", "someone-elses", f"{NAMESPACE_PREFIX}abc-5-robot", "omniguide-111-5-Robot"]
    alive = {222}.__contains__
    assert stale_namespaces(names, alive) == [f"{NAMESPACE_PREFIX}111-5-robot", f"{NAMESPACE_PREFIX}111-5-switch"]


def test_placement_spelling_round_trips():
    placement = Placement({"robot": ("simulator", "bridge"), "infra": ("ekf",)})
    assert parse_hosts(placement.spelling().split(), NODES) == placement


def test_link_faults_are_spelt_host_at_sim_time_for_wall_seconds_and_checked():
    placement = parse_hosts(["robot,infra"], NODES)
    assert parse_link_faults(["robot@66:30", "infra@52.5:1"], placement) == [
        LinkFault("infra", 52.5, 1.0), LinkFault("robot", 66.0, 30.0)]
    for bad, why in (("robot@66", "spell it"), ("robot:66:1", "spell it"), ("third@1:1", "no host 'third'"),
                     ("robot@1:0", "more than 0 s"), ("robot@-1:1", "spell it")):
        with pytest.raises(HostsError, match=why):
            parse_link_faults([bad], placement)


def test_the_schedule_pulls_a_cable_at_its_sim_time_and_plugs_it_after_its_wall_seconds():
    calls = []
    schedule = LinkFaultSchedule([LinkFault("robot", 10.0, 5.0), LinkFault("robot", 11.0, 1.0)],
                                 lambda host, up: calls.append((host, up)))
    schedule.tick(9.99, 100.0)
    assert calls == []
    schedule.tick(10.0, 100.0)                  # down at sim 10 s
    schedule.tick(12.0, 104.9)                  # the second is due, but robot's cable is out already
    assert calls == [("robot", False)]
    schedule.tick(12.5, 105.0)                  # 5 wall s later: up, and the second one down at once
    assert calls == [("robot", False), ("robot", True), ("robot", False)]
    schedule.tick(13.0, 105.5)
    schedule.restore()                          # the run ended mid-outage
    assert calls[-1] == ("robot", True) and schedule.pending == []
    first, second = schedule.events
    assert (first["down_sim_s"], first["up_sim_s"], first["up_wall_s"] - first["down_wall_s"]) == (10.0, 12.5, 5.0)
    assert second["down_sim_s"] == 12.5 and second.get("ended_by_run") and "up_sim_s" not in second
