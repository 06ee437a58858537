"""Tests of the ``halfstep`` commands (tests/README.md says which file is whose)."""

import io
import sys

import pytest

# The reply to I!! with every counter at 0, as send and shell print it.
ZERO = "OK 0:0 1:0 2:0 3:0 4:0 5:0\n"


def feed_stdin(monkeypatch: pytest.MonkeyPatch, data: bytes | str) -> None:
    """The command reads ``data`` from its standard input (text is encoded first)."""
    raw = data.encode() if isinstance(data, str) else data
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(raw)))
