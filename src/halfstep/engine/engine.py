"""The instruction chain and the motion plan (docs/protocol.md, sections 3-5).

How this works. Time is an argument: every entry point takes ``now_ns`` and
first advances to it, so events due at the same instant as a command happen
before the command. The chain is a current set plus a queue. The current set
holds at most one active instruction per motor; each knows when it started
(``t0_ns``), when it ends by itself (``end_ns``, or ``None``) and its ``Run``.
Nothing iterates over steps: counters are computed from runs, and the only
events are instruction ends and set ends, found by a scan of six motors.

A motor with ``accel`` (decisions.md 8) has a motion of its own instead: a
few runs in order (``engine/motions.py``), planned by each instruction from the state
the motion is in (``engine/ramping.py``), cut where an instruction stops
early and then slowing to rest, a run of no instruction; each of its runs
ends (all steps made) at a deadline of its own.

Invariants:
- at most one run per motor, owned by that motor's active instruction (for
  a ramped motor: its motion's runs follow each other, none owned);
- a motor's counter = its base + direction * (steps of its run due by now)
  (for a ramped motor, summed over its motion's runs);
- the current set exists exactly when the chain is not empty;
- a set that is over is gone, and the next one started at the instant the last
  one was over (not when the engine noticed);
- a rejected command changes nothing.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from decimal import Decimal
from fractions import Fraction

from halfstep.engine.events import (
    CountersReset,
    Event,
    InstructionStarted,
    InstructionStopped,
    QueueDropped,
    SetEnd,
    SetOver,
    SetStarted,
    StopReason,
)
from halfstep.engine.limits import LimitStop, bounds, clip
from halfstep.engine.motion import NO_CARRY, plan_instruction
from halfstep.engine.motions import Motions
from halfstep.engine.plan import Run
from halfstep.engine.ramp import RampRun, State
from halfstep.engine.ramping import accel_of, plan_motor
from halfstep.engine.views import InstructionView, QueuedView, SetView
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.model import (
    MOTORS,
    Action,
    ChainModifier,
    Command,
    Instruction,
    InstructionSet,
    Motor,
    Rotation,
    SpecialAction,
    SpecialKind,
    WaitMode,
)
from halfstep.protocol.replies import OK, Counters, Error, Reply

# Sets waiting in the queue at most: bounds memory (a few hundred bytes each)
# while leaving room for any scripted sequence a frontend sends in one go.
MAX_QUEUED_SETS = 250_000

# Dropped queues are freed a slice at a time, so a cancel costs the same with
# 100,000 sets queued as with one.
_RELEASE_PER_CALL = 512

Listener = Callable[[Event], None]

_MAX_INTERVALS = 1024


@dataclass(slots=True)
class _Active:
    """One motor's instruction in the current set."""

    instruction: Instruction
    motor: Motor
    t0_ns: int
    end_ns: int | None  # when it ends by itself; None: never
    run: Run | None
    carry_after: Fraction | None  # the motor's carry once it completes (H, D moves)
    ended: bool = False
    ramp_runs: tuple[Run, ...] = ()  # a ramped motor's: the runs this instruction planned


@dataclass(slots=True)
class _Set:
    index: int
    wait_mode: WaitMode  # W or N only
    source: InstructionSet
    actives: dict[Motor, _Active]


def _floor(x: Fraction) -> int:
    return x.numerator // x.denominator


