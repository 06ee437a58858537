"""The GPIO robot's configuration: ``[gpio]`` and ``[motor.N.driver]`` (docs/hardware.md).

Plain data, checked here so every mistake is found at start-up with the file,
the key and the reason, before any line is requested. Pins are line offsets
on the chip (on a Raspberry Pi, the BCM GPIO numbers) or line names
(``"GPIO17"``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from halfstep.errors import ConfigError, toml_value
from halfstep.protocol.model import Motor

Pin = int | str

DRIVER_KINDS = ("uln2003", "stepdir", "none")
_ULN_KEYS = ("kind", "pins", "mode")
_STEPDIR_KEYS = (
    "kind",
    "step",
    "dir",
    "enable",
    "pulse_us",
    "invert_step",
    "invert_dir",
    "invert_enable",
)
_GPIO_KEYS = ("chip", "release_when_idle", "consumer")

# A STEP pulse longer than this would eat most of a 1 ms step budget.
MAX_PULSE_US = 100


@dataclass(frozen=True, slots=True)
class Uln2003:
    """Four coil pins (IN1..IN4) through a ULN2003 board, e.g. a 28BYJ-48."""

    pins: tuple[Pin, Pin, Pin, Pin]
    mode: str = "half"  # "half": 8 phases; "full": 4 phases, two coils on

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


@dataclass(frozen=True, slots=True)
class GpioSettings:
    chip: str = "/dev/gpiochip0"  # a path, a name (gpiochip0) or a label (pinctrl-rp1)
    release_when_idle: bool = True
    consumer: str = "halfstep"
    drivers: tuple[Driver, ...] = ()  # one per motor when robot = "gpio"


def parse_gpio(
    table: object, drivers: Mapping[Motor, object], source: str, *, required: bool
) -> GpioSettings | None:
    """Check ``[gpio]`` and each ``[motor.N.driver]``.

    With ``required`` (robot = "gpio"), every motor needs a driver table;
    otherwise driver tables are still checked, so a typo is found early.
    """
    where = f"{source}: gpio"
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    for key in table:
        if key not in _GPIO_KEYS:
            raise ConfigError(f"{where}.{key}: unknown key; known keys are {', '.join(_GPIO_KEYS)}")
    defaults = GpioSettings()
    chip = table.get("chip", defaults.chip)
    if not isinstance(chip, str) or not chip:
        raise ConfigError(
            f"{where}.chip: must be a chip path, name or label, got {toml_value(chip)}"
        )
    release = table.get("release_when_idle", defaults.release_when_idle)
    if not isinstance(release, bool):
        raise ConfigError(
            f"{where}.release_when_idle: must be true or false, got {toml_value(release)}"
        )
    consumer = table.get("consumer", defaults.consumer)
    if not isinstance(consumer, str) or not consumer:
        raise ConfigError(f"{where}.consumer: must be a non-empty text, got {toml_value(consumer)}")
    parsed: dict[Motor, Driver] = {}
    for motor, value in drivers.items():
        parsed[motor] = _driver(value, motor, f"{source}: motor.{motor.value}.driver")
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


def _driver(value: object, motor: Motor, where: str) -> Driver:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: must be a table")
    kind = value.get("kind")
    if kind not in DRIVER_KINDS:
        raise ConfigError(
            f"{where}.kind: must be one of {', '.join(DRIVER_KINDS)}, got {toml_value(kind)}"
        )
    if kind == "none":
        _known(value, ("kind",), where)
        return NotWired()
    if kind == "uln2003":
        _known(value, _ULN_KEYS, where)
        pins = value.get("pins")
        if not isinstance(pins, list) or len(pins) != 4:
            raise ConfigError(f"{where}.pins: must be a list of 4 pins (IN1, IN2, IN3, IN4)")
        checked = tuple(_pin(p, f"{where}.pins[{i}]") for i, p in enumerate(pins))
        default_mode = "full" if motor is Motor.PLIER else "half"
        mode = value.get("mode", default_mode)
        if mode not in ("half", "full"):
            raise ConfigError(f'{where}.mode: must be "half" or "full", got {toml_value(mode)}')
        return Uln2003((checked[0], checked[1], checked[2], checked[3]), mode)
    _known(value, _STEPDIR_KEYS, where)
    for key in ("step", "dir"):
        if key not in value:
            raise ConfigError(f"{where}.{key}: missing; a stepdir driver needs step and dir pins")
    enable = value.get("enable")
    pulse_us = value.get("pulse_us", 5)
    if (
        isinstance(pulse_us, bool)
        or not isinstance(pulse_us, int)
        or not 1 <= pulse_us <= MAX_PULSE_US
    ):
        raise ConfigError(
            f"{where}.pulse_us: must be a whole number of microseconds from 1 to {MAX_PULSE_US}, "
            f"got {toml_value(pulse_us)}"
        )
    flags = {}
    for key, default in (("invert_step", False), ("invert_dir", False), ("invert_enable", True)):
        flag = value.get(key, default)
        if not isinstance(flag, bool):
            raise ConfigError(f"{where}.{key}: must be true or false, got {toml_value(flag)}")
        flags[key] = flag
    return StepDir(
        _pin(value["step"], f"{where}.step"),
        _pin(value["dir"], f"{where}.dir"),
        None if enable is None else _pin(enable, f"{where}.enable"),
        pulse_us,
        flags["invert_step"],
        flags["invert_dir"],
        flags["invert_enable"],
    )


def _known(table: Mapping[str, Any], keys: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in keys:
            raise ConfigError(f"{where}.{key}: unknown key; known keys are {', '.join(keys)}")


def _pin(value: object, where: str) -> Pin:
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise ConfigError(
            f"{where}: must be a line offset (like 17) or a line name, got {toml_value(value)}"
        )
    if isinstance(value, int) and not 0 <= value <= 1023:
        raise ConfigError(f"{where}: line offset must be between 0 and 1023, got {value}")
    if isinstance(value, str) and not value:
        raise ConfigError(f"{where}: a line name cannot be empty")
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
