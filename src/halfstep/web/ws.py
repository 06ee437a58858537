"""The line protocol over WebSocket, at ``/ws`` (docs/web.md).

How this works. Each message a client sends is one command line; its reply
is one text message, exactly the TCP reply line (``OK``, ``OK 0:.. 5:..``,
``ERR ...``), and replies go out in the order the commands came. Unless the
client asked for ``?status=0``, status messages (JSON objects, so they never
start like a reply) go out too, from the one ``StatusStream``.

Bounds, so no client can stall the others or grow memory:
- a message over ``MAX_LINE_BYTES`` gets one ``ERR`` like an over-long TCP
  line; one over ``MAX_MESSAGE_BYTES`` closes the socket (1009), as aiohttp
  then refuses to read it at all;
- replies left unread (queued, or written and still in the socket's buffer,
  as on TCP) are capped in bytes (``[server] max_output_bytes``), and one
  write of a status may take ``SEND_TIMEOUT_S`` at most; past either the
  client is dropped, with a log line. Statuses never queue: a client that is
  behind gets only the newest one. The replies queued go out as one write
  of their frames, not one send each (``_Client.write``).
- a close (shutdown, logout) takes ``CLOSE_BOUND_S`` at most: a client that
  stopped reading, its replies still in the transport's buffer, is dropped
  then, so it cannot hold the server's shutdown.

Who may connect: see ``hosts.origin_refusal``.

The dead man's switch (``?deadman=1``, what the panel uses): the motors this
socket set turning with no end (``L``/``R`` with unit ``U``, by a ``C`` or
``M``) and that still run that very instruction when the socket closes are
stopped then, each with ``M!D!<m>,N,U,0,1``. A browser that crashes, a
laptop that sleeps or a network that fails mid-jog cannot leave a motor
turning.
"""

from __future__ import annotations

import asyncio
import collections
import functools
import logging
import struct

from aiohttp import WSCloseCode, WSMsgType, web

from halfstep.engine.views import SessionView
from halfstep.errors import StepClockStopped
from halfstep.logs import Summary
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.model import (
    Action,
    ChainModifier,
    Command,
    Instruction,
    Motor,
    Rotation,
    SpecialKind,
    Unit,
)
from halfstep.protocol.replies import Reply, format_reply
from halfstep.server.admission import peer_name
from halfstep.server.auth import Authenticator, Presence, TokenStore
from halfstep.server.conversation import (
    LINES_PER_TURN,
    Conversation,
    Drop,
    Ended,
    Pause,
    Seats,
    Wait,
    message_line,
)
from halfstep.server.httpwatch import Watched
from halfstep.server.scheduler import Scheduler
from halfstep.web.hosts import Access, Refusals, local_address, origin_refusal
from halfstep.web.login import COOKIE, Login, unauthorized
from halfstep.web.stream import Backend, StatusStream

log = logging.getLogger(__name__)

# Past this a message is not even read (aiohttp closes with 1009); up to it,
# an over-long one is answered like an over-long TCP line.
MAX_MESSAGE_BYTES = 64 * 1024
# One write that takes longer than this means the client stopped reading.
SEND_TIMEOUT_S = 10.0
# The turns (a socket's messages and time before the next busy client's
# turn, a socket with a message new to it first) are the scheduler's, as on
# TCP: scheduler.Scheduler, conversation.LINES_PER_TURN (docs/server.md, 4).
# A ping this often finds clients that vanished without closing.
_HEARTBEAT_S = 20.0
# How long closing waits for the client's close frame.
_CLOSE_TIMEOUT_S = 2.0
# How long a close may take in all: writing the close frame, which waits for
# the client to read what is written before it, then that wait. Past it the
# socket is dropped: a client that stopped reading never holds a close (nor
# the server's shutdown, which closes every socket).
CLOSE_BOUND_S = 2 * _CLOSE_TIMEOUT_S


