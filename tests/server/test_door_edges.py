"""Edges of the door: WebSocket upgrades and chunked bodies stay under the HTTP
deadlines, idle keep-alive ends, a family the kernel lacks is skipped, no token
in a logged parse error, an IPv6 /64 is one host."""

from __future__ import annotations

import socket
import time

import pytest

from .conftest import TIMEOUT_S, ServeFn


def _web_port(serve: ServeFn) -> int:
    """A server with its web panel up (after the test's patches): the panel's port."""
    port: int = serve().start_web().address[1]
    return port


def _closed_within(sock: socket.socket, seconds: float) -> bool:
    sock.settimeout(seconds)
    try:
        while sock.recv(4096):
            pass
    except TimeoutError:
        return False
    except ConnectionResetError:
        pass
    return True


def _read_response(sock: socket.socket) -> bytes:
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(4096)
        assert chunk, data
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = 0
    for line in head.split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            length = int(value)
    while len(body) < length:
        body += sock.recv(4096)
    return head


@pytest.mark.parametrize(
    "first",
    [
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n\r\n",
        b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Origin: http://evil.example\r\nSec-WebSocket-Version: 13\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
    ],
    ids=["upgrade-header-on-a-page", "refused-websocket-handshake"],
)
def test_a_request_naming_websocket_does_not_switch_off_the_header_deadline(
    serve: ServeFn, monkeypatch: pytest.MonkeyPatch, first: bytes
) -> None:
    from halfstep.server import httpwatch

    monkeypatch.setattr(httpwatch, "HEADER_TIMEOUT_S", 0.3)
    port = _web_port(serve)
    with socket.create_connection(("127.0.0.1", port), TIMEOUT_S) as sock:
        sock.sendall(first % port)
        head = _read_response(sock)
        assert not head.startswith(b"HTTP/1.1 101"), head
        # The connection is kept alive: now half a header, and nothing more.
        sock.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n")
        assert _closed_within(sock, 3.0), "a half-sent header outlived its deadline"


def test_a_chunked_body_has_a_deadline_too(monkeypatch: pytest.MonkeyPatch, serve: ServeFn) -> None:
    # monkeypatch first: undone after the server is closed, its last log lines too
    from halfstep.logs import Summary
    from halfstep.server import httpwatch
    from halfstep.web import quiet

    monkeypatch.setattr(httpwatch, "BODY_TIMEOUT_S", 0.3)
    # The cut body is logged as "Connection lost (answered 404)" through quiet's
    # summary: one of its own, so later tests' first lines are not summed away.
    monkeypatch.setattr(quiet, "_bad", Summary(quiet.log, "bad HTTP requests"))
    port = _web_port(serve)
    with socket.create_connection(("127.0.0.1", port), TIMEOUT_S) as sock:
        sock.sendall(
            b"POST /login HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n"
            b"Content-Type: application/x-www-form-urlencoded\r\n"
            b"Transfer-Encoding: chunked\r\n\r\n5\r\ntoken\r\n" % port
        )
        # and the rest of the body never comes
        assert _closed_within(sock, 3.0), "a chunked body outlived the body deadline"


def _ws_frame(text: bytes) -> bytes:
    mask = b"\x01\x02\x03\x04"
    masked = bytes(byte ^ mask[i % 4] for i, byte in enumerate(text))
    return bytes([0x81, 0x80 | len(text)]) + mask + masked


