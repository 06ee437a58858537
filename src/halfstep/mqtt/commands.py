"""The commands that come over MQTT, as one client's lines (docs/mqtt.md, section 3).

How this works. Every command the bridge takes, from any caller, is a line
of one ``Conversation`` (server/conversation.py, the per-client session TCP
and ``/ws`` use): applied in the order the broker delivered them, one reply
each, the lines behind an ``R!!`` (or a line held while the engine catches
up) waiting for it, a turn's plan changes flushed as one message, and a turn
of at most ``LINES_PER_TURN`` lines or ``TURN_NS`` before TCP and the panel
get the loop. Rejected lines are logged and summed as a TCP client's are,
under the peer name ``mqtt``.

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
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeAlias

from halfstep.logs import Summary
from halfstep.protocol.replies import Error, Reply, format_reply
from halfstep.server import conversation
from halfstep.server.conversation import Conversation, Pause, Wait, Write, message_line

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
    """The bridge's commands, answered in order through ``send(request, reply_text)``."""

    def __init__(
        self,
        backend: Backend,
        send: Callable[[Request, str], None],
        *,
        max_pending: int = MAX_PENDING,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self._send = send
        self._max_pending = max_pending
        self.rejected = Summary(log, "lines rejected")
        self._backend = backend
        self._clock_ns = clock_ns
        self._conversation = self._new_conversation()
        self._requests: collections.deque[Request] = collections.deque()  # not answered yet
        self._more = asyncio.Event()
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
        self._more.set()

    async def run(self) -> None:
        """Answer every command taken, as they come (the bridge's task)."""
        while True:
            await self._more.wait()
            self._more.clear()
            try:
                await self._answer()
            except Exception:  # a bug: never the end of every later command
                log.critical("MQTT: a command failed", exc_info=True)
                self._give_up()

    def _new_conversation(self) -> Conversation[asyncio.Future[Reply]]:
        return Conversation(
            self._backend,
            PEER,
            self.rejected,
            max_output_bytes=0,  # never asked about unread bytes: see the module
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
        self._requests.clear()
        self._conversation.stop()
        self.rejected.flush_all()

    async def _answer(self) -> None:
        talk = self._conversation
        while True:
            step = talk.next_step()
            if isinstance(step, Write):
                self.answered += 1
                self._send(self._requests.popleft(), step.text)
            elif isinstance(step, Wait):
                # R!! answers once the robot has re-initialised; the commands
                # after it wait, as a TCP client's lines do.
                talk.answered(await step.pending)
            elif step is Pause.YIELD:
                await asyncio.sleep(0)  # TCP's and the panel's turn
            else:  # Pause.IDLE (a Drop needs unread bytes, which are never said)
                return
