"""What the command tests share.

- ``server``, ``refused_port``: ``send`` and ``shell`` talk to the real core
  behind a real socket (tests/rigs/core_server.py), as the clients do;
- ``serve``, ``fresh``: ``play`` and ``pose`` talk to a real ``halfstep serve``
  (no panel), one a module.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from rigs.core_server import refused_port, server
from rigs.serve_process import LoggedServe

__all__ = ["fresh", "refused_port", "serve", "server"]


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
