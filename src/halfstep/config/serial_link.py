"""What the two microcontroller drivers read alike: the serial port, its baud
rate, how far ahead steps are queued and the board's dead man's timeout
(``[klipper]`` and ``[avr]``; docs/klipper.md, docs/firmware.md)."""

from __future__ import annotations

from dataclasses import dataclass
from decimal import Decimal

from halfstep.config.table import Table


@dataclass(frozen=True, slots=True)
class Link:
    serial: str
    baud: int
    queue_ms: Decimal
    deadman_ms: Decimal


def read_link(
    table: Table,
    *,
    serial_what: str,
    baud: tuple[int, int, int],
    queue_ms: int,
    deadman_ms: int,
    board: str,
) -> Link:
    """``serial``, ``baud`` (default, low, high), ``queue_ms`` and
    ``deadman_ms``, checked; ``board`` names who stops the motors ("the MCU")."""
    serial = table.text("serial", what=serial_what)
    default, low, high = baud
    rate = table.integer("baud", default, low=low, high=high)
    queue = table.number("queue_ms", queue_ms, low=20, high=5000, unit="milliseconds")
    deadman = table.number("deadman_ms", deadman_ms, low=20, high=60000, unit="milliseconds")
    if deadman < queue:
        raise table.error(
            "deadman_ms",
            f"must be at least queue_ms ({queue}), got {deadman}: "
            f"{board} would stop the motors during a stall the queue covers",
        )
    return Link(serial, rate, queue, deadman)


def read_step_errors(table: Table, constant_us: Decimal, ramp_us: Decimal) -> tuple[int, int]:
    """``max_error_us``: one key, two defaults (ns, constant-rate then ramped).

    A constant-rate step lands within ``constant_us`` of its instant either
    way, a ramped one at most ``ramp_us`` early; a value in the file sets both.
    """
    error_us = table.number("max_error_us", constant_us, low=0, high=1000, unit="microseconds")
    ramped = error_us if "max_error_us" in table else ramp_us
    return int(error_us * 1000), int(ramped * 1000)
