"""The GPIO robot's configuration: ``[gpio]`` and ``[motor.N.driver]`` (docs/hardware.md).

Plain data, checked here so every mistake is found at start-up with the file,
the key and the reason, before any line is requested. Pins are line offsets
on the chip (on a Raspberry Pi, the BCM GPIO numbers) or line names
(``"GPIO17"``).
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping
from dataclasses import dataclass

from halfstep.config.table import Table
from halfstep.errors import ConfigError, toml_value
from halfstep.protocol.model import Motor

Pin = int | str


class DriverKind(enum.StrEnum):
    """``[motor.N.driver] kind``: how a motor is wired."""

    ULN2003 = "uln2003"
    STEPDIR = "stepdir"
    NONE = "none"


class CoilMode(enum.StrEnum):
    """``[motor.N.driver] mode`` of a ULN2003 motor."""

    HALF = "half"  # 8 phases
    FULL = "full"  # 4 phases, two coils on


_DRIVER_KEYS = {
    DriverKind.NONE: ("kind",),
    DriverKind.ULN2003: ("kind", "pins", "mode"),
    DriverKind.STEPDIR: (
        "kind",
        "step",
        "dir",
        "enable",
        "pulse_us",
        "invert_step",
        "invert_dir",
        "invert_enable",
    ),
}
_GPIO_KEYS = ("chip", "release_when_idle", "consumer")

# A STEP pulse longer than this would eat most of a 1 ms step budget.
MAX_PULSE_US = 100
# Far more lines than any GPIO chip has: a larger offset is a typo.
MAX_LINE_OFFSET = 1023


@dataclass(frozen=True, slots=True)
class Uln2003:
    """Four coil pins (IN1..IN4) through a ULN2003 board, e.g. a 28BYJ-48."""

    pins: tuple[Pin, Pin, Pin, Pin]
    mode: CoilMode = CoilMode.HALF

    @property
    def all_pins(self) -> tuple[Pin, ...]:
        return self.pins

    def roles(self) -> tuple[str, ...]:
        return ("IN1", "IN2", "IN3", "IN4")


@dataclass(frozen=True, slots=True)
class StepDir:
    """STEP, DIR and optional ENABLE pins: A4988, DRV8825, TMC-class drivers."""

    step: Pin
    dir: Pin
    enable: Pin | None = None
    pulse_us: int = 5
    invert_step: bool = False
    invert_dir: bool = False
    invert_enable: bool = True  # A4988/DRV8825 ENABLE is active low

    @property
    def all_pins(self) -> tuple[Pin, ...]:
        return (self.step, self.dir) if self.enable is None else (self.step, self.dir, self.enable)

    def roles(self) -> tuple[str, ...]:
        return ("STEP", "DIR") if self.enable is None else ("STEP", "DIR", "ENABLE")


@dataclass(frozen=True, slots=True)
class NotWired:
    """``kind = "none"``: the motor is counted but drives nothing."""

    @property
    def all_pins(self) -> tuple[Pin, ...]:
        return ()

    def roles(self) -> tuple[str, ...]:
        return ()


Driver = Uln2003 | StepDir | NotWired


class Pull(enum.StrEnum):
    """``[motor.N] endstop_pull``: the bias of a switch's input line."""

    UP = "up"
    DOWN = "down"
    NONE = "none"


class Level(enum.StrEnum):
    """``[motor.N] endstop_active``: the level at which a switch is pressed."""

    LOW = "low"
    HIGH = "high"


# The longest debounce the kernel is asked for: a tenth of a second.
MAX_DEBOUNCE_US = 100_000


@dataclass(frozen=True, slots=True)
class SwitchInput:
    """A homing switch on an input line (``[motor.N] endstop`` with robot = "gpio").

    The default suits a switch between the line and ground with the pull-up
    on: pressed reads low (``active = low``). A normally-closed switch to
    ground reads low until it opens: ``active = high``.
    """

    pin: Pin
    pull: Pull = Pull.UP
    active: Level = Level.LOW
    debounce_us: int = 0


@dataclass(frozen=True, slots=True)
class GpioSettings:
    chip: str = "/dev/gpiochip0"  # a path, a name (gpiochip0) or a label (pinctrl-rp1)
    release_when_idle: bool = True
    consumer: str = "halfstep"
    drivers: tuple[Driver, ...] = ()  # one per motor when robot = "gpio"
    switches: tuple[SwitchInput | None, ...] = ()  # by motor; () or None: none


def switch_options(table: Table) -> tuple[Pull, Level, int]:
    """``endstop_pull``, ``endstop_active``, ``endstop_debounce_us`` of a [motor.N]
    table, checked whatever the robot (a typo is found early)."""
    return (
        table.choice("endstop_pull", Pull, Pull.UP),
        table.choice("endstop_active", Level, Level.LOW),
        table.integer("endstop_debounce_us", 0, low=0, high=MAX_DEBOUNCE_US, unit="microseconds"),
    )


