"""The clients are tested against the real core behind a real socket (tests/rigs/core_server.py)."""

from rigs.core_server import refused_port, server

__all__ = ["refused_port", "server"]
