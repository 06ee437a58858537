"""The Klipper robot's configuration: ``[klipper]`` and ``[klipper.motor.N]`` (docs/klipper.md).

Plain data, checked here so every mistake is found at start-up with the
file, the key and the reason. Pins are the MCU's own names (``"PF0"`` on an
STM32 or an Arduino Mega's ``"PF0"``, ``"gpio17"`` on an RP2040,
``"gpiochip0/gpio17"`` on Klipper's Linux MCU); they are checked against the
MCU's data dictionary when the port is opened.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass
from decimal import Decimal

from halfstep.config.serial_link import Board, LinkSettings, open_board
from halfstep.config.table import Table
from halfstep.errors import toml_value
from halfstep.protocol.model import Motor

_KEYS = ("max_step_rate", "motor")  # besides the link's (config/serial_link.py)
_MOTOR_KEYS = (
    "step_pin",
    "dir_pin",
    "enable_pin",
    "invert_step",
    "invert_dir",
    "invert_enable",
    "step_pulse_us",
)

DEFAULT_BAUD = 250_000
DEFAULT_MAX_STEP_RATE = 40_000
# The driver's lead (docs/klipper.md, "Lead time"): a cut reaches the MCU
# before the tick it names; lower it for snappier cancels on an idle machine.
DEFAULT_LEAD_MS = 5
DEFAULT_STEP_PULSE_US = Decimal(2)

_PIN = 'the MCU\'s pin name, e.g. "PF0"'
_PIN_NAME = re.compile(r"\S(?:.*\S)?", re.DOTALL)  # no space at either end
# A switch's pin in Klipper's own notation: "^" (pull-up) or "~" (pull-down)
# first, then "!" (inverted), then the MCU's pin name: "^!PE4".
_ENDSTOP = re.compile(r"(?P<pull>[\^~]?)(?P<invert>!?)(?P<pin>[^\s^~!](?:.*\S)?)", re.DOTALL)
_ENDSTOP_WHAT = (
    'the MCU\'s pin of the switch, in Klipper\'s notation: e.g. "PE4", "^PE4" (pull-up), '
    '"^!PE4" (pull-up, inverted: pressed reads low)'
)
_BOARD = Board(
    "klipper",
    'a [klipper] table with serial = "/dev/..." and a [klipper.motor.N] table for each motor '
    "wired ('halfstep docs klipper')",
    'the MCU\'s serial port, e.g. "/dev/serial/by-id/usb-Klipper_stm32f446xx_..."',
    (DEFAULT_BAUD, 1200, 10_000_000),
    DEFAULT_LEAD_MS,
    "the MCU",
)


@dataclass(frozen=True, slots=True)
class KlipperEndstop:
    """A homing switch on an MCU pin (``[motor.N] endstop = "^!PE4"``).

    ``pull`` is the MCU's ``pull_up`` (1 for ``^``, -1 for ``~``, 0 for
    none); ``invert`` (``!``) means the pin reads 0 when the switch is
    pressed (a normally open switch to ground with a pull-up).
    """

    pin: str
    pull: int = 0
    invert: bool = False

    @property
    def pressed_value(self) -> int:
        """What the pin reads with the switch pressed (``endstop_home``'s pin_value)."""
        return 0 if self.invert else 1


@dataclass(frozen=True, slots=True)
class KlipperMotor:
    """One STEP/DIR driver on the MCU, and its homing switch if it has one."""

    step_pin: str
    dir_pin: str
    enable_pin: str | None = None
    invert_step: bool = False
    invert_dir: bool = False
    invert_enable: bool = True  # A4988/DRV8825/TMC ENABLE is active low
    step_pulse_ns: int = 2000
    endstop: KlipperEndstop | None = None

    def pins(self) -> tuple[str, ...]:
        pins: tuple[str, ...] = (self.step_pin, self.dir_pin)
        if self.enable_pin is not None:
            pins = (*pins, self.enable_pin)
        return pins if self.endstop is None else (*pins, self.endstop.pin)


@dataclass(frozen=True, slots=True)
class KlipperSettings(LinkSettings):
    """``[klipper]``: the port, the timing and the motors wired to the MCU."""

    baud: int = DEFAULT_BAUD
    lead_ns: int = DEFAULT_LEAD_MS * 1_000_000
    motors: tuple[tuple[Motor, KlipperMotor], ...] = ()
    max_step_rate: int = DEFAULT_MAX_STEP_RATE

    def motor(self, motor: Motor) -> KlipperMotor | None:
        for number, settings in self.motors:
            if number is motor:
                return settings
        return None


def _motor(table: Table) -> KlipperMotor:
    step = table.text("step_pin", what=_PIN, pattern=_PIN_NAME)
    direction = table.text("dir_pin", what=_PIN, pattern=_PIN_NAME)
    pulse_us = table.number(
        "step_pulse_us", DEFAULT_STEP_PULSE_US, low=0, high=100, unit="microseconds"
    )
    motor = KlipperMotor(
        step,
        direction,
        table.optional_text("enable_pin", what=_PIN, pattern=_PIN_NAME),
        table.flag("invert_step", False),
        table.flag("invert_dir", False),
        table.flag("invert_enable", True),
        int(pulse_us * 1000),
    )
    if len(set(motor.pins())) != len(motor.pins()):
        raise table.error(None, f"a pin is used twice ({', '.join(motor.pins())})")
    return motor


def parse_klipper(value: object, source: str, *, required: bool) -> KlipperSettings | None:
    """Check ``[klipper]``; ``None`` when absent and not required."""
    opened = open_board(value, source, _BOARD, _KEYS, required=required)
    if opened is None:
        return None
    table, link = opened
    rate = table.integer("max_step_rate", DEFAULT_MAX_STEP_RATE, low=1, high=10_000_000)
    motors: list[tuple[Motor, KlipperMotor]] = []
    used: dict[str, str] = {}
    for number, motor_table in table.motors("motor", _MOTOR_KEYS):
        motor = _motor(motor_table)
        for pin in motor.pins():
            if pin in used:
                raise motor_table.error(None, f"pin {pin!r} is already used by motor {used[pin]}")
            used[pin] = number.char
        motors.append((number, motor))
    return KlipperSettings(**link.values(), motors=tuple(motors), max_step_rate=rate)


def parse_endstop(table: Table) -> KlipperEndstop:
    """``[motor.N] endstop`` as the klipper robot reads it: ``^``/``~``, ``!``, the pin."""
    raw = table.raw("endstop")
    if not isinstance(raw, str):
        raise table.error("endstop", f"must be {_ENDSTOP_WHAT}, got {toml_value(raw)}")
    match = _ENDSTOP.fullmatch(raw)
    if match is None:
        if raw.startswith("!") and raw[1:2] in ("^", "~"):
            hint = f'write the pull first, as Klipper does: "{raw[1]}!{raw[2:]}"'
        elif raw != raw.strip():
            hint = "no space around the pin name"
        else:
            hint = f"must be {_ENDSTOP_WHAT}"
        raise table.error("endstop", f"{toml_value(raw)}: {hint}")
    pull = {"": 0, "^": 1, "~": -1}[match["pull"]]
    return KlipperEndstop(match["pin"], pull, bool(match["invert"]))


def with_endstops(
    settings: KlipperSettings, tables: Mapping[Motor, Table], gpio_keys: tuple[str, ...]
) -> KlipperSettings:
    """``settings`` with the switches of the [motor.N] tables that have an
    ``endstop``: each on a pin of its own, on a motor wired to the MCU."""
    motors = dict(settings.motors)
    used = {pin: f"motor {m.value}" for m, motor in motors.items() for pin in motor.pins()}
    for number, table in tables.items():
        for key in gpio_keys:
            if key in table:
                raise table.error(
                    key,
                    "is for the gpio robot; with klipper write the switch's pull-up and "
                    'inversion into endstop, as Klipper does ("^!PE4"); the MCU samples it '
                    "4 times 15 us apart before it counts as pressed",
                )
        endstop = parse_endstop(table)
        motor = motors.get(number)
        if motor is None:
            raise table.error(
                "endstop",
                f"motor {number.value} has no [klipper.motor.{number.value}] table: the MCU "
                "cannot move it to its switch",
            )
        if endstop.pin in used:
            raise table.error(
                "endstop", f"pin {endstop.pin!r} is already used by {used[endstop.pin]}"
            )
        used[endstop.pin] = f"motor {number.value}'s endstop"
        motors[number] = dataclasses.replace(motor, endstop=endstop)
    ordered = tuple((m, motors[m]) for m, _ in settings.motors)
    return dataclasses.replace(settings, motors=ordered)


__all__ = [
    "KlipperEndstop",
    "KlipperMotor",
    "KlipperSettings",
    "parse_endstop",
    "parse_klipper",
    "with_endstops",
]
