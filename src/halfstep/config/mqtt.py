"""``[mqtt]``: the MQTT bridge of ``halfstep serve`` and the names it takes
on the broker (docs/mqtt.md)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from halfstep.config.table import Table

MQTT_KEYS = (
    "enabled",
    "host",
    "port",
    "instance",
    "prefix",
    "qos",
    "interval_ms",
    "keepalive_s",
    "tls",
    "tls_ca",
    "tls_cert",
    "tls_key",
    "username",
    "password_file",
    "discovery",
    "discovery_prefix",
)
# One topic level of an instance's name: what Home Assistant's ids allow too,
# so the same name is a topic level, a device id and a client id.
_INSTANCE = re.compile(r"[A-Za-z0-9_-]{1,64}")
# A prefix: one or more such levels, no wildcard, no empty level.
_PREFIX = re.compile(r"[A-Za-z0-9_-]{1,64}(/[A-Za-z0-9_-]{1,64}){0,7}")


def is_instance_name(text: str) -> bool:
    """Whether ``text`` may name an arm on the broker (``[mqtt] instance``)."""
    return _INSTANCE.fullmatch(text) is not None


def is_topic_prefix(text: str) -> bool:
    """Whether ``text`` may be a topic prefix (``[mqtt] prefix``): no wildcard."""
    return _PREFIX.fullmatch(text) is not None


def default_instance() -> str:
    """This machine's host name as one topic level (docs/mqtt.md, section 1)."""
    import socket

    name = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname().split(".")[0])[:64]
    return name or "halfstep"


@dataclass(frozen=True, slots=True)
class MqttSettings:
    """``[mqtt]``: the MQTT bridge of ``halfstep serve`` (docs/mqtt.md).

    Off unless the table is there (``enabled = false`` turns it off again).
    ``instance`` names this arm on the broker (default: the host name);
    ``password_file`` and the TLS files are relative to the configuration file.
    ``tls`` is on with ``tls_ca`` or a client certificate, or when set.
    """

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 1883
    instance: str = ""  # "": the host name (default_instance)
    prefix: str = "halfstep"
    qos: int = 1
    interval_ms: int = 250
    keepalive_s: int = 30
    tls: bool = False
    tls_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    username: str | None = None
    password_file: str | None = None
    discovery: bool = False
    discovery_prefix: str = "homeassistant"

    @property
    def name(self) -> str:
        """The instance's name on the broker."""
        return self.instance or default_instance()


def read_mqtt(top: Table, base: Path) -> MqttSettings:
    if "mqtt" not in top:
        return MqttSettings()
    table = top.table("mqtt", MQTT_KEYS)
    d = MqttSettings()
    tls_ca = table.path("tls_ca", base)
    tls_cert = table.path("tls_cert", base)
    tls_key = table.path("tls_key", base)
    if (tls_cert is None) != (tls_key is None):
        raise table.error(None, "tls_cert and tls_key go together: set both or neither")
    tls = table.flag("tls", tls_ca is not None or tls_cert is not None)
    if not tls and (tls_ca is not None or tls_cert is not None):
        raise table.error("tls", "is false, but tls_ca or tls_cert is set: drop one or the other")
    username = table.optional_text("username", what="a user name")
    password_file = table.path("password_file", base)
    if password_file is not None and username is None:
        raise table.error("password_file", "needs a username too")
    return MqttSettings(
        table.flag("enabled", True),
        table.text("host", d.host, what="a host name or address"),
        table.integer("port", 8883 if tls else d.port, low=1, high=65535),
        table.optional_text(
            "instance",
            what="1 to 64 letters, digits, '-' or '_' (one topic level)",
            pattern=_INSTANCE,
        )
        or "",
        table.text(
            "prefix",
            d.prefix,
            what="topic levels of letters, digits, '-' or '_', joined by '/' (no wildcard)",
            pattern=_PREFIX,
        ),
        table.integer("qos", d.qos, low=0, high=2),
        table.integer("interval_ms", d.interval_ms, low=10, high=3_600_000),
        table.integer("keepalive_s", d.keepalive_s, low=5, high=3600),
        tls,
        tls_ca,
        tls_cert,
        tls_key,
        username,
        password_file,
        table.flag("discovery", d.discovery),
        table.text(
            "discovery_prefix",
            d.discovery_prefix,
            what="topic levels of letters, digits, '-' or '_', joined by '/' (no wildcard)",
            pattern=_PREFIX,
        ),
    )
