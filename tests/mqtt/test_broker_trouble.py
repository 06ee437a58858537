"""A broker that dies, comes back, or never answers costs serve nothing."""

from __future__ import annotations

import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rigs.serve_process import LoggedServe

from .broker import Broker, Peer
from .conftest import bridged, wait_online

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"


def test_broker_killed_and_restarted_mid_run(tmp_path: Path) -> None:
    broker = Broker(tmp_path)
    serve = bridged(tmp_path, broker, "phoenix", "--no-http", interval_ms=50)
    try:
        wait_online(broker, "phoenix")
        assert serve.ask("C!W!1,R,H,42,1") == ["OK"]  # 42 ms
        deadline = time.monotonic() + 10
        while not serve.ask("I!!")[0].startswith("OK 0:0 1:42 "):
            assert time.monotonic() < deadline
            time.sleep(0.02)
        broker.kill()
        # Meanwhile TCP clients are answered as ever, at once.
        for _ in range(3):
            started = time.monotonic()
            assert serve.ask("I!!")[0].startswith("OK 0:0 1:42 ")
            assert time.monotonic() - started < 2
        broker.start()  # no persistence: every retained message is gone
        peer = Peer(broker.port)
        try:
            peer.subscribe("halfstep/phoenix/#")
            # The bridge comes back by itself (backoff from 1 s) and says it all again.
            peer.wait_value("halfstep/phoenix/availability", b"online", timeout_s=20)
            peer.wait_value("halfstep/phoenix/motor/1/counter", b"42")
            assert b'"instance":"phoenix"' in peer.retained["halfstep/phoenix/info"]
        finally:
            peer.close()
        assert serve.ask("I!!")[0].startswith("OK 0:0 1:42 ")
    finally:
        assert serve.stop() == 0
        broker.kill()
    log = serve.log
    assert log.count("MQTT: lost the broker") == 1, log
    assert log.count("MQTT: connected to") == 2, log


class Silent:
    """A TCP listener that accepts every connection and never says a word."""

    def __init__(self) -> None:
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen()
        self.port = int(self.listener.getsockname()[1])
        self.accepted: list[socket.socket] = []
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while True:
            try:
                connection, _ = self.listener.accept()
            except OSError:
                return
            self.accepted.append(connection)

    def close(self) -> None:
        self.listener.close()
        for connection in self.accepted:
            connection.close()


@pytest.fixture
def silent() -> Iterator[Silent]:
    listener = Silent()
    try:
        yield listener
    finally:
        listener.close()


def test_a_broker_that_accepts_and_never_answers(tmp_path: Path, silent: Silent) -> None:
    config = tmp_path / "arm.toml"
    config.write_text(f'[mqtt]\nhost = "127.0.0.1"\nport = {silent.port}\ninstance = "mute"\n')
    serve = LoggedServe(tmp_path / "serve.log", "--config", str(config))
    try:
        deadline = time.monotonic() + 10
        while not silent.accepted:
            assert time.monotonic() < deadline, "the bridge never connected"
            time.sleep(0.02)
        for _ in range(3):
            started = time.monotonic()
            assert serve.ask("I!!") == [ZEROS]
            assert time.monotonic() - started < 2
        # No CONNACK in 5 s: the bridge lets go and tries again (backoff 1 s, 2 s, ...).
        deadline = time.monotonic() + 20
        while len(silent.accepted) < 3:
            assert time.monotonic() < deadline, serve.log
            time.sleep(0.05)
        assert serve.ask("I!!") == [ZEROS]
    finally:
        started = time.monotonic()
        assert serve.stop() == 0
    assert time.monotonic() - started < 8, serve.log
    log = serve.log
    assert log.count("MQTT: cannot reach") == 1, log
    assert "no answer to the MQTT connect in 5 s" in log
    assert "Traceback" not in log


