"""SCHED_FIFO for the step process, where it is permitted.

See ../shared/design/realtime-notes.md for the measurements behind it: FIFO
removes timer slack and holds up under load; it needs root or CAP_SYS_NICE
(the systemd unit in contrib/ grants it), and falls back cleanly otherwise.
"""

from __future__ import annotations

import enum
import logging
import os

from halfstep.config import RealtimeMode, TimingSettings
from halfstep.errors import HalfstepError

log = logging.getLogger(__name__)


class TimingMode(enum.Enum):
    FIFO = "SCHED_FIFO"
    NORMAL = "normal scheduling"


class TimingError(HalfstepError):
    """The timing mode asked for cannot be had here."""


_FIFO_HINT = (
    "run as root, grant CAP_SYS_NICE (the systemd unit in contrib/ does: "
    "AmbientCapabilities=CAP_SYS_NICE), or use --realtime auto"
)


def setup_scheduling(settings: TimingSettings) -> TimingMode:
    """Ask for SCHED_FIFO for the calling thread as ``settings`` says; the mode had.

    Raises ``TimingError`` when ``fifo`` is required and refused.
    """
    wanted = settings.realtime
    if wanted == RealtimeMode.OFF:
        return TimingMode.NORMAL
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.priority))
    except (OSError, AttributeError) as error:
        reason = getattr(error, "strerror", None) or str(error)
        if wanted == RealtimeMode.FIFO:
            raise TimingError(
                f"SCHED_FIFO was required but is not permitted ({reason}): {_FIFO_HINT}"
            ) from None
        log.info("SCHED_FIFO not permitted (%s); using normal scheduling", reason)
        return TimingMode.NORMAL
    return TimingMode.FIFO
