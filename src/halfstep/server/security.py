"""What ``serve`` decides about security before it listens (docs/server.md, "Security").

- The tokens: ``[auth] tokens`` and the ``tokens_file``'s, read once at start.
- A host that is not loopback needs a token, or ``--insecure`` (``[auth]
  insecure``); without either, start-up fails with one line saying what to do.
- TLS, if ``[server] tls_cert`` and ``tls_key`` are set.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import ssl
from dataclasses import dataclass

from halfstep.config import Config
from halfstep.errors import HalfstepError
from halfstep.server.auth import Authenticator, TokenStore, read_tokens_file, stored_tokens
from halfstep.server.tls import server_context

log = logging.getLogger("halfstep.serve")

INSECURE_WARNING = (
    "listening on %s with no authentication (--insecure): anyone on the network can move the arm"
)


@dataclass(frozen=True, slots=True)
class Security:
    auth: Authenticator
    ssl: ssl.SSLContext | None

    @property
    def scheme(self) -> str:
        return "https" if self.ssl is not None else "http"


def is_loopback_host(host: str) -> bool:
    """Whether listening on ``host`` reaches this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def is_wildcard_host(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False


def prepare(config: Config, *, insecure: bool = False) -> Security:
    """The tokens and TLS context; ``HalfstepError`` if the host needs a token and has none."""
    settings = config.auth
    source = config.source or "<config>"
    tokens = stored_tokens(dict(settings.tokens), f"{source}: auth.tokens")
    if settings.tokens_file is not None:
        tokens.extend(read_tokens_file(settings.tokens_file))
    names = [token.name for token in tokens]
    if len(set(names)) != len(names):
        raise HalfstepError(f"{source}: a token name is both in auth.tokens and the tokens_file")
    auth = Authenticator(
        TokenStore(tokens),
        trust_loopback=settings.trust_loopback,
        session_lifetime=settings.session_hours * 3600.0,
    )
    host = config.server.host
    insecure = insecure or settings.insecure
    if not is_loopback_host(host) and not auth.required:
        if not insecure:
            raise HalfstepError(
                f"refusing to listen on {host} with no token: anyone on the network could move "
                "the arm; make one with 'halfstep token new NAME --file tokens' and set "
                "[auth] tokens_file, or pass --insecure (docs/server.md, Security)"
            )
        log.warning(INSECURE_WARNING, host)
    context = None
    if config.server.tls_cert is not None and config.server.tls_key is not None:
        context = server_context(config.server.tls_cert, config.server.tls_key)
    elif auth.required and not is_loopback_host(host):
        log.warning(
            "no TLS on %s: tokens and commands cross the network readable by anyone on it; "
            "set [server] tls_cert and tls_key (docs/server.md, TLS)",
            host,
        )
    return Security(auth, context)


def machine_addresses() -> list[str]:
    """This machine's addresses, as far as its own name tells (loopback last)."""
    found: list[str] = []
    try:
        infos = socket.getaddrinfo(socket.gethostname(), None, type=socket.SOCK_STREAM)
    except OSError:
        infos = []
    for info in infos:
        address = str(info[4][0])
        if address not in found and not ipaddress.ip_address(address).is_loopback:
            found.append(address)
    return [*found, "127.0.0.1"]


def url(scheme: str, host: str, port: int) -> str:
    return f"{scheme}://[{host}]:{port}/" if ":" in host else f"{scheme}://{host}:{port}/"
