"""Debian's mosquitto, started by the tests on a free loopback port.

``Broker`` writes a configuration of its own (no persistence, so a restart
loses every retained message, as a broker that crashed would), starts
``mosquitto -c`` and waits until the port takes a connection. ``restart()``
kills it and starts it again on the same port. With ``users`` it asks for a
password (``mosquitto_passwd``); with ``tls`` it listens with TLS only; with
``client_ca`` it wants a client certificate that CA signed.
``Peer`` is a paho client for the test's side: subscribe, collect, publish
with MQTT 5 properties. ``make mosquitto`` installs the broker.
"""

from __future__ import annotations

import contextlib
import os
import queue
import shutil
import socket
import subprocess
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import paho.mqtt.client as paho
import pytest
from paho.mqtt.enums import CallbackAPIVersion
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

TIMEOUT_S = 15.0


def mosquitto_binary() -> str:
    found = shutil.which("mosquitto") or (
        "/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").exists() else None
    )
    if found is None:
        pytest.fail("mosquitto is not installed: make mosquitto (apt-get install mosquitto)")
    return found


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@dataclass
class Tls:
    cert: str
    key: str


class Broker:
    def __init__(
        self,
        folder: Path,
        *,
        users: dict[str, str] | None = None,
        tls: Tls | None = None,
        client_ca: str | None = None,
        port: int | None = None,
    ) -> None:
        self.folder = folder
        self.port = port or free_port()
        # A port picked here may be taken by a test beside this one before
        # mosquitto binds it: then the first start picks another.
        self._repick = port is None
        self.log_path = folder / "mosquitto.log"
        lines = [
            "persistence false",
            f"log_dest file {self.log_path}",
            "log_type error",
            "log_type warning",
        ]
        if os.geteuid() == 0:
            lines.append("user root")  # else it drops to "mosquitto", who cannot read tmp_path
        if users:
            passwords = folder / "passwd"
            passwords.touch()
            for user, password in users.items():
                subprocess.run(
                    [shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd",
                     "-b", str(passwords), user, password],
                    check=True, capture_output=True, timeout=30,
                )  # fmt: skip
            passwords.chmod(0o600)
            lines += ["allow_anonymous false", f"password_file {passwords}"]
        else:
            lines.append("allow_anonymous true")
        if tls is not None:
            lines += [f"certfile {tls.cert}", f"keyfile {tls.key}"]
        if client_ca is not None:  # a client certificate signed by it, or no connection
            lines += ["require_certificate true", f"cafile {client_ca}"]
        self.config = folder / "mosquitto.conf"
        self._settings = lines
        self.process: subprocess.Popen[bytes] | None = None
        for _ in range(4):
            if self._start():
                break
            self.port = free_port()
        else:
            pytest.fail(f"mosquitto never listened: {self.log()}")
        self._repick = False

    def _start(self) -> bool:
        """Start on ``self.port``; ``False``: it exited at once, and may pick another."""
        self.config.write_text(
            "\n".join([f"listener {self.port} 127.0.0.1", *self._settings]) + "\n"
        )
        self.process = subprocess.Popen(
            [mosquitto_binary(), "-c", str(self.config)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + TIMEOUT_S
        while True:
            if self.process.poll() is not None and self._repick:
                return False
            assert self.process.poll() is None, self.log()
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1).close()
            except OSError:
                assert time.monotonic() < deadline, f"mosquitto did not listen: {self.log()}"
                time.sleep(0.02)
                continue
            if self._repick:
                # The answer may be another listener's on a port taken meanwhile:
                # a mosquitto that cannot bind exits within milliseconds.
                time.sleep(0.1)
                if self.process.poll() is not None:
                    return False
            return True

    def kill(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(TIMEOUT_S)

    def start(self) -> None:
        """Start again, on the same port (clients reconnect to it)."""
        assert self._start()

    def restart(self) -> None:
        self.kill()
        self.start()

    def log(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""

    def toml(self, instance: str, **more: object) -> str:
        """An ``[mqtt]`` table for this broker."""
        lines = ["[mqtt]", 'host = "127.0.0.1"', f"port = {self.port}", f'instance = "{instance}"']
        for key, value in more.items():
            lines.append(f"{key} = {value!r}".replace("'", '"').replace("True", "true"))
        return "\n".join(lines) + "\n"


class Peer:
    """The test's MQTT 5 client: what it receives lands in ``messages``."""

    def __init__(
        self,
        port: int,
        *,
        username: str | None = None,
        password: str | None = None,
        ca: str | None = None,
        cert: Tls | None = None,
    ) -> None:
        self.client = paho.Client(
            CallbackAPIVersion.VERSION2, client_id=f"test-{uuid.uuid4().hex[:8]}",
            protocol=paho.MQTTv5,
        )  # fmt: skip
        if username is not None:
            self.client.username_pw_set(username, password)
        if ca is not None:
            self.client.tls_set(
                ca_certs=ca,
                certfile=cert.cert if cert is not None else None,
                keyfile=cert.key if cert is not None else None,
            )
        self.messages: queue.Queue[paho.MQTTMessage] = queue.Queue()
        self.retained: dict[str, bytes] = {}
        self._connected = threading.Event()
        self.client.on_message = self._message
        self.client.on_connect = lambda *_: self._connected.set()
        self.client.connect("127.0.0.1", port, keepalive=30)
        self.client.loop_start()
        assert self._connected.wait(TIMEOUT_S), "the test's client did not connect"

    def _message(self, client: object, userdata: object, message: paho.MQTTMessage) -> None:
        self.retained[message.topic] = bytes(message.payload)
        self.messages.put(message)

    def subscribe(self, topic: str) -> None:
        done = threading.Event()
        self.client.on_subscribe = lambda *_: done.set()
        self.client.subscribe(topic, qos=1)
        assert done.wait(TIMEOUT_S)

    def publish(
        self,
        topic: str,
        payload: str | bytes,
        *,
        response_topic: str | None = None,
        correlation: bytes | None = None,
        retain: bool = False,
    ) -> None:
        properties = None
        if response_topic is not None or correlation is not None:
            properties = Properties(PacketTypes.PUBLISH)
            if response_topic is not None:
                properties.ResponseTopic = response_topic
            if correlation is not None:
                properties.CorrelationData = correlation
        info = self.client.publish(topic, payload, 1, retain, properties)
        info.wait_for_publish(TIMEOUT_S)

    def next(self, topic: str | None = None, timeout_s: float = TIMEOUT_S) -> paho.MQTTMessage:
        """The next message (on ``topic``, if given), skipping others."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                pytest.fail(f"no message on {topic} in {timeout_s} s")
            try:
                message = self.messages.get(timeout=left)
            except queue.Empty:
                pytest.fail(f"no message on {topic} in {timeout_s} s")
            if topic is None or message.topic == topic:
                return message

    def wait_value(self, topic: str, payload: bytes, timeout_s: float = TIMEOUT_S) -> None:
        """Until ``topic`` holds ``payload`` (retained or not)."""
        deadline = time.monotonic() + timeout_s
        while self.retained.get(topic) != payload:
            left = deadline - time.monotonic()
            if left <= 0:
                pytest.fail(f"{topic} is {self.retained.get(topic)!r}, not {payload!r}")
            with contextlib.suppress(queue.Empty):
                self.messages.get(timeout=min(left, 0.2))

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()
