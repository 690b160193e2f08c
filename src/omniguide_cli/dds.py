"""DDS plumbing: domain ids claimed with lock files, so two graphs or test runs on one machine never
share one; the recorder's transport on one host; and the graph's (OMNIGUIDE_TRANSPORT).

An id is held while the open lock file lives (the kernel drops the lock when the process dies,
so a crashed run frees its id). Ids 1..100 keep Fast DDS's port arithmetic clear of Linux's
ephemeral port range.
"""
from __future__ import annotations

import atexit
import fcntl
import os
import tempfile
from collections.abc import Mapping, MutableMapping
from pathlib import Path
from typing import IO

DOMAIN_IDS = range(1, 101)
LOCK_DIR = Path(tempfile.gettempdir()) / "omniguide-dds-domains"


def claim_domain_id(seed: int, ids: range = DOMAIN_IDS) -> tuple[int, IO]:
    """(domain id, open lock file) for the first id from ``seed`` on that no process holds."""
    LOCK_DIR.mkdir(exist_ok=True)
    n = len(ids)
    for k in range(n):
        domain = ids[(seed + k) % n]
        fh = open(LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        return domain, fh
    raise RuntimeError(f"every DDS domain id {ids.start}..{ids.stop - 1} is held by another process")


# ------------------------------------------------------------------------------------------
# The recorder's transport on one host.
#
# A reader process that stops inside Fast DDS's shared-memory transport (SIGSTOP, a stalled disk,
# a debugger) can hold every writer that pushes to it, and with them the loop it records, for the
# whole stop; over UDP a stopped reader only misses datagrams, which the reliable protocol sends
# again from the writers' histories (benchmarks/stopped_reader.py measures both). Under LOCALHOST
# discovery rmw_fastrtps sets shared memory + UDP itself and ignores FASTDDS_BUILTIN_TRANSPORTS
# and the transports of an XML profile, so the reader leaves that range for Fast DDS's default
# one and takes UDP on 127.0.0.1 only from the profile: the writers stay shared-memory among
# themselves and still discover it, and nothing leaves the host.
UDP_LOOPBACK_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"><profiles>
  <transport_descriptors><transport_descriptor>
    <transport_id>loopback_udp</transport_id><type>UDPv4</type>
    <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
  </transport_descriptor></transport_descriptors>
  <participant profile_name="loopback_udp" is_default_profile="true"><rtps>
    <userTransports><transport_id>loopback_udp</transport_id></userTransports>
    <useBuiltinTransports>false</useBuiltinTransports>
  </rtps></participant>
</profiles></dds>
"""
# Any of these set means the user chose the transports (or another middleware): left alone.
USER_TRANSPORT_KEYS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                       "FASTDDS_BUILTIN_TRANSPORTS", "ROS_STATIC_PEERS")


def udp_loopback_env(env: Mapping[str, str], profile: Path) -> dict[str, str]:
    """The variables that put a one-host reader of ``env`` on UDP over 127.0.0.1 (``profile``:
    where UDP_LOOPBACK_PROFILE is written), or none: across hosts (any discovery range but
    LOCALHOST), on another rmw, or when the user set Fast DDS's transports or peers."""
    if env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        return {}
    if env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return {}
    if any(env.get(key) for key in USER_TRANSPORT_KEYS):
        return {}
    return {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)}


def read_over_udp_loopback(environ: MutableMapping[str, str] = os.environ,
                           profile_dir: Path = Path(tempfile.gettempdir())) -> dict[str, str]:
    """Puts this process's next DDS participant on UDP over 127.0.0.1 when udp_loopback_env says
    so (call before rclpy.init): writes the profile into ``profile_dir``, updates ``environ`` and
    returns what it set. The profile file lives as long as the process."""
    profile = profile_dir / f"omniguide-udp-loopback-{os.getpid()}.xml"
    changes = udp_loopback_env(environ, profile)
    if changes:
        profile.write_text(UDP_LOOPBACK_PROFILE)
        atexit.register(profile.unlink, missing_ok=True)
        environ.update(changes)
    return changes


# ------------------------------------------------------------------------------------------
# The graph's transport on one host (OMNIGUIDE_TRANSPORT, ``--transport``).
#
# shm (the default): rmw_fastrtps's own LOCALHOST set, shared memory among the nodes. Fast DDS
# builds boost.interprocess with BOOST_INTERPROCESS_TIMEOUT_WHEN_LOCKING_DURATION_MS = 1000: a
# process killed while it holds the mutex of one of its shared-memory ports (a preempted reader
# on a busy machine) leaves it locked, and every push of a writer to that port waits 1 s for it
# before giving up, one wait per locked port and writer thread (the 1.0 / 2.0 / 3.0 s holds of
# bench stopped_reader's killed cases). udp: every node on UDP over 127.0.0.1 (the recorder's
# profile), with no state shared between processes for a dead one to leave locked. What it costs
# is in README (Reliability).
TRANSPORT_ENV = "OMNIGUIDE_TRANSPORT"
TRANSPORTS = ("shm", "udp")
DEFAULT_TRANSPORT = "shm"
NODE_PROFILE_NAME = "udp-loopback.xml"


def graph_transport(env: Mapping[str, str]) -> str:
    """The transport ``env`` asks of the graph's nodes (TRANSPORT_ENV, else DEFAULT_TRANSPORT)."""
    name = env.get(TRANSPORT_ENV, "").strip() or DEFAULT_TRANSPORT
    if name not in TRANSPORTS:
        raise ValueError(f"{TRANSPORT_ENV}={name!r}: expected one of {', '.join(TRANSPORTS)}")
    return name


def node_transport_env(env: Mapping[str, str], profile_dir: Path) -> dict[str, str]:
    """What the graph's node processes add to ``env`` for its transport: for udp on one host the
    variables of udp_loopback_env, with the profile written into ``profile_dir``; nothing for shm,
    across hosts (their nodes are on UDP already), on another rmw or with the user's own
    transports. The start gate in the orchestrator's process keeps ``env`` as it is: a reader that
    dies with the run, and a participant made after others in one process would not read the
    profile."""
    if graph_transport(env) != "udp":
        return {}
    profile = profile_dir / NODE_PROFILE_NAME
    changes = udp_loopback_env(env, profile)
    if changes:
        profile.write_text(UDP_LOOPBACK_PROFILE)
    return changes
