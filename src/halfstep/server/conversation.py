"""One client's conversation: its lines in order, one reply each (docs/server.md, section 4).

How this works. The TCP server and the WebSocket handler each keep only
their framing and their I/O; everything between a line and its reply is
here, once, with no I/O of its own (h11's shape): a transport ``feed``s the
lines it framed, then asks ``next_step`` what to do until it is told to
stop, and does it:

- ``Write``: write this reply (then ask again, saying how many bytes of
  replies the client has left unread; a ``last`` one says the answer would
  be ``Pause.IDLE``, so a transport may read on without asking);
- ``Wait``: the reply comes later, as a future (``R!!``, which waits for the
  robot, or a line held while the engine catches up with a chain of instant
  sets); lines after it wait for it, as they may depend on it. Stop reading,
  and call ``answered`` with its reply when it comes;
- ``Pause.YIELD``: the turn is over, lines are left: stop reading, let the other
  clients run, then ask again;
- ``Pause.IDLE``: every line is answered: read on;
- ``Drop``: the client left more than ``max_output_bytes`` of replies
  unread: drop it, saying why.

The TCP connections and the ``/ws`` sockets ask through ``answer_turn``: one
of the scheduler's turns, every reply's text added to the transport's list
of replies not written yet, and the step that ended it (never a ``Write``).

Invariants:
- a turn handles at most ``lines_per_turn`` lines and ends once it has
  taken ``turn_ns`` (the injected clock): a busy client's share of the
  ``Scheduler``'s round robin (scheduler.py), which serves a client with a
  line new to it before the busy ones; a turn begins after a ``YIELD``,
  after a ``Wait``'s answer, and whenever the transport says
  (``begin_turn``: each of the scheduler's turns);
- the backend is flushed (a turn's plan changes as one message) whenever
  the session stops handling lines, before a ``Wait``, ``Pause`` or
  ``Drop``, if a line reached it since the last flush;
- a rejected line is logged once, summed per host (``logs.Summary``), and
  never shows a token (``logs.secret``, ``logs.shown``).
"""

from __future__ import annotations

import collections
import enum
import logging
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Generic, Protocol, TypeAlias, TypeVar

from halfstep.logs import Summary, host_of, secret, shown
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import Command
from halfstep.protocol.parser import MAX_LINE_BYTES
from halfstep.protocol.replies import Counters, Error, Ok, Reply, Status, format_reply

# Lines one client may have handled, and the time its turn may take, before
# the next busy client gets a turn (the scheduler's round robin; a lone
# client's line does not wait for these turns: docs/server.md, section 4).
LINES_PER_TURN = 16
TURN_NS = 100_000
# A busy client's replies (lines still queued after its turn) leave once
# this many are ready; the rest go when its lines run out or it waits for
# a reply. A send to a loaded machine's client costs far more than its
# bytes (the client it wakes takes the CPU: docs/performance.md, issue 20,
# run 5), so a busy client gets few, full writes.
HELD_REPLIES = LINES_PER_TURN

Line = bytes | Overlong
_REPLIES = (Ok, Counters, Error, Status)


class Pending(Protocol):
    """A reply still to come (an ``asyncio.Future`` in the servers)."""

    def done(self) -> bool: ...


P = TypeVar("P", bound=Pending)
C = TypeVar("C")
P_co = TypeVar("P_co", bound=Pending, covariant=True)


class Backend(Protocol[P_co]):
    """Whatever applies a line and answers it: the step clock.

    ``enter`` answers at once or with a pending reply, and says the command
    the line parsed to (``None``: it did not); ``flush`` sends what a turn of
    lines changed, as one message.
    """

    def enter(self, line: bytes | str | Overlong) -> tuple[Command | None, Reply | P_co]: ...

    def flush(self) -> None: ...


@dataclass(frozen=True, slots=True)
class _Given:
    """A line the transport answered itself."""

    line: Line
    reply: Reply


@dataclass(slots=True)  # not frozen: one a line, and a frozen one costs twice as much to make
class Write:
    """Write ``text`` (one reply line, no newline) to the client."""

    text: str
    reply: Reply
    command: Command | None  # what the line parsed to, if it was accepted
    # Nothing is left to handle after it, and the backend has been flushed: the
    # next step would be ``Pause.IDLE``, so a transport may read on at once.
    last: bool = False


@dataclass(frozen=True, slots=True)
class Wait(Generic[P]):
    """Stop reading; ``answered`` with ``pending``'s reply once it comes."""

    pending: P


