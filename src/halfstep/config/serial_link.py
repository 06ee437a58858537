"""What the two microcontroller drivers read alike: the serial port, its baud
rate, how far ahead steps are queued, the board's dead man's timeout, the
steps' error, the lead and the connect timeout (``[klipper]`` and ``[avr]``;
docs/klipper.md, docs/firmware.md). Each table names its own defaults and
limits in a ``Board``; each board's settings extend ``LinkSettings``."""

from __future__ import annotations

from dataclasses import dataclass, fields
from decimal import Decimal
from typing import Any

from halfstep.config.table import Table
from halfstep.errors import ConfigError

# Both boards' defaults, for the same reasons. Steps are queued on the board
# this far ahead: what a host stall may last before the motors run out of
# steps (stalls of 5-120 ms were seen on a loaded VM). Klipper's move queue
# bounds it too (see docs/klipper.md).
DEFAULT_QUEUE_MS = 250
# The dead man's switch: with the host silent this long, the board stops every
# motor by itself. Above the queue, so a stall the queue covers never trips it.
DEFAULT_DEADMAN_MS = 500
# Each step of a constant-rate run lands within this of its exact time (or
# one tick, if more); without max_error_us in the file.
DEFAULT_MAX_ERROR_US = Decimal(1)
# Each step of a ramped run (a motor with accel) is never late and at most
# this early (decisions.md section 8); without max_error_us in the file.
DEFAULT_RAMP_ERROR_US = Decimal(25)


@dataclass(frozen=True, slots=True)
class Board:
    """What one board's table says of itself, for the keys the two read alike."""

    table: str  # the table's name, and the robot's: "avr"
    needs: str  # what the error for a missing table asks for
    serial_what: str
    baud: tuple[int, int, int]  # default, low, high
    lead_ms: int
    who: str  # who stops the motors ("the MCU")


@dataclass(frozen=True, slots=True)
class LinkSettings:
    """The keys both tables have, checked, in nanoseconds: the base of each
    board's settings (``AvrSettings``, ``KlipperSettings``), which give
    ``baud`` and ``lead_ns`` their board's defaults."""

    serial: str
    baud: int
    lead_ns: int
    queue_ns: int = DEFAULT_QUEUE_MS * 1_000_000
    deadman_ns: int = DEFAULT_DEADMAN_MS * 1_000_000
    max_error_ns: int = int(DEFAULT_MAX_ERROR_US * 1000)
    ramp_error_ns: int = int(DEFAULT_RAMP_ERROR_US * 1000)
    connect_timeout_ns: int = 10_000_000_000

    def values(self) -> dict[str, Any]:
        """The keys by name, to build a board's settings from:
        ``AvrSettings(**link.values(), idle_ns=...)``."""
        return {key.name: getattr(self, key.name) for key in fields(LinkSettings)}


# The link's keys, which every board's table has (``read_link``).
LINK_KEYS = (
    "serial",
    "baud",
    "lead_ms",
    "queue_ms",
    "deadman_ms",
    "max_error_us",
    "connect_timeout_s",
)


def open_board(
    value: object, source: str, board: Board, keys: tuple[str, ...], *, required: bool
) -> tuple[Table, LinkSettings] | None:
    """The board's table (``LINK_KEYS`` and its own ``keys``) and its link's
    settings; ``None`` when absent and not required."""
    if value is None:
        if required:
            raise ConfigError(
                f'{source}: {board.table}: robot = "{board.table}" needs {board.needs}'
            )
        return None
    table = Table(source, board.table, value, (*LINK_KEYS, *keys))
    return table, read_link(table, board)


def read_link(table: Table, board: Board) -> LinkSettings:
    """``serial``, ``baud``, ``queue_ms``, ``deadman_ms``, ``max_error_us``,
    ``lead_ms`` and ``connect_timeout_s``, checked against ``board``'s
    defaults and limits."""
    serial = table.text("serial", what=board.serial_what)
    default, low, high = board.baud
    rate = table.integer("baud", default, low=low, high=high)
    queue = table.number("queue_ms", DEFAULT_QUEUE_MS, low=20, high=5000, unit="milliseconds")
    deadman = table.number(
        "deadman_ms", DEFAULT_DEADMAN_MS, low=20, high=60000, unit="milliseconds"
    )
    if deadman < queue:
        raise table.error(
            "deadman_ms",
            f"must be at least queue_ms ({queue}), got {deadman}: "
            f"{board.who} would stop the motors during a stall the queue covers",
        )
    error_ns, ramp_ns = _step_errors(table)
    lead_ms = table.number("lead_ms", board.lead_ms, low=1, high=1000, unit="milliseconds")
    timeout_s = table.number("connect_timeout_s", 10, low=Decimal("0.1"), high=600, unit="seconds")
    return LinkSettings(
        serial,
        rate,
        int(lead_ms * 1_000_000),
        int(queue * 1_000_000),
        int(deadman * 1_000_000),
        error_ns,
        ramp_ns,
        int(timeout_s * 1_000_000_000),
    )


def _step_errors(table: Table) -> tuple[int, int]:
    """``max_error_us``: one key, two defaults (ns, constant-rate then ramped).

    A constant-rate step lands within ``DEFAULT_MAX_ERROR_US`` of its instant
    either way, a ramped one at most ``DEFAULT_RAMP_ERROR_US`` early; a value
    in the file sets both.
    """
    error_us = table.number(
        "max_error_us", DEFAULT_MAX_ERROR_US, low=0, high=1000, unit="microseconds"
    )
    ramped = error_us if "max_error_us" in table else DEFAULT_RAMP_ERROR_US
    return int(error_us * 1000), int(ramped * 1000)


__all__ = [
    "DEFAULT_DEADMAN_MS",
    "DEFAULT_MAX_ERROR_US",
    "DEFAULT_QUEUE_MS",
    "DEFAULT_RAMP_ERROR_US",
    "LINK_KEYS",
    "Board",
    "LinkSettings",
    "open_board",
    "read_link",
]
