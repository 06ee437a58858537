"""Expected events are quiet: one WARNING line each, rate-limited, never a traceback."""

from __future__ import annotations

import logging
import socket
import time

import pytest

from .conftest import ServeFn, wait_for


def test_connect_and_close_churn_past_the_limit_logs_no_error(
    serve: ServeFn, caplog: pytest.LogCaptureFixture
) -> None:
    server = serve(max_clients=1)
    held = server.connect()
    assert held.ask("I!!") == ["OK 0:0 1:0 2:0 3:0 4:0 5:0"]
    with caplog.at_level(logging.INFO):
        for _ in range(200):
            with socket.create_connection(server.address) as sock:
                sock.setsockopt(
                    socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00"
                )
        time.sleep(1.5)  # the refused ones' grace period
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert errors == []
    refused = [r for r in caplog.records if "refused: already 1 clients" in r.getMessage()]
    assert 1 <= len(refused) <= 2, "one line per interval, not one per connection"
    assert held.ask("I!!") == ["OK 0:0 1:0 2:0 3:0 4:0 5:0"]


def test_a_client_that_closes_with_a_backlog_logs_no_send_warnings(
    serve: ServeFn, caplog: pytest.LogCaptureFixture
) -> None:
    server = serve()
    with caplog.at_level(logging.WARNING):
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(server.address)
        sock.sendall(b"I!!\n" * 100_000)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        sock.close()  # a reset, with replies still to write
        wait_for(lambda: server.server.client_count == 0, "the server to let it go")
        time.sleep(0.5)
    assert not [r for r in caplog.records if "socket.send() raised" in r.getMessage()]
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]


def test_rejected_lines_are_summed_up_per_host_not_per_connection(
    serve: ServeFn, caplog: pytest.LogCaptureFixture
) -> None:
    server = serve()
    with caplog.at_level(logging.INFO):
        for _ in range(50):
            client = server.connect()
            assert client.ask("bad line")[0].startswith("ERR ")
            client.close()
        time.sleep(0.5)
    full = [r for r in caplog.records if ": rejected 'bad line'" in r.getMessage()]
    assert len(full) <= 2, f"{len(full)} records for 50 bad lines from one host in a second"
