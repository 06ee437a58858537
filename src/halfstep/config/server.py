"""``[server]``: where ``halfstep serve`` listens, how it bounds clients, and
its TLS files (docs/server.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from halfstep.config.table import Table

SERVER_KEYS = ("host", "port", "max_clients", "max_output_bytes", "tls_cert", "tls_key")


@dataclass(frozen=True, slots=True)
class ServerSettings:
    """``[server]``: where ``halfstep serve`` listens and how it bounds clients."""

    host: str = "127.0.0.1"
    port: int = 7600
    # Enough for a lab full of frontends; each client costs a few KiB.
    max_clients: int = 256
    # Unread replies a client may leave queued before it is dropped: about
    # 4,000 counter replies, far more than a frontend that reads ever has.
    max_output_bytes: int = 256 * 1024
    # PEM files: with both, TCP and the web panel are served over TLS.
    tls_cert: str | None = None
    tls_key: str | None = None


def read_server(table: Table, base: Path) -> ServerSettings:
    d = ServerSettings()
    server = ServerSettings(
        table.text("host", d.host, what="a host name or address"),
        table.integer("port", d.port, low=0, high=65535),
        table.integer("max_clients", d.max_clients, low=1, high=100_000),
        table.integer("max_output_bytes", d.max_output_bytes, low=4096, high=1 << 30),
        table.path("tls_cert", base),
        table.path("tls_key", base),
    )
    if (server.tls_cert is None) != (server.tls_key is None):
        raise table.error(None, "tls_cert and tls_key go together: set both or neither")
    return server
