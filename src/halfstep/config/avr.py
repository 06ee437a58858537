"""The AVR robot's configuration: the ``[avr]`` table (docs/firmware.md, "Running it").

Plain data, checked here so every mistake is found at start-up with the
file, the key and the reason. The motors are the firmware's own (six on a
Mega, three on an Uno or Nano, wired as docs/firmware.md's table says); a
motor's homing switch is its ``[motor.N] endstop``, a pin of the board
(``with_switches``; config/avr_pins.py names them).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from halfstep.config import avr_pins
from halfstep.config.serial_link import Board, LinkSettings, open_board
from halfstep.config.table import Table
from halfstep.errors import toml_value
from halfstep.protocol.model import Motor

# Half-steps a second in all, before the board says its own (identify): the
# Mega build's six motors at its fastest interval, 3,200 ticks of 16 MHz.
DEFAULT_MAX_STEP_RATE = 6 * 16_000_000 // 3200

_KEYS = ("idle_ms",)  # besides the link's (config/serial_link.py)

DEFAULT_BAUD = 250_000  # the firmware's default (halfstep firmware build --baud)
# A motor's coils are switched off after this long without a step.
DEFAULT_IDLE_MS = 1000
# A plan change reaches the board before the tick it names by this lead.
DEFAULT_LEAD_MS = 10
# The queue, the dead man's switch and the steps' error default as [klipper]'s
# (config/serial_link.py).
_BOARD = Board(
    "avr",
    "an [avr] table with serial = \"/dev/...\" ('halfstep docs firmware')",
    'the board\'s serial port, e.g. "/dev/serial/by-id/usb-Arduino__www.arduino.cc__..."',
    (DEFAULT_BAUD, 9600, 2_000_000),
    DEFAULT_LEAD_MS,
    "the board",
)


@dataclass(frozen=True, slots=True)
class AvrSwitch:
    """A motor's homing switch: a pin of the board (``"D2"``, ``"A0"``, ``"PE4"``)."""

    pin: str
    pull_up: bool = True  # the MCU's pull-up on (endstop_pull = "up")
    active_high: bool = False  # pressed reads high (endstop_active = "high")


@dataclass(frozen=True, slots=True)
class AvrSettings(LinkSettings):
    """``[avr]``: the port and the timing."""

    baud: int = DEFAULT_BAUD
    lead_ns: int = DEFAULT_LEAD_MS * 1_000_000
    idle_ns: int = DEFAULT_IDLE_MS * 1_000_000
    # Motor n's switch, if it has one (``[motor.N] endstop``).
    switches: tuple[AvrSwitch | None, ...] = ()

    def switch(self, motor: Motor) -> AvrSwitch | None:
        return self.switches[motor] if motor < len(self.switches) else None


def parse_avr(value: object, source: str, *, required: bool) -> AvrSettings | None:
    """Check ``[avr]``; ``None`` when absent and not required."""
    opened = open_board(value, source, _BOARD, _KEYS, required=required)
    if opened is None:
        return None
    table, link = opened
    idle_ms = table.number("idle_ms", DEFAULT_IDLE_MS, low=0, high=60000, unit="milliseconds")
    return AvrSettings(**link.values(), idle_ns=int(idle_ms * 1_000_000))


def with_switches(settings: AvrSettings, tables: Mapping[Motor, Table]) -> AvrSettings:
    """``settings`` with the switches of the [motor.N] tables that have an
    ``endstop``: each a pin of its own, none a coil's or the serial port's
    (on a Mega; the board's own pins are checked again when it is connected)."""
    from halfstep.config.gpio import Level, Pull, switch_options

    switches: list[AvrSwitch | None] = [None] * len(Motor)
    owner: dict[str, str] = {}
    for motor, table in tables.items():
        raw = table.raw("endstop")
        pin = None
        if isinstance(raw, int | str) and not isinstance(raw, bool):
            pin = avr_pins.canonical(raw)
        if pin is None:
            hint = ""
            if isinstance(raw, str) and raw[:1] in ("^", "~", "!"):
                hint = "; write the pull-up and the level as endstop_pull and endstop_active"
            raise table.error(
                "endstop", f"must be {avr_pins.PIN_WHAT}, got {toml_value(raw)}{hint}"
            )
        refusal = avr_pins.refusal(pin, avr_pins.MEGA)
        if refusal is not None:
            raise table.error("endstop", f"{toml_value(raw)}: {refusal}")
        port = avr_pins.resolve(pin, avr_pins.MEGA) or pin
        if port in owner:
            raise table.error(
                "endstop", f"{toml_value(raw)} is already motor {owner[port]}'s endstop"
            )
        owner[port] = str(motor.value)
        pull, active, debounce = switch_options(table)
        if pull is Pull.DOWN:
            raise table.error(
                "endstop_pull",
                'the AVR has no pull-down: give "none" and wire a resistor to GND, or use '
                '"up" with the switch to GND',
            )
        if debounce:
            raise table.error(
                "endstop_debounce_us",
                "the AVR firmware reads the switch before each step of a homing run and "
                "takes a press only if it reads pressed 0.1 and 0.2 ms later too (nothing "
                "to set): leave it out",
            )
        switches[motor] = AvrSwitch(pin, pull is Pull.UP, active is Level.HIGH)
    return dataclasses.replace(settings, switches=tuple(switches))


__all__ = ["DEFAULT_MAX_STEP_RATE", "AvrSettings", "AvrSwitch", "parse_avr", "with_switches"]
