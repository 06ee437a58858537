"""``halfstep fleet`` and the names it is given: an instance is one topic level.

A name with ``+``, ``#`` or ``/`` in it is a topic filter or another arm's
topics, not an arm: ``forget '+'`` would clear every arm on the broker. Bad
names are refused with a clear error (status 2) and nothing is published.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from .broker import Broker, Peer


def fleet_cli(broker: Broker, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "halfstep", "fleet", "--broker-port", str(broker.port), *args],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip


@pytest.fixture
def two_arms(peer: Peer) -> list[str]:
    """Two arms' retained topics, as their serves left them."""
    names = ["keep-a", "keep-b"]
    for name in names:
        peer.publish(f"halfstep/{name}/availability", "offline", retain=True)
        peer.publish(f"halfstep/{name}/motor/0/counter", "7", retain=True)
    return names


@pytest.mark.parametrize("name", ["+", "#", "keep-a/motor", "a b", ""])
def test_forget_refuses_a_name_that_is_not_one_topic_level(
    broker: Broker, peer: Peer, two_arms: list[str], name: str
) -> None:
    result = fleet_cli(broker, "forget", name)
    # Every arm's retained topics are still there.
    late = Peer(broker.port)
    try:
        late.subscribe("halfstep/+/motor/0/counter")
        for arm in two_arms:
            late.wait_value(f"halfstep/{arm}/motor/0/counter", b"7", timeout_s=3)
    finally:
        late.close()
    assert result.returncode == 2, result.stdout + result.stderr
    assert "Traceback" not in result.stderr
    assert "instance" in result.stderr


@pytest.mark.parametrize("name", ["+", "#", "keep-a/x", "a b"])
def test_send_refuses_an_arm_name_that_is_not_one_topic_level(
    broker: Broker, peer: Peer, name: str
) -> None:
    peer.subscribe("halfstep/+/command")
    result = fleet_cli(broker, "send", "--arm", name, "I!!")
    assert result.returncode == 2, result.stdout + result.stderr
    assert "Traceback" not in result.stderr
    assert "instance" in result.stderr


@pytest.mark.parametrize("prefix", ["#", "a/+", "lab/", "/lab", "a b"])
def test_a_prefix_with_a_wildcard_is_refused(broker: Broker, prefix: str) -> None:
    result = fleet_cli(broker, "--prefix", prefix)
    assert result.returncode == 2, result.stdout + result.stderr
    assert "Traceback" not in result.stderr
    assert "--prefix" in result.stderr


def test_an_arm_named_twice_gets_the_line_once(tmp_path: Path, broker: Broker, peer: Peer) -> None:
    # A relative move sent twice moves twice: the names are the set of arms.
    peer.subscribe("halfstep/twice/command")
    result = fleet_cli(broker, "--timeout", "0.5", "send", "--arm", "twice", "--arm", "twice",
                       "C!W!0,L,H,5,1")  # fmt: skip
    assert result.stdout.splitlines() == ["twice: no reply within 0.5 s"]
    first = peer.next("halfstep/twice/command")
    assert first.payload == b"C!W!0,L,H,5,1"
    with pytest.raises(pytest.fail.Exception):
        peer.next("halfstep/twice/command", timeout_s=1.0)


def test_a_reply_without_correlation_data_is_said_and_costs_no_cpu(
    broker: Broker, peer: Peer
) -> None:
    # An arm behind a broker bridge that drops MQTT 5 properties answers with
    # no correlation data: fleet cannot tell whose reply it is. It must say
    # so, and not spin on the reply it cannot place until --timeout.
    import resource
    import threading

    peer.publish("halfstep/lossy/availability", "online", retain=True)
    peer.subscribe("halfstep/lossy/command")

    def answer() -> None:
        message = peer.next("halfstep/lossy/command")
        peer.client.publish(message.properties.ResponseTopic, "OK", 1)

    answering = threading.Thread(target=answer, daemon=True)
    answering.start()
    try:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        result = fleet_cli(broker, "--timeout", "4", "send", "--arm", "lossy", "I!!")
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    finally:
        answering.join(20)
        peer.publish("halfstep/lossy/availability", b"", retain=True)
    assert result.returncode == 1
    assert result.stdout.splitlines() == ["lossy: no reply within 4 s"]
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    assert cpu < 2.0, f"{cpu:.2f} s of CPU while waiting 4 s"
    assert "correlation data" in result.stderr


@pytest.mark.parametrize("port", ["0", "70000"])
def test_a_bad_broker_port_is_refused(port: str) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "halfstep", "fleet", "--broker-port", port, "list"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stderr == f"halfstep: --broker-port must be between 1 and 65535, got {port}\n"
    assert result.stdout == ""
