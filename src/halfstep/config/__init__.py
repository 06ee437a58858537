"""The configuration file (docs/protocol.md, section 6; docs/configuration.md).

TOML, read with ``tomllib`` and every number taken as an exact decimal. A key
not given keeps its default; an unknown key or a bad value is a
``ConfigError`` naming the file, the key and the reason, before anything runs.
Each table is read through ``config.table.Table``, which words every fault.

This package is the configuration layer, below the robot drivers: the
drivers' own tables are read here too (``config/drivers.py`` lists them,
``config/gpio.py`` and ``config/klipper.py`` read them), and a driver imports
its settings type from here.
"""

from __future__ import annotations

import enum
import ipaddress
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from decimal import Decimal
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

from halfstep.config.drivers import (
    DRIVER_TABLES,
    ROBOT_NAMES,
    SOFTWARE_MAX_STEP_RATE,
    max_step_rate,
    read_driver_settings,
)
from halfstep.config.table import Table
from halfstep.errors import ConfigError, toml_value
from halfstep.protocol.arm import (
    DEFAULT_ARM,
    DEFAULT_HOME_BACKOFF,
    DEFAULT_HOME_PERIOD,
    ArmSpec,
    HomeSpec,
    MotorSpec,
)
from halfstep.protocol.model import Motor

if TYPE_CHECKING:
    from halfstep.config.gpio import GpioSettings
    from halfstep.config.klipper import KlipperSettings

# Bounds on a motor's seconds per half-step at period 1: below a microsecond no
# software step clock keeps up; above an hour is surely a typo.
MIN_INTERVAL = Decimal("0.000001")
MAX_INTERVAL = Decimal(3600)
# More than this many half-steps per degree is no stepper we know of.
MAX_HALFSTEPS_PER_DEGREE = Decimal(1_000_000)
MAX_NAME_LENGTH = 40
_NAME = re.compile(rf"[\x21-\x7e](?:[\x20-\x7e]{{0,{MAX_NAME_LENGTH - 2}}}[\x21-\x7e])?")


