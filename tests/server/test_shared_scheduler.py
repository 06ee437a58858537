"""TCP connections, ``/ws`` sockets and the MQTT bridge's commands on serve's one
scheduler, end to end: each client's replies complete, in its own order, none
of another's, while the others pipeline, stop everything and re-initialise.

Every client's lines are tagged: most are ``Q<client><n>``, whose ``ERR``
quotes it, so a reply lost, doubled, reordered or sent to another client
shows as a reply at the wrong place. Time bounds are generous.
"""

from __future__ import annotations

import socket
import struct
import threading
from typing import Any

import pytest

from halfstep.mqtt.commands import Commands, Request

from .conftest import TIMEOUT_S, ServeFn, ServerRig, wait_for

STOP_ALL = "C!W!A,N,H,0,1"
MOVE = "C!W!0,L,D,40,1"
ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"


def script(tag: str, count: int) -> list[str]:
    """``count`` lines: tagged ones, with a move, STOP ALL and ``R!!`` among them."""
    lines: list[str] = []
    for n in range(count):
        lines.append(f"Q{tag}{n}")
        if n % 37 == 5:
            lines.append("R!!")
        elif n % 23 == 7:
            lines.append(STOP_ALL)
        elif n % 11 == 3:
            lines.append(MOVE)
    return lines


def check(lines: list[str], replies: list[str]) -> None:
    """One reply a line, in order: a tagged line's ``ERR`` quotes it, no other reply quotes one."""
    assert len(replies) == len(lines)
    for line, reply in zip(lines, replies, strict=True):
        if line.startswith("Q"):
            assert reply.startswith("ERR ") and reply.endswith(f"got '{line}'"), (line, reply)
        else:
            assert reply.startswith(("OK", "ERR ")) and "got 'Q" not in reply, (line, reply)


