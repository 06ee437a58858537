"""Software step timing: a ``Robot`` made of a ``StepDriver`` and a heap.

How this works. ``execute`` queues each started run for its motor and
shortens a queued run when it is cut. A heap holds each busy motor's next due
step. ``poll(now)`` hands the driver every step due by ``now``, in time order,
at most ``STEPS_PER_POLL`` or ``POLL_BUDGET_NS`` of work at a time (the step
process looks at its socket between calls, so even a clock that is behind
keeps listening). A run that has made all its steps ends with a ``RunDone``.

Invariants (time only going forward):
- each motor's steps reach the driver in due order, none before it is due;
- no step due after a cut is handed over once the cut has arrived; a cut that
  arrives late (the driver already made steps past it) ends the run at once
  and its ``RunDone`` says how many steps were really made;
- every run ends with exactly one ``RunDone``, even a run that ended inside
  a call that then raised: the ``halt`` that follows reports it;
- a homing run (``RunStarted.to_switch``) of a driver with switches
  (``SwitchedDriver``) ends at the step after which its switch reads pressed,
  or with none if it reads pressed as the run comes up; its ``RunDone`` says
  ``at_switch``. The switch is read after each step and again before the
  next, so the count is the one at the edge.

Limits. ``max_step_rate`` is what one Python loop delivers with room to
spare on a small machine (docs/server.md, "The step clock's limit"); the
planner refuses a command that would ask for more. If the clock falls further
behind than ``behind_limit_ns`` anyway (a much slower machine, a long stall),
``poll`` raises ``RobotError`` naming the cause: every motor stops and the
robot is in fault until ``R!!``.
"""

from __future__ import annotations

import heapq
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from halfstep.engine.plan import Halt, PlanChange, Run, RunCut, RunDone, RunStarted
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots.base import RobotError, StepDriver, SwitchedDriver

MS = 1_000_000

# Steps handed over in one poll at most, and the time one poll may take: the
# step process reads its socket (and says it is alive) between polls, so a
# driver that is slow or behind never makes it deaf.
STEPS_PER_POLL = 256
POLL_BUDGET_NS = 2 * MS
# Lead a software step clock needs: a plan change took p50 0.8 ms, p99 5 ms
# (max 8) from the server to the step process on a 2-CPU machine at load 8,
# mostly the server waiting for a CPU (docs/server.md, section 3.1).
DEFAULT_LEAD_NS = 5 * MS
# Half-steps a second, all motors together: the step loop was measured to
# deliver 300,000 a second here before it fell behind; a third of that leaves
# room for a slower machine (a Raspberry Pi) and for the GPIO writes.
DEFAULT_MAX_STEP_RATE = 100_000
# Behind by more than this and the clock is not keeping up: a stall that
# long already makes the motors stutter; past it the robot faults.
DEFAULT_BEHIND_LIMIT_NS = 500 * MS


@dataclass(slots=True)
class _Pending:
    run: Run
    count: int | None  # as last told: a cut lowers it
    delivered: int = 0
    to_switch: bool = False  # a homing run: it ends at the motor's switch
    at_switch: bool = False  # it did
    checked: bool = False  # its switch read as it came up (pressed already: no step)

    def hit(self) -> None:
        """The switch is pressed: no step after the ones made."""
        self.count = self.delivered
        self.at_switch = True

    def next_due(self) -> int | None:
        count = self.count
        if count is not None and self.delivered >= count:
            return None
        return self.run.step_ns(self.delivered + 1)

    def done(self) -> RunDone:
        run = self.run
        return RunDone(
            run.run_id, run.motor, run.direction, self.delivered, at_switch=self.at_switch
        )


