"""The commands that come over MQTT, as one client's lines (docs/mqtt.md, section 3).

How this works. Every command the bridge takes, from any caller, is a line
of one ``Conversation`` (server/conversation.py, the per-client session TCP
and ``/ws`` use): applied in the order the broker delivered them, one reply
each, the lines behind an ``R!!`` (or a line held while the engine catches
up) waiting for it, a turn's plan changes flushed as one message. Its turns
come from serve's one ``Scheduler`` (server/scheduler.py), beside every TCP
connection's and ``/ws`` socket's: commands with none before them go first,
a flood of them takes its turns round robin with the busy clients, and a
turn whose command fails (a bug) answers that command and every one after
it with an ``ERR`` while later commands run as before. Rejected lines are
logged and summed as a TCP client's are, under the peer name ``mqtt``.

What is MQTT's own, and stays here:
- a command that cannot run gets its answer without the engine, in order:
  an empty message, or a response topic with a wildcard (its reply goes to
  ``.../reply``); a message over ``MAX_LINE_BYTES`` is an over-long line;
- at most ``MAX_PENDING`` commands not answered yet; past that a command is
  answered at once with an ``ERR`` and dropped, so a flood of commands cannot
  grow memory. (The replies have no byte cap of their own: they go to paho,
  whose queue to the broker is bounded, not to a reader that may stall.)
"""

from __future__ import annotations

import asyncio
import collections
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeAlias

from halfstep.logs import Summary
from halfstep.protocol.replies import Error, Reply, format_reply
from halfstep.server import conversation
from halfstep.server.conversation import Conversation, Pause, Wait, message_line
from halfstep.server.scheduler import Scheduler

log = logging.getLogger("halfstep.mqtt")

# Commands not answered yet: far more than any caller keeps in flight.
MAX_PENDING = 256
PEER = "mqtt"  # how the log names the commands' sender

WILD_RESPONSE = Error(
    "the response topic has a wildcard ('+' or '#'), so no reply can go there: "
    "the command was not run"
)
_WILDCARDS = frozenset("+#")
_FAILED = Error("internal error; the command may not have run, and was dropped (see the log)")
_TOO_MANY = Error(f"too many commands waiting over MQTT ({MAX_PENDING}); this one was dropped")

# Whatever applies a line and answers it: the step clock.
Backend: TypeAlias = conversation.Backend[asyncio.Future[Reply]]


@dataclass(frozen=True, slots=True)
class Request:
    """One message on the command topic."""

    payload: bytes
    response_topic: str | None
    correlation: bytes | None


def has_wildcard(topic: str) -> bool:
    return bool(_WILDCARDS & set(topic))


class Commands:
    """The bridge's commands, answered in order through ``send(request, reply_text)``:
    one ``scheduler.Client`` (without ``scheduler``, of a scheduler of its own)."""

    def __init__(
        self,
        backend: Backend,
        send: Callable[[Request, str], None],
        *,
        max_pending: int = MAX_PENDING,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        scheduler: Scheduler | None = None,
    ) -> None:
        self._send = send
        self._max_pending = max_pending
        self.rejected = Summary(log, "lines rejected")
        self._backend = backend
        self._clock_ns = clock_ns
        self._scheduler = scheduler or Scheduler(clock_ns=clock_ns)
        self._conversation = self._new_conversation()
        self._requests: collections.deque[Request] = collections.deque()  # not answered yet
        self._stopped = False
        self.answered = 0  # commands answered so far

    def take(self, request: Request) -> None:
        """One more command, from the broker (in the event loop)."""
        if len(self._requests) >= self._max_pending:
            self._send(request, format_reply(_TOO_MANY))
            return
        self._requests.append(request)
        if request.response_topic is not None and has_wildcard(request.response_topic):
            # No reply can be published there (mosquitto passes it on): not
            # run, so a caller never moves the arm without hearing of it.
            self._conversation.feed(request.payload, WILD_RESPONSE)
        else:
            self._conversation.feed(*message_line(request.payload))
        if not self._stopped and not self._conversation.waiting:
            self._scheduler.ready(self)

    # scheduler.Client: the scheduler runs the turns, beside TCP's and /ws's

    def turn(self, new: bool) -> bool:
        """One turn of commands (``new``: one), each reply sent as it is
        answered; ``True``: commands are left."""
        talk = self._conversation
        if self._stopped or talk.waiting:
            return False
        replies: list[str] = []
        try:
            step, _ = talk.answer_turn(new, replies, 0)
        finally:  # the replies of a turn that then failed are sent too, in order
            for text in replies:
                self.answered += 1
                request = self._requests.popleft()
                try:
                    self._send(request, text)
                except Exception:  # a bug: never the replies after it
                    log.critical("MQTT: a reply could not be sent", exc_info=True)
        if isinstance(step, Wait):
            # R!! answers once the robot has re-initialised; the commands
            # after it wait, as a TCP client's lines do.
            step.pending.add_done_callback(lambda reply: self._reinitialised(talk, reply))
        # Pause.IDLE: none left (never a Drop: no cap on unread replies).
        return step is Pause.YIELD

    def end_round(self) -> None:
        """Nothing to write: each reply went to paho as it was answered."""

    def abort(self) -> None:
        """A turn failed (a bug): never the end of every later command."""
        self._give_up()

    def _reinitialised(
        self, talk: Conversation[asyncio.Future[Reply]], reply: asyncio.Future[Reply]
    ) -> None:
        if self._stopped or talk is not self._conversation:
            return  # given up or stopped meanwhile: its commands are answered
        error = reply.exception() if not reply.cancelled() else asyncio.CancelledError()
        if error is not None:
            log.critical("MQTT: an R!! failed", exc_info=error)
            self._give_up()
            return
        talk.answered(reply.result())
        self._scheduler.ready(self)

    def _new_conversation(self) -> Conversation[asyncio.Future[Reply]]:
        return Conversation(
            self._backend,
            PEER,
            self.rejected,
            # No cap on unread replies: they go to paho, not to a reader that
            # may stall (see the module); a turn's count only its own.
            max_output_bytes=sys.maxsize,
            overlong="an over-long message",
            clock_ns=self._clock_ns,
        )

    def _give_up(self) -> None:
        """After a failure: every command not answered yet gets an ``ERR``, and
        the next ones a conversation of their own."""
        self._conversation.stop()
        self._conversation = self._new_conversation()
        while self._requests:
            self._send(self._requests.popleft(), format_reply(_FAILED))

    def stop(self) -> None:
        """No more commands: forget those not answered, send what the turn changed."""
        self._stopped = True
        self._requests.clear()
        self._conversation.stop()
        self.rejected.flush_all()
