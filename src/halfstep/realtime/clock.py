"""The step clock: the one engine, where the lines arrive (docs/server.md, "Timing").

How this works. ``StepClock`` lives in the server's event loop. It owns the
``Planner`` (the engine) and an executor that runs the robot driver: the step
process, or ``LocalExecutor`` in the same process. Its time line is the OS
clock plus the lead: a line that arrives at ``t`` takes effect at ``t + lead``,
so the plan changes it makes reach the driver before any step they describe
is due.

- ``submit(line)`` parses and applies the line at once and returns its reply:
  no inter-process round trip for any line but ``R!!``, whose reply (a
  future) waits for the robot's re-init. While the engine catches up with a
  chain of sets that take no time (``SETS_PER_TURN`` a turn), lines are held
  in arrival order and answered (futures) once it has: applying one would
  mean the whole catch-up at once, with every client frozen meanwhile. A
  cancel or ``R!!`` does not wait: it drops the sets still due where the
  engine stands (``Planner.drop_behind``), then the held lines and it are
  applied.
- ``flush()`` sends the plan changes made since the last flush as one
  message; the servers call it after each turn of lines (and a ``call_soon``
  makes sure it happens anyway).
- A timer wakes the engine one lead before each instant at which it decides
  something by itself (a set that ends, the next one that starts), so those
  changes too leave one lead ahead.
- Reports from the driver come back through ``on_reports``: runs over with the
  steps really made (the planner corrects a counter that differs, logged at
  WARNING), and faults.

All of it runs in the event loop's thread: nothing here blocks, and nothing
needs a lock.
"""

from __future__ import annotations

import asyncio
import collections
import functools
import logging
import time
from collections.abc import Callable, Sequence
from typing import Protocol, TypeVar

from halfstep.engine.plan import Correction, Halt, Outcome, PlanChange, Planner
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.replies import Error, Reply
from halfstep.realtime.host import Done, Fault, Report
from halfstep.realtime.process import Hello, Listener, StepClockStopped

log = logging.getLogger(__name__)

T = TypeVar("T")

SHUTTING_DOWN = Error("the backend is shutting down; nothing was done")
CLOCK_STOPPED = Error("the step clock stopped; every motor is stopped; restart the server")

# Sets the engine ends in one go when it lets time pass by itself: a chain
# of sets that take no time could otherwise hold the event loop for seconds
# (about 0.1 ms a set); the rest follow at the loop's next turn.
SETS_PER_TURN = 64
# Held lines answered in one go once the engine has caught up; the rest follow.
HELD_PER_TURN = 64


class Executor(Protocol):
    """What runs the robot: the step process, or ``LocalExecutor``."""

    @property
    def hello(self) -> Hello: ...

    @property
    def dead(self) -> str | None: ...

    def describe(self) -> str: ...

    def attach(self, listener: Listener) -> None: ...

    def send(self, changes: Sequence[PlanChange]) -> None: ...

    def reinit(self) -> asyncio.Future[str | None]: ...

    def halt(self, why: str) -> None: ...

    async def close(self, why: str = ...) -> None: ...


