"""The AVR robot's configuration: the ``[avr]`` table (docs/firmware.md, "Running it").

Plain data, checked here so every mistake is found at start-up with the
file, the key and the reason. The motors are the firmware's own (six on a
Mega, three on an Uno or Nano, wired as docs/firmware.md's table says), so
there is nothing to say per motor.
"""

from __future__ import annotations

from dataclasses import dataclass
from decimal import Decimal

from halfstep.config.serial_link import read_link, read_step_errors
from halfstep.config.table import Table
from halfstep.errors import ConfigError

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
# Runs are sent to the board this far ahead of their steps: what a host
# stall may last before the motors run out of steps.
DEFAULT_QUEUE_MS = 250
# The board stops every motor when it hears nothing for this long.
DEFAULT_DEADMAN_MS = 500
# A motor's coils are switched off after this long without a step.
DEFAULT_IDLE_MS = 1000
# Each step of a constant-rate run lands within this of its exact time (or
# one tick, if more); without max_error_us in the file.
DEFAULT_MAX_ERROR_US = Decimal(1)
# Each step of a ramped run (a motor with accel) is never late and at most
# this early (decisions.md section 8, as [klipper]); without max_error_us.
DEFAULT_RAMP_ERROR_US = Decimal(25)
# A plan change reaches the board before the tick it names by this lead.
DEFAULT_LEAD_MS = 10
_SERIAL = 'the board\'s serial port, e.g. "/dev/serial/by-id/usb-Arduino__www.arduino.cc__..."'


@dataclass(frozen=True, slots=True)
class AvrSettings:
    """``[avr]``: the port and the timing."""

    serial: str
    baud: int = DEFAULT_BAUD
    queue_ns: int = DEFAULT_QUEUE_MS * 1_000_000
    deadman_ns: int = DEFAULT_DEADMAN_MS * 1_000_000
    idle_ns: int = DEFAULT_IDLE_MS * 1_000_000
    max_error_ns: int = int(DEFAULT_MAX_ERROR_US * 1000)
    connect_timeout_ns: int = 10_000_000_000
    lead_ns: int = DEFAULT_LEAD_MS * 1_000_000
    ramp_error_ns: int = int(DEFAULT_RAMP_ERROR_US * 1000)


def parse_avr(value: object, source: str, *, required: bool) -> AvrSettings | None:
    """Check ``[avr]``; ``None`` when absent and not required."""
    if value is None:
        if required:
            raise ConfigError(
                f'{source}: avr: robot = "avr" needs an [avr] table with '
                "serial = \"/dev/...\" ('halfstep docs firmware')"
            )
        return None
    table = Table(source, "avr", value, _KEYS)
    link = read_link(
        table,
        serial_what=_SERIAL,
        baud=(DEFAULT_BAUD, 9600, 2_000_000),
        queue_ms=DEFAULT_QUEUE_MS,
        deadman_ms=DEFAULT_DEADMAN_MS,
        board="the board",
    )
    idle_ms = table.number("idle_ms", DEFAULT_IDLE_MS, low=0, high=60000, unit="milliseconds")
    error_ns, ramp_ns = read_step_errors(
        table, Decimal(DEFAULT_MAX_ERROR_US), Decimal(DEFAULT_RAMP_ERROR_US)
    )
    lead_ms = table.number("lead_ms", DEFAULT_LEAD_MS, low=1, high=1000, unit="milliseconds")
    timeout_s = table.number("connect_timeout_s", 10, low=Decimal("0.1"), high=600, unit="seconds")
    return AvrSettings(
        link.serial,
        link.baud,
        int(link.queue_ms * 1_000_000),
        int(link.deadman_ms * 1_000_000),
        int(idle_ms * 1_000_000),
        error_ns,
        int(timeout_s * 1_000_000_000),
        int(lead_ms * 1_000_000),
        ramp_ns,
    )


__all__ = ["DEFAULT_MAX_STEP_RATE", "AvrSettings", "parse_avr"]
