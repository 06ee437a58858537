"""What the blocking and the asyncio client share: how they are made.

Both take the same arguments, in the same order, and keep them as the same
attributes; each adds only its own connection state in ``_init_connection``.
An option both clients need is added here, once.
"""

from __future__ import annotations

import ssl
from abc import abstractmethod
from typing import TypeVar

from halfstep.client.methods import CommandMethods
from halfstep.client.wire import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    DEFAULT_TIMEOUT,
    ConnectError,
    auth_line,
    format_address,
)
from halfstep.errors import HalfstepError
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.replies import Error, Reply

__all__ = ["ClientBase"]

R = TypeVar("R")


class ClientBase(CommandMethods[R]):
    """Where the server is, how long to wait for it, and what to check.

    ``timeout`` bounds connecting and each wait for a reply; ``None`` waits for
    ever. With ``check=True`` an ``ERR`` reply raises ``CommandError`` (each
    send may override it). ``arm`` is what the convenience methods validate
    against (pass the server's configured arm if it differs from the default).

    ``token`` is sent in an ``AUTH`` line as each connection opens (a server
    off loopback asks for one; docs/server.md, "Security"); a wrong one is a
    ``ConnectError``. ``tls=True`` speaks TLS, trusting the system's CAs, or
    only ``ca_file``'s (which implies TLS; for a self-signed certificate, the
    certificate itself); an ``ssl.SSLContext`` is used as it is.
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        timeout: float | None = DEFAULT_TIMEOUT,
        *,
        check: bool = False,
        arm: ArmSpec = DEFAULT_ARM,
        token: str | None = None,
        tls: bool | ssl.SSLContext = False,
        ca_file: str | None = None,
    ) -> None:
        self.host = host
        self.port = port
        self.timeout = timeout
        self.check = check
        self.arm = arm
        self._auth = auth_line(token) if token is not None else None
        self.ssl: ssl.SSLContext | None = None
        self._ca_file: str | None = None  # named in an untrusted-certificate error
        if isinstance(tls, ssl.SSLContext):
            self.ssl = tls
        elif tls or ca_file is not None:
            from halfstep.tls import client_context

            self.ssl = client_context(ca_file)
            self._ca_file = ca_file
        self._init_connection()

    def _untrusted(
        self, error: ssl.SSLCertVerificationError, names: list[str] | None
    ) -> ConnectError:
        """The error for a certificate refused: which names it holds, which file was trusted."""
        from halfstep.tls import describe_ssl_error

        reason = describe_ssl_error(error, host=self.host, ca_file=self._ca_file, names=names)
        return ConnectError(f"cannot connect to {self.address}: {reason}")

    def _auth_refused(self, reply: Reply) -> HalfstepError | None:
        """The error for an ``AUTH`` line's reply, or ``None`` if it was ``OK``."""
        if isinstance(reply, Error):
            return ConnectError(f"{self.address} refused the token: {reply.message}")
        return None

    @abstractmethod
    def _init_connection(self) -> None:
        """Set up the client's own (not yet open) connection state."""

    @property
    def address(self) -> str:
        return format_address(self.host, self.port)

    @property
    @abstractmethod
    def connected(self) -> bool:
        """Whether a connection is open (and, for the asyncio client, not failed)."""

    def _checks(self, check: bool | None) -> bool:
        """Whether this send raises on ``ERR``: its own ``check`` or the client's."""
        return self.check if check is None else check