def with_switches(
    settings: GpioSettings, tables: Mapping[Motor, Table], source: str
) -> GpioSettings:
    """``settings`` with the switches of the [motor.N] tables that have an
    ``endstop``: each an input line, none of them a driver's pin."""
    switches: list[SwitchInput | None] = [None] * len(Motor)
    owner: dict[Pin, str] = {}
    for motor, driver in zip(Motor, settings.drivers, strict=False):
        for pin, role in zip(driver.all_pins, driver.roles(), strict=True):
            owner[pin] = f"motor {motor.value} {role}"
    for motor, table in tables.items():
        pin = _pin(table, "endstop", table.raw("endstop"))
        if pin in owner:
            raise table.error("endstop", f"pin {toml_value(pin)} is already used by {owner[pin]}")
        owner[pin] = f"motor {motor.value} endstop"
        pull, active, debounce = switch_options(table)
        switches[motor] = SwitchInput(pin, pull, active, debounce)
    return dataclasses.replace(settings, switches=tuple(switches))


def parse_gpio(
    table: object, drivers: Mapping[Motor, object], source: str, *, required: bool
) -> GpioSettings | None:
    """Check ``[gpio]`` and each ``[motor.N.driver]``.

    With ``required`` (robot = "gpio"), every motor needs a driver table;
    otherwise driver tables are still checked, so a typo is found early.
    """
    gpio = Table(source, "gpio", {} if table is None else table, _GPIO_KEYS)
    defaults = GpioSettings()
    chip = gpio.text("chip", defaults.chip, what="a chip path, name or label")
    release = gpio.flag("release_when_idle", defaults.release_when_idle)
    consumer = gpio.text("consumer", defaults.consumer, what="a non-empty text")
    parsed: dict[Motor, Driver] = {}
    for motor, value in drivers.items():
        parsed[motor] = _driver(Table(source, f"motor.{motor.value}.driver", value, None), motor)
    if not required:
        return None
    missing = [str(m.value) for m in Motor if m not in parsed]
    if missing:
        raise ConfigError(
            f'{source}: motor.{missing[0]}.driver: robot = "gpio" needs a driver table for '
            f'every motor (missing: {", ".join(missing)}); use kind = "none" for a motor '
            "that is not wired"
        )
    _check_pins_unique(parsed, source)
    return GpioSettings(chip, release, consumer, tuple(parsed[m] for m in Motor))


def _driver(table: Table, motor: Motor) -> Driver:
    kind = table.choice("kind", DriverKind)
    table.known_keys(_DRIVER_KEYS[kind])
    if kind is DriverKind.NONE:
        return NotWired()
    if kind is DriverKind.ULN2003:
        table.require("pins", "a uln2003 driver needs 4 pins: IN1, IN2, IN3, IN4")
        pins = table.array("pins", (), what="a list of 4 pins (IN1, IN2, IN3, IN4)")
        if len(pins) != 4:
            raise table.error(
                "pins", f"must be a list of 4 pins (IN1, IN2, IN3, IN4), got {toml_value(pins)}"
            )
        checked = tuple(_pin(table, f"pins[{i}]", p) for i, p in enumerate(pins))
        default_mode = CoilMode.FULL if motor is Motor.PLIER else CoilMode.HALF
        mode = table.choice("mode", CoilMode, default_mode)
        return Uln2003((checked[0], checked[1], checked[2], checked[3]), mode)
    for key in ("step", "dir"):
        table.require(key, "a stepdir driver needs step and dir pins")
    enable = table.raw("enable")
    return StepDir(
        _pin(table, "step", table.raw("step")),
        _pin(table, "dir", table.raw("dir")),
        None if enable is None else _pin(table, "enable", enable),
        table.integer("pulse_us", 5, low=1, high=MAX_PULSE_US, unit="microseconds"),
        table.flag("invert_step", False),
        table.flag("invert_dir", False),
        table.flag("invert_enable", True),
    )


def _pin(table: Table, key: str, value: object) -> Pin:
    # A pin is a number or a name: two types, so no one getter reads it.
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise table.error(
            key, f"must be a line offset (like 17) or a line name, got {toml_value(value)}"
        )
    if isinstance(value, int) and not 0 <= value <= MAX_LINE_OFFSET:
        raise table.error(key, f"line offset must be between 0 and {MAX_LINE_OFFSET}, got {value}")
    if isinstance(value, str) and not value:
        raise table.error(key, "a line name cannot be empty")
    return value


def _check_pins_unique(drivers: Mapping[Motor, Driver], source: str) -> None:
    owner: dict[Pin, str] = {}
    for motor, driver in drivers.items():
        for pin, role in zip(driver.all_pins, driver.roles(), strict=True):
            who = f"motor {motor.value} {role}"
            if pin in owner:
                raise ConfigError(
                    f"{source}: motor.{motor.value}.driver: pin {toml_value(pin)} ({who}) "
                    f"is already used by {owner[pin]}"
                )
            owner[pin] = who
