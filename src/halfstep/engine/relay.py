"""The driver's side of a session: plan changes out, the runs' ends back in.

How this works. ``Session`` (engine/session.py) owns one ``Relay`` and, with
a robot, makes it the engine's listener. It turns the engine's events into
the ``PlanChange``s the driver is sent (``take_changes``), on the driver's
time line: ``shift_ns`` after the engine's (the sum of every late set's
delay, which the session adds to as it advances). A ramped motor's runs are
its motion's, not its instructions' (decisions.md 8): each is announced,
and cut or ended, on its own. Each run's end in the engine is paired in the
``Ledger`` with the driver's ``RunDone`` (``driver_done``), and a count that
differs moves the counter through ``move`` (``correct``): expected after a
``Halt`` (``halt``) or a cut at a homing switch, news otherwise
(``take_corrections``, for the log). It is apart from the session because
it is the one translation between the engine's plan and the driver's, both
ways, and decides nothing about a line.

Invariants:
- every plan change is on the driver's time line: the engine's instants
  plus the shift in force when the change is made;
- it moves a counter only by a correction: of a run both sides have ended
  (the ledger's), or of a silent driver's estimate (engine/uncertainty.py).

Pure: no I/O, no clock; the instants come with the events.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping

from halfstep.engine import events
from halfstep.engine.engine import Listener
from halfstep.engine.home_runs import HomeRuns
from halfstep.engine.ledger import Correction, Ledger
from halfstep.engine.plan import Halt, PlanChange, Run, RunCut, RunDone, RunStarted
from halfstep.engine.ramping import shifted
from halfstep.engine.uncertainty import Counters
from halfstep.protocol.model import Motor


class Relay:
    """Events in, plan changes out; ``RunDone`` in, corrections out.

    ``move(motor, counted, moved)`` applies a correction: the counter by
    ``counted`` half-steps, the position by ``moved``."""

    def __init__(
        self,
        listener: Listener | None,
        home_runs: HomeRuns,
        counters: Counters,
        move: Callable[[Motor, int, int], None],
    ) -> None:
        self.shift_ns = 0
        self._listener = listener
        self._home_runs = home_runs
        self._counters = counters
        self._move = move
        self._changes: list[PlanChange] = []
        self._ledger = Ledger()
        self._corrections: list[Correction] = []
        self._halted: set[int] = set()  # runs a Halt ended: a correction is expected
        self._reset_ns: int | None = None  # the last C!!: steps due by then count no more

    @property
    def pending(self) -> bool:
        return bool(self._changes)

    @property
    def unpaired(self) -> int:
        return len(self._ledger)

    def take_changes(self) -> list[PlanChange]:
        changes, self._changes = self._changes, []
        return changes

    def take_corrections(self) -> list[Correction]:
        corrections, self._corrections = self._corrections, []
        return corrections

    def halt(self, live: Iterable[Run]) -> None:
        """``Halt`` to the driver; the runs it cuts short (``live``) are expected to differ."""
        self._changes.append(Halt())
        self._halted.update(run.run_id for run in live)

    def on_event(self, event: events.Event) -> None:
        if self._listener is not None:
            self._listener(event)
        if isinstance(event, events.InstructionStarted):
            run = event.run
            if run is not None and run.motion is None:  # a ramped run: RampRunStarted
                self._started(run)
        elif isinstance(event, events.InstructionStopped) and event.run is not None:
            # A run that ends by itself needs no cut.
            cut = event.why is not events.StopReason.ENDED
            self._ended(event.run, event.steps, event.t_ns, cut=cut)
        elif isinstance(event, events.CountersReset):
            self._reset_ns = event.t_ns
        elif isinstance(event, events.RampRunStarted):
            self._started(event.run)
        elif isinstance(event, events.RampRunOver):
            self._ended(event.run, event.steps, event.t_ns, cut=event.cut, by_count=event.by_count)
        elif isinstance(event, events.RunShortened):
            # Under way, cut ahead to stop at a limit: it ends by itself then.
            run = event.run
            self._changes.append(
                RunCut(
                    run.run_id,
                    run.motor,
                    run.count or 0,
                    event.end_ns + self.shift_ns,
                    by_count=True,
                )
            )

    def _started(self, run: Run) -> None:
        """``run`` (an instruction's or a ramped motion's) to the driver, on its time line."""
        shift = self.shift_ns
        self._counters.sent(run, shift)
        to_switch = self._home_runs.started(run)
        if shift:
            motion = run.motion
            run = dataclasses.replace(
                run,
                first_ns=run.first_ns + shift,
                motion=None if motion is None else shifted(motion, shift),
            )
        self._changes.append(RunStarted(run, to_switch=to_switch))

    def _ended(self, run: Run, steps: int, t_ns: int, *, cut: bool, by_count: bool = False) -> None:
        """``run`` ended in the engine after ``steps`` (``cut``: at ``t_ns``, early;
        ``by_count``: to ``steps`` even where the driver runs it late)."""
        if cut:
            self._changes.append(
                RunCut(run.run_id, run.motor, steps, t_ns + self.shift_ns, by_count=by_count)
            )
        self.correct(self._ledger.engine_final(run, steps))

    def driver_done(self, done: Iterable[RunDone]) -> None:
        for item in done:
            known, estimate = self._counters.done(item.run_id)
            if estimate is not None and known is not None:
                # Its own report after the session estimated it (it was silent):
                # the counter moves from the estimate to what it says.
                if item.steps != estimate:
                    self.correct(Correction(known[0], estimate, item.steps, expected=True))
            else:
                self.correct(self._ledger.driver_final(item))
            self._halted.discard(item.run_id)
            self._counters.mark(item)
            self._home_runs.done(item)

    def silent(self, progress: Mapping[int, int] | None) -> None:
        """The driver is silent: its runs count what it last said (``Counters.silent``)."""
        self._counters.silent(progress, self._ledger, self.correct)

    def lost(self, progress: Mapping[int, int] | None, now_ns: int) -> None:
        """The driver is gone: its runs end as ``Counters.lost`` estimates them."""
        self.driver_done(self._counters.lost(progress, now_ns, self._ledger))

    def correct(self, correction: Correction | None) -> None:
        if correction is None:
            return
        if correction.run_id in self._halted or self._home_runs.to_switch(correction.run_id):
            # Told to stop at once, or cut by the driver at the switch: no news.
            correction = dataclasses.replace(correction, expected=True)
        delta = correction.counted_delta(self._reset_ns)
        sign = correction.run.direction  # the position follows every step, since a C!! too
        self._move(correction.motor, sign * delta, sign * correction.delta)
        self._corrections.append(correction)


__all__ = ["Relay"]
