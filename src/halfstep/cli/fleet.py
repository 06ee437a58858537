"""``halfstep fleet``: every arm on an MQTT broker, and one line to any of them (docs/mqtt.md).

``list`` (the default) reads the arms' retained topics and prints one row an
arm. To know when the broker has sent every retained message, the command
then publishes a marker to a topic of its own and waits for it to come back:
the broker sends a client's messages in order, so the retained ones came
first. ``send LINE`` publishes the line to each arm's command topic (every
online arm, or those named with ``--arm``) with an MQTT 5 response topic of
its own and the arm's name as correlation data, and prints each arm's reply
as it comes, ``NAME: REPLY``; an arm that has not answered within
``--timeout`` is said so. A Ctrl-C while replies are awaited after a line
that may move a motor sends stop-all to the same arms, as ``halfstep send``
does (cli/stopping.py). ``forget NAME`` clears an arm's retained topics and
its Home Assistant device (an empty retained payload on each).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
import uuid
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from halfstep.cli.common import (
    EXIT_INTERRUPTED,
    EXIT_INVALID,
    EXIT_OK,
    add_config_option,
    checked_port,
    note,
    subparser,
)
from halfstep.config import MqttSettings, is_instance_name, is_topic_prefix, load_config
from halfstep.errors import HalfstepError

if TYPE_CHECKING:
    import paho.mqtt.client as paho

    from halfstep.mqtt.fleet import FleetView
    from halfstep.mqtt.link import Link

_DESCRIPTION = (
    "The arms that bridge to an MQTT broker: list them, send a line to one "
    "arm or to all of them and print each reply ('halfstep docs mqtt')."
)


_EPILOG = """\
examples:
  halfstep fleet                              the arms on the broker at 127.0.0.1:1883
  halfstep fleet --config arm.toml            the broker of arm.toml's [mqtt] table
  halfstep fleet send 'I!!'                   the line to every online arm, each reply
  halfstep fleet send --arm arm1 --arm arm2 'C!W!A,N,H,0,1'
  halfstep fleet forget arm7                  an arm gone for good: its retained topics cleared

An arm is on the list once its serve has bridged to the broker (an [mqtt]
table in its configuration); the broker keeps what each arm last said
(retained), so an arm that is off shows "offline" until it is forgotten.
ONLINE is the arm's availability topic: "offline" when its serve stopped, or
died (its last will). MOVING and FAULT are its state topics.

send publishes LINE to each arm's command topic with a reply topic of this
command's own, so the replies are this command's only, and prints them as
they come, "NAME: REPLY". Each arm has --timeout seconds to answer; an arm
named with --arm that is not on the broker gets the line anyway (if it comes
up in time it answers). Ctrl-C while replies are awaited, after a line that
may move a motor (anything but I!!, C!!, R!!), sends stop-all C!W!A,N,H,0,1
to the same arms and exits with status 130.

The broker's settings come from --config's [mqtt] table (host, port, prefix,
TLS, username and password_file), then from the options here. A broker off
loopback needs TLS and credentials, or --insecure.

