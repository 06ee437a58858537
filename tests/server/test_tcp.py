"""The TCP server end to end, over real sockets (src/halfstep/server/tcp.py).

Behaviour is exact (which replies, in which order); time bounds are seconds.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import struct
import threading
import time
import tracemalloc

import pytest

from halfstep.config import ServerSettings
from halfstep.protocol.model import Command
from halfstep.protocol.parser import MAX_LINE_BYTES, parse
from halfstep.protocol.replies import Counters, Reply
from halfstep.server import tcp

from .conftest import TIMEOUT_S, Client, ServeFn, ServerRig, wait_for

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"
OVERLONG = f"ERR line is longer than {MAX_LINE_BYTES} bytes; it was discarded up to its newline"


def bad_motor(text: str) -> str:
    return f"ERR column 1: motor must be one of 0, 1, 2, 3, 4, 5, A, got {text!r}"


def no_errors_logged(caplog: pytest.LogCaptureFixture) -> None:
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert errors == [], [r.getMessage() for r in errors]


# -- replies --------------------------------------------------------------------


def test_replies_in_order(server: ServerRig) -> None:
    client = server.connect()
    assert client.ask(
        "I!!",
        "C!W!0,R,H,2,100000",  # a step every 100 s: nothing moves during this test
        "X1",
        "C!W!0,R,T,5,1",
        "C!!",
        "R!!",
        "I!!",
    ) == [
        ZEROS,
        "OK",
        bad_motor("X1"),
        "ERR column 9: unit must be one of H, D, S, U, got 'T'",
        "OK",
        "OK",
        ZEROS,
    ]


def test_counters_follow_a_move(server: ServerRig) -> None:
    client = server.connect()
    assert client.ask("C!W!0,R,H,5,1|5,L,H,3,1") == ["OK"]

    def done() -> bool:
        return client.ask("I!!") == ["OK 0:5 1:0 2:0 3:0 4:0 5:-3"]

    wait_for(done, "the move to finish")


def test_pipelining_2000_commands_in_one_write(server: ServerRig) -> None:
    client = server.connect()
    lines, expected = [], []
    for i in range(2000):
        kind = i % 4
        if kind == 0:
            lines.append("I!!")
            expected.append(ZEROS)
        elif kind == 1:
            lines.append("C!!")
            expected.append("OK")
        elif kind == 2:
            lines.append(f"X{i}")
            expected.append(bad_motor(f"X{i}"))
        else:
            lines.append("C!W!0,N,S,0,1")
            expected.append("OK")
    assert client.ask(*lines) == expected


def test_the_plan_changes_of_a_pipelined_turn_go_out_together(
    server: ServerRig, monkeypatch: pytest.MonkeyPatch
) -> None:
    # What is pinned is the grouping of a turn's lines, not the turn's time
    # budget: on a loaded machine one line may take longer than 0.1 ms.
    monkeypatch.setattr(tcp, "_TURN_NS", 10**9)
    client = server.connect()
    lines = [f"M!W!{i % 6},{'R' if i % 2 else 'L'},H,1,1" for i in range(96)]
    assert client.ask(*lines, "I!!")[:-1] == ["OK"] * 96
    batches = server.executor.sent
    changes = sum(len(batch) for batch in batches)
    assert changes >= 96, "every line started a run"
    assert len(batches) < 96, "each line's changes went out on their own"
    assert max(len(batch) for batch in batches) > 2


def test_crlf_and_blank_lines(server: ServerRig) -> None:
    client = server.connect()
    client.send(b"\n\r\n\n\r\nI!!\r\n\n\r\nC!!\r\n\n\n")
    assert client.lines(2) == [ZEROS, "OK"]
    # Had a blank line got a reply, it would come before this one.
    assert client.ask("C!W!0,R,T,5,1") == ["ERR column 9: unit must be one of H, D, S, U, got 'T'"]


def test_a_lone_cr_is_not_a_line_end(server: ServerRig) -> None:
    client = server.connect()
    client.send(b"I!!\rI!!\n")
    (reply,) = client.lines(1)
    assert reply.startswith("ERR ")
    assert client.ask("I!!") == [ZEROS]


def test_a_line_split_over_many_writes(server: ServerRig) -> None:
    client = server.connect()
    for byte in b"C!W!0,N,S,0,1\nI!":
        client.send(bytes([byte]))
    assert client.lines(1) == ["OK"]
    client.send(b"!\n")
    assert client.lines(1) == [ZEROS]


def test_a_5000_byte_line_gets_one_err_and_the_next_line_works(server: ServerRig) -> None:
    client = server.connect()
    line = b"C!W!" + b"0" * 4996
    for k in range(0, len(line), 700):  # in pieces, as a network delivers it
        client.send(line[k : k + 700])
    client.send(b"\nI!!\n")
    assert client.lines(2) == [OVERLONG, ZEROS]


def test_a_line_of_exactly_the_limit_is_parsed(server: ServerRig) -> None:
    client = server.connect()
    client.send(b"Y" * MAX_LINE_BYTES + b"\n")
    (reply,) = client.lines(1)
    assert reply.startswith("ERR column 1: motor must be one of")
    assert client.ask("I!!") == [ZEROS]


def test_a_10_mb_flood_without_newline_stays_bounded(serve: ServeFn) -> None:
    server = serve()
    flooder = server.connect()
    other = server.connect()
    chunk = b"Z" * 65536
    total = 10 * 1024 * 1024
    sent = threading.Event()
    failure: list[BaseException] = []

    def flood() -> None:
        try:
            for _ in range(total // len(chunk)):
                flooder.send(chunk)
        except BaseException as error:  # pragma: no cover - reported below
            failure.append(error)
        finally:
            sent.set()

    tracemalloc.start()
    try:
        thread = threading.Thread(target=flood)
        thread.start()
        slowest = 0.0
        rounds = 0
        while not sent.is_set() or rounds < 3:
            t0 = time.monotonic()
            assert other.ask("I!!", f"X{rounds}") == [ZEROS, bad_motor(f"X{rounds}")]
            slowest = max(slowest, time.monotonic() - t0)
            rounds += 1
        thread.join(TIMEOUT_S)
        # The flooder got one ERR for its line, and its connection still works;
        # the reply to its I!! also says the server has read the whole flood.
        flooder.send(b"\nI!!\n")
        assert flooder.lines(2) == [OVERLONG, ZEROS]
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert failure == []
    assert slowest < 5.0, "the other client waited seconds for a reply"
    # Had the server kept the flood, the peak would be over 10 MB.
    assert peak < 4 * 1024 * 1024, f"peak {peak} bytes"


def test_a_client_that_never_reads_is_dropped(
    serve: ServeFn, caplog: pytest.LogCaptureFixture
) -> None:
    limit = 8192
    server = serve(max_output_bytes=limit)
    caplog.set_level(logging.INFO)
    reader = server.connect()
    assert reader.ask("I!!") == [ZEROS]
    # A tiny receive window, so the unread replies pile up in the server.
    silent = server.connect(rcvbuf=1024)
    server.wait_clients(2)

    def never_read() -> None:
        batch = b"I!!\n" * 2500
        try:
            for _ in range(400):
                silent.send(batch)
        except OSError:
            pass  # dropped while still sending: what we expect

    thread = threading.Thread(target=never_read)
    thread.start()
    slowest = 0.0
    # The kernel absorbs a megabyte or two of replies first: ~60,000 lines here.
    deadline = time.monotonic() + 40.0
    while server.server.client_count == 2:
        t0 = time.monotonic()
        assert reader.ask("I!!") == [ZEROS]
        slowest = max(slowest, time.monotonic() - t0)
        assert t0 < deadline, "the silent client was never dropped"
    thread.join(TIMEOUT_S)
    assert slowest < 5.0
    assert f"dropped: more than {limit} bytes of replies left unread" in caplog.text
    assert silent.name in caplog.text  # the log names the client
    for _ in range(3):
        assert reader.ask("I!!", "C!!") == [ZEROS, "OK"]
    server.wait_clients(1)


def test_200_clients_at_once(server: ServerRig) -> None:
    count = 200
    clients = [server.connect() for _ in range(count)]
    server.wait_clients(count)
    failures: list[str] = []

    def talk(index: int, client: Client) -> None:
        try:
            for round_ in range(5):
                tag = f"X{index}r{round_}"
                replies = client.ask(tag, "I!!", "C!!")
                if replies != [bad_motor(tag), ZEROS, "OK"]:
                    failures.append(f"client {index}: {replies}")
        except Exception as error:
            failures.append(f"client {index}: {error!r}")

    threads = [threading.Thread(target=talk, args=(i, c)) for i, c in enumerate(clients)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(TIMEOUT_S * 2)
    assert not any(thread.is_alive() for thread in threads)
    assert failures == []
    assert server.server.client_count == count


def test_past_max_clients_a_connection_is_refused_with_err(
    serve: ServeFn, caplog: pytest.LogCaptureFixture
) -> None:
    server = serve(max_clients=3)
    clients = [server.connect() for _ in range(3)]
    for client in clients:
        assert client.ask("I!!") == [ZEROS]
    refused = server.connect()
    assert refused.rest() == b"ERR too many clients (the limit is 3); try later\n"
    assert "refused: already 3 clients (max_clients)" in caplog.text
    assert server.server.client_count == 3  # a refused one is not counted
    assert clients[0].ask("I!!") == [ZEROS]  # the others are unaffected
    clients[0].close()
    server.wait_clients(2)
    newcomer = server.connect()
    assert newcomer.ask("I!!") == [ZEROS]


def test_a_refused_client_that_talks_first_still_reads_its_err(serve: ServeFn) -> None:
    # Like `printf 'I!!\n' | nc host port`: the line is sent before anything is
    # read. Closing with that line unread would reset the connection, and the
    # client would see a reset instead of the ERR line.
    server = serve(max_clients=1)
    first = server.connect()
    assert first.ask("I!!") == [ZEROS]
    for _ in range(5):
        refused = server.connect()
        refused.send(b"I!!\n" * 10)
        time.sleep(0.02)  # the ERR arrives and the server is done before we read
        assert refused.rest() == b"ERR too many clients (the limit is 1); try later\n"
        refused.close()
    assert first.ask("I!!") == [ZEROS]
    assert server.server.client_count == 1


def test_a_client_vanishing_mid_line_is_harmless(
    server: ServerRig, caplog: pytest.LogCaptureFixture
) -> None:
    other = server.connect()
    gone = server.connect()
    gone.send(b"C!W!0,R,H,10")  # no end of line: never a command
    server.wait_clients(2)
    gone.close()
    server.wait_clients(1)
    time.sleep(0.05)
    assert other.ask("I!!") == [ZEROS]
    no_errors_logged(caplog)


def test_a_client_resetting_with_replies_pending_is_harmless(
    server: ServerRig, caplog: pytest.LogCaptureFixture
) -> None:
    other = server.connect()
    for _ in range(3):
        gone = server.connect()
        gone.send(b"I!!\n" * 5000 + b"C!W!1,R")
        # SO_LINGER 0: close() sends a reset, like a crashed client.
        gone.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        gone.close()
    server.wait_clients(1)
    assert other.ask("I!!", "C!!") == [ZEROS, "OK"]
    no_errors_logged(caplog)


def test_half_close_still_gets_its_replies(server: ServerRig) -> None:
    client = server.connect()
    client.send(b"I!!\nX7\nC!!\n")
    client.sock.shutdown(socket.SHUT_WR)
    assert client.rest() == f"{ZEROS}\n{bad_motor('X7')}\nOK\n".encode()


def test_half_close_after_a_long_pipeline(server: ServerRig) -> None:
    client = server.connect()
    client.send(b"I!!\nC!!\n" * 1000)
    client.sock.shutdown(socket.SHUT_WR)
    assert client.rest() == f"{ZEROS}\nOK\n".encode() * 1000


def test_half_close_drops_an_unfinished_last_line(server: ServerRig) -> None:
    client = server.connect()
    client.send(b"I!!\nC!W!0,R,H,5,1")  # the second line never ends
    client.sock.shutdown(socket.SHUT_WR)
    assert client.rest() == f"{ZEROS}\n".encode()
    other = server.connect()
    assert other.ask("I!!") == [ZEROS]  # it was never applied


def test_clients_do_not_see_each_others_replies(server: ServerRig) -> None:
    first = server.connect()
    second = server.connect()
    first.send("X1\n")
    second.send("X2\n")
    assert second.lines(1) == [bad_motor("X2")]
    assert first.lines(1) == [bad_motor("X1")]


def test_rejected_lines_are_logged_with_the_client_address(
    server: ServerRig, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    client = server.connect()
    assert client.ask("X99") == [bad_motor("X99")]
    assert f"{client.name}: rejected 'X99'" in caplog.text


def test_a_big_pipeline_does_not_starve_other_clients(server: ServerRig) -> None:
    count = 20_000  # some 300 turns of the server's per-connection line budget
    big = server.connect()
    other = server.connect()
    received: list[bytes] = []

    def read_all() -> None:
        size = 0
        expected = (len(ZEROS) + 1) * count
        try:
            while size < expected:
                chunk = big.sock.recv(1 << 20)
                if not chunk:
                    break
                received.append(chunk)
                size += len(chunk)
        except OSError:  # timed out, or closed by the test's failure path
            pass

    reader = threading.Thread(target=read_all)
    reader.start()
    big.send(b"I!!\n" * count)
    slowest = 0.0
    for round_ in range(5):
        t0 = time.monotonic()
        assert other.ask(f"X{round_}") == [bad_motor(f"X{round_}")]
        slowest = max(slowest, time.monotonic() - t0)
    reader.join(TIMEOUT_S * 2)
    if reader.is_alive():
        big.sock.shutdown(socket.SHUT_RDWR)  # end the reader before failing
        reader.join(TIMEOUT_S)
        pytest.fail("the pipelining client did not get its replies in time")
    assert b"".join(received) == f"{ZEROS}\n".encode() * count
    assert slowest < 5.0


def test_a_lone_line_does_not_wait_behind_a_busy_clients_queue(server: ServerRig) -> None:
    # The busy client's 20,000 lines take a second or more; the lone client's
    # move is taken long before they are done, so most of the busy client's
    # later replies already count its steps (one half-step a millisecond).
    count = 20_000
    busy, lone = server.connect(), server.connect()
    busy.send(b"I!!\n" * count)
    assert busy.lines(1) == [ZEROS]
    assert lone.ask("C!W!0,R,H,100000,1") == ["OK"]
    rest = busy.lines(count - 1)
    moved = sum(1 for reply in rest if not reply.startswith("OK 0:0 "))
    assert moved > count // 2, f"only {moved} of {count - 1} replies after the move saw it"
    assert all(reply.startswith("OK 0:") for reply in rest)


@pytest.mark.parametrize("line", [b"I!!\xff", b"\x00", b"I!! ", b"\tI!!", b"\xc3\xa9"])
def test_bytes_outside_printable_ascii_make_an_err(server: ServerRig, line: bytes) -> None:
    client = server.connect()
    client.send(line + b"\nI!!\n")
    first, second = client.lines(2)
    assert first.startswith("ERR ")
    assert first.isascii()
    assert second == ZEROS


class _Cancelling:
    """A backend whose ``R!!`` reply never comes: the future is cancelled (a bug)."""

    def __init__(self) -> None:
        self.waiting: list[asyncio.Future[Reply]] = []

    def enter(self, line: object) -> tuple[Command | None, Reply | asyncio.Future[Reply]]:
        if line == b"R!!":
            later: asyncio.Future[Reply] = asyncio.get_running_loop().create_future()
            self.waiting.append(later)
            return parse("R!!"), later
        return parse("I!!"), Counters((0,) * 6)

    def flush(self) -> None:
        pass


def test_a_reply_future_that_is_cancelled_drops_the_client_not_hangs_it(
    caplog: pytest.LogCaptureFixture,
) -> None:
    async def main() -> bytes:
        backend = _Cancelling()
        server = tcp.TcpServer(backend, ServerSettings(port=0))  # type: ignore[arg-type]
        await server.start()
        host, port = server.address
        reader, writer = await asyncio.open_connection(host, port)
        writer.write(b"R!!\nI!!\n")
        await writer.drain()
        for _ in range(100):
            if backend.waiting:
                break
            await asyncio.sleep(0.01)
        backend.waiting[0].cancel()
        # The connection ends (dropped), rather than the I!! waiting for ever.
        data = await asyncio.wait_for(reader.read(), TIMEOUT_S)
        writer.close()
        await server.close()
        return data

    with caplog.at_level(logging.CRITICAL, logger="halfstep.server"):
        data = asyncio.run(main())
    assert data == b""  # no reply: neither to the R!! nor to the line behind it
    assert "dropped: a reply it waited for failed" in caplog.text