class WsClient:
    """A bare WebSocket client on a blocking socket (``?status=0``: replies only)."""

    def __init__(self, port: int, sock: socket.socket | None = None) -> None:
        """A client of the panel on ``port`` (through ``sock`` if given, connected)."""
        self.sock = sock or socket.create_connection(("127.0.0.1", port), TIMEOUT_S)
        self.sock.sendall(
            b"GET /ws?status=0 HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n"
            b"Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n" % port
        )
        self._buffer = b""
        head = self._take_until(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 101"), head

    def _take_until(self, end: bytes) -> bytes:
        while end not in self._buffer:
            self._more()
        head, _, self._buffer = self._buffer.partition(end)
        return head

    def _more(self) -> None:
        chunk = self.sock.recv(65536)
        assert chunk, "the socket closed"
        self._buffer += chunk

    def _take(self, size: int) -> bytes:
        while len(self._buffer) < size:
            self._more()
        data, self._buffer = self._buffer[:size], self._buffer[size:]
        return data

    def send(self, lines: list[str]) -> None:
        mask = b"\x01\x02\x03\x04"
        frames = []
        for line in lines:
            data = line.encode()
            assert len(data) < 126
            masked = bytes(byte ^ mask[i % 4] for i, byte in enumerate(data))
            frames.append(bytes([0x81, 0x80 | len(data)]) + mask + masked)
        self.sock.sendall(b"".join(frames))

    def replies(self, count: int) -> list[str]:
        out: list[str] = []
        while len(out) < count:
            first, second = self._take(2)
            size = second & 0x7F
            if size == 126:
                (size,) = struct.unpack("!H", self._take(2))
            data = self._take(size)
            if first == 0x81:
                out.append(data.decode())
        return out

    def close(self) -> None:
        self.sock.close()


def test_tcp_ws_and_mqtt_clients_each_get_their_own_replies_in_order(server: ServerRig) -> None:
    port = server.start_web().address[1]
    sent: list[tuple[Request, str]] = []  # in the server's loop
    commands: Commands = server.call(
        lambda: Commands(
            server.step_clock,
            lambda request, text: sent.append((request, text)),
            scheduler=server.server.scheduler,
        )
    )
    tcp = [(server.connect(), script(f"t{i}x", 600)) for i in range(3)]
    webs = [(WsClient(port), script(f"w{i}x", 300)) for i in range(2)]
    mqtt = script("mx", 600)
    got: dict[str, list[str]] = {}
    errors: list[BaseException] = []

    def talk(name: str, send: Any, receive: Any, lines: list[str]) -> None:
        try:
            send(lines)
            got[name] = receive(len(lines))
        except BaseException as error:  # told by the main thread
            errors.append(error)

    threads = [
        threading.Thread(
            target=talk,
            args=(f"tcp{i}", lambda ls, c=c: c.send("".join(f"{x}\n" for x in ls)), c.lines, ls),
        )
        for i, (c, ls) in enumerate(tcp)
    ] + [
        threading.Thread(target=talk, args=(f"ws{i}", w.send, w.replies, ls))
        for i, (w, ls) in enumerate(webs)
    ]
    for thread in threads:
        thread.start()
    # The MQTT commands come in batches meanwhile (fewer than MAX_PENDING each).
    for start in range(0, len(mqtt), 100):
        batch = mqtt[start : start + 100]
        server.call(
            lambda batch=batch: [commands.take(Request(x.encode(), None, None)) for x in batch]
        )
        end = start + len(batch)
        wait_for(lambda end=end: commands.answered == end, "the MQTT replies")
    for thread in threads:
        thread.join(TIMEOUT_S * 4)
        assert not thread.is_alive(), "a client waited too long for its replies"
    assert not errors, errors
    for i, (_, lines) in enumerate(tcp):
        check(lines, got[f"tcp{i}"])
    for i, (_, lines) in enumerate(webs):
        check(lines, got[f"ws{i}"])
    replies = server.call(lambda: list(sent))
    assert [request.payload.decode() for request, _ in replies] == mqtt
    check(mqtt, [text for _, text in replies])
    server.call(commands.stop)
    for web, _ in webs:
        web.close()


def _reset(sock: socket.socket) -> None:
    """Close with a reset (RST), not a FIN: replies still due are refused."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()


def test_clients_that_vanish_mid_reinit_leave_the_others_their_replies(
    server: ServerRig,
) -> None:
    port = server.start_web().address[1]
    steady = server.connect()
    web = WsClient(port)
    lines, web_lines = script("sx", 400), script("wx", 200)
    steady.send("".join(f"{x}\n" for x in lines))
    web.send(web_lines)
    for round_ in range(10):
        # One resets with an R!! and lines behind it waiting, one half-closes
        # with the same, one WebSocket closes with messages queued.
        gone = server.connect()
        gone.send(f"{MOVE}\nR!!\n" + "".join(f"Qg{round_}x{n}\n" for n in range(50)))
        _reset(gone.sock)
        half = server.connect()
        half_lines = ["R!!", *(f"Qh{round_}x{n}" for n in range(30)), STOP_ALL, "R!!"]
        half.send("".join(f"{x}\n" for x in half_lines))
        half.sock.shutdown(socket.SHUT_WR)
        lost = WsClient(port)
        lost.send(["R!!", *(f"Ql{round_}x{n}" for n in range(40))])
        _reset(lost.sock)
        check(half_lines, half.rest().decode().splitlines())
    check(lines, steady.lines(len(lines)))
    check(web_lines, web.replies(len(web_lines)))
    # Everyone that left is gone, and the server answers as before.
    server.wait_clients(1)
    assert steady.ask("R!!", "I!!")[0] == "OK"
    web.close()


def _kernel_send_buffer_max() -> int:
    """The most a socket's kernel send buffer may grow to (Linux), or a guess."""
    try:
        with open("/proc/sys/net/ipv4/tcp_wmem", encoding="ascii") as values:
            return int(values.read().split()[2])
    except (OSError, ValueError, IndexError):
        return 4 * 1024 * 1024


def test_a_websocket_that_stopped_reading_cannot_hold_the_shutdown(
    serve: ServeFn, caplog: pytest.LogCaptureFixture
) -> None:
    # A cap high enough that the client is not dropped for its unread replies
    # (any cap above asyncio's 64 KiB high-water mark would do, given time).
    rig = serve(max_output_bytes=64 * 1024 * 1024)
    port = rig.start_web().address[1]
    probe = rig.connect()
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.settimeout(TIMEOUT_S)
    sock.connect(("127.0.0.1", port))
    stopping = threading.Thread(target=rig.stop)
    try:
        web = WsClient(port, sock)
        # Replies (an ERR of about 100 bytes each) past what the kernel's
        # buffers hold: the rest stay in the server's transport, which then
        # stops writing until the client reads. It never does.
        bad = "C!W!0,L,D,40,1,0"
        count = (_kernel_send_buffer_max() + 2 * 1024 * 1024) // 90
        for start in range(0, count, 2000):
            web.send([bad] * min(2000, count - start))
        web.send([MOVE])
        # The move is the last message: once motor 0 turns, every reply is written.
        # Answering some 70,000 lines takes about 10 s on an idle 2-CPU
        # machine: a generous bound, for one loaded with the other tests.
        wait_for(
            lambda: probe.ask("I!!")[0] != ZEROS,
            "the socket's messages answered",
            timeout_s=8 * TIMEOUT_S,
        )
        stopping.start()
        stopping.join(TIMEOUT_S)
        assert not stopping.is_alive(), "the shutdown waited for a client that does not read"
        dropped = [r.getMessage() for r in caplog.records if "WebSocket dropped" in r.getMessage()]
        assert len(dropped) == 1 and "its close took more than 4 s" in dropped[0], dropped
    finally:
        sock.close()  # lets a shutdown that waited for it go on
        if stopping.is_alive():
            stopping.join(TIMEOUT_S)