class _Client:
    """One WebSocket: its reply queue, its newest status, its writer task."""

    def __init__(self, ws: web.WebSocketResponse, request: web.Request, *, deadman: bool) -> None:
        self.ws = ws
        self.deadman = deadman
        # With the dead man's switch: each motor this socket left turning with
        # no end, and the instruction that does it.
        self.unlimited: dict[Motor, Instruction] = {}
        self.peer = _peer_name(request)
        self._request = request
        self._replies: collections.deque[str] = collections.deque()
        self._reply_bytes = 0
        self._status: str | None = None
        self._close_reason: str | None = None
        self._wake = asyncio.Event()
        self.dropped = False
        self.session: str | None = None  # the login session's id, if any
        self.presence: Presence | None = None

    @property
    def queued_replies(self) -> int:
        return len(self._replies)

    @property
    def unread_bytes(self) -> int:
        """Replies queued, or written and not sent yet (the transport's buffer)."""
        transport = self._request.transport
        buffered = transport.get_write_buffer_size() if transport is not None else 0
        return self._reply_bytes + buffered

    def answer(
        self, conversation: Conversation[asyncio.Future[Reply]], new: bool
    ) -> tuple[Ended[asyncio.Future[Reply]], list[Command | None]]:
        """A turn of ``conversation``, its replies queued to leave with the
        round's others (``write_replies``); and the commands it accepted,
        each tracked for the dead man's switch (``_track``), even by a turn
        that raises midway: its drop then stops what they left turning.
        Past the cap (``unread_bytes``) the client is dropped."""
        accepted: list[Command | None] = []
        # Measured once a turn: nothing else writes to the socket meanwhile.
        unread = self.unread_bytes
        try:
            step, after = conversation.answer_turn(
                new, self._replies, unread, eager=True, accepted=accepted
            )
        finally:
            if self.deadman:
                for command in accepted:
                    if command is not None:
                        _track(self, command)
        self._reply_bytes += after - unread
        if isinstance(step, Drop):
            self.drop(step.why)
        return step, accepted

    def send_status(self, text: str) -> None:
        self._status = text
        self._wake.set()

    def send_last(self, text: str, reason: str) -> None:
        """The step clock is gone: this status, then a close with ``reason``."""
        self._status = text
        self._close_reason = reason
        self._wake.set()

    def write_replies(self) -> bool:
        """Every reply queued, as text frames in one write; ``False``: the socket is going."""
        transport = self._request.transport
        if transport is None or transport.is_closing() or self.ws.closed:
            self._replies.clear()
            self._reply_bytes = 0
            return False
        if not self._replies:
            return True
        frames = b"".join(map(_text_frame, self._replies))
        self._replies.clear()
        self._reply_bytes = 0
        transport.write(frames)
        return True

    def drop(self, why: str) -> None:
        if self.dropped:
            return
        self.dropped = True
        log.warning("%s: WebSocket dropped: %s", self.peer, why)
        self._replies.clear()
        self._status = None
        transport = self._request.transport
        if transport is not None:
            transport.abort()

    async def close(self, code: int = WSCloseCode.OK, message: bytes = b"") -> None:
        """Close the socket, ``CLOSE_BOUND_S`` at most; past that it is dropped.

        aiohttp writes the close frame once the transport's buffer has drained,
        and a client that stopped reading never drains it: its replies (up to
        ``max_output_bytes``) wait there, and so would the close.
        """
        try:
            await asyncio.wait_for(self.ws.close(code=code, message=message), CLOSE_BOUND_S)
        except TimeoutError:
            self.drop(f"its close took more than {CLOSE_BOUND_S:g} s (it does not read)")

    async def write(self) -> None:
        """Send the statuses, until the socket goes.

        The replies go out at the end of each of the scheduler's rounds, as
        one write of their frames (``write_replies``), not one send each: a
        send costs a system call and wakes the reader, most of a reply's
        time on a busy machine. Any still queued when a status is due go
        first. A status goes out through aiohttp, ``SEND_TIMEOUT_S`` at most.
        """
        while not self.dropped:
            await self._wake.wait()
            self._wake.clear()
            while not self.dropped and (self._replies or self._status is not None):
                if self._replies:
                    if not self.write_replies():
                        return  # closing or closed: the reader sees it too
                    continue
                assert self._status is not None
                text, self._status = self._status, None
                try:
                    await asyncio.wait_for(self.ws.send_str(text), SEND_TIMEOUT_S)
                except TimeoutError:
                    self.drop(f"a write took more than {SEND_TIMEOUT_S:g} s")
                except (ConnectionError, RuntimeError):
                    return  # closing or closed: the reader sees it too
            if self._close_reason is not None and not self.dropped:
                await self.close(WSCloseCode.INTERNAL_ERROR, self._close_reason.encode())
                return


