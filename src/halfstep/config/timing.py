"""``[timing]``: how the step clock keeps time (docs/server.md, "Timing")."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from decimal import Decimal

from halfstep.config.table import Table

_TIMING_KEYS = ("realtime", "priority", "spin_us", "lead_ms")
# Keys older files may still hold, and what to do about them.
_REMOVED_TIMING_KEYS = {
    "clock": "no longer a setting: the robot driver always runs in a step process of "
    "its own (the step thread is gone since 0.2); remove the key",
    "switch_interval_us": "no longer a setting: it tuned the step thread, which is "
    "gone since 0.2; remove the key",
}


class RealtimeMode(enum.StrEnum):
    """``[timing] realtime`` and ``serve --realtime``: SCHED_FIFO for the step process."""

    AUTO = "auto"  # if permitted
    FIFO = "fifo"  # required
    OFF = "off"


@dataclass(frozen=True, slots=True)
class TimingSettings:
    """``[timing]``: how the step clock keeps time (docs/server.md, "Timing").

    ``realtime`` is ``auto`` (SCHED_FIFO if permitted), ``fifo`` (required) or
    ``off``. ``spin_us`` is how long before a due step the step process
    stops sleeping and spins: small, because a FIFO thread that spins most of
    a CPU is throttled by the kernel (after a wait longer than 1 ms it spins
    a tenth of the wait, at most 1 ms and never less than ``spin_us``:
    ``realtime/child.py``); 0: never. ``lead_ns`` (``lead_ms`` in the file)
    raises the time commands take effect after they arrive above the robot
    driver's own.
    """

    realtime: RealtimeMode = RealtimeMode.AUTO
    priority: int = 50
    spin_us: int = 60
    lead_ns: int = 0  # 0: the robot driver's own lead

    @property
    def lead_ms(self) -> Decimal:
        return Decimal(self.lead_ns) / 1_000_000


def read_timing(table: Table) -> TimingSettings:
    d = TimingSettings()
    for key, why in _REMOVED_TIMING_KEYS.items():
        if key in table:
            raise table.error(key, why)
    table.known_keys(_TIMING_KEYS)
    lead_ms = table.number("lead_ms", 0, low=0, high=1000, unit="milliseconds")
    return TimingSettings(
        table.choice("realtime", RealtimeMode, d.realtime),
        table.integer("priority", d.priority, low=1, high=99),
        table.integer("spin_us", d.spin_us, low=0, high=10_000),
        int(lead_ms * 1_000_000),
    )
