"""A blocking line client: what a test speaks to a real server with."""

from __future__ import annotations

import socket


class Client:
    """A blocking line client."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._buffer = b""

    @property
    def name(self) -> str:
        host, port = self.sock.getsockname()[:2]
        return f"{host}:{port}"

    def send(self, data: bytes | str) -> None:
        self.sock.sendall(data.encode() if isinstance(data, str) else data)

    def line(self) -> str:
        while b"\n" not in self._buffer:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise EOFError(f"connection closed; unfinished: {self._buffer[:80]!r}")
            self._buffer += chunk
        line, _, self._buffer = self._buffer.partition(b"\n")
        return line.decode("ascii")

    def lines(self, count: int) -> list[str]:
        return [self.line() for _ in range(count)]

    def ask(self, *lines: str) -> list[str]:
        """Send ``lines`` in one write; return their replies."""
        self.send("".join(f"{line}\n" for line in lines))
        return self.lines(len(lines))

    def rest(self) -> bytes:
        """Everything until the server closes (raises on timeout)."""
        data = self._buffer
        self._buffer = b""
        while chunk := self.sock.recv(65536):
            data += chunk
        return data

    def close(self) -> None:
        self.sock.close()
