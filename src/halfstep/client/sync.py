"""The blocking client (docs/client.md).

How this works. The wire (one line per command, one reply per line, in order)
is ``halfstep.client.wire``. ``send_many`` pipelines: it writes while it reads,
so a long batch never deadlocks on full socket buffers and the server never
holds many unread replies.

The pairing of replies with lines is the one invariant. Whatever could break it
ends the connection instead of guessing: a timeout, a lost connection, a line
that is not a reply. An exchange cut short by an exception from outside (a
Ctrl-C, ``KeyboardInterrupt``) may leave half a line on the wire and replies
unread. The next use of the client retires that connection first: it ends any
half line with a byte the grammar refuses (so the half command is rejected,
never run as some other command), half-closes, and reads to the end, so every
line already sent is applied before any line sent later. ``emergency_stop``
puts the stop-all on that same connection, after everything sent before it,
and its reply is the last one the server sends there.
"""

from __future__ import annotations

import contextlib
import selectors
import socket
import ssl
import threading
from collections.abc import Iterable
from types import TracebackType

from halfstep.client import builders, wire
from halfstep.client.base import ClientBase
from halfstep.client.wire import (
    CHUNK_BYTES,
    MAX_REPLY_BYTES,
    POISON,
    STOP_ALL,
    ClientError,
    ClientTimeout,
    ConnectionLost,
    Sendable,
)
from halfstep.errors import ProtocolError
from halfstep.protocol.model import Command
from halfstep.protocol.replies import Reply, parse_reply
from halfstep.tls import is_name_mismatch, peer_names

__all__ = ["Client"]


