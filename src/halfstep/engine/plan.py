"""The plan a robot driver executes, and the one place lines meet the engine.

How this works. The ``Planner`` owns the engine. Each client line is parsed
once and applied once, at the instant it takes effect (the shell passes its
arrival time plus the lead, docs/server.md "Timing"). What the engine decides
leaves as ``PlanChange`` values, collected until the shell takes them (one
batch per turn of lines):

- ``RunStarted(run)``: a motor makes ``run``'s steps (first step, interval,
  count or no end);
- ``RunCut(run_id, motor, count, at_ns)``: that run keeps its first ``count``
  steps (those due at or before ``at_ns``) and makes none after;
- ``Halt()``: every motor stops at once, whatever was planned (shutdown,
  a fault, an internal error).

Because the engine runs ahead of the motors by the lead, a cut reaches the
driver before any step past it is due, and the driver never has to undo a
step. If a stall delivers a cut late anyway, or a driver stops early (a
fault), the driver reports what it really made: every run ends in the driver
with a ``RunDone`` giving its real step count. The ``Ledger`` pairs that with
the count the engine gave the run when it stopped it, and the difference goes
into the motor's counter (``Engine.correct``), so the counters never diverge
from the steps the motors made. In the normal path the two are equal and
nothing is corrected.

Invariants:
- every run the engine makes is announced once with ``RunStarted``, and cut
  at most once per stop, in the order the engine decided them;
- a rejected line adds no change and changes nothing (docs/protocol.md 1);
- after the ledger has both ends of a run, the motor's counter counts the
  steps the driver reported, not the steps planned.

Time is passed in: this module reads no clock and can be tested exactly.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction

from halfstep.engine.engine import Engine
from halfstep.engine.events import (
    CountersReset,
    Event,
    InstructionStarted,
    InstructionStopped,
    StopReason,
)
from halfstep.engine.motion import Run
from halfstep.errors import ProtocolError
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import (
    Action,
    ChainModifier,
    Command,
    InstructionSet,
    Motor,
    Rotation,
    SpecialAction,
    SpecialKind,
    Unit,
)
from halfstep.protocol.parser import parse
from halfstep.protocol.replies import OK, Error, Reply

# -- what travels to the driver, and back ------------------------------------


@dataclass(frozen=True, slots=True)
class RunStarted:
    """Make this run's steps: step k at ``run.first_ns + (k - 1) * interval``."""

    run: Run


@dataclass(frozen=True, slots=True)
class RunCut:
    """Run ``run_id`` keeps its first ``count`` steps, those due by ``at_ns``."""

    run_id: int
    motor: Motor
    count: int
    at_ns: int


@dataclass(frozen=True, slots=True)
class Halt:
    """Every motor stops at once, whatever was planned."""


PlanChange = RunStarted | RunCut | Halt


@dataclass(frozen=True, slots=True)
class RunDone:
    """A run is over in the driver: the motor really made ``steps`` of it."""

    run_id: int
    motor: Motor
    direction: int
    steps: int


@dataclass(frozen=True, slots=True)
class Correction:
    """A motor's counter moved to match the steps its driver really made."""

    run: Run  # as the engine ended it
    planned: int  # the steps the engine counted for the run
    made: int  # the steps the driver reported
    expected: bool = False  # the driver was told to stop at once (Halt)

    @property
    def motor(self) -> Motor:
        return self.run.motor

    @property
    def run_id(self) -> int:
        return self.run.run_id

    @property
    def delta(self) -> int:
        return self.made - self.planned

    def counted_delta(self, reset_ns: int | None) -> int:
        """The change to the counter: of the steps in question (``planned`` and
        ``made`` differ by them), those due after the last counter reset; a
        step due by the reset counts no more, made or not (``C!!``)."""
        low, high = sorted((self.planned, self.made))  # steps low+1 .. high differ
        if reset_ns is not None and reset_ns >= self.run.first_ns:
            due_by_reset = (reset_ns - self.run.first_ns) // self.run.interval_ns + 1
            low = max(low, due_by_reset)
        counted = max(0, high - low)
        return counted if self.made > self.planned else -counted


