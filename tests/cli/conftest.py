"""What the command tests share.

- ``server``, ``refused_port``: ``send`` and ``shell`` talk to the real core
  behind a real socket (tests/rigs/core_server.py), as the clients do;
- ``serve``, ``fresh``: ``play`` and ``pose`` talk to a real ``halfstep serve``
  (no panel), one a module; ``still`` and ``chain_is_empty`` say what it does
  after a stop;
- ``instruction``: the one instruction of a line, for the ramp tests.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from halfstep.protocol.model import Instruction
from halfstep.protocol.parser import parse
from rigs.core_server import refused_port, server
from rigs.serve_process import STARTUP, LoggedServe, Serve

__all__ = [
    "chain_is_empty",
    "fields",
    "fresh",
    "instruction",
    "refused_port",
    "serve",
    "serve_with",
    "server",
    "still",
]


def instruction(line: str) -> Instruction:
    """The one instruction of ``line``."""
    parsed = parse(line).instruction_set
    assert parsed is not None
    (only,) = parsed.instructions
    return only


@pytest.fixture(scope="module")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LoggedServe]:
    server = LoggedServe(tmp_path_factory.mktemp("serve") / "serve.log", "--no-http")
    try:
        yield server
    finally:
        assert server.stop() == 0


@pytest.fixture
def fresh(serve: LoggedServe) -> LoggedServe:
    """A stopped arm, empty chain, counters at 0."""
    assert serve.ask("C!W!A,N,H,0,1", "C!!") == ["OK", "OK"]
    return serve


def chain_is_empty(serve: LoggedServe) -> bool:
    """An appended set starts at once only on an empty chain."""
    before = serve.counters()[4]
    assert serve.ask("A!W!4,R,H,5,1") == ["OK"]
    time.sleep(0.3)
    moved = serve.counters()[4] - before
    assert serve.ask("C!W!A,N,H,0,1") == ["OK"]
    return moved == 5


def still(serve: LoggedServe) -> tuple[int, ...]:
    """The counters, which have not moved 0.2 s later: every motor is stopped.

    Read first 0.1 s after the stop: a run the step process shifted after a
    stall (no burst, decisions.md 3) ends at its cut with fewer steps than
    planned, and its report then corrects the counter, a lead or so later.
    """
    time.sleep(0.1)
    first = serve.counters()
    time.sleep(0.2)
    assert serve.counters() == first, "a motor still turns"
    return first


def serve_with(tmp_path: Path, config_text: str) -> tuple[Serve, tuple[str, int]]:
    """``halfstep serve`` (no panel, any free port) with this configuration, and
    its TCP address once it listens."""
    config = tmp_path / "arm.toml"
    config.write_text(config_text, encoding="utf-8")
    process = Serve("--port", "0", "--no-http", "--config", str(config))
    try:
        match = process.wait_log(STARTUP)
    except BaseException:
        process.close()
        raise
    return process, (match["host"], int(match["port"]))


def fields(line: str) -> dict[str, str]:
    """A ``STATUS`` reply's ``name=value`` fields."""
    assert line.startswith("OK "), line
    return dict(field.split("=", 1) for field in line[3:].split(" "))
