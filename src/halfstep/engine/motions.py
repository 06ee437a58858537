"""The ramped motors: their instructions' start and stop, and their motions.

A helper the ``Engine`` owns (``engine/engine.py``), apart from it because a
motor with ``accel`` (decisions.md 8) moves by rules of its own: its motion
is its own, not its instruction's, a few ``RampRun`` s in order (the first
maybe under way), each a ``_Segment`` with the ``Run`` announced for its
steps. An instruction starts from the exact state the motion is in
(``engine/ramping.py`` plans it); one stopped before its end cuts the
motion there, and the motor slows to rest unless something new takes it at
that instant. The chain (which instruction, which set, when) stays the
engine's; what an instruction does to a ramped motor is here. Time is an
argument, as in the engine; the engine's per-motor books (counters not
counting the motions, offsets, carries, limit stops) are shared, so a cut
or a fold adds the steps made to them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction

from halfstep.engine.chain import Active
from halfstep.engine.events import Event, InstructionStarted, RampRunOver, RampRunStarted
from halfstep.engine.limits import Bounds, LimitStop
from halfstep.engine.plan import Run
from halfstep.engine.ramp import RampRun, State, at_rest, slow_to_rest
from halfstep.engine.ramping import end_position, plan_motor, reach, rest_on
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.model import MOTORS, Instruction, Motor, Rotation


@dataclass(slots=True)
class _Segment:
    """One run of a ramped motor's motion (``run`` ``None``: it makes no step)."""

    ramp: RampRun
    run: Run | None
    end_ns: int | None  # from when the motor is at rest (None: never)


