"""The step clock: the thin asyncio shell around the ``Session`` (docs/server.md, "Timing").

Every decision is the ``Session``'s (``engine/session.py``, pure); this gives it the OS clock,
turns its tickets into futures, keeps its one timer, passes reports in and sends plan changes out,
one message a ``flush()``, in the event loop's thread: nothing blocks, nothing locks.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TypeVar

from halfstep.engine.outcomes import Held, Outcome, Waiting
from halfstep.engine.session import SETS_PER_TURN, Session
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import Command
from halfstep.protocol.replies import Error, Reply
from halfstep.realtime.alarm import Alarm
from halfstep.realtime.executor import CLOCK_STOPPED, SHUTTING_DOWN, Executor, StepClockStopped
from halfstep.realtime.faults import halt_session, tell_fault, tell_lost, tell_silent
from halfstep.realtime.host import Done, Fault, Report
from halfstep.realtime.notes import note

T = TypeVar("T")
Answer = Reply | asyncio.Future[Reply]


class StepClock:
    """The session in real time, one lead ahead of the motors."""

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
        self.session = Session(
            arm,
            clock_ns(),
            lead_ns=self.lead_ns,
            max_step_rate=hello.max_step_rate,
            sets_per_turn=SETS_PER_TURN,
        )
        self._loop: asyncio.AbstractEventLoop | None = None
        self._alarm = Alarm(clock_ns, self.flush)  # the one timer
        self._futures: dict[int, asyncio.Future[Reply]] = {}  # held lines, by ticket
        self._stopping = False
        self.dead: str | None = None  # why it stopped for good (the executor is gone)
        self.corrections = 0  # counter corrections made, for the log and tests

    def describe(self) -> str:
        return f"{self._executor.describe()}, lead {self.lead_ns / 1e6:g} ms"

    def start(self) -> None:
        """Begin, from the running event loop (once: later calls do nothing)."""
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
            self._executor.attach(self)

    def halt(self, why: str) -> None:
        """Every motor stops at once (a signal): safe to call twice."""
        if self._stop():
            self._executor.halt(why)

    async def close(self, why: str = "shutting down") -> None:
        """Stop every motor, then the driver; safe to call twice."""
        self._stop()
        self._alarm.cancel()
        await self._executor.close(why)

    def _stop(self) -> bool:
        """Halt and answer every held line, once; whether it was this time."""
        if self._stopping:
            return False
        self._stopping = True
        self._halt()
        self._settle(SHUTTING_DOWN)
        return True

    def submit(self, line: bytes | str | Overlong) -> Answer:
        """One client line's reply, or a future of it."""
        return self.enter(line)[1]

    def enter(self, line: bytes | str | Overlong) -> tuple[Command | None, Answer]:
        """``submit``, with the command the line parsed to (``None``: it did not)."""
        if self._stopping or self.dead is not None:
            return None, SHUTTING_DOWN if self._stopping else CLOCK_STOPPED
        try:
            outcome = self.session.line(line, self._clock_ns())
        except Exception as error:
            self._halt(error)
            return None, Error(f"internal error ({type(error).__name__}); every motor was stopped")
        # The usual answer, at once, without a call (every pipelined I!! comes here).
        answer = self._answer(outcome) if isinstance(outcome, Held | Waiting) else outcome.reply
        self._settle()
        return outcome.command, answer

    def call(self, function: Callable[[Session, int], T]) -> T:
        """``function(session, now_ns)``, the engine brought up to now (a turn's worth)."""
        if self.dead is not None:
            raise StepClockStopped(self.dead)
        wall = self._clock_ns()
        self.session.advance(wall)
        self._settle()
        return function(self.session, self.session.engine_ns(wall))

    def flush(self) -> None:
        """Bring the engine up to now, then send its plan changes as one message."""
        if self.dead is None and not self._stopping:
            try:
                self.session.handle_timer(self._clock_ns())
            except Exception as error:
                self._halt(error)
                return
        self._send_changes()
        self._settle()

    def on_reports(self, reports: Sequence[Report]) -> None:
        for report in reports:
            if isinstance(report, Done):
                self.session.driver_done(report.runs)
            elif isinstance(report, Fault):
                tell_fault(self.session, report.message, self._clock_ns())
        self.flush()

    def on_silent(self, why: str, progress: Mapping[int, int] | None) -> None:
        """The step process may be frozen: a fault (every motor stops) until ``R!!``."""
        if self.dead is not None or self._stopping:
            return
        try:
            tell_silent(self.session, why, progress, self._clock_ns())
        except Exception as error:
            self._halt(error)
        self.flush()

    def on_dead(self, why: str, progress: Mapping[int, int] | None = None) -> None:
        self.dead = why
        self._alarm.cancel()
        tell_lost(self.session, why, progress, self._clock_ns())
        self._halt()  # the changes are not sent: there is no one to send them to
        self._settle(CLOCK_STOPPED)

    def _answer(self, outcome: Outcome, future: asyncio.Future[Reply] | None = None) -> Answer:
        """The reply, or ``future`` (made if ``None``) answered when it comes."""
        if future is None:
            if not isinstance(outcome, Held | Waiting):
                return outcome.reply
            assert self._loop is not None, "start() first"
            future = self._loop.create_future()
        if isinstance(outcome, Held):
            self._futures[outcome.ticket] = future
        elif isinstance(outcome, Waiting):
            self._reinit(future)
        elif not future.done():
            future.set_result(outcome.reply)
        return future

    def _settle(self, release: Error | None = None) -> None:
        """Held lines' outcomes (all ``release``, if given) to their futures, then
        the timer. An ``R!!`` may find the executor gone, answering more: a loop."""
        if release is not None:
            self.session.release(release)
        while answers := self.session.take_answers():
            for ticket, outcome in answers:
                self._answer(outcome, self._futures.pop(ticket, None))
        self._alarm.at(self._loop, None if self.dead else self.session.next_timer_ns())

    def _reinit(self, reply: asyncio.Future[Reply]) -> None:
        self._send_changes()  # the chain is empty already: the motors stop first

        def done(outcome: asyncio.Future[str | None]) -> None:
            # Told even if nobody waits any more: motion waits for every R!!.
            why = "cancelled" if outcome.cancelled() else outcome.result()
            result = self.session.reinit_done(why)
            if not reply.done():
                reply.set_result(result)

        self._executor.reinit().add_done_callback(done)

    def _send_changes(self) -> None:
        changes = self.session.take_changes()
        if changes and self.dead is None:
            self._executor.send(changes)
        self.corrections += note(self.session, stopping=self._stopping)

    def _halt(self, bug: Exception | None = None) -> None:
        """Every motor stops; for a ``bug``, ``Halt`` goes out before anything else."""
        dead = self.dead is not None
        halt_session(self.session, self._executor, self._clock_ns, bug=bug, dead=dead)
        self._send_changes()