@dataclass(frozen=True, slots=True)
class Drop:
    """Drop the client: ``why``, for the log."""

    why: str


class Pause(enum.Enum):
    YIELD = "yield"  # lines are left: let the others run, then ask again
    IDLE = "idle"  # every line is answered: read on


Step = Write | Wait[P] | Drop | Pause
# How a turn ended (``answer_turn``): any step but a ``Write``.
Ended: TypeAlias = Wait[P] | Drop | Pause


class Replies(Protocol):
    """Where a transport keeps the replies it has not written yet (a list, a deque)."""

    def append(self, text: str, /) -> None: ...


EMPTY_MESSAGE = Error("empty message: send one command per message")


def message_line(data: bytes) -> tuple[Line, Error | None]:
    """A message (``/ws``, MQTT: one command each) as a line to ``feed``, with
    the error that answers it without the backend, if any: an empty one.

    One trailing newline (or CRLF) is allowed, so a client that sends TCP
    lines works; past ``MAX_LINE_BYTES`` it is an over-long line.
    """
    if data.endswith(b"\n"):
        data = data[:-1].removesuffix(b"\r")
    if len(data) > MAX_LINE_BYTES:
        return Overlong(), None
    return data, None if data else EMPTY_MESSAGE


def over_cap(limit: int) -> str:
    """Why a client with more than ``limit`` bytes of replies unread is dropped."""
    return f"more than {limit} bytes of replies left unread"


