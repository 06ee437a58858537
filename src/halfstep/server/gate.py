"""The pre-auth state of a TCP connection (docs/protocol.md, "Authentication").

How this works. A connection of a server with tokens starts closed unless its
peer is trusted (loopback, by default). Until it is open, its lines come here
and never reach the engine: an ``AUTH <token>`` line is checked (through the
per-address ``FailureLimiter``, so a guess may wait, or be refused outright),
any other line gets ``ERR`` and does nothing. Once a token is right, the
connection answers ``OK`` and every later line goes to the engine as usual.
A trusted connection may still send ``AUTH`` as its first line (a client
configured with a token always does); it is checked the same way, and a wrong
token leaves the connection as trusted as it was.

While an attempt waits, reading stops and later lines wait behind it, so the
replies keep their order and memory stays bounded. A connection that is not
open within ``AUTH_TIMEOUT_S`` is closed. Failed attempts and those closes
are summed per host (``logs.Summary``): a flood of them is a few lines. A
right token opens the connection only if the server has a client slot for
it (``admit``); otherwise the connection gets ``ERR too many clients``.
"""

from __future__ import annotations

import asyncio
import collections
import logging
from collections.abc import Callable

from halfstep.logs import Summary, host_of
from halfstep.protocol.lines import Overlong
from halfstep.server.auth import (
    Authenticator,
    AuthLine,
    Presence,
    parse_auth_line,
)

log = logging.getLogger("halfstep.server.auth")

AUTH_TIMEOUT_S = 10.0
# How long a connection closed for not authenticating has to read its ERR.
_CLOSE_GRACE_S = 2.0
# Lines the gate answers before letting the other connections run (as tcp.py).
_LINES_PER_TURN = 64

OK_LINE = b"OK\n"
# Says nothing about which part was wrong: the word, the form or the token.
FAILED = b"ERR authentication failed\n"
LOCKED = b"ERR too many failed attempts from this address; try again later\n"
NOT_YET = b"ERR not authenticated: the first line must be AUTH <token> (docs/protocol.md)\n"

Line = bytes | Overlong


