"""The server's one queue of clients with lines to answer (docs/server.md, section 4).

How this works. The TCP connections and the ``/ws`` sockets do not answer
their lines in callbacks of their own: a client with lines waiting tells
the one ``Scheduler`` it is ``ready``, and the scheduler runs its turns (a
turn: ``conversation.Conversation``'s budget, 16 lines or 0.1 ms) in
*rounds*, one event-loop callback each:

- a round runs turns until it has taken ``round_ns``, at least one; then
  each client that had a turn in it ``end_round``s (writes its replies, one
  write a client a round), and the loop does its I/O. Lines are left: the
  next round is called soon, after that I/O;
- a client that becomes ready (a line came while it had none; a reply it
  waited for came) joins the *new* list; one that had its turn and still has
  lines goes to the tail of the *old* list; one with none left leaves. A
  round serves the new list first, and the old list round robin (fq_codel's
  new and old flows, RFC 8290 section 4.2, with a quantum of one turn).

So a lone client's line waits for the round under way and the loop's I/O,
not for a turn of every busy client: it is served before any busy client's
next queued line. A busy client cannot stay new (one turn, then the old
list), and while old clients wait, new ones take at most half a round:
clients that each send one line at a time cannot starve the busy ones
either.

Invariants:
- a client is in at most one list, once; the order of its own lines and
  replies is its own (the conversation's), never changed here;
- a round runs at least one turn, and ends once ``round_ns`` has passed
  (the injected clock), so nothing holds the loop longer than a round and
  the last turn;
- a turn or an ``end_round`` that raises is logged and that client alone
  is aborted: the others, and the rounds, go on.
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
# client's line waits about this plus that I/O (docs/performance.md, the
# issue-20 run). Longer rounds answer more lines a send; shorter ones answer
# a lone line sooner.
ROUND_NS = 2_000_000


class Client(Protocol):
    """What the scheduler asks of a TCP connection or a ``/ws`` socket."""

    def turn(self) -> bool:
        """Answer one turn of lines; ``True``: lines are left for another turn."""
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
        touched: dict[Client, None] = {}  # in the order of their first turn
        while new or old:
            client = new.popleft() if new and (not old or now_ns < half_ns) else old.popleft()
            touched[client] = None
            try:
                more = client.turn()
            except Exception:
                log.critical("a client's turn failed; dropping it", exc_info=True)
                more = False
                _abort(client)
            if more:
                old.append(client)
            else:
                queued.discard(client)
            now_ns = clock_ns()
            if now_ns >= ends_ns:
                break
        for client in touched:
            try:
                client.end_round()
            except Exception:
                log.critical("writing a client's replies failed; dropping it", exc_info=True)
                _abort(client)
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


def _abort(client: Client) -> None:
    try:
        client.abort()
    except Exception:
        log.critical("dropping a failed client failed too", exc_info=True)