# A socket with this many messages waiting reads no more until they fall to
# half (aiohttp then stops reading the socket once its own buffer is full).
_READ_AHEAD_MESSAGES = 2 * LINES_PER_TURN


class _Talk:
    """One socket's conversation as the scheduler's client (scheduler.Client).

    The reader feeds the messages in; the scheduler's turns answer them,
    each reply queued on the ``_Client`` and written when the round says
    (``end_round``: a busy socket's once 16 are ready).
    """

    def __init__(
        self,
        client: _Client,
        conversation: Conversation[asyncio.Future[Reply]],
        scheduler: Scheduler,
        stream: StatusStream,
    ) -> None:
        self._client = client
        self._conversation = conversation
        self._scheduler = scheduler
        self._stream = stream
        self._room = asyncio.Event()  # set: the reader may read on
        self._room.set()
        self._idle = asyncio.Event()  # set: every message read is answered
        self._idle.set()

    def feed(self, data: bytes) -> bool:
        """One more message; ``True``: read no more before ``room`` (a full queue)."""
        conversation = self._conversation
        conversation.feed(*message_line(data))
        self._idle.clear()
        if not conversation.waiting:
            self._scheduler.ready(self)
        if conversation.queued < _READ_AHEAD_MESSAGES:
            return False
        self._room.clear()
        return True

    async def room(self) -> None:
        """Until the queue is down to half (or the client is dropped)."""
        await self._room.wait()

    async def finish(self) -> None:
        """Until every message read is answered (or the client is dropped)."""
        await self._idle.wait()

    # scheduler.Client

    def turn(self, new: bool) -> bool:
        client, conversation = self._client, self._conversation
        if client.dropped:
            self._gone()
            return False
        step, accepted = client.answer(conversation, new)
        if client.dropped:  # over its cap
            self._gone()
            return False
        if accepted:
            self._stream.poke()  # its effect shows at once
        if conversation.queued <= _READ_AHEAD_MESSAGES // 2:
            self._room.set()
        if isinstance(step, Wait):
            # R!! answers once the robot has re-initialised, a line held
            # during a catch-up once the engine has caught up; the messages
            # after it wait, as on TCP.
            step.pending.add_done_callback(self._answered)
        elif step is Pause.IDLE:
            self._idle.set()
        return step is Pause.YIELD

    def end_round(self) -> None:
        """Write the replies ready (a busy socket's once there are a few)."""
        client = self._client
        if not self._conversation.holds(client.queued_replies):
            client.write_replies()

    def abort(self) -> None:
        self._client.drop("a turn failed")
        self._gone()

    def _answered(self, reply: asyncio.Future[Reply]) -> None:
        if reply.cancelled():  # never by the step clock, which answers: a shutdown
            self._client.drop("a reply it waited for was cancelled")
        if self._client.dropped:
            self._gone()
            return
        self._conversation.answered(reply.result())
        self._scheduler.ready(self)

    def _gone(self) -> None:
        """Dropped: forget the lines, free the reader and ``finish``."""
        self._conversation.stop()
        self._room.set()
        self._idle.set()


