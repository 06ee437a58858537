"""The configuration file (docs/protocol.md, section 6; docs/configuration.md).

TOML, read with ``tomllib`` and every number taken as an exact decimal. A key
not given keeps its default; an unknown key or a bad value is a
``ConfigError`` naming the file, the key and the reason, before anything runs.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from decimal import Decimal
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

from halfstep.errors import ConfigError, toml_value
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec, MotorSpec
from halfstep.protocol.model import Motor

if TYPE_CHECKING:
    from halfstep.robots.gpio.settings import GpioSettings
    from halfstep.robots.klipper.settings import KlipperSettings

# Bounds on a motor's seconds per half-step at period 1: below a microsecond no
# software step clock keeps up; above an hour is surely a typo.
MIN_INTERVAL = Decimal("0.000001")
MAX_INTERVAL = Decimal(3600)
# More than this many half-steps per degree is no stepper we know of.
MAX_HALFSTEPS_PER_DEGREE = Decimal(1_000_000)
MAX_NAME_LENGTH = 40
_NAME = re.compile(rf"[\x21-\x7e](?:[\x20-\x7e]{{0,{MAX_NAME_LENGTH - 2}}}[\x21-\x7e])?")


_MOTOR_KEYS = ("name", "interval", "halfsteps_per_degree", "driver")
_TOP_KEYS = ("robot", "motor", "server", "timing", "http", "auth")  # and the drivers' tables
_REALTIME_MODES = ("auto", "fifo", "off")
STEP_CLOCKS = ("process",)
# An origin as browsers send it: scheme://host[:port], nothing after.
_ORIGIN = re.compile(r"https?://[^/?#\s@]+")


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
    driver's own. ``switch_interval_us`` and ``clock`` are kept so older
    files still load: the step thread they chose is gone (the engine runs in
    the server, the robot in the step process).
    """

    realtime: str = "auto"
    priority: int = 50
    spin_us: int = 60
    switch_interval_us: int = 100
    clock: str = "process"
    lead_ns: int = 0  # 0: the robot driver's own lead

    @property
    def lead_ms(self) -> Decimal:
        return Decimal(self.lead_ns) / 1_000_000


@dataclass(frozen=True, slots=True)
class HttpSettings:
    """``[http]``: the web panel and its WebSocket (docs/web.md).

    It listens on the ``[server]`` host. ``origins`` are the browser origins,
    besides the panel's own, whose pages may open the WebSocket.
    """

    enabled: bool = True
    port: int = 7601
    origins: tuple[str, ...] = ()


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
    # Each driver's settings by driver name, opaque here: the driver reads
    # and uses them (robots/registry.py).
    robot_settings: Mapping[str, object] = field(default_factory=dict)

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
    # Imported here: the robots package is not needed to start check or simulate.
    from halfstep.robots.registry import DRIVER_TABLES, ROBOT_NAMES, read_driver_settings

    known = (*_TOP_KEYS, *DRIVER_TABLES)
    for key in data:
        if key not in known:
            raise ConfigError(f"{source}: {key}: unknown key; known keys are {', '.join(known)}")
    robot = data.get("robot", "sim")
    if not isinstance(robot, str) or robot not in ROBOT_NAMES:
        raise ConfigError(
            f"{source}: robot: must be one of {', '.join(ROBOT_NAMES)}, got {toml_value(robot)}"
        )
    motors_data = data.get("motor", {})
    if not isinstance(motors_data, dict):
        raise ConfigError(f"{source}: motor: must be a table of [motor.N] tables")
    specs = list(DEFAULT_ARM.motors)
    drivers: dict[Motor, object] = {}
    for key, table in motors_data.items():
        if key not in {m.char for m in Motor}:
            raise ConfigError(f"{source}: motor.{key}: no such motor; motors are 0 to 5")
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: motor.{key}: must be a table")
        specs[int(key)] = _motor(table, specs[int(key)], f"{source}: motor.{key}")
        if "driver" in table:
            drivers[Motor(int(key))] = table["driver"]
    robot_settings = read_driver_settings(data, drivers, source, robot)
    server = _server(data.get("server", {}), f"{source}: server")
    timing = _timing(data.get("timing", {}), f"{source}: timing")
    http = _http(data.get("http", {}), f"{source}: http")
    base = Path(source).parent if source != "<config>" else Path()
    server = _tls_paths(server, base, f"{source}: server")
    auth = _auth(data.get("auth", {}), base, f"{source}: auth")
    return Config(
        ArmSpec(tuple(specs)),
        robot,
        source,
        server,
        timing,
        http=http,
        auth=auth,
        robot_settings=robot_settings,
    )