exit status: 0; 1 if an arm answered ERR, did not answer in time, or no arm
was found; 2 for a bad option or a broker that cannot be reached; 130 after
Ctrl-C. More: 'halfstep docs mqtt'.
"""

# Seconds the command waits for the broker's answer to its connect.
CONNECT_TIMEOUT_S = 5.0


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "fleet", _DESCRIPTION, _EPILOG)
    add_config_option(
        parser, "a configuration whose [mqtt] table names the broker, its TLS and credentials"
    )
    parser.add_argument("--broker", metavar="HOST", help="the broker (default 127.0.0.1)")
    parser.add_argument("--broker-port", type=int, metavar="P", help="its port (default 1883)")
    parser.add_argument("--prefix", help="the arms' topic prefix (default halfstep)")
    parser.add_argument(
        "--timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="seconds to wait for the broker's retained topics, and for each arm's reply "
        "(default 2)",
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="use a broker off loopback with no TLS or credentials",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.add_parser(
        "list",
        help="one row an arm: instance, robot, online, moving, fault (the default)",
        description="One row an arm on the broker: ARM (its instance), ROBOT, ONLINE, "
        "MOVING, FAULT.",
    )
    send = actions.add_parser(
        "send",
        help="send LINE to every online arm, or to --arm ones",
        description="Send one protocol line to every online arm, or to the arms named with "
        "--arm, and print each reply as NAME: REPLY. Each arm has --timeout seconds "
        "(given before 'send') to answer. Ctrl-C after a line that may move a motor sends "
        "stop-all to the same arms.",
        epilog="example: halfstep fleet --timeout 5 send --arm arm1 --arm arm2 'C!W!0,L,D,90,1'",
    )
    send.add_argument("line", metavar="LINE", help="one protocol line, such as 'I!!'")
    send.add_argument(
        "--arm", action="append", default=[], metavar="NAME", help="only this arm (repeatable)"
    )
    forget = actions.add_parser(
        "forget",
        help="clear an arm's retained topics",
        description="Clear an arm's retained topics and its Home Assistant device (an empty "
        "retained message on each), for an arm gone for good. An arm still running "
        "says them all again when it next connects.",
    )
    forget.add_argument("name", metavar="NAME", help="the arm's instance name")
    parser.set_defaults(handler=run_command)


def _settings(args: argparse.Namespace) -> MqttSettings:
    settings = load_config(args.config).mqtt
    if args.broker is not None:
        settings = replace(settings, host=args.broker)
    if args.broker_port is not None:
        settings = replace(settings, port=checked_port("--broker-port", args.broker_port, low=1))
    if args.prefix is not None:
        if not is_topic_prefix(args.prefix):
            raise HalfstepError(
                f"--prefix {args.prefix!r}: topic levels of letters, digits, '-' or '_', "
                "joined by '/' (no wildcard, no empty level), as [mqtt] prefix"
            )
        settings = replace(settings, prefix=args.prefix)
    # A name is one topic level: '+' or '#' would be a filter over every arm
    # (forget '+' would clear them all), 'a/b' another arm's topics.
    names = {"send": getattr(args, "arm", []), "forget": [getattr(args, "name", "")]}
    for name in names.get(args.action, []):
        if not is_instance_name(name):
            raise HalfstepError(
                f"{name!r} is no arm's instance name: 1 to 64 letters, digits, '-' or '_' "
                "(one topic level, no wildcard)"
            )
    if not 0 < args.timeout <= 3600:
        raise HalfstepError(f"--timeout must be more than 0 and at most 3600 s, got {args.timeout}")
    return settings


def run_command(args: argparse.Namespace) -> int:
    from halfstep.mqtt.link import prepare_link

    settings = _settings(args)
    link = prepare_link(settings, insecure=args.insecure, what="[mqtt]")
    with _Session(link, args.timeout) as session:
        if args.action == "send":
            return session.send(args.line, list(dict.fromkeys(args.arm)))  # each arm once
        if args.action == "forget":
            return session.forget(args.name)
        return session.show()


class _Session:
    """One connection to the broker, from this thread; paho's runs the socket."""

    def __init__(self, link: Link, timeout_s: float) -> None:
        from halfstep.mqtt.fleet import FleetView
        from halfstep.mqtt.link import new_client

        self._link = link
        self._timeout_s = timeout_s
        self._prefix = link.settings.prefix
        self._own = f"{self._prefix}/_fleet/{uuid.uuid4().hex[:12]}"
        self.view: FleetView = FleetView(self._prefix)
        self._lock = threading.Condition()
        self._connected: str | None = None  # "" once connected, else why not
        self._synced = False
        self._replies: dict[str, str] = {}
        self._client: paho.Client = new_client(link)
        self._client.on_connect = self._on_connect
        self._client.on_message = self._on_message

    def __enter__(self) -> _Session:
        from halfstep.mqtt.link import connect_properties

        s = self._link.settings
        where = f"{s.host}:{s.port}"
        try:
            self._client.connect(
                s.host, s.port, keepalive=30, clean_start=True, properties=connect_properties()
            )
        except OSError as error:
            raise HalfstepError(
                f"cannot reach the MQTT broker at {where}: {(error.strerror or str(error)).lower()}"
            ) from None
        self._client.loop_start()
        with self._lock:
            self._lock.wait_for(lambda: self._connected is not None, CONNECT_TIMEOUT_S)
            why = self._connected
        if why is None or why:
            self._client.loop_stop()
            raise HalfstepError(
                f"the MQTT broker at {where} "
                + ("did not answer" if why is None else f"refused the connection: {why}")
            )
        return self

    def __exit__(self, *exc: object) -> None:
        self._client.disconnect()
        self._client.loop_stop()

    # -- paho's thread --

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any, props: Any) -> None:
        from halfstep.mqtt.link import no_delay

        no_delay(client)
        with self._lock:
            self._connected = str(reason) if reason.is_failure else ""
            self._lock.notify_all()

    def _on_message(self, client: Any, userdata: Any, message: paho.MQTTMessage) -> None:
        with self._lock:
            if message.topic == f"{self._own}/sync":
                self._synced = True
            elif message.topic == f"{self._own}/reply":
                props = message.properties
                name = getattr(props, "CorrelationData", b"") if props is not None else b""
                self._replies[bytes(name).decode("utf-8", "replace")] = bytes(
                    message.payload
                ).decode("utf-8", "replace")
            else:
                self.view.update(message.topic, bytes(message.payload))
            self._lock.notify_all()

    # -- the actions --

    def _read_fleet(self) -> None:
        from halfstep.mqtt.fleet import FLEET_TOPICS

        topics = [(f"{self._prefix}/{topic}", 0) for topic in FLEET_TOPICS]
        self._client.subscribe([*topics, (f"{self._own}/#", 1)])
        self._client.publish(f"{self._own}/sync", "", qos=1)
        with self._lock:
            self._lock.wait_for(lambda: self._synced, self._timeout_s)

    def show(self) -> int:
        self._read_fleet()
        with self._lock:
            arms = self.view.arms()
        if not arms:
            print(f"no arm on the broker under {self._prefix}/", file=sys.stderr)
            return EXIT_INVALID
        rows = [("ARM", "ROBOT", "ONLINE", "MOVING", "FAULT")]
        for arm in arms:
            moving = "?" if arm.moving is None else ("yes" if arm.moving else "no")
            rows.append(
                (
                    arm.instance,
                    arm.robot or "?",
                    "online" if arm.online else "offline",
                    moving,
                    arm.fault or "-",
                )
            )
        widths = [max(len(row[i]) for row in rows) for i in range(4)]
        for row in rows:
            print("  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=False))
                  + "  " + row[4])  # fmt: skip
        return EXIT_OK

    def send(self, line: str, names: list[str]) -> int:
        self._read_fleet()
        with self._lock:
            targets = names or [arm.instance for arm in self.view.arms() if arm.online]
        if not targets:
            print(f"no arm online under {self._prefix}/", file=sys.stderr)
            return EXIT_INVALID
        try:
            return self._send_and_wait(line, targets)
        except KeyboardInterrupt:
            from halfstep.cli.send import may_move

            if not may_move(line.encode("utf-8", "replace")):
                note("interrupted")
                return EXIT_INTERRUPTED
            return self._stop_after_ctrl_c(targets)

    def _publish_line(self, line: str, targets: list[str]) -> None:
        from paho.mqtt.packettypes import PacketTypes
        from paho.mqtt.properties import Properties

        with self._lock:
            for name in targets:
                self._replies.pop(name, None)
        for name in targets:
            properties = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
            properties.ResponseTopic = f"{self._own}/reply"
            properties.CorrelationData = name.encode("utf-8")
            self._client.publish(
                f"{self._prefix}/{name}/command", line, self._link.settings.qos, False, properties
            )

    def _stop_after_ctrl_c(self, targets: list[str]) -> int:
        """Stop-all to the same arms, their replies awaited as long as a line's."""
        from halfstep.mqtt.discovery import STOP_ALL

        try:
            self._publish_line(STOP_ALL, targets)
            deadline = time.monotonic() + self._timeout_s
            with self._lock:
                self._lock.wait_for(
                    lambda: all(name in self._replies for name in targets),
                    max(0.0, deadline - time.monotonic()),
                )
                replies = {name: self._replies.get(name) for name in targets}
        except KeyboardInterrupt:
            note(f"interrupted twice; the stop-all {STOP_ALL} was sent, its replies not awaited")
            return EXIT_INTERRUPTED
        stopped = [name for name, reply in replies.items() if reply == "OK"]
        if len(stopped) == len(targets):
            note(f"interrupted; stop-all {STOP_ALL} sent: every motor of {len(targets)} arm(s) "
                 "stopped, their chains empty")  # fmt: skip
        else:
            failed = ", ".join(
                f"{name} ({reply or 'no reply'})" for name, reply in replies.items()
                if name not in stopped
            )  # fmt: skip
            note(f"interrupted; stop-all {STOP_ALL} sent; not confirmed by {failed}")
        return EXIT_INTERRUPTED

    def _send_and_wait(self, line: str, targets: list[str]) -> int:
        self._publish_line(line, targets)
        deadline = time.monotonic() + self._timeout_s
        printed: set[str] = set()
        waited = set(targets)
        status = EXIT_OK
        strangers_said = False
        while len(printed) < len(targets):
            with self._lock:
                # Only a reply of an arm still awaited wakes us: one that names
                # no such arm would otherwise spin this loop until the deadline.
                self._lock.wait_for(
                    lambda: (
                        bool((waited & set(self._replies)) - printed)
                        or time.monotonic() >= deadline
                    ),
                    max(0.0, deadline - time.monotonic()),
                )
                new = {n: r for n, r in self._replies.items() if n in waited and n not in printed}
                strangers = set(self._replies) - waited
            if strangers and not strangers_said:
                strangers_said = True
                note(
                    "a reply came whose correlation data names no arm asked "
                    f"({', '.join(repr(n) for n in sorted(strangers))}): is a broker bridge "
                    "between here and the arm dropping MQTT 5 properties? "
                    "(mosquitto: bridge_protocol_version mqttv50)"
                )
            for name, reply in new.items():
                print(f"{name}: {reply}", flush=True)
                printed.add(name)
                if reply.startswith("ERR"):
                    status = EXIT_INVALID
            if time.monotonic() >= deadline:
                break
        for name in targets:
            if name not in printed:
                print(f"{name}: no reply within {self._timeout_s:g} s", flush=True)
                status = EXIT_INVALID
        return status

    def forget(self, name: str) -> int:
        from halfstep.mqtt.discovery import config_topic
        from halfstep.mqtt.topics import Topics

        topics = Topics(self._prefix, name)
        # Every retained topic of the arm as the broker has it now.
        found: list[str] = []

        def collect(client: Any, userdata: Any, message: paho.MQTTMessage) -> None:
            with self._lock:
                if message.retain and message.payload:
                    found.append(message.topic)
                if message.topic == f"{self._own}/sync":
                    self._synced = True
                self._lock.notify_all()

        self._client.on_message = collect
        self._client.subscribe([(f"{topics.base}/#", 0), (f"{self._own}/#", 1)])
        self._client.publish(f"{self._own}/sync", "", qos=1)
        with self._lock:
            self._lock.wait_for(lambda: self._synced, self._timeout_s)
            cleared = sorted(set(found))
        cleared.append(config_topic(self._link.settings.discovery_prefix, name))
        for topic in cleared:
            info = self._client.publish(topic, b"", qos=1, retain=True)
            info.wait_for_publish(self._timeout_s)
        print(f"{name}: {len(cleared) - 1} retained topics cleared, and its Home Assistant device")
        return EXIT_OK
