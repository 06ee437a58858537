"""What the step clock logs about the plan: counter corrections, late sets,
moves stopped at a soft limit.

The ``Session`` decides both (``take_corrections``, ``take_shifts``); this is
only their wording and level, kept apart so the shell stays short.
"""

from __future__ import annotations

import logging

from halfstep.engine.ledger import Correction
from halfstep.engine.session import Session, Uncertain

log = logging.getLogger("halfstep.realtime.clock")


def note_correction(c: Correction, *, stopping: bool) -> None:
    """A counter moved to the steps its driver made: news (WARNING) unless the
    motors were told to stop at once (``R!!``, a fault, a shutdown)."""
    if c.expected or stopping:
        log.info(
            "motor %d stopped at once after %d half-steps of run %d (the plan counted "
            "%d by its stop): its counter counts the %d made",
            c.motor.value,
            c.made,
            c.run_id,
            c.planned,
            c.made,
        )
    else:
        log.warning(
            "motor %d made %d half-steps of run %d where the plan counted %d (a plan "
            "change reached it late, or a stall delayed its steps): its counter now "
            "counts the %d made",
            c.motor.value,
            c.made,
            c.run_id,
            c.planned,
            c.made,
        )


def note_uncertain(mark: Uncertain) -> None:
    """A driver could not count a run exactly: the position is marked (decisions.md 9)."""
    how = "by an unknown amount" if mark.bound is None else f"by at most {mark.bound}"
    log.warning(
        "motor %d's position is uncertain: its driver could not count run %d exactly "
        "(%d half-steps counted, off %s); HOME HERE (or homing) clears it",
        mark.motor.value,
        mark.run_id,
        mark.steps,
        how,
    )


def note_shift(shift_ns: int) -> None:
    """A set reached late starts now; everything after it moves (decisions.md 3)."""
    log.warning(
        "the engine reached a set %.3f ms after it was due: it starts now, and "
        "everything after it %.3f ms later (no burst of steps to catch up)",
        shift_ns / 1e6,
        shift_ns / 1e6,
    )


def note(session: Session, *, stopping: bool) -> int:
    """Log the session's corrections and shifts since the last call; how many
    corrections there were."""
    corrections = session.take_corrections()
    for correction in corrections:
        note_correction(correction, stopping=stopping)
    for shift_ns in session.take_shifts():
        note_shift(shift_ns)
    for mark in session.take_uncertain():
        note_uncertain(mark)
    for stop in session.take_limit_stops():
        log.warning(
            "motor %d stops at its soft %s, position %d (a move with no end of its own, "
            "or one that no check foresaw; decisions.md 9)",
            stop.motor.value,
            stop.bound,
            stop.position,
        )
    return len(corrections)
