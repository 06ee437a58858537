"""Homing on switches: the state machine of one ``HOME`` (decisions.md 9,
docs/protocol.md 1.4.4).

How this works. The ``Session`` owns one ``Homing`` while a ``HOME`` runs,
and feeds it what happens: the runs the engine starts (``started``: the
session then tells the driver which of them are homing runs, to be cut at
the switch) and the runs the driver ends (``report``: a homing run ends
``at_switch``, with the step count at the edge). Whenever a report came,
the session calls ``step`` at its next turn, with the engine brought up to
the instant it then takes effect; ``step`` gives the engine its next
instructions, and says when the ``HOME`` is over (``OK``, or an ``ERR``
naming the motor and the reason).

The groups (``[homing] home_order``) go one after the other; the motors of a
group at once, each through three phases:

1. seek: toward the switch (``home``) at ``home_period``, at most
   ``home_travel`` half-steps (with no travel, until the switch or a stop);
   a motor that reaches its switch stops there while the others go on;
2. back off: ``home_backoff`` half-steps the other way, at the same period;
3. touch: toward the switch again at twice the period, at most twice the
   back-off. At the switch the motor's position becomes its
   ``home_position`` and it is homed (``Engine.home_here``).

Every move is an ordinary instruction of the engine's (``C!W!1,L,U,0,2``,
``C!W!1,R,H,100,2``, ...), planned and timed as any other, so ramps apply
to them as to every move. Failures: the seek ends without the switch
(``home_travel`` run out), the switch is pressed still after backing off
(stuck), the touch ends without it; the engine then stops every motor.

Decisions are taken on the driver's reports, never on the engine's own
end of a run: the engine runs one lead ahead of the motors, and the switch
may be found in that lead.

Pure: time is the engine's, nothing here reads a clock.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass
from decimal import Decimal

from halfstep.engine.engine import Engine
from halfstep.engine.plan import Run, RunDone
from halfstep.errors import ProtocolError
from halfstep.protocol.arm import ArmSpec, HomeSpec
from halfstep.protocol.model import Action, ChainModifier, Motor, Rotation, Unit
from halfstep.protocol.parser import parse
from halfstep.protocol.replies import OK, Error, Reply

HOMING_IN_PROGRESS = Error("homing in progress; a stop (C!W!A,N,H,0,1) cancels it")
_STOP_ALL = "C!W!A,N,S,0,1"


class Phase(enum.Enum):
    SEEK = "seek"
    BACK_OFF = "back-off"
    TOUCH = "touch"


@dataclass(slots=True)
class _Joint:
    """One motor of the group being homed, in the current phase."""

    motor: Motor
    spec: HomeSpec
    run_id: int | None = None  # this phase's run, once the engine started it
    done: RunDone | None = None  # its end, as the driver reported it
    handled: bool = False  # its end acted upon


def is_stop(command: ChainModifier) -> bool:
    """A cancel that moves nothing (STOP ALL, a jog's release): it cancels a homing."""
    if command.action is not Action.CANCEL:
        return False
    for instruction in command.instruction_set.instructions:
        if instruction.rotation is Rotation.STOP:
            continue
        if instruction.rotation is Rotation.INITIAL or instruction.unit is Unit.UNLIMITED:
            return False
        if instruction.value != 0:
            return False
    return True


def _move(motor: Motor, direction: int, steps: int | None, period: Decimal) -> str:
    side = "L" if direction < 0 else "R"
    amount = "U,0" if steps is None else f"H,{steps}"
    return f"{motor.value},{side},{amount},{period:f}"


class Homing:
    """One ``HOME``: its groups in order, each through seek, back-off and touch."""

    def __init__(self, arm: ArmSpec, groups: list[tuple[Motor, ...]], ticket: int) -> None:
        self.ticket = ticket  # the HOME line's, answered when it is over
        self._arm = arm
        self._groups = deque(groups)
        self._joints: dict[Motor, _Joint] = {}
        self.phase = Phase.SEEK
        self.homed: list[Motor] = []
        self._due = True  # ``step`` has something to do

    @property
    def due(self) -> bool:
        """Whether ``step`` has something to do (a report came)."""
        return self._due

    @property
    def motors(self) -> tuple[Motor, ...]:
        """The motors of the group being homed."""
        return tuple(self._joints)

    # -- what the session feeds in ----------------------------------------------

    def started(self, run: Run) -> bool:
        """The engine started ``run``; whether it is a homing run (to be cut at
        the switch): this phase's run of a motor being homed, seek or touch."""
        joint = self._joints.get(run.motor)
        if joint is None or joint.run_id is not None:
            return False
        toward = joint.spec.direction * (-1 if self.phase is Phase.BACK_OFF else 1)
        if run.direction != toward:
            # A ramped motor still moving the other way first slows to rest
            # (decisions.md 8): that run is not this phase's.
            return False
        joint.run_id = run.run_id
        return self.phase is not Phase.BACK_OFF

    def report(self, done: RunDone) -> None:
        """The driver ended a run (any: those of this phase count)."""
        joint = self._joints.get(done.motor)
        if joint is not None and joint.run_id == done.run_id and joint.done is None:
            joint.done = done
            self._due = True

    # -- what it does -----------------------------------------------------------

    def step(self, engine: Engine) -> Reply | None:
        """Act on the reports, at the instant the engine has reached: the next
        instructions, or the end (``OK`` once every motor is homed, or an ``ERR``)."""
        self._due = False
        if not self._joints:
            return self._next_group(engine)
        for joint in self._joints.values():
            if joint.done is None or joint.handled:
                continue
            joint.handled = True
            failure = self._ended(engine, joint, joint.done)
            if failure is not None:
                return self._fail(engine, joint.motor, failure)
        if any(not joint.handled for joint in self._joints.values()):
            return None
        if self.phase is Phase.SEEK:
            self._begin(engine, Phase.BACK_OFF)
            return None
        if self.phase is Phase.BACK_OFF:
            self._begin(engine, Phase.TOUCH)
            return None
        self.homed.extend(self._joints)
        self._joints = {}
        return self._next_group(engine)

    def toward_switch(self) -> dict[Motor, int]:
        """The motors of this phase moving toward their switch (seek or touch),
        each with that direction: a stop now slows them down toward it."""
        if self.phase is Phase.BACK_OFF:
            return {}
        return {motor: joint.spec.direction for motor, joint in self._joints.items()}

    def cancel(self, engine: Engine, why: str) -> Error:
        """A stop, ``R!!``, a fault or a halt ends it: the ``ERR`` it answers.
        The caller stops the motors (the stop itself, or the halt)."""
        for motor in self._joints:
            engine.stop_homing(motor)
        waiting = list(self._joints) or list(self._groups[0] if self._groups else ())
        self._joints = {}
        self._groups.clear()
        if not waiting:
            return Error(f"homing cancelled by {why}")
        return Error(f"motor {waiting[0].value}: homing cancelled by {why}")

    # -- internals --------------------------------------------------------------

    def _ended(self, engine: Engine, joint: _Joint, done: RunDone) -> str | None:
        """One motor's run of this phase is over in the driver: why it failed, if it did."""
        motor = joint.motor
        spec = joint.spec
        if self.phase is Phase.BACK_OFF:
            return None
        if not done.at_switch:
            if self.phase is Phase.SEEK:
                if spec.travel is None:
                    return "its seek stopped before it found the switch"
                return f"switch not found within home_travel ({spec.travel} half-steps)"
            return f"switch not found again within {spec.touch_travel} half-steps"
        if self.phase is Phase.TOUCH and done.steps == 0:
            return f"switch stuck: still pressed after backing off {spec.backoff} half-steps"
        # The driver stopped it at the switch, dead (as a microcontroller's
        # endstop does, ramps or not); the engine, a lead ahead, still has it
        # moving: stop it there too, at once (its count is corrected to the
        # driver's, the count at the edge).
        engine.halt_motion(motor)
        if engine.moving(motor):
            self._execute(engine, f"M!W!{motor.value},N,H,0,1")
        if self.phase is Phase.TOUCH:
            engine.home_here(motor)
        return None

    def _next_group(self, engine: Engine) -> Reply | None:
        if not self._groups:
            return OK
        group = self._groups.popleft()
        self._joints = {}
        for motor in group:
            spec = self._arm[motor].home
            assert spec is not None, "only motors with a switch are homed"
            self._joints[motor] = _Joint(motor, spec)
            engine.start_homing(motor)
        self._begin(engine, Phase.SEEK)
        return None

    def _begin(self, engine: Engine, phase: Phase) -> None:
        """Every motor of the group starts ``phase``, at once (one set, ``W``)."""
        self.phase = phase
        moves = []
        for joint in self._joints.values():
            joint.run_id = None
            joint.done = None
            joint.handled = False
            spec = joint.spec
            if phase is Phase.SEEK:
                move = _move(joint.motor, spec.direction, spec.travel, spec.period)
                if not _fits(engine.arm, move):
                    # A travel too long to time at this period (past 2^63 ns):
                    # no end of its own, then; the switch or a stop ends it.
                    move = _move(joint.motor, spec.direction, None, spec.period)
                moves.append(move)
            elif phase is Phase.BACK_OFF:
                moves.append(_move(joint.motor, -spec.direction, spec.backoff, spec.period))
            else:
                move = _move(joint.motor, spec.direction, spec.touch_travel, spec.touch_period)
                moves.append(move)
        self._execute(engine, "C!W!" + "|".join(moves))

    def _fail(self, engine: Engine, motor: Motor, why: str) -> Error:
        for joint in self._joints.values():
            engine.stop_homing(joint.motor)
        self._joints = {}
        self._groups.clear()
        self._execute(engine, _STOP_ALL)
        return Error(f"motor {motor.value}: {why}")

    def _execute(self, engine: Engine, line: str) -> None:
        engine.execute(parse(line, engine.arm))


def _fits(arm: ArmSpec, move: str) -> bool:
    try:
        parse(f"C!W!{move}", arm)
    except ProtocolError:
        return False
    return True


__all__ = ["HOMING_IN_PROGRESS", "Homing", "Phase", "is_stop"]
