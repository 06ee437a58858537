"""The chain as data: the current set with its instructions, and the queue.

Apart from ``engine/engine.py`` because it is what the chain holds, not
what happens to it: the engine starts and stops instructions and moves sets
along in time; this module keeps them and answers from them alone when a
set is over and when its first instruction ends (what the engine's deadline
cache remembers), what the shell sees of the set, and how a dropped queue
is freed a slice at a time. No time passes here.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass
from fractions import Fraction

from halfstep.engine.plan import Run
from halfstep.engine.views import InstructionView, QueuedView, SetView
from halfstep.protocol.model import Instruction, InstructionSet, Motor, WaitMode

# Dropped queues are freed a slice at a time, so a cancel costs the same with
# 100,000 sets queued as with one.
_RELEASE_PER_CALL = 512


@dataclass(slots=True)
class Active:
    """One motor's instruction in the current set."""

    instruction: Instruction
    motor: Motor
    t0_ns: int
    end_ns: int | None  # when it ends by itself; None: never
    run: Run | None
    carry_after: Fraction | None  # the motor's carry once it completes (H, D moves)
    ended: bool = False
    ramp_runs: tuple[Run, ...] = ()  # a ramped motor's: the runs this instruction planned


@dataclass(slots=True)
class CurrentSet:
    """The set under way: at most one instruction a motor, ended or not."""

    index: int
    wait_mode: WaitMode  # W or N only
    source: InstructionSet
    actives: dict[Motor, Active]

    def over_raw(self) -> int | None:
        """When the set is over, judged on its instructions as they stand: the
        latest end (``W``, if every one has an end), else the earliest. It may
        lie before now (a merge can make a set over "at once")."""
        over: int | None = None
        if self.wait_mode is WaitMode.WAIT:
            for active in self.actives.values():
                end = active.end_ns
                if end is None:
                    return None
                if over is None or end > over:
                    over = end
            assert over is not None, "a set has at least one instruction"
        else:
            for active in self.actives.values():
                end = active.end_ns
                if end is not None and (over is None or end < over):
                    over = end
        return over

    def over_ns(self, now_ns: int) -> int | None:
        """When the set is over (``None``: not by itself), not earlier than now."""
        over = self.over_raw()
        if over is None:
            return None
        return over if over > now_ns else now_ns

    def first_end(self) -> int | None:
        """The earliest end of an instruction not ended yet, if any has one."""
        first_end: int | None = None
        for active in self.actives.values():
            end_ns = active.end_ns
            if (
                not active.ended
                and end_ns is not None
                and (first_end is None or end_ns < first_end)
            ):
                first_end = end_ns
        return first_end

    def view(self) -> SetView:
        """What the shell may see of the set (engine/views.py)."""
        views = tuple(
            InstructionView(
                a.motor, a.instruction, a.t0_ns, a.end_ns, a.ended, a.run, a.carry_after
            )
            for a in self.actives.values()
        )
        return SetView(self.index, self.wait_mode, views)


class Queue:
    """The sets waiting behind the current one, in order, and the queues a
    cancel dropped, moved aside in O(1) and freed on later calls."""

    __slots__ = ("_dropped", "_sets")

    def __init__(self) -> None:
        self._sets: deque[QueuedView] = deque()
        self._dropped: list[deque[QueuedView]] = []

    def __len__(self) -> int:
        return len(self._sets)

    def append(self, queued: QueuedView) -> None:
        self._sets.append(queued)

    def popleft(self) -> QueuedView:
        return self._sets.popleft()

    def first(self, limit: int | None) -> tuple[QueuedView, ...]:
        """The queued sets in order (the first ``limit`` of them)."""
        count = len(self._sets) if limit is None else min(limit, len(self._sets))
        return tuple(itertools.islice(self._sets, count))

    def drop(self) -> None:
        """Empty the queue at once; its sets are freed by ``release``."""
        self._dropped.append(self._sets)
        self._sets = deque()

    def release(self) -> None:
        """Free a slice of the dropped sets."""
        budget = _RELEASE_PER_CALL
        while self._dropped and budget:
            dropped = self._dropped[-1]
            while dropped and budget:
                dropped.pop()
                budget -= 1
            if not dropped:
                self._dropped.pop()