def test_an_upgraded_websocket_outlives_the_header_deadline(
    serve: ServeFn, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The other side of the fix above: a real WebSocket is followed no further."""
    from halfstep.server import httpwatch

    monkeypatch.setattr(httpwatch, "HEADER_TIMEOUT_S", 0.3)
    port = _web_port(serve)
    with socket.create_connection(("127.0.0.1", port), TIMEOUT_S) as sock:
        sock.sendall(
            b"GET /ws?status=0 HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n"
            b"Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n" % port
        )
        assert _read_response(sock).startswith(b"HTTP/1.1 101"), "no upgrade"
        time.sleep(1.0)  # past the header deadline
        sock.sendall(_ws_frame(b"I!!"))
        sock.settimeout(TIMEOUT_S)
        reply = sock.recv(4096)
        assert reply[:1] == b"\x81" and reply.endswith(b"OK 0:0 1:0 2:0 3:0 4:0 5:0"), reply


def test_a_whole_chunked_body_leaves_the_connection_alive(
    serve: ServeFn, monkeypatch: pytest.MonkeyPatch
) -> None:
    from halfstep.server import httpwatch

    monkeypatch.setattr(httpwatch, "BODY_TIMEOUT_S", 0.3)
    monkeypatch.setattr(httpwatch, "HEADER_TIMEOUT_S", 0.3)
    port = _web_port(serve)
    with socket.create_connection(("127.0.0.1", port), TIMEOUT_S) as sock:
        sock.sendall(
            b"POST /login HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n"
            b"Content-Type: application/x-www-form-urlencoded\r\n"
            b"Transfer-Encoding: chunked\r\n\r\n6;x=y\r\ntoken=\r\n3\r\nabc\r\n0\r\nX-T: 1\r\n\r\n"
            % port
        )
        assert _read_response(sock).startswith(b"HTTP/1.1 303"), "login not answered"
        time.sleep(1.0)  # past both deadlines: nothing is half-sent
        sock.sendall(b"GET /login HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % port)
        assert _read_response(sock).startswith(b"HTTP/1.1 3")  # answered: still open


def test_an_idle_keep_alive_connection_is_closed_soon(
    serve: ServeFn, monkeypatch: pytest.MonkeyPatch
) -> None:
    """aiohttp's AppRunner keeps an idle connection 3630 s (run_app's 75 s is not used):
    a stranger's one whole request held a descriptor, never evicted, for an hour."""
    from halfstep.web import app

    monkeypatch.setattr(app, "KEEPALIVE_TIMEOUT_S", 0.3, raising=False)
    port = _web_port(serve)
    with socket.create_connection(("127.0.0.1", port), TIMEOUT_S) as sock:
        sock.sendall(b"GET /login HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % port)
        _read_response(sock)
        assert _closed_within(sock, 3.0), "an idle keep-alive connection was kept"


def test_binding_skips_an_address_family_the_kernel_lacks(monkeypatch: pytest.MonkeyPatch) -> None:
    """As loop.create_server did: with IPv6 off (ipv6.disable=1, common on a Pi),
    'localhost' or a wildcard still resolve to ::1 or :: too, and socket() fails."""
    import errno

    from halfstep.server import admission

    real = socket.socket

    def no_ipv6(family: int = socket.AF_INET, *args: object, **kwargs: object) -> socket.socket:
        if family == socket.AF_INET6:
            raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
        return real(family, *args, **kwargs)  # type: ignore[arg-type]

    def both(host: object, port: object, *args: object, **kwargs: object) -> list[object]:
        return [
            (socket.AF_INET6, socket.SOCK_STREAM, 6, "", ("::1", 0, 0, 0)),
            (socket.AF_INET, socket.SOCK_STREAM, 6, "", ("127.0.0.1", 0)),
        ]

    monkeypatch.setattr(socket, "socket", no_ipv6)
    monkeypatch.setattr(socket, "getaddrinfo", both)
    sockets = admission.bind_sockets("localhost", 0, 10)
    try:
        assert [sock.family for sock in sockets] == [socket.AF_INET]
    finally:
        for sock in sockets:
            sock.close()


def test_a_bad_header_quoting_a_token_is_logged_without_it(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """aiohttp's pure-Python parser (AIOHTTP_NO_EXTENSIONS, or no wheel with the C
    one) quotes the offending header in its error's first line, which quiet.py logs."""
    import asyncio
    import logging

    from aiohttp.http_parser import HttpRequestParserPy

    from halfstep.logs import Summary
    from halfstep.server.auth import new_token
    from halfstep.web import quiet

    # A summary of its own: the other tests' bad requests are not summed with this one.
    monkeypatch.setattr(quiet, "_bad", Summary(quiet.log, "bad HTTP requests"))

    token = new_token()
    request = b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer %s\x01\r\n\r\n"

    async def parse() -> BaseException:
        parser = HttpRequestParserPy(
            None,
            asyncio.get_running_loop(),
            2**16,
            max_line_size=8190,
            max_field_size=8190,
        )
        try:
            parser.feed_data(request % token.encode())
        except Exception as error:
            return error
        raise AssertionError("parsed")

    error = asyncio.run(parse())
    quiet.quiet_aiohttp()
    with caplog.at_level(logging.DEBUG):
        logging.getLogger("aiohttp.server").error("Error handling request", exc_info=error)
    assert "bad HTTP request" in caplog.text
    assert token[3:20] not in caplog.text


def test_one_ipv6_slash_64_is_one_host_for_the_pending_caps() -> None:
    """A peer with a /64 (every IPv6 subscriber) otherwise had 2^64 hosts' caps:
    32 of its addresses filled the 512 pending places a port has for all strangers."""
    from halfstep.server.admission import Admission, Limits

    admission = Admission(Limits(pending_per_host=2, pending_total=100), lambda _: False, "TCP")
    try:
        first = admission.enter("2001:db8:1:2::1")
        second = admission.enter("2001:db8:1:2:aaaa::2")
        assert first is not None and second is not None
        assert admission.enter("2001:db8:1:2:ffff:ffff:ffff:ffff") is None
        assert admission.enter("2001:db8:1:3::1") is not None  # another /64
        assert admission.enter("::ffff:192.0.2.1") is not None  # an IPv4 peer as IPv6
        first.release()
        assert admission.enter("2001:db8:1:2::9") is not None
    finally:
        admission.close()
