"""The bridge against a real mosquitto: commands, replies, state, availability."""

from __future__ import annotations

import re
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from halfstep.protocol.arm import DEFAULT_HALFSTEPS_PER_DEGREE
from rigs.serve_process import LoggedServe

from .broker import Broker, Peer
from .conftest import bridged

ZEROS = b"OK 0:0 1:0 2:0 3:0 4:0 5:0"


@pytest.fixture(scope="module")
def arm(tmp_path_factory: pytest.TempPathFactory, broker: Broker) -> Iterator[LoggedServe]:
    serve = bridged(tmp_path_factory.mktemp("arm"), broker, "arm1", "--no-http")
    try:
        yield serve
    finally:
        assert serve.stop() == 0


def test_a_command_is_answered_with_its_correlation_data_on_its_response_topic(
    arm: LoggedServe, peer: Peer
) -> None:
    peer.subscribe("halfstep/arm1/availability")
    peer.wait_value("halfstep/arm1/availability", b"online")
    peer.subscribe("test/replies")
    peer.publish("halfstep/arm1/command", "C!!", response_topic="test/replies", correlation=b"a")
    peer.publish("halfstep/arm1/command", "I!!", response_topic="test/replies", correlation=b"b")
    peer.publish("halfstep/arm1/command", "X!!", response_topic="test/replies", correlation=b"c")
    replies = [peer.next("test/replies") for _ in range(3)]
    assert [m.properties.CorrelationData for m in replies] == [b"a", b"b", b"c"]
    assert [m.payload for m in replies[:2]] == [b"OK", ZEROS]
    assert replies[2].payload.startswith(b"ERR column 1: ")


def test_without_a_response_topic_the_reply_goes_to_the_reply_topic(
    arm: LoggedServe, peer: Peer
) -> None:
    peer.subscribe("halfstep/arm1/reply")
    peer.publish("halfstep/arm1/command", "I!!\n")
    assert peer.next("halfstep/arm1/reply").payload == ZEROS
    peer.publish("halfstep/arm1/command", "")
    assert peer.next("halfstep/arm1/reply").payload.startswith(b"ERR empty message")
    peer.publish("halfstep/arm1/command", "I" * 5000)
    assert peer.next("halfstep/arm1/reply").payload.startswith(b"ERR ")
    assert arm.ask("I!!") == [ZEROS.decode()]  # TCP as ever


def test_state_topics_are_retained_and_follow_the_motors(arm: LoggedServe, peer: Peer) -> None:
    peer.subscribe("halfstep/arm1/#")
    for motor in range(6):
        peer.wait_value(f"halfstep/arm1/motor/{motor}/counter", b"0")
        peer.wait_value(f"halfstep/arm1/motor/{motor}/moving", b"false")
    peer.wait_value("halfstep/arm1/chain/length", b"0")
    peer.wait_value("halfstep/arm1/fault", b"none")
    for motor in range(5):  # degrees where halfsteps_per_degree is set: not the plier's
        peer.wait_value(f"halfstep/arm1/motor/{motor}/position", b"0")
    assert "halfstep/arm1/motor/5/position" not in peer.retained
    peer.publish("halfstep/arm1/command", "C!W!0,L,H,2000,1")  # two seconds at 1 ms
    peer.wait_value("halfstep/arm1/motor/0/moving", b"true")
    peer.wait_value("halfstep/arm1/moving", b"true")
    peer.wait_value("halfstep/arm1/chain/length", b"1")
    peer.publish("halfstep/arm1/command", "C!W!0,R,H,0,1|1,R,H,0,1")  # every motor to rest
    peer.publish("halfstep/arm1/command", "C!!")
    peer.wait_value("halfstep/arm1/motor/0/counter", b"0")
    peer.wait_value("halfstep/arm1/moving", b"false")
    info = peer.retained["halfstep/arm1/info"]
    assert b'"robot":"sim"' in info and b'"instance":"arm1"' in info
    # A later subscriber gets every state topic at once, retained.
    late = Peer(peer.client.port)  # type: ignore[attr-defined]
    try:
        late.subscribe("halfstep/arm1/motor/5/counter")
        message = late.next("halfstep/arm1/motor/5/counter")
        assert message.retain and message.payload == b"0"
    finally:
        late.close()


def test_a_retained_command_is_never_run(tmp_path: Path, broker: Broker, peer: Peer) -> None:
    # Left on the broker before the arm starts: it would move it on every reconnect.
    peer.publish("halfstep/late/command", "C!W!2,L,H,7,1", retain=True)
    serve = bridged(tmp_path, broker, "late", "--no-http")
    try:
        peer.subscribe("halfstep/late/#")
        peer.wait_value("halfstep/late/availability", b"online")
        peer.publish("halfstep/late/command", "I!!")
        assert peer.next("halfstep/late/reply").payload == ZEROS
    finally:
        peer.publish("halfstep/late/command", b"", retain=True)
        assert serve.stop() == 0


def test_the_last_will_says_offline_when_serve_is_killed(
    tmp_path: Path, broker: Broker, peer: Peer
) -> None:
    serve = bridged(tmp_path, broker, "doomed", "--no-http")
    try:
        peer.subscribe("halfstep/doomed/availability")
        peer.wait_value("halfstep/doomed/availability", b"online")
        serve.process.send_signal(signal.SIGKILL)
        serve.process.wait(15)
        peer.wait_value("halfstep/doomed/availability", b"offline")
    finally:
        serve.stop()