class WebSocketEndpoint:
    """The ``/ws`` handler and the set of clients it serves."""

    def __init__(
        self,
        backend: Backend,
        stream: StatusStream,
        access: Access,
        arm: ArmSpec,
        login: Login | None = None,
        *,
        scheduler: Scheduler | None = None,
    ) -> None:
        # Who may connect; without a login, anyone (a server with no token).
        self._login = login or Login(
            Authenticator(TokenStore()), tls=False, same_origin=lambda request, origin: False
        )
        self._roster = self._login.auth.roster
        self._closing_tasks: set[asyncio.Task[None]] = set()
        self._backend = backend
        # Whose turn it is; serve shares one with the TCP port (docs/server.md, 4).
        self._scheduler = scheduler or Scheduler()
        self._arm = arm
        self._closing = False
        self._stream = stream
        self._access = access
        self._clients: Seats[_Client] = Seats(access.max_clients)
        self._rejected = Summary(log, "messages rejected")
        self._refusals = Refusals(log, "WebSocket handshakes refused")

    @property
    def client_count(self) -> int:
        return len(self._clients)

    async def handle(self, request: web.Request) -> web.StreamResponse:
        refusal = origin_refusal(
            request.headers.get("Origin"), local_address(request), self._access
        )
        if refusal is not None:
            self._refused(request, refusal)
            return web.Response(status=403, text=f"forbidden: {refusal}\n")
        name, session = await self._login.identify(request)
        if name is None:
            # Before any upgrade: a handshake with no session or token gets nothing.
            self._refused(request, "not authenticated")
            why = "the session has ended" if request.cookies.get(COOKIE) else "no session"
            return unauthorized(f"{why}: log in (/login) or send Authorization: Bearer")
        status = request.query.get("status", "1")
        deadman = request.query.get("deadman", "0")
        for key, value in (("status", status), ("deadman", deadman)):
            if value not in ("0", "1"):
                return web.Response(status=400, text=f"{key} must be 0 or 1, got {value!r}\n")
        if self._clients.full:
            self._refused(request, f"already {len(self._clients)} clients (max_clients)")
            return web.Response(status=503, text="too many clients; try later\n")
        ws = web.WebSocketResponse(
            # aiohttp refuses a message of max_msg_size bytes itself: one more, so
            # exactly 64 KiB is still read (and answered like an over-long line).
            max_msg_size=MAX_MESSAGE_BYTES + 1,
            compress=False,
            heartbeat=_HEARTBEAT_S,
            timeout=_CLOSE_TIMEOUT_S,
        )
        await ws.prepare(request)
        # Upgraded: the HTTP deadlines follow this connection no further.
        watched = request.transport.get_protocol() if request.transport is not None else None
        if isinstance(watched, Watched):
            watched.upgraded()
        client = _Client(ws, request, deadman=deadman == "1")
        if not self._clients.take(client):  # the last seat went while the upgrade awaited
            self._refused(request, f"already {len(self._clients)} clients (max_clients)")
            await ws.close(code=WSCloseCode.TRY_AGAIN_LATER, message=b"too many clients")
            return ws
        client.session = session.id if session is not None else None
        client.presence = self._roster.add(name, "web")
        writer = asyncio.create_task(client.write(), name=f"ws-writer {client.peer}")
        if status == "1":
            self._stream.subscribe(client)
        log.info(
            "%s: WebSocket connected as %r (status %s, dead man's switch %s)",
            client.peer,
            name,
            "on" if status == "1" else "off",
            "on" if client.deadman else "off",
        )
        try:
            await self._read(client)
        finally:
            if not self._closing:
                await self._release(client)
            self._stream.unsubscribe(client)
            self._clients.leave(client)
            self._roster.remove(client.presence)
            writer.cancel()
            await asyncio.gather(writer, return_exceptions=True)
            if not ws.closed and not client.dropped:
                await client.close()
            log.info("%s: WebSocket disconnected", client.peer)
        return ws

    def _refused(self, request: web.Request, why: str) -> None:
        """A handshake refused: logged, summed per host (a flood is a few lines)."""
        self._refusals.refused(request, "WebSocket refused: %s", why, peer=_peer_name(request))

    def flush_logs(self) -> None:
        """Say every count still open (the server is closing)."""
        self._rejected.flush_all()
        self._refusals.flush_all()

    async def close_all(self) -> None:
        """Close every socket (server shutdown: the motors are stopped already)."""
        self._closing = True
        await asyncio.gather(
            *(c.close(WSCloseCode.GOING_AWAY, b"server shutting down") for c in self._clients),
            return_exceptions=True,
        )

    async def close_session(self, session: str) -> None:
        """Close the sockets a session opened (it logged out), without waiting for them."""
        for client in self._clients:
            if client.session == session:
                closing = asyncio.create_task(
                    client.close(WSCloseCode.POLICY_VIOLATION, b"logged out")
                )
                self._closing_tasks.add(closing)
                closing.add_done_callback(self._closing_tasks.discard)

    async def _read(self, client: _Client) -> None:
        """Read the messages into the socket's conversation; the scheduler answers them."""
        talk = _Talk(
            client,
            Conversation(
                self._backend,
                client.peer,
                self._rejected,
                max_output_bytes=self._access.max_output_bytes,
                overlong="an over-long message",
            ),
            self._scheduler,
            self._stream,
        )
        async for message in client.ws:
            if message.type is WSMsgType.TEXT:
                data = message.data.encode("utf-8")
            elif message.type is WSMsgType.BINARY:
                data = message.data
            else:
                if message.type is WSMsgType.ERROR:
                    log.info("%s: WebSocket error: %s", client.peer, client.ws.exception())
                break
            if talk.feed(data):
                await talk.room()
            if client.dropped:
                return
        # Closed: the messages read before the close are still answered, in
        # order (before the dead man's switch looks at what they left turning).
        await talk.finish()

    async def _release(self, client: _Client) -> None:
        """The dead man's switch: stop what this socket left turning."""
        if not client.unlimited:
            return
        # A partial of a module-level function: it may cross to the step process.
        check = functools.partial(still_turning, dict(client.unlimited))
        try:
            turning = self._backend.call(check)
        except StepClockStopped:
            return  # the step process is gone: nothing turns any more
        except Exception:
            # A bug in the check: it must not leave a motor turning, nor
            # escape the handler's clean-up. Stop every motor this socket set
            # turning, as if each still ran its instruction.
            log.critical(
                "%s: dead man's switch check failed; stopping its motors",
                client.peer,
                exc_info=True,
            )
            turning = list(client.unlimited)
        for motor in turning:
            answer = self._backend.submit(f"M!D!{motor.value},N,U,0,1")
            self._backend.flush()
            reply = await answer if isinstance(answer, asyncio.Future) else answer
            log.warning(
                "%s: closed while motor %d turned with no end: stopped it (%s)",
                client.peer,
                motor.value,
                format_reply(reply),
            )


