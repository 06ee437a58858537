"""The ``Host`` of every request, loopback peers' too (docs/server.md, 6.1).

How this works. ``HostGuard.middleware`` runs before any route, ``/ws``
and the static files included: a request whose ``Host`` is not one of the
names the server is reachable as (``security.HostNames``), or names another
port, is answered 421 (400 with no or a malformed ``Host``) with a short
plain body, and reaches no handler. That is what stops DNS rebinding: a
hostile page re-pointed at this machine still sends its own name.

A page's ``Origin`` is checked where a request can change something
(``/ws``, a pose's change): ``origin_refusal`` says why it may not, against
the configuration's ``Access``.

Refusals, here and in the routes, go through one ``Summary``: the first from
a host in an interval is logged in full, the rest are counted.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from aiohttp import web

from halfstep.logs import Summary
from halfstep.server.security import HostNames

log = logging.getLogger("halfstep.web")

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def local_address(request: web.Request) -> tuple[str, int] | None:
    """The address and port this request came in on (``None``: not known)."""
    transport = request.transport
    sockname = transport.get_extra_info("sockname") if transport is not None else None
    if isinstance(sockname, tuple) and len(sockname) >= 2:
        return str(sockname[0]), int(sockname[1])
    return None


class Refusals:
    """Logs a refused request, summed per peer host and interval."""

    def __init__(self, logger: logging.Logger = log, what: str = "requests refused") -> None:
        self._summary = Summary(logger, what)

    def refused(
        self, request: web.Request, message: str, *args: object, peer: str | None = None
    ) -> None:
        """Log ``message`` (after ``peer``, by default the peer's address), or count it."""
        host = request.remote or "?"
        self._summary.event(host, logging.WARNING, "%s: " + message, peer or host, *args)

    def flush_all(self) -> None:
        """Say every count still open (the server is closing)."""
        self._summary.flush_all()


class HostGuard:
    """The middleware that refuses a request naming a host that is not this server."""

    def __init__(self, hosts: HostNames, refusals: Refusals) -> None:
        self.hosts = hosts
        self._refusals = refusals

    @web.middleware
    async def middleware(self, request: web.Request, handler: Handler) -> web.StreamResponse:
        given = request.headers.getall("Host", [])
        if len(given) > 1:
            refusal: tuple[int, str] | None = (400, "the request has more than one Host header")
        else:
            refusal = self.hosts.refusal(given[0] if given else None, local_address(request))
        if refusal is None:
            return await handler(request)
        status, why = refusal
        self._refusals.refused(
            request, "%s %.80s refused (%d): %s", request.method, request.path, status, why
        )
        return web.Response(status=status, text=f"{_REASONS[status]}: {why}\n")


_REASONS = {400: "bad request", 421: "misdirected request"}


@dataclass(frozen=True, slots=True)
class Access:
    """Who may open ``/ws``, from the configuration."""

    origins: frozenset[str]  # [http] origins, lower case
    hosts: HostNames  # the names the server is reachable as, and its scheme
    max_clients: int
    max_output_bytes: int


def origin_refusal(origin: str | None, local: tuple[str, int] | None, access: Access) -> str | None:
    """Why a page with this ``Origin`` may not open the socket (or change a pose), or ``None``.

    A browser always sends ``Origin`` with a WebSocket, so a request without
    one is no web page and is let in (it could use the TCP port as well). A
    page may if it is the panel itself (its origin is this server: our
    scheme, one of the host names the ``Host`` check accepts, the port the
    request came in on, ``local``) or one of ``[http] origins``. The ``Host``
    itself was checked before (``hosts.HostGuard``): a page of another site
    that had its name re-pointed at this machine (DNS rebinding) never gets
    here.
    """
    if origin is None:
        return None
    if origin.lower() in access.origins or access.hosts.same_origin(origin, local):
        return None
    port = f":{local[1]}" if local is not None else ""
    return (
        f"origin {origin[:100]!r} is neither the panel's own "
        f"({access.hosts.scheme}://<its host name>{port}) nor in [http] origins"
    )
