"""The aiohttp application: the panel's files, ``/ws``, and its server.

Routes: ``/`` is the panel (``static/index.html``), ``/static/...`` its
script, style and icon, ``/ws`` the WebSocket (``ws.py``); ``/login``,
``/logout`` and ``/session`` (``login.py``), which also names every request
and sends one with no name from ``/`` to ``/login``. Before any of them,
``hosts.py`` refuses a request whose ``Host`` is not this server. Everything is
served from the package itself, so the panel works with no network at all.
Every HTTP answer carries a Content-Security-Policy that lets the page load
and connect to this server only.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from pathlib import Path

from aiohttp import web

from halfstep.config import HttpSettings, ServerSettings
from halfstep.poses import PoseFile
from halfstep.protocol.arm import ArmSpec
from halfstep.server import httpwatch
from halfstep.server.admission import Admission, Limits, Listener, bind_sockets
from halfstep.server.auth import Authenticator, TokenStore, is_loopback_peer
from halfstep.server.httpwatch import Watched
from halfstep.server.scheduler import Scheduler
from halfstep.server.security import HostNames, Security, host_names, url
from halfstep.web import quiet
from halfstep.web.hosts import Access, HostGuard, Refusals, local_address
from halfstep.web.login import Login
from halfstep.web.poses import PoseRoutes
from halfstep.web.quiet import expected_errors, quiet_aiohttp
from halfstep.web.stream import Backend, StatusStream
from halfstep.web.ws import WebSocketEndpoint

STATIC = Path(__file__).with_name("static")

# Seconds aiohttp waits, on shutdown, for handlers that are still running:
# the sockets are closed first, so this only bounds a stuck client.
_SHUTDOWN_TIMEOUT_S = 2.0
# Seconds an idle keep-alive connection is kept (aiohttp's AppRunner keeps
# one 3630 s by default): a stranger's connection is "opened" by one whole
# request header and never evicted, so it must not outlive its use for long.
KEEPALIVE_TIMEOUT_S = 15.0

# What the HTTP port lets in before a request is whole (docs/server.md, section 6):
# a host that is not trusted has at most 16 connections with no whole request
# yet, and 64 in all.
HTTP_LIMITS = Limits(pending_per_host=16, pending_total=512, open_per_host=64)
_BACKLOG = 128


def https_hint(sent: bytes, local: tuple[str, int]) -> bytes:
    """The answer to plain HTTP on the TLS panel: where it is, with ``https://``."""
    match = _HOST.search(sent)
    if match is not None:
        where = match.group(1).decode("ascii")
    else:
        host, port = local
        where = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    body = f"This port speaks HTTPS only: use https://{where}/\n".encode("ascii")
    return (
        b"HTTP/1.1 400 Bad Request\r\nContent-Type: text/plain; charset=utf-8\r\n"
        b"Connection: close\r\nContent-Length: %d\r\n\r\n%s" % (len(body), body)
    )


_HOST = re.compile(
    rb"\r\nhost:[ \t]*"
    rb"([A-Za-z0-9.\-]{1,253}(?::\d{1,5})?|\[[0-9A-Fa-f:.]{2,45}\](?::\d{1,5})?)"
    rb"[ \t]*\r\n",
    re.IGNORECASE,
)

_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; "
        "connect-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    # The files change with the installed version; a reload must see it.
    "Cache-Control": "no-cache",
}

ENDPOINT: web.AppKey[WebSocketEndpoint] = web.AppKey("endpoint", WebSocketEndpoint)
STREAM: web.AppKey[StatusStream] = web.AppKey("stream", StatusStream)
LOGIN: web.AppKey[Login] = web.AppKey("login", Login)
REFUSALS: web.AppKey[Refusals] = web.AppKey("refusals", Refusals)
# Who may connect and over what: the WebServer listens with its TLS and trust.
SECURITY: web.AppKey[Security] = web.AppKey("security", Security)
# Where the WebServer listens: [server] host (the Host check's names come from
# it too) and [http] port, so the two can never disagree.
LISTEN: web.AppKey[tuple[str, int]] = web.AppKey("listen")
# The MQTT bridge's fleet view as JSON (docs/mqtt.md, section 6), when it is on.
FLEET: web.AppKey[Callable[[], str]] = web.AppKey("fleet")
_NO_FLEET = '{"enabled":false,"instance":null,"connected":false,"arms":[]}'