def _table(value: object, where: str, known: tuple[str, ...]) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: must be a table")
    for key in value:
        if key not in known:
            raise ConfigError(f"{where}.{key}: unknown key; known keys are {', '.join(known)}")
    return value


def _integer(
    table: Mapping[str, Any], key: str, default: int, where: str, *, low: int, high: int
) -> int:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where}.{key}: must be a whole number, got {toml_value(value)}")
    if not low <= value <= high:
        raise ConfigError(f"{where}.{key}: must be between {low} and {high}, got {value}")
    return value


def _server(value: object, where: str) -> ServerSettings:
    d = ServerSettings()
    table = _table(
        value, where, ("host", "port", "max_clients", "max_output_bytes", "tls_cert", "tls_key")
    )
    host = table.get("host", d.host)
    if not isinstance(host, str) or not host:
        raise ConfigError(f"{where}.host: must be a host name or address, got {toml_value(host)}")
    return ServerSettings(
        host,
        _integer(table, "port", d.port, where, low=0, high=65535),
        _integer(table, "max_clients", d.max_clients, where, low=1, high=100_000),
        _integer(table, "max_output_bytes", d.max_output_bytes, where, low=4096, high=1 << 30),
        _path(table, "tls_cert", where),
        _path(table, "tls_key", where),
    )


def _path(table: Mapping[str, Any], key: str, where: str) -> str | None:
    value = table.get(key)
    if value is not None and (not isinstance(value, str) or not value):
        raise ConfigError(f"{where}.{key}: must be a file name, got {value!r}")
    return value


def _relative(path: str | None, base: Path) -> str | None:
    return None if path is None else str(base / Path(path).expanduser())


def _tls_paths(server: ServerSettings, base: Path, where: str) -> ServerSettings:
    if (server.tls_cert is None) != (server.tls_key is None):
        raise ConfigError(f"{where}: tls_cert and tls_key go together: set both or neither")
    return replace(
        server, tls_cert=_relative(server.tls_cert, base), tls_key=_relative(server.tls_key, base)
    )


def _auth(value: object, base: Path, where: str) -> AuthSettings:
    d = AuthSettings()
    table = _table(
        value, where, ("tokens", "tokens_file", "trust_loopback", "insecure", "session_hours")
    )
    tokens = table.get("tokens", {})
    if not isinstance(tokens, dict) or not all(isinstance(v, str) for v in tokens.values()):
        raise ConfigError(
            f'{where}.tokens: must be a table of name = "<hash>" entries '
            "(halfstep token new NAME --hash-only prints one)"
        )
    flags = {}
    for key in ("trust_loopback", "insecure"):
        flag = table.get(key, getattr(d, key))
        if not isinstance(flag, bool):
            raise ConfigError(f"{where}.{key}: must be true or false, got {flag!r}")
        flags[key] = flag
    return AuthSettings(
        tuple(tokens.items()),
        _relative(_path(table, "tokens_file", where), base),
        flags["trust_loopback"],
        flags["insecure"],
        _integer(table, "session_hours", d.session_hours, where, low=1, high=24 * 366),
    )


