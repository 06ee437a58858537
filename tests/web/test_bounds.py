"""Who may connect, and what a slow client costs (src/halfstep/web/ws.py).

The origin rules are pure functions, tested as tables. The slow-client bounds
are tested on a ``_Client`` with a fake socket whose writes never finish: a
real one would need megabytes to fill the kernel's buffers first.
"""

from __future__ import annotations

import asyncio
import logging

import pytest

from halfstep.server.security import is_loopback_host
from halfstep.web import ws as ws_module
from halfstep.web.ws import Access, _Client, is_loopback_host_header, origin_refusal

ACCESS = Access(
    origins=frozenset({"http://arm.lab:8080"}),
    loopback_only=True,
    max_clients=4,
    max_output_bytes=100,
)


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1:7601", True),
        ("127.1.2.3", True),
        ("localhost:7601", True),
        ("LOCALHOST", True),
        ("panel.localhost:80", True),
        ("[::1]:7601", True),
        ("::1", True),
        ("192.168.1.5:7601", False),
        ("arm.lab:7601", False),
        ("localhost.evil.example", False),
        ("[::1", True),
        ("", False),
    ],
)
def test_which_hosts_are_loopback(host: str, loopback: bool) -> None:
    assert is_loopback_host_header(host) is loopback


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("::1", True), ("localhost", True), ("0.0.0.0", False), ("::", False)],
)
def test_which_listening_addresses_are_loopback(host: str, loopback: bool) -> None:
    assert is_loopback_host(host) is loopback


@pytest.mark.parametrize(
    ("origin", "host", "access", "refused"),
    [
        (None, "127.0.0.1:7601", ACCESS, None),
        ("http://127.0.0.1:7601", "127.0.0.1:7601", ACCESS, None),
        ("http://localhost:7601", "LOCALHOST:7601", ACCESS, None),
        ("http://arm.lab:8080", "127.0.0.1:7601", ACCESS, None),
        ("http://Arm.Lab:8080", "anything", ACCESS, None),
        ("http://127.0.0.1:7602", "127.0.0.1:7601", ACCESS, "neither the panel's own"),
        ("https://127.0.0.1:7601", "127.0.0.1:7601", ACCESS, "neither the panel's own"),
        ("null", "127.0.0.1:7601", ACCESS, "neither the panel's own"),
        ("http://127.0.0.1:7601", None, ACCESS, "no Host header"),
        ("http://evil.example:7601", "evil.example:7601", ACCESS, "not a loopback name"),
        (
            "http://arm.local:7601",
            "arm.local:7601",
            Access(frozenset(), loopback_only=False, max_clients=1, max_output_bytes=1),
            None,
        ),
    ],
    ids=[
        "no-origin",
        "own",
        "own-localhost",
        "configured",
        "configured-case",
        "other-port",
        "other-scheme",
        "null",
        "no-host",
        "rebinding",
        "lan-server",
    ],
)
def test_origin_rules(
    origin: str | None, host: str | None, access: Access, refused: str | None
) -> None:
    reason = origin_refusal(origin, host, access)
    if refused is None:
        assert reason is None
    else:
        assert reason is not None and refused in reason


class FakeTransport:
    def __init__(self) -> None:
        self.aborted = False

    def abort(self) -> None:
        self.aborted = True

    def get_extra_info(self, name: str) -> object:
        return ("127.0.0.1", 5555) if name == "peername" else None


class FakeRequest:
    remote = "127.0.0.1"

    def __init__(self) -> None:
        self.transport = FakeTransport()


class StuckSocket:
    """A WebSocket whose writes finish only when told to."""

    def __init__(self) -> None:
        self.sent: list[str] = []
        self.release = asyncio.Event()

    async def send_str(self, text: str) -> None:
        await self.release.wait()
        self.sent.append(text)


def make_client() -> tuple[_Client, StuckSocket, FakeRequest]:
    socket, request = StuckSocket(), FakeRequest()
    return _Client(socket, request, ACCESS, deadman=False), socket, request  # type: ignore[arg-type]


def test_a_client_that_leaves_replies_unread_is_dropped(caplog: pytest.LogCaptureFixture) -> None:
    async def test() -> None:
        client, _socket, request = make_client()
        writer = asyncio.create_task(client.write())
        with caplog.at_level(logging.WARNING, "halfstep.web.ws"):
            for _ in range(20):
                client.send_reply("OK 0:0 1:0 2:0 3:0 4:0 5:0")
                await asyncio.sleep(0)
        assert client.dropped and request.transport.aborted
        assert "more than 100 bytes of replies left unread" in caplog.text
        writer.cancel()
        await asyncio.gather(writer, return_exceptions=True)

    asyncio.run(test())


def test_a_write_that_never_finishes_drops_the_client(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(ws_module, "SEND_TIMEOUT_S", 0.05)

    async def test() -> None:
        client, _socket, request = make_client()
        with caplog.at_level(logging.WARNING, "halfstep.web.ws"):
            client.send_status('{"type":"status"}')
            await asyncio.wait_for(client.write(), 5)  # returns once dropped
        assert client.dropped and request.transport.aborted
        assert "a write took more than 0.05 s" in caplog.text

    asyncio.run(test())


def test_statuses_never_queue_a_slow_client_gets_the_newest() -> None:
    async def test() -> None:
        client, socket, _request = make_client()
        writer = asyncio.create_task(client.write())
        client.send_status("status 0")
        await asyncio.sleep(0.01)  # the writer is stuck sending status 0
        client.send_reply("OK")
        for k in range(1, 1000):
            client.send_status(f"status {k}")
        socket.release.set()
        while len(socket.sent) < 3:
            await asyncio.sleep(0.001)
        await asyncio.sleep(0.01)
        assert socket.sent == ["status 0", "OK", "status 999"]
        assert not client.dropped
        writer.cancel()
        await asyncio.gather(writer, return_exceptions=True)

    asyncio.run(test())
