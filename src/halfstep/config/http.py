"""``[http]``: the web panel's port, and the origins and host names its
requests may carry (docs/web.md; docs/server.md, 6.1)."""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

from halfstep.config.table import Table
from halfstep.errors import toml_value

HTTP_KEYS = ("enabled", "port", "origins", "hosts")
# An origin as browsers send it: scheme://host[:port], nothing after.
_ORIGIN = re.compile(r"https?://[^/?#\s@]+")
# The names ``[http] hosts`` and ``--allow-host`` may give.
_HOST_NAME = re.compile(
    r"[A-Za-z0-9]([A-Za-z0-9-]*[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]*[A-Za-z0-9])?)*\.?"
)


@dataclass(frozen=True, slots=True)
class HttpSettings:
    """``[http]``: the web panel and its WebSocket (docs/web.md).

    It listens on the ``[server]`` host. ``origins`` are the browser origins,
    besides the panel's own, whose pages may open the WebSocket. ``hosts``
    are host names, besides the ones the server finds itself, that requests
    may name in ``Host`` (docs/server.md, 6.1).
    """

    enabled: bool = True
    port: int = 7601
    origins: tuple[str, ...] = ()
    hosts: tuple[str, ...] = ()


def host_name(text: str) -> str | None:
    """A name given by ``[http] hosts`` or ``--allow-host``, normalised; ``None`` if none."""
    if _HOST_NAME.fullmatch(text):
        return text.lower().rstrip(".")
    try:
        return str(ipaddress.ip_address(text.removeprefix("[").removesuffix("]")))
    except ValueError:
        return None


def read_http(table: Table) -> HttpSettings:
    d = HttpSettings()
    origins = table.array("origins", d.origins, what="a list of origins")
    for origin in origins:
        if not isinstance(origin, str) or not _ORIGIN.fullmatch(origin):
            raise table.error(
                "origins",
                'each must be an origin such as "http://arm.local:7601" '
                f"(scheme://host[:port], no path), got {toml_value(origin)}",
            )
    hosts = table.array("hosts", d.hosts, what="a list of host names")
    names: list[str] = []
    for host in hosts:
        name = host_name(host) if isinstance(host, str) else None
        if name is None:
            raise table.error(
                "hosts",
                'each must be a host name or address such as "arm.lab" or "192.168.1.20" '
                f"(no scheme, no port), got {toml_value(host)}",
            )
        names.append(name)
    return HttpSettings(
        table.flag("enabled", d.enabled),
        table.integer("port", d.port, low=0, high=65535),
        tuple(str(origin).lower() for origin in origins),
        tuple(names),
    )
