"""The line protocol over TCP, for any number of clients (docs/server.md).

How this works. Each connection has its own ``LineReader`` (the framing of
docs/protocol.md, section 1) and its own ``Conversation`` (conversation.py:
lines applied in order, one reply each, so pipelining needs nothing more;
the turn budget, replies that wait, the reply cap and reject logging). This
module keeps the framing and the I/O:
- its lines are answered in the turns the server's one ``Scheduler`` gives
  it (scheduler.py: a connection with a line new to it first, busy ones
  round robin), and a round's replies leave in one write, at the end of the
  round (one send a round at most, not one a line; a busy connection's once
  16 are ready, ``conversation.HELD_REPLIES``);
- while a connection has a turn's worth of lines waiting, or waits for a
  reply, it stops reading, so a flood cannot grow memory;
- a client's unread replies are capped (``max_output_bytes``: the
  transport's write buffer and the round's replies not written yet); past
  that it is dropped with a logged reason, so a client that never reads
  cannot stall the engine or anyone else;
- ``max_clients`` bounds the opened connections (authenticated, trusted,
  or any on a server without tokens): past it a connection gets one ``ERR``
  line and is closed. Connections not authenticated yet are let in (and
  bounded) by ``admission.py`` and never take an opened client's slot.
"""

from __future__ import annotations

import asyncio
import logging
from ssl import SSLContext
from typing import TypeAlias

from halfstep.config import ServerSettings
from halfstep.logs import Summary, host_of
from halfstep.protocol.lines import LineReader, Overlong
from halfstep.protocol.replies import Reply
from halfstep.server import conversation
from halfstep.server.admission import (
    Admission,
    Limits,
    Listener,
    Ticket,
    bind_sockets,
    peer_name,
)
from halfstep.server.auth import Authenticator, is_loopback_peer
from halfstep.server.conversation import Conversation, Drop, Pause, Seats, Wait
from halfstep.server.gate import AuthGate
from halfstep.server.scheduler import Scheduler

log = logging.getLogger(__name__)
log_auth = logging.getLogger("halfstep.server.auth")

# The time a turn may take (conversation.TURN_NS), read as each connection
# opens: a test lengthens it to pin how a turn's lines are grouped.
_TURN_NS = conversation.TURN_NS

# A connection with this many lines waiting stops reading until they are
# answered, so a flood costs at most one read (asyncio's 256 KiB) more.
_READ_AHEAD_LINES = conversation.LINES_PER_TURN

# How long a refused client has to read its ERR line. It is half-closed and
# what it sends is read and dropped meanwhile: closing with its first line
# still unread would reset the connection, and it would never see the ERR.
_REFUSED_GRACE_S = 1.0


# Whatever applies a line and answers it: the step clock (conversation.Backend).
Backend: TypeAlias = conversation.Backend[asyncio.Future[Reply]]


# What the TCP port lets in before AUTH (docs/server.md, section 6).
TCP_LIMITS = Limits(pending_per_host=16, pending_total=512)

# The answer to a plain client on a TLS port (docs/server.md, section 6.3).
TLS_HINT = b"ERR this port speaks TLS: use --tls (halfstep send --tls ...)\n"


def _tls_hint(sent: bytes, local: tuple[str, int]) -> bytes:
    return TLS_HINT