class StepClock:
    """The engine in real time, one lead ahead of the motors."""

    def __init__(
        self,
        arm: ArmSpec,
        executor: Executor,
        *,
        lead_ns: int = 0,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        hello = executor.hello
        self._executor = executor
        self._clock_ns = clock_ns
        self.lead_ns = max(hello.lead_ns, lead_ns)
        self.planner = Planner(arm, clock_ns() + self.lead_ns, max_step_rate=hello.max_step_rate)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at: int | None = None
        self._flush_soon = False
        self._catching_up = False
        # Lines that came while the engine was catching up, in arrival order.
        self._held: collections.deque[tuple[bytes | str | Overlong, asyncio.Future[Reply]]] = (
            collections.deque()
        )
        self._stopping = False
        self._dead: str | None = None
        self.corrections = 0  # counter corrections made, for tests and the log

    # -- facts --------------------------------------------------------------------

    @property
    def robot_name(self) -> str:
        return self._executor.hello.robot

    @property
    def dead(self) -> str | None:
        """Why the step clock stopped for good, or ``None`` while it runs."""
        return self._dead

    @property
    def fault(self) -> str | None:
        return self.planner.fault

    def describe(self) -> str:
        return f"{self._executor.describe()}, lead {self.lead_ns / 1e6:g} ms"

    def now_ns(self) -> int:
        """The engine's time line now: the OS clock plus the lead."""
        return self._clock_ns() + self.lead_ns

    # -- life ---------------------------------------------------------------------

    @property
    def started(self) -> bool:
        return self._loop is not None

    def start(self) -> None:
        """Begin, from the running event loop."""
        self._loop = asyncio.get_running_loop()
        self._executor.attach(self)

    def halt(self, why: str) -> None:
        """Every motor stops at once (a signal): safe to call twice."""
        if self._stopping:
            return
        self._stopping = True
        self._halt()
        self._executor.halt(why)

    async def close(self, why: str = "shutting down") -> None:
        """Stop every motor, then the driver; safe to call twice."""
        if not self._stopping:
            self._stopping = True
            self._halt()
        self._cancel_timer()
        self._release_held()  # each held line: SHUTTING_DOWN
        await self._executor.close(why)

    # -- lines ----------------------------------------------------------------------

    def submit(self, line: bytes | str | Overlong) -> Reply | asyncio.Future[Reply]:
        """Apply one client line now; its reply, or a future of it (``R!!``, or
        a line that came while the engine catches up)."""
        if self._stopping:
            return SHUTTING_DOWN
        if self._dead is not None:
            return CLOCK_STOPPED
        if self._catching_up or self._held:
            if not self.planner.empties_chain(line):
                return self._hold(line)
            self._cut_catch_up_short()
            if self._catching_up or self._held:
                return self._hold(line)  # a held line queued more instant sets
        reply = self._apply(line)
        return self._hold(line) if reply is None else reply

    def _cut_catch_up_short(self) -> None:
        """A cancel or ``R!!`` during a catch-up: the sets still due are dropped
        where the engine stands (every motor halts), the lines held before it
        are answered, in order, and then it is applied, at once."""
        try:
            self.planner.drop_behind()
        except Exception as error:
            self._internal_error(error)
            return
        self._catching_up = False
        self._release_held(every=True)

    def _apply(self, line: bytes | str | Overlong) -> Reply | asyncio.Future[Reply] | None:
        """The line applied now; ``None`` if the engine must catch up first."""
        now = self.now_ns()
        try:
            reply, outcome = self.planner.line(line, now, max_sets=SETS_PER_TURN)
        except Exception as error:
            self._internal_error(error)
            return Error(f"internal error ({type(error).__name__}); every motor was stopped")
        if outcome is Outcome.BEHIND:
            # A chain of sets that take no time is due: the catch-up works
            # through it a turn at a time, and this line waits for it.
            self._start_catch_up()
            return None
        if outcome is Outcome.REINIT:
            self.flush()  # the chain is empty already: the motors stop first
            return self._reinit()
        self._later()
        return reply

    def call(self, function: Callable[[Planner, int], T]) -> T:
        """``function(planner, now_ns)`` on the engine brought up to now (or
        as near as one turn's work takes it: a status sample must not wait)."""
        if self._dead is not None:
            raise StepClockStopped(self._dead)
        now = self.now_ns()
        self._advance(now)
        self._later()
        return function(self.planner, now)

    def flush(self) -> None:
        """Bring the engine up to now, then send its plan changes as one message.

        Advancing here, at the end of every turn of lines, means what the
        engine decides by itself goes out at the next turn of any client too,
        not only when the timer (which runs after every ready turn) comes.
        """
        self._flush_soon = False
        if self._dead is None and not self._stopping:
            try:
                self._advance(self.now_ns())
            except Exception as error:
                self._internal_error(error)
                return
        self._send_changes()

    def _advance(self, now_ns: int) -> None:
        """Let the engine's time pass, a turn's worth of sets at a time."""
        if not self.planner.advance(now_ns, max_sets=SETS_PER_TURN):
            self._start_catch_up()

    def _start_catch_up(self) -> None:
        if not self._catching_up and self._loop is not None:
            self._catching_up = True  # one chain of catch-up turns, however many ask
            self._loop.call_soon(self._catch_up)

    def _catch_up(self) -> None:
        self._catching_up = False
        if self._dead is None and not self._stopping:
            self.flush()
        if not self._catching_up:
            self._release_held()

    def _hold(self, line: bytes | str | Overlong) -> asyncio.Future[Reply]:
        assert self._loop is not None
        future: asyncio.Future[Reply] = self._loop.create_future()
        self._held.append((line, future))
        return future

    def _release_held(self, *, every: bool = False) -> None:
        """Answer the lines held during a catch-up, in order, a turn's worth
        (``every``: all of them; there is one at most per connection)."""
        held = self._held
        if self._catching_up and self._dead is None and not self._stopping:
            return  # the catch-up calls again once it is over
        # Checked on every pass: applying a line can end in on_dead (the step
        # process found gone as R!! is sent), which answers the rest of them
        # from inside this loop.
        for _ in range(len(held) if every else HELD_PER_TURN):
            if not held:
                break
            line, future = held.popleft()
            if self._stopping:
                reply: Reply | asyncio.Future[Reply] | None = SHUTTING_DOWN
            elif self._dead is not None:
                reply = CLOCK_STOPPED
            else:
                reply = self._apply(line)
            if reply is None:
                held.appendleft((line, future))  # behind again: first in line still
                break
            if isinstance(reply, asyncio.Future):
                reply.add_done_callback(functools.partial(_pass_on, future))
            elif not future.done():
                future.set_result(reply)
            if self._catching_up:
                break  # that line made the engine behind again: wait for it
        self.flush()
        if held and not self._catching_up and self._loop is not None:
            self._loop.call_soon(self._release_held)

    def _send_changes(self) -> None:
        changes = self.planner.take_changes()
        if changes and self._dead is None:
            self._executor.send(changes)
        self._log_corrections(self.planner.take_corrections())
        self._arm_timer()

    # -- the executor's reports ---------------------------------------------------------

    def on_reports(self, reports: Sequence[Report]) -> None:
        for report in reports:
            if isinstance(report, Done):
                self.planner.driver_done(report.runs)
            elif isinstance(report, Fault):
                log.error("robot fault: %s", report.message)
                self.planner.robot_fault(report.message, self.now_ns(), max_sets=SETS_PER_TURN)
        self.flush()

    def on_dead(self, why: str) -> None:
        self._dead = why
        self._cancel_timer()
        try:
            self.planner.halt(self.now_ns(), max_sets=SETS_PER_TURN)
        except Exception:
            log.critical("could not halt the engine cleanly", exc_info=True)
        self.planner.take_changes()
        self._release_held()  # each held line: CLOCK_STOPPED

    # -- internals ------------------------------------------------------------------------

    def _reinit(self) -> asyncio.Future[Reply]:
        assert self._loop is not None, "start() first"
        reply: asyncio.Future[Reply] = self._loop.create_future()

        def done(outcome: asyncio.Future[str | None]) -> None:
            # Always told to the planner, even if nobody waits for the reply
            # any more: motion is refused until every R!! is over.
            why = "cancelled" if outcome.cancelled() else outcome.result()
            result = self.planner.reinit_done(why)
            if not reply.done():
                reply.set_result(result)

        self._executor.reinit().add_done_callback(done)
        return reply

    def _later(self) -> None:
        """Make sure what the last line changed is flushed this turn."""
        if self.planner.pending and not self._flush_soon and self._loop is not None:
            self._flush_soon = True
            self._loop.call_soon(self._flush_if_needed)

    def _flush_if_needed(self) -> None:
        if self._flush_soon:
            self.flush()

    def _arm_timer(self) -> None:
        """Wake one lead before the engine's next deadline."""
        loop = self._loop
        deadline = self.planner.next_deadline()
        if loop is None or deadline is None or self._dead is not None:
            self._cancel_timer()
            return
        if deadline == self._timer_at and self._timer is not None:
            return
        self._cancel_timer()
        self._timer_at = deadline
        wall_ns = deadline - self.lead_ns
        delay_s = (wall_ns - self._clock_ns()) / 1e9
        self._timer = loop.call_later(max(0.0, delay_s), self._tick)

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._timer = None
        self._timer_at = None

    def _tick(self) -> None:
        self._timer = None
        self._timer_at = None
        if self._dead is not None or self._stopping:
            return
        self.flush()

    def _halt(self) -> None:
        try:
            self.planner.halt(self.now_ns(), max_sets=SETS_PER_TURN)
        except Exception:
            log.critical("could not halt the engine cleanly", exc_info=True)
            self._executor.send([Halt()])
        self.flush()

    def _internal_error(self, error: Exception) -> None:
        """A bug: the motors stop before anything else, then it is logged."""
        self._executor.send([Halt()])
        log.critical("internal error; stopping every motor", exc_info=error)
        try:
            self.planner.halt(self.now_ns(), max_sets=SETS_PER_TURN)
        except Exception:
            log.critical("could not halt the engine cleanly", exc_info=True)
        self._send_changes()

    def _log_corrections(self, corrections: list[Correction]) -> None:
        for c in corrections:
            self.corrections += 1
            if c.expected or self._stopping:
                # Told to stop at once (R!!, a fault, a shutdown): the motors
                # stopped before the planned instant; expected, not news.
                log.info(
                    "motor %d stopped at once after %d half-steps of run %d (the plan "
                    "counted %d by its stop): its counter counts the %d made",
                    c.motor.value,
                    c.made,
                    c.run_id,
                    c.planned,
                    c.made,
                )
                continue
            log.warning(
                "motor %d made %d half-steps of run %d where the plan counted %d "
                "(a plan change reached it late): its counter now counts the %d made",
                c.motor.value,
                c.made,
                c.run_id,
                c.planned,
                c.made,
            )


def _pass_on(target: asyncio.Future[Reply], source: asyncio.Future[Reply]) -> None:
    """A held line's reply that is itself a future (``R!!``): hand it on."""
    if target.done():
        return
    if source.cancelled():
        target.cancel()
    else:
        target.set_result(source.result())