class Conversation(Generic[P]):
    """One client's lines and replies; see the module."""

    def __init__(
        self,
        backend: Backend[P],
        peer: str,
        rejected: Summary,
        *,
        max_output_bytes: int,
        overlong: str = "an over-long line",
        clock_ns: Callable[[], int] = time.monotonic_ns,
        lines_per_turn: int = LINES_PER_TURN,
        turn_ns: int = TURN_NS,
    ) -> None:
        self._backend = backend
        self.peer = peer
        self._rejected = rejected
        self._limit = max_output_bytes
        self._overlong = overlong  # how the log names an over-long line
        self._clock_ns = clock_ns
        self._lines_per_turn = lines_per_turn
        self._turn_ns = turn_ns
        # The lines to handle; a _Given one comes with its reply (a framing error).
        self._lines: collections.deque[Line | _Given] = collections.deque()
        self._waiting: tuple[Line, Command | None, P] | None = None
        self._answer: tuple[Line, Command | None, Reply] | None = None
        self._fresh = True  # the next step begins a turn
        self._handled = 0
        self._turn_lines = lines_per_turn  # this turn's budget
        self._next_lines = lines_per_turn  # the next one's (begin_turn)
        self._turn_ends_ns = 0
        self._wrote = False  # the last step was a Write: check the cap first
        self._entered = False  # lines entered since the last flush

    @property
    def idle(self) -> bool:
        """No line left to handle and no reply to wait for."""
        return not self._lines and self._waiting is None and self._answer is None

    @property
    def waiting(self) -> bool:
        return self._waiting is not None

    @property
    def queued(self) -> int:
        """Lines fed and not handled yet (what a transport bounds its reading by)."""
        return len(self._lines)

    def holds(self, replies: int) -> bool:
        """Whether a transport keeps ``replies`` unwritten a while: lines are
        left to handle, none waits, and fewer than ``HELD_REPLIES`` are ready."""
        return replies < HELD_REPLIES and bool(self._lines) and self._waiting is None

    def feed(self, line: Line, reply: Reply | None = None) -> None:
        """One more line, in order; ``reply`` answers it without the backend."""
        self._lines.append(line if reply is None else _Given(line, reply))

    def feed_all(self, lines: Iterable[Line]) -> None:
        self._lines.extend(lines)

    def clear(self) -> None:
        """The client is gone: forget its lines."""
        self._lines.clear()

    def stop(self) -> None:
        """The client is gone mid-turn: forget its lines, send what the turn changed."""
        self._lines.clear()
        self._flush()

    def begin_turn(self, lines: int = 0) -> None:
        """The transport's next call begins a turn (the others have run since);
        of at most ``lines`` lines (a client new to the scheduler: one), else
        of the budget's."""
        self._fresh = True
        self._next_lines = lines or self._lines_per_turn

    def answered(self, reply: Reply) -> None:
        """The reply ``Wait`` waited for: the next step writes it, in a new turn."""
        assert self._waiting is not None, "answered() without a Wait"
        line, command, _pending = self._waiting
        self._waiting = None
        self._answer = (line, command, reply)
        self._fresh = True

    def answer_turn(
        self,
        new: bool,
        replies: Replies,
        unread_bytes: int,
        *,
        framing: int = 0,
        eager: bool = False,
        accepted: list[Command | None] | None = None,
    ) -> tuple[Ended[P], int]:
        """One of the scheduler's turns (``new``: of one line, ``begin_turn``):
        each reply's text appended to ``replies``, until a step that is not a
        ``Write``, which is returned with the client's unread bytes then.

        ``unread_bytes``: the client's replies unread as the turn begins (the
        transport's buffer and the replies it has not written yet); each
        reply adds its text's length and ``framing`` (TCP: its newline).
        ``eager`` (``/ws``): a reply that takes them past ``max_output_bytes``
        ends the turn with ``Drop`` at once, the backend not flushed yet (the
        transport stops the conversation); without it (TCP) ``next_step``
        says so before the client's next line. The command of each reply
        that is not an ``ERR`` goes to ``accepted``.
        """
        self.begin_turn(1 if new else 0)
        next_step, append, limit = self.next_step, replies.append, self._limit
        while True:
            step = next_step(unread_bytes)
            if not isinstance(step, Write):
                return step, unread_bytes
            if accepted is not None and not isinstance(step.reply, Error):
                accepted.append(step.command)
            append(step.text)
            unread_bytes += len(step.text) + framing
            if eager and unread_bytes > limit:
                return Drop(over_cap(limit)), unread_bytes
            if step.last:
                return Pause.IDLE, unread_bytes

    def next_step(self, unread_bytes: int = 0) -> Step[P]:
        """What to do now; ``unread_bytes``: replies written but not read yet."""
        if self._wrote:
            self._wrote = False
            if unread_bytes > self._limit:
                self._flush()
                return Drop(over_cap(self._limit))
        if self._fresh:  # a new turn, or something other than the next line first
            if self._waiting is not None:
                return Wait(self._waiting[2])  # asked again meanwhile: still waiting
            self._fresh = False
            self._handled = 0
            self._turn_lines, self._next_lines = self._next_lines, self._lines_per_turn
            self._turn_ends_ns = self._clock_ns() + self._turn_ns
            if self._answer is not None:
                line, command, reply = self._answer
                self._answer = None
                return self._write(line, command, reply)
        lines = self._lines
        if not lines:
            self._flush()
            return Pause.IDLE
        if self._handled >= self._turn_lines or self._clock_ns() > self._turn_ends_ns:
            self._fresh = True
            self._flush()
            return Pause.YIELD
        self._handled += 1
        item = lines.popleft()
        answer: Reply | P
        if isinstance(item, _Given):
            line, command, answer = item.line, None, item.reply
        else:
            line = item
            command, answer = self._backend.enter(line)
            self._entered = True
        if not isinstance(answer, _REPLIES):
            self._waiting = (line, command, answer)
            self._fresh = True  # until answered: Wait again
            self._flush()
            return Wait(answer)
        return self._write(line, command, answer)

    def _flush(self) -> None:
        if self._entered:
            self._entered = False
            self._backend.flush()

    def _write(self, line: Line, command: Command | None, reply: Reply) -> Write:
        if isinstance(reply, Error):
            self._rejected.event(
                host_of(self.peer),
                logging.INFO,
                "%s: rejected %s: %s",
                self.peer,
                shown(line, overlong=self._overlong),
                "(the reason is not logged either)" if secret(line) else reply.message,
            )
            command = None  # a rejected line's command is not the client's
        self._wrote = True
        if self._lines:
            return Write(format_reply(reply), reply, command)
        self._flush()
        return Write(format_reply(reply), reply, command, True)


class Seats(Generic[C]):
    """A server's opened clients, at most ``max_clients`` at once (docs/server.md, 4).

    Past the limit a client is refused, each server its own way (TCP: one
    ``ERR`` line and a close; ``/ws``: HTTP 503 before the upgrade).
    """

    def __init__(self, max_clients: int) -> None:
        self.limit = max_clients
        self._clients: set[C] = set()

    @property
    def full(self) -> bool:
        return len(self._clients) >= self.limit

    def take(self, client: C) -> bool:
        """A seat for ``client``; ``False`` (nothing changed) if there is none."""
        if self.full:
            return False
        self._clients.add(client)
        return True

    def leave(self, client: C) -> None:
        self._clients.discard(client)

    def __len__(self) -> int:
        return len(self._clients)

    def __iter__(self) -> Iterator[C]:
        return iter(list(self._clients))
