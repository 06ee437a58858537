"""Software step timing: a ``Robot`` made of a ``StepDriver`` and a heap.

How this works. ``execute`` queues each started run for its motor and
shortens a queued run when it is cut. A heap holds each busy motor's next due
step. ``poll(now)`` hands the driver the steps due by ``now``, in time order,
at most ``STEPS_PER_POLL`` or ``POLL_BUDGET_NS`` of work at a time (the step
process looks at its socket between calls). A timer told the clock its
polls' times come from (``clock_ns``: the registry passes the step
process's) reads it again after each write and makes the steps that came
due meanwhile in the same call, so a step due a few microseconds after
another motor's does not wait for that one's bookkeeping and another
wake-up (ramps leaving their common speed-up make many such steps). A run
that has made all its steps ends with a ``RunDone``. Step times come from the run (``step_ns``),
ramped or not: this module never computes one.

Steps due together. A driver that can make several motors' steps in one
write (``BatchDriver``: GPIO lines) gets every step due at a wake-up in one
``step_batch``, so the last is not later than the first by the other writes.
At the end of each call the timer chooses the next wake-up's steps (``Ready``:
one motor's, or several for a batcher, told to it then with
``prepare_batch`` so that it chooses their lines ahead), and at that
wake-up it writes them before any bookkeeping; any plan change or step in
between forgets them. Steps due within ``NEAR_NS`` after them (other
motors', each wake-up within ``NEAR_NS`` of the one before) are waited for
on the clock (``spin_until``: the registry gives the step process's real
clock one) and written as each comes due, and only then does the
bookkeeping of them all follow: otherwise a step due 5 us after another
would wait 10 to 40 us for that one's bookkeeping. None is waited for past
the next step of a motor already written. For a batcher, steps due within
``MERGE_NS`` (3 us) of the wake-up's first go in its one write, at the last
one's instant: the first are up to 3 us late where the write before them
would make the later ones 5 to 6 us late; never early.

A ramped run's step instants cost a square root each, so the next
``AHEAD_STEPS`` of them are computed ahead, at the end of a call, one at a
time and only while the next step due is more than ``AHEAD_SLACK_NS`` away:
no step waits for another motor's square root. After a sleep the step
process calls ``warm`` as its spin begins: a poll with nothing due yet,
and a batcher's ``refresh`` of the next wake-up's motors (their lines
written again as they are), so the calls of that wake-up's write are warm.

No burst, ever (decisions.md 3). A step made later than half the plan's
spacing to the run's next step (a stall, a slow poll) shifts the rest of that
run by its lateness: each later step keeps its planned spacing from the one
actually made, so the driver never makes two steps of a run closer than half
their planned spacing to catch up. A run queued behind a shifted one on the
same motor starts no earlier than the shifted run really ended, and so does
a run queued behind one whose cut came late (its steps went on past the
next run's start until the cut arrived); its first step then follows the
last one made at the plan's spacing (a ramped run that goes on moving: the
motion's, from the plan's last step before the cut; any other: at most its
own first), as a step of the same run would (``PendingRun.follow``). A shifted run
whose cut arrives ends at the cut's instant: the steps it could not make by
then are not made, and its ``RunDone`` says what was (the session's ledger
corrects the counter); a cut ``by_count`` (to stop on a soft limit) keeps its
count, later. Lateness within half the spacing shifts nothing.

Invariants (time only going forward):
- each motor's steps reach the driver in order, none before it is due
  (``due_ns``, the planned instant plus the run's shift so far);
- two steps k, k+1 of one run are made at least ``(step_ns(k+1) -
  step_ns(k)) / 2`` apart, and at least that spacing once shifted;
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
planner refuses a command that would ask for more. A stall longer than
``behind_limit_ns`` (a step due that long ago, on its run's shifted time
line: a backlog of steps is never made, so it is never the measure) makes
``poll`` raise ``RobotError`` naming the cause: every motor stops and the
robot is in fault until ``R!!``. A machine merely too slow for the steps asked
shifts its runs again and again: they run slower than planned, and their cuts
end them with the steps really made.
"""

from __future__ import annotations

import heapq
import logging
import time
from collections import deque
from collections.abc import Callable, Sequence

