"""The addresses a wildcard host lists (src/halfstep/server/interfaces.py)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess

import pytest

from halfstep.server.interfaces import bracketed, interface_addresses, ordered


def test_ordered_keeps_each_once_drops_link_local_and_puts_loopback_last() -> None:
    given = ["127.0.0.1", "192.168.1.20", "fe80::1", "::1", "fd00::2", "192.168.1.20", "10.0.0.5"]
    assert ordered(given) == ["192.168.1.20", "fd00::2", "10.0.0.5", "127.0.0.1", "::1"]
    assert [bracketed(a) for a in ("10.0.0.5", "fd00::2")] == ["10.0.0.5", "[fd00::2]"]


@pytest.mark.skipif(shutil.which("ip") is None, reason="no ip command (iproute2) to compare with")
def test_the_kernels_addresses_are_those_ip_shows() -> None:
    """The ioctl and /proc/net/if_inet6 against ``ip -o addr`` (each interface's
    primary IPv4 address; every IPv6 one).

    Compared on a still moment: a test running beside this one (``make
    test`` runs several) may add or remove a network namespace's veth, so
    the kernel is read between two ``ip`` readings that agree."""
    ipv6 = os.path.exists("/proc/net/if_inet6")  # IPv6 enabled
    for _ in range(20):
        shown = _ip_addresses()
        kernel_v4 = interface_addresses(socket.AF_INET)
        kernel_v6 = interface_addresses(socket.AF_INET6) if ipv6 else []
        if _addresses(_ip_addresses()) == _addresses(shown):
            break
    else:
        pytest.fail("the interfaces kept changing")
    v4 = [line.split()[3].split("/")[0] for line in shown if line.split()[2] == "inet"]
    v6 = [line.split()[3].split("/")[0] for line in shown if line.split()[2] == "inet6"]
    assert set(kernel_v4) <= set(v4) | {"127.0.0.1"}
    if ipv6:
        assert set(ordered([*v6, "::1"])) == set(kernel_v6)
    assert kernel_v4[-1] == "127.0.0.1"
    # one IPv4 address an interface at least: the first one each shows
    firsts = {line.split()[1]: line.split()[3].split("/")[0] for line in reversed(shown)
              if line.split()[2] == "inet"}  # fmt: skip
    assert set(firsts.values()) <= set(kernel_v4)


def _addresses(shown: list[str]) -> list[list[str]]:
    """Each line's interface, family and address (not its lifetimes, which count down)."""
    return [line.split()[1:4] for line in shown]


def _ip_addresses() -> list[str]:
    return subprocess.run(
        ["ip", "-o", "addr"], capture_output=True, text=True, timeout=10, check=True
    ).stdout.splitlines()