class Engine:
    """The arm's brain in virtual time: commands in, replies and runs out."""

    def __init__(
        self, arm: ArmSpec = DEFAULT_ARM, now_ns: int = 0, listener: Listener | None = None
    ) -> None:
        self._arm = arm
        self._now_ns = now_ns
        self._listener = listener
        self._base = [0] * len(MOTORS)  # counter, not counting the active run
        # position - counter: positions follow every step; C!! moves it, not them.
        self._offset = [0] * len(MOTORS)
        self._homed = [False] * len(MOTORS)
        self._homing: set[Motor] = set()  # being homed on a switch: no limit holds
        self._limited = any(arm[m].has_limits for m in MOTORS)  # else: no clip at all
        self._limit_stops: list[LimitStop] = []
        self._carry = [NO_CARRY] * len(MOTORS)
        self._runs: list[Run | None] = [None] * len(MOTORS)
        self._current: _Set | None = None
        # The current set's raw over instant and its earliest instruction end,
        # remembered until the chain changes (``_changed``): every line asks.
        self._due: tuple[int | None, int | None] | None = None
        self._queue: deque[QueuedView] = deque()
        self._dropped: list[deque[QueuedView]] = []
        self._set_count = 0
        self._run_count = 0
        # Step interval by (motor, period): frontends use a handful of periods.
        self._intervals: dict[tuple[Motor, Decimal], int] = {}
        # Ramps (decisions.md 8): a ramped motor's motion is its own, a few
        # runs in order (the first maybe under way), planned by each
        # instruction from the state the motion is in, and slowing to rest
        # (``_pending`` until the instant is through) once one is stopped.
        self._accel = [accel_of(arm[m].accel) for m in MOTORS]
        self._motions = Motions(self._accel, self._base, self._next_run_id, listener)
        self._ramped = self._motions.ramped
        self._pending = self._motions.pending
        self._fastest = self._motions.fastest

    # -- inspection -------------------------------------------------------

    @property
    def arm(self) -> ArmSpec:
        return self._arm

    @property
    def now_ns(self) -> int:
        """The instant the engine has advanced to."""
        return self._now_ns

    @property
    def idle(self) -> bool:
        """True when the chain is empty."""
        return self._current is None

    def counters(self) -> tuple[int, ...]:
        """Each motor's signed half-step counter at ``now_ns``."""
        return tuple(self._counter(m) for m in MOTORS)

    def positions(self) -> tuple[int, ...]:
        """Each motor's position in half-steps at ``now_ns`` (decisions.md 9)."""
        return tuple(self._counter(m) + self._offset[m] for m in MOTORS)

    @property
    def limited(self) -> bool:
        """Whether any motor has soft limits (engine/limits.py)."""
        return self._limited

    def homed(self) -> tuple[bool, ...]:
        """Whether each motor was homed (``HOME HERE``): its soft limits hold."""
        return tuple(self._homed)

    def moving(self, motor: Motor) -> bool:
        """Whether ``motor`` has a run with steps still due."""
        run = self._runs[motor]
        if run is None:
            run = self._motion_run(motor)
        return run is not None and (run.count is None or run.steps_until(self._now_ns) < run.count)

    def home_here(self, motor: Motor) -> None:
        """Mark ``motor`` homed where it stands, at its ``home_position``."""
        self._offset[motor] = self._arm[motor].home_position - self._counter(motor)
        self._homed[motor] = True
        self._homing.discard(motor)

    def start_homing(self, motor: Motor) -> None:
        """``motor`` is being homed on its switch (engine/homing.py): it is no
        longer homed, and no soft limit holds for it until ``home_here``."""
        self._homed[motor] = False
        self._homing.add(motor)

    def stop_homing(self, motor: Motor) -> None:
        """Homing ``motor`` is over (homed, or failed): its limits hold as before."""
        self._homing.discard(motor)

    def take_limit_stops(self) -> list[LimitStop]:
        """The moves planned to stop at a soft limit since the last call."""
        stops, self._limit_stops = self._limit_stops, []
        return stops

    def carry(self, motor: Motor) -> Fraction:
        """The fraction of a half-step this motor's earlier moves left over."""
        return self._carry[motor]

    def plan(self) -> tuple[Run | None, ...]:
        """Each motor's current run, or ``None``: what a robot driver executes
        (for a ramped motor, the run of its motion under way or next)."""
        if not self._ramped:
            return tuple(self._runs)
        return tuple(
            run if run is not None else self._motion_run(motor)
            for motor, run in zip(MOTORS, self._runs, strict=True)
        )

    def motion(self, motor: Motor) -> tuple[RampRun, ...]:
        """A ramped motor's motion from now: its runs under way and to come
        (their steps due by now are counted); ``()`` at rest or without ramps."""
        return tuple(seg.ramp for seg in self._motions.segments[motor])

    def live_runs(self) -> list[Run]:
        """Every run announced whose steps may still be due: a driver's whole plan."""
        runs = [run for run in self._runs if run is not None]
        for motor in self._ramped:
            runs.extend(seg.run for seg in self._motions.segments[motor] if seg.run is not None)
        return runs

    def halt_motions(self) -> None:
        """Every ramped motor stops at once, ramps or not (``R!!``, a fault, a
        halt): its runs are cut at the instant reached, with no slow-down."""
        self._motions.halt_all(self._now_ns)
        self._due = None

    def halt_motion(self, motor: Motor) -> None:
        """``motor`` stops at once if it ramps (a driver stopped it at its
        switch while homing): its runs are cut at the instant reached, with no
        slow-down, and it is at rest; a motor without ramps is left as it is
        (an instruction that replaces its own stops it dead)."""
        if motor in self._ramped:
            self._motions.halt(motor, self._now_ns)
            self._due = None

    def current_set(self) -> SetView | None:
        current = self._current
        if current is None:
            return None
        views = tuple(
            InstructionView(
                a.motor, a.instruction, a.t0_ns, a.end_ns, a.ended, a.run, a.carry_after
            )
            for a in current.actives.values()
        )
        return SetView(current.index, current.wait_mode, views)

    @property
    def queue_length(self) -> int:
        return len(self._queue)

    def queued_sets(self, limit: int | None = None) -> tuple[QueuedView, ...]:
        """The queued sets in order (the first ``limit`` of them)."""
        count = len(self._queue) if limit is None else min(limit, len(self._queue))
        return tuple(itertools.islice(self._queue, count))

    def next_deadline(self) -> int | None:
        """The next instant at which something happens by itself, if any."""
        over, first_end = self._due if self._due is not None else self._scan_due()
        if over is not None and over < self._now_ns:
            over = self._now_ns  # a merge can make a set over "at once": not earlier
        if first_end is not None and (over is None or first_end < over):
            over = first_end
        if self._ramped:  # a ramped run that comes to its end is over then
            for motor in self._ramped:
                segments = self._motions.segments[motor]
                if segments:
                    end = segments[0].end_ns
                    if end is not None and (over is None or end < over):
                        over = max(end, self._now_ns)
        return over

    def _scan_due(self) -> tuple[int | None, int | None]:
        current = self._current
        first_end: int | None = None
        over: int | None = None
        if current is not None:
            over = self._over_raw(current)
            for active in current.actives.values():
                end_ns = active.end_ns
                if (
                    not active.ended
                    and end_ns is not None
                    and (first_end is None or end_ns < first_end)
                ):
                    first_end = end_ns
        self._due = (over, first_end)
        return self._due

    def set_over_ns(self) -> int | None:
        """When the current set is over (the next one then starts), if known."""
        over = (self._due if self._due is not None else self._scan_due())[0]
        return over if over is None or over > self._now_ns else self._now_ns

    # -- driving ----------------------------------------------------------

    def advance(self, now_ns: int, *, max_sets: int | None = None) -> bool:
        """Let time pass up to ``now_ns``, handling everything due by then.

        With ``max_sets``, at most that many sets end in this call (a chain of
        sets that take no time can hold thousands that are over at once):
        ``False`` means time stopped at the instant reached, with more due by
        ``now_ns``; call again. ``True``: the engine is at ``now_ns``.
        """
        if now_ns < self._now_ns:
            raise ValueError(f"time goes forward only: {now_ns} < {self._now_ns}")
        budget = max_sets
        while True:
            due = self.next_deadline()
            if due is None or due > now_ns:
                break
            self._now_ns = max(due, self._now_ns)
            budget = self._settle(budget)
            if budget == 0:
                next_due = self.next_deadline()
                if next_due is not None and next_due <= now_ns:
                    return False
        self._now_ns = now_ns
        self._release_dropped()
        return True

    def apply(self, command: Command, now_ns: int) -> Reply:
        """Advance to ``now_ns``, then apply ``command``; return its reply.

        ``command`` must be valid for this arm (from ``protocol.parse`` or
        ``protocol.check``). A command the chain cannot take gets an ``Error``
        reply and changes nothing.
        """
        self.advance(now_ns)
        return self.execute(command)

    def execute(self, command: Command) -> Reply:
        """Apply ``command`` at the instant reached (``now_ns``), with no advance:
        for a caller that has just advanced (``apply`` is both)."""
        if isinstance(command, SpecialAction):
            return self._special(command.kind)
        return self._modify(command)

    # -- commands ---------------------------------------------------------

    def _special(self, kind: SpecialKind) -> Reply:
        if kind is SpecialKind.INFO:
            return Counters(self.counters())
        if kind is SpecialKind.COUNTER_RESET:
            self._reset_counters()
        else:
            self.halt_motions()  # R!! stops every motor at once, ramps or not
            self._stop_everything(SetEnd.REINIT)
        return OK

    def _modify(self, command: ChainModifier) -> Reply:
        action = command.action
        mode = command.wait_mode
        current = self._current
        if action is Action.APPEND and current is not None:
            if len(self._queue) >= MAX_QUEUED_SETS:
                return Error(f"the chain is full: {MAX_QUEUED_SETS} sets are queued already")
            self._set_count += 1
            default = WaitMode.WAIT if mode is WaitMode.DEFAULT else mode
            self._queue.append(QueuedView(self._set_count, default, command.instruction_set))
            return OK
        if action is Action.MERGE and current is not None:
            self._merge(current, command)
        else:
            if action is Action.CANCEL:
                self._stop_everything(SetEnd.CANCELLED)
            self._set_count += 1
            default = WaitMode.WAIT if mode is WaitMode.DEFAULT else mode
            self._start_set(self._set_count, default, command.instruction_set, self._now_ns)
        self._settle()
        return OK

    def _merge(self, current: _Set, command: ChainModifier) -> None:
        self._due = None
        now = self._now_ns
        if command.wait_mode is not WaitMode.DEFAULT:
            current.wait_mode = command.wait_mode
        for instruction in command.instruction_set.instructions:
            for motor in instruction.motors:
                old = current.actives.get(motor)
                if old is not None and not old.ended:
                    self._stop(current, old, now, StopReason.REPLACED)
                current.actives[motor] = self._start(current.index, motor, instruction, now)
        self._due = None

    def drop_chain(self, *, halt: bool = True) -> None:
        """End the current set and drop the queue at the instant reached.

        For a halt while a chain of sets that take no time is due
        (``advance`` returned ``False``): none of them is worked through.
        Every motor stops at once (a halt), ramped or not; with ``halt``
        false (a cancel, decisions.md 8) a moving ramped motor slows to rest
        from there instead, as after any cancel.
        """
        if halt:
            self.halt_motions()
        self._stop_everything(SetEnd.CANCELLED)
        if not halt and self._ramped:
            self._motions.slow_down_stopped(self._now_ns)

    def correct(self, motor: Motor, delta: int, moved: int | None = None) -> None:
        """Move ``motor``'s counter by ``delta`` half-steps, with no motion.

        For the steps a driver really made when they differ from the plan (a
        cut delivered late, a fault): the counter then counts what the motor
        did (docs/server.md, "Timing"). Its position moves by ``moved`` (by
        default ``delta``: the two differ for steps due before a ``C!!``,
        which the counter no longer counts). Nothing else changes.
        """
        self._base[motor] += delta
        if moved is not None:
            self._offset[motor] += moved - delta

    def _reset_counters(self) -> None:
        now = self._now_ns
        for motor in MOTORS:
            counter = self._counter(motor)
            self._offset[motor] += counter
            self._base[motor] -= counter
        if self._listener is not None:
            self._emit(CountersReset(now))
        current = self._current
        if current is not None:
            for active in current.actives.values():
                if not active.ended and active.instruction.rotation is Rotation.INITIAL:
                    self._stop(current, active, now, StopReason.COUNTER_RESET)
            self._settle()

    def _stop_everything(self, why: SetEnd) -> None:
        """Stop the current set now and drop the queue (C action, R!!)."""
        current = self._current
        if current is not None:
            self._finish_set(current, self._now_ns, why)
        if self._queue:
            if self._listener is not None:
                self._emit(QueueDropped(self._now_ns, len(self._queue)))
            self._dropped.append(self._queue)
            self._queue = deque()
        self._current = None
        self._due = None

    # -- time -------------------------------------------------------------

    def _settle(self, budget: int | None = None) -> int | None:
        """Bring the chain up to ``now_ns``; return what is left of ``budget``.

        Ramped runs that are over by now end first; then instructions whose
        end is due stop; then, if the current set is over, it ends and the
        next one starts at this same instant, and so on for sets that are
        over at once, ``budget`` sets at most (``None``: no limit). A ramped
        motor stopped at this instant and given nothing new slows to rest.
        """
        ramped = self._ramped
        if ramped:
            self._motions.fold(self._now_ns)
        now = self._now_ns
        while (current := self._current) is not None:
            for active in current.actives.values():
                if not active.ended and active.end_ns is not None and active.end_ns <= now:
                    self._stop(current, active, active.end_ns, StopReason.ENDED)
            over = self._over_ns(current)
            if over is None or over > now or budget == 0:
                break
            if budget is not None:
                budget -= 1
            why = SetEnd.ALL_ENDED if current.wait_mode is WaitMode.WAIT else SetEnd.FIRST_ENDED
            self._finish_set(current, now, why)
            self._current = None
            self._due = None
            if self._queue:
                nxt = self._queue.popleft()
                self._start_set(nxt.index, nxt.wait_mode, nxt.instruction_set, now)
        if ramped:
            self._motions.slow_down_stopped(self._now_ns)
        return budget

    def _over_ns(self, current: _Set) -> int | None:
        """When the current set is over, judged on its instructions as they stand."""
        over = self._over_raw(current)
        if over is None:
            return None
        # A merge can make a set over "at once": not earlier than now.
        now = self._now_ns
        return over if over > now else now

    def _over_raw(self, current: _Set) -> int | None:
        over: int | None = None
        if current.wait_mode is WaitMode.WAIT:  # the latest end, if every one has an end
            for active in current.actives.values():
                end = active.end_ns
                if end is None:
                    return None
                if over is None or end > over:
                    over = end
            assert over is not None, "a set has at least one instruction"
        else:  # the earliest end, if any
            for active in current.actives.values():
                end = active.end_ns
                if end is not None and (over is None or end < over):
                    over = end
        return over

    # -- sets and instructions --------------------------------------------

    def _start_set(self, index: int, mode: WaitMode, source: InstructionSet, t0_ns: int) -> None:
        current = _Set(index, mode, source, {})
        self._current = current
        self._due = None
        if self._listener is not None:
            self._emit(SetStarted(t0_ns, index, mode, source))
        for instruction in source.instructions:
            for motor in instruction.motors:
                current.actives[motor] = self._start(index, motor, instruction, t0_ns)
        self._due = None  # a listener may have asked while it started

    def _finish_set(self, current: _Set, t_ns: int, why: SetEnd) -> None:
        reason = StopReason.SET_OVER
        if why in (SetEnd.CANCELLED, SetEnd.REINIT):
            reason = StopReason.CANCELLED
        for active in current.actives.values():
            if not active.ended:
                if active.end_ns is not None and active.end_ns <= t_ns:
                    self._stop(current, active, active.end_ns, StopReason.ENDED)
                else:
                    self._stop(current, active, t_ns, reason)
        if self._listener is not None:
            self._emit(SetOver(t_ns, current.index, why))

    def _start(self, set_index: int, motor: Motor, instruction: Instruction, t0: int) -> _Active:
        if self._accel[motor] is not None:
            return self._start_ramped(set_index, motor, instruction, t0)
        interval_ns = self._interval_ns(motor, instruction.period)
        planned = plan_instruction(
            instruction,
            self._arm[motor],
            t0_ns=t0,
            interval_ns=interval_ns,
            counter=self._counter(motor),
            carry=self._carry[motor],
        )
        if self._limited:
            homing = motor in self._homing
            limits = None if homing else bounds(self._arm[motor], self._homed[motor])
            position = self._counter(motor) + self._offset[motor]
            planned, bound = clip(planned, limits, position, t0, interval_ns)
            if bound is not None:
                side = "max" if planned.direction > 0 else "min"
                stop = position + planned.direction * (planned.count or 0)
                self._limit_stops.append(LimitStop(t0, motor, stop, side))
        run = None
        if planned.count != 0:
            self._run_count += 1
            run = Run(
                self._run_count,
                motor,
                planned.direction,
                t0 + interval_ns,
                interval_ns,
                planned.count,
            )
            self._runs[motor] = run
        if self._listener is not None:
            self._emit(InstructionStarted(t0, set_index, motor, instruction, run, planned.end_ns))
        return _Active(instruction, motor, t0, planned.end_ns, run, planned.carry_after)

    def _interval_ns(self, motor: Motor, period: Decimal) -> int:
        """The motor's step interval at ``period``, remembered (a bounded dict)."""
        key = (motor, period)
        interval_ns = self._intervals.get(key)
        if interval_ns is None:
            if len(self._intervals) >= _MAX_INTERVALS:
                self._intervals.clear()
            interval_ns = self._intervals[key] = self._arm[motor].interval_ns(period)
        return interval_ns

    def _stop(self, current: _Set, active: _Active, t_ns: int, why: StopReason) -> None:
        """End ``active`` at ``t_ns``: the steps due by then are made, none after."""
        if self._accel[active.motor] is not None:
            self._stop_ramped(current, active, t_ns, why)
            return
        motor = active.motor
        run = active.run
        steps = 0
        if run is not None:
            run = run.truncated(t_ns)
            steps = run.count or 0
            self._base[motor] += run.direction * steps
            self._runs[motor] = None
            active.run = run
        self._close(active, t_ns, active.end_ns is not None and active.end_ns <= t_ns)
        if self._listener is not None:
            self._emit_stopped(current, active, t_ns, run, steps, self._base[motor], why)

    def _close(self, active: _Active, t_ns: int, completed: bool) -> None:
        """Mark ``active`` ended at ``t_ns``; one that ran its course leaves its carry."""
        if completed and active.carry_after is not None:
            self._carry[active.motor] = active.carry_after
        active.ended = True
        active.end_ns = t_ns
        self._due = None

    def _emit_stopped(  # noqa: PLR0917 (the event's fields, in its order)
        self,
        current: _Set,
        active: _Active,
        t_ns: int,
        run: Run | None,
        steps: int,
        counter: int,
        why: StopReason,
    ) -> None:
        self._emit(
            InstructionStopped(
                t_ns, current.index, active.motor, active.instruction, run, steps, counter, why
            )
        )

    def _counter(self, motor: Motor) -> int:
        run = self._runs[motor]
        if run is None:
            segments = self._motions.segments[motor]
            if segments:  # a ramped motor's motion: its runs' steps due by now
                now = self._now_ns
                return self._base[motor] + sum(
                    seg.run.direction * seg.run.steps_until(now)
                    for seg in segments
                    if seg.run is not None
                )
            return self._base[motor]
        return self._base[motor] + run.direction * run.steps_until(self._now_ns)

    # -- ramped motors (decisions.md 8, engine/ramping.py) -------------------

    def _motion_run(self, motor: Motor) -> Run | None:
        for seg in self._motions.segments[motor]:
            if seg.run is not None:
                return seg.run
        return None

    def _start_ramped(
        self, set_index: int, motor: Motor, instruction: Instruction, t0: int
    ) -> _Active:
        accel = self._accel[motor]
        assert accel is not None
        interval_ns = self._interval_ns(motor, instruction.period)
        state: State | None = None
        if instruction.rotation is not Rotation.STOP:
            # N plans nothing: a moving motor keeps slowing to rest.
            state = self._pending[motor]
            self._pending[motor] = None
            if state is None:
                state = self._take_state(motor, t0)
        counter = self._counter(motor)
        limits = None
        if self._limited and motor not in self._homing:  # homing: no limit holds
            limits = bounds(self._arm[motor], self._homed[motor])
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
            runs = self._motions.add(motor, planned.runs, interval_ns, set_index, self._now_ns)
            self._fastest[motor] = interval_ns
        if planned.limit is not None:
            self._limit_stops.append(LimitStop(t0, motor, *planned.limit))
        end_ns = planned.end_ns
        if self._listener is not None:
            first = runs[0] if runs else None
            self._emit(InstructionStarted(t0, set_index, motor, instruction, first, end_ns))
        return _Active(instruction, motor, t0, end_ns, None, planned.carry_after, ramp_runs=runs)

    def _take_state(self, motor: Motor, t_ns: int) -> State:
        """Cut ``motor``'s motion at ``t_ns`` and return the exact state it was in then."""
        state = self._motions.take_state(motor, t_ns)
        self._due = None
        return state

    def _next_run_id(self) -> int:
        self._run_count += 1
        return self._run_count

    def _stop_ramped(self, current: _Set, active: _Active, t_ns: int, why: StopReason) -> None:
        """End a ramped motor's instruction: its motion goes on if it ended by
        itself (or was an ``N``); else it is cut here and slows to rest."""
        motor = active.motor
        completed = active.end_ns is not None and active.end_ns <= t_ns
        if not completed and active.instruction.rotation is not Rotation.STOP:
            state = self._take_state(motor, t_ns)
            self._pending[motor] = None if state.at_rest else state
        self._close(active, t_ns, completed)
        if self._listener is not None:
            steps = sum(run.steps_until(t_ns) for run in active.ramp_runs)
            self._emit_stopped(current, active, t_ns, None, steps, self._counter(motor), why)

    def _emit(self, event: Event) -> None:
        if self._listener is not None:
            self._listener(event)

    def _release_dropped(self) -> None:
        budget = _RELEASE_PER_CALL
        while self._dropped and budget:
            dropped = self._dropped[-1]
            while dropped and budget:
                dropped.pop()
                budget -= 1
            if not dropped:
                self._dropped.pop()