class _Connection(asyncio.Protocol):
    def __init__(self, server: TcpServer, ticket: Ticket) -> None:
        self._server = server
        self._ticket = ticket
        self._reader = LineReader()
        self._conversation: Conversation[asyncio.Future[Reply]] | None = None
        self._transport: asyncio.Transport | None = None
        self._closed = False
        self._eof = False
        self._gate: AuthGate | None = None  # before AUTH (docs/protocol.md, 1.3)
        self._replies: list[str] = []  # this round's, written at its end
        self._unwritten = 0  # their bytes, newlines included
        self.peer = "?"

    # asyncio.Protocol

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self._transport = transport
        self._ticket.closer = transport.abort
        self.peer = peer_name(transport.get_extra_info("peername"))
        self._conversation = Conversation(
            self._server.backend,
            self.peer,
            self._server.rejected,
            max_output_bytes=self._server.settings.max_output_bytes,
            turn_ns=_TURN_NS,
        )
        auth = self._server.auth
        host = _peer_host(transport)
        opened = auth is None or auth.trusted_name(host) is not None
        if opened and not self._open():
            return
        self._server._pending_add(self, opened)
        log.debug("%s: connected", self.peer)
        if auth is not None:
            limit = self._server.settings.max_output_bytes
            self._gate = AuthGate(
                auth,
                transport,
                self.peer,
                host,
                max_output_bytes=limit,
                deliver=self._pass,
                refused=self._server.rejected,
                failed=self._server.auth_failures,
                late=self._server.late,
                admit=self._admit_authenticated,
            )

    def _open(self) -> bool:
        """Take a ``max_clients`` slot; ``False`` (refused, closing) if there is none."""
        transport = self._transport
        assert transport is not None
        self._ticket.open()
        if self._server._admit(self):
            return True
        limit = self._server.settings.max_clients
        self._server.refusals.event(
            host_of(self.peer),
            logging.WARNING,
            "%s: refused: already %d clients (max_clients)",
            self.peer,
            limit,
        )
        self._closed = True
        try:
            transport.write(f"ERR too many clients (the limit is {limit}); try later\n".encode())
            if transport.can_write_eof():
                transport.write_eof()
        except OSError:  # it is gone already (a client that connects and closes)
            transport.abort()
            return False
        asyncio.get_running_loop().call_later(_REFUSED_GRACE_S, transport.close)
        return False

    def _admit_authenticated(self) -> bool:
        """The gate's question once a token is right: is there a slot for it?"""
        self._server._pending_discard(self)
        return self._open()

    def data_received(self, data: bytes) -> None:
        if self._closed:
            return
        lines = self._reader.feed(data)
        if self._gate is not None and not self._gate.open:
            # Not authenticated yet: the gate answers, nothing reaches the engine.
            lines = self._gate.feed(lines)
            if not lines:
                return
        self._feed(lines)

    def _pass(self, lines: list[bytes | Overlong]) -> None:
        """Lines the gate lets through after it waited (or none: maybe it is over)."""
        if self._closed:
            return
        if lines:
            self._feed(lines)
        elif self._eof and self._idle() and self._transport is not None:
            self._transport.close()

    def eof_received(self) -> bool | None:
        # A client that half-closes still gets the replies to what it sent;
        # the connection closes once they are written.
        self._eof = True
        idle = self._gate is None or self._gate.idle
        if idle and self._idle() and self._transport is not None:
            self._transport.close()
        # Over TLS there is no half-close: asyncio closes the connection anyway
        # (and warns if asked to keep it open).
        return self._server.ssl is None

    def connection_lost(self, exc: Exception | None) -> None:
        self._closed = True
        self._replies.clear()
        if self._conversation is not None:
            self._conversation.clear()
        if self._gate is not None:
            self._gate.close()
        self._ticket.release()
        self._server._forget(self)
        log.debug("%s: disconnected%s", self.peer, f" ({exc})" if exc else "")

    # ours

    def _idle(self) -> bool:
        return self._conversation is None or self._conversation.idle

    def _feed(self, lines: list[bytes | Overlong]) -> None:
        conversation, transport = self._conversation, self._transport
        assert conversation is not None and transport is not None
        conversation.feed_all(lines)
        if conversation.queued >= _READ_AHEAD_LINES and transport.is_reading():
            transport.pause_reading()  # a flood waits in the kernel, not here
        if not conversation.waiting:
            self._server.scheduler.ready(self)

    # scheduler.Client: the scheduler runs the turns, new clients first

    def turn(self, new: bool) -> bool:
        """One turn of lines (``new``: one), their replies kept for ``end_round``;
        ``True``: lines are left."""
        transport, conversation = self._transport, self._conversation
        if transport is None or conversation is None or self._closed or conversation.waiting:
            return False
        # One write a round: the replies not written yet count as unread.
        unread = transport.get_write_buffer_size() + self._unwritten
        step, after = conversation.answer_turn(new, self._replies, unread, framing=1)
        self._unwritten += after - unread
        if isinstance(step, Drop):
            log.warning("%s: dropped: %s", self.peer, step.why)
            self.abort()
        elif isinstance(step, Wait):
            transport.pause_reading()
            step.pending.add_done_callback(self._answered)
        return step is Pause.YIELD

    def end_round(self) -> None:
        """Write the replies ready (a busy client's once there are a few);
        then read on, or close after a half-close."""
        transport, replies, conversation = self._transport, self._replies, self._conversation
        if transport is None or conversation is None or self._closed:
            replies.clear()
            return
        if replies and not conversation.holds(len(replies)):
            if not transport.is_closing():
                replies.append("")  # every reply ends with its newline
                transport.write("\n".join(replies).encode("ascii"))
            replies.clear()
            self._unwritten = 0
        if self._idle():
            if self._eof:
                transport.close()
            elif not transport.is_reading():
                transport.resume_reading()

    def abort(self) -> None:
        self._closed = True  # no reply is written now; end_round, connection_lost drop them
        if self._conversation is not None:
            self._conversation.stop()
        if self._transport is not None:
            self._transport.abort()

    def _answered(self, reply: asyncio.Future[Reply]) -> None:
        conversation = self._conversation
        if conversation is None or self._transport is None or self._closed:
            return
        error = _error(reply)
        if error is not None:
            # Never by the step clock, which answers every line: a bug. The
            # lines after it would wait for ever; the client is dropped.
            log.critical("%s: dropped: a reply it waited for failed", self.peer, exc_info=error)
            self.abort()
            return
        conversation.answered(reply.result())
        self._server.scheduler.ready(self)

    def close(self) -> None:
        self._closed = True
        if self._transport is not None:
            self._transport.close()


