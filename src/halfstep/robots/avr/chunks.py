"""A run's next steps as one ``queue_run`` chunk for the AVR board (docs/firmware.md).

``ChunkFitter`` is the fitting half of ``AvrRobot`` (``driver.py``, which
decides when a chunk is sent): from a run's step ``k0``, the first tick,
interval, count and ``add`` of the chunk the board makes next, on the clock
sync's estimate of the board's clock. A constant-rate run's chunks have
``add = 0`` and keep every step within ``max_error_ns`` (at least one tick)
of its exact time; a ramped run (``run.motion``) is fitted by
``engine.ramp_fit.queue_steps``: no step late, none more than
``ramp_error_ns`` early, the interval changing by ``add`` each step. A run
the board cannot make (too fast, intervals too long, an ``add`` out of its
range) is refused with a ``RobotError`` before anything of it is sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

from halfstep.engine.plan import Run, RunDone
from halfstep.engine.ramp_fit import TickClock, queue_steps
from halfstep.robots.avr.link import BoardLink
from halfstep.robots.base import RobotError


@dataclass(slots=True)
class RunState:
    """A run of the plan on one motor, and what of it is sent to the board."""

    run: Run
    count: int | None  # the steps planned (a cut lowers it)
    sent: int = 0  # steps sent to the board
    start: int | None = None  # the motor's step counter before this run's first step
    tick: int = 0  # a ramped run: the board's tick of step ``sent`` (once sent > 0)
    to_switch: bool = False  # a homing run: the board ends it at the switch
    at_switch: bool = False  # it did
    last_chunk: int | None = None  # a homing run: the axis's chunk count after its last one

    def end_ns(self) -> int | None:
        return None if self.count is None else self.run.step_ns(self.count)

    def done(self, steps: int) -> RunDone:
        return RunDone(
            self.run.run_id, self.run.motor, self.run.direction, steps, at_switch=self.at_switch
        )


class ChunkFitter(BoardLink):
    """The board's link, and a run's steps fitted to its chunks; the plan is the subclass's."""

    def _too_fast(self, run: Run) -> RobotError:
        fastest_us = self.min_interval / self._sync.rate / 1000
        return RobotError(
            f"motor {run.motor.value}: a step every {run.interval_ns / 1000:g} us is "
            f"faster than the board's fastest, every {fastest_us:g} us"
        )

    def _chunk(self, run: Run, k0: int, n: int) -> tuple[int, int, int]:
        """First tick, interval and count (at most ``n``) of the next chunk from step k0."""
        t0 = self._sync.tick_at(run.step_ns(k0))
        first = round(t0)
        limit = max(1.0, self.settings.max_error_ns * self._sync.rate)
        while True:
            if n == 1:
                return first, 0, 1
            tn = self._sync.tick_at(run.step_ns(k0 + n - 1))
            interval = round((tn - t0) / (n - 1))
            if interval < self.min_interval:
                raise self._too_fast(run)
            if interval > self.max_interval:
                n = max(1, n // 2)
                continue
            if abs(first + (n - 1) * interval - tn) <= limit:
                return first, interval, n
            n = max(1, n // 2)

    def _tick_clock(self, now: int) -> TickClock:
        """The clock sync's estimate as an exact line (ramp_fit's ``TickClock``).

        Its origin is the board's tick at ``now`` floored, so a step it puts
        on a tick is never after the estimate's; its rate is the estimate's,
        to a thousandth of a hertz.
        """
        return TickClock(
            now,
            math.floor(self._sync.tick_at(now)),
            Fraction(round(self._sync.rate * 1e12), 1000),
        )

    def _ramp_chunk(self, rs: RunState, k0: int, n: int, now: int) -> tuple[int, int, int, int]:
        """First tick, interval, count (at most ``n``) and add of a ramped run's next chunk."""
        run = rs.run
        motion = run.motion
        assert motion is not None
        clock = self._tick_clock(now)
        if k0 == 1:
            previous_ns = run.start_ns
            previous_tick = clock.scaled(previous_ns) // clock.scale
        else:
            previous_ns = run.step_ns(k0 - 1)
            previous_tick = rs.tick
        segment = next(
            queue_steps(
                motion,
                clock,
                previous_tick=previous_tick,
                previous_ns=previous_ns,
                first=k0,
                last=k0 + n - 1,
                max_error_ns=self.settings.ramp_error_ns,
            )
        )
        first = previous_tick + segment.interval
        rs.tick = segment.last_tick(previous_tick)
        count = segment.count
        if count == 1:
            return first, 0, 1, 0
        add = segment.add
        if not self.min_add <= add <= self.max_add:
            raise RobotError(
                f"motor {run.motor.value}: a ramp the board cannot make "
                f"(add {add} outside {self.min_add}..{self.max_add})"
            )
        interval = segment.interval + add  # from the chunk's step 1 to its step 2
        intervals = [interval, interval + (count - 2) * add]
        if k0 > 1:
            intervals.append(segment.interval)  # from the chunk before
        if min(intervals) < self.min_interval:
            raise self._too_fast(run)
        if max(intervals) > self.max_interval:
            raise RobotError(
                f"motor {run.motor.value}: steps {max(intervals)} ticks apart are "
                f"more than the board's longest interval ({self.max_interval})"
            )
        return first, interval, count, add


__all__ = ["ChunkFitter", "RunState"]
