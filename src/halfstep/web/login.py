"""Who may use the panel and ``/ws``: login, session cookie, bearer tokens (docs/web.md).

How this works. ``identify`` gives a request the name it goes by, or none:
- a trusted peer's (loopback, by default; or anyone, on a server with no
  token): ``local`` or ``anyone``;
- a session's: the cookie ``halfstep_session`` holds a random session id
  (HttpOnly, SameSite=Strict, Secure under TLS), made by ``POST /login``;
- a program's: ``Authorization: Bearer <token>``, checked on each request.
Token checks go through the server's per-address ``FailureLimiter``, as on
TCP. The panel (``/``) sends a request with no name to ``/login``; ``/ws``
and ``/session`` answer it 401. ``POST /logout`` ends the session and closes
its WebSockets. ``GET /session`` tells the panel who it is and who is
connected (names of tokens, never tokens).
"""

from __future__ import annotations

import asyncio
import html
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import KW_ONLY, dataclass, field
from pathlib import Path

from aiohttp import web

from halfstep.logs import Summary
from halfstep.server.auth import Authenticator, Session
from halfstep.web.hosts import Refusals

log = logging.getLogger("halfstep.web.auth")

COOKIE = "halfstep_session"
Identity = tuple[str | None, Session | None]
Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]

# Routes that look at who asks themselves (or need no one): every other one
# (``/poses``, and whatever comes later) is refused without a login.
_DECIDES_ITSELF = frozenset({"/", "/ws", "/login", "/logout", "/session"})

STATIC = Path(__file__).with_name("static")

_MESSAGES = {
    "failed": "That token was not accepted.",
    "locked": "Too many failed attempts from this address: try again later.",
    "out": "You are logged out.",
    "expired": "Your session has ended: log in again.",
    "origin": "The login came from another site's page and was refused.",
}