class AuthGate:
    """Lines of one connection until it is open; see the module."""

    def __init__(
        self,
        auth: Authenticator,
        transport: asyncio.Transport,
        peer: str,
        host: str | None,
        *,
        max_output_bytes: int,
        deliver: Callable[[list[Line]], None],
        refused: Summary,
        failed: Summary,
        late: Summary,
        admit: Callable[[], bool] = lambda: True,
    ) -> None:
        self._auth = auth
        self._failed = failed  # failed attempts, summed per host
        self._late = late  # connections closed for not authenticating in time
        self._admit = admit
        self._refused = refused  # lines refused before AUTH: summed with the rejected ones
        self._transport = transport
        self._peer = peer
        self._host = host or peer
        self._limit = max_output_bytes
        self._deliver = deliver
        self._pending: collections.deque[Line] = collections.deque()
        self._timer: asyncio.TimerHandle | asyncio.Handle | None = None
        self._closed = False
        loop = asyncio.get_running_loop()
        self._loop = loop
        trusted = auth.trusted_name(host)
        self.name: str | None = trusted
        self._presence: Presence | None = None
        if trusted is not None:
            self._presence = auth.roster.add(trusted, "tcp")
            self._deadline: asyncio.TimerHandle | None = None
        else:
            self._deadline = loop.call_later(AUTH_TIMEOUT_S, self._too_late)
        # A trusted connection still looks at its first line, for AUTH.
        self._first = True

    @property
    def open(self) -> bool:
        """Whether lines now go straight to the engine."""
        return self.name is not None and not self._first and not self._pending

    @property
    def idle(self) -> bool:
        return not self._pending and self._timer is None

    def feed(self, lines: list[Line]) -> list[Line]:
        """Take ``lines``; return those that go on to the engine now."""
        self._pending.extend(lines)
        return self._run()

    def close(self) -> None:
        self._closed = True
        self._pending.clear()
        if isinstance(self._timer, asyncio.TimerHandle):  # an attempt waits
            self._auth.limiter.release(self._host)
        for timer in (self._timer, self._deadline):
            if timer is not None:
                timer.cancel()
        self._timer = self._deadline = None
        self._auth.roster.remove(self._presence)
        self._presence = None

    # inside

    def _run(self) -> list[Line]:
        handled = 0
        while self._pending and self._timer is None and not self._closed:
            if handled == _LINES_PER_TURN:
                # A flood of lines waits its turn: the other connections run first.
                self._transport.pause_reading()
                self._timer = self._loop.call_soon(self._next_turn)
                return []
            handled += 1
            if self.name is not None and not self._first:
                passed = list(self._pending)
                self._pending.clear()
                return passed
            line = self._pending[0]
            parsed = self._auth_line(line)
            if parsed is None:
                self._first = False
                if self.name is None:
                    self._pending.popleft()
                    self._write(NOT_YET)
                    # Keyed as the server keys its rejected lines (``[::1]``,
                    # not the bare ``::1`` the limiter uses): one sum a host.
                    self._refused.event(
                        host_of(self._peer),
                        logging.INFO,
                        "%s: line refused: not authenticated",
                        self._peer,
                    )
                continue  # a trusted connection's line goes on to the engine
            now = self._loop.time()
            decision = self._auth.limiter.begin(self._host, now)
            if decision.refused:
                self._pending.popleft()
                self._first = False
                log.debug("%s: authentication refused: address locked out", self._peer)
                self._write(LOCKED)
                continue
            if decision.at > now:
                self._transport.pause_reading()
                self._timer = self._loop.call_at(decision.at, self._resume)
                return []
            self._pending.popleft()
            self._check(parsed.token)
        return []

    def _auth_line(self, line: Line) -> AuthLine | None:
        if isinstance(line, bytes):
            return parse_auth_line(line)
        # Over-long: an AUTH line (its first word AUTH, as its first bytes
        # say) too long to hold any token; "authentication failed" like any.
        return None if parse_auth_line(line.head) is None else AuthLine(None)

    def _next_turn(self) -> None:
        self._timer = None
        if self._closed:
            return
        passed = self._run()
        if not self._closed and self._timer is None:
            self._transport.resume_reading()
        self._deliver(passed)

    def _resume(self) -> None:
        self._timer = None
        if self._closed:
            return
        line = self._pending.popleft()
        parsed = self._auth_line(line)
        assert parsed is not None
        if self._auth.limiter.locked(self._host, self._loop.time()):
            self._auth.limiter.release(self._host)
            self._first = False
            self._write(LOCKED)
        else:
            self._check(parsed.token)
        passed = self._run()
        if not self._closed and self._timer is None:
            self._transport.resume_reading()
        self._deliver(passed)

    def _check(self, token: bytes | None) -> None:
        self._first = False
        name = self._auth.tokens.verify(token) if token is not None else None
        now = self._loop.time()
        if not self._auth.required and token is not None:
            name = self.name
        locked = self._auth.limiter.finish(self._host, now, ok=name is not None)
        if name is None:
            self._failed.event(
                host_of(self._peer), logging.WARNING, "%s: authentication failed", self._peer
            )
            if locked:
                policy = self._auth.limiter.policy
                log.warning(
                    "%s: %d failed attempts: address %s refused for %g s",
                    self._peer,
                    policy.max_failures,
                    self._host,
                    policy.lockout,
                )
            self._write(FAILED)
            return
        if self.name is None and not self._admit():
            self.close()  # no client slot: the connection said so and is closing
            return
        if self.name != name:
            log.info("%s: authenticated as %r", self._peer, name)
        self.name = name
        self._auth.roster.remove(self._presence)
        self._presence = self._auth.roster.add(name, "tcp")
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None
        self._write(OK_LINE)

    def _write(self, data: bytes) -> None:
        if self._closed:
            return
        self._transport.write(data)
        if self._transport.get_write_buffer_size() > self._limit:
            log.warning(
                "%s: dropped: more than %d bytes of replies left unread", self._peer, self._limit
            )
            self.close()
            self._transport.abort()

    def _too_late(self) -> None:
        self._deadline = None
        if self._closed or self.name is not None:
            return
        self._late.event(
            host_of(self._peer),
            logging.INFO,
            "%s: closed: not authenticated within %g s",
            self._peer,
            AUTH_TIMEOUT_S,
        )
        self._write(b"ERR not authenticated in time; closing\n")
        if self._closed:
            return  # the write found it not reading: dropped already
        self.close()
        self._transport.close()
        # A peer that does not read would keep a closing transport (and its
        # client slot) for ever: give it a moment to read the ERR, then go.
        self._loop.call_later(_CLOSE_GRACE_S, self._transport.abort)
