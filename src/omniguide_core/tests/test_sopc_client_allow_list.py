"""The register socket's client allow-list (omniguide_core.sopc.client_allow_list)."""
from __future__ import annotations

import pytest

from omniguide_core.platform.params import ParameterError
from omniguide_core.sopc.client_allow_list import ClientAllowList


def test_addresses_and_networks_admit_exactly_their_clients():
    allow = ClientAllowList(["127.0.0.1", "10.213.5.2", "192.168.7.0/24"])
    assert allow.admits("127.0.0.1") and allow.admits("10.213.5.2")
    assert allow.admits("192.168.7.1") and allow.admits("192.168.7.254")
    assert not allow.admits("10.213.5.3") and not allow.admits("192.168.8.1") and not allow.admits("127.0.0.2")


def test_every_client_only_when_asked_for():
    assert ClientAllowList(["0.0.0.0/0"]).admits("203.0.113.9")


def test_what_is_not_an_ipv4_client_is_never_admitted():
    allow = ClientAllowList(["0.0.0.0/0"])
    assert not allow.admits("::1") and not allow.admits("not-an-address")


@pytest.mark.parametrize("entries, says", [
    ([], "at least one"),
    (["10.0.0.300"], "'10.0.0.300' is not an IPv4"),
    (["10.0.0.1/24"], "'10.0.0.1/24' is not an IPv4"),     # host bits set: a typo of the network
    (["localhost"], "'localhost' is not an IPv4"),
])
def test_a_malformed_list_is_refused_naming_the_parameter(entries, says):
    with pytest.raises(ParameterError) as info:
        ClientAllowList(entries)
    assert "tcp_allow" in str(info.value) and says in str(info.value)
