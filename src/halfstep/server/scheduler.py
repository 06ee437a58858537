"""The server's one queue of clients with lines to answer (docs/server.md, section 4).

How this works. The TCP connections, the ``/ws`` sockets and the MQTT
bridge's commands (one client, mqtt/commands.py) do not answer their lines
in loop callbacks of their own: a client with lines waiting
tells the one ``Scheduler`` it is ``ready``, and the scheduler runs its
turns (``conversation.Conversation``'s: 16 lines or 0.1 ms) in *rounds*,
one event-loop callback each:

- a client that becomes ready (a line came while it had none queued, or the
  reply it waited for came) joins the *new* list; a round serves that list
  first, one line a client, then the *old* list round robin, a turn a
  client. A client with lines left after its turn goes to the old list's
  tail; one with none leaves (fq_codel's new and old flows, RFC 8290
  section 4.2, by lines instead of bytes);
- a round runs turns until it has taken ``round_ns``, at least one; a
  client is told to write (``end_round``) once a round: at once when its
  turn left it nothing, else at the round's end, as it may have another
  turn in it (a busy client then writes only once it has a few replies:
  ``conversation.HELD_REPLIES``). Lines are left: the next round is called
  soon, after the loop's I/O.

So a lone client's line waits for the round under way and the loop's I/O,
then goes before every busy client's next queued line; it never waits for a
turn of each busy client. A client cannot stay new (one line, then the old
list), and while old clients wait, new ones take at most half a round, so
clients that each send one line at a time cannot starve the busy ones.

Invariants:
- a client is in at most one list, once; the order of its own lines and
  replies is its conversation's, never changed here;
- a round runs at least one turn and ends once ``round_ns`` has passed (the
  injected clock): nothing holds the loop longer than a round and a turn;
- a turn or an ``end_round`` that raises is logged and that client alone is
  aborted (and not told to write after that): the others, and the rounds,
  go on.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import time
from collections.abc import Callable
from typing import Protocol

log = logging.getLogger(__name__)

# How long a round of turns may take before the loop does its I/O: a lone
# client's line waits about this and that I/O. With a write each round,
# shorter rounds meant fewer lines a send (at 0.5 ms the lines answered a
# second to 50 pipelining clients fell by half); with a busy client's
# replies held to 16 a write, 1 ms answered as many lines as 2 ms and a lone
# one sooner (docs/performance.md, issue 20's runs 4 and 5).
ROUND_NS = 1_000_000


class Client(Protocol):
    """What the scheduler asks of a TCP connection, a ``/ws`` socket or the
    MQTT bridge's commands."""

    def turn(self, new: bool) -> bool:
        """Answer one turn of lines (``new``: one line); ``True``: lines are left."""
        ...

    def end_round(self) -> None:
        """The round is over: write what its turns answered."""
        ...

    def abort(self) -> None:
        """A turn failed (a bug): drop the client."""
        ...


class Scheduler:
    """Every client's turns, new clients first, the others round robin; see the module."""

    def __init__(
        self,
        *,
        round_ns: int = ROUND_NS,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        call_soon: Callable[[Callable[[], None]], object] | None = None,
    ) -> None:
        self._round_ns = round_ns
        self._clock_ns = clock_ns
        self._call_soon = call_soon  # None: the running loop's, found at each call
        self._new: collections.deque[Client] = collections.deque()
        self._old: collections.deque[Client] = collections.deque()
        self._queued: set[Client] = set()  # in either list
        self._called = False  # a round is called

    @property
    def busy(self) -> bool:
        """Some client has lines waiting for a turn."""
        return bool(self._queued)

    def ready(self, client: Client) -> None:
        """``client`` has lines (or a reply) to answer; nothing if it is queued already."""
        if client in self._queued:
            return
        self._queued.add(client)
        self._new.append(client)
        self._call()

    def run(self) -> None:
        """One round (the loop callback)."""
        self._called = False
        clock_ns = self._clock_ns
        now_ns = clock_ns()
        ends_ns = now_ns + self._round_ns
        half_ns = now_ns + self._round_ns // 2
        new, old, queued = self._new, self._old, self._queued
        # Clients with lines left, in the order of their first turn: they may
        # have another turn this round, so they write at its end.
        busy: dict[Client, None] = {}
        while new or old:
            first = bool(new) and (not old or now_ns < half_ns)
            client = new.popleft() if first else old.popleft()
            try:
                more = client.turn(first)
            except Exception:
                log.critical("a client's turn failed; dropping it", exc_info=True)
                queued.discard(client)
                busy.pop(client, None)
                _abort(client)  # dropped: nothing of it is written
            else:
                if more:
                    old.append(client)
                    busy[client] = None
                else:
                    queued.discard(client)
                    busy.pop(client, None)
                    _end_round(client)  # no more turns for it this round: its replies go now
            now_ns = clock_ns()
            if now_ns >= ends_ns:
                break
        for client in busy:
            if not _end_round(client):  # dropped: no more turns (it is in the old list)
                queued.discard(client)
                old.remove(client)
        if queued:
            self._call()

    def _call(self) -> None:
        if self._called:
            return
        self._called = True
        if self._call_soon is None:
            asyncio.get_running_loop().call_soon(self.run)
        else:
            self._call_soon(self.run)


def _end_round(client: Client) -> bool:
    """``False``: it raised, and the client was aborted."""
    try:
        client.end_round()
    except Exception:
        log.critical("writing a client's replies failed; dropping it", exc_info=True)
        _abort(client)
        return False
    return True


def _abort(client: Client) -> None:
    try:
        client.abort()
    except Exception:
        log.critical("dropping a failed client failed too", exc_info=True)
