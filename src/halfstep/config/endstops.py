"""The switches ``[motor.N] endstop`` names, as each robot driver reads them:
a position for ``sim``, an input line for ``gpio``, an MCU pin for
``klipper``, a board pin for ``avr`` (docs/configuration.md); and the check that the chosen robot
reads them at all.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

from halfstep.config import avr as avr_config
from halfstep.config.avr import AvrSettings
from halfstep.config.motors import ENDSTOP_GPIO_KEYS, MAX_POSITION
from halfstep.config.table import Table
from halfstep.errors import ConfigError, toml_value
from halfstep.protocol.arm import MotorSpec
from halfstep.protocol.model import Motor

if TYPE_CHECKING:
    from halfstep.config import Config


def check_endstops(config: Config) -> None:
    """Refuse endstops the chosen robot cannot read (``serve --robot`` may
    choose another than the file's: it calls this again)."""
    if not config.endstops:
        return
    where = config.source or "<config>"
    robot = config.robot
    motor, raw = next(iter(config.endstops.items()))
    if robot == "avr":
        avr = config.robot_settings.get("avr")
        for number in config.endstops:
            if not isinstance(avr, AvrSettings) or avr.switch(number) is None:
                raise ConfigError(
                    f"{where}: motor.{number.value}.endstop: "
                    f"{toml_value(config.endstops[number])} is no endstop the avr robot "
                    f"reads ({_ENDSTOP_MEANS['avr']})"
                )
        return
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
    "avr": 'for avr, the board\'s pin: its Arduino number (2, "D2", "A0") or port and bit '
    '("PE4"), with an [avr] table',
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
            settings["klipper"] = with_endstops(klipper, tables, ENDSTOP_GPIO_KEYS)
        except ConfigError:
            if robot == "klipper":
                raise
    avr = robot_settings.get("avr")
    if isinstance(avr, AvrSettings) and (
        robot == "avr" or all(isinstance(v, str) for v in raws.values())
    ):
        # The board's pins ("D2", "PE4"): checked whenever avr is the robot.
        try:
            settings["avr"] = avr_config.with_switches(avr, tables)
        except ConfigError:
            if robot == "avr":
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