class Motions:
    """Every ramped motor's motion, the instructions started and stopped on
    it, and the state a stopped one slows from."""

    def __init__(
        self,
        arm: ArmSpec,
        accel: list[Fraction | None],
        *,
        base: list[int],
        offset: list[int],
        carry: list[Fraction],
        limit_stops: list[LimitStop],
        next_run_id: Callable[[], int],
        cut: Callable[[], None],
        emit: Callable[[Event], None] | None,
    ) -> None:
        self.accel = accel
        self.ramped = tuple(m for m in MOTORS if accel[m] is not None)
        self._arm = arm
        self._base = base  # the engine's: counters not counting the motion's runs
        self._offset = offset  # the engine's: position - counter
        self._carry = carry  # the engine's: read here, set when an instruction completes
        self._limit_stops = limit_stops  # the engine's, taken by the Session
        self._next_run_id = next_run_id
        self._cut = cut  # told once a motion is cut: the engine forgets its deadlines
        self._emit = emit
        self.segments: list[list[_Segment]] = [[] for _ in MOTORS]
        # A motor stopped at this instant: the state it slows to rest from,
        # once the instant is through and nothing new started it.
        self._pending: list[State | None] = [None] * len(MOTORS)
        self._fastest = [0] * len(MOTORS)  # the interval each ramped motor last moved toward

    # -- instructions ---------------------------------------------------------

    def start(
        self,
        set_index: int,
        motor: Motor,
        instruction: Instruction,
        *,
        t0: int,
        interval_ns: int,
        limits: Bounds | None,
        now_ns: int,
    ) -> Active:
        """Start ``instruction`` on the ramped ``motor`` at ``t0``, planned from
        the state its motion is in then (``limits``: the soft limits that hold)."""
        accel = self.accel[motor]
        assert accel is not None
        state: State | None = None
        if instruction.rotation is not Rotation.STOP:
            # N plans nothing: a moving motor keeps slowing to rest.
            state = self._pending[motor]
            self._pending[motor] = None
            if state is None:
                state = self.take_state(motor, t0)
        counter = self.counter(motor, now_ns)
        planned = plan_motor(
            instruction,
            self._arm[motor],
            accel,
            state,
            t0_ns=t0,
            interval_ns=interval_ns,
            counter=counter,
            carry=self._carry[motor],
            position=counter + self._offset[motor],
            limits=limits,
        )
        runs: tuple[Run, ...] = ()
        if planned.runs is not None:
            runs = self.add(motor, planned.runs, interval_ns, set_index, now_ns)
            self._fastest[motor] = interval_ns
        if planned.limit is not None:
            self._limit_stops.append(LimitStop(t0, motor, *planned.limit))
        end_ns = planned.end_ns
        if self._emit is not None:
            first = runs[0] if runs else None
            self._emit(InstructionStarted(t0, set_index, motor, instruction, first, end_ns))
        return Active(instruction, motor, t0, end_ns, None, planned.carry_after, ramp_runs=runs)

    def stop(self, active: Active, t_ns: int, completed: bool) -> None:
        """End a ramped motor's instruction at ``t_ns``: its motion goes on if
        it ``completed`` (or was an ``N``); else it is cut here and slows to
        rest (once the instant is through, if nothing new takes the motor)."""
        if not completed and active.instruction.rotation is not Rotation.STOP:
            state = self.take_state(active.motor, t_ns)
            self._pending[active.motor] = None if state.at_rest else state

    # -- motions --------------------------------------------------------------

    def counter(self, motor: Motor, now_ns: int) -> int:
        """``motor``'s counter at ``now_ns``: its base plus its runs' steps due by then."""
        return self._base[motor] + sum(
            seg.run.direction * seg.run.steps_until(now_ns)
            for seg in self.segments[motor]
            if seg.run is not None
        )

    def first_run(self, motor: Motor) -> Run | None:
        """The run of ``motor``'s motion under way or next, if it makes a step."""
        for seg in self.segments[motor]:
            if seg.run is not None:
                return seg.run
        return None

    def next_end(self, over: int | None, now_ns: int) -> int | None:
        """``over``, or the end of a ramped run under way if that comes first
        (not earlier than ``now_ns``): a run that comes to its end is over then."""
        for motor in self.ramped:
            segments = self.segments[motor]
            if segments:
                end = segments[0].end_ns
                if end is not None and (over is None or end < over):
                    over = max(end, now_ns)
        return over

    def halt_all(self, now_ns: int) -> None:
        """Every ramped motor stops at once, with no slow-down."""
        for motor in self.ramped:
            self.halt(motor, now_ns)

    def halt(self, motor: Motor, now_ns: int) -> None:
        """A ramped ``motor`` stops at once, with no slow-down."""
        self._pending[motor] = None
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
                v0 = ramp.v0  # v0 * interval_ns > 1, in integers (a Fraction product is slow)
                if v0.numerator * interval_ns > v0.denominator:
                    interval = max(1, v0.denominator // v0.numerator)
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

    def hold(
        self, motor: Motor, limits: Bounds, active: Active | None, set_index: int, now_ns: int
    ) -> bool:
        """A driver's correction moved ``motor``: if its motion, planned from
        where the engine thought it was, would now step past the limit of the
        way it ends going (a slow-down the other way before it, a reversal,
        is not checked, as when it started), plan it again from its state at
        ``now_ns`` to rest on that limit (``rest_on``: one too fast to rest on
        it stops beyond it, as near as it can, as a move does as it starts;
        one that would stop no nearer than planned, a slow-down already, goes
        on as it is). ``active``, its instruction under way (in set
        ``set_index``), then ends once the motor rests. Whether it did."""
        segments = self.segments[motor]
        if not segments:
            return False
        # The base does not count the motion's runs: the position at their start.
        low, high = reach(
            tuple(seg.ramp for seg in segments), self._base[motor] + self._offset[motor]
        )
        # The limit of the way the motion ends going, as when it started
        # (ramping.plan_motor): a slow-down the other way before it (a
        # reversal) is what the motor cannot help, not a move to stop.
        direction = next(
            (seg.ramp.direction for seg in reversed(segments) if seg.ramp.count != 0),
            segments[-1].ramp.direction,
        )
        bound = limits[1] if direction > 0 else limits[0]
        far = high if direction > 0 else low
        if bound is None or (far is not None and (far - bound) * direction <= 0):
            return False
        accel = self.accel[motor]
        assert accel is not None
        interval = self._fastest[motor]
        position = self.counter(motor, now_ns) + self._offset[motor]
        ramps = rest_on(
            self._state_at(motor, now_ns),
            direction=direction,
            bound=bound,
            position=position,
            interval_ns=interval,
            accel=accel,
        )
        if far is not None and (end_position(ramps, position) - far) * direction >= 0:
            # Too fast to stop any nearer (a slow-down already): it goes on as planned.
            return False
        # By count: the driver, late after a stall, goes on to where the new
        # plan starts (its steps are a position, not a time).
        self.take_state(motor, now_ns, by_count=True)
        live = active is not None and not active.ended
        runs = self.add(motor, ramps, interval, set_index if live else None, now_ns)
        stop = LimitStop.going(now_ns, motor, end_position(ramps, position), direction)
        self._limit_stops.append(stop)
        if active is not None and live:
            kept = tuple(run.truncated(now_ns) for run in active.ramp_runs)
            active.ramp_runs = (*kept, *runs)
            active.end_ns = ramps[-1].end_ns if ramps else now_ns
            active.carry_after = None
        return True

    def _state_at(self, motor: Motor, t_ns: int) -> State:
        """The exact state ``motor``'s motion is in at ``t_ns`` (as ``take_state``, no cut)."""
        state = at_rest(t_ns)
        for seg in self.segments[motor]:
            if seg.ramp.t0 <= t_ns:
                state = seg.ramp.cut(t_ns)[1]
        return state

    def take_state(self, motor: Motor, t_ns: int, *, by_count: bool = False) -> State:
        """Cut ``motor``'s motion at ``t_ns`` (the steps due by then are made,
        none after; ``by_count``: those steps even where a driver runs it
        late) and return the exact state it was in then."""
        state = self._state_at(motor, t_ns)
        segments = self.segments[motor]
        for seg in segments:
            run = seg.run
            if run is not None:
                kept = run.steps_until(t_ns)
                self._base[motor] += run.direction * kept
                if self._emit is not None:
                    self._emit(RampRunOver(t_ns, run.truncated(t_ns), kept, True, by_count))
        segments.clear()
        self._cut()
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
        pending = self._pending
        for motor in self.ramped:
            state = pending[motor]
            if state is not None:
                pending[motor] = None
                accel = self.accel[motor]
                assert accel is not None
                # Never faster than the rate it moved at (a creep speeds up: ramp.py).
                interval = self._fastest[motor] or None
                slow = slow_to_rest(state, accel, interval)
                self.add(motor, (slow,), self._fastest[motor], None, now_ns)