def _timing(value: object, where: str) -> TimingSettings:
    d = TimingSettings()
    table = _table(
        value, where, ("realtime", "priority", "spin_us", "switch_interval_us", "clock", "lead_ms")
    )
    realtime = table.get("realtime", d.realtime)
    if realtime not in _REALTIME_MODES:
        raise ConfigError(
            f"{where}.realtime: must be one of {', '.join(_REALTIME_MODES)}, "
            f"got {toml_value(realtime)}"
        )
    clock = table.get("clock", d.clock)
    if clock == "thread":
        raise ConfigError(
            f"{where}.clock: the step thread is gone (since 0.2 the engine runs in the server "
            'and the motors in the step process): remove the key, or set it to "process"'
        )
    if clock not in STEP_CLOCKS:
        raise ConfigError(
            f"{where}.clock: must be one of {', '.join(STEP_CLOCKS)}, got {toml_value(clock)}"
        )
    lead_ms = table.get("lead_ms", Decimal(0))
    if isinstance(lead_ms, bool) or not isinstance(lead_ms, int | Decimal):
        raise ConfigError(
            f"{where}.lead_ms: must be a number of milliseconds, got {toml_value(lead_ms)}"
        )
    if not 0 <= lead_ms <= 1000:
        raise ConfigError(f"{where}.lead_ms: must be between 0 and 1000, got {lead_ms}")
    return TimingSettings(
        realtime,
        _integer(table, "priority", d.priority, where, low=1, high=99),
        _integer(table, "spin_us", d.spin_us, where, low=0, high=10_000),
        _integer(table, "switch_interval_us", d.switch_interval_us, where, low=10, high=5000),
        clock,
        int(Decimal(lead_ms) * 1_000_000),
    )


def _http(value: object, where: str) -> HttpSettings:
    d = HttpSettings()
    table = _table(value, where, ("enabled", "port", "origins"))
    enabled = table.get("enabled", d.enabled)
    if not isinstance(enabled, bool):
        raise ConfigError(f"{where}.enabled: must be true or false, got {toml_value(enabled)}")
    origins = table.get("origins", list(d.origins))
    if not isinstance(origins, list):
        raise ConfigError(f"{where}.origins: must be a list of origins, got {toml_value(origins)}")
    for origin in origins:
        if not isinstance(origin, str) or not _ORIGIN.fullmatch(origin):
            raise ConfigError(
                f'{where}.origins: each must be an origin such as "http://arm.local:7601" '
                f"(scheme://host[:port], no path), got {toml_value(origin)}"
            )
    return HttpSettings(
        enabled,
        _integer(table, "port", d.port, where, low=0, high=65535),
        tuple(origin.lower() for origin in origins),
    )


def _motor(table: Mapping[str, Any], default: MotorSpec, where: str) -> MotorSpec:
    for key in table:
        if key not in _MOTOR_KEYS:
            raise ConfigError(
                f"{where}.{key}: unknown key; known keys are {', '.join(_MOTOR_KEYS)}"
            )
    name = table.get("name", default.name)
    # Names appear inside reply lines (error messages): printable ASCII only,
    # so a name can never break the one-line-per-reply rule.
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ConfigError(
            f"{where}.name: must be 1 to {MAX_NAME_LENGTH} printable ASCII characters "
            f"with no space at either end, got {toml_value(name)}"
        )
    interval = default.interval
    if "interval" in table:
        value = _number(table["interval"], f"{where}.interval", "seconds per half-step")
        if not MIN_INTERVAL <= value <= MAX_INTERVAL:
            raise ConfigError(
                f"{where}.interval: must be between {MIN_INTERVAL} and {MAX_INTERVAL} "
                f"seconds, got {value}"
            )
        interval = Fraction(value)
    scale = default.halfsteps_per_degree
    if "halfsteps_per_degree" in table:
        value = _number(
            table["halfsteps_per_degree"], f"{where}.halfsteps_per_degree", "half-steps"
        )
        if not 0 <= value <= MAX_HALFSTEPS_PER_DEGREE:
            raise ConfigError(
                f"{where}.halfsteps_per_degree: must be between 0 (no degree scale) and "
                f"{MAX_HALFSTEPS_PER_DEGREE}, got {value}"
            )
        scale = Fraction(value)
    return MotorSpec(name, interval, scale)


def _number(value: object, where: str, what: str) -> Decimal:
    if isinstance(value, bool) or not isinstance(value, int | Decimal):
        raise ConfigError(f"{where}: must be a number ({what}), got {toml_value(value)}")
    number = Decimal(value)
    if not number.is_finite():
        raise ConfigError(f"{where}: must be a finite number, got {value}")
    return number