from halfstep.engine.plan import Halt, PlanChange, Run, RunCut, RunDone, RunStarted
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots.base import BatchDriver, RobotError, StepDriver, SwitchedDriver
from halfstep.robots.step_runs import After, PendingRun, after
from halfstep.robots.wakeups import Ready, Wake, choose

log = logging.getLogger(__name__)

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
# A stall longer than this (a step due that long ago) already makes the
# motors stutter: past it the robot faults.
DEFAULT_BEHIND_LIMIT_NS = 500 * MS
# A ramped step's instant costs 1 to 2 us (a square root of big integers,
# docs/performance.md 4.1), a constant-rate one a multiplication: the instants
# of a ramped run's next AHEAD_STEPS steps are computed at the end of a call,
# one at a time and only while the next step due is more than AHEAD_SLACK_NS
# away, so a step is never later for another motor's square root.
AHEAD_STEPS = 8
AHEAD_SLACK_NS = 50_000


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
        clock_ns: Callable[[], int] | None = None,
        spin_until: Callable[[int], None] | None = None,
    ) -> None:
        self.driver = driver
        # The Robot's facts, fixed for the timer's life.
        self.name = driver.name
        self.lead_ns = lead_ns
        self.max_step_rate = max_step_rate
        self.reinit_timeout_ns = reinit_timeout_ns
        self._work_clock_ns = work_clock_ns  # bounds the time one poll takes
        # The clock the polls' times are read on, if known: a poll reads it
        # again after each write, and makes the steps due by then too.
        self._clock_ns = clock_ns
        # How to wait on that clock until an instant (``spin_on``): a step due
        # within NEAR_NS after a wake-up's is waited for and written before the
        # wake-up's bookkeeping. Without it, it waits for that bookkeeping.
        self._spin_until = spin_until if clock_ns is not None else None
        self._behind_ns = behind_limit_ns
        self._pending: list[deque[PendingRun]] = [deque() for _ in MOTORS]
        self._heap: list[tuple[int, int]] = []  # (due_ns, motor); stale entries skipped
        self._scheduled: list[int | None] = [None] * len(MOTORS)  # the live entry per motor
        self._maybe_idle: set[Motor] = set()
        # Per motor, after a shifted run or one cut late: its last step's
        # instant as made (else ``None``), and the plan's last step's (made or
        # not); the next run follows it (``step_runs.after``, ``follow``).
        self._after: list[After] = [(None, None)] * len(MOTORS)
        # Runs over but not yet returned: a call that raises (a failed step, the
        # clock behind) leaves them here, and the ``halt`` that follows reports them.
        self._ended: list[RunDone] = []
        # Ramped runs whose next steps' instants are to compute ahead (_fill_ahead).
        self._to_fill: deque[PendingRun] = deque()
        self.steps_made = 0
        # A driver with switches (SwitchedDriver) is asked after each step of a homing run.
        self._switches = driver if isinstance(driver, SwitchedDriver) else None
        # A driver that writes several motors' steps at once (BatchDriver) is
        # given every step due at a wake-up in one call.
        self._batcher = driver if isinstance(driver, BatchDriver) else None
        # The next wake-up's steps, chosen ahead (_prepare) and written first
        # thing at it. Anything that changes the plan or makes a step forgets them.
        self._ready: Ready | None = None

    # -- Robot ------------------------------------------------------------------

    def fds(self) -> Sequence[int]:
        return ()

    def open(self) -> None:
        self.driver.open()

    def execute(self, changes: Sequence[PlanChange], now_ns: int) -> list[RunDone]:
        started = self._work_clock_ns()
        self._ready = None
        for change in changes:
            if isinstance(change, RunStarted):
                self._start(change.run, change.to_switch)
            elif isinstance(change, RunCut):
                self._cut(change)
            elif isinstance(change, Halt):
                self._halt_all()
        self._release_idle()
        self._prepare()
        self._fill_ahead(now_ns, started)
        return self._take_ended()

    def poll(self, now_ns: int) -> list[RunDone]:
        ready = self._ready
        work_clock = self._work_clock_ns
        started = work_clock()
        budget = STEPS_PER_POLL
        clock = self._clock_ns
        # The present: the poll's time, read again on ``clock`` (if known)
        # after each write, so the steps that came due while the ones before
        # were written and counted are made in this call, not at the next.
        present = now_ns
        if (
            ready is not None
            and ready.first.due_ns <= now_ns
            and (ready.near or ready.after is None or now_ns < ready.after)
        ):
            # The wake-up chosen ahead (``_prepare``): written first thing.
            self._ready = None
            budget -= self._step_ready(ready, now_ns)
            if clock is not None:
                present = max(present, clock())
        heap = self._heap
        scheduled = self._scheduled
        give_up = started + POLL_BUDGET_NS
        batcher = self._batcher
        # The step process's clock is the work clock (time.monotonic_ns): one
        # read after each batch then serves both.
        shared = clock is work_clock
        while heap and heap[0][0] <= present and budget > 0:
            # Every motor's step due now is written first, in one write if the
            # driver can (BatchDriver: steps due at one instant, as a ramp's
            # speed-up makes them, are then made together), else back to
            # back; the bookkeeping follows.
            batch: list[tuple[int, int]] = []
            while heap and heap[0][0] <= present and len(batch) < budget:
                due_ns, index = heapq.heappop(heap)
                if scheduled[index] != due_ns:
                    continue  # stale: the motor was rescheduled since
                scheduled[index] = None
                if self._pending[index][0].to_switch and self._pressed(MOTORS[index]):
                    self._pending[index][0].hit()  # pressed since the last step: not one more
                    self._schedule(MOTORS[index])
                    continue
                batch.append((due_ns, index))
            self._ready = None
            # Checked once for the batch, on its earliest step, before any write.
            if batch:
                late = present - min(batch)[0]
                if late > self._behind_ns:
                    self._fall_behind(late)
            written = 0
            # When each step was made: the batch's one write at ``present``,
            # or each of the writes back to back on the clock (if known).
            made_at: list[int] = []
            stepping: PendingRun | None = None
            together = False  # the batch's one write is under way
            try:
                if batcher is not None and len(batch) > 1:
                    # Several motors due: one write for all (BatchDriver).
                    steps = [
                        (MOTORS[index], self._pending[index][0].run.direction, due_ns)
                        for due_ns, index in batch
                    ]
                    together = True
                    batcher.step_batch(steps)
                    together = False
                    written = len(batch)
                    made_at = [present] * written
                else:
                    at = present
                    for due_ns, index in batch:
                        pending = self._pending[index][0]
                        stepping = pending
                        self.driver.step(MOTORS[index], pending.run.direction, due_ns)
                        stepping = None
                        made_at.append(at)
                        written += 1
                        if clock is not None:
                            at = max(at, clock())
            finally:
                # A step that raised is not counted, but its lines may have
                # changed: its run's count is then at most one off (each run
                # of a batch whose write raised). Those written before it
                # are counted.
                if stepping is not None:
                    stepping.unsure = 1
                if together:
                    for _, index in batch:
                        self._pending[index][0].unsure = 1
                self._account(batch[:written], made_at)
            budget -= written
            worked = work_clock()
            if worked > give_up:
                break
            if clock is not None:
                present = max(present, worked if shared else clock())
        self._release_idle()
        if self._ready is None:
            self._prepare()
        self._fill_ahead(now_ns, started)
        return self._take_ended()

    def warm(self, now_ns: int) -> list[RunDone]:
        """``poll``; then, if the next wake-up is chosen and the driver writes
        batches, its motors' lines written again as they are
        (``BatchDriver.refresh``: no line changes). The step process calls
        this after a sleep, as its spin begins, so that the wake-up's write
        finds the calls it makes warm (docs/performance.md 4.1)."""
        done = self.poll(now_ns)
        ready = self._ready
        if ready is not None and self._batcher is not None:
            try:
                self._batcher.refresh([motor for motor, _, _ in ready.first.steps])
            except BaseException:
                # The runs the poll ended are reported by the halt that follows.
                self._ended[:0] = done
                raise
        return done

    def _step_ready(self, ready: Ready, now_ns: int) -> int:
        """Make the steps ``_prepare`` chose; how many."""
        first = ready.first
        late = now_ns - first.steps[0][2]  # the earliest (a merged wake-up's)
        if late > self._behind_ns:
            self._fall_behind(late)
        self._write_wake(first)
        made = first.made()
        made_at = [now_ns] * len(made)
        try:
            for near in ready.near:
                # Due a few microseconds later: waited for, and written before
                # the bookkeeping of the first (which would make them late).
                assert self._spin_until is not None and self._clock_ns is not None
                self._spin_until(near.due_ns)
                at = self._clock_ns()
                if at < near.due_ns:
                    break  # the wait came back early: never early, the usual path makes them
                self._write_wake(near)
                made += near.made()
                made_at += [at] * len(near.indices)
        finally:
            self._account(made, made_at)
        return len(made)

    def _write_wake(self, wake: Wake) -> None:
        """Write the steps of ``wake`` (one motor's, or a batch) and take them
        off the heap; if the write raises, each of their runs is one step unsure."""
        written = False
        try:
            steps = wake.steps
            if len(steps) == 1:
                motor, direction, due_ns = steps[0]
                self.driver.step(motor, direction, due_ns)
            else:
                assert self._batcher is not None
                self._batcher.step_batch(steps)
            written = True
        finally:
            # Their heap entries are the live ones up to ``due_ns`` (stale
            # entries may lie among them: popped too). Nothing changed since
            # they were chosen (any change forgets ``_ready``), so no live
            # entry of another motor is popped.
            heap = self._heap
            while heap and heap[0][0] <= wake.due_ns:
                heapq.heappop(heap)
            for index in wake.indices:
                self._scheduled[index] = None
                if not written:
                    self._pending[index][0].unsure = 1  # made or not, nobody knows

    def _prepare(self) -> None:
        """Choose the steps of the next wake-up now, so that ``poll`` writes
        them first thing (``Ready``), and tell a batcher its lines."""
        ready = choose(
            self._scheduled,
            self._pending,
            self.next_wake_ns(),
            batched=self._batcher is not None,
            waits=self._spin_until is not None,
        )
        if ready is None:
            return
        steps = ready.first.steps
        if self._batcher is not None and len(steps) > 1:
            self._batcher.prepare_batch(steps)
        self._ready = ready

    def _fill_ahead(self, now_ns: int, started: int) -> None:
        """Compute ramped runs' next instants ahead while no step is due soon
        (``AHEAD_SLACK_NS`` from the present: ``now_ns`` plus the work done
        since ``started`` on the work clock)."""
        to_fill = self._to_fill
        work_clock = self._work_clock_ns
        while to_fill:
            wake = self.next_wake_ns()
            if wake is not None and wake - now_ns - (work_clock() - started) < AHEAD_SLACK_NS:
                return  # a step is due soon: the rest waits for the next call
            pending = to_fill[0]
            if not pending.fill(AHEAD_STEPS):
                to_fill.popleft()
                pending.filling = False

    def _to_compute_ahead(self, pending: PendingRun) -> None:
        if pending.run.motion is not None and not pending.filling:
            pending.filling = True
            self._to_fill.append(pending)

    def _account(self, written: list[tuple[int, int]], made_at: list[int]) -> None:
        """The steps ``written`` (due instant, motor) were made at ``made_at``
        (one time each): a step later than half its spacing shifts the rest
        of its run. Each is counted before any switch is read (a read may
        raise: the steps written are counted all the same), and a read that
        raises leaves the other motors scheduled; the first such error is
        raised once all are."""
        for (due_ns, index), at_ns in zip(written, made_at, strict=True):
            pending = self._pending[index][0]
            late = at_ns - due_ns
            if late and 2 * late > pending.spacing():
                self._shift(pending, pending.delivered + 1, late)
            pending.made()
            self._to_compute_ahead(pending)
            self.steps_made += 1
        error: Exception | None = None
        for _, index in written:  # each motor once: the steps of one wake-up or batch
            try:
                pending = self._pending[index][0]
                if pending.to_switch and self._pressed(MOTORS[index]):
                    pending.hit()  # the edge: the run ends at this step, as counted
                self._schedule(MOTORS[index])
            except Exception as failed:
                error = error or failed
        if error is not None:
            raise error

    def progress(self) -> dict[int, int]:
        """The steps made so far of each run not over yet, by run id (the step
        process sends it with its heartbeat: a server that loses the process
        counts no further than this)."""
        return {p.run.run_id: p.delivered for queue in self._pending for p in queue}

    def next_wake_ns(self) -> int | None:
        if self._ready is not None:
            return self._ready.first.due_ns  # a merged wake-up's: its last step's
        heap = self._heap
        while heap and self._scheduled[heap[0][1]] != heap[0][0]:
            heapq.heappop(heap)  # stale (a cut run's next step): no reason to wake
        return heap[0][0] if heap else None

    def halt(self) -> list[RunDone]:
        self._ready = None
        self._halt_all()
        self._maybe_idle.clear()
        return self._take_ended()

    def reinit(self) -> None:
        self._ready = None
        self.driver.reinit()

    def close(self) -> None:
        self.driver.close()

    # -- internals ----------------------------------------------------------------

    def _fall_behind(self, behind_ns: int) -> None:
        raise RobotError(
            f"the step clock fell {behind_ns // MS} ms behind: this machine does not "
            f"keep up with the steps asked for (the limit is {self.max_step_rate:,} "
            "half-steps a second in all)"
        )

    def _shift(self, pending: PendingRun, k: int, late: int) -> None:
        """Step ``k`` of ``pending`` was made ``late``: the rest of its run
        follows it at the plan's spacing (no burst)."""
        run = pending.run
        behind = pending.shift_ns + late
        level = logging.WARNING if not pending.shift_ns else logging.DEBUG
        pending.shift_ns = behind
        log.log(
            level,
            "motor %d's half-step %d of run %d came %.3f ms late: the rest of the run "
            "follows %.3f ms behind its plan (no burst of steps to catch up)",
            run.motor.value,
            k,
            run.run_id,
            late / MS,
            behind / MS,
        )

    def _start(self, run: Run, to_switch: bool = False) -> None:
        queue = self._pending[run.motor]
        pending = PendingRun(run, run.count, to_switch=to_switch)
        queue.append(pending)
        self._to_compute_ahead(pending)
        if len(queue) == 1:
            self._begin(queue[0])
            self._schedule(run.motor)

    def _pressed(self, motor: Motor) -> bool:
        switches = self._switches
        return switches is not None and switches.switch_pressed(motor)

    def _begin(self, pending: PendingRun) -> None:
        """``pending`` is now its motor's first run: after a shifted run or
        one cut late, it follows that one's last step (``PendingRun.follow``)."""
        made, planned = self._after[pending.run.motor]
        if made is not None:
            assert planned is not None  # a run made a step: ``after`` knows its plan's
            pending.follow(made, planned)

    def _cut(self, cut: RunCut) -> None:
        queue = self._pending[cut.motor]
        for pending in queue:
            if pending.run.run_id == cut.run_id:
                # A late cut (steps already made past it) ends the run now,
                # with the steps really made: the planner corrects the counter.
                # A shifted run also ends at the cut's instant (``next_due``),
                # unless the cut is by count (to stop on a limit).
                count = cut.count if pending.count is None else min(cut.count, pending.count)
                pending.overran = pending.delivered > count
                pending.kept = count
                pending.count = max(count, pending.delivered)
                if not cut.by_count:
                    pending.cut_ns = cut.at_ns
                self._schedule(cut.motor)
                return

    def _halt_all(self) -> None:
        try:
            self.driver.idle_all()
        finally:
            self._ended.extend(p.done() for queue in self._pending for p in queue)
            for queue in self._pending:
                queue.clear()
            self._to_fill.clear()
            self._heap.clear()
            self._scheduled = [None] * len(MOTORS)
            self._after = [(None, None)] * len(MOTORS)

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
            over = queue.popleft()
            # Where its last step really was (a shifted run ends late, and a
            # run cut late made steps past the start of the next one), and
            # the plan's: a run with no step leaves the one before it's made.
            self._after[motor] = after(over, self._after[motor])
            self._ended.append(over.done())
            if queue:
                self._begin(queue[0])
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