def _track(client: _Client, command: Command) -> None:
    """Keep ``client.unlimited`` up to date with an accepted line's command."""
    if not isinstance(command, ChainModifier):
        if command.kind is SpecialKind.REINIT:
            client.unlimited.clear()
        return
    if command.action is Action.APPEND:
        return  # queued, not running: nothing of it turns yet
    if command.action is Action.CANCEL:
        client.unlimited.clear()
    for instruction in command.instruction_set.instructions:
        endless = instruction.unit is Unit.UNLIMITED and instruction.rotation in (
            Rotation.LEFT,
            Rotation.RIGHT,
        )
        for motor in instruction.motors:
            if endless:
                client.unlimited[motor] = instruction
            else:
                client.unlimited.pop(motor, None)


def still_turning(
    unlimited: dict[Motor, Instruction], session: SessionView, now_ns: int
) -> list[Motor]:
    """Which of ``unlimited``'s motors still run that same endless instruction."""
    current = session.engine.current_set()
    if current is None:
        return []
    views = {view.motor: view for view in current.instructions}
    return [
        motor
        for motor, instruction in unlimited.items()
        if (view := views.get(motor)) is not None
        and not view.ended
        and view.instruction == instruction
    ]


def _text_frame(text: str) -> bytes:
    """A reply as a WebSocket text frame from the server (RFC 6455, 5.2: final,
    not masked, never compressed: ``compress=False``)."""
    data = text.encode()
    size = len(data)
    if size < 126:
        return bytes((0x81, size)) + data
    if size < 65536:
        return struct.pack("!BBH", 0x81, 126, size) + data
    return struct.pack("!BBQ", 0x81, 127, size) + data


def _peer_name(request: web.Request) -> str:
    transport = request.transport
    peer = transport.get_extra_info("peername") if transport is not None else None
    if isinstance(peer, tuple) and len(peer) >= 2:
        return f"ws {peer_name(peer)}"
    return f"ws {request.remote or '?'}"
