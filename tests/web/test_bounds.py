"""Who may connect, and what a slow client costs (src/halfstep/web/ws.py).

The Host and origin rules are pure functions, tested as tables. The slow-client bounds
are tested on a ``_Client`` with a fake socket whose writes never finish: a
real one would need megabytes to fill the kernel's buffers first.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging

import pytest

from halfstep.logs import Summary
from halfstep.protocol.replies import OK, Counters, Error, Reply
from halfstep.server.conversation import Conversation, Drop, Pause
from halfstep.server.security import HostNames, is_loopback_host
from halfstep.web import ws as ws_module
from halfstep.web.hosts import Access, origin_refusal
from halfstep.web.ws import _Client

HOSTS = HostNames(frozenset({"localhost", "arm", "arm.local", "192.168.1.5", "arm.lab"}))
ACCESS = Access(
    origins=frozenset({"http://arm.lab:8080"}),
    hosts=HOSTS,
    max_clients=4,
    max_output_bytes=100,
)
LOCAL = ("127.0.0.1", 7601)


@pytest.mark.parametrize(
    ("host", "refused"),
    [
        ("127.0.0.1:7601", None),
        ("127.1.2.3:7601", None),  # any loopback address
        ("localhost:7601", None),
        ("LOCALHOST:7601", None),
        ("localhost.:7601", None),
        ("[::1]:7601", None),
        ("arm.local:7601", None),  # the machine's name, over mDNS
        ("192.168.1.5:7601", None),  # one of its addresses
        ("panel.localhost:7601", (421, "not reachable as 'panel.localhost'")),
        ("evil.example:7601", (421, "not reachable as 'evil.example'")),
        ("localhost.evil.example:7601", (421, "not reachable")),
        ("192.168.1.6:7601", (421, "not reachable")),
        ("localhost:7602", (421, "listens on port 7601, not 7602")),
        ("localhost", (421, "listens on port 7601, not 80")),
        ("[::1", (400, "no host name and port")),
        ("::1", (400, "no host name and port")),
        ("a b", (400, "no host name and port")),
        ("localhost:99999", (400, "no host name and port")),
        ("", (400, "no host name and port")),
        (None, (400, "no Host header")),
    ],
)
def test_which_host_names_are_this_server(
    host: str | None, refused: tuple[int, str] | None
) -> None:
    refusal = HOSTS.refusal(host, LOCAL)
    if refused is None:
        assert refusal is None
    else:
        assert refusal is not None and refusal[0] == refused[0] and refused[1] in refusal[1]


def test_the_address_a_request_came_in_on_is_one_of_its_names() -> None:
    assert HOSTS.refusal("10.1.2.3:7601", ("10.1.2.3", 7601)) is None
    assert HOSTS.refusal("10.1.2.4:7601", ("10.1.2.3", 7601)) is not None
    assert HOSTS.refusal("[fe80::1]:7601", ("fe80::1", 7601)) is None


def test_the_scheme_gives_the_port_a_host_without_one_means() -> None:
    tls = HostNames(frozenset({"localhost"}), "https")
    assert tls.refusal("localhost", ("127.0.0.1", 443)) is None
    assert tls.refusal("localhost", ("127.0.0.1", 80)) == (
        421,
        "this server listens on port 80, not 443",
    )


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("::1", True), ("localhost", True), ("0.0.0.0", False), ("::", False)],
)
def test_which_listening_addresses_are_loopback(host: str, loopback: bool) -> None:
    assert is_loopback_host(host) is loopback


@pytest.mark.parametrize(
    ("origin", "refused"),
    [
        (None, None),
        ("http://127.0.0.1:7601", None),
        ("http://LOCALHOST:7601", None),  # another of its names is the same server
        ("http://arm.local:7601", None),
        ("http://arm.lab:8080", None),
        ("http://Arm.Lab:8080", None),
        ("http://127.0.0.1:7602", "neither the panel's own"),
        ("https://127.0.0.1:7601", "neither the panel's own"),
        ("null", "neither the panel's own"),
        ("http://evil.example:7601", "neither the panel's own"),
        ("http://a.localhost:7601", "neither the panel's own"),
        ("http://", "neither the panel's own"),
        ("http://[::1:7601", "neither the panel's own"),
        ("\x00garbage", "neither the panel's own"),
    ],
    ids=[
        "no-origin",
        "own",
        "own-other-name",
        "own-mdns",
        "configured",
        "configured-case",
        "other-port",
        "other-scheme",
        "null",
        "rebinding",
        "sub-localhost",
        "empty-authority",
        "malformed",
        "garbage",
    ],
)
def test_origin_rules(origin: str | None, refused: str | None) -> None:
    reason = origin_refusal(origin, LOCAL, ACCESS)
    if refused is None:
        assert reason is None
    else:
        assert reason is not None and refused in reason


class FakeTransport:
    """The socket under a WebSocket: what is written stays in its buffer
    (a client that reads nothing); each frame is noted in ``sent``."""

    def __init__(self, sent: list[str]) -> None:
        self.aborted = False
        self.buffered = 0
        self.writes = 0
        self._sent = sent

    def abort(self) -> None:
        self.aborted = True

    def is_closing(self) -> bool:
        return self.aborted

    def get_extra_info(self, name: str) -> object:
        return ("127.0.0.1", 5555) if name == "peername" else None

    def get_write_buffer_size(self) -> int:
        return self.buffered

    def write(self, data: bytes) -> None:
        self.writes += 1
        self.buffered += len(data)
        while data:  # unmasked text frames, as the server sends them
            assert data[0] == 0x81, data
            size, start = data[1], 2
            if size == 126:
                size, start = int.from_bytes(data[2:4], "big"), 4
            self._sent.append(data[start : start + size].decode())
            data = data[start + size :]


class FakeRequest:
    remote = "127.0.0.1"

    def __init__(self, sent: list[str]) -> None:
        self.transport = FakeTransport(sent)


class StuckSocket:
    """A WebSocket whose writes (aiohttp's: statuses) finish only when told to."""

    closed = False

    def __init__(self) -> None:
        self.sent: list[str] = []
        self.release = asyncio.Event()

    async def send_str(self, text: str) -> None:
        await self.release.wait()
        self.sent.append(text)


def make_client() -> tuple[_Client, StuckSocket, FakeRequest]:
    socket = StuckSocket()
    request = FakeRequest(socket.sent)
    return _Client(socket, request, deadman=False), socket, request  # type: ignore[arg-type]


class NoBackend:
    """Nothing reaches it: every line comes with its reply (``Conversation.feed``)."""

    def enter(self, line: object) -> tuple[None, Reply]:
        raise AssertionError(f"{line!r} reached the backend")

    def flush(self) -> None:
        pass


def answer(client: _Client, *replies: Reply, limit: int = ACCESS.max_output_bytes) -> object:
    """One turn of a conversation whose lines come with ``replies``; how it ended.

    Its clock stands still: the turn ends by its lines, never by the time a
    loaded machine takes over them."""
    conversation: Conversation[asyncio.Future[Reply]] = Conversation(
        NoBackend(),
        "test",
        Summary(logging.getLogger("test"), "rejected"),
        max_output_bytes=limit,
        clock_ns=lambda: 0,
    )
    for reply in replies:
        conversation.feed(b"-", reply)
    step, _accepted = client.answer(conversation, False)
    return step


COUNTERS = Counters((0, 0, 0, 0, 0, 0))  # "OK 0:0 1:0 2:0 3:0 4:0 5:0": 26 bytes


def test_a_client_that_leaves_replies_unread_is_dropped(caplog: pytest.LogCaptureFixture) -> None:
    async def test() -> None:
        client, _socket, request = make_client()
        writer = asyncio.create_task(client.write())
        with caplog.at_level(logging.WARNING, "halfstep.web.ws"):
            for _ in range(20):
                answer(client, COUNTERS)
                await asyncio.sleep(0)
        assert client.dropped and request.transport.aborted
        assert "more than 100 bytes of replies left unread" in caplog.text
        writer.cancel()
        await asyncio.gather(writer, return_exceptions=True)

    asyncio.run(test())


def test_the_cap_counts_the_replies_queued_and_the_sockets_buffer() -> None:
    client, _socket, request = make_client()  # max_output_bytes=100
    request.transport.buffered = 50
    assert answer(client, COUNTERS) is Pause.IDLE, "76 bytes unread"
    assert client.unread_bytes == 76 and not client.dropped
    # The next reply takes it to 102: dropped at once, before any later line.
    assert answer(client, COUNTERS, OK) == Drop("more than 100 bytes of replies left unread")
    assert client.dropped and request.transport.aborted


def test_the_replies_queued_meanwhile_leave_in_one_write() -> None:
    # The scheduler's round ends with write_replies: every reply its turns
    # queued, as frames in one write.
    socket = StuckSocket()
    request = FakeRequest(socket.sent)
    access = dataclasses.replace(ACCESS, max_output_bytes=1 << 20)
    client = _Client(socket, request, deadman=False)  # type: ignore[arg-type]
    long = "x" * 200  # a frame with a 16-bit length
    limit = access.max_output_bytes
    assert answer(client, OK, Error(long), COUNTERS, limit=limit) is Pause.IDLE
    assert socket.sent == [], "queued until the round ends"
    assert client.write_replies()
    assert socket.sent == ["OK", f"ERR {long}", "OK 0:0 1:0 2:0 3:0 4:0 5:0"]
    assert request.transport.writes == 1
    answer(client, OK, limit=limit)
    assert client.write_replies()
    assert socket.sent[-1] == "OK" and request.transport.writes == 2
    assert client.write_replies() and request.transport.writes == 2, "nothing queued: no write"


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
        answer(client, OK)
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
