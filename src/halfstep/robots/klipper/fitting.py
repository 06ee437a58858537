"""Fitting a run's exact step times to the MCU's stepper commands (pure).

How this works. Klipper's stepper makes a move ``queue_step interval count
add`` as ``count`` steps, the first ``interval`` ticks after the step before
it (the last step of the move before, or the tick ``reset_step_clock`` set),
each next interval ``add`` ticks longer than the one before. A constant-rate
run steps at exact instants ``first_ns + (k - 1) * interval_ns``, which on the
MCU's clock are fractional ticks ``first + (k - 1) * interval``
(``RunTicks``). ``RunTicks.fit_next`` queues the next steps as one segment
with ``add = 0``: one whole-tick interval, as many steps as keep every one
within ``bound`` ticks of its exact tick (at least one tick:
docs/klipper.md, "Timing"), never more than ``MAX_COUNT`` (``queue_step``'s
count is 16 bits), and only those due before the horizon. A ramped run (one
with a ``motion``, decisions.md section 8) is ``RampTicks``: its segments use
``add`` and are fitted by ``engine.ramp_fit`` so that no step is late and
none more than ``max_error_ns`` early; the cruise is ``add = 0``.

Invariants: the segments of a run cover its steps ``1 .. queued`` in order,
each starting at the step after the one before; ``StepperQueue.tail`` is the
tick of the last step queued on the stepper, whatever run it belongs to, so
the next segment's interval counts from there. Nothing here reads a clock or
sends a byte: the caller converts nanoseconds to ticks and sends the
commands (``queue_step``'s clock values are 32 bits on the wire; ticks here
are 64-bit, the caller takes them modulo 2**32).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction

from halfstep.engine.plan import Run
from halfstep.engine.ramp_fit import Segment as RampSegment
from halfstep.engine.ramp_fit import TickClock, queue_steps

# queue_step's count is a 16-bit field ("%hu"): a longer run is split.
MAX_COUNT = 0xFFFF
# A first step farther than this from the stepper's last one is timed from a
# fresh ``reset_step_clock``: intervals are 32 bits, and the firmware reads a
# time more than 2**31 ticks ahead as one in the past.
RESET_GAP_TICKS = 1 << 30


@dataclass(frozen=True, slots=True)
class ResetStepClock:
    """``reset_step_clock``: the next move's interval counts from ``clock``."""

    clock: int


@dataclass(frozen=True, slots=True)
class SetNextStepDir:
    """``set_next_step_dir``: the DIR pin's value for the moves that follow."""

    dir: int


@dataclass(frozen=True, slots=True)
class QueueStep:
    """``queue_step``: ``count`` steps, the first ``interval`` ticks after the one
    before, each next interval ``add`` ticks longer (0 for a constant rate)."""

    interval: int
    count: int
    add: int = 0


StepCommand = ResetStepClock | SetNextStepDir | QueueStep


