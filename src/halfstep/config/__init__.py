"""The configuration file (docs/protocol.md, section 6; docs/configuration.md).

TOML, read with ``tomllib`` and every number taken as an exact decimal. A key
not given keeps its default; an unknown key or a bad value is a
``ConfigError`` naming the file, the key and the reason, before anything runs.
Each table is read through ``config.table.Table``, which words every fault.

This package is the configuration layer, below the robot drivers: the
drivers' own tables are read here too (``config/drivers.py`` lists them,
``config/gpio.py`` and ``config/klipper.py`` read them), and a driver imports
its settings type from here.

One module per table: ``motors.py`` (``[motor.N]`` and ``[homing]``),
``endstops.py`` (the switches each driver reads), ``server.py``, ``http.py``,
``auth.py``, ``timing.py``, ``mqtt.py``; this module reads the file and puts
them together in one ``Config``, and gives every name from one place.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from typing import TYPE_CHECKING, Any

from halfstep.config.auth import AUTH_KEYS, AuthSettings, read_auth
from halfstep.config.drivers import (
    DRIVER_TABLES,
    ROBOT_NAMES,
    SOFTWARE_MAX_STEP_RATE,
    max_step_rate,
    read_driver_settings,
)
from halfstep.config.endstops import check_endstops, switch_settings
from halfstep.config.http import HTTP_KEYS, HttpSettings, host_name, read_http
from halfstep.config.motors import (
    HOMING_TABLE_KEYS,
    MAX_ACCEL,
    MAX_HALFSTEPS_PER_DEGREE,
    MAX_HOME_PERIOD,
    MAX_INTERVAL,
    MAX_NAME_LENGTH,
    MAX_POSITION,
    MIN_INTERVAL,
    MOTOR_KEYS,
    HomingSettings,
    read_home_order,
    read_motor,
)
from halfstep.config.mqtt import (
    MqttSettings,
    default_instance,
    is_instance_name,
    is_topic_prefix,
    read_mqtt,
)
from halfstep.config.server import SERVER_KEYS, ServerSettings, read_server
from halfstep.config.table import Table
from halfstep.config.timing import RealtimeMode, TimingSettings, read_timing
from halfstep.errors import ConfigError
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.model import Motor

if TYPE_CHECKING:
    from halfstep.config.gpio import GpioSettings
    from halfstep.config.klipper import KlipperSettings

__all__ = [
    "DEFAULT_CONFIG",
    "MAX_ACCEL",
    "MAX_HALFSTEPS_PER_DEGREE",
    "MAX_HOME_PERIOD",
    "MAX_INTERVAL",
    "MAX_NAME_LENGTH",
    "MAX_POSITION",
    "MIN_INTERVAL",
    "AuthSettings",
    "Config",
    "HomingSettings",
    "HttpSettings",
    "MqttSettings",
    "RealtimeMode",
    "ServerSettings",
    "TimingSettings",
    "check_endstops",
    "default_instance",
    "host_name",
    "is_instance_name",
    "is_topic_prefix",
    "load_config",
    "parse_config",
    "switch_settings",
]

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


@dataclass(frozen=True, slots=True)
class Config:
    """Everything a configuration file decides."""

    arm: ArmSpec = DEFAULT_ARM
    robot: str = "sim"
    source: str | None = None
    server: ServerSettings = field(default_factory=ServerSettings)
    timing: TimingSettings = field(default_factory=TimingSettings)
    http: HttpSettings = field(default_factory=HttpSettings)
    auth: AuthSettings = field(default_factory=AuthSettings)
    mqtt: MqttSettings = field(default_factory=MqttSettings)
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
    homing: HomingSettings = field(default_factory=HomingSettings)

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
    for motor, table in top.motors("motor", MOTOR_KEYS):
        specs[motor] = read_motor(table, specs[motor])
        if "driver" in table:
            drivers[motor] = table.raw("driver")
        if "endstop" in table:
            endstops[motor] = table.raw("endstop")
            switch_tables[motor] = table
    homing_table = top.table("homing", HOMING_TABLE_KEYS)
    order = read_home_order(homing_table, specs)
    robot_settings = read_driver_settings(data, drivers, source, robot)
    robot_settings.update(switch_settings(switch_tables, specs, robot_settings, source, robot))
    base = Path(source).parent if source != "<config>" else Path()
    config = Config(
        ArmSpec(tuple(specs), order),
        robot,
        source,
        read_server(top.table("server", SERVER_KEYS), base),
        read_timing(top.table("timing", None)),
        http=read_http(top.table("http", HTTP_KEYS)),
        auth=read_auth(top.table("auth", AUTH_KEYS), base),
        mqtt=read_mqtt(top, base),
        robot_settings=robot_settings,
        max_step_rate=max_step_rate(robot, robot_settings.get(robot)),
        endstops=endstops,
        homing=HomingSettings(homing_table.flag("on_start", False)),
    )
    check_endstops(config)
    return config
