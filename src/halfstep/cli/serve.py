"""``halfstep serve``: the real-time backend (docs/server.md).

Start-up order: configuration, the step process (it builds and opens the
robot itself, then says its timing mode, lead and step-rate limit), the
step clock (the engine, in this process's event loop), TCP server, web panel
(unless ``--no-http``, docs/web.md), the MQTT bridge (with ``[mqtt]``,
docs/mqtt.md: it connects meanwhile, never holding the rest up); then one
start-up line. Shutdown on SIGINT or SIGTERM: every motor stops first, then
the bridge says ``offline`` and the servers close, then the step process
releases the robot and exits; exit status 0.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import logging
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from decimal import Decimal
from typing import TYPE_CHECKING

from halfstep import __version__
from halfstep.cli.common import (
    EXIT_OK,
    EXIT_USAGE,
    add_config_option,
    checked_port,
    subparser,
)
from halfstep.config import Config, RealtimeMode, check_endstops, host_name, load_config
from halfstep.config.table import values
from halfstep.errors import HalfstepError
from halfstep.logs import LogLevel, setup_logging
from halfstep.poses import PoseFile, poses_path
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import Command
from halfstep.protocol.replies import Error, Reply
from halfstep.realtime.child import RobotFactory
from halfstep.realtime.clock import StepClock
from halfstep.realtime.executor import Hello
from halfstep.realtime.process import RobotRecipe, StepProcess
from halfstep.robots.registry import ROBOT_NAMES
from halfstep.server.interfaces import bracketed
from halfstep.server.scheduler import Scheduler
from halfstep.server.security import Security, is_wildcard_host, machine_addresses, prepare
from halfstep.server.tcp import TcpServer

if TYPE_CHECKING:
    from halfstep.mqtt.serving import ServeBridge
    from halfstep.web import WebServer

log = logging.getLogger("halfstep.serve")


_DESCRIPTION = (
    "Run the real-time backend: one engine, any number of TCP clients, a "
    "step clock that times every half-step."
)


_EPILOG = """\
examples:
  halfstep serve                         simulated robot on 127.0.0.1:7600
  halfstep serve --port 7700 --log-level debug
  halfstep serve --config arm.toml       motors, robot and limits from a file

then open the web panel, http://127.0.0.1:7601/, or from another terminal:
  halfstep send 'C!W!0,L,D,40,1' 'I!!'
  printf 'C!W!0,L,D,40,1\\nI!!\\n' | halfstep send
  halfstep shell

remote clients ('halfstep docs server', "Security"):
  halfstep token new laptop --file tokens     prints the token once
  halfstep cert new --name arm.local          cert.pem and key.pem, self-signed
  halfstep serve --host 0.0.0.0 --tokens-file tokens --tls-cert cert.pem --tls-key key.pem

many arms on an MQTT broker ('halfstep docs mqtt'): an [mqtt] table in the
configuration bridges this arm to it (pip install 'halfstep[mqtt]'), then
  halfstep fleet                              every arm on the broker

