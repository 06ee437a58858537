"""What the blocking and the asyncio client share: how they are made.

Both take the same arguments, in the same order, and keep them as the same
attributes; each adds only its own connection state in ``_init_connection``.
An option both clients need is added here, once.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import TypeVar

from halfstep.client import builders
from halfstep.client.wire import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_TIMEOUT, format_address
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec

__all__ = ["ClientBase"]

R = TypeVar("R")


class ClientBase(builders.CommandMethods[R]):
    """Where the server is, how long to wait for it, and what to check.

    ``timeout`` bounds connecting and each wait for a reply; ``None`` waits for
    ever. With ``check=True`` an ``ERR`` reply raises ``CommandError`` (each
    send may override it). ``arm`` is what the convenience methods validate
    against (pass the server's configured arm if it differs from the default).
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        timeout: float | None = DEFAULT_TIMEOUT,
        *,
        check: bool = False,
        arm: ArmSpec = DEFAULT_ARM,
    ) -> None:
        self.host = host
        self.port = port
        self.timeout = timeout
        self.check = check
        self.arm = arm
        self._init_connection()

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