def _error(reply: asyncio.Future[Reply]) -> BaseException | None:
    return asyncio.CancelledError() if reply.cancelled() else reply.exception()


def _peer_host(transport: asyncio.BaseTransport) -> str | None:
    peer = transport.get_extra_info("peername")
    return str(peer[0]) if isinstance(peer, tuple) and peer else None


class TcpServer:
    """Serves the line protocol on one TCP address."""

    def __init__(
        self,
        backend: Backend,
        settings: ServerSettings,
        auth: Authenticator | None = None,
        ssl: SSLContext | None = None,
        scheduler: Scheduler | None = None,
    ) -> None:
        self.backend = backend
        # Whose turn it is; serve shares one with /ws (docs/server.md, section 4).
        self.scheduler = scheduler or Scheduler()
        self.settings = settings
        self.auth = auth  # None: no AUTH line at all, everyone in (as before tokens)
        self.ssl = ssl
        self._clients: Seats[_Connection] = Seats(settings.max_clients)  # opened ones
        self._pending: set[_Connection] = set()  # not authenticated yet
        self._refused: set[_Connection] = set()  # until their grace period is over
        self.rejected = Summary(log, "lines rejected")
        self.refusals = Summary(log, "connections refused")
        self.auth_failures = Summary(log_auth, "failed authentications")
        self.late = Summary(log_auth, "connections closed before AUTH")
        self._listener: Listener | None = None

    @property
    def client_count(self) -> int:
        """Connections open now, authenticated or not (refused ones aside)."""
        return len(self._clients) + len(self._pending)

    @property
    def admission(self) -> Admission:
        assert self._listener is not None
        return self._listener.admission

    @property
    def address(self) -> tuple[str, int]:
        """The address actually bound (port 0 picks a free one)."""
        assert self._listener is not None
        host, port = self._listener.sockets[0].getsockname()[:2]
        return str(host), int(port)

    def _trusted(self, address: str) -> bool:
        """Peers that never count against the pools of unauthenticated connections."""
        trust = self.auth is None or self.auth.trust_loopback
        return trust and is_loopback_peer(address)

    async def start(self) -> None:
        sockets = bind_sockets(
            self.settings.host, self.settings.port, max(100, min(self.settings.max_clients, 4096))
        )
        self._listener = Listener(
            sockets,
            Admission(TCP_LIMITS, self._trusted, "TCP"),
            lambda ticket: _Connection(self, ticket),
            ssl_context=self.ssl,
            hint=_tls_hint,
        )

    async def close(self) -> None:
        listener, self._listener = self._listener, None
        if listener is not None:
            listener.close()
        for client in [*self._clients, *self._pending, *self._refused]:
            client.close()
        self.rejected.flush_all()
        self.refusals.flush_all()
        self.auth_failures.flush_all()
        self.late.flush_all()
        # Let the closed connections say goodbye (connection_lost) before the loop goes.
        await asyncio.sleep(0)

    def _admit(self, client: _Connection) -> bool:
        if not self._clients.take(client):
            self._refused.add(client)
            return False
        return True

    def _pending_add(self, client: _Connection, opened: bool) -> None:
        if not opened:
            self._pending.add(client)

    def _pending_discard(self, client: _Connection) -> None:
        self._pending.discard(client)

    def _forget(self, client: _Connection) -> None:
        self._clients.leave(client)
        self._pending.discard(client)
        self._refused.discard(client)
