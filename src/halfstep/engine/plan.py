"""The plan: what a robot driver executes, and what it says back.

This is the one module of the engine a driver (``halfstep.robots``) imports:
the ``Run`` and the messages that travel between the engine and a driver.
Nothing here computes the plan; the engine (``engine/engine.py``) and the
``Session`` (``engine/session.py``) do.

A ``Run`` is every half-step one motor makes for one instruction: the k-th
step (k = 1 .. count) is due at ``first_ns + (k - 1) * interval_ns``. A run of
10**9 steps costs what a run of 10 does.

A ramped run (a motor with ``accel``, decisions.md section 8) carries its
``motion``, a ``RampRun`` (``engine/ramp.py``): its k-th step is due at
``motion.time_of_step(k)``, still O(1) from the description; ``first_ns`` is
then its first step's instant and ``interval_ns`` the fastest interval it
reaches (the instruction's). A driver never computes a step time itself: it
asks ``step_ns(k)`` and ``steps_until(t)``, which mean the same for both kinds.

What the engine decides for the motors leaves the ``Session`` as
``PlanChange`` values, collected until the shell takes them (one batch per
turn of lines):

- ``RunStarted(run)``: a motor makes ``run``'s steps (first step, interval,
  count or no end);
- ``RunCut(run_id, motor, count, at_ns)``: that run keeps its first ``count``
  steps (those due at or before ``at_ns``) and makes none after;
- ``Halt()``: every motor stops at once, whatever was planned (shutdown,
  a fault, an internal error).

A homing run (``RunStarted(run, to_switch=True)``) is the one a driver may
end on its own: at the motor's switch, with a ``RunDone`` that says
``at_switch`` and the step count at the edge (decisions.md 9).

Because the engine runs ahead of the motors by the lead, a cut reaches the
driver before any step past it is due, and the driver never has to undo a
step. If a stall delivers a cut late anyway, or a driver stops early (a
fault), the driver reports what it really made: every run ends in the driver
with a ``RunDone`` giving its real step count. The session's ledger
(``engine/ledger.py``) pairs that with the count the engine gave the run
and corrects the motor's counter by the difference.

Invariant: every run the engine makes is announced once with ``RunStarted``,
and cut at most once per stop, in the order the engine decided them.

Pure data: this module reads no clock and imports nothing of the engine but
the ramp's description (``engine/ramp.py``, pure arithmetic).
"""

from __future__ import annotations

from dataclasses import dataclass

from halfstep.engine.ramp import RampRun
from halfstep.protocol.model import Motor


@dataclass(frozen=True, slots=True)
class Run:
    """The half-steps of one motor for one instruction.

    ``direction`` is +1 (R: the counter goes up) or -1 (L). ``count`` is
    ``None`` for a run with no end of its own (unit U). ``run_id`` numbers the
    runs an engine has made, so a driver can tell a shortened run from a new
    one. ``motion`` is set for a ramped run: it times the steps, and ``count``
    (never more than the motion's) says how many of them the run makes.
    """

    run_id: int
    motor: Motor
    direction: int
    first_ns: int
    interval_ns: int
    count: int | None
    motion: RampRun | None = None

    @property
    def start_ns(self) -> int:
        """When the motion started: one interval before the first step, or the ramp's start."""
        if self.motion is not None:
            t0 = self.motion.t0
            return -(-t0.numerator // t0.denominator)
        return self.first_ns - self.interval_ns

    def steps_until(self, t_ns: int) -> int:
        """How many of this run's steps are due at or before ``t_ns``."""
        if t_ns < self.first_ns:
            return 0
        if self.motion is not None:
            due = self.motion.steps_by(t_ns)
        else:
            due = (t_ns - self.first_ns) // self.interval_ns + 1
        return due if self.count is None or due < self.count else self.count

    def step_ns(self, k: int) -> int:
        """When step ``k`` (1-based) is due."""
        if self.motion is not None:
            return self.motion.time_of_step(k)
        return self.first_ns + (k - 1) * self.interval_ns

    @property
    def last_ns(self) -> int | None:
        """When the last step is due, or ``None`` if the run has no end."""
        if self.count is None:
            return None
        return self.step_ns(self.count)

    def truncated(self, t_ns: int) -> Run:
        """This run cut at ``t_ns``: the steps due at or before it, none after."""
        count = self.steps_until(t_ns)
        return Run(
            self.run_id,
            self.motor,
            self.direction,
            self.first_ns,
            self.interval_ns,
            count,
            self.motion,
        )


# -- what travels to the driver, and back ------------------------------------


@dataclass(frozen=True, slots=True)
class RunStarted:
    """Make this run's steps: step k at ``run.first_ns + (k - 1) * interval``.

    ``to_switch``: a homing run (engine/homing.py). The driver watches the
    motor's switch and ends the run itself at the step the switch is found
    pressed after (none if it is pressed already), as a step process or a
    microcontroller would, and says so: its ``RunDone`` has ``at_switch``.
    """

    run: Run
    to_switch: bool = False


@dataclass(frozen=True, slots=True)
class RunCut:
    """Run ``run_id`` keeps its first ``count`` steps, those due by ``at_ns``.

    A driver that shifted the run (a stall: its steps follow the plan late,
    never in a burst) ends it at ``at_ns`` all the same, with the steps made
    by then: a cut is an instant of the chain (a set ends, the next starts).
    ``by_count``: it keeps its ``count`` steps, shifted or not (a run cut to
    stop on a soft limit, whose steps are a position, not a time).
    """

    run_id: int
    motor: Motor
    count: int
    at_ns: int
    by_count: bool = False


@dataclass(frozen=True, slots=True)
class Halt:
    """Every motor stops at once, whatever was planned."""


PlanChange = RunStarted | RunCut | Halt


@dataclass(frozen=True, slots=True)
class RunDone:
    """A run is over in the driver: the motor really made ``steps`` of it.

    ``error_bound`` is 0 when ``steps`` is exact (the normal path, and every
    stop a driver saw happen). A driver that cannot know (a microcontroller
    that shut down, a step process that died) gives its best estimate in
    ``steps`` and in ``error_bound`` how far from it the true count can be
    at most, either way; ``None`` if it cannot bound it at all. The session
    then marks the motor's position uncertain (decisions.md section 9).
    """

    run_id: int
    motor: Motor
    direction: int
    steps: int
    error_bound: int | None = 0
    # A homing run (``RunStarted.to_switch``) the driver ended at its switch:
    # ``steps`` is the count at the edge, exactly.
    at_switch: bool = False

    @property
    def exact(self) -> bool:
        return self.error_bound == 0


__all__ = [
    "Halt",
    "PlanChange",
    "Run",
    "RunCut",
    "RunDone",
    "RunStarted",
]
