"""The bridge as ``halfstep serve`` holds it: the one hook between the two.

``serve`` imports this module only when the configuration has an ``[mqtt]``
table, so a serve without the ``mqtt`` extra never imports paho-mqtt. Its
life, in serve's order:
- ``ServeBridge(config, insecure=...)`` before the robot opens: the broker's
  settings checked, the password read, the TLS context made, paho imported;
  a refusal moves nothing;
- ``fleet_json`` for the panel's fleet page (``/fleet.json``);
- ``start(clock, tcp, web, scheduler)`` once the TCP server and the panel
  listen (what ``info`` and the discovery config say needs their addresses;
  its commands take turns in the scheduler of the TCP port and ``/ws``);
- ``close()`` first in the shutdown: no more commands come in over MQTT.
The bridge feeds lines to and reads state from the step clock through the
calls the panel uses (``backend.Backend``), nothing else.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from halfstep import __version__
from halfstep.config import Config
from halfstep.mqtt.bridge import About, Bridge
from halfstep.mqtt.link import prepare_link
from halfstep.server.interfaces import bracketed
from halfstep.server.security import is_wildcard_host, machine_addresses

if TYPE_CHECKING:
    from halfstep.mqtt.backend import Backend
    from halfstep.server.scheduler import Scheduler
    from halfstep.web import WebServer

_NOT_YET = '{"enabled":true,"instance":"","connected":false,"arms":[]}'


class ServeBridge:
    def __init__(self, config: Config, *, insecure: bool) -> None:
        source = config.source or "<config>"
        self._config = config
        self._link = prepare_link(
            config.mqtt, insecure=insecure or config.auth.insecure, what=f"{source}: mqtt"
        )
        self._bridge: Bridge | None = None

    def fleet_json(self) -> str:
        """The fleet view as JSON, for the panel's fleet page."""
        return self._bridge.fleet_json() if self._bridge is not None else _NOT_YET

    async def start(
        self,
        backend: Backend,
        tcp: tuple[str, int],
        web: WebServer | None,
        scheduler: Scheduler | None = None,
    ) -> None:
        """Begin connecting to the broker; returns at once."""
        host, port = tcp
        panel = web.url if web is not None else None
        if is_wildcard_host(host):  # 0.0.0.0 is no address to open: a real one
            host = machine_addresses(host)[0]
            panel = web.url_for(host) if web is not None else None
        config = self._config
        about = About(
            config.robot,
            __version__,
            tuple(motor.name for motor in config.arm.motors),
            f"{bracketed(host)}:{port}",
            panel,
            tuple(motor.halfsteps_per_degree for motor in config.arm.motors),
        )
        self._bridge = Bridge(backend, self._link, scheduler)
        await self._bridge.start(about)

    async def close(self) -> None:
        """Say ``offline`` and let go: bounded in time, never hangs."""
        if self._bridge is not None:
            await self._bridge.close()
