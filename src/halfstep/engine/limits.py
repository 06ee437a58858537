"""Soft limits: the range of positions a motor may reach (decisions.md 9).

How this works. A motor's soft limits are ``[motor.N] min`` and ``max``
(positions in half-steps, either may be absent). They hold once the motor is
homed (``HOME HERE``), or always with ``limits = "always"``; a motor with
neither bound, or whose limits do not hold yet, is never checked, so an arm
with no limits behaves exactly as before.

Two guards, one rule for a move's end:

- ``chain_error``, before a chain modifier is taken: the chain as it will
  stand is walked, set by set, each move planned as the engine would plan it
  (``motion.plan_instruction``, the same counter and carry), and a move with
  an end of its own (``H``, ``D``, ``I``) that would end outside the limits
  makes the line ``ERR soft limit: ...``. A move with no end of its own
  (``U``, and ``S``, whose steps depend on time) is not refused: it is
  planned stopped at the limit (``clip``), as the engine will run it. A
  move is monotonic, so its end is its farthest point; a ramped motor's
  move (decisions.md 8, ``engine/ramping.py``) may not be (it overshoots its
  end and comes back, or slows to rest the other way first), so it is
  planned as the engine plans it (``ramping.plan_motor``) and checked on its
  far points, and its motion still under way when a set is over carries
  into the next (``Tail.motions``).
- ``clip``, in the engine as each instruction starts: any move that would
  cross a limit stops on it (a ``LimitStop``, logged at WARNING by the
  shell). For ``U`` and ``S`` this is the rule; for the others it is a
  safety net for what no check foresaw (a driver's correction, ``C!!``
  moving counter 0 under a queued ``I``). A move stopped at the limit ends
  there, as if that were its own end (a ``W`` set of ``U`` moves is then
  over once each has reached its limit). A correction that comes while a
  move is under way (a cut that reached the driver late: the motor made
  more steps before it than planned) is checked the same way, on the move
  from where the motor really was (``Held.within``; a ramped motor's motion is
  planned again to rest on the limit, ``Motions.hold``).

The walk is exact: for ``N`` sets (over at the first end) it stops every
other move where the engine would. The end of the chain is kept (``Tail``),
so each append walks its own set only. A merge walks the queue again (its
sets start from new positions), and so does an append once the end is
forgotten (after ``C!!``, ``HOME HERE``, a driver's correction): at most
``WALK_BUDGET`` sets, so no line waits long; past them the chain is not
checked at the line (the tail is not ``known``), and ``clip`` alone guards it.

Pure: time is passed in, nothing here reads a clock.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import TYPE_CHECKING, Protocol

from halfstep.engine.motion import Intervals, Planned, plan_instruction
from halfstep.engine.plan import Run
from halfstep.engine.ramp import RampRun, State, accel_per_ns2, at_rest, slow_to_rest
from halfstep.engine.ramping import accel_of, plan_motor, reach
from halfstep.protocol.arm import ArmSpec, MotorSpec
from halfstep.protocol.model import (
    MOTORS,
    Action,
    ChainModifier,
    Instruction,
    InstructionSet,
    Motor,
    Rotation,
    Unit,
    WaitMode,
)
from halfstep.protocol.replies import Error

if TYPE_CHECKING:
    from halfstep.engine.views import InstructionView, QueuedView, SetView

Bounds = tuple[int | None, int | None]

# Sets a walk plans at most (some 20 us each): a line that would need more
# (a merge, or an append once the end of a long chain is forgotten) is not
# held up longer than a few milliseconds; what lies past is not checked at
# the line, and only ``clip`` guards it, as it starts.
WALK_BUDGET = 256


@dataclass(frozen=True, slots=True)
class LimitStop:
    """A move planned to stop at a soft limit: ``motor`` stops at ``position``."""

    t_ns: int
    motor: Motor
    position: int
    bound: str  # "min" or "max"

    @classmethod
    def going(cls, t_ns: int, motor: Motor, position: int, direction: int) -> LimitStop:
        """The stop of a move going ``direction``: at its max going up, else its min."""
        return cls(t_ns, motor, position, "max" if direction > 0 else "min")


class Held:
    """Which motors' soft limits hold now, and the stops made at them: the
    engine's book. A motor's limits hold once it is homed (or always), and
    not while it is being homed on its switch (engine/homing.py)."""

    def __init__(self, arm: ArmSpec) -> None:
        self._arm = arm
        self.any = any(arm[m].has_limits for m in MOTORS)  # else: no clip at all
        self.homed = [False] * len(MOTORS)
        self._homing: set[Motor] = set()
        self.stops: list[LimitStop] = []  # shared with the motions, taken by the Session

    def of(self, motor: Motor) -> Bounds | None:
        """The soft limits that hold for ``motor`` now (homing: none)."""
        if motor in self._homing:
            return None
        return bounds(self._arm[motor], self.homed[motor])

    def home(self, motor: Motor, homing: bool) -> None:
        """``motor`` homed where it stands (``homing`` False), or being homed."""
        self.homed[motor] = not homing
        if homing:
            self._homing.add(motor)
        else:
            self._homing.discard(motor)

    def done_homing(self, motor: Motor) -> None:
        self._homing.discard(motor)

    def clip(
        self,
        planned: Planned,
        motor: Motor,
        position: int,
        t0_ns: int,
        interval_ns: int,
        *,
        at_ns: int | None = None,
    ) -> Planned:
        """``planned`` (started at ``t0_ns`` from ``position``) stopped at a
        limit it would cross, the stop noted (at ``at_ns``, by default the
        start); ``planned`` itself if it crosses none."""
        clipped, bound = clip(planned, self.of(motor), position, t0_ns, interval_ns)
        if bound is not None:
            stop = position + clipped.direction * (clipped.count or 0)
            t_ns = t0_ns if at_ns is None else at_ns
            self.stops.append(LimitStop.going(t_ns, motor, stop, clipped.direction))
        return clipped

    def within(self, run: Run, t0_ns: int, position: int, now_ns: int) -> tuple[Run, int] | None:
        """``run`` (under way since ``t0_ns``; its motor at ``position`` now, as
        a driver's correction says) cut to stop at the limit it would cross,
        the stop noted: the shorter run and the instant its last step is due
        (``None``: it crosses none). ``clip`` again, from where it really started."""
        start = position - run.direction * run.steps_until(now_ns)
        planned = Planned(run.direction, run.count, None, None)
        clipped = self.clip(planned, run.motor, start, t0_ns, run.interval_ns, at_ns=now_ns)
        if clipped is planned:
            return None
        assert clipped.count is not None and clipped.end_ns is not None, "clip gives an end"
        return dataclasses.replace(run, count=clipped.count), clipped.end_ns

    def take_stops(self) -> list[LimitStop]:
        stops = self.stops.copy()  # the list is shared: cleared, not replaced
        self.stops.clear()
        return stops


def bounds(spec: MotorSpec, homed: bool) -> Bounds | None:
    """The limits that hold for this motor now, or ``None`` if none does."""
    if not spec.has_limits or not (homed or spec.limits_always):
        return None
    return spec.min, spec.max


def clip(
    planned: Planned, limits: Bounds | None, position: int, t0_ns: int, interval_ns: int
) -> tuple[Planned, int | None]:
    """``planned`` from ``position`` stopped at the limit it would cross, and
    that limit (``None``: it crosses none, ``planned`` as it was)."""
    if limits is None or planned.count == 0:
        return planned, None
    direction = planned.direction
    bound = limits[1] if direction > 0 else limits[0]
    if bound is None:
        return planned, None
    room = max(0, (bound - position) * direction)
    if planned.count is not None and planned.count <= room:
        return planned, None
    return Planned(direction, room, t0_ns + room * interval_ns, None), bound


def has_end(instruction: Instruction) -> bool:
    """Whether a move ends by its own count (checked), not by time or never (clipped)."""
    if instruction.rotation is Rotation.INITIAL:
        return True
    return instruction.unit in (Unit.HALF_STEPS, Unit.DEGREES)


def limit_error(motor: Motor, position: int, limits: Bounds) -> Error | None:
    low, high = limits
    if high is not None and position > high:
        return Error(f"soft limit: motor {motor.value} would reach {position}, its max is {high}")
    if low is not None and position < low:
        return Error(f"soft limit: motor {motor.value} would reach {position}, its min is {low}")
    return None


# -- the walk ---------------------------------------------------------------------


@dataclass(slots=True)
class Tail:
    """Each motor's counter, position and carry once the chain as queued is
    over (``reachable``: ``False`` if a set never ends, so later sets never start).

    ``t_ns`` is that instant (on the engine's time line) and ``motions`` each
    ramped motor's motion still under way then (its steps due by ``t_ns``
    counted already): a ramped motor may still be slowing to rest when the
    next set starts (decisions.md 8).
    """

    counters: list[int]
    positions: list[int]
    carries: list[Fraction]
    reachable: bool = True
    known: bool = True  # False: the walk ran out of budget; nothing after is checked
    t_ns: int = 0
    motions: list[tuple[RampRun, ...]] = field(default_factory=lambda: [()] * len(MOTORS))

    def copy(self) -> Tail:
        return Tail(
            list(self.counters),
            list(self.positions),
            list(self.carries),
            t_ns=self.t_ns,
            motions=list(self.motions),
        )


@dataclass(slots=True)
class _Move:
    motor: Motor
    direction: int
    first_ns: int  # when its first step is due
    interval_ns: int
    steps_before: int  # of its steps, those made before the set's start (the walk's)
    count: int | None  # its steps in all, clipped; None: no end
    end_ns: int | None
    carry_after: Fraction | None
    # A ramped motor's move: its new motion (None: the motion goes on as it
    # is, the walk's), and whether stopping it early cuts that motion (an N does not).
    ramped: bool = False
    ramps: tuple[RampRun, ...] | None = None
    moves_motor: bool = False


class Walk:
    """The chain walked set by set from a ``Tail`` (see the module)."""

    def __init__(self, arm: ArmSpec, homed: list[bool], tail: Tail) -> None:
        self.arm = arm
        self.limits = [bounds(arm[m], homed[m]) for m in MOTORS]
        self.tail = tail
        self.error: Error | None = None
        self.checking = True  # False: only the end matters (what was taken already)
        self.budget = WALK_BUDGET
        self._intervals = Intervals(arm)
        self.accels = [accel_of(arm[m].accel) for m in MOTORS]

    @property
    def checked(self) -> bool:
        return any(b is not None for b in self.limits)

    def _checks(self, instruction: Instruction, limits: Bounds | None) -> bool:
        """Whether a move of ``instruction`` is checked at the line (refused past a
        limit) rather than only clipped: one with an end of its own, while checking,
        before the first error."""
        return limits is not None and self.checking and has_end(instruction) and self.error is None

    def plan(self, instruction: Instruction, motor: Motor, t0_ns: int) -> _Move:
        """One new move of the walk, checked if it has an end of its own."""
        tail = self.tail
        spec = self.arm[motor]
        interval_ns = self._intervals.of(motor, instruction.period)
        accel = self.accels[motor]
        if accel is not None:
            return self._plan_ramped(instruction, motor, t0_ns, interval_ns, accel)
        counter, carry = tail.counters[motor], tail.carries[motor]
        planned = plan_instruction(
            instruction, spec, t0_ns=t0_ns, interval_ns=interval_ns, counter=counter, carry=carry
        )
        limits = self.limits[motor]
        position = tail.positions[motor]
        if self._checks(instruction, limits):
            assert limits is not None
            assert planned.count is not None
            self.error = limit_error(motor, position + planned.direction * planned.count, limits)
        planned, _ = clip(planned, limits, position, t0_ns, interval_ns)
        return _Move(
            motor,
            planned.direction,
            t0_ns + interval_ns,
            interval_ns,
            0,
            planned.count,
            planned.end_ns,
            planned.carry_after,
        )

    def _plan_ramped(
        self, instruction: Instruction, motor: Motor, t0_ns: int, interval_ns: int, accel: Fraction
    ) -> _Move:
        """A ramped motor's move, planned as the engine plans it, from the state
        its motion is in at ``t0_ns`` (the tail's instant): checked on its far
        points (a move that overshoots its end and comes back goes past it)."""
        tail = self.tail
        moves_motor = instruction.rotation is not Rotation.STOP
        state = _cut(tail.motions[motor], t0_ns) if moves_motor else None
        limits = self.limits[motor]
        position = tail.positions[motor]
        checked = self._checks(instruction, limits)
        planned = plan_motor(
            instruction,
            self.arm[motor],
            accel,
            state,
            t0_ns=t0_ns,
            interval_ns=interval_ns,
            counter=tail.counters[motor],
            carry=tail.carries[motor],
            position=position,
            limits=None if checked else limits,  # a checked move is refused, not clipped
        )
        if checked and planned.runs is not None:
            assert limits is not None
            low, high = reach(planned.runs, position)
            for far in (high, low):
                if far is not None and self.error is None:
                    self.error = limit_error(motor, far, limits)
        return _Move(
            motor,
            1,
            t0_ns + 1,
            interval_ns,  # a slow-down after it is never faster (engine/motions.py)
            0,
            0,
            planned.end_ns,
            planned.carry_after,
            ramped=True,
            ramps=planned.runs,
            moves_motor=moves_motor,
        )

    def finish(self, mode: WaitMode, moves: Iterable[_Move], ends: Iterable[int | None]) -> None:
        """The set of ``moves`` is over (``mode``): every motor where it stops."""
        moves = list(moves)
        over = _over(mode, [m.end_ns for m in moves] + list(ends))
        tail = self.tail
        if over is None:
            tail.reachable = False
            return
        if any(a is not None for a in self.accels):
            self._finish_ramped(over, [m for m in moves if m.ramped])
            moves = [m for m in moves if not m.ramped]
        for move in moves:
            made = 0 if over < move.first_ns else (over - move.first_ns) // move.interval_ns + 1
            if move.count is not None:
                made = min(made, move.count)
            steps = move.direction * max(0, made - move.steps_before)
            tail.counters[move.motor] += steps
            tail.positions[move.motor] += steps
            if move.end_ns is not None and move.end_ns <= over and move.carry_after is not None:
                tail.carries[move.motor] = move.carry_after
        tail.t_ns = over

    def _finish_ramped(self, over: int, moves: list[_Move]) -> None:
        """Each ramped motor at ``over``: the steps its motion made since the
        set's start, and the motion still under way (a move stopped before
        its end slows to rest from there, as in the engine)."""
        tail = self.tail
        start = tail.t_ns
        by_motor = {move.motor: move for move in moves}
        for motor in MOTORS:
            accel = self.accels[motor]
            if accel is None:
                continue
            move = by_motor.get(motor)
            old = tail.motions[motor]
            steps = sum(r.direction * (r.steps_by(over) - r.steps_by(start)) for r in old)
            runs = old
            if move is not None and move.ramps is not None:
                runs = move.ramps
                # The old motion was cut at the start: its steps due by then are counted.
                steps = sum(r.direction * r.steps_by(over) for r in runs)
            tail.counters[motor] += steps
            tail.positions[motor] += steps
            if move is None or move.end_ns is None or move.end_ns > over:
                if move is not None and move.moves_motor:  # stopped early: slows to rest
                    runs = _stopped(runs, over, accel, move.interval_ns)
            elif move.carry_after is not None:
                tail.carries[motor] = move.carry_after
            tail.motions[motor] = tuple(r for r in runs if r.end_ns is None or r.end_ns > over)

    def queued(self, sets: Iterable[tuple[WaitMode, InstructionSet]]) -> None:
        """Walk queued sets, each from the end of the one before (time from 0)."""
        for mode, instruction_set in sets:
            if not self.tail.reachable or not self.tail.known or self.error is not None:
                return
            if self.budget == 0:
                self.tail.known = False
                return
            self.budget -= 1
            moves = [
                self.plan(instruction, motor, self.tail.t_ns)
                for instruction in instruction_set.instructions
                for motor in instruction.motors
            ]
            self.finish(mode, moves, ())


def _over(mode: WaitMode, ends: list[int | None]) -> int | None:
    """When a set is over: its latest end (``W``, if all have one), or its earliest."""
    if mode is WaitMode.WAIT:
        if any(end is None for end in ends):
            return None
        return max(end for end in ends if end is not None)
    known = [end for end in ends if end is not None]
    return min(known) if known else None


def _mode(command: ChainModifier) -> WaitMode:
    return WaitMode.WAIT if command.wait_mode is WaitMode.DEFAULT else command.wait_mode


def chain_error(
    engine: EngineView, homed: list[bool], command: ChainModifier, tail: Tail | None
) -> tuple[Error | None, Tail | None]:
    """The ``ERR`` a chain modifier gets for the soft limits (``None``: none
    would be crossed), and the chain's ``Tail`` once it is taken.

    ``tail`` is the end of the chain as it stands, if known (an append then
    walks its own set only).
    """
    now = engine.now_ns
    arm = engine.arm
    if all(bounds(arm[m], homed[m]) is None for m in MOTORS):
        return None, None  # no limit holds yet: nothing to walk
    action = command.action
    if action is Action.APPEND and not engine.idle:
        walk = Walk(arm, homed, tail if tail is not None else _tail_of(engine, homed))
        if not walk.checked:
            return None, None
        if not walk.tail.reachable or not walk.tail.known:
            return None, walk.tail  # the new set never starts, or is past the budget
        walk.tail = walk.tail.copy()
        walk.queued([(_mode(command), command.instruction_set)])
        return walk.error, walk.tail
    here = _here(engine, cancel=action is Action.CANCEL)
    walk = Walk(arm, homed, here)
    if not walk.checked:
        return None, None
    if action is Action.MERGE and not engine.idle:
        merged = {m for i in command.instruction_set.instructions for m in i.motors}
        current = engine.current_set()
        assert current is not None
        mode = current.wait_mode if command.wait_mode is WaitMode.DEFAULT else command.wait_mode
        kept = [_kept(view, now, arm) for view in current.instructions if view.motor not in merged]
        moves = [m for m in kept if m is not None]
        ends = [
            view.end_ns for view in current.instructions if view.motor not in merged and view.ended
        ]
        moves += [
            walk.plan(instruction, motor, now)
            for instruction in command.instruction_set.instructions
            for motor in instruction.motors
        ]
        walk.finish(mode, moves, ends)
        walk.queued((q.wait_mode, q.instruction_set) for q in engine.queued_sets(WALK_BUDGET + 1))
        return walk.error, walk.tail
    walk.queued([(_mode(command), command.instruction_set)])  # a new chain, from now
    return walk.error, walk.tail


def _tail_of(engine: EngineView, homed: list[bool]) -> Tail:
    """The end of the chain as it stands, walked from now."""
    now = engine.now_ns
    walk = Walk(engine.arm, homed, _here(engine, cancel=False))
    current = engine.current_set()
    if current is None:
        return walk.tail
    moves = [m for m in (_kept(view, now, engine.arm) for view in current.instructions) if m]
    ends = [view.end_ns for view in current.instructions if view.ended]
    walk.checking = False  # what is queued was taken already: only its end matters
    walk.finish(current.wait_mode, moves, ends)
    walk.queued((q.wait_mode, q.instruction_set) for q in engine.queued_sets(WALK_BUDGET + 1))
    return walk.tail


def _here(engine: EngineView, *, cancel: bool) -> Tail:
    """The arm now, as a walk's start; with ``cancel``, as a cancel leaves it
    (a ramped motor whose instruction it stops slows to rest from here)."""
    now = engine.now_ns
    motions = [engine.motion(m) for m in MOTORS]
    current = engine.current_set()
    if cancel and current is not None:
        for view in current.instructions:
            motor = view.motor
            accel = engine.arm[motor].accel
            if accel is None or view.ended or view.instruction.rotation is Rotation.STOP:
                continue
            interval = engine.arm[motor].interval_ns(view.instruction.period)
            motions[motor] = _stopped(motions[motor], now, accel_per_ns2(accel), interval)
    return Tail(
        list(engine.counters()),
        list(engine.positions()),
        [engine.carry(m) for m in MOTORS],
        t_ns=now,
        motions=motions,
    )


def _cut(runs: tuple[RampRun, ...], t_ns: int) -> State:
    """The exact state of a motion at ``t_ns`` (at rest once it is over)."""
    state = at_rest(t_ns)
    for run in runs:
        if run.t0 <= t_ns:
            state = run.cut(t_ns)[1]
    return state


def _stopped(
    runs: tuple[RampRun, ...], t_ns: int, accel: Fraction, interval_ns: int
) -> tuple[RampRun, ...]:
    """The motion ``runs`` stopped at ``t_ns``: its slow-down to rest from
    there, as the engine plans it (none if it is at rest then)."""
    state = _cut(runs, t_ns)
    return () if state.at_rest else (slow_to_rest(state, accel, interval_ns),)


def _kept(view: InstructionView, now_ns: int, arm: ArmSpec) -> _Move | None:
    """A move of the current set that goes on (``None``: it has ended)."""
    if view.ended:
        return None
    if arm[view.motor].accel is not None:  # its motion is the walk's (Tail.motions)
        moves_motor = view.instruction.rotation is not Rotation.STOP
        return _Move(
            view.motor,
            1,
            now_ns + 1,
            arm[view.motor].interval_ns(view.instruction.period),
            0,
            0,
            view.end_ns,
            view.carry_after,
            ramped=True,
            moves_motor=moves_motor,
        )
    run = view.run
    if run is None:
        return _Move(view.motor, 1, now_ns + 1, 1, 0, 0, view.end_ns, view.carry_after)
    return _Move(
        view.motor,
        run.direction,
        run.first_ns,
        run.interval_ns,
        run.steps_until(now_ns),
        run.count,
        view.end_ns,
        view.carry_after,
    )


class EngineView(Protocol):
    """What the walk reads of the engine (``engine.Engine`` has it all)."""

    @property
    def now_ns(self) -> int: ...
    @property
    def arm(self) -> ArmSpec: ...
    @property
    def idle(self) -> bool: ...
    def counters(self) -> tuple[int, ...]: ...
    def positions(self) -> tuple[int, ...]: ...
    def carry(self, motor: Motor) -> Fraction: ...
    def current_set(self) -> SetView | None: ...
    def queued_sets(self, limit: int | None = None) -> tuple[QueuedView, ...]: ...
    def motion(self, motor: Motor) -> tuple[RampRun, ...]: ...


__all__ = ["LimitStop", "Tail", "bounds", "chain_error", "clip", "has_end", "limit_error"]
