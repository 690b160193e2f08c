"""Emulated hosts for a graph run: one Linux network namespace per host, on a switch of the run's own.

``--hosts robot,infra`` puts the robot's loop (simulator, bridge, controller) on one host and the
ZigBee side (emulator, localizer, EKF) and the recorder on another, as a museum would run them:
the loop on the robot's computer, the readers reporting to an infrastructure server. Each host is
a namespace with its loopback up and one veth into a Linux bridge that lives in a switch namespace
of the run, so the hosts share one private /24 and DDS discovers across it with its default
multicast (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET), exactly as separate computers on a LAN would.
Nothing is created in, or moved out of, the namespace this process runs in: every interface lives
in a namespace of the run and goes with it.

This module is ROS-free: the placement spelling, the address plan and the ``ip`` calls. The
orchestrator (:mod:`omniguide_cli.orchestrate`) starts each node through :meth:`EmulatedHosts.command`.
"""
from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import ipaddress
import json
import os
import re
import shutil
import subprocess
from collections.abc import Iterator, Sequence

RECORDER = "recorder"
# Where a real deployment puts them; the recorder sits with the infrastructure server, so in a
# run on dead reckoning (no localization nodes) every recorded topic still crosses the link.
DEFAULT_PLACEMENT: dict[str, tuple[str, ...]] = {
    "robot": ("simulator", "bridge", "controller"),
    "infra": ("zigbee_emulator", "localizer", "ekf", RECORDER),
}
NAMESPACE_PREFIX = "omniguide-"
SWITCH = "switch"            # the run's switch namespace, so no host may take the name
BRIDGE_DEVICE = "br0"
LINK_DEVICE = "og0"          # each host's end of its veth (a namespace's names are its own)
HOST_NAME = re.compile(r"^[a-z][a-z0-9]{0,15}$")
SUBNET_TEMPLATE = "10.213.{index}.0/24"
CLONE_NEWNET = 0x40000000
IP_TIMEOUT_S = 10.0
# Only the loop's transports that a real network carries: Fast DDS's shared-memory transport would
# otherwise pass samples between "hosts" through /dev/shm, which the namespaces share.
NETWORK_DDS_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}


class HostsError(RuntimeError):
    """The hosts cannot be set up: a bad placement, or no privilege to create namespaces."""


# ------------------------------------------------------------------------------------------
# Placement
# ------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Placement:
    """host -> the nodes (and maybe the recorder) it runs, in the order the hosts were given."""

    hosts: dict[str, tuple[str, ...]]

    def host_of(self, node: str) -> str:
        for host, nodes in self.hosts.items():
            if node in nodes:
                return host
        if node == RECORDER:
            return list(self.hosts)[-1]
        raise HostsError(f"node '{node}' is placed on no host (--hosts {self.spelling()})")

    def nodes_on(self, host: str) -> list[str]:
        nodes = list(self.hosts[host])
        if self.host_of(RECORDER) == host and RECORDER not in nodes:
            nodes.append(RECORDER)
        return nodes

    def check_covers(self, nodes: Sequence[str]) -> None:
        missing = [n for n in nodes if n != RECORDER and not any(n in v for v in self.hosts.values())]
        if missing:
            raise HostsError(f"--hosts places no host for {', '.join(missing)} (--hosts {self.spelling()})")

    def spelling(self) -> str:
        return " ".join(f"{host}:{','.join(nodes)}" for host, nodes in self.hosts.items())


def parse_hosts(tokens: Sequence[str], placeable: Sequence[str]) -> Placement:
    """The placement ``--hosts`` spells: ``robot,infra`` (the default placement of those hosts),
    or ``host:node,node ...`` per host; ``placeable``: the node names (the recorder is one too).
    Unplaced, the recorder goes on the last host."""
    tokens = [t for token in tokens for t in token.split()]
    if not tokens:
        raise HostsError("--hosts needs at least one host")
    if not any(":" in t for t in tokens):
        return _default_hosts([h for t in tokens for h in t.split(",") if h])
    if not all(":" in t for t in tokens):
        raise HostsError(f"--hosts: give every host its nodes (host:node,node) or none of them, got {' '.join(tokens)}")
    known = set(placeable) | {RECORDER}
    hosts: dict[str, tuple[str, ...]] = {}
    seen: dict[str, str] = {}
    for token in tokens:
        host, _, listed = token.partition(":")
        _check_host_name(host, hosts)
        nodes = tuple(n for n in listed.split(",") if n)
        for node in nodes:
            if node not in known:
                raise HostsError(f"--hosts: unknown node '{node}' on host '{host}' (known: {', '.join(sorted(known))})")
            if node in seen:
                raise HostsError(f"--hosts: node '{node}' placed on both '{seen[node]}' and '{host}'")
            seen[node] = host
        hosts[host] = nodes
    return Placement(hosts)


