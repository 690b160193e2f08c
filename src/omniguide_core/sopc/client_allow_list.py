"""Which clients the register socket serves: an allow-list of addresses and networks.

The socket stands where the SoPC's lwIP server sat on the robot's own network; reachable from
another host (``tcp_host`` bound to an interface), it must still answer only the machines that
drive the robot. A client outside the list is refused when its connection is accepted, before a
byte of it is read, and counted.
"""
from __future__ import annotations

import ipaddress
from collections.abc import Sequence

from omniguide_core.platform.params import ParameterError


class ClientAllowList:
    """``entries``: IPv4 addresses ("10.0.0.2") or networks ("10.0.0.0/24"); "0.0.0.0/0" admits every client."""

    def __init__(self, entries: Sequence[str], name: str = "tcp_allow") -> None:
        if not entries:
            raise ParameterError(f"parameter '{name}' must list at least one client address")
        self.networks = [self._network(entry, name) for entry in entries]

    @staticmethod
    def _network(entry: str, name: str) -> ipaddress.IPv4Network:
        try:
            return ipaddress.IPv4Network(entry.strip(), strict=True)
        except ValueError as exc:
            raise ParameterError(f"parameter '{name}': '{entry}' is not an IPv4 address or network ({exc})") from exc

    def admits(self, address: str) -> bool:
        try:
            client = ipaddress.IPv4Address(address)
        except ValueError:
            return False   # not IPv4 (the socket is IPv4 only): nothing on the list can match it
        return any(client in network for network in self.networks)
