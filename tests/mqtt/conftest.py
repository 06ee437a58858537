"""What the MQTT tests share: a mosquitto a module, ``serve`` bridged to it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from rigs.serve_process import LoggedServe

from .broker import Broker, Peer


@pytest.fixture(scope="module")
def broker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Broker]:
    running = Broker(tmp_path_factory.mktemp("mosquitto"))
    try:
        yield running
    finally:
        running.kill()


def wait_online(broker: Broker, *instances: str) -> None:
    """Until each of these arms' bridges has said ``online`` on ``broker``."""
    peer = Peer(broker.port)
    try:
        for instance in instances:
            peer.subscribe(f"halfstep/{instance}/availability")
        for instance in instances:
            peer.wait_value(f"halfstep/{instance}/availability", b"online")
    finally:
        peer.close()


def bridged(folder: Path, broker: Broker, instance: str, *args: str, **mqtt: object) -> LoggedServe:
    """``halfstep serve`` with an ``[mqtt]`` table for ``broker``."""
    config = folder / f"{instance}.toml"
    config.write_text(broker.toml(instance, **mqtt))
    return LoggedServe(folder / f"{instance}.log", "--config", str(config), *args)


@pytest.fixture
def peer(broker: Broker) -> Iterator[Peer]:
    client = Peer(broker.port)
    try:
        yield client
    finally:
        client.close()
