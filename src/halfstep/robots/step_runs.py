"""The step timer's record of each run it is making (``robots/steps.py``):
``PendingRun``, the steps made, the shift, the cut, the instants computed
ahead."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from halfstep.engine.plan import Run, RunDone


@dataclass(slots=True)
class PendingRun:
    """A run the step timer was told of and has not ended: queued behind its
    motor's earlier runs, or making its steps."""

    run: Run
    count: int | None  # as last told: a cut lowers it
    delivered: int = 0
    to_switch: bool = False  # a homing run: it ends at the motor's switch
    at_switch: bool = False  # it did
    checked: bool = False  # its switch read as it came up (pressed already: no step)
    shift_ns: int = 0  # how far behind its plan the rest of the run is
    cut_ns: int | None = None  # the instant of its cut: a shifted run ends there
    kept: int | None = None  # the steps its cut gave it (the plan's, made or not)
    overran: bool = False  # its cut came late: it made steps past it
    # The plan's instants of the next steps to make (delivered + 1, + 2, ...),
    # once asked or computed ahead (a ramped step time costs a square root:
    # ``StepTimer._fill_ahead`` computes them while no step is due), and of
    # the last one made.
    ahead: deque[int] = field(default_factory=deque)
    made_ns: int | None = None
    unsure: int = 0  # a step whose write raised: made or not, nobody knows
    filling: bool = False  # in the step timer's queue of runs to compute ahead

    def _instant(self, i: int) -> int:
        """The plan's instant of step ``delivered + 1 + i``."""
        ahead = self.ahead
        while len(ahead) <= i:
            ahead.append(self.run.step_ns(self.delivered + 1 + len(ahead)))
        return ahead[i]

    def planned(self) -> int:
        """The plan's instant of the next step to make (``delivered + 1``)."""
        ahead = self.ahead
        return ahead[0] if ahead else self._instant(0)

    def fill(self, depth: int) -> bool:
        """Compute the instant of one more of the next ``depth`` steps (none
        past the run's count); ``False``: they all are."""
        ahead = self.ahead
        k = self.delivered + 1 + len(ahead)
        count = self.count
        if len(ahead) >= depth or (count is not None and k > count):
            return False
        ahead.append(self.run.step_ns(k))
        return True

    def hit(self) -> None:
        """The switch is pressed: no step after the ones made."""
        self.count = self.delivered
        self.at_switch = True
        if self.kept is not None:  # the steps after these were not made for the switch
            self.kept = min(self.kept, self.delivered)

    def next_due(self) -> int | None:
        count = self.count
        if count is not None and self.delivered >= count:
            return None
        due = self.planned() + self.shift_ns
        if self.shift_ns and self.cut_ns is not None and due > self.cut_ns:
            return None  # shifted past its cut: not made
        return due

    def follow(self, made_ns: int, planned_ns: int) -> None:
        """Come after a run whose last step was made at ``made_ns``, where the
        plan's last step before it (made or not: ``after``) is at
        ``planned_ns`` (it was shifted, or cut late): start no earlier
        than that step, and make the first step at the plan's spacing from it.
        A ramped run that goes on with the motion (moving as it starts) keeps
        the motion's spacing, from ``planned_ns`` to its first step: that step
        is a part of a spacing after its start, an instant between two steps,
        so without this, a burst (decisions.md 3). Any other run keeps at most
        its own spacing (its own if it was planned to start before that step)."""
        shift = max(self.shift_ns, made_ns - self.run.start_ns)
        if self.count is None or self.count > 0:
            first = self.planned()
            motion = self.run.motion
            if first <= planned_ns:
                gap = self.spacing()
            elif motion is not None and motion.v0 > 0:
                gap = first - planned_ns
            else:
                gap = min(first - planned_ns, self.spacing())
            shift = max(shift, made_ns + gap - first)
        self.shift_ns = shift

    def spacing(self) -> int:
        """The plan's spacing from the next step to make to the one after it
        (from the one before, for the run's last step): half of it is the
        lateness the step may have before the rest of the run shifts."""
        run = self.run
        k = self.delivered + 1
        planned = self.planned()
        if run.count is None or k < run.count:
            return self._instant(1) - planned
        before = self.made_ns if self.made_ns is not None else run.step_ns(k - 1) if k > 1 else None
        return planned - (run.start_ns if before is None else before)

    def made(self) -> None:
        """The next step was made."""
        ahead = self.ahead
        self.made_ns = ahead.popleft() if ahead else self.run.step_ns(self.delivered + 1)
        self.delivered += 1

    def done(self) -> RunDone:
        run = self.run
        return RunDone(
            run.run_id, run.motor, run.direction, self.delivered, self.unsure, self.at_switch
        )


# What a motor's next run follows (``StepTimer._after``): the instant its last
# step was really made, if off its plan (``None``: on time, the next run keeps
# its plan), and the plan's instant of the last step it was to make.
After = tuple[int | None, int | None]


def after(over: PendingRun, before: After) -> After:
    """What the motor's next run follows once ``over`` is over (``before``:
    what ``over`` itself followed).

    - The step made: ``over``'s last, at its real instant if off its plan
      (shifted, or cut late), else ``None``; a run that made no step leaves
      it as it was.
    - The plan's step: the last one ``over``'s cut kept, made or not (a
      shifted run cut at its instant loses the steps it could not make by
      then, and the motion going on from there keeps its spacing from the
      plan, not from the last made, which would keep the whole shift: a
      pause at speed; a run cut late made steps past it). Without a cut,
      or with all it kept made, its last made; a cut that kept none leaves
      the one before."""
    made, planned = before
    kept, last = over.kept, over.made_ns
    if kept is None or kept == over.delivered:
        planned = last if last is not None else planned
    elif kept > 0:
        planned = over.run.step_ns(kept)
    if last is not None:
        made = last + over.shift_ns if over.shift_ns or over.overran else None
        planned = last if planned is None else planned  # a late cut of a first run: its last made
    return made, planned