class Ledger:
    """Pairs each run's count in the engine with its count in the driver.

    ``engine_final`` is called when the engine stops a run (it then counts
    ``steps`` of it); ``driver_final`` when the driver reports the run over.
    Either may come first. Once both are known the pair is forgotten, so the
    ledger holds only runs that are live on one side: at most a few per
    motor.
    """

    def __init__(self) -> None:
        self._engine: dict[int, tuple[Run, int]] = {}  # run_id -> the run, its steps
        self._driver: dict[int, RunDone] = {}

    def __len__(self) -> int:
        return len(self._engine) + len(self._driver)

    def engine_final(self, run: Run, steps: int) -> Correction | None:
        done = self._driver.pop(run.run_id, None)
        if done is None:
            self._engine[run.run_id] = (run, steps)
            return None
        return _compare(run, steps, done.steps)

    def driver_final(self, done: RunDone) -> Correction | None:
        known = self._engine.pop(done.run_id, None)
        if known is None:
            self._driver[done.run_id] = done
            return None
        run, steps = known
        return _compare(run, steps, done.steps)

    def clear(self) -> None:
        self._engine.clear()
        self._driver.clear()


def _compare(run: Run, planned: int, made: int) -> Correction | None:
    return None if planned == made else Correction(run, planned, made)


# -- the step rate a command asks for ----------------------------------------


def _moves(instruction_rotation: Rotation, unit: Unit, value: object) -> bool:
    """Whether an instruction can make steps (a conservative reading)."""
    if instruction_rotation is Rotation.STOP:
        return False
    return not (unit in (Unit.HALF_STEPS, Unit.DEGREES) and value == 0)


def set_rate(instruction_set: InstructionSet, arm: ArmSpec) -> Fraction:
    """Half-steps a second, all motors together, this set can ask for."""
    rate = Fraction(0)
    for instruction in instruction_set.instructions:
        if not _moves(instruction.rotation, instruction.unit, instruction.value):
            continue
        for motor in instruction.motors:
            rate += Fraction(1_000_000_000, arm[motor].interval_ns(instruction.period))
    return rate


def run_rate(run: Run) -> Fraction:
    return Fraction(1_000_000_000, run.interval_ns)


# -- the planner --------------------------------------------------------------


class Outcome(enum.Enum):
    """What a line needs beyond its reply."""

    DONE = "done"
    REINIT = "reinit"  # R!!: the reply waits for the robot's re-init
    BEHIND = "behind"  # not applied: more was due by then than ``max_sets`` allowed


REINITIALISING = Error("re-init in progress; wait for the R!! reply")
_STOP_ALL = parse("C!W!A,N,S,0,1")  # every motor stops now; the set is over at once