def _default_hosts(names: list[str]) -> Placement:
    if sorted(names) != sorted(DEFAULT_PLACEMENT):
        raise HostsError(f"--hosts {','.join(names)}: without node lists the hosts are "
                         f"{','.join(DEFAULT_PLACEMENT)} (else spell host:node,node per host)")
    return Placement(dict(DEFAULT_PLACEMENT))


def _check_host_name(host: str, hosts: dict) -> None:
    if not HOST_NAME.match(host) or host == SWITCH:
        raise HostsError(f"--hosts: host name '{host}' must be a lowercase letter then up to 15 letters or "
                         f"digits, and not '{SWITCH}'")
    if host in hosts:
        raise HostsError(f"--hosts: host '{host}' given twice")


# ------------------------------------------------------------------------------------------
# Link faults
# ------------------------------------------------------------------------------------------

LINK_FAULT = re.compile(r"^([a-z][a-z0-9]{0,15})@(\d+(?:\.\d*)?):(\d+(?:\.\d*)?)$")


@dataclasses.dataclass(frozen=True)
class LinkFault:
    """``host``'s cable pulled: its switch port down from simulated time ``at_sim_s`` for
    ``down_s`` wall seconds (a network outage lasts real time, as DDS's leases count it)."""

    host: str
    at_sim_s: float
    down_s: float


def parse_link_faults(tokens: Sequence[str], placement: Placement) -> list[LinkFault]:
    """``--link-down HOST@SIM_S:DOWN_S`` as given, in order of their start; refused unless HOST is
    one of the run's hosts and the outages of a host do not overlap."""
    faults = []
    for token in tokens:
        match = LINK_FAULT.match(token)
        if not match:
            raise HostsError(f"--link-down {token}: spell it HOST@SIM_S:DOWN_S (robot@60:5: robot's link down "
                             "for 5 wall seconds from 60 s of simulated time)")
        host, at, down = match.group(1), float(match.group(2)), float(match.group(3))
        if host not in placement.hosts:
            raise HostsError(f"--link-down {token}: no host '{host}' in --hosts {placement.spelling()}")
        if down <= 0.0:
            raise HostsError(f"--link-down {token}: the outage must last more than 0 s")
        faults.append(LinkFault(host, at, down))
    return sorted(faults, key=lambda f: f.at_sim_s)


class LinkFaultSchedule:
    """Takes the links down and up as the faults say, ticked with the run's simulated and wall
    time; ``events`` is what happened, for the run's metrics. ``set_link(host, up)`` does it."""

    def __init__(self, faults: Sequence[LinkFault], set_link) -> None:
        self.pending = list(faults)
        self.down: list[tuple[LinkFault, dict]] = []
        self.set_link = set_link
        self.events: list[dict] = []

    def tick(self, sim_s: float, wall_s: float) -> None:
        for fault, event in list(self.down):
            if wall_s - event["down_wall_s"] >= fault.down_s:
                self.set_link(fault.host, True)
                event.update(up_sim_s=round(sim_s, 3), up_wall_s=round(wall_s, 3))
                self.down.remove((fault, event))
        busy = {fault.host for fault, _ in self.down}
        while self.pending and self.pending[0].at_sim_s <= sim_s and self.pending[0].host not in busy:
            fault = self.pending.pop(0)
            self.set_link(fault.host, False)
            event = {"host": fault.host, "at_sim_s": fault.at_sim_s, "down_s": fault.down_s,
                     "down_sim_s": round(sim_s, 3), "down_wall_s": round(wall_s, 3)}
            self.events.append(event)
            self.down.append((fault, event))
            busy.add(fault.host)

    def restore(self) -> None:
        """Every link up again (a run that ends mid-outage); the outage's end is not a fault's."""
        for fault, event in self.down:
            self.set_link(fault.host, True)
            event["ended_by_run"] = True
        self.down.clear()


