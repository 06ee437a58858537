"""What the command tests share.

- ``server``, ``refused_port``: ``send`` and ``shell`` talk to the real core
  behind a real socket (tests/rigs/core_server.py), as the clients do;
- ``serve``, ``fresh``: ``play`` and ``pose`` talk to a real ``halfstep serve``
  (no panel), one a module; ``still`` and ``chain_is_empty`` say what it does
  after a stop.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from rigs.core_server import refused_port, server
from rigs.serve_process import LoggedServe

__all__ = ["chain_is_empty", "fresh", "refused_port", "serve", "server", "still"]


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
