"""The MQTT bridge inside ``halfstep serve`` (docs/mqtt.md).

How this works. paho-mqtt's client runs in the event loop, with no thread of
its own: its socket is non-blocking, read when the loop says it is readable
(``add_reader``) and written when paho has something to send
(``add_writer``), and ``loop_misc`` keeps the connection alive once a
second. Only the connect itself (the name's look-up, the TCP connect and the
TLS handshake, each bounded by ``CONNECT_TIMEOUT_S``) happens in a short-lived
thread, so a broker that is down, slow or silent never holds the loop. A lost
connection is tried again with a backoff of 1 s doubling to ``RETRY_MAX_S``,
said once in the log. (A paho thread beside the loop would also work, but
every publish would then hand the GIL to and fro: milliseconds a line on a
busy machine, and stalls of the loop that runs the step clock.)
- a command (``{prefix}/{instance}/command``) is a line of one client's
  ``Conversation``, the per-client session of TCP and ``/ws``
  (``commands.py``): in order, bounded, a turn at a time; each reply is
  published to the request's response topic (MQTT 5) or ``.../reply``, with
  its correlation data;
- a state task samples the engine every ``interval_ms`` and publishes, retained,
  each state topic whose payload changed (``topics.state_payloads``); on every
  (re)connect all of them go out again, with ``online``, ``info`` and the
  discovery config, so a broker that lost its retained messages gets them back.
Closing says ``offline``, disconnects and lets go, bounded in time: a stuck
broker costs the shutdown at most ``CLOSE_TIMEOUT_S``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Any

from halfstep.errors import StepClockStopped
from halfstep.mqtt.backend import Backend, sample
from halfstep.mqtt.commands import Commands, Request, has_wildcard
from halfstep.mqtt.discovery import config_topic, device_config, device_payload
from halfstep.mqtt.fleet import FLEET_TOPICS, FleetView
from halfstep.mqtt.link import (
    CONNECT_TIMEOUT_S,
    RETRY_MAX_S,
    RETRY_MIN_S,
    Link,
    connect_properties,
    new_client,
    no_delay,
)
from halfstep.mqtt.topics import OFFLINE, ONLINE, Topics, info_payload, state_payloads
from halfstep.protocol.replies import Error, format_reply
from halfstep.server.scheduler import Scheduler

if TYPE_CHECKING:
    import paho.mqtt.client as paho
    from paho.mqtt.properties import Properties

log = logging.getLogger("halfstep.mqtt")

# How long closing may wait for the broker to take "offline" and for paho's
# thread to end; past it the (daemon) thread is left to the interpreter's exit.
CLOSE_TIMEOUT_S = 2.0
# How often paho's keep-alive runs: pings, and a broker that stopped answering dropped.
MISC_PERIOD_S = 1.0
# A connection that lasted less than this before the broker dropped it keeps
# the backoff growing: a broker that drops us each time we come (another
# client with our client id takes over, an ACL) is not hammered every second.
STABLE_S = 10.0
_RETAINED = format_reply(
    Error(
        "a retained command is never run: publish commands with retain off "
        "(and clear this one with an empty retained message)"
    )
)


@dataclass(frozen=True, slots=True)
class About:
    """What ``info`` and the discovery config say of this arm."""

    robot: str
    version: str
    motors: tuple[str, ...]
    tcp: str
    panel: str | None
    scales: tuple[Fraction, ...] = ()  # each motor's halfsteps_per_degree (0: none)


class Bridge:
    def __init__(self, backend: Backend, link: Link, scheduler: Scheduler | None = None) -> None:
        self._backend = backend
        self._link = link
        self._settings = link.settings
        self._about = About("", "", (), "", None)
        self.topics = Topics(self._settings.prefix, self._settings.name)
        self.fleet = FleetView(self._settings.prefix)
        self._client: paho.Client | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        # Its commands take turns with serve's TCP and /ws clients (one scheduler).
        self._commands = Commands(backend, self._answered_command, scheduler=scheduler)
        self._tasks: list[asyncio.Task[None]] = []
        self._wake = asyncio.Event()
        self._published: dict[str, str] = {}
        self.connected = False
        self._outage_said = False  # "cannot reach" logged for this outage
        self._ever_connected = False
        self._closing = False
        self._lost = asyncio.Event()
        self._up = asyncio.Event()
        self._was_up = False
        self._loop_thread = 0
        self._up_at = 0.0  # when the broker last answered the connect (monotonic)
        self._twin_said = False
        self._short_drops = 0  # connections in a row the broker dropped within STABLE_S

    # -- life ---------------------------------------------------------------------

    async def start(self, about: About) -> None:
        """Begin connecting; returns at once."""
        self._about = about
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        client = new_client(self._link, f"halfstep-{self.topics.instance}")
        client.will_set(self.topics.availability, OFFLINE, qos=1, retain=True)
        client.on_connect = self._paho_connect
        client.on_disconnect = self._paho_disconnect
        client.on_message = self._paho_message
        client.on_socket_open = self._socket_open
        client.on_socket_close = self._socket_close
        client.on_socket_register_write = self._register_write
        client.on_socket_unregister_write = self._unregister_write
        self._client = client
        self._tasks = [
            self._loop.create_task(self._keep_linked(client), name="mqtt link"),
            self._loop.create_task(self._publish_state(), name="mqtt state"),
        ]

    async def close(self) -> None:
        """Say ``offline``, disconnect, let go: bounded, never hangs."""
        self._closing = True
        # First: the scheduler runs no more of the commands taken, not even
        # while the tasks below wind down.
        self._commands.stop()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks = []
        client, self._client = self._client, None
        if client is None:
            return
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        if self.connected:
            info = client.publish(self.topics.availability, OFFLINE, qos=1, retain=True)
            while not info.is_published() and time.monotonic() < deadline and self.connected:
                await asyncio.sleep(0.01)
            client.disconnect()  # written by the loop's writer, then paho closes the socket
            while client.socket() is not None and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
        self._drop(client)  # the broker did not take it in time: let go
        self.connected = False

    async def _keep_linked(self, client: paho.Client) -> None:
        """Connect, keep the connection alive, and connect again when it is lost."""
        delay = RETRY_MIN_S
        while True:
            self._lost.clear()
            self._up.clear()
            if await self._connect(client) and await self._answered(client):
                while not self._lost.is_set():
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(self._lost.wait(), MISC_PERIOD_S)
                    client.loop_misc()  # keep-alive; a silent broker is dropped here
                if self._was_up and time.monotonic() - self._up_at >= STABLE_S:
                    delay = RETRY_MIN_S
            else:
                self._short_drops = 0  # not taken at all: the broker is away, not dropping us
            await asyncio.sleep(delay)
            delay = min(delay * 2, RETRY_MAX_S)

    async def _answered(self, client: paho.Client) -> bool:
        """Whether the broker answered the MQTT connect (CONNACK) in time.

        A listener that takes the TCP connection and never says a word would
        otherwise hold the bridge until the keep-alive gave up on it.
        """
        up = asyncio.ensure_future(self._up.wait())
        lost = asyncio.ensure_future(self._lost.wait())
        try:
            await asyncio.wait({up, lost}, timeout=CONNECT_TIMEOUT_S, return_when="FIRST_COMPLETED")
        finally:
            up.cancel()
            lost.cancel()
        if self._up.is_set() or self._lost.is_set():
            return self._up.is_set()
        if not self._outage_said:
            self._said_unreachable(f"no answer to the MQTT connect in {CONNECT_TIMEOUT_S:g} s")
        self._drop(client)
        return False

    def _drop(self, client: paho.Client) -> None:
        """Let go of the socket at once: nothing more is said to that broker."""
        sock = client.socket()
        if sock is not None:
            self._unwatch(sock)
            with contextlib.suppress(OSError):
                sock.close()

    async def _connect(self, client: paho.Client) -> bool:
        """One try: the blocking part in a thread of its own, never in the loop."""
        loop = asyncio.get_running_loop()
        done: asyncio.Future[str | None] = loop.create_future()
        s = self._settings
        self._was_up = False

        def connect() -> None:
            why: str | None = None
            try:
                client.connect(
                    s.host,
                    s.port,
                    keepalive=s.keepalive_s,
                    clean_start=True,
                    properties=connect_properties(),
                )
            except (OSError, ValueError) as error:  # ssl.SSLError is an OSError
                why = _reason(error)
            with contextlib.suppress(RuntimeError):  # the loop is closed: nobody waits
                loop.call_soon_threadsafe(_settle, done, why)

        # A daemon thread, not the loop's executor: asyncio.run waits for those.
        threading.Thread(target=connect, name="mqtt connect", daemon=True).start()
        why = await done
        if why is not None:
            if not self._outage_said:
                self._said_unreachable(why)
            return False
        return True

    # -- paho's callbacks: all in the loop but the socket's, which may come
    # from the connect thread ---------------------------------------------------

    def _to_loop(self, function: Callable[..., None], *args: object) -> None:
        loop = self._loop
        if loop is None:
            return
        if threading.get_ident() == self._loop_thread:
            function(*args)
            return
        with contextlib.suppress(RuntimeError):  # the loop has closed: nothing to tell
            loop.call_soon_threadsafe(function, *args)

    def _socket_open(self, client: paho.Client, userdata: Any, sock: Any) -> None:
        self._to_loop(self._watch, client, sock)

    def _loop_for(self, sock: Any) -> asyncio.AbstractEventLoop | None:
        """The loop to (un)watch ``sock`` in; ``None`` once either is gone."""
        if self._loop is None or sock.fileno() < 0:
            return None
        return self._loop

    def _watch(self, client: paho.Client, sock: Any) -> None:
        loop = self._loop_for(sock)
        if loop is not None and not self._closing:
            loop.add_reader(sock, self._readable, client, sock)

    def _readable(self, client: paho.Client, sock: Any) -> None:
        client.loop_read()
        # TLS: bytes already decrypted make the socket no more readable.
        while client.socket() is sock and getattr(sock, "pending", lambda: 0)() > 0:
            client.loop_read()

    def _socket_close(self, client: paho.Client, userdata: Any, sock: Any) -> None:
        self._to_loop(self._unwatch, sock)

    def _unwatch(self, sock: Any) -> None:
        loop = self._loop_for(sock)
        if loop is not None:
            loop.remove_reader(sock)
            loop.remove_writer(sock)

    def _register_write(self, client: paho.Client, userdata: Any, sock: Any) -> None:
        self._to_loop(self._with_loop, sock, lambda loop: loop.add_writer(sock, client.loop_write))

    def _unregister_write(self, client: paho.Client, userdata: Any, sock: Any) -> None:
        self._to_loop(self._with_loop, sock, lambda loop: loop.remove_writer(sock))

    def _with_loop(self, sock: Any, act: Callable[[asyncio.AbstractEventLoop], object]) -> None:
        """``act(loop)`` in the loop that watches ``sock``, unless either is gone."""
        loop = self._loop_for(sock)
        if loop is not None:
            act(loop)

    def _paho_connect(
        self, client: paho.Client, userdata: Any, flags: Any, reason: Any, properties: Any
    ) -> None:
        if reason.is_failure:
            self._connect_refused(str(reason))
            return
        from paho.mqtt.subscribeoptions import SubscribeOptions

        no_delay(client)
        # A retained command would run again on every reconnect: never sent.
        # And one published retained while we are here must keep its flag,
        # which the broker clears on what it forwards unless asked.
        command = SubscribeOptions(
            qos=self._settings.qos,
            retainAsPublished=True,
            retainHandling=SubscribeOptions.RETAIN_DO_NOT_SEND,
        )
        fleet = SubscribeOptions(qos=0)
        topics = [(self.topics.command, command)]
        topics += [(f"{self._settings.prefix}/{t}", fleet) for t in FLEET_TOPICS]
        client.subscribe(topics)
        self._on_connected()

    def _paho_disconnect(
        self, client: paho.Client, userdata: Any, flags: Any, reason: Any, properties: Any
    ) -> None:
        self._on_disconnected(str(reason))

    def _paho_message(self, client: paho.Client, userdata: Any, message: paho.MQTTMessage) -> None:
        if message.topic == self.topics.command:
            props = message.properties
            response = getattr(props, "ResponseTopic", None) if props is not None else None
            correlation = getattr(props, "CorrelationData", None) if props is not None else None
            command = Request(bytes(message.payload), response, correlation)
            if message.retain:
                # A retained command is stale by nature (docs/mqtt.md, section 3):
                # never run; its sender is told, unless it only cleared the topic.
                if command.payload and not self._closing:
                    self._reply(command, _RETAINED)
                return
            if not self._closing:
                self._commands.take(command)
        else:
            self.fleet.update(message.topic, bytes(message.payload))

    # -- the loop ---------------------------------------------------------------------

    def _on_connected(self) -> None:
        if self._closing:
            return
        self.connected = True
        self._up.set()
        self._was_up = True
        self._up_at = time.monotonic()
        self._outage_said = False
        log.info(
            "MQTT: connected to %s as %r (topics %s/...)",
            self._link.describe(),
            self.topics.instance,
            self.topics.base,
        )
        self._ever_connected = True
        self._published.clear()  # the broker may have lost them: all again
        about = self._about
        self._publish(self.topics.availability, ONLINE)
        self._publish(
            self.topics.info,
            info_payload(
                self.topics.instance,
                about.robot,
                about.version,
                about.motors,
                about.tcp,
                about.panel,
            ),
        )
        if self._settings.discovery:
            self._publish(
                config_topic(self._settings.discovery_prefix, self.topics.instance),
                device_payload(
                    device_config(
                        self.topics,
                        about.motors,
                        about.version,
                        about.panel,
                        self._settings.qos,
                        scales=about.scales,
                    )
                ),
            )
        self._wake.set()

    def _on_disconnected(self, reason: str) -> None:
        was = self.connected
        self.connected = False
        self._lost.set()
        if self._closing:
            return
        short = was and time.monotonic() - self._up_at < STABLE_S
        self._short_drops = self._short_drops + 1 if short else 0
        if self._short_drops >= 2:
            # Taken at once and dropped soon, twice running: most often another
            # client took over our client id. Said once; the backoff grows meanwhile.
            if not self._twin_said:
                self._twin_said = True
                log.error(
                    "MQTT: the broker at %s dropped the connection %.1f s after it was made "
                    "(%s): another client connected as %r? Two arms with the same "
                    "instance name (default: the host name) take turns; give each its own "
                    "[mqtt] instance. Reconnecting every %d s at most",
                    self._link.describe(),
                    time.monotonic() - self._up_at,
                    reason,
                    f"halfstep-{self.topics.instance}",
                    RETRY_MAX_S,
                )
            self._outage_said = True
        elif was:
            log.warning(
                "MQTT: lost the broker at %s (%s); reconnecting every %d s at most, "
                "quietly until it answers",
                self._link.describe(),
                reason,
                RETRY_MAX_S,
            )
            self._outage_said = True
        elif not self._outage_said:
            self._said_unreachable(reason)

    def _connect_refused(self, reason: str) -> None:
        if not self._outage_said and not self._closing:
            self._said_unreachable(f"refused: {reason}")

    def _said_unreachable(self, reason: str) -> None:
        self._outage_said = True
        log.warning(
            "MQTT: cannot reach the broker at %s (%s); retrying every %d s at most, "
            "quietly until it answers",
            self._link.describe(),
            reason,
            RETRY_MAX_S,
        )

    def _publish(
        self, topic: str, payload: str, *, retain: bool = True, properties: Properties | None = None
    ) -> bool:
        """Whether paho took the message (sent, or queued for the broker)."""
        client = self._client
        if client is None:
            return False
        from paho.mqtt.enums import MQTTErrorCode

        info = client.publish(topic, payload, self._settings.qos, retain, properties)
        return info.rc == MQTTErrorCode.MQTT_ERR_SUCCESS

    # -- commands -----------------------------------------------------------------------

    def _answered_command(self, command: Request, reply: str) -> None:
        self._reply(command, reply)
        self._wake.set()  # the state may have changed: published within interval_ms

    def _reply(self, command: Request, reply: str) -> None:
        if not self.connected:
            return  # the caller's broker is gone; so is its wait
        from paho.mqtt.packettypes import PacketTypes
        from paho.mqtt.properties import Properties

        properties = None
        if command.correlation is not None:
            properties = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
            properties.CorrelationData = command.correlation
        topic = command.response_topic or self.topics.reply
        if has_wildcard(topic):  # no topic to publish to (commands.py)
            topic = self.topics.reply
        self._publish(topic, reply, retain=False, properties=properties)

    # -- state --------------------------------------------------------------------------

    async def _publish_state(self) -> None:
        period = self._settings.interval_ms / 1000
        while True:
            started = time.monotonic()
            if self.connected:
                try:
                    state = self._backend.call(sample)
                except StepClockStopped as error:
                    self._send_changed({self.topics.fault: f"the step clock stopped ({error})"})
                    return
                except Exception:
                    log.critical("MQTT: sampling the state failed", exc_info=True)
                else:
                    self._send_changed(state_payloads(self.topics, state, self._about.scales))
            self._wake.clear()
            # Never more often than interval_ms; a (re)connect wakes it early.
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), period)
            spare = period - (time.monotonic() - started)
            if spare > 0 and self._published:
                await asyncio.sleep(spare)

    def _send_changed(self, payloads: dict[str, str]) -> None:
        for topic, payload in payloads.items():
            # Only what paho took counts as published: one dropped from its
            # full queue (a broker that stalls) goes again at the next turn.
            if self._published.get(topic) != payload and self._publish(topic, payload):
                self._published[topic] = payload

    def fleet_json(self) -> str:
        """The fleet view for the panel's fleet page (``/fleet.json``)."""
        return json.dumps(
            {
                "enabled": True,
                "instance": self.topics.instance,
                "connected": self.connected,
                "arms": [arm.as_dict() for arm in self.fleet.arms()],
            },
            separators=(",", ":"),
        )


def _settle(done: asyncio.Future[str | None], why: str | None) -> None:
    if not done.done():
        done.set_result(why)


def _reason(error: Exception) -> str:
    if isinstance(error, OSError) and error.strerror:
        return error.strerror.lower()
    return str(error) or type(error).__name__