def test_a_broker_that_stops_answering_mid_run(tmp_path: Path) -> None:
    broker = Broker(tmp_path)
    serve = bridged(tmp_path, broker, "stuck", "--no-http", interval_ms=20)
    try:
        wait_online(broker, "stuck")
        assert serve.ask("C!W!0,L,H,100000,1|1,L,H,100000,1") == ["OK"]  # state changes a lot
        assert broker.process is not None
        broker.process.send_signal(signal.SIGSTOP)  # its socket open, nobody reading
        try:
            for _ in range(10):
                started = time.monotonic()
                assert serve.ask("I!!")[0].startswith("OK ")
                assert time.monotonic() - started < 2
                time.sleep(0.2)
            started = time.monotonic()
            assert serve.stop() == 0  # "offline" cannot go out: closing gives up in time
            assert time.monotonic() - started < 10, serve.log
        finally:
            broker.process.send_signal(signal.SIGCONT)
    finally:
        serve.stop()
        broker.kill()
    assert "Traceback" not in serve.log


def test_a_broker_that_is_not_there_is_said_once(tmp_path: Path) -> None:
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = int(probe.getsockname()[1])
    config = tmp_path / "arm.toml"
    config.write_text(f'[mqtt]\nport = {port}\ninstance = "alone"\n')
    serve = LoggedServe(tmp_path / "serve.log", "--config", str(config), "--no-http")
    try:
        deadline = time.monotonic() + 10
        while "MQTT: cannot reach" not in serve.log:
            assert time.monotonic() < deadline, serve.log
            time.sleep(0.05)
        time.sleep(1.5)  # the backoff has tried again (at 1 s)
        assert serve.ask("I!!") == [ZEROS]
    finally:
        assert serve.stop() == 0
    assert serve.log.count("MQTT: cannot reach") == 1, serve.log


def test_state_dropped_while_the_broker_stalls_is_sent_once_it_answers(tmp_path: Path) -> None:
    # A broker that stops reading for a few seconds (a slow link, a busy host)
    # but keeps the connection: paho's queue (1,000 messages) fills with the
    # moving motors' state, and the last state, the arm at rest, must still
    # reach the broker once it reads again, not stay stale until the next move.
    broker = Broker(tmp_path)
    serve = bridged(tmp_path, broker, "stall", "--no-http", interval_ms=10)
    try:
        wait_online(broker, "stall")
        moves = "|".join(f"{m},L,H,100000,1" for m in range(6))
        assert serve.ask(f"C!W!{moves}") == ["OK"]
        assert broker.process is not None
        broker.process.send_signal(signal.SIGSTOP)
        try:
            time.sleep(4)  # six motors, 10 ms: far past 1,000 messages
            assert serve.ask("C!W!A,N,H,0,1") == ["OK"]  # every motor still
            time.sleep(0.5)
            counters = serve.ask("I!!")[0]
        finally:
            broker.process.send_signal(signal.SIGCONT)
        final = dict(pair.split(":") for pair in counters.split()[1:])
        peer = Peer(broker.port)
        try:
            peer.subscribe("halfstep/stall/#")
            for motor, counter in final.items():
                peer.wait_value(f"halfstep/stall/motor/{motor}/counter", counter.encode())
            peer.wait_value("halfstep/stall/moving", b"false")
        finally:
            peer.close()
    finally:
        assert serve.stop() == 0
        broker.kill()
    assert serve.log.count("MQTT: lost the broker") == 0, serve.log


def test_two_arms_with_one_instance_name_are_told_and_back_off(tmp_path: Path) -> None:
    # Cloned SD cards share a host name, the default instance: each bridge's
    # connect (client id halfstep-twin) makes the broker drop the other. That
    # must not be a reconnect every second and a log line each time, with an
    # "Unspecified error" that names no cause.
    broker = Broker(tmp_path)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = bridged(tmp_path / "a", broker, "twin", "--no-http")
    second = bridged(tmp_path / "b", broker, "twin", "--no-http")
    try:
        time.sleep(12)
        assert first.ask("I!!") == [ZEROS] and second.ask("I!!") == [ZEROS]
    finally:
        assert first.stop() == 0
        assert second.stop() == 0
        broker.kill()
    for serve in (first, second):
        log = serve.log
        assert log.count("MQTT: connected to") <= 4, log  # a backoff, not every second
        assert "another client connected as 'halfstep-twin'" in log, log