class StepTimer:
    """A ``Robot`` that times every half-step itself and tells ``driver``."""

    def __init__(
        self,
        driver: StepDriver,
        *,
        lead_ns: int = DEFAULT_LEAD_NS,
        max_step_rate: int = DEFAULT_MAX_STEP_RATE,
        behind_limit_ns: int = DEFAULT_BEHIND_LIMIT_NS,
        reinit_timeout_ns: int = 0,
        work_clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.driver = driver
        self._reinit_timeout_ns = reinit_timeout_ns
        self._work_clock_ns = work_clock_ns  # bounds the time one poll takes
        self._lead_ns = lead_ns
        self._max_rate = max_step_rate
        self._behind_ns = behind_limit_ns
        self._pending: list[deque[_Pending]] = [deque() for _ in MOTORS]
        self._heap: list[tuple[int, int]] = []  # (due_ns, motor); stale entries skipped
        self._scheduled: list[int | None] = [None] * len(MOTORS)  # the live entry per motor
        self._maybe_idle: set[Motor] = set()
        # Runs over but not yet returned: a call that raises (a failed step, the
        # clock behind) leaves them here, and the ``halt`` that follows reports them.
        self._ended: list[RunDone] = []
        self.steps_made = 0
        # A driver with switches (SwitchedDriver) is asked after each step of a homing run.
        self._switches = driver if isinstance(driver, SwitchedDriver) else None

    # -- Robot ------------------------------------------------------------------

    @property
    def name(self) -> str:
        return self.driver.name

    @property
    def lead_ns(self) -> int:
        return self._lead_ns

    @property
    def max_step_rate(self) -> int:
        return self._max_rate

    @property
    def reinit_timeout_ns(self) -> int:
        return self._reinit_timeout_ns

    def fds(self) -> Sequence[int]:
        return ()

    def open(self) -> None:
        self.driver.open()

    def execute(self, changes: Sequence[PlanChange], now_ns: int) -> list[RunDone]:
        for change in changes:
            if isinstance(change, RunStarted):
                self._start(change.run, change.to_switch)
            elif isinstance(change, RunCut):
                self._cut(change)
            elif isinstance(change, Halt):
                self._halt_all()
        self._release_idle()
        return self._take_ended()

    def poll(self, now_ns: int) -> list[RunDone]:
        heap = self._heap
        scheduled = self._scheduled
        budget = STEPS_PER_POLL
        work_clock = self._work_clock_ns
        give_up = work_clock() + POLL_BUDGET_NS
        while heap and heap[0][0] <= now_ns and budget:
            due_ns, index = heapq.heappop(heap)
            if scheduled[index] != due_ns:
                continue  # stale: the motor was rescheduled since
            scheduled[index] = None
            motor = MOTORS[index]
            pending = self._pending[motor][0]
            if pending.to_switch and self._pressed(motor):
                pending.hit()  # pressed since the last step: not one more
                self._schedule(motor)
                continue
            self.driver.step(motor, pending.run.direction, due_ns)
            pending.delivered += 1
            self.steps_made += 1
            budget -= 1
            if pending.to_switch and self._pressed(motor):
                pending.hit()  # the edge: the run ends at this step, as counted
            self._schedule(motor)
            if not budget & 15 and work_clock() > give_up:
                budget = 0
        if not budget and heap:
            late = now_ns - heap[0][0]
            if late > self._behind_ns:
                raise RobotError(
                    f"the step clock fell {late // MS} ms behind: this machine does not "
                    f"keep up with the steps asked for (the limit is {self._max_rate:,} "
                    "half-steps a second in all)"
                )
        self._release_idle()
        return self._take_ended()

    def next_wake_ns(self) -> int | None:
        heap = self._heap
        while heap and self._scheduled[heap[0][1]] != heap[0][0]:
            heapq.heappop(heap)  # stale (a cut run's next step): no reason to wake
        return heap[0][0] if heap else None

    def halt(self) -> list[RunDone]:
        self._halt_all()
        self._maybe_idle.clear()
        return self._take_ended()

    def reinit(self) -> None:
        self.driver.reinit()

    def close(self) -> None:
        self.driver.close()

    # -- internals ----------------------------------------------------------------

    def _start(self, run: Run, to_switch: bool = False) -> None:
        queue = self._pending[run.motor]
        pending = _Pending(run, run.count, to_switch=to_switch)
        queue.append(pending)
        if len(queue) == 1:
            self._schedule(run.motor)

    def _pressed(self, motor: Motor) -> bool:
        switches = self._switches
        return switches is not None and switches.switch_pressed(motor)

    def _cut(self, cut: RunCut) -> None:
        queue = self._pending[cut.motor]
        for pending in queue:
            if pending.run.run_id == cut.run_id:
                # A late cut (steps already made past it) ends the run now,
                # with the steps really made: the planner corrects the counter.
                pending.count = max(cut.count, pending.delivered)
                self._schedule(cut.motor)
                return

    def _halt_all(self) -> None:
        try:
            self.driver.idle_all()
        finally:
            self._ended.extend(p.done() for queue in self._pending for p in queue)
            for queue in self._pending:
                queue.clear()
            self._heap.clear()
            self._scheduled = [None] * len(MOTORS)

    def _take_ended(self) -> list[RunDone]:
        done, self._ended = self._ended, []
        return done

    def _schedule(self, motor: Motor) -> None:
        """Make the heap hold exactly ``motor``'s next due step, if any.

        Runs at the head of the motor's queue with nothing left to make end
        here (a run with no steps, a cut, the last step made).
        """
        queue = self._pending[motor]
        while queue:
            head = queue[0]
            if head.to_switch and not head.checked:
                head.checked = True
                if self._pressed(motor):
                    head.hit()  # pressed as it comes up: not one step
            if head.next_due() is not None:
                break
            self._ended.append(queue.popleft().done())
        due = queue[0].next_due() if queue else None
        if due != self._scheduled[motor]:
            self._scheduled[motor] = due
            if due is not None:
                heapq.heappush(self._heap, (due, motor.value))
                if len(self._heap) > 64:
                    # Stale entries below a live top are never popped until
                    # due: rebuild from the live ones.
                    self._heap[:] = [(d, m) for m, d in enumerate(self._scheduled) if d is not None]
                    heapq.heapify(self._heap)
        if due is None:
            self._maybe_idle.add(motor)

    def _release_idle(self) -> None:
        """Tell the driver which motors have nothing left to do.

        Done once a whole call is through, so a motor whose run is replaced at
        once by another is not released in between.
        """
        while self._maybe_idle:
            motor = self._maybe_idle.pop()
            if not self._pending[motor]:
                self.driver.idle(motor)
