"""Which steps the step timer's next wake-up writes (``robots/steps.py``),
chosen at the end of a call so that the wake-up writes them first thing:
``Wake``, the steps due at one instant; ``Ready``, that wake-up, the instant
due after it, and the wake-ups just after it to wait for (``NEAR_NS``, on
the clock ``spin_on`` waits on)."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots.step_runs import PendingRun

# A step due this soon after a wake-up's steps (another motor's) is waited
# for and written before their bookkeeping, which with the loop's round
# back to the next wake-up takes 10 to 40 us on a small machine, and up to
# 100 after a batch: ramps leaving their common speed-up make many such
# steps, and motors at nearby rates make some (docs/performance.md 4.1: 20,
# 30, 45 and 60 us measured, 45 and 60 alike, the others later; since the
# longer spin, 90 us against 45: p50 and the rounds' p99 lower for either
# kind in each of four runs, for about a point more of a core spinning).
NEAR_NS = 90_000
# Steps due this little after a wake-up's (other motors', for a driver that
# writes several at once) go in its one write, at the last one's instant: the
# first are late by this at most, where the next write after theirs would make
# the later ones 5 to 6 us late (docs/performance.md 4.1). Never early.
MERGE_NS = 3_000


def spin_on(clock_ns: Callable[[], int] | None) -> Callable[[int], None] | None:
    """A wait until an instant of ``clock_ns``, spinning (``StepTimer``'s
    ``spin_until``: at most ``NEAR_NS`` at a time), if it is the real clock
    (``time.monotonic_ns``, the step process's): a virtual one does not move
    while it is read."""
    if clock_ns is not time.monotonic_ns:
        return None

    def spin_until(t_ns: int) -> None:
        while time.monotonic_ns() < t_ns:
            pass

    return spin_until


@dataclass(frozen=True, slots=True)
class Wake:
    """Steps written at one instant, ``due_ns``: their motors (indices) and
    the steps as the driver is given them (motor, direction, due instant),
    in time order; those of a merged wake-up (``MERGE_NS``) are due from
    ``MERGE_NS`` before ``due_ns`` to ``due_ns``, the others at ``due_ns``."""

    due_ns: int
    indices: list[int]
    steps: list[tuple[Motor, int, int]]

    def made(self) -> list[tuple[int, int]]:
        """Each step's due instant and motor (index)."""
        return [(due, index) for (_, _, due), index in zip(self.steps, self.indices, strict=True)]


@dataclass(frozen=True, slots=True)
class Ready:
    """The next wake-up, chosen ahead (``choose``): its steps,
    the next instant due after them (``None``: none), and the wake-ups that
    follow it each within ``NEAR_NS`` of the one before, to be waited for
    (each written as it comes due, or at once if it is already). A poll at or past ``after``
    with none to wait for takes them all at once, on the usual path."""

    first: Wake
    after: int | None
    near: tuple[Wake, ...]


def choose(
    scheduled: Sequence[int | None],
    pending: Sequence[deque[PendingRun]],
    due_ns: int | None,
    *,
    batched: bool,
    waits: bool,
) -> Ready | None:
    """The wake-up at ``due_ns`` (the next one due) and what follows it, from
    each motor's next due step (``scheduled``) and runs (``pending``);
    ``batched``: the driver writes several motors' steps at once; ``waits``:
    the timer can wait on its clock. ``None``: the wake-up is left to the
    usual path."""
    first = _wake_at(scheduled, pending, due_ns, batched)
    if first is None:
        return None
    later = sorted({due for due in scheduled if due is not None and due > first.due_ns})
    near: list[Wake] = []
    if waits:
        # No wake-up goes past the next step of a motor already in one (so
        # each motor is in one of them at most).
        before = _next_step_at(first, pending)
        if batched:
            start = first.due_ns
            while later and later[0] - start <= MERGE_NS and later[0] < before:
                wake = _wake_at(scheduled, pending, later[0], batched)
                if wake is None:
                    break
                del later[0]
                first = Wake(wake.due_ns, first.indices + wake.indices, first.steps + wake.steps)
                before = min(before, _next_step_at(wake, pending))
        # The wake-ups each due within NEAR_NS after the one before.
        last = first.due_ns
        for due in later:
            if due - last > NEAR_NS or due >= before:
                break
            last = due
            wake = _wake_at(scheduled, pending, due, batched)
            if wake is None:
                break
            near.append(wake)
            before = min(before, _next_step_at(wake, pending))
    return Ready(first, later[0] if later else None, tuple(near))


def _next_step_at(wake: Wake, pending: Sequence[deque[PendingRun]]) -> int:
    """The soonest a motor of ``wake`` (steps all due at ``wake.due_ns``) may
    step again."""
    return wake.due_ns + min(_soonest_ns(pending[i]) for i in wake.indices)


def _soonest_ns(runs: deque[PendingRun]) -> int:
    """The least time from a step of a motor to its next: the fastest
    interval of its runs, the queued ones too (a run's first step may follow
    the last of the run before it by its own interval only)."""
    return min(pending.run.interval_ns for pending in runs)


def _wake_at(
    scheduled: Sequence[int | None],
    pending: Sequence[deque[PendingRun]],
    due_ns: int | None,
    batched: bool,
) -> Wake | None:
    """The steps due at ``due_ns``, if a poll may write them as one: one
    motor's, or several in one write (``batched`` only), and no homing run's
    (its switch is read as each step comes due)."""
    if due_ns is None:
        return None
    indices = [index for index, due in enumerate(scheduled) if due == due_ns]
    if len(indices) > 1 and not batched:
        return None
    if any(pending[index][0].to_switch for index in indices):
        return None
    steps = [(MOTORS[index], pending[index][0].run.direction, due_ns) for index in indices]
    return Wake(due_ns, indices, steps)