def test_a_clean_stop_says_offline_too(tmp_path: Path, broker: Broker, peer: Peer) -> None:
    serve = bridged(tmp_path, broker, "tidy", "--no-http")
    peer.subscribe("halfstep/tidy/availability")
    peer.wait_value("halfstep/tidy/availability", b"online")
    started = time.monotonic()
    assert serve.stop() == 0
    assert time.monotonic() - started < 10
    peer.wait_value("halfstep/tidy/availability", b"offline")
    assert re.search(r"MQTT: connected to 127\.0\.0\.1:\d+, no TLS as 'tidy'", serve.log)


def test_a_motors_position_is_in_degrees(arm: LoggedServe, peer: Peer) -> None:
    peer.subscribe("halfstep/arm1/motor/1/#")
    assert arm.ask("C!W!1,R,D,45,1") == ["OK"]  # 512 half-steps of the default motor
    peer.wait_value("halfstep/arm1/motor/1/moving", b"true")
    peer.wait_value("halfstep/arm1/motor/1/moving", b"false")
    counter = arm.counters()[1]
    assert counter == round(45 * DEFAULT_HALFSTEPS_PER_DEGREE)
    peer.wait_value("halfstep/arm1/motor/1/counter", str(counter).encode())
    peer.wait_value("halfstep/arm1/motor/1/position", b"45")
    assert arm.ask("C!W!1,I,U,0,1") == ["OK"]  # back to 0
    peer.wait_value("halfstep/arm1/motor/1/position", b"0")


def test_homed_follows_home_here(arm: LoggedServe, peer: Peer) -> None:
    peer.subscribe("halfstep/arm1/motor/2/#")
    peer.wait_value("halfstep/arm1/motor/2/homed", b"false")
    peer.wait_value("halfstep/arm1/motor/2/uncertain", b"false")
    assert arm.ask("HOME HERE 2") == ["OK"]
    peer.wait_value("halfstep/arm1/motor/2/homed", b"true")


def test_a_huge_message_never_reaches_the_bridge(arm: LoggedServe, peer: Peer) -> None:
    # paho reads a packet into one bytes object grown chunk by chunk, in the
    # event loop: 200 MB on a topic the bridge follows (any arm's info) held
    # serve's TCP clients, and a stop, some 4.6 s. The bridge asks the broker
    # for packets of at most 64 KiB (MQTT 5's maximum packet size), so a
    # bigger one is dropped by the broker, for the bridge alone.
    peer.subscribe("test/huge")
    peer.publish("halfstep/arm1/command", "I" * 100_000, response_topic="test/huge",
                 correlation=b"huge")  # fmt: skip
    peer.publish("halfstep/arm1/command", "I" * 5000, response_topic="test/huge",
                 correlation=b"long")  # fmt: skip
    peer.publish("halfstep/arm1/command", "I!!", response_topic="test/huge", correlation=b"ok")
    first = peer.next("test/huge")
    assert first.properties.CorrelationData == b"long"  # past 4096 bytes: ERR, as TCP says
    assert first.payload.startswith(b"ERR ")
    second = peer.next("test/huge")
    assert (second.properties.CorrelationData, second.payload) == (b"ok", ZEROS)
    assert peer.messages.empty()


def test_a_response_topic_with_a_wildcard_is_refused_and_commands_go_on(
    arm: LoggedServe, peer: Peer
) -> None:
    # mosquitto passes a response topic of 'a/#' on; no reply can be
    # published there. The command is not run, the refusal goes to the reply
    # topic with the correlation data, and the next command is answered.
    peer.subscribe("halfstep/arm1/reply")
    peer.subscribe("test/after")
    before = arm.counters()
    for topic in ("test/#", "test/+/x"):
        peer.publish("halfstep/arm1/command", "C!W!0,L,H,3,1", response_topic=topic,
                     correlation=b"wild")  # fmt: skip
        refusal = peer.next("halfstep/arm1/reply")
        assert refusal.properties.CorrelationData == b"wild"
        assert refusal.payload.startswith(b"ERR ") and b"wildcard" in refusal.payload
    peer.publish("halfstep/arm1/command", "I!!", response_topic="test/after", correlation=b"n")
    after = peer.next("test/after")
    assert after.properties.CorrelationData == b"n"
    assert arm.counters() == before  # nothing ran
    assert after.payload.decode() == arm.ask("I!!")[0]


def test_a_command_published_retained_while_the_arm_is_up_is_not_run(
    arm: LoggedServe, peer: Peer
) -> None:
    # The broker clears the retain flag on what it forwards live unless the
    # subscription asks for it as published: without that, a retained command
    # ran once now, and stayed on the broker for the next one who looks.
    peer.subscribe("test/retained")
    before = arm.counters()
    try:
        peer.publish("halfstep/arm1/command", "C!W!2,L,H,7,1", response_topic="test/retained",
                     correlation=b"r", retain=True)  # fmt: skip
        reply = peer.next("test/retained")
        assert reply.properties.CorrelationData == b"r"
        assert reply.payload.startswith(b"ERR ") and b"retained" in reply.payload
    finally:
        peer.publish("halfstep/arm1/command", b"", retain=True)
    peer.publish("halfstep/arm1/command", "I!!", response_topic="test/retained")
    assert peer.next("test/retained").payload.startswith(b"OK ")
    assert arm.counters() == before