class Client(ClientBase[Reply]):
    """A blocking connection to ``halfstep serve``.

    ``with Client() as c: c.send("I!!")``. The connection opens on ``connect``
    (``with`` does it) or on the first send, and again on the next send after
    it was lost. The arguments (``host``, ``port``, ``timeout``, ``check``,
    ``arm``) are described on ``ClientBase``. Safe to share between threads:
    one exchange at a time.
    """

    def _init_connection(self) -> None:
        self._sock: socket.socket | None = None
        self._decoder = wire.ReplyDecoder()
        self._lock = threading.RLock()
        # Set while an exchange is under way; still set after it means it was
        # cut short from outside and the connection must be retired.
        self._interrupted = False
        self._fully_sent = True
        # The exchange under way sent a HOME, whose reply waits for the homing.
        self._homing = False

    # -- connection ---------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def connect(self) -> None:
        """Open the connection if it is not open; ``ConnectError`` if it cannot be."""
        with self._lock:
            if self._interrupted:
                self._retire(b"")
            if self._sock is not None:
                return
            try:
                sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
            except OSError as error:
                raise wire.connect_error(self.address, error) from None
            # One small line per command: send it now, not after Nagle's delay.
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self.ssl is not None or self._auth is not None:
                sock = self._secure(sock)
            self._sock = sock
            self._decoder = wire.ReplyDecoder()

    def _secure(self, sock: socket.socket) -> socket.socket:
        """TLS and the ``AUTH`` line, if asked for, on a new connection."""
        try:
            if self.ssl is not None:
                sock = self.ssl.wrap_socket(sock, server_hostname=self.host)
            if self._auth is None:
                return sock
            sock.sendall(self._auth)
            decoder = wire.ReplyDecoder()
            replies: list[Reply] = []
            while not replies:
                chunk = sock.recv(CHUNK_BYTES)
                if not chunk:
                    raise ConnectionLost(
                        f"connection to {self.address} lost: the server closed it before "
                        "answering AUTH"
                    )
                replies = decoder.feed(chunk)
        except ssl.SSLCertVerificationError as error:
            sock.close()
            names = None
            if is_name_mismatch(error):
                names = peer_names(self.host, self.port)  # a second handshake, to say why
            raise self._untrusted(error, names) from None
        except OSError as error:
            sock.close()
            if isinstance(error, TimeoutError):
                raise ClientTimeout(f"no answer to AUTH from {self.address}") from None
            raise wire.connect_error(self.address, error) from None
        except ClientError:
            sock.close()
            raise
        refused = self._auth_refused(replies[0])
        if refused is not None or len(replies) > 1:
            sock.close()
            raise refused or ClientError(f"{self.address} answered AUTH twice")
        return sock

    def close(self) -> None:
        """Close the connection. Lines sent but not yet applied may then be dropped."""
        with self._lock:
            self._abandon()

    def __enter__(self) -> Client:
        self.connect()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    # -- sending ------------------------------------------------------------

    def send(self, command: Sendable, *, check: bool | None = None) -> Reply:
        """Send one command (a ``Command``, an instruction, or a raw line); return its reply."""
        return self.send_many((command,), check=check)[0]

    def send_many(self, commands: Iterable[Sendable], *, check: bool | None = None) -> list[Reply]:
        """Send every command pipelined; return their replies in order.

        Every command is encoded (and a bad one refused) before any is sent.
        """
        lines = [wire.encode_line(command, self.arm) for command in commands]
        if not lines:
            return []
        with self._lock:
            self.connect()
            self._homing = any(_homes(line) for line in lines)
            replies = self._exchange(lines)
        if self._checks(check):
            wire.raise_for_errors(lines, replies)
        return replies

    def counters(self) -> tuple[int, ...]:
        """The six half-step counters (``I!!``); ``CommandError`` if refused."""
        return wire.counters_of(self.send(builders.info(), check=False))

    def emergency_stop(self) -> Reply:
        """Send stop-all, ``C!W!A,N,H,0,1``, ahead of anything not yet sent.

        After an exchange cut short by a Ctrl-C, the stop goes on that same
        connection, behind every line already sent there, so nothing sent
        before it runs after it; its reply is the last one there. An
        exchange that sent ``HOME`` is the exception: the server answers the
        lines after it only once the homing is over, so the stop goes on a
        new connection, where it cancels the homing.
        """
        with self._lock:
            if self._interrupted and self._sock is not None:
                if self._homing:
                    # A stop behind the HOME would wait for the homing to be
                    # over: it goes on a new connection, and cancels it.
                    self._abandon()
                    return self.send(STOP_ALL, check=False)
                reply = self._retire(STOP_ALL.encode("ascii") + b"\n")
                if reply is not None:
                    return reply
            return self.send(STOP_ALL, check=False)

    def _submit_line(self, line: str) -> Reply:
        return self.send(line)

    def _submit(self, command: Command) -> Reply:
        return self.send(command)

    # -- inside -------------------------------------------------------------

    def _exchange(self, lines: list[bytes]) -> list[Reply]:
        sock = self._sock
        assert sock is not None
        data = b"".join(lines)
        expected = len(lines)
        replies: list[Reply] = []
        self._interrupted = True
        self._fully_sent = False
        try:
            with selectors.DefaultSelector() as selector, memoryview(data) as view:
                selector.register(sock, selectors.EVENT_READ | selectors.EVENT_WRITE)
                sent = 0
                while len(replies) < expected:
                    events = selector.select(self.timeout)
                    if not events:
                        raise ClientTimeout(
                            f"no reply from {self.address} within {self.timeout:g} s "
                            f"({len(replies)} of {expected} came); the connection is closed",
                            replies,
                        )
                    mask = events[0][1]
                    if sent < len(data) and mask & selectors.EVENT_WRITE:
                        sent += sock.send(view[sent : sent + CHUNK_BYTES])
                        if sent == len(data):
                            self._fully_sent = True
                            selector.modify(sock, selectors.EVENT_READ)
                    if mask & selectors.EVENT_READ:
                        chunk = sock.recv(CHUNK_BYTES)
                        if not chunk:
                            raise ConnectionLost(
                                self._lost("the server closed it", replies, expected), replies
                            )
                        replies.extend(self._decoder.feed(chunk))
                        # TLS: records already decrypted wait in the socket, not the kernel.
                        while isinstance(sock, ssl.SSLSocket) and sock.pending():
                            replies.extend(self._decoder.feed(sock.recv(sock.pending())))
            if len(replies) > expected:
                raise ClientError(
                    f"{self.address} sent more replies than commands: is it a halfstep server?",
                    replies[:expected],
                )
        except ClientError as error:
            self._abandon()
            if not error.replies and replies:
                error.replies = tuple(replies[:expected])
            raise
        except OSError as error:
            self._abandon()
            reason = error.strerror or str(error)
            raise ConnectionLost(self._lost(reason, replies, expected), replies) from None
        self._interrupted = False
        return replies

    def _lost(self, reason: str, replies: list[Reply], expected: int) -> str:
        progress = f" after {len(replies)} of {expected} replies" if replies else ""
        return f"connection to {self.address} lost{progress}: {reason}"

    def _abandon(self) -> None:
        """Close at once; a half-written line is first ended so it can never run."""
        sock = self._sock
        half_line = self._interrupted and not self._fully_sent
        self._sock = None
        self._interrupted = False
        self._fully_sent = True
        if sock is None:
            return
        if half_line:
            with contextlib.suppress(OSError):  # best effort, never waiting
                sock.setblocking(False)
                sock.send(POISON)
        sock.close()

    def _retire(self, tail: bytes) -> Reply | None:
        """End an interrupted connection in order (see the module); return its last reply.

        ``tail`` is written after any half line. Returns ``None`` if the
        connection failed first, so no last reply is known.
        """
        sock = self._sock
        self._sock = None
        poison = b"" if self._fully_sent else POISON
        self._interrupted = False
        self._fully_sent = True
        if sock is None:
            return None
        try:
            sock.sendall(poison + tail)
            sock.shutdown(socket.SHUT_WR)
            last = _last_line(sock)
        except OSError:
            return None
        finally:
            sock.close()
        if last is None or not tail:
            return None
        try:
            return parse_reply(last.decode("ascii"))
        except (UnicodeDecodeError, ProtocolError):
            return None


def _homes(line: bytes) -> bool:
    """Whether ``line`` is ``HOME`` or ``HOME 1,2`` (not ``HOME HERE``): its reply
    comes once the homing is over (docs/protocol.md 1.4.4)."""
    words = line.strip().upper().split(b" ")
    return words[0] == b"HOME" and (len(words) == 1 or words[1] != b"HERE")


def _last_line(sock: socket.socket) -> bytes | None:
    """Read to the end; the last complete line, keeping only a bounded tail."""
    tail = b""
    while True:
        chunk = sock.recv(CHUNK_BYTES)
        if not chunk:
            break
        tail = (tail + chunk)[-2 * MAX_REPLY_BYTES :]
    lines = tail.split(b"\n")
    if len(lines) < 2:
        return None
    last = lines[-2]
    return last[:-1] if last.endswith(b"\r") else last