_MOTOR_KEYS = (
    "name",
    "interval",
    "halfsteps_per_degree",
    "driver",
    "min",
    "max",
    "limits",
    "home_position",
    "accel",
    "endstop",
    "home",
    "home_period",
    "home_backoff",
    "home_travel",
    "endstop_pull",
    "endstop_active",
    "endstop_debounce_us",
)
# Half-steps per second squared an accel may be: a million times what a
# 28BYJ-48 takes; above it is surely a typo (and 0 means no ramps).
MAX_ACCEL = Decimal(1_000_000_000)
# The keys that need an endstop: without one, a motor has nothing to home on.
_HOMING_KEYS = ("home", "home_period", "home_backoff", "home_travel")
_ENDSTOP_GPIO_KEYS = ("endstop_pull", "endstop_active", "endstop_debounce_us")
_HOMING_TABLE_KEYS = ("home_order", "on_start")
# The slowest seek a configuration may ask: a period of 1000 is a half-step a
# second on the default motor.
MAX_HOME_PERIOD = 1000
# Positions (half-steps) a soft limit or home position may be: far beyond any arm.
MAX_POSITION = 10**12
_TOP_KEYS = (
    "robot",
    "motor",
    "homing",
    "server",
    "timing",
    "http",
    "auth",
    "mqtt",
)  # and the drivers'
_MQTT_KEYS = (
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
_SERVER_KEYS = ("host", "port", "max_clients", "max_output_bytes", "tls_cert", "tls_key")
_TIMING_KEYS = ("realtime", "priority", "spin_us", "lead_ms")
# Keys older files may still hold, and what to do about them.
_REMOVED_TIMING_KEYS = {
    "clock": "no longer a setting: the robot driver always runs in a step process of "
    "its own (the step thread is gone since 0.2); remove the key",
    "switch_interval_us": "no longer a setting: it tuned the step thread, which is "
    "gone since 0.2; remove the key",
}
_HTTP_KEYS = ("enabled", "port", "origins", "hosts")
_AUTH_KEYS = ("tokens", "tokens_file", "trust_loopback", "insecure", "session_hours")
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


# An origin as browsers send it: scheme://host[:port], nothing after.
_ORIGIN = re.compile(r"https?://[^/?#\s@]+")
# The names ``[http] hosts`` and ``--allow-host`` may give.
_HOST_NAME = re.compile(
    r"[A-Za-z0-9]([A-Za-z0-9-]*[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]*[A-Za-z0-9])?)*\.?"
)


class RealtimeMode(enum.StrEnum):
    """``[timing] realtime`` and ``serve --realtime``: SCHED_FIFO for the step process."""

    AUTO = "auto"  # if permitted
    FIFO = "fifo"  # required
    OFF = "off"


@dataclass(frozen=True, slots=True)
class ServerSettings:
    """``[server]``: where ``halfstep serve`` listens and how it bounds clients."""

    host: str = "127.0.0.1"
    port: int = 7600
    # Enough for a lab full of frontends; each client costs a few KiB.
    max_clients: int = 256
    # Unread replies a client may leave queued before it is dropped: about
    # 4,000 counter replies, far more than a frontend that reads ever has.
    max_output_bytes: int = 256 * 1024
    # PEM files: with both, TCP and the web panel are served over TLS.
    tls_cert: str | None = None
    tls_key: str | None = None


@dataclass(frozen=True, slots=True)
class TimingSettings:
    """``[timing]``: how the step clock keeps time (docs/server.md, "Timing").

    ``realtime`` is ``auto`` (SCHED_FIFO if permitted), ``fifo`` (required) or
    ``off``. ``spin_us`` is how long before a due step the step process
    stops sleeping and spins: small, because a FIFO thread that spins most of
    a CPU is throttled by the kernel. ``lead_ns`` (``lead_ms`` in the file)
    raises the time commands take effect after they arrive above the robot
    driver's own.
    """

    realtime: RealtimeMode = RealtimeMode.AUTO
    priority: int = 50
    spin_us: int = 60
    lead_ns: int = 0  # 0: the robot driver's own lead

    @property
    def lead_ms(self) -> Decimal:
        return Decimal(self.lead_ns) / 1_000_000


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


@dataclass(frozen=True, slots=True)
class AuthSettings:
    """``[auth]``: who may connect (docs/server.md, "Security").

    ``tokens`` are inline ``name = "<hash>"`` entries, ``tokens_file`` a file
    of ``NAME HASH`` lines (``halfstep token new`` writes it), a path relative
    to the configuration file. ``insecure`` allows a non-loopback host with
    no token. ``session_hours`` is how long a web panel login lasts.
    """

    tokens: tuple[tuple[str, str], ...] = ()
    tokens_file: str | None = None
    trust_loopback: bool = True
    insecure: bool = False
    session_hours: int = 12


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


@dataclass(frozen=True, slots=True)
class HomingSettings:
    """``[homing]`` besides ``home_order`` (which the arm holds): ``on_start``
    makes ``serve`` home every motor with a switch once it listens."""

    on_start: bool = False


@dataclass(frozen=True, slots=True)
class Config:
    """Everything a configuration file decides."""

    arm: ArmSpec = DEFAULT_ARM
    robot: str = "sim"
    source: str | None = None
    server: ServerSettings = ServerSettings()
    timing: TimingSettings = TimingSettings()
    http: HttpSettings = HttpSettings()
    auth: AuthSettings = AuthSettings()
    mqtt: MqttSettings = MqttSettings()
    # Each driver's settings by driver name (config/drivers.py reads them,
    # robots/registry.py builds the driver with them).
    robot_settings: Mapping[str, object] = field(default_factory=dict)
    # The chosen driver's step-rate limit, from its settings: ``simulate``
    # refuses what ``serve`` would, with no robot built.
    max_step_rate: int = SOFTWARE_MAX_STEP_RATE
    # Each ``[motor.N] endstop`` as the file gives it: for ``sim`` the
    # switch's position, for ``gpio`` its input line, for ``klipper`` its MCU
    # pin (check_endstops).
    endstops: Mapping[Motor, object] = field(default_factory=dict)
    homing: HomingSettings = HomingSettings()

    @property
    def settings(self) -> object | None:
        """The chosen robot driver's settings, if it has any."""
        return self.robot_settings.get(self.robot)

    @property
    def gpio(self) -> GpioSettings | None:
        return self.robot_settings.get("gpio")  # type: ignore[return-value]

    @property
    def klipper(self) -> KlipperSettings | None:
        return self.robot_settings.get("klipper")  # type: ignore[return-value]


DEFAULT_CONFIG = Config()


def load_config(path: str | Path | None) -> Config:
    """Read ``path``; ``None`` gives the defaults."""
    if path is None:
        return DEFAULT_CONFIG
    import tomllib  # only with a file: the defaults start faster without it

    name = str(path)
    try:
        with open(path, "rb") as file:
            data = tomllib.load(file, parse_float=Decimal)
    except OSError as error:
        raise ConfigError(f"{name}: cannot read it: {error.strerror or error}") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{name}: not valid TOML: {error}") from None
    except UnicodeDecodeError as error:  # tomllib decodes the bytes itself
        raise ConfigError(
            f"{name}: not valid TOML: not UTF-8 text (byte {error.start + 1})"
        ) from None
    return parse_config(data, name)


def parse_config(data: Mapping[str, Any], source: str = "<config>") -> Config:
    """Check and convert already-parsed TOML data."""
    top = Table(source, "", data, (*_TOP_KEYS, *DRIVER_TABLES))
    robot = top.one_of("robot", ROBOT_NAMES, "sim")
    specs = list(DEFAULT_ARM.motors)
    drivers: dict[Motor, object] = {}
    endstops: dict[Motor, object] = {}
    switch_tables: dict[Motor, Table] = {}
    for motor, table in top.motors("motor", _MOTOR_KEYS):
        specs[motor] = _motor(table, specs[motor])
        if "driver" in table:
            drivers[motor] = table.raw("driver")
        if "endstop" in table:
            endstops[motor] = table.raw("endstop")
            switch_tables[motor] = table
    homing_table = top.table("homing", _HOMING_TABLE_KEYS)
    order = _home_order(homing_table, specs)
    robot_settings = read_driver_settings(data, drivers, source, robot)
    robot_settings.update(switch_settings(switch_tables, specs, robot_settings, source, robot))
    base = Path(source).parent if source != "<config>" else Path()
    config = Config(
        ArmSpec(tuple(specs), order),
        robot,
        source,
        _server(top.table("server", _SERVER_KEYS), base),
        _timing(top.table("timing", None)),
        http=_http(top.table("http", _HTTP_KEYS)),
        auth=_auth(top.table("auth", _AUTH_KEYS), base),
        mqtt=_mqtt(top, base),
        robot_settings=robot_settings,
        max_step_rate=max_step_rate(robot, robot_settings.get(robot)),
        endstops=endstops,
        homing=HomingSettings(homing_table.flag("on_start", False)),
    )
    check_endstops(config)
    return config


def check_endstops(config: Config) -> None:
    """Refuse endstops the chosen robot cannot read (``serve --robot`` may
    choose another than the file's: it calls this again)."""
    if not config.endstops:
        return
    where = config.source or "<config>"
    robot = config.robot
    motor, raw = next(iter(config.endstops.items()))
    if robot == "avr":
        raise ConfigError(
            f"{where}: motor.{motor.value}.endstop: homing on switches is not supported "
            f"yet with the {robot} robot (its firmware has no switch input yet); remove the "
            "endstop keys, and mark motors homed with HOME HERE"
        )
    if robot == "klipper":
        settings = config.klipper
        for number in config.endstops:
            wired = None if settings is None else settings.motor(number)
            if wired is None or wired.endstop is None:
                raise ConfigError(
                    f"{where}: motor.{number.value}.endstop: "
                    f"{toml_value(config.endstops[number])} is no endstop the klipper robot "
                    f"reads ({_ENDSTOP_MEANS['klipper']})"
                )
        return
    if robot == "sim" and robot not in config.robot_settings:
        raise ConfigError(
            f"{where}: motor.{motor.value}.endstop: {toml_value(raw)} is no endstop "
            f"the {robot} robot reads ({_ENDSTOP_MEANS.get(robot, 'none')})"
        )


_ENDSTOP_MEANS = {
    "sim": "for sim, the switch's position: a whole number of half-steps",
    "gpio": 'for gpio, an input line: a line offset or a name such as "GPIO17"',
    "klipper": "for klipper, the MCU's pin in Klipper's notation, such as \"^!PE4\", on a "
    "motor with a [klipper.motor.N] table",
}


def switch_settings(
    tables: Mapping[Motor, Table],
    specs: list[MotorSpec],
    robot_settings: Mapping[str, object],
    source: str,
    robot: str = "sim",
) -> dict[str, object]:
    """The switches each driver reads: ``sim``'s if every endstop given is a
    position (an integer; otherwise ``sim`` has none, and ``check_endstops``
    refuses it if it is chosen), ``gpio``'s input lines when it is the robot
    (its settings with their ``switches``, config/gpio.py)."""
    if not tables:
        return {}
    from halfstep.config.gpio import GpioSettings, switch_options, with_switches
    from halfstep.config.sim import SimSettings, SimSwitch

    settings: dict[str, object] = {}
    gpio = robot_settings.get("gpio")
    raws = {motor: table.raw("endstop") for motor, table in tables.items()}
    if isinstance(gpio, GpioSettings):
        settings["gpio"] = with_switches(gpio, tables, source)
    elif robot != "klipper":
        for table in tables.values():
            switch_options(table)
    klipper = robot_settings.get("klipper")
    if klipper is not None and (
        robot == "klipper" or all(isinstance(v, str) for v in raws.values())
    ):
        # The MCU's pins ("^!PE4"): checked whenever klipper is the robot, and
        # read for it whenever every endstop is a pin (``serve --robot``).
        from halfstep.config.klipper import KlipperSettings, with_endstops

        assert isinstance(klipper, KlipperSettings)
        try:
            settings["klipper"] = with_endstops(klipper, tables, _ENDSTOP_GPIO_KEYS)
        except ConfigError:
            if robot == "klipper":
                raise
    if all(isinstance(v, int) and not isinstance(v, bool) for v in raws.values()):
        switches: list[SimSwitch | None] = [None] * len(specs)
        for motor, table in tables.items():
            home = specs[motor].home
            assert home is not None
            position = table.integer(
                "endstop", 0, low=-MAX_POSITION, high=MAX_POSITION, unit="half-steps (a position)"
            )
            switches[motor] = SimSwitch(position, home.direction)
        settings["sim"] = SimSettings(tuple(switches))
    return settings


def _server(table: Table, base: Path) -> ServerSettings:
    d = ServerSettings()
    server = ServerSettings(
        table.text("host", d.host, what="a host name or address"),
        table.integer("port", d.port, low=0, high=65535),
        table.integer("max_clients", d.max_clients, low=1, high=100_000),
        table.integer("max_output_bytes", d.max_output_bytes, low=4096, high=1 << 30),
        table.path("tls_cert", base),
        table.path("tls_key", base),
    )
    if (server.tls_cert is None) != (server.tls_key is None):
        raise table.error(None, "tls_cert and tls_key go together: set both or neither")
    return server


def _auth(table: Table, base: Path) -> AuthSettings:
    d = AuthSettings()
    # Names are the user's own: a free-form table, not one of known keys.
    tokens = table.raw("tokens", {})
    if not isinstance(tokens, dict) or not all(isinstance(v, str) for v in tokens.values()):
        raise table.error(
            "tokens",
            'must be a table of name = "<hash>" entries '
            "(halfstep token new NAME --hash-only prints one)",
        )
    return AuthSettings(
        tuple(tokens.items()),
        table.path("tokens_file", base),
        table.flag("trust_loopback", d.trust_loopback),
        table.flag("insecure", d.insecure),
        table.integer("session_hours", d.session_hours, low=1, high=24 * 366),
    )


def _mqtt(top: Table, base: Path) -> MqttSettings:
    if "mqtt" not in top:
        return MqttSettings()
    table = top.table("mqtt", _MQTT_KEYS)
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


def _timing(table: Table) -> TimingSettings:
    d = TimingSettings()
    for key, why in _REMOVED_TIMING_KEYS.items():
        if key in table:
            raise table.error(key, why)
    table.known_keys(_TIMING_KEYS)
    lead_ms = table.number("lead_ms", 0, low=0, high=1000, unit="milliseconds")
    return TimingSettings(
        table.choice("realtime", RealtimeMode, d.realtime),
        table.integer("priority", d.priority, low=1, high=99),
        table.integer("spin_us", d.spin_us, low=0, high=10_000),
        int(lead_ms * 1_000_000),
    )


def host_name(text: str) -> str | None:
    """A name given by ``[http] hosts`` or ``--allow-host``, normalised; ``None`` if none."""
    if _HOST_NAME.fullmatch(text):
        return text.lower().rstrip(".")
    try:
        return str(ipaddress.ip_address(text.removeprefix("[").removesuffix("]")))
    except ValueError:
        return None


def _http(table: Table) -> HttpSettings:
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


def _motor(table: Table, default: MotorSpec) -> MotorSpec:
    # Names appear inside reply lines (error messages): printable ASCII only,
    # so a name can never break the one-line-per-reply rule.
    name = table.text(
        "name",
        default.name,
        what=f"1 to {MAX_NAME_LENGTH} printable ASCII characters with no space at either end",
        pattern=_NAME,
    )
    interval = default.interval
    if "interval" in table:
        seconds = table.number(
            "interval", 0, low=MIN_INTERVAL, high=MAX_INTERVAL, unit="seconds per half-step"
        )
        interval = Fraction(seconds)
    scale = default.halfsteps_per_degree
    if "halfsteps_per_degree" in table:
        halfsteps = table.number(
            "halfsteps_per_degree",
            0,
            low=0,
            high=MAX_HALFSTEPS_PER_DEGREE,
            unit="half-steps per degree (0: no degree scale)",
        )
        scale = Fraction(halfsteps)
    unit = "half-steps (a position)"
    low = table.integer("min", 0, low=-MAX_POSITION, high=MAX_POSITION, unit=unit)
    high = table.integer("max", 0, low=-MAX_POSITION, high=MAX_POSITION, unit=unit)
    lowest = low if "min" in table else None
    highest = high if "max" in table else None
    if lowest is not None and highest is not None and lowest > highest:
        raise table.error("min", f"must not be above max ({highest}), got {lowest}")
    limits = table.one_of("limits", ("homed", "always"), "homed")
    home = table.integer("home_position", 0, low=-MAX_POSITION, high=MAX_POSITION, unit=unit)
    if (lowest is not None and home < lowest) or (highest is not None and home > highest):
        given = "" if "home_position" in table else " (the default)"
        raise table.error(
            "home_position", f"must be within min and max (HOME HERE sets it), got {home}{given}"
        )
    accel = table.number(
        "accel", 0, low=0, high=MAX_ACCEL, unit="half-steps per second squared (0: no ramps)"
    )
    ramp = Fraction(accel) if accel > 0 else None
    spec = _home_spec(table, lowest, highest)
    return MotorSpec(name, interval, scale, lowest, highest, limits == "always", home, ramp, spec)


def _home_spec(table: Table, lowest: int | None, highest: int | None) -> HomeSpec | None:
    """``endstop``, ``home``, ``home_period``, ``home_backoff``, ``home_travel``."""
    if "endstop" not in table:
        for key in (*_HOMING_KEYS, *_ENDSTOP_GPIO_KEYS):
            if key in table:
                raise table.error(key, "needs an endstop (the switch to home on) in this table")
        return None
    raw = table.raw("endstop")
    if isinstance(raw, bool) or not isinstance(raw, int | str) or raw == "":
        raise table.error(
            "endstop",
            "must be the switch: for the sim robot its position (a whole number of "
            'half-steps), for gpio its input line (an offset or a name such as "GPIO17"), '
            f'for klipper its MCU pin (such as "^!PE4"), got {toml_value(raw)}',
        )
    table.require("home", 'the direction to seek the switch: "L" or "R"')
    direction = -1 if table.one_of("home", ("L", "R"), "L") == "L" else 1
    period = table.number(
        "home_period", DEFAULT_HOME_PERIOD, low=1, high=MAX_HOME_PERIOD, unit="periods"
    )
    backoff = table.integer(
        "home_backoff", DEFAULT_HOME_BACKOFF, low=1, high=1_000_000, unit="half-steps"
    )
    travel: int | None = None
    if lowest is not None and highest is not None:
        travel = highest - lowest + backoff  # the whole range, and a margin
    if "home_travel" in table:
        travel = table.integer("home_travel", 0, low=1, high=MAX_POSITION, unit="half-steps")
    return HomeSpec(direction, period, backoff, travel)


def _home_order(table: Table, specs: list[MotorSpec]) -> tuple[tuple[Motor, ...], ...]:
    """``[homing] home_order``: groups of motor numbers, each motor with a switch once."""
    if "home_order" not in table:
        return ()
    what = "a list of groups of motor numbers, such as [[1, 2], [0], [3, 4, 5]]"
    groups = table.array("home_order", (), what=what)
    seen: list[Motor] = []
    order: list[tuple[Motor, ...]] = []
    for group in groups:
        if not isinstance(group, list) or not group:
            raise table.error("home_order", f"must be {what}, got {toml_value(group)} in it")
        motors: list[Motor] = []
        for number in group:
            if isinstance(number, bool) or not isinstance(number, int) or not 0 <= number <= 5:
                raise table.error(
                    "home_order", f"motors are 0 to 5, got {toml_value(number)} in it"
                )
            motor = Motor(number)
            if motor in seen:
                raise table.error("home_order", f"names motor {number} twice")
            if specs[motor].home is None:
                raise table.error(
                    "home_order", f"names motor {number}, which has no endstop to home on"
                )
            seen.append(motor)
            motors.append(motor)
        order.append(tuple(motors))
    missing = [m for m, spec in enumerate(specs) if spec.home is not None and Motor(m) not in seen]
    if missing:
        raise table.error(
            "home_order",
            f"leaves out motor {missing[0]}, which has an endstop: name every such motor once",
        )
    return tuple(order)
