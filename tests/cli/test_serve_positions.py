"""``STATUS`` and ``HOME HERE`` through a real ``halfstep serve`` on ``sim``,
over TCP, with a soft limit (issue 22's example; docs/protocol.md 1.4)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rigs.serve_process import Serve, connect

from .conftest import fields, serve_with

# 0.2 ms a half-step: the U move reaches its limit in 0.1 s.
CONFIG = "[motor.1]\ninterval = 0.0002\nmax = 500\n"


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[Serve, tuple[str, int]]]:
    process, address = serve_with(tmp_path, CONFIG)
    try:
        yield process, address
        assert process.stop() == 0
    finally:
        process.close()


def test_home_here_then_a_soft_limit_over_tcp(served: tuple[Serve, tuple[str, int]]) -> None:
    process, address = served
    client = connect(address)
    try:
        (status,) = client.ask("STATUS")
        assert fields(status)["1.homed"] == "false"
        assert client.ask("HOME HERE 1", "C!W!1,R,H,600,1", "HOME") == [
            "OK",
            "ERR soft limit: motor 1 would reach 600, its max is 500",
            "ERR no motor has a switch (endstop) configured; "
            "HOME HERE marks motors homed where they stand",
        ]
        assert client.ask("C!W!1,R,U,0,1") == ["OK"]
        deadline = time.monotonic() + 10  # generous: the move takes 0.1 s
        while True:
            (status,) = client.ask("STATUS")
            now = fields(status)
            if now["1.moving"] == "false" or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert (now["1.position"], now["1.counter"], now["1.homed"], now["chain"]) == (
            "500",
            "500",
            "true",
            "0",
        )
        process.wait_log("WARNING.*motor 1 stops at its soft max, position 500")
        assert client.ask("C!!", "I!!", "STATUS")[1] == "OK 0:0 1:0 2:0 3:0 4:0 5:0"
        assert fields(client.ask("STATUS")[0])["1.position"] == "500"
    finally:
        client.close()
