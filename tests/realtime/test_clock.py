"""StepClock, the thin shell, in a real event loop, with the robot in this
process (LocalExecutor): tickets become futures, the one timer fires, reports
come in, changes go out.

What the clock decides (which steps, the counters, the replies) is asserted
exactly; how soon, only with generous bounds. What the session decides (the
catch-up, held lines, the timer's instants) is tested exactly, in virtual
time, in tests/engine/test_session.py.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import TypeVar

import pytest

from halfstep.engine.plan import Halt, PlanChange
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.replies import OK, Counters, Error, Reply
from halfstep.realtime import CLOCK_STOPPED, SHUTTING_DOWN, Fault, LocalExecutor, StepClock
from halfstep.realtime.executor import Listener
from halfstep.robots import SimRobot, StepTimer

DEADLINE_S = 10.0
# Longer than a loaded machine (the tests run side by side) stalls the process, far
# shorter than the seconds that working through 20,000 instant sets at once takes.
BLOCKED_S = 0.75


def run(test: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(asyncio.wait_for(test(), 60))


class Recording(LocalExecutor):
    """Keeps every batch of plan changes it is sent."""

    def __init__(self, robot: StepTimer, clock_ns: Callable[[], int]) -> None:
        super().__init__(robot, clock_ns)
        self.sent: list[list[PlanChange]] = []

    def send(self, changes: Sequence[PlanChange]) -> None:
        self.sent.append(list(changes))
        super().send(changes)


class Stalling(LocalExecutor):
    """Plan changes reach the robot ``stall_s`` late (a machine stall)."""

    stall_s = 0.0

    def send(self, changes: Sequence[PlanChange]) -> None:
        if self.stall_s:
            asyncio.get_running_loop().call_later(self.stall_s, super().send, list(changes))
        else:
            super().send(changes)


E = TypeVar("E", bound=LocalExecutor)


def make_with(executor_class: type[E]) -> tuple[SimRobot, StepClock, E]:
    robot = SimRobot(time.monotonic_ns, record=True)
    executor = executor_class(StepTimer(robot), time.monotonic_ns)
    executor.open()
    return robot, StepClock(DEFAULT_ARM, executor), executor


def make(executor_class: type[LocalExecutor] = LocalExecutor) -> tuple[SimRobot, StepClock]:
    robot, clock, _ = make_with(executor_class)
    return robot, clock


async def answer(clock: StepClock, line: str) -> Reply:
    reply = clock.submit(line)
    clock.flush()
    return await reply if isinstance(reply, asyncio.Future) else reply


async def queue_instant_sets(clock: StepClock, count: int = 20_000) -> None:
    """A 2 s move, then ``count`` sets that take no time: all due at once when it ends."""
    assert clock.submit("C!W!0,N,S,2,1") == OK
    for i in range(count):
        assert clock.submit("A!W!A,N,S,0,1") == OK
        if i % 16 == 0:
            clock.flush()
            await asyncio.sleep(0)
    clock.flush()


async def catching_up(clock: StepClock) -> float:
    """Until the clock works through the sets due at once; a deadline for the rest."""
    deadline = time.monotonic() + 30
    while not clock.session.behind:
        assert time.monotonic() < deadline, "the catch-up never began"
        await asyncio.sleep(0)
    return deadline


async def unblocked_until(done: Callable[[], bool], deadline: float) -> None:
    """Until ``done()`` or the deadline, with the event loop never blocked for BLOCKED_S."""
    worst = 0.0
    while not done() and time.monotonic() < deadline:
        before = time.monotonic()
        await asyncio.sleep(0.001)
        worst = max(worst, time.monotonic() - before)
    assert worst < BLOCKED_S, f"the event loop was blocked for {worst:.2f} s"


async def settle(clock: StepClock, robot: SimRobot) -> None:
    """Until nothing is planned and the robot has made every step planned."""
    deadline = time.monotonic() + DEADLINE_S
    while True:
        planned = clock.call(lambda s, now: (s.engine.idle, s.engine.counters()))
        if planned[0] and list(planned[1]) == robot.positions:
            return
        assert time.monotonic() < deadline, f"never settled: {planned} {robot.positions}"
        await asyncio.sleep(0.01)


def test_lines_are_answered_at_once_and_the_robot_follows() -> None:
    robot, clock = make()

    async def test() -> None:
        clock.start()
        assert clock.submit("C!W!0,R,H,30,1|1,L,H,10,3") == OK
        assert isinstance(clock.submit("I!!"), Counters)  # answered with no round trip
        clock.flush()
        await settle(clock, robot)
        assert robot.positions[:2] == [30, -10]
        await clock.close("test over")

    run(test)


def test_a_queued_set_starts_by_itself_one_lead_ahead() -> None:
    robot, clock = make()

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!0,R,H,5,1") == OK
        assert await answer(clock, "A!W!1,L,H,4,1") == OK
        await settle(clock, robot)  # no line after these: the clock's timer did it
        assert robot.positions[:2] == [5, -4]
        await clock.close("test over")

    run(test)


def test_r_answers_when_the_robot_has_re_initialised() -> None:
    robot, clock = make()

    async def test() -> None:
        clock.start()
        reply = clock.submit("R!!")
        assert isinstance(reply, asyncio.Future)
        assert await reply == OK
        assert robot.reinits == 1
        robot.fail_reinit = "bus timeout"
        assert await answer(clock, "R!!") == Error("re-init failed: bus timeout")
        await clock.close("test over")

    run(test)


def test_a_late_plan_change_is_corrected_and_logged(caplog: pytest.LogCaptureFixture) -> None:
    robot, clock, executor = make_with(Stalling)

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!0,R,U,0,1") == OK
        await asyncio.sleep(0.05)
        executor.stall_s = 0.05  # far longer than the 5 ms lead
        assert await answer(clock, "C!W!0,N,H,0,1") == OK
        await asyncio.sleep(0.2)
        executor.stall_s = 0
        await settle(clock, robot)
        assert clock.corrections == 1
        assert await answer(clock, "I!!") == Counters((robot.positions[0], 0, 0, 0, 0, 0))
        await clock.close("test over")

    with caplog.at_level(logging.WARNING, logger="halfstep.realtime.clock"):
        run(test)
    (record,) = [r for r in caplog.records if "half-steps of run" in r.getMessage()]
    assert record.levelno == logging.WARNING
    assert record.getMessage().startswith("motor 0 made ")


def test_an_internal_error_stops_the_motors_first_and_the_clock_serves_on(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    robot, clock, executor = make_with(Recording)
    sent = executor.sent

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!0,R,U,0,1") == OK
        real = clock.session.line

        def broken(*args: object, **kwargs: object) -> object:
            raise ZeroDivisionError("a bug")

        monkeypatch.setattr(clock.session, "line", broken)
        reply = await answer(clock, "I!!")
        assert reply == Error("internal error (ZeroDivisionError); every motor was stopped")
        assert isinstance(sent[-2][0], Halt), "the motors stopped before anything else"
        monkeypatch.setattr(clock.session, "line", real)
        await settle(clock, robot)
        assert await answer(clock, "I!!") == Counters((robot.positions[0], 0, 0, 0, 0, 0))
        await clock.close("test over")

    with caplog.at_level(logging.CRITICAL, logger="halfstep"):
        run(test)
    assert any(r.levelno == logging.CRITICAL and r.exc_info for r in caplog.records)


def test_a_dead_executor_and_a_closed_clock_say_so() -> None:
    _, clock = make()

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!0,R,U,0,1") == OK
        clock.on_dead("it was killed")
        assert clock.dead == "it was killed"
        assert await answer(clock, "I!!") == CLOCK_STOPPED
        assert not any(clock.session.engine.plan()), "the engine stopped every motor"
        await clock.close("test over")
        assert await answer(clock, "I!!") == SHUTTING_DOWN

    run(test)


def test_a_chain_of_instant_sets_does_not_freeze_the_event_loop() -> None:
    """Never block the event loop (GUIDE): the engine now runs in it.

    A client may queue up to 250,000 sets; sets that take no time (or a
    microsecond) are all due at once when the set before them ends, and one
    ``advance`` works through every one of them (about 100 us each for six
    motors): 20,000 of them freeze every client for about 2 s here, 250,000
    for about 30 s.
    """
    _, clock = make()

    async def test() -> None:
        clock.start()
        await queue_instant_sets(clock)
        deadline = time.monotonic() + 30
        await unblocked_until(lambda: clock.call(lambda s, now: s.engine.idle), deadline)
        await clock.close()

    run(test)


def test_lines_that_come_during_a_catch_up_wait_in_order_and_nothing_freezes() -> None:
    """A line applied mid catch-up would first work through every set due (seconds).

    So lines that come meanwhile are held, in arrival order, and answered
    once the engine has caught up; the event loop stays free all along.
    """
    robot, clock = make()

    async def test() -> None:
        clock.start()
        await queue_instant_sets(clock)
        deadline = await catching_up(clock)
        began = time.perf_counter()
        replies = [clock.submit(line) for line in ("I!!", "A!W!1,R,H,3,1", "I!!")]
        assert time.perf_counter() - began < BLOCKED_S  # held, not applied
        assert all(isinstance(r, asyncio.Future) for r in replies)
        await unblocked_until(lambda: all(r.done() for r in replies), deadline)  # type: ignore[union-attr]
        assert all(r.done() for r in replies), "the held lines were never answered"  # type: ignore[union-attr]
        answers = [r.result() for r in replies]  # type: ignore[union-attr]
        # One instant for all three: the appended move has made no step yet.
        assert answers == [Counters((0,) * 6), OK, Counters((0,) * 6)]
        await settle(clock, robot)
        assert robot.positions[1] == 3  # the move came after the whole chain
        assert clock.call(lambda s, now: s.engine.idle)
        await clock.close("test over")

    run(test)


def test_held_lines_are_answered_when_the_server_shuts_down() -> None:
    _, clock = make()

    async def test() -> None:
        clock.start()
        await queue_instant_sets(clock)
        await catching_up(clock)
        held = clock.submit("I!!")
        assert isinstance(held, asyncio.Future)
        await clock.close("test over")
        assert await asyncio.wait_for(held, 5) == SHUTTING_DOWN

    run(test)


@pytest.mark.parametrize("how", ["signal", "fault", "dead", "close"])
def test_a_halt_during_a_catch_up_does_not_freeze_the_event_loop(how: str) -> None:
    """A signal, a fault, a dead step process or a shutdown while the engine
    catches up with a chain of instant sets: the halt drops the chain rather
    than working through every set first (seconds with the loop frozen, and
    the motors told only after)."""
    _, clock = make()

    async def test() -> None:
        clock.start()
        await queue_instant_sets(clock)
        await catching_up(clock)
        held = clock.submit("I!!")
        began = time.perf_counter()
        if how == "signal":
            clock.halt("SIGTERM received")
        elif how == "fault":
            clock.on_reports([Fault("bus timeout")])
        elif how == "dead":
            clock.on_dead("it was killed")
        else:
            await clock.close("test over")
        took = time.perf_counter() - began
        assert took < BLOCKED_S, f"the halt held the event loop for {took:.2f} s"
        assert clock.session.engine.queued_sets() == ()
        assert isinstance(held, asyncio.Future)
        await asyncio.wait_for(held, 5)
        await clock.close("test over")

    run(test)


class DiesOnReinit(LocalExecutor):
    """The step process found gone while the re-init order is written (its
    socket fails): ``on_dead`` is called from inside ``reinit``, as
    ``StepProcess._put`` does."""

    listener: Listener | None = None

    def attach(self, listener: Listener) -> None:
        self.listener = listener
        super().attach(listener)

    def reinit(self) -> asyncio.Future[str | None]:
        assert self.listener is not None
        self.dead = "its socket failed"
        self.listener.on_dead("its socket failed: [Errno 32] Broken pipe")
        future: asyncio.Future[str | None] = asyncio.get_running_loop().create_future()
        future.set_result("the step clock stopped (its socket failed)")
        return future


def test_a_step_process_that_dies_as_r_cuts_a_catch_up_short_answers_every_line() -> None:
    _, clock = make(DiesOnReinit)
    errors: list[dict[str, object]] = []

    async def test() -> None:
        asyncio.get_running_loop().set_exception_handler(lambda loop, c: errors.append(c))
        clock.start()
        await queue_instant_sets(clock)
        await catching_up(clock)
        # The I!! is held; R!! cuts the catch-up short, answers it, and dies.
        replies = [clock.submit(line) for line in ("I!!", "R!!", "I!!")]
        assert all(isinstance(r, asyncio.Future) for r in replies[:2])
        answers = [await asyncio.wait_for(r, 30) for r in replies[:2]]  # type: ignore[arg-type]
        assert answers[0] == Counters((0,) * 6)
        assert isinstance(answers[1], Error) and "re-init failed" in answers[1].message
        assert replies[2] == CLOCK_STOPPED
        await asyncio.sleep(0.05)
        assert errors == [], errors
        await clock.close("test over")

    run(test)
