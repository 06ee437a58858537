"""The ramped motors' motions: their runs in order, cut, folded and slowed to rest.

A helper the ``Engine`` owns (``engine/engine.py``): a motor with ``accel``
(decisions.md 8) has a motion of its own, a few ``RampRun`` s in order (the
first maybe under way), each a ``_Segment`` with the ``Run`` announced for
its steps. Time is an argument, as in the engine; the engine's counters
(``base``) are shared, so a cut or a fold adds the steps made to them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction

from halfstep.engine.events import Event, RampRunOver, RampRunStarted
from halfstep.engine.plan import Run
from halfstep.engine.ramp import RampRun, State, at_rest, slow_to_rest
from halfstep.protocol.model import MOTORS, Motor


@dataclass(slots=True)
class _Segment:
    """One run of a ramped motor's motion (``run`` ``None``: it makes no step)."""

    ramp: RampRun
    run: Run | None
    end_ns: int | None  # from when the motor is at rest (None: never)


def _floor(x: Fraction) -> int:
    return x.numerator // x.denominator


class Motions:
    """Every ramped motor's motion, and the state a stopped one slows from."""

    def __init__(
        self,
        accel: list[Fraction | None],
        base: list[int],
        next_run_id: Callable[[], int],
        emit: Callable[[Event], None] | None,
    ) -> None:
        self.accel = accel
        self.ramped = tuple(m for m in MOTORS if accel[m] is not None)
        self._base = base  # the engine's: counters not counting the motion's runs
        self._next_run_id = next_run_id
        self._emit = emit
        self.segments: list[list[_Segment]] = [[] for _ in MOTORS]
        # A motor stopped at this instant: the state it slows to rest from,
        # once the instant is through and nothing new started it.
        self.pending: list[State | None] = [None] * len(MOTORS)
        self.fastest = [0] * len(MOTORS)  # the interval each ramped motor last moved toward

    def halt_all(self, now_ns: int) -> None:
        """Every ramped motor stops at once, with no slow-down."""
        for motor in self.ramped:
            self.halt(motor, now_ns)

    def halt(self, motor: Motor, now_ns: int) -> None:
        """A ramped ``motor`` stops at once, with no slow-down."""
        self.pending[motor] = None
        if self.segments[motor]:
            self.take_state(motor, now_ns)

    def add(
        self,
        motor: Motor,
        ramps: tuple[RampRun, ...],
        interval_ns: int,
        set_index: int | None,
        now_ns: int,
    ) -> tuple[Run, ...]:
        """Append ``ramps`` to ``motor``'s motion; announce the runs with steps."""
        segments = self.segments[motor]
        runs: list[Run] = []
        for ramp in ramps:
            run = None
            if ramp.count != 0:
                # Its fastest interval: the instruction's, unless it starts
                # faster (slowing from the motion before): then its first speed's.
                interval = interval_ns
                if ramp.v0 * interval_ns > 1:
                    interval = max(1, _floor(1 / ramp.v0))
                run = Run(
                    self._next_run_id(),
                    motor,
                    ramp.direction,
                    ramp.time_of_step(1),
                    interval,
                    ramp.count,
                    ramp,
                )
                runs.append(run)
                if self._emit is not None:
                    self._emit(RampRunStarted(now_ns, run, set_index))
            segments.append(_Segment(ramp, run, ramp.end_ns))
        return tuple(runs)

    def take_state(self, motor: Motor, t_ns: int) -> State:
        """Cut ``motor``'s motion at ``t_ns`` (the steps due by then are made,
        none after) and return the exact state it was in then."""
        segments = self.segments[motor]
        state = at_rest(t_ns)
        for seg in segments:
            ramp, run = seg.ramp, seg.run
            if ramp.t0 <= t_ns:
                kept, state = ramp.cut(t_ns)
            else:
                kept = 0
            if run is not None:
                kept = run.steps_until(t_ns)
                self._base[motor] += run.direction * kept
                if self._emit is not None:
                    self._emit(RampRunOver(t_ns, run.truncated(t_ns), kept, True))
        segments.clear()
        return state

    def fold(self, now_ns: int) -> None:
        """End the ramped runs whose motion is over by now (all steps made)."""
        for motor in self.ramped:
            segments = self.segments[motor]
            while segments:
                seg = segments[0]
                if seg.end_ns is None or seg.end_ns > now_ns:
                    break
                segments.pop(0)
                run = seg.run
                if run is not None:
                    steps = run.count or 0
                    self._base[motor] += run.direction * steps
                    if self._emit is not None:
                        self._emit(RampRunOver(seg.end_ns, run, steps, False))

    def slow_down_stopped(self, now_ns: int) -> None:
        """Motors stopped at this instant and given nothing new slow to rest."""
        pending = self.pending
        for motor in self.ramped:
            state = pending[motor]
            if state is not None:
                pending[motor] = None
                accel = self.accel[motor]
                assert accel is not None
                # Never faster than the rate it moved at (a creep speeds up: ramp.py).
                interval = self.fastest[motor] or None
                slow = slow_to_rest(state, accel, interval)
                self.add(motor, (slow,), self.fastest[motor], None, now_ns)
