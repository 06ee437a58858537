"""The session's side of a ``HOME`` (engine/homing.py has its state machine).

How this works. ``Session`` (engine/session.py) owns one ``HomeRuns``: it
holds the ``Homing`` under way, if any, and the homing runs the driver cuts
at the switch (``started``), whose corrections are no news (``to_switch``).
``step`` moves the ``HOME`` on, clearing the uncertain mark of each motor
found on its switch; ``end`` and ``cancel`` close it and say whose ticket
it answers.

Invariants:
- at most one ``HOME`` is under way;
- once it is over, only the homing runs the driver has not reported are kept.

Pure: time is the engine's, nothing here reads a clock.
"""

from __future__ import annotations

from collections.abc import Container

from halfstep.engine.engine import Engine
from halfstep.engine.homing import Homing
from halfstep.engine.plan import Run, RunDone
from halfstep.engine.uncertainty import Counters
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import Reply


class HomeRuns:
    """A ``HOME`` under way (or none) and its runs to the switch."""

    def __init__(self) -> None:
        self._homing: Homing | None = None
        self._switch_runs: set[int] = set()  # homing runs: the driver cuts them at the switch

    @property
    def active(self) -> bool:
        return self._homing is not None

    @property
    def due(self) -> bool:
        """Whether a report came that the ``HOME`` must act upon."""
        return self._homing is not None and self._homing.due

    def begin(self, arm: ArmSpec, motors: tuple[Motor, ...] | None, ticket: int) -> None:
        self._homing = Homing(arm, arm.homing_groups(motors), ticket)

    def step(self, engine: Engine, counters: Counters) -> Reply | None:
        """Act upon the reports (``due``): the ``HOME``'s reply once it is over."""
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
        # switch before the stop reaches it: its correction is no news then.
        self._switch_runs = {r for r in self._switch_runs if r in in_driver}
        return homing.ticket

    def cancel(self, engine: Engine, why: str) -> Reply | None:
        """Stop the ``HOME`` under way: its ``ERR`` (``None``: none was)."""
        homing = self._homing
        return None if homing is None else homing.cancel(engine, why)

    def started(self, run: Run) -> bool:
        """``run`` starts: whether it is a homing run, to be cut at the switch."""
        if self._homing is not None and self._homing.started(run):
            self._switch_runs.add(run.run_id)
            return True
        return False

    def to_switch(self, run_id: int) -> bool:
        return run_id in self._switch_runs

    def done(self, item: RunDone) -> None:
        """The driver reported ``item`` over."""
        if self._homing is None:  # its homing over, the engine ended it: paired now
            self._switch_runs.discard(item.run_id)
        else:
            self._homing.report(item)  # acted upon at the next turn (handle_timer)


__all__ = ["HomeRuns"]
