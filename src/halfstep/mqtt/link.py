"""The broker link: checked settings, the password, TLS, and a paho client.

``prepare_link`` runs before anything starts (in ``serve``, before the robot
opens), so a refusal moves nothing: paho-mqtt missing, a password file or a
certificate that cannot be read, or a broker off loopback with no TLS or no
credentials (unless ``insecure``; docs/mqtt.md, section 5). ``new_client``
makes an MQTT 5 client from it. The password is read once and held here; it is
never logged, nor put in any message.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import ssl
import uuid
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from halfstep.config import MqttSettings
from halfstep.errors import HalfstepError
from halfstep.server.auth import read_private
from halfstep.server.security import is_loopback_host

if TYPE_CHECKING:
    import paho.mqtt.client as paho

log = logging.getLogger("halfstep.mqtt")

INSTALL_HINT = "pip install -e '.[mqtt]'"
# Seconds a TCP connect (and TLS handshake) to the broker may take, in
# paho's own thread: a broker that does not answer costs that thread this
# long per try, never the event loop.
CONNECT_TIMEOUT_S = 5.0
# The reconnect backoff, in seconds: the first retry, then doubling up to this.
RETRY_MIN_S = 1
RETRY_MAX_S = 30
# The biggest packet the broker may send us (MQTT 5's maximum packet size,
# in CONNECT): paho reads a packet in the event loop into a bytes object it
# grows chunk by chunk, so 200 MB took serve's loop some 4.6 s. Far above a
# command line (4096 bytes), an info or a discovery config; the broker drops
# a bigger message for this client alone.
MAX_PACKET_BYTES = 65_536
# Messages paho may hold for a broker that is slow or gone (QoS 1 and 2):
# past that a publish is dropped, so memory stays bounded.
MAX_QUEUED = 1000


@dataclass(frozen=True, slots=True)
class Link:
    settings: MqttSettings
    password: str | None = field(default=None, repr=False)
    ssl: ssl.SSLContext | None = None

    def describe(self) -> str:
        """Where the broker is, for the log: never the password."""
        s = self.settings
        parts = [f"{s.host}:{s.port}"]
        parts.append("TLS" if self.ssl is not None else "no TLS")
        if s.username is not None:
            parts.append(f"user {s.username!r}")
        if s.tls_cert is not None:
            parts.append("client certificate")
        return ", ".join(parts)


def require_paho() -> None:
    """Import paho-mqtt, or say how to install it."""
    try:
        import paho.mqtt.client  # noqa: F401
    except ImportError:
        raise HalfstepError(
            f"the MQTT bridge needs paho-mqtt, which is not installed: {INSTALL_HINT} "
            "(or pip install 'halfstep[mqtt]'; 'halfstep docs mqtt')"
        ) from None


def prepare_link(settings: MqttSettings, *, insecure: bool = False, what: str = "[mqtt]") -> Link:
    require_paho()
    password = None
    if settings.password_file is not None:
        password = _read_password(settings.password_file, what)
    context = _tls_context(settings, what) if settings.tls else None
    # A user name alone is no credential: anyone may say it.
    credentials = password is not None or settings.tls_cert is not None
    if not is_loopback_host(settings.host) and (context is None or not credentials):
        missing = "TLS" if context is None else "credentials (username and password_file)"
        if not insecure:
            raise HalfstepError(
                f"refusing to use the MQTT broker at {settings.host} with no {missing}: "
                "whoever can publish to the command topic moves the arm; set "
                f"{what} tls = true (or tls_ca) and username and password_file, or pass "
                "--insecure ('halfstep docs mqtt', \"Security\")"
            )
        log.warning(
            "MQTT broker %s with no %s (--insecure): commands and state cross the network "
            "as they are",
            settings.host,
            missing,
        )
    return Link(settings, password, context)


def _read_password(path: str, what: str) -> str:
    text = read_private(path, f"{what} password_file {path}", "the broker password", logger=log)
    password = text.rstrip("\r\n")
    if not password or "\n" in password:
        raise HalfstepError(f"{what} password_file {path}: must hold the password on one line")
    return password


def _tls_context(settings: MqttSettings, what: str) -> ssl.SSLContext:
    try:
        context = ssl.create_default_context(cafile=settings.tls_ca)
    except (OSError, ssl.SSLError) as error:
        raise HalfstepError(
            f"{what} tls_ca {settings.tls_ca}: cannot use it: {_why(error)}"
        ) from None
    if settings.tls_cert is not None and settings.tls_key is not None:
        try:
            context.load_cert_chain(settings.tls_cert, settings.tls_key)
        except (OSError, ssl.SSLError) as error:
            raise HalfstepError(
                f"{what} tls_cert {settings.tls_cert} and tls_key {settings.tls_key}: "
                f"cannot use them: {_why(error)}"
            ) from None
    return context


def _why(error: Exception) -> str:
    if isinstance(error, OSError) and error.strerror:
        return error.strerror.lower()
    return str(error)


def no_delay(client: paho.Client) -> None:
    """Small packets go out at once: without it a reply waits on Nagle's
    algorithm and the peer's delayed ACK, some 40 ms on Linux."""
    sock = client.socket()
    if isinstance(sock, socket.socket):  # ssl.SSLSocket is one too
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def new_client(link: Link, client_id: str | None = None) -> paho.Client:
    """An MQTT 5 client for the link, not connected yet."""
    import paho.mqtt.client as paho
    from paho.mqtt.enums import CallbackAPIVersion

    client = paho.Client(
        CallbackAPIVersion.VERSION2,
        client_id=client_id or f"halfstep-{uuid.uuid4().hex[:12]}",
        protocol=paho.MQTTv5,
    )
    settings = link.settings
    if settings.username is not None:
        client.username_pw_set(settings.username, link.password)
    if link.ssl is not None:
        client.tls_set_context(link.ssl)
    client.connect_timeout = CONNECT_TIMEOUT_S
    client.reconnect_delay_set(RETRY_MIN_S, RETRY_MAX_S)
    client.max_queued_messages_set(MAX_QUEUED)
    return client


def connect_properties() -> Any:
    """The CONNECT's MQTT 5 properties: the maximum packet size we take."""
    from paho.mqtt.packettypes import PacketTypes
    from paho.mqtt.properties import Properties

    properties = Properties(PacketTypes.CONNECT)  # type: ignore[no-untyped-call]
    properties.MaximumPacketSize = MAX_PACKET_BYTES
    return properties