# ------------------------------------------------------------------------------------------
# The address plan
# ------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class NetworkPlan:
    """The namespaces and addresses of one run's hosts. ``tag`` (pid-domain) makes the names the
    run's own; the pid first, so a later run can tell a dead run's namespaces from a live one's."""

    tag: str
    hosts: tuple[str, ...]
    subnet: ipaddress.IPv4Network

    def namespace(self, host: str) -> str:
        return f"{NAMESPACE_PREFIX}{self.tag}-{host}"

    @property
    def switch(self) -> str:
        return self.namespace(SWITCH)

    def address(self, host: str) -> ipaddress.IPv4Address:
        return self.subnet.network_address + 1 + self.hosts.index(host)

    def switch_port(self, host: str) -> str:
        return f"p{self.hosts.index(host)}"

    def namespaces(self) -> list[str]:
        return [self.namespace(h) for h in self.hosts] + [self.switch]


def plan_network(hosts: Sequence[str], domain_id: int, pid: int | None = None) -> NetworkPlan:
    """One /24 per run, 10.213.<domain id>.0/24: the domain id is claimed by one run at a time."""
    if not 0 <= domain_id <= 255:
        raise HostsError(f"ROS_DOMAIN_ID {domain_id} does not fit the run's subnet 10.213.<id>.0/24")
    if len(hosts) > 250:
        raise HostsError("at most 250 hosts on a run's /24")
    pid = os.getpid() if pid is None else pid
    return NetworkPlan(f"{pid}-{domain_id}", tuple(hosts),
                       ipaddress.IPv4Network(SUBNET_TEMPLATE.format(index=domain_id)))


def stale_namespaces(names: Sequence[str], alive) -> list[str]:
    """Of ``names``, those this module made for a process that is gone (``alive(pid)`` false)."""
    stale = []
    for name in names:
        match = re.match(rf"^{re.escape(NAMESPACE_PREFIX)}(\d+)-\d+-[a-z][a-z0-9]*$", name)
        if match and not alive(int(match.group(1))):
            stale.append(name)
    return stale


def open_hosts(spelling: "Sequence[str] | Placement", placeable: Sequence[str], started: Sequence[str],
               domain_id: int) -> "EmulatedHosts":
    """The hosts of a run, created (leave them with ``remove``), placing the ``started`` nodes as
    ``spelling`` says (``placeable``: every node a placement may name)."""
    placement = spelling if isinstance(spelling, Placement) else parse_hosts(spelling, placeable)
    placement.check_covers(started)
    return EmulatedHosts(plan_network(list(placement.hosts), domain_id), placement).__enter__()


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# ------------------------------------------------------------------------------------------
# The namespaces
# ------------------------------------------------------------------------------------------

def ip(*args: str) -> str:
    """``ip args``; HostsError with ip's own message when it fails."""
    try:
        done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT_S)
    except FileNotFoundError as exc:
        raise HostsError("emulated hosts need iproute2's 'ip' command") from exc
    if done.returncode != 0:
        raise HostsError(f"ip {' '.join(args)}: {done.stderr.strip() or f'exit {done.returncode}'}")
    return done.stdout


def namespace_names() -> list[str]:
    return [line.split()[0] for line in ip("netns", "list").splitlines() if line.strip()]


def check_privilege() -> None:
    """HostsError saying what is missing, before anything is created."""
    if shutil.which("ip") is None:
        raise HostsError("emulated hosts (--hosts) need iproute2's 'ip' command, which is not installed")
    probe = f"{NAMESPACE_PREFIX}{os.getpid()}-0-probe"
    try:
        ip("netns", "add", probe)
    except HostsError as exc:
        raise HostsError(f"emulated hosts (--hosts) need root (CAP_SYS_ADMIN and CAP_NET_ADMIN) to create network "
                         f"namespaces; this process cannot ({exc}). Run as root, or run on one host "
                         f"(without --hosts)") from exc
    ip("netns", "del", probe)