class Planner:
    """The one engine: lines in, replies and plan changes out, time passed in."""

    def __init__(self, arm: ArmSpec, now_ns: int, *, max_step_rate: int | None = None) -> None:
        self._changes: list[PlanChange] = []
        self._ledger = Ledger()
        self._corrections: list[Correction] = []
        self._max_rate = max_step_rate
        self._fault: str | None = None
        self._reinits = 0  # R!! given to the robot, not yet over
        self._halted: set[int] = set()  # runs a Halt ended: a correction is expected
        self._reset_ns: int | None = None  # the last C!!: steps due by then count no more
        self.engine = Engine(arm, now_ns, listener=self._on_event)

    # -- inspection -----------------------------------------------------------

    @property
    def arm(self) -> ArmSpec:
        return self.engine.arm

    @property
    def fault(self) -> str | None:
        """Why the robot failed, until ``R!!`` recovers it; ``None`` when fine."""
        return self._fault

    @property
    def reiniting(self) -> bool:
        """Whether an ``R!!`` is under way: motion waits for its reply."""
        return self._reinits > 0

    @property
    def max_step_rate(self) -> int | None:
        return self._max_rate

    def next_deadline(self) -> int | None:
        """When the engine next decides something by itself (a set end)."""
        return self.engine.next_deadline()

    @property
    def pending(self) -> bool:
        """Whether plan changes wait to be taken."""
        return bool(self._changes)

    def take_changes(self) -> list[PlanChange]:
        """The plan changes made since the last call, in order."""
        changes, self._changes = self._changes, []
        return changes

    def take_corrections(self) -> list[Correction]:
        """The counter corrections made since the last call (for the log)."""
        corrections, self._corrections = self._corrections, []
        return corrections

    # -- driving ----------------------------------------------------------------

    def advance(self, now_ns: int, *, max_sets: int | None = None) -> bool:
        """Let time pass (``Engine.advance``); ``False``: more is due, call again."""
        return self.engine.advance(now_ns, max_sets=max_sets)

    def line(
        self, line: bytes | str | Overlong, now_ns: int, *, max_sets: int | None = None
    ) -> tuple[Reply, Outcome]:
        """Parse and apply one client line at ``now_ns``.

        ``Outcome.REINIT`` means the line was ``R!!``: the chain is already
        empty, and the reply is what ``reinit_done`` returns once the robot
        has re-initialised. ``Outcome.BEHIND`` means the engine ended
        ``max_sets`` sets on its way to ``now_ns`` and more are due: the line
        was not applied (its reply is meaningless); apply it once ``advance``
        has caught up.
        """
        if not self.engine.advance(now_ns, max_sets=max_sets):
            return OK, Outcome.BEHIND
        command = self._parse(line)
        if isinstance(command, Error):
            return command, Outcome.DONE
        return self.command(command, now_ns)

    def empties_chain(self, line: bytes | str | Overlong) -> bool:
        """Whether ``line`` is a cancel (STOP ALL among them) or ``R!!``: a
        line that drops every set, so it need not wait for them to be worked
        through."""
        command = self._parse(line)
        if isinstance(command, ChainModifier):
            return command.action is Action.CANCEL
        return isinstance(command, SpecialAction) and command.kind is SpecialKind.REINIT

    def drop_behind(self) -> None:
        """Drop the chain where the engine stands, halting every motor.

        For a line that empties the chain (``empties_chain``) while sets that
        take no time are still due: they were never sent, so no motor made
        them, and working through them first would only delay the line.
        """
        self._expect_halt()
        self.engine.drop_chain()

    def command(self, command: Command, now_ns: int) -> tuple[Reply, Outcome]:
        """Apply one parsed command at ``now_ns``."""
        engine = self.engine
        if isinstance(command, SpecialAction) and command.kind is SpecialKind.REINIT:
            # decisions.md 4: every motor stops, the chain empties, *then* the
            # re-init order: the driver stops at once (not one lead later),
            # and the counters are corrected to the steps it made.
            self._expect_halt()
            engine.apply(command, now_ns)
            self._reinits += 1
            return OK, Outcome.REINIT
        if isinstance(command, ChainModifier):
            if self._reinits:
                # The robot is re-initialising (a board reconnecting can take
                # seconds): nothing it is sent meanwhile could be on time.
                engine.advance(now_ns)
                return REINITIALISING, Outcome.DONE
            if self._fault is not None:
                engine.advance(now_ns)
                return Error(
                    f"robot fault: {self._fault}; send R!! to re-initialise it"
                ), Outcome.DONE
            refusal = self._too_fast(command, now_ns)
            if refusal is not None:
                return refusal, Outcome.DONE
        return engine.apply(command, now_ns), Outcome.DONE

    def reinit_done(self, error: str | None) -> Reply:
        """The robot's re-init after ``R!!`` is over: ``error`` says why it failed."""
        self._reinits = max(0, self._reinits - 1)
        if error is not None:
            self._fault = f"re-init failed: {error}"
            return Error(f"re-init failed: {error}")
        self._fault = None
        return OK

    def driver_done(self, done: Iterable[RunDone]) -> None:
        """The driver reports runs over, with the steps really made."""
        for item in done:
            self._correct(self._ledger.driver_final(item))
            self._halted.discard(item.run_id)

    def robot_fault(self, why: str, now_ns: int, *, max_sets: int | None = None) -> None:
        """The robot failed: it has stopped every motor; so does the plan."""
        self._fault = why
        self.halt(now_ns, max_sets=max_sets)

    def halt(self, now_ns: int, *, max_sets: int | None = None) -> None:
        """Stop every motor at once (shutdown, faults, internal errors).

        The engine is brought up to ``now_ns`` (with ``max_sets``, a chain of
        sets that take no time still due after that many is dropped, not
        worked through: that could take seconds), then the driver is told
        ``Halt``, after every run that brought up started, so none of them
        outlives it; the engine then stops at ``now_ns``. Steps the engine
        counted but the driver never made are corrected when the driver
        reports its runs over.
        """
        engine = self.engine
        at = max(now_ns, engine.now_ns)
        reached = engine.advance(at, max_sets=max_sets)
        self._expect_halt()
        if not reached:
            engine.drop_chain()
        engine.apply(_STOP_ALL, at)

    # -- internals ----------------------------------------------------------------

    def _too_fast(self, command: ChainModifier, now_ns: int) -> Error | None:
        limit = self._max_rate
        if limit is None:
            return None
        engine = self.engine
        engine.advance(now_ns)
        rate = set_rate(command.instruction_set, engine.arm)
        if command.action is Action.MERGE and not engine.idle:
            taken = {m for i in command.instruction_set.instructions for m in i.motors}
            for run in engine.plan():
                if run is not None and run.motor not in taken:
                    rate += run_rate(run)
        if rate <= limit:
            return None
        return Error(
            f"too fast: this would make {float(rate):,.0f} half-steps a second in all; "
            f"this robot's step clock keeps up with {limit:,} (slow it with a larger "
            "period, or move fewer motors at once)"
        )

    def _parse(self, line: bytes | str | Overlong) -> Command | Error:
        """The line's command, or the ``ERR`` it gets."""
        if isinstance(line, Overlong):
            return Error(line.message)
        text = line.decode("latin-1") if isinstance(line, bytes) else line
        try:
            return parse(text, self.engine.arm)
        except ProtocolError as error:
            return Error(str(error))

    def _expect_halt(self) -> None:
        """``Halt`` to the driver; the runs it cuts short are expected to differ."""
        self._changes.append(Halt())
        self._halted.update(run.run_id for run in self.engine.plan() if run is not None)

    def _on_event(self, event: Event) -> None:
        if isinstance(event, InstructionStarted):
            if event.run is not None:
                self._changes.append(RunStarted(event.run))
        elif isinstance(event, InstructionStopped) and event.run is not None:
            run = event.run
            planned = event.steps
            if event.why is not StopReason.ENDED:  # a run that ends by itself needs no cut
                self._changes.append(RunCut(run.run_id, run.motor, planned, event.t_ns))
            self._correct(self._ledger.engine_final(run, planned))
        elif isinstance(event, CountersReset):
            self._reset_ns = event.t_ns

    def _correct(self, correction: Correction | None) -> None:
        if correction is None:
            return
        if correction.run_id in self._halted:
            correction = dataclasses.replace(correction, expected=True)
        delta = correction.counted_delta(self._reset_ns)
        self.engine.correct(correction.motor, correction.run.direction * delta)
        self._corrections.append(correction)


__all__ = [
    "Correction",
    "Halt",
    "Ledger",
    "Outcome",
    "PlanChange",
    "Planner",
    "RunCut",
    "RunDone",
    "RunStarted",
    "run_rate",
    "set_rate",
]