@dataclass(slots=True)
class Segment:
    """One ``queue_step`` of a run: its steps ``k0 .. k0 + count - 1``.

    Step ``k0 + i`` is at ``first_tick + i * interval + add * i (i + 1) / 2``:
    the MCU adds ``add`` to the interval after each step (stepper.c).
    """

    k0: int  # the run's step number (1-based) of its first step
    count: int
    first_tick: int
    interval: int
    add: int = 0

    def tick(self, k: int) -> int:
        i = k - self.k0
        return self.first_tick + i * self.interval + self.add * (i * (i + 1) // 2)


@dataclass(slots=True)
class StepperQueue:
    """What the MCU's stepper holds of ours: its step clock and DIR pin."""

    tail: int | None = None  # the tick of the last step queued
    need_reset: bool = True
    dir_sent: int = 0  # the firmware's next_step_dir after config_stepper

    def dropped(self) -> None:
        """The MCU dropped the stepper's queue (a trsync stop, a restart)."""
        self.tail = None
        self.need_reset = True
        self.dir_sent = 0


class QueuedSteps:
    """The segments of a run sent so far: the tick of each step queued."""

    def __init__(self) -> None:
        self.queued = 0  # steps sent to the MCU
        self.segments: list[Segment] = []
        self.starts: list[int] = []  # each segment's k0, for bisect

    def tick_of(self, k: int) -> int:
        """The tick of step ``k`` as queued (1 <= ``k`` <= ``queued``)."""
        index = bisect.bisect_right(self.starts, k) - 1
        return self.segments[index].tick(k)

    def made_by(self, tick: int) -> int:
        """Steps of this run queued at or before ``tick``."""
        low, high = 0, self.queued
        while low < high:
            middle = (low + high + 1) // 2
            if self.tick_of(middle) <= tick:
                low = middle
            else:
                high = middle - 1
        return low

    def truncate(self, made: int) -> None:
        """Forget what was queued past ``made`` steps (the MCU dropped it)."""
        self.queued = made
        while self.segments and self.segments[-1].k0 > made:
            self.segments.pop()
            self.starts.pop()
        if self.segments:
            last = self.segments[-1]
            last.count = made - last.k0 + 1

    def _record(self, k: int, count: int, previous: int, interval: int, add: int) -> int:
        """A segment sent after the tick ``previous``: returns its last step's tick."""
        segment = Segment(k, count, previous + interval, interval, add)
        self.segments.append(segment)
        self.starts.append(k)
        self.queued += count
        return segment.tick(k + count - 1)

    def ideal(self, k: int) -> float:
        """The exact tick of step ``k``."""
        raise NotImplementedError

    def next_due(self, limit: int | None, horizon: float) -> float | None:
        """The exact tick of the next step to queue, if it is before ``horizon``."""
        if limit is not None and self.queued >= limit:
            return None
        target = self.ideal(self.queued + 1)
        return None if target > horizon else target

    def fit_next(
        self,
        stepper: StepperQueue,
        *,
        dir_value: int,
        limit: int | None,
        horizon: float,
        bound: int = 0,
    ) -> list[StepCommand]:
        """The commands that queue this run's next segment, or none.

        None when ``limit`` steps are queued already or the next step's exact
        tick lies past ``horizon``. Otherwise a ``reset_step_clock`` first if
        the stepper's clock needs one, a ``set_next_step_dir`` if the DIR pin
        changes, then one ``queue_step``; ``stepper`` and this run record it.
        ``bound`` is a constant-rate run's error bound in ticks (``fit``); a
        ramp's is its ``max_error_ns``, and it raises ``ValueError`` for steps
        no ``queue_step`` can make (two within one tick, or farther apart than
        an interval holds).
        """
        target = self.next_due(limit, horizon)
        if target is None:
            return []
        k = self.queued + 1
        commands: list[StepCommand] = []
        previous = stepper.tail
        if previous is None or stepper.need_reset or target - previous > RESET_GAP_TICKS:
            previous = self._reset_tick(k, target)
            commands.append(ResetStepClock(previous))
            stepper.need_reset = False
        if dir_value != stepper.dir_sent:
            commands.append(SetNextStepDir(dir_value))
            stepper.dir_sent = dir_value
        step = self._next_step(k, target, previous, limit=limit, horizon=horizon, bound=bound)
        commands.append(step)
        stepper.tail = self._record(k, step.count, previous, step.interval, step.add)
        self._queued(limit, stepper.tail)
        return commands

    def _queued(self, limit: int | None, tail: int) -> None:
        """A segment was queued, its last step at ``tail``, under ``limit``."""

    def _reset_tick(self, k: int, target: float) -> int:
        """The tick the step clock is reset to before step ``k``, due at ``target``."""
        raise NotImplementedError

    def _next_step(
        self, k: int, target: float, previous: int, *, limit: int | None, horizon: float, bound: int
    ) -> QueueStep:
        """The ``queue_step`` from step ``k``, the step before at tick ``previous``."""
        raise NotImplementedError


class RunTicks(QueuedSteps):
    """A constant-rate run's steps on the MCU's clock, and the part of it queued so far."""

    def __init__(self, first: float, interval: float) -> None:
        super().__init__()
        self.first = first  # the exact tick of step 1
        self.interval = interval  # ticks between steps, exact

    def ideal(self, k: int) -> float:
        """The exact tick of step ``k``."""
        return self.first + (k - 1) * self.interval

    def shift(self, ticks: float) -> None:
        """Make the steps not queued yet that many ticks later (a late start)."""
        self.first += ticks

    def _reset_tick(self, k: int, target: float) -> int:
        return round(target) - max(1, round(self.interval))

    def _next_step(
        self, k: int, target: float, previous: int, *, limit: int | None, horizon: float, bound: int
    ) -> QueueStep:
        remaining = limit - self.queued if limit is not None else MAX_COUNT
        if not self.interval:
            in_horizon = 1
        elif horizon == math.inf:
            in_horizon = MAX_COUNT
        else:
            in_horizon = int((horizon - target) // self.interval) + 1
        room = min(remaining, in_horizon, MAX_COUNT)
        interval, count = fit(previous, target, self.interval, room, bound)
        return QueueStep(interval, count)


class RampTicks(QueuedSteps):
    """A ramped run's steps on the MCU's clock: ``queue_step`` with ``add``.

    The run's ``motion`` times its steps (decisions.md section 8); each
    segment is fitted by ``engine.ramp_fit.queue_steps`` so that no step is
    late on ``clock`` and none is more than ``max_error_ns`` early or more
    than half its interval early. ``clock`` is fixed when the run's first
    segment is made (the MCU's clock as the host estimates it then), so every
    segment of the run agrees on the ticks.
    """

    def __init__(self, run: Run, clock: TickClock, max_error_ns: int) -> None:
        super().__init__()
        if run.motion is None:
            raise ValueError("RampTicks needs a ramped run (its motion)")
        self.run = run
        self.motion = run.motion
        self.clock = clock
        self.max_error_ns = max_error_ns
        # The fit goes on where it stopped while nothing changes under it (the
        # limit, the stepper's last tick): a segment past the horizon is sent
        # in two parts, its rest kept for the next call.
        self._fit: Iterator[RampSegment] | None = None
        self._fit_for: tuple[int | None, int] | None = None
        self._rest: RampSegment | None = None

    def truncate(self, made: int) -> None:
        """Forget what was queued past ``made`` steps (the MCU dropped it)."""
        super().truncate(made)
        self._fit = None

    def ideal(self, k: int) -> float:
        """The exact tick of step ``k`` on the run's clock."""
        clock = self.clock
        return clock.scaled(self.run.step_ns(k)) / clock.scale

    def shift(self, ticks: float) -> None:
        """Make the steps not queued yet at least that many ticks later (a late start)."""
        clock = self.clock
        self.clock = TickClock(clock.origin_ns, clock.origin_tick + math.ceil(ticks), clock.freq)
        self._fit = None

    def _before_ns(self, k: int) -> int:
        """When the step before step ``k`` was due: the run's own, or the motion's start."""
        if k > 1:
            return self.run.step_ns(k - 1)
        motion = self.motion
        if motion.v0 == 0:
            return math.ceil(motion.t0)
        return math.floor(motion.t0 - motion.u0 / motion.v0)  # it passed u = 0 then

    def _queued(self, limit: int | None, tail: int) -> None:
        self._fit_for = (limit, tail)  # the fit goes on from here while nothing changes

    def _reset_tick(self, k: int, target: float) -> int:
        clock = self.clock
        before = math.floor(Fraction(clock.scaled(self._before_ns(k)), clock.scale))
        first = math.floor(target)
        return min(max(before, first - RESET_GAP_TICKS), first - 1)

    def _next_step(
        self, k: int, target: float, previous: int, *, limit: int | None, horizon: float, bound: int
    ) -> QueueStep:
        if self._fit is None or self._fit_for != (limit, previous):
            self._fit = queue_steps(
                self.motion,
                self.clock,
                previous_tick=previous,
                previous_ns=self._before_ns(k),
                first=k,
                last=limit,
                max_error_ns=self.max_error_ns,
            )
            self._rest = None
        segment = self._rest if self._rest is not None else next(self._fit)
        self._rest = None
        count = _within(segment, previous, horizon)
        if count < segment.count:  # past the horizon: the same steps, sent in two parts
            self._rest = RampSegment(
                segment.interval + count * segment.add, segment.count - count, segment.add
            )
        return QueueStep(segment.interval, count, segment.add)


def _within(segment: RampSegment, previous: int, horizon: float) -> int:
    """How many of ``segment``'s steps after the tick ``previous`` are queued by
    ``horizon`` (at least one), on their queued ticks: the arithmetic of the
    segment, not a step time each (a queued tick is never after its step's
    exact one, and at most ``max_error_us`` before it)."""
    count = segment.count
    if horizon == math.inf or segment.tick(previous, count - 1) <= horizon:
        return count
    low, high = 1, count - 1  # the first step is due by it (next_due); the last is not
    while low < high:
        middle = (low + high + 1) // 2
        if segment.tick(previous, middle - 1) <= horizon:
            low = middle
        else:
            high = middle - 1
    return low


def run_clock(first_ns: int, first_tick: float, ticks_per_ns: float) -> TickClock:
    """An exact ns-to-tick line through the host's estimate at ``first_ns``.

    The tick is rounded down (a hundredth of a tick first, against float
    noise) and the rate to a thousandth of a tick a second: the line is never
    later than the estimate, and at most a tick earlier.
    """
    freq = Fraction(ticks_per_ns * 1e9).limit_denominator(1000)
    return TickClock(first_ns, math.floor(first_tick - 0.01), freq)


def fit(previous: int, target: float, ideal: float, room: int, bound: int) -> tuple[int, int]:
    """The longest whole-tick segment after ``previous``: ``(interval, count)``.

    Its first step is due at ``target`` and each next one ``ideal`` ticks
    later; every step stays within ``bound`` ticks of that, and ``count`` is
    at most ``room``. When neither the floor nor the ceiling of ``ideal``
    keeps the first step within the bound (a step clock just reset, a run
    after a pause), one step lands on the nearest tick.
    """
    best_interval = max(1, round(target - previous))
    best_count = 1
    for interval in {math.floor(ideal), math.ceil(ideal)}:
        if interval < 1:
            continue
        first_error = previous + interval - target
        if abs(first_error) > bound:
            continue
        drift = interval - ideal
        if abs(drift) < 1e-12:
            count = room
        elif drift > 0:
            count = int((bound - first_error) / drift) + 1
        else:
            count = int((bound + first_error) / -drift) + 1
        count = max(1, min(count, room))
        if count > best_count:
            best_interval, best_count = interval, count
    return best_interval, best_count


def fit_run(
    first: float,
    interval: float,
    count: int,
    *,
    dir_value: int,
    bound: int,
    stepper: StepperQueue | None = None,
) -> list[StepCommand]:
    """Every command for a whole run of ``count`` steps (no horizon)."""
    stepper = stepper if stepper is not None else StepperQueue()
    ticks = RunTicks(first, interval)
    commands: list[StepCommand] = []
    while ticks.queued < count:
        commands += ticks.fit_next(
            stepper, dir_value=dir_value, limit=count, horizon=math.inf, bound=bound
        )
    return commands


__all__ = [
    "MAX_COUNT",
    "QueueStep",
    "QueuedSteps",
    "RampTicks",
    "ResetStepClock",
    "RunTicks",
    "Segment",
    "SetNextStepDir",
    "StepCommand",
    "StepperQueue",
    "fit",
    "fit_run",
    "run_clock",
]