class EmulatedHosts:
    """The namespaces of a NetworkPlan: created by :meth:`create`, every one removed by :meth:`remove`."""

    def __init__(self, plan: NetworkPlan, placement: Placement | None = None) -> None:
        self.plan = plan
        self.placement = placement
        self.created: list[str] = []

    def __enter__(self) -> "EmulatedHosts":
        try:
            self.create()
        except BaseException:
            self.remove()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.remove()

    def create(self) -> None:
        check_privilege()
        for name in stale_namespaces(namespace_names(), pid_alive):
            ip("netns", "del", name)
        plan = self.plan
        self._add_namespace(plan.switch)
        ip("-n", plan.switch, "link", "add", BRIDGE_DEVICE, "type", "bridge")
        ip("-n", plan.switch, "link", "set", BRIDGE_DEVICE, "up")
        for host in plan.hosts:
            self._add_host(host)

    def _add_namespace(self, name: str) -> None:
        ip("netns", "add", name)
        self.created.append(name)
        ip("-n", name, "link", "set", "lo", "up")

    def _add_host(self, host: str) -> None:
        plan = self.plan
        ns, port = plan.namespace(host), plan.switch_port(host)
        self._add_namespace(ns)
        # Both ends are made inside the run's namespaces: none ever exists in this process's own.
        ip("-n", plan.switch, "link", "add", port, "type", "veth", "peer", "name", LINK_DEVICE, "netns", ns)
        ip("-n", plan.switch, "link", "set", port, "master", BRIDGE_DEVICE, "up")
        ip("-n", ns, "addr", "add", f"{plan.address(host)}/{plan.subnet.prefixlen}", "dev", LINK_DEVICE)
        ip("-n", ns, "link", "set", LINK_DEVICE, "up", "multicast", "on")
        # DDS discovery is multicast: a host without a default route would have nowhere to send it.
        ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", LINK_DEVICE)

    def remove(self) -> None:
        """Delete the namespaces made here (their interfaces go with them); missing ones are fine."""
        for name in reversed(self.created):
            with contextlib.suppress(HostsError):
                ip("netns", "del", name)
        self.created.clear()

    def set_link(self, host: str, up: bool) -> None:
        """``host``'s port on the switch up or down: the host sees its carrier go, as when a cable
        is pulled; its own interface and addresses stay, so the nodes on it still talk to each other."""
        ip("-n", self.plan.switch, "link", "set", self.plan.switch_port(host), "up" if up else "down")

    def command(self, host: str, argv: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.plan.namespace(host), *argv]

    def node_command(self, node: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run on the host the placement gives ``node``."""
        return self.command(self.placement.host_of(node), argv)

    def namespace_of(self, node: str) -> str:
        return self.plan.namespace(self.placement.host_of(node))

    def link_bytes(self) -> dict[str, dict[str, int]]:
        """Per host, the bytes its link has sent and received: what crossed the network."""
        counts = {}
        for host in self.plan.hosts:
            info = json.loads(ip("-n", self.plan.namespace(host), "-s", "-j", "link", "show", LINK_DEVICE))
            stats = info[0]["stats64"]
            counts[host] = {"tx_bytes": int(stats["tx"]["bytes"]), "rx_bytes": int(stats["rx"]["bytes"])}
        return counts

    def describe(self) -> dict:
        """What a run's metrics say of its hosts: each one's namespace, address and nodes."""
        return {host: {"namespace": self.plan.namespace(host), "address": str(self.plan.address(host)),
                       "placed": self.placement.nodes_on(host) if self.placement else []}
                for host in self.plan.hosts}


@contextlib.contextmanager
def inside_namespace(name: str) -> Iterator[None]:
    """Run the block's calling thread in network namespace ``name``; sockets (and threads) it
    creates stay there after the block, the thread itself comes back."""
    with open("/proc/thread-self/ns/net") as home:
        enter_namespace(name)
        try:
            yield
        finally:
            _setns(home.fileno())


def enter_namespace(name: str) -> None:
    """Move the calling thread (only) into network namespace ``name`` for good."""
    with open(f"/run/netns/{name}") as target:
        _setns(target.fileno())


def _setns(fd: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.setns(fd, CLONE_NEWNET) != 0:
        raise HostsError(f"setns: {os.strerror(ctypes.get_errno())}")
