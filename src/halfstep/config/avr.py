"""The AVR robot's configuration: the ``[avr]`` table (docs/firmware.md, "Running it").

Plain data, checked here so every mistake is found at start-up with the
file, the key and the reason. The motors are the firmware's own (six on a
Mega, three on an Uno or Nano, wired as docs/firmware.md's table says), so
there is nothing to say per motor.
"""

from __future__ import annotations

from dataclasses import dataclass

from halfstep.config import serial_link
from halfstep.config.serial_link import Board, open_table, read_link

# Half-steps a second in all, before the board says its own (identify): the
# Mega build's six motors at its fastest interval, 3,200 ticks of 16 MHz.
DEFAULT_MAX_STEP_RATE = 6 * 16_000_000 // 3200

_KEYS = (
    "serial",
    "baud",
    "lead_ms",
    "queue_ms",
    "deadman_ms",
    "idle_ms",
    "max_error_us",
    "connect_timeout_s",
)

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
class AvrSettings:
    """``[avr]``: the port and the timing."""

    serial: str
    baud: int = DEFAULT_BAUD
    queue_ns: int = serial_link.DEFAULT_QUEUE_MS * 1_000_000
    deadman_ns: int = serial_link.DEFAULT_DEADMAN_MS * 1_000_000
    idle_ns: int = DEFAULT_IDLE_MS * 1_000_000
    max_error_ns: int = int(serial_link.DEFAULT_MAX_ERROR_US * 1000)
    connect_timeout_ns: int = 10_000_000_000
    lead_ns: int = DEFAULT_LEAD_MS * 1_000_000
    ramp_error_ns: int = int(serial_link.DEFAULT_RAMP_ERROR_US * 1000)


def parse_avr(value: object, source: str, *, required: bool) -> AvrSettings | None:
    """Check ``[avr]``; ``None`` when absent and not required."""
    table = open_table(value, source, _BOARD, _KEYS, required=required)
    if table is None:
        return None
    link = read_link(table, _BOARD)
    idle_ms = table.number("idle_ms", DEFAULT_IDLE_MS, low=0, high=60000, unit="milliseconds")
    return AvrSettings(
        link.serial,
        link.baud,
        link.queue_ns,
        link.deadman_ns,
        int(idle_ms * 1_000_000),
        link.max_error_ns,
        link.connect_timeout_ns,
        link.lead_ns,
        link.ramp_error_ns,
    )


__all__ = ["DEFAULT_MAX_STEP_RATE", "AvrSettings", "parse_avr"]
