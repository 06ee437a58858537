"""The session's side of a ``HOME`` (engine/homing.py has its state machine).

How this works. ``Session`` (engine/session.py) owns one ``HomeRuns``: it
holds the ``Homing`` under way, if any, and the homing runs the driver cuts
at the switch (``started``), whose corrections are no news (``to_switch``).
``step`` moves the ``HOME`` on, clearing the uncertain mark of each motor
found on its switch; ``end`` and ``cancel`` close it and say whose ticket
it answers.

Two stops slow ramped motors down at ``A`` rather than halting them
(decisions.md 8), maybe *toward their switch*: the ``HOME``'s own, which
stops the chain first (``begin``: a motor with a switch may be moving
toward it, its turn to home still to come), and a stop that cancels a
``HOME`` (``cancel`` with ``slowing``: a seek or a touch goes on toward
the switch). Those motors are watched until they have come to rest: each
run they start toward their switch meanwhile is a switch run too, which the
driver cuts at the switch; one reported so is then stopped dead in the
engine as well, at the next ``step`` (as the homing does at its switch).
So no motor travels past its switch unseen, and its count is the
driver's, at the edge.

Invariants:
- at most one ``HOME`` is under way;
- once it is over, only the homing runs the driver has not reported, and
  the watched runs, are kept;
- a motor is watched only from a ``HOME``'s start or a stop that cancelled
  its seek or touch, while it ramps and moves, and is not being homed,
  until the engine has it at rest, it starts a run the other way, or the
  driver reports one of its runs at the switch.

Pure: time is the engine's, nothing here reads a clock.
"""

from __future__ import annotations

from collections.abc import Container

from halfstep.engine.engine import Engine
from halfstep.engine.homing import Homing
from halfstep.engine.plan import Run, RunDone
from halfstep.engine.uncertainty import Counters
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.model import MOTORS, Motor
from halfstep.protocol.replies import Reply


class HomeRuns:
    """A ``HOME`` under way (or none) and its runs to the switch."""

    def __init__(self) -> None:
        self._homing: Homing | None = None
        self._switch_runs: set[int] = set()  # homing runs: the driver cuts them at the switch
        # The ramped motors a stop slows down, maybe toward their switch (each
        # with that direction), and their runs toward it meanwhile.
        self._watched: dict[Motor, int] = {}
        self._watch_runs: dict[int, Motor] = {}
        self._at_switch: list[RunDone] = []  # watched runs the driver cut at the switch
        self._lingering: set[int] = set()  # of those, the ones the engine has not ended yet

    @property
    def active(self) -> bool:
        return self._homing is not None

    @property
    def due(self) -> bool:
        """Whether a report came that the ``HOME`` (or a watched motor) must act upon."""
        return bool(self._at_switch) or (self._homing is not None and self._homing.due)

    def begin(self, arm: ArmSpec, motors: tuple[Motor, ...] | None, ticket: int) -> None:
        self._homing = Homing(arm, arm.homing_groups(motors), ticket)
        # Its first step stops the chain: the ramped motors with a switch slow
        # down, and those moving toward it are watched (the ones at rest are
        # dropped at that step, before the stop).
        self._watched = {
            motor: spec.home.direction
            for motor, spec in zip(MOTORS, arm.motors, strict=True)
            if spec.home is not None and spec.accel is not None
        }

    def step(self, engine: Engine, counters: Counters) -> Reply | None:
        """Act upon the reports (``due``): the ``HOME``'s reply once it is over."""
        self._stop_watched(engine)
        homing = self._homing
        if homing is None or not homing.due:
            return None
        # The group's motors as it stood: once its last touch is over, the
        # homing holds the next group's (or none).
        motors = homing.motors
        reply = homing.step(engine)
        homed = engine.homed()
        for motor in (*motors, *homing.motors):
            if homed[motor]:  # found on its switch: its position is known again
                counters.clear(motor)
        return reply

    def end(self, in_driver: Container[int]) -> int:
        """The ``HOME`` is over: the ticket it answers."""
        homing = self._homing
        assert homing is not None
        self._homing = None
        # A homing run the driver has not reported yet may still end at its
        # switch before the stop reaches it: its correction is no news then
        # (nor that of a watched run the engine has yet to end).
        keep = self._lingering
        self._switch_runs = {r for r in self._switch_runs if r in in_driver or r in keep}
        return homing.ticket

    def cancel(self, engine: Engine, why: str, *, slowing: bool = False) -> Reply | None:
        """Stop the ``HOME`` under way: its ``ERR`` (``None``: none was).

        ``slowing``: by a stop, which slows the ramped motors down rather
        than halting them; those seeking or touching their switch are
        watched until they rest."""
        homing = self._homing
        if homing is None:
            return None
        if slowing:
            moving = homing.toward_switch().items()
            self._watched.update((m, d) for m, d in moving if engine.motion(m))
        else:
            self._watched = {}  # every motor halted: nothing slows down
        return homing.cancel(engine, why)

    def started(self, run: Run) -> bool:
        """``run`` starts: whether it is a homing run, to be cut at the switch
        (or a watched motor's, toward its switch)."""
        homing = self._homing
        if homing is not None and run.motor in homing.motors:
            self._watched.pop(run.motor, None)  # its homing watches its switch now
            if homing.started(run):
                self._switch_runs.add(run.run_id)
                return True
            return False
        direction = self._watched.get(run.motor)
        if direction is None:
            return False
        if run.direction != direction:  # it came to rest, and goes back: no longer watched
            del self._watched[run.motor]
            return False
        self._switch_runs.add(run.run_id)
        self._watch_runs[run.run_id] = run.motor
        return True

    def to_switch(self, run_id: int) -> bool:
        return run_id in self._switch_runs

    def done(self, item: RunDone) -> None:
        """The driver reported ``item`` over."""
        if self._watch_runs.pop(item.run_id, None) is not None:
            if item.at_switch:
                self._watched.pop(item.motor, None)
                self._at_switch.append(item)  # stopped in the engine at the next step
            else:
                self._switch_runs.discard(item.run_id)
        elif self._homing is None:  # its homing over, the engine ended it: paired now
            self._switch_runs.discard(item.run_id)
        else:
            self._homing.report(item)  # acted upon at the next turn (handle_timer)

    def _stop_watched(self, engine: Engine) -> None:
        """Each watched run the driver cut at the switch: the engine, a lead
        ahead, stops its motor there too, dead (unless the motor has moved on
        to a run planned after it: the driver goes on with that one, from
        rest at the switch). A watched motor at rest is watched no more."""
        if self._lingering:  # (this runs every timer turn: the live runs only when needed)
            live = {run.run_id for run in engine.live_runs()}
            for run_id in [r for r in self._lingering if r not in live]:  # paired by now
                self._lingering.discard(run_id)
                self._switch_runs.discard(run_id)
        for done in self._at_switch:
            runs = [run.run_id for run in engine.live_runs() if run.motor == done.motor]
            if runs and runs[-1] == done.run_id:
                engine.halt_motion(done.motor)  # its correction: no news (to_switch)
            if done.run_id in runs[:-1]:  # the engine ends it later: no news then either
                self._lingering.add(done.run_id)
            else:
                self._switch_runs.discard(done.run_id)
        self._at_switch = []
        self.settle(engine)

    def settle(self, engine: Engine) -> None:
        """A watched motor the engine has at rest is watched no more: a run it
        starts later is no switch run (the session asks after each line, so
        two lines at one instant see what a timer turn between them would)."""
        if self._watched:
            for motor in [m for m in self._watched if not engine.motion(m)]:
                del self._watched[motor]


__all__ = ["HomeRuns"]