Options given here win over the configuration file. SIGINT (Ctrl-C) and
SIGTERM stop every motor first, release the robot and exit with status 0.
A host other than loopback needs a token ([auth]), or --insecure; loopback
clients need none unless [auth] trust_loopback = false.
"""


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "serve", _DESCRIPTION, _EPILOG)
    parser.add_argument("--host", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="TCP port (default 7600; 0 picks a free one)")
    add_config_option(parser)
    parser.add_argument(
        "--robot", choices=ROBOT_NAMES, help="robot driver (default: the configuration's, sim)"
    )
    parser.add_argument(
        "--max-clients", type=int, metavar="N", help="connections served at once (default 256)"
    )
    parser.add_argument(
        "--http-port",
        type=int,
        metavar="P",
        help="web panel and WebSocket port, on --host (default 7601; 0 picks a free one)",
    )
    parser.add_argument(
        "--no-http", action="store_true", help="no web panel: serve the TCP port only"
    )
    parser.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="a host name the web panel answers to besides its own (repeatable); as [http] hosts",
    )
    parser.add_argument(
        "--realtime",
        choices=values(RealtimeMode),
        help="SCHED_FIFO for the step clock: if permitted (auto, default), required, or not",
    )
    # Gone: an older command line that still names it is told so, not "unrecognized".
    parser.add_argument("--step-clock", metavar="WHERE", help=argparse.SUPPRESS)
    parser.add_argument(
        "--tokens-file",
        metavar="FILE",
        help="the tokens clients off loopback must send ('halfstep token new'); as [auth] "
        "tokens_file",
    )
    parser.add_argument(
        "--tls-cert", metavar="PEM", help="serve TCP and the panel over TLS with this certificate"
    )
    parser.add_argument("--tls-key", metavar="PEM", help="the certificate's private key")
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="listen off loopback with no token, or use an MQTT broker off loopback with no TLS "
        "or credentials: anyone on the network can move the arm",
    )
    parser.add_argument(
        "--log-level",
        choices=values(LogLevel),
        default=LogLevel.INFO.value,
        help="log detail (default info)",
    )
    parser.set_defaults(handler=run_command)


def _settings(args: argparse.Namespace) -> Config:
    config = load_config(args.config)
    server = config.server
    if args.host is not None:
        server = replace(server, host=args.host)
    if args.port is not None:
        server = replace(server, port=checked_port("--port", args.port))
    if (args.tls_cert is None) != (args.tls_key is None):
        raise HalfstepError("--tls-cert and --tls-key go together: give both")
    if args.tls_cert is not None:
        server = replace(server, tls_cert=args.tls_cert, tls_key=args.tls_key)
    auth = config.auth
    if args.tokens_file is not None:
        auth = replace(auth, tokens_file=args.tokens_file)
    if args.max_clients is not None:
        if args.max_clients < 1:
            raise HalfstepError(f"--max-clients must be at least 1, got {args.max_clients}")
        server = replace(server, max_clients=args.max_clients)
    timing = config.timing
    if args.realtime is not None:
        timing = replace(timing, realtime=RealtimeMode(args.realtime))
    if args.step_clock is not None:
        raise HalfstepError(
            "--step-clock is gone: the robot driver always runs in a step process of its "
            "own (the step thread is gone since 0.2); remove the option"
        )
    robot = args.robot or config.robot
    http = config.http
    if args.http_port is not None:
        http = replace(http, port=checked_port("--http-port", args.http_port))
    if args.no_http:
        http = replace(http, enabled=False)
    if args.allow_host:
        names = []
        for given in args.allow_host:
            name = host_name(given)
            if name is None:
                raise HalfstepError(
                    f"--allow-host must be a host name or address such as arm.lab or "
                    f"192.168.1.20 (no scheme, no port), got {given!r}"
                )
            names.append(name)
        http = replace(http, hosts=(*http.hosts, *names))
    if http.enabled and http.port == server.port != 0:
        raise HalfstepError(
            f"the TCP server and the web panel cannot share port {server.port} "
            "(--port and --http-port, or [server] port and [http] port): give each its own, "
            "or turn the panel off with --no-http"
        )
    chosen = replace(config, server=server, timing=timing, robot=robot, http=http, auth=auth)
    check_endstops(chosen)  # --robot may choose a driver that cannot read them
    return chosen


@dataclass(frozen=True, slots=True)
class Hooks:
    """What a benchmark or a test may put into ``serve``, and nothing a user sets.

    ``run(argv, hooks)`` is ``halfstep serve ARGV`` with them (bench/realtime
    uses it, docs/performance.md):
    - ``robot``: builds the robot in the step process instead of the
      configured driver; picklable, called with the step process's clock, like
      ``RobotRecipe`` (the bench's robot that records every step);
    - ``entered``: told each line the TCP server hands the step clock, just
      before it goes in (the bench's time of a cancel's arrival).
    """

    robot: RobotFactory | None = None
    entered: Callable[[bytes | Overlong], None] | None = None


NO_HOOKS = Hooks()


def run(argv: Sequence[str], hooks: Hooks) -> int:
    """``halfstep serve ARGV`` with ``hooks``; an error is one line, as from ``halfstep``."""
    from halfstep.cli.main import build_parser

    args = build_parser("serve").parse_args(["serve", *argv])
    try:
        return run_command(args, hooks)
    except HalfstepError as error:
        print(f"halfstep: {error}", file=sys.stderr)
        return EXIT_USAGE


def run_command(args: argparse.Namespace, hooks: Hooks = NO_HOOKS) -> int:
    logs = setup_logging(LogLevel(args.log_level).number)
    try:
        return _run(args, hooks)
    finally:
        logs.close()


def _run(args: argparse.Namespace, hooks: Hooks) -> int:
    config = _settings(args)
    security = prepare(config, insecure=args.insecure)  # before the robot: a refusal moves nothing
    mqtt = _mqtt_bridge(config, insecure=args.insecure)
    robot = hooks.robot or RobotRecipe(config.robot, config.settings)
    executor = StepProcess(robot, config.timing)
    hello = executor.start()  # the robot's RobotError, if it would not open
    try:
        _check_intervals(config, hello)
        asyncio.run(_serve(config, executor, security, mqtt, hooks))
    finally:
        executor.halt("shutting down")  # a no-op once closed
    log.info("stopped")
    return EXIT_OK


def _check_intervals(config: Config, hello: Hello) -> None:
    """Refuse a motor that alone would step faster than the robot keeps up with."""
    for index, motor in enumerate(config.arm.motors):
        rate = 1_000_000_000 / motor.interval_ns(Decimal(1))
        if rate > hello.max_step_rate:
            raise HalfstepError(
                f"motor {index} ({motor.name}): an interval of {float(motor.interval):g} s "
                f"is {rate:,.0f} half-steps a second; the {hello.robot} robot's step clock "
                f"keeps up with {hello.max_step_rate:,} in all "
                '(halfstep docs server, "The step clock\'s limit")'
            )


_SHUTDOWN_SIGNALS = (signal.SIGINT, signal.SIGTERM)


async def _serve(
    config: Config,
    executor: StepProcess,
    security: Security,
    mqtt: ServeBridge | None = None,
    hooks: Hooks = NO_HOOKS,
) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    received: list[str] = []
    clock = StepClock(config.arm, executor, lead_ns=config.timing.lead_ns)

    def on_signal(name: str) -> None:
        if received:
            log.info("%s again: already shutting down", name)
            return
        received.append(name)
        # Motors first, before anything else happens.
        clock.halt(f"{name} received")
        stop.set()

    # Installed before anything listens, so a signal during start-up still
    # stops the motors first and shuts down cleanly.
    for sig in _SHUTDOWN_SIGNALS:
        loop.add_signal_handler(sig, on_signal, sig.name)
    try:
        clock.start()
        try:
            await _run_servers(config, clock, stop, security, mqtt, hooks=hooks)
        except HalfstepError:
            # Start-up failed (a port taken): no command was taken in, so no
            # motor moved, and the error is the one line to print. The step
            # clock's own "all motors stopped" would come first and mislead.
            with _quiet_step_clock():
                await clock.close("start-up failed")
            raise
        finally:
            await clock.close("shutting down")  # nothing more once closed
    finally:
        # The shutdown goes on after the loop (the step clock, the robot, the
        # interpreter's exit): another Ctrl-C must not cut it short with a
        # KeyboardInterrupt, or a default handler's exit status. SIG_IGN, not
        # a Python handler: the interpreter resets those while it exits.
        for sig in _SHUTDOWN_SIGNALS:
            loop.remove_signal_handler(sig)
            signal.signal(sig, signal.SIG_IGN)
    log.info("%s: every motor stopped, server closed", received[0] if received else "stop")


async def _run_servers(
    config: Config,
    clock: StepClock,
    stop: asyncio.Event,
    security: Security,
    mqtt: ServeBridge | None = None,
    *,
    hooks: Hooks = NO_HOOKS,
) -> None:
    backend: StepClock | _Noted = clock
    if hooks.entered is not None:
        backend = _Noted(clock, hooks.entered)
    # One queue of turns for the TCP port, /ws and the MQTT bridge's commands:
    # a lone line on any goes before the busy clients of all (docs/server.md,
    # section 4).
    scheduler = Scheduler()
    server = TcpServer(backend, config.server, security.auth, security.ssl, scheduler)
    try:
        await server.start()
    except OSError as error:
        raise _listen_error(config.server.host, config.server.port, error) from None
    try:
        web = await _start_web(config, clock, security, mqtt, scheduler)
    except BaseException:
        await server.close()
        raise
    host, port = server.address
    if mqtt is not None:
        # Returns at once; connects meanwhile.
        await mqtt.start(clock, (host, port), web, scheduler)
    # What start-up made (modules, the parser's tables, the panel's routes) is
    # never collected: the collector's full passes, which held every client's
    # reply for tens of milliseconds under load, look at what came since only.
    gc.freeze()
    log.info(
        "halfstep %s serving on %s, web panel %s (robot: %s; timing: %s; max %d clients%s)",
        __version__,
        *_where(host, port, web),
        config.robot,
        clock.describe(),
        config.server.max_clients,
        _auth_summary(security),
    )
    if config.homing.on_start:
        _home_on_start(clock)
    try:
        await stop.wait()
    finally:
        if mqtt is not None:
            await mqtt.close()  # first: no more commands come in over MQTT
        if web is not None:
            await web.close()
        await server.close()


def _home_on_start(clock: StepClock) -> None:
    """``[homing] on_start``: ``HOME`` once serving, its reply logged; clients
    meanwhile get ``ERR homing in progress`` for motion, and a stop cancels it."""
    log.info("homing every motor with a switch ([homing] on_start)")

    def done(reply: Reply) -> None:
        if isinstance(reply, Error):
            log.error("homing at start-up failed: %s", reply.message)
        else:
            log.info("homing at start-up: every motor with a switch is homed")

    answer = clock.submit("HOME")
    if isinstance(answer, asyncio.Future):
        answer.add_done_callback(lambda f: None if f.cancelled() else done(f.result()))
    else:
        done(answer)


class _Noted:
    """The step clock as the TCP server sees it, each line told to ``Hooks.entered`` first."""

    def __init__(self, clock: StepClock, entered: Callable[[bytes | Overlong], None]) -> None:
        self._clock = clock
        self._entered = entered

    def enter(
        self, line: bytes | str | Overlong
    ) -> tuple[Command | None, Reply | asyncio.Future[Reply]]:
        self._entered(line.encode() if isinstance(line, str) else line)
        return self._clock.enter(line)

    def flush(self) -> None:
        self._clock.flush()


def _mqtt_bridge(config: Config, *, insecure: bool) -> ServeBridge | None:
    """The MQTT bridge, its broker's settings checked before the robot opens."""
    if not config.mqtt.enabled:
        return None  # halfstep.mqtt and paho-mqtt are never imported
    from halfstep.mqtt.serving import ServeBridge

    return ServeBridge(config, insecure=insecure)


def _where(host: str, port: int, web: WebServer | None) -> tuple[str, str]:
    """The start-up line's TCP address and panel: ``[::]:7600`` for IPv6, and a wildcard
    host's real addresses (``0.0.0.0`` is no address to open), from the interfaces."""
    tcp = f"{bracketed(host)}:{port}"
    if not is_wildcard_host(host):
        return tcp, web.url if web is not None else "off"
    addresses = machine_addresses(host)
    every = f"(every interface: {', '.join(bracketed(a) for a in addresses)})"
    if web is None:
        return tcp, f"off {every}"
    return tcp, f"{web.url_for(addresses[0])} {every}"


@contextlib.contextmanager
def _quiet_step_clock() -> Iterator[None]:
    """No step-clock record below ERROR reaches the log meanwhile."""

    def keep(record: logging.LogRecord) -> bool:
        return record.levelno >= logging.ERROR or not record.name.startswith("halfstep.realtime")

    handlers = logging.getLogger().handlers
    for handler in handlers:
        handler.addFilter(keep)
    try:
        yield
    finally:
        for handler in handlers:
            handler.removeFilter(keep)


def _listen_error(host: str, port: int, error: OSError, what: str = "") -> HalfstepError:
    return HalfstepError(f"cannot listen on {host}:{port}{what}: {_reason(error)}")


def _auth_summary(security: Security) -> str:
    auth = security.auth
    tls = "; TLS" if security.ssl is not None else ""
    if not auth.required:
        return f"; no tokens{tls}"
    local = ", loopback trusted" if auth.trust_loopback else ""
    return f"; {len(auth.tokens)} token(s){local}{tls}"


async def _start_web(
    config: Config,
    clock: StepClock,
    security: Security,
    mqtt: ServeBridge | None = None,
    scheduler: Scheduler | None = None,
) -> WebServer | None:
    """The web panel on the TCP host (docs/web.md), unless it is off."""
    if not config.http.enabled:
        return None
    from halfstep.web import WebServer, make_app  # aiohttp is loaded only when the panel is on

    poses = PoseFile(poses_path(config.source))  # beside the configuration (docs/teach.md)
    fleet = mqtt.fleet_json if mqtt is not None else None  # the fleet page (docs/mqtt.md)
    app = make_app(
        clock,
        config.arm,
        config.http,
        config.server,
        poses,
        security=security,
        fleet=fleet,
        scheduler=scheduler,
    )
    web = WebServer(app)
    try:
        await web.start()
    except OSError as error:
        raise _listen_error(config.server.host, config.http.port, error, " (web panel)") from None
    return web


def _reason(error: OSError) -> str:
    """Why listening failed, in a few words."""
    if error.errno is not None and error.errno > 0:
        return os.strerror(error.errno).lower()
    # getaddrinfo's errors (socket.gaierror) carry negative EAI_* numbers,
    # which os.strerror does not know: its own text names the cause.
    return (error.strerror or str(error)).lower()