@dataclass(eq=False)
class Login:
    """The login routes and the middleware that names each request."""

    auth: Authenticator
    _: KW_ONLY
    tls: bool  # the cookie is sent over TLS only
    same_origin: Callable[[web.Request, str], bool]
    clock: Callable[[], float] = time.monotonic
    refusals: Refusals = field(default_factory=lambda: Refusals(log))
    # Closes the WebSockets of a session that logged out (set by the app).
    close_session: Callable[[str], Awaitable[None]] | None = field(default=None, init=False)
    # Wrong tokens, summed per address as on the TCP port (docs/server.md, 6.4).
    _failed: Summary = field(
        default_factory=lambda: Summary(log, "failed authentications"), init=False
    )

    def flush_logs(self) -> None:
        """Say every count still open (the server is closing)."""
        self._failed.flush_all()
        self.refusals.flush_all()

    def install(self, app: web.Application) -> None:
        app.middlewares.append(self._guard)
        app.router.add_get("/login", self.login_page)
        app.router.add_post("/login", self.login)
        app.router.add_post("/logout", self.logout)
        app.router.add_get("/session", self.session)

    @web.middleware
    async def _guard(self, request: web.Request, handler: Handler) -> web.StreamResponse:
        """Deny by default: a route not known here to decide for itself needs a name."""
        path = request.path
        if path not in _DECIDES_ITSELF and not path.startswith("/static/"):
            name, _ = await self.identify(request)
            if name is None:
                return unauthorized("log in first: POST /login, or send Authorization: Bearer")
        return await handler(request)

    async def identify(self, request: web.Request) -> Identity:
        """The name ``request`` goes by and its session; ``(None, None)``: it may not in."""
        cookie = request.cookies.get(COOKIE)
        if cookie:
            session = self.auth.sessions.get(cookie, self.clock())
            if session is not None:
                return session.name, session
        header = request.headers.get("Authorization", "")
        scheme, _, token = header.partition(" ")
        if scheme.lower() == "bearer" and token:
            return await self.check(request, token.strip().encode("utf-8", "replace")), None
        return self.auth.trusted_name(request.remote), None

    async def check(self, request: web.Request, token: bytes) -> str | None:
        """The token's name, through the failure limiter; ``None`` if refused or wrong."""
        peer = request.remote or "?"
        limiter = self.auth.limiter
        decision = limiter.begin(peer, self.clock())
        if decision.refused:
            log.debug("web %s: authentication refused: address locked out", peer)
            return None
        wait = decision.at - self.clock()
        if wait > 0:
            try:
                await asyncio.sleep(wait)
            except BaseException:
                limiter.release(peer)
                raise
        if limiter.locked(peer, self.clock()):
            limiter.release(peer)
            return None
        name = self.auth.tokens.verify(token)
        if limiter.finish(peer, self.clock(), ok=name is not None):
            policy = limiter.policy
            log.warning(
                "web %s: %d failed attempts: address refused for %g s",
                peer,
                policy.max_failures,
                policy.lockout,
            )
        if name is None:
            self._failed.event(peer, logging.WARNING, "web %s: authentication failed", peer)
        return name

    def _foreign(self, request: web.Request) -> str | None:
        """Why a POST comes from another site's page, or ``None`` if it does not.

        Browsers say where a request comes from with ``Sec-Fetch-Site``; with
        the panel's ``no-referrer`` policy, a form's ``Origin`` may be ``null``,
        so that header decides only where the first is missing. Either may be
        missing (a program sends neither): nothing here assumes one is there.
        """
        site = request.headers.get("Sec-Fetch-Site")
        if site is not None:
            if site in ("same-origin", "none"):
                return None
            return f"Sec-Fetch-Site is {site[:40]!r}"
        origin = request.headers.get("Origin")
        if origin is None or self.same_origin(request, origin):
            return None
        return f"from origin {origin[:100]!r}"

    # -- routes ---------------------------------------------------------------

    async def login_page(self, request: web.Request) -> web.StreamResponse:
        name, _ = await self.identify(request)
        if name is not None and request.query.get("m") is None:
            raise web.HTTPSeeOther("/")
        message = _MESSAGES.get(request.query.get("m", ""), "")
        page = (STATIC / "login.html").read_text(encoding="utf-8")
        shown = f'<p class="message" role="alert">{html.escape(message)}</p>' if message else ""
        return web.Response(text=page.replace("<!--message-->", shown), content_type="text/html")

    async def login(self, request: web.Request) -> web.StreamResponse:
        foreign = self._foreign(request)
        if foreign is not None:
            self.refusals.refused(request, "login refused: %s", foreign, peer=_web(request))
            raise web.HTTPSeeOther("/login?m=origin")
        form = await request.post()
        token = form.get("token")
        if not isinstance(token, str) or not token.strip():
            raise web.HTTPSeeOther("/login?m=failed")
        peer = request.remote or "?"
        if self.auth.limiter.locked(peer, self.clock()):
            raise web.HTTPSeeOther("/login?m=locked")
        name = await self.check(request, token.strip().encode("utf-8", "replace"))
        if name is None:
            locked = self.auth.limiter.locked(peer, self.clock())
            raise web.HTTPSeeOther("/login?m=locked" if locked else "/login?m=failed")
        session = self.auth.sessions.create(name, self.clock())
        log.info("web %s: logged in as %r", peer, name)
        response = web.HTTPSeeOther("/")
        response.set_cookie(
            COOKIE,
            session.id,
            max_age=int(self.auth.sessions.lifetime),
            path="/",
            secure=self.tls,
            httponly=True,
            samesite="Strict",
        )
        raise response

    async def logout(self, request: web.Request) -> web.StreamResponse:
        foreign = self._foreign(request)
        if foreign is not None:
            self.refusals.refused(request, "logout refused: %s", foreign, peer=_web(request))
            raise web.HTTPForbidden(
                text=f"forbidden: logout from another site's page ({foreign})\n"
            )
        response = web.HTTPSeeOther("/login?m=out")
        cookie = request.cookies.get(COOKIE)
        if cookie:
            session = self.auth.sessions.delete(cookie)
            if session is not None:
                log.info("web %s: %r logged out", request.remote, session.name)
                if self.close_session is not None:
                    await self.close_session(cookie)
        response.del_cookie(COOKIE, path="/", secure=self.tls, httponly=True, samesite="Strict")
        raise response

    async def session(self, request: web.Request) -> web.StreamResponse:
        name, session = await self.identify(request)
        if name is None:
            return unauthorized("log in first: POST /login, or send Authorization: Bearer")
        return web.json_response(
            {
                "name": name,
                "login": session is not None,
                "tokens": self.auth.required,
                "connected": self.auth.roster.summary(),
            }
        )


def _web(request: web.Request) -> str:
    return f"web {request.remote or '?'}"


def unauthorized(why: str) -> web.Response:
    return web.Response(
        status=401,
        text=f"unauthorized: {why}\n",
        headers={"WWW-Authenticate": 'Bearer realm="halfstep"'},
    )
