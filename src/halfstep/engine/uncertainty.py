"""Honest counters (decisions.md 9): the session's book of uncertain positions.

How this works. ``Session`` (engine/session.py) owns one ``Counters``. Each
run the engine sends the driver is noted (``sent``) until the driver reports
it over (``done``). A run the driver could not count exactly
(``RunDone.error_bound``) marks its motor uncertain, with the bound
(``mark``); an exact count of a run once estimated lifts that mark. A driver
that goes silent or is lost has its runs estimated from what it last said
(``silent``, ``lost``). ``HOME HERE`` and homing on a switch clear a motor's
mark (``clear``).

Invariants:
- a motor is marked while any run that made it uncertain is unresolved;
- a run is estimated at most once while the driver is silent.

Pure: no I/O, no clock; the instant is passed in.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from halfstep.engine.ledger import Correction, Ledger
from halfstep.engine.plan import Run, RunDone
from halfstep.protocol.model import Motor


@dataclass(frozen=True, slots=True)
class Uncertain:
    """A run the driver could not count exactly: its motor's position is now
    uncertain (decisions.md 9). ``bound``: at most that many half-steps off,
    either way; ``None``: no bound known."""

    motor: Motor
    run_id: int
    steps: int  # the best estimate, now in the counter
    bound: int | None


class Counters:
    """Runs still in the driver, the estimates of a silent one, and the marks."""

    def __init__(self) -> None:
        # Runs the driver has not reported over yet, as the engine made them,
        # with the shift they were sent with (a lost driver's estimate needs them).
        self.in_driver: dict[int, tuple[Run, int]] = {}
        # Motors whose position is uncertain: the bound of each run that made it so.
        self._uncertain: dict[Motor, dict[int, int | None]] = {}
        self._notes: list[Uncertain] = []
        # Runs of a silent driver counted by what it said last: run id -> steps.
        self._estimated: dict[int, int] = {}

    def sent(self, run: Run, shift_ns: int) -> None:
        """``run`` is with the driver now, sent ``shift_ns`` late."""
        self.in_driver[run.run_id] = (run, shift_ns)

    def done(self, run_id: int) -> tuple[tuple[Run, int] | None, int | None]:
        """The driver reported ``run_id`` over: the run as sent (with its
        shift) and the session's estimate of it, each ``None`` if none."""
        return self.in_driver.pop(run_id, None), self._estimated.pop(run_id, None)

    def marks(self) -> dict[Motor, int | None]:
        """Each uncertain motor, with how many half-steps it may be off at
        most (``None``: unknown)."""
        marks: dict[Motor, int | None] = {}
        for motor, bounds in self._uncertain.items():
            values = list(bounds.values())
            marks[motor] = None if None in values else sum(b for b in values if b is not None)
        return marks

    def clear(self, motor: Motor) -> None:
        """``motor``'s position is known again (homed, or set by hand)."""
        self._uncertain.pop(motor, None)

    def take_notes(self) -> list[Uncertain]:
        notes, self._notes = self._notes, []
        return notes

    def mark(self, item: RunDone) -> None:
        """A run over: its motor is uncertain if the driver could not count it
        exactly; an exact count of a run once estimated lifts its mark."""
        if item.exact:
            bounds = self._uncertain.get(item.motor)
            if bounds is not None and item.run_id in bounds:
                del bounds[item.run_id]
                if not bounds:
                    del self._uncertain[item.motor]
            return
        self._uncertain.setdefault(item.motor, {})[item.run_id] = item.error_bound
        self._notes.append(Uncertain(item.motor, item.run_id, item.steps, item.error_bound))

    def silent(
        self,
        progress: Mapping[int, int] | None,
        ledger: Ledger,
        correct: Callable[[Correction | None], None],
    ) -> None:
        """The driver is silent: each run not reported over (and not yet
        estimated) counts what it last said (``progress``; a run it did not
        name, none), its motor uncertain by an unknown amount. ``correct``
        applies each run's correction to the counters, in turn."""
        for run_id, (run, _) in list(self.in_driver.items()):
            if run_id in self._estimated:
                continue
            planned = ledger.engine_count(run_id)
            made = progress.get(run_id, 0) if progress is not None else planned or 0
            made = made if planned is None else min(made, planned)
            correct(ledger.driver_final(RunDone(run_id, run.motor, run.direction, made)))
            self._estimated[run_id] = made
            self.mark(RunDone(run_id, run.motor, run.direction, made, None))

    def lost(
        self, progress: Mapping[int, int] | None, now_ns: int, ledger: Ledger
    ) -> list[RunDone]:
        """The driver is gone at ``now_ns``: a report for each run it had not
        reported over, as it last said (``progress``), bounded by what it may
        have made since (the steps due by ``now_ns``); without ``progress``,
        the steps due (at most the plan's count), which is also the bound: it
        made between none and those (a run not yet due made none, exactly).
        A run already estimated while silent keeps its estimate, unbounded."""
        estimates = []
        for run_id, (run, shift) in list(self.in_driver.items()):
            estimate = self._estimated.get(run_id)
            # At most the steps due by now; and, unless it was silent (it may
            # have stepped past the plan's stop before it read it), its count
            # in the plan.
            upper = run.steps_until(now_ns - shift)
            planned = ledger.engine_count(run_id)
            if estimate is None and planned is not None:
                upper = min(upper, planned)
            if progress is None:
                if estimate is None:
                    # It made between none and the steps due: the plan's
                    # count, off by at most that many (none due: exact).
                    estimates.append(RunDone(run_id, run.motor, run.direction, upper, upper))
                else:  # a silent driver's guess: no bound known
                    estimates.append(RunDone(run_id, run.motor, run.direction, estimate, None))
                continue
            made = max(min(progress.get(run_id, 0), upper), estimate or 0)
            upper = max(upper, made)
            estimates.append(RunDone(run_id, run.motor, run.direction, made, upper - made))
        return estimates


__all__ = ["Counters", "Uncertain"]
