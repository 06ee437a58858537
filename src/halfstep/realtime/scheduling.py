"""SCHED_FIFO for the step process, where it is permitted; no timer slack.

See ../shared/design/realtime-notes.md for the measurements behind it: FIFO
removes timer slack and holds up under load; it needs root or CAP_SYS_NICE
(the systemd unit in contrib/ grants it), and falls back cleanly otherwise.
Without it the kernel may end a sleep up to the thread's timer slack late,
50 us by default (most of the 60 us spin before a step), so the step process
asks for none (``set_timer_slack_ns``): on the gpio bench in normal scheduling
that took step lateness from p50 13.9 us, p99 53 us to 3.4 and 25 us
(docs/performance.md 4.1, ``python -m bench.gpio --normal-only``).
"""

from __future__ import annotations

import contextlib
import ctypes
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


# prctl's options (linux/prctl.h); 1 ns, as 0 would mean the default again.
_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30
TIMER_SLACK_NS = 1


def prctl(option: int, value: int) -> int:
    """``prctl(option, value)`` for the calling thread (Linux); -1 where
    there is none."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(option, ctypes.c_ulong(value), 0, 0, 0))
    return -1


def timer_slack_ns() -> int:
    """The calling thread's timer slack (-1: not known here)."""
    return prctl(_PR_GET_TIMERSLACK, 0)


def set_timer_slack_ns(slack_ns: int) -> bool:
    """Set the calling thread's timer slack; whether the kernel took it."""
    return prctl(_PR_SET_TIMERSLACK, slack_ns) == 0


def setup_scheduling(settings: TimingSettings) -> TimingMode:
    """Ask for SCHED_FIFO for the calling thread as ``settings`` says, and
    for no timer slack (what a normal thread has; a FIFO one has none
    anyway); the mode had.

    Raises ``TimingError`` when ``fifo`` is required and refused.
    """
    set_timer_slack_ns(TIMER_SLACK_NS)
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