def make_app(
    backend: Backend,
    arm: ArmSpec,
    http: HttpSettings,
    server: ServerSettings,
    poses: PoseFile | None = None,
    *,
    security: Security | None = None,
    clock: Callable[[], float] = time.monotonic,
    fleet: Callable[[], str] | None = None,
    scheduler: Scheduler | None = None,
) -> web.Application:
    """The application for ``backend``; ``server`` gives the host and bounds.

    With ``poses``, ``/poses`` serves the panel's named poses (``poses.py``).
    ``security`` holds the tokens and TLS; without it no token is asked.
    ``scheduler`` gives ``/ws`` its turns (serve: the TCP port's; else its own).
    """
    security = security or Security(Authenticator(TokenStore()), None)
    names = host_names(server.host, extra=http.hosts, cert_names=security.cert_names)
    hosts = HostNames(names, security.scheme)
    access = Access(
        origins=frozenset(http.origins),
        hosts=hosts,
        max_clients=server.max_clients,
        max_output_bytes=server.max_output_bytes,
    )
    refusals = Refusals()
    login = Login(
        security.auth,
        tls=security.ssl is not None,
        clock=clock,
        same_origin=lambda request, origin: hosts.same_origin(origin, local_address(request)),
        refusals=refusals,
    )
    stream = StatusStream(backend, arm)
    endpoint = WebSocketEndpoint(backend, stream, access, arm, login, scheduler=scheduler)
    login.close_session = endpoint.close_session
    quiet_aiohttp()
    # The Host check comes before everything but the 404 of a bad path: a
    # request for another name reaches no route (docs/server.md, 6.1).
    guard = HostGuard(hosts, refusals)
    app = web.Application(middlewares=[expected_errors, guard.middleware])
    app[STREAM] = stream
    app[ENDPOINT] = endpoint
    app[LOGIN] = login
    app[REFUSALS] = refusals
    app[SECURITY] = security
    app[LISTEN] = (server.host, http.port)
    login.install(app)
    app.router.add_get("/", _index)
    app.router.add_get("/ws", endpoint.handle)
    app.router.add_static("/static/", STATIC)
    if poses is not None:
        PoseRoutes(poses, arm, access, refusals).add_to(app)
    # /fleet.json answers either way, so the panel learns whether to link to /fleet.
    app.router.add_get("/fleet.json", _fleet_json)
    if fleet is not None:
        app[FLEET] = fleet
        app.router.add_get("/fleet", _fleet_page)
    app.on_response_prepare.append(_add_headers)
    app.on_shutdown.append(_close_sockets)
    return app


async def _index(request: web.Request) -> web.StreamResponse:
    name, _ = await request.app[LOGIN].identify(request)
    if name is None:
        raise web.HTTPSeeOther("/login")
    return web.FileResponse(STATIC / "index.html")


async def _fleet_page(request: web.Request) -> web.StreamResponse:
    name, _ = await request.app[LOGIN].identify(request)
    if name is None:
        raise web.HTTPSeeOther("/login")
    return web.FileResponse(STATIC / "fleet.html")


async def _fleet_json(request: web.Request) -> web.StreamResponse:
    name, _ = await request.app[LOGIN].identify(request)
    if name is None:
        raise web.HTTPUnauthorized(text="log in first\n")
    fleet = request.app.get(FLEET)
    text = _NO_FLEET if fleet is None else fleet()
    return web.Response(text=text, content_type="application/json")


async def _add_headers(request: web.Request, response: web.StreamResponse) -> None:
    if response.status != 101:
        response.headers.update(_HEADERS)


async def _close_sockets(app: web.Application) -> None:
    await app[ENDPOINT].close_all()
    await app[STREAM].close()
    # Counts of refused or bad requests still open are said now, not lost;
    # a server started after this one says its first ones in full.
    app[ENDPOINT].flush_logs()
    app[LOGIN].flush_logs()
    app[REFUSALS].flush_all()
    quiet.flush_logs()
    httpwatch.flush_logs()


class WebServer:
    """Serves ``app`` (``make_app``'s: the panel and ``/ws``) where it says (``LISTEN``)."""

    def __init__(self, app: web.Application) -> None:
        self.app = app
        host, port = app[LISTEN]
        security = app[SECURITY]
        self._ssl = security.ssl
        self._scheme = security.scheme
        self._host = host
        self._port = port
        self._trust_loopback = security.auth.trust_loopback
        self._runner: web.AppRunner | None = None
        self._listener: Listener | None = None

    @property
    def address(self) -> tuple[str, int]:
        """The address actually bound (port 0 picks a free one)."""
        assert self._listener is not None
        host, port = self._listener.sockets[0].getsockname()[:2]
        return str(host), int(port)

    @property
    def url(self) -> str:
        """The panel's address, as a browser on this machine would open it."""
        return self.url_for(self.address[0])

    def url_for(self, host: str) -> str:
        """The panel's address through ``host``."""
        return url(self._scheme, host, self.address[1])

    async def start(self) -> None:
        """Listen; connections come in through the server's admission (server/admission.py)."""
        runner = web.AppRunner(
            self.app,
            access_log=None,
            handle_signals=False,
            shutdown_timeout=_SHUTDOWN_TIMEOUT_S,
            keepalive_timeout=KEEPALIVE_TIMEOUT_S,
        )
        await runner.setup()
        try:
            sockets = bind_sockets(self._host, self._port, _BACKLOG)
        except BaseException:
            await runner.cleanup()
            raise
        http = runner.server
        assert http is not None
        trust = self._trust_loopback
        admission = Admission(
            HTTP_LIMITS, lambda address: trust and is_loopback_peer(address), "HTTP"
        )
        self._listener = Listener(
            sockets,
            admission,
            lambda ticket: Watched(http(), ticket),
            ssl_context=self._ssl,
            hint=https_hint,
        )
        self._runner = runner

    async def close(self) -> None:
        listener, self._listener = self._listener, None
        if listener is not None:
            listener.close()
        runner, self._runner = self._runner, None
        if runner is not None:
            await runner.cleanup()
