"""The blocking client, and the wire pieces both clients share (docs/client.md).

How this works. A command goes out as one line; the server sends exactly one
reply line per command line, in order (docs/protocol.md, section 1), so the
n-th reply read answers the n-th line written and no reply needs an id.
``send_many`` pipelines: it writes while it reads, so a long batch never
deadlocks on full socket buffers and the server never holds many unread
replies. Replies are framed by the protocol's ``LineReader`` with a small
bound, so a peer that is not a halfstep server cannot grow memory.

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
import os
import selectors
import socket
import threading
from collections.abc import Iterable, Sequence
from types import TracebackType

from halfstep.client import builders
from halfstep.errors import HalfstepError, ProtocolError
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.formatter import format_command
from halfstep.protocol.lines import LineReader, Overlong
from halfstep.protocol.model import Command, Instruction, InstructionSet
from halfstep.protocol.replies import Counters, Error, Reply, parse_reply

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "DEFAULT_TIMEOUT",
    "STOP_ALL",
    "Client",
    "ClientError",
    "ClientTimeout",
    "CommandError",
    "ConnectError",
    "ConnectionLost",
    "ReplyDecoder",
    "Sendable",
    "encode_line",
    "raise_for_errors",
]

DEFAULT_HOST = "127.0.0.1"  # where `halfstep serve` listens by default
DEFAULT_PORT = 7600
DEFAULT_TIMEOUT = 5.0  # seconds to connect, and without any reply arriving

# The longest reply is an ``I!!`` reply, six signed 64-bit counters: under
# 150 bytes. Error messages quote at most a short piece of the line. A reply
# line longer than this means the peer is not a halfstep server.
MAX_REPLY_BYTES = 4096

# Bytes asked of the socket per call: a few hundred replies at a time.
_CHUNK = 64 * 1024

# Ends a half-written line with a space, which the grammar refuses anywhere
# (docs/protocol.md, section 2): the half command gets an ERR and never runs.
_POISON = b" \n"

STOP_ALL = format_command(builders.cancel(builders.stop()))  # C!W!A,N,U,0,1

Sendable = Command | Instruction | InstructionSet | str | bytes


# -- errors ---------------------------------------------------------------


class ClientError(HalfstepError):
    """The connection failed: cannot connect, lost, timed out, or not a halfstep server.

    ``replies`` holds the replies that did arrive, in order, when a
    ``send_many`` was cut short.
    """

    def __init__(self, message: str, replies: Sequence[Reply] = ()) -> None:
        super().__init__(message)
        self.replies: tuple[Reply, ...] = tuple(replies)


class ConnectError(ClientError):
    """No connection could be made."""


class ConnectionLost(ClientError):
    """The connection broke or the server closed it before every reply came."""


class ClientTimeout(ClientError):
    """No reply came in time; the connection was closed (replies could no longer be paired)."""


class CommandError(HalfstepError):
    """The server answered ``ERR`` (raised only when checking is asked for).

    ``reply`` is the ``Error``, ``line`` the command line it answers,
    ``index`` its place in the batch and ``replies`` every reply of the batch.
    """

    def __init__(self, reply: Error, line: str, index: int, replies: Sequence[Reply]) -> None:
        super().__init__(f"{line!r} was rejected: {reply.message}")
        self.reply = reply
        self.line = line
        self.index = index
        self.replies: tuple[Reply, ...] = tuple(replies)


# -- the wire -------------------------------------------------------------


def encode_line(item: Sendable, arm: ArmSpec = DEFAULT_ARM) -> bytes:
    """The bytes of one command line, newline included.

    A ``str`` or ``bytes`` is sent as it is (the server judges it), without a
    newline or with one at the end; it must be one line and not blank, since a
    blank line gets no reply. A bare instruction (or set) is sent as ``C!W!``.
    """
    if isinstance(item, str):
        raw = _encode_text(item)
    elif isinstance(item, bytes):
        raw = item
    else:
        if isinstance(item, Instruction | InstructionSet):
            item = builders.cancel(item, arm=arm)
        return format_command(item).encode("ascii") + b"\n"
    if raw.endswith(b"\n"):
        raw = raw[:-1]
    if b"\n" in raw:
        raise ValueError(
            f"one command per line: {_show(raw)} holds a newline; send each line separately "
            "(send_many)"
        )
    if raw in (b"", b"\r"):
        raise ValueError("a blank line gets no reply from the server, so it cannot be sent")
    return raw + b"\n"


def _encode_text(text: str) -> bytes:
    try:
        # surrogateescape gives back the bytes of a command-line argument as typed.
        return text.encode("utf-8", "surrogateescape")
    except UnicodeEncodeError:
        return text.encode("utf-8", "surrogatepass")


def _show(raw: bytes) -> str:
    text = raw.decode("latin-1")
    return repr(text if len(text) <= 40 else text[:37] + "...")


def line_text(raw: bytes) -> str:
    """A sent line for messages: its text without the newline."""
    return raw.rstrip(b"\n").decode("utf-8", "replace")


class ReplyDecoder:
    """Bytes from the server to replies, in order, with bounded memory."""

    def __init__(self) -> None:
        self._reader = LineReader(MAX_REPLY_BYTES)

    def feed(self, data: bytes) -> list[Reply]:
        """The replies ``data`` completes; ``ClientError`` if a line is no reply."""
        replies: list[Reply] = []
        for line in self._reader.feed(data):
            if isinstance(line, Overlong):
                raise ClientError(
                    f"the server sent a line longer than {MAX_REPLY_BYTES} bytes: "
                    "is it a halfstep server?"
                )
            try:
                replies.append(parse_reply(line.decode("ascii")))
            except (UnicodeDecodeError, ProtocolError):
                raise ClientError(
                    f"the server sent a line that is not a reply: {_show(line)}; "
                    "is it a halfstep server?"
                ) from None
        return replies


def raise_for_errors(lines: Sequence[bytes], replies: Sequence[Reply]) -> None:
    """``CommandError`` for the first ``ERR`` among ``replies``, if any."""
    for index, reply in enumerate(replies):
        if isinstance(reply, Error):
            raise CommandError(reply, line_text(lines[index]), index, replies)


def format_address(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def connect_error(address: str, error: OSError) -> ConnectError:
    """``cannot connect to <address>: <reason>``, the same from socket and from asyncio."""
    if isinstance(error, socket.gaierror) or not error.errno:
        reason = error.strerror or str(error) or type(error).__name__
    else:
        reason = os.strerror(error.errno)  # asyncio words it "Connect call failed (...)"
    hint = "; is 'halfstep serve' running?" if isinstance(error, ConnectionRefusedError) else ""
    return ConnectError(f"cannot connect to {address}: {reason}{hint}")


def counters_of(reply: Reply, line: str = "I!!") -> tuple[int, ...]:
    if isinstance(reply, Counters):
        return reply.values
    if isinstance(reply, Error):
        raise CommandError(reply, line, 0, (reply,))
    raise ClientError("the server answered I!! with a plain OK: is it a halfstep server?")


# -- the client -----------------------------------------------------------


class Client(builders.CommandMethods[Reply]):
    """A blocking connection to ``halfstep serve``.

    ``with Client() as c: c.send("I!!")``. The connection opens on ``connect``
    (``with`` does it) or on the first send, and again on the next send after
    it was lost. ``timeout`` bounds connecting and each wait for a reply;
    ``None`` waits for ever. With ``check=True`` an ``ERR`` reply raises
    ``CommandError`` (each send may override it). ``arm`` is what the
    convenience methods validate against (pass the server's configured arm if
    it differs from the default). Safe to share between threads: one exchange
    at a time.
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
        self._sock: socket.socket | None = None
        self._decoder = ReplyDecoder()
        self._lock = threading.RLock()
        # Set while an exchange is under way; still set after it means it was
        # cut short from outside and the connection must be retired.
        self._interrupted = False
        self._fully_sent = True

    # -- connection ---------------------------------------------------------

    @property
    def address(self) -> str:
        return format_address(self.host, self.port)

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
                raise connect_error(self.address, error) from None
            # One small line per command: send it now, not after Nagle's delay.
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock = sock
            self._decoder = ReplyDecoder()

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
        lines = [encode_line(command, self.arm) for command in commands]
        if not lines:
            return []
        with self._lock:
            self.connect()
            replies = self._exchange(lines)
        if self.check if check is None else check:
            raise_for_errors(lines, replies)
        return replies

    def counters(self) -> tuple[int, ...]:
        """The six half-step counters (``I!!``); ``CommandError`` if refused."""
        return counters_of(self.send(builders.info(), check=False))

    def emergency_stop(self) -> Reply:
        """Send stop-all, ``C!W!A,N,U,0,1``, ahead of anything not yet sent.

        After an exchange cut short by a Ctrl-C, the stop goes on that same
        connection, behind every line already sent there, so nothing sent
        before it runs after it; its reply is the last one there.
        """
        with self._lock:
            if self._interrupted and self._sock is not None:
                reply = self._retire(STOP_ALL.encode("ascii") + b"\n")
                if reply is not None:
                    return reply
            return self.send(STOP_ALL, check=False)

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
                        sent += sock.send(view[sent : sent + _CHUNK])
                        if sent == len(data):
                            self._fully_sent = True
                            selector.modify(sock, selectors.EVENT_READ)
                    if mask & selectors.EVENT_READ:
                        chunk = sock.recv(_CHUNK)
                        if not chunk:
                            raise ConnectionLost(
                                self._lost("the server closed it", replies, expected), replies
                            )
                        replies.extend(self._decoder.feed(chunk))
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
                sock.send(_POISON)
        sock.close()

    def _retire(self, tail: bytes) -> Reply | None:
        """End an interrupted connection in order (see the module); return its last reply.

        ``tail`` is written after any half line. Returns ``None`` if the
        connection failed first, so no last reply is known.
        """
        sock = self._sock
        self._sock = None
        poison = b"" if self._fully_sent else _POISON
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


def _last_line(sock: socket.socket) -> bytes | None:
    """Read to the end; the last complete line, keeping only a bounded tail."""
    tail = b""
    while True:
        chunk = sock.recv(_CHUNK)
        if not chunk:
            break
        tail = (tail + chunk)[-2 * MAX_REPLY_BYTES :]
    lines = tail.split(b"\n")
    if len(lines) < 2:
        return None
    last = lines[-2]
    return last[:-1] if last.endswith(b"\r") else last
