"""The network servers around the step clock (docs/server.md)."""

from halfstep.server.tcp import Backend, TcpServer

__all__ = ["Backend", "TcpServer"]
