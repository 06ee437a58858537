"""The instruction chain and the motion plan (docs/protocol.md, sections 3-5).

How this works. Time is an argument: every entry point takes ``now_ns`` and
first advances to it, so events due at the same instant as a command happen
before the command. The chain is a current set plus a queue. The current set
holds at most one active instruction per motor; each knows when it started
(``t0_ns``), when it ends by itself (``end_ns``, or ``None``) and its ``Run``.
Nothing iterates over steps: counters are computed from runs, and the only
events are instruction ends and set ends, found by a scan of six motors.

The sets and the queue are data (``engine/chain.py``). A motor with
``accel`` (decisions.md 8) has a motion of its own instead: a few runs in
order, planned by each instruction from the state the motion is in, cut
where an instruction stops early and then slowing to rest, a run of no
instruction; each of its runs ends (all steps made) at a deadline of its
own. What an instruction does to it is ``engine/motions.py``'s; the engine
hands it the instruction at the same points of the chain.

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

from collections.abc import Callable
from fractions import Fraction

from halfstep.engine.chain import Active, CurrentSet, Queue
from halfstep.engine.events import (
    CountersReset,
    Event,
    InstructionStarted,
    InstructionStopped,
    QueueDropped,
    RunShortened,
    SetEnd,
    SetOver,
    SetStarted,
    StopReason,
)
from halfstep.engine.limits import Held, LimitStop
from halfstep.engine.motion import NO_CARRY, Intervals, plan_instruction
from halfstep.engine.motions import Motions
from halfstep.engine.plan import Run
from halfstep.engine.ramp import RampRun
from halfstep.engine.ramping import accel_of
from halfstep.engine.views import QueuedView, SetView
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

Listener = Callable[[Event], None]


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
        self._held = Held(arm)  # the soft limits that hold, the stops made at them
        # Listeners called and not yet returned; corrections made meanwhile.
        self._emitting = 0
        self._deferred: list[Motor] = []
        self._carry = [NO_CARRY] * len(MOTORS)
        self._runs: list[Run | None] = [None] * len(MOTORS)
        self._current: CurrentSet | None = None
        # The current set's raw over instant and its earliest instruction end,
        # remembered until the chain changes (each change resets it): every line asks.
        self._due: tuple[int | None, int | None] | None = None
        self._queue = Queue()
        self._set_count = 0
        self._run_count = 0
        self._intervals = Intervals(arm)  # frontends use a handful of periods
        # Ramps (decisions.md 8): a ramped motor's motion is its own, a few
        # runs in order (the first maybe under way), planned by each
        # instruction from the state the motion is in, and slowing to rest
        # once one is stopped (engine/motions.py).
        self._accel = [accel_of(arm[m].accel) for m in MOTORS]
        self._motions = Motions(
            arm,
            self._accel,
            base=self._base,
            offset=self._offset,
            carry=self._carry,
            limit_stops=self._held.stops,
            next_run_id=self._next_run_id,
            cut=self._forget_due,
            emit=None if listener is None else self._emit,
        )
        self._ramped = self._motions.ramped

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
        return self._held.any

    def homed(self) -> tuple[bool, ...]:
        """Whether each motor was homed (``HOME HERE``): its soft limits hold."""
        return tuple(self._held.homed)

    def moving(self, motor: Motor) -> bool:
        """Whether ``motor`` has a run with steps still due."""
        run = self._runs[motor]
        if run is None:
            run = self._motions.first_run(motor)
        return run is not None and (run.count is None or run.steps_until(self._now_ns) < run.count)

    def home_here(self, motor: Motor) -> None:
        """Mark ``motor`` homed where it stands, at its ``home_position``."""
        self._offset[motor] = self._arm[motor].home_position - self._counter(motor)
        self._held.home(motor, homing=False)

    def start_homing(self, motor: Motor) -> None:
        """``motor`` is being homed on its switch (engine/homing.py): it is no
        longer homed, and no soft limit holds for it until ``home_here``."""
        self._held.home(motor, homing=True)

    def stop_homing(self, motor: Motor) -> None:
        """Homing ``motor`` is over (homed, or failed): its limits hold as before."""
        self._held.done_homing(motor)

    def take_limit_stops(self) -> list[LimitStop]:
        """The moves planned to stop at a soft limit since the last call."""
        return self._held.take_stops()

    def carry(self, motor: Motor) -> Fraction:
        """The fraction of a half-step this motor's earlier moves left over."""
        return self._carry[motor]

    def plan(self) -> tuple[Run | None, ...]:
        """Each motor's current run, or ``None``: what a robot driver executes
        (for a ramped motor, the run of its motion under way or next)."""
        if not self._ramped:
            return tuple(self._runs)
        return tuple(
            run if run is not None else self._motions.first_run(motor)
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
        return None if current is None else current.view()

    @property
    def queue_length(self) -> int:
        return len(self._queue)

    def queued_sets(self, limit: int | None = None) -> tuple[QueuedView, ...]:
        """The queued sets in order (the first ``limit`` of them)."""
        return self._queue.first(limit)

    def next_deadline(self) -> int | None:
        """The next instant at which something happens by itself, if any."""
        over, first_end = self._due if self._due is not None else self._scan_due()
        if over is not None and over < self._now_ns:
            over = self._now_ns  # a merge can make a set over "at once": not earlier
        if first_end is not None and (over is None or first_end < over):
            over = first_end
        if self._ramped:  # a ramped run that comes to its end is over then
            over = self._motions.next_end(over, self._now_ns)
        return over

    def _scan_due(self) -> tuple[int | None, int | None]:
        current = self._current
        self._due = (None, None) if current is None else (current.over_raw(), current.first_end())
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
            self._check_deferred()
            if budget == 0:
                next_due = self.next_deadline()
                if next_due is not None and next_due <= now_ns:
                    return False
        self._now_ns = now_ns
        self._queue.release()
        self._check_deferred()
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
            reply = self._special(command.kind)
        else:
            reply = self._modify(command)
        self._check_deferred()
        return reply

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

    def _merge(self, current: CurrentSet, command: ChainModifier) -> None:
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
        which the counter no longer counts). Then the limit check of the move
        under way (``_check_corrected``), once the engine is through with an
        event it is emitting (the relay pairs a run just cut with the report
        the driver sent first).
        """
        self._base[motor] += delta
        if moved is not None:
            self._offset[motor] += moved - delta
        if not self._held.any:
            return
        self._deferred.append(motor)
        self._check_deferred()

    def _check_deferred(self) -> None:
        """The limit check of each correction made, never from inside a listener
        (a motion or a set half changed: a cut's runs half counted)."""
        while self._deferred and not self._emitting:
            self._check_corrected(self._deferred.pop(0))

    def _check_corrected(self, motor: Motor) -> None:
        """``motor`` was corrected: its move under way, planned from where it
        was thought to be, stops at a limit it would now cross (a constant
        run by count, ``Held.within``; a motion, ``Motions.hold``)."""
        limits = self._held.of(motor)
        if limits is None:
            return
        current = self._current
        active = None if current is None else current.actives.get(motor)
        now = self._now_ns
        if self._accel[motor] is not None:
            if not self._motions.hold(motor, limits, active, current.index if current else 0, now):
                return
        else:
            run = self._runs[motor]
            if run is None or active is None or active.run is not run:
                return
            position = self._counter(motor) + self._offset[motor]
            cut = self._held.within(run, active.t0_ns, position, now)
            if cut is None:
                return
            run, end_ns = cut
            self._runs[motor] = active.run = run
            active.end_ns, active.carry_after = end_ns, None
            self._emit(RunShortened(now, run, end_ns))
        self._due = None
        self._settle(0)  # a set it ends gives way at the next advance, which has a budget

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
            self._queue.drop()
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
            over = current.over_ns(now)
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

    # -- sets and instructions --------------------------------------------

    def _start_set(self, index: int, mode: WaitMode, source: InstructionSet, t0_ns: int) -> None:
        current = CurrentSet(index, mode, source, {})
        self._current = current
        self._due = None
        if self._listener is not None:
            self._emit(SetStarted(t0_ns, index, mode, source))
        for instruction in source.instructions:
            for motor in instruction.motors:
                current.actives[motor] = self._start(index, motor, instruction, t0_ns)
        self._due = None  # a listener may have asked while it started

    def _finish_set(self, current: CurrentSet, t_ns: int, why: SetEnd) -> None:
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

    def _start(self, set_index: int, motor: Motor, instruction: Instruction, t0: int) -> Active:
        interval_ns = self._intervals.of(motor, instruction.period)
        if self._accel[motor] is not None:
            limits = self._held.of(motor) if self._held.any else None
            return self._motions.start(
                set_index,
                motor,
                instruction,
                t0=t0,
                interval_ns=interval_ns,
                limits=limits,
                now_ns=self._now_ns,
            )
        planned = plan_instruction(
            instruction,
            self._arm[motor],
            t0_ns=t0,
            interval_ns=interval_ns,
            counter=self._counter(motor),
            carry=self._carry[motor],
        )
        if self._held.any:
            position = self._counter(motor) + self._offset[motor]
            planned = self._held.clip(planned, motor, position, t0, interval_ns)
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
        return Active(instruction, motor, t0, planned.end_ns, run, planned.carry_after)

    def _stop(self, current: CurrentSet, active: Active, t_ns: int, why: StopReason) -> None:
        """End ``active`` at ``t_ns``: the steps due by then are made, none after
        (a ramped motor's motion may go on: engine/motions.py); one that ran
        its course leaves its carry."""
        motor = active.motor
        completed = active.end_ns is not None and active.end_ns <= t_ns
        ramped = self._accel[motor] is not None
        run = active.run
        steps = 0
        if ramped:
            self._motions.stop(active, t_ns, completed)
        elif run is not None:
            run = run.truncated(t_ns)
            steps = run.count or 0
            self._base[motor] += run.direction * steps
            self._runs[motor] = None
            active.run = run
        if completed and active.carry_after is not None:
            self._carry[motor] = active.carry_after
        active.ended = True
        active.end_ns = t_ns
        self._due = None
        if self._listener is not None:
            if ramped:
                steps = sum(ramp_run.steps_until(t_ns) for ramp_run in active.ramp_runs)
            counter = self._counter(motor)
            self._emit(
                InstructionStopped(
                    t_ns, current.index, motor, active.instruction, run, steps, counter, why
                )
            )

    def _counter(self, motor: Motor) -> int:
        run = self._runs[motor]
        if run is None:
            if self._motions.segments[motor]:  # a ramped motor's motion
                return self._motions.counter(motor, self._now_ns)
            return self._base[motor]
        return self._base[motor] + run.direction * run.steps_until(self._now_ns)

    def _next_run_id(self) -> int:
        self._run_count += 1
        return self._run_count

    def _forget_due(self) -> None:
        self._due = None

    def _emit(self, event: Event) -> None:
        if self._listener is not None:
            self._emitting += 1
            try:
                self._listener(event)
            finally:
                self._emitting -= 1
