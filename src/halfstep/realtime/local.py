"""The robot driver run in the server's own process: tests, and the simplest host.

``LocalExecutor`` is the step process's twin without the process: plan
changes go straight to a ``RobotHost`` and its reports straight back. Driven
by the event loop (``attach``), it polls the robot with loop timers, which
are a millisecond coarse: right for the simulated robot in tests, not for
real motors. Driven by hand (``run_until``), it runs in virtual time with a
clock the test owns, so the whole path from a line to a step can be checked
exactly.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence

from halfstep.engine.plan import PlanChange
from halfstep.realtime.executor import Hello, Listener
from halfstep.realtime.host import Report, RobotHost
from halfstep.realtime.scheduling import TimingMode
from halfstep.robots.base import Robot


class LocalExecutor:
    """Runs ``robot`` in this process, on ``clock_ns``."""

    def __init__(self, robot: Robot, clock_ns: Callable[[], int]) -> None:
        self.host = RobotHost(robot)
        self._clock_ns = clock_ns
        self._listener: Listener | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self.dead: str | None = None
        self.hello = Hello.of(robot, TimingMode.NORMAL, pid=0)

    def describe(self) -> str:
        return "in-process executor"

    def open(self) -> None:
        self.host.robot.open()

    # -- driven by hand (virtual time) --------------------------------------------------

    def listen(self, listener: Listener) -> None:
        self._listener = listener

    def run_until(self, end_ns: int) -> None:
        """Poll the robot at each wake-up up to ``end_ns``, as the step process
        would: at the wake-up, or at the clock's present if that is later (a
        run that arrived after its first steps were due finds them late, as
        the step process would, and follows them with no burst)."""
        while (wake := self.host.next_wake_ns()) is not None and wake <= end_ns:
            self._report(self.host.poll(max(wake, self._clock_ns(), 0)))

    # -- the Executor interface ----------------------------------------------------------

    def attach(self, listener: Listener) -> None:
        self._listener = listener
        self._loop = asyncio.get_running_loop()
        self._arm()

    def send(self, changes: Sequence[PlanChange]) -> None:
        if self.dead is not None:
            return
        self._report(self.host.execute(changes, self._clock_ns()))
        self._arm()

    def reinit(self) -> asyncio.Future[str | None]:
        loop = self._loop or asyncio.get_running_loop()
        future: asyncio.Future[str | None] = loop.create_future()
        error, reports = self.host.reinit()
        self._report(reports)
        future.set_result(error)
        return future

    def halt(self, why: str) -> None:
        self._report(self.host.halt(why))

    async def close(self, why: str = "shutting down") -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._report(self.host.halt(why))
        self.host.robot.close()
        self.dead = "closed"

    # -- internals --------------------------------------------------------------------------

    def _report(self, reports: list[Report]) -> None:
        listener = self._listener
        if not reports or listener is None:
            return
        if self._loop is not None:
            # As from the step process: later, never from inside a send.
            self._loop.call_soon(listener.on_reports, reports)
        else:
            listener.on_reports(reports)

    def _arm(self) -> None:
        loop = self._loop
        if loop is None or self.dead is not None:
            return
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        wake = self.host.next_wake_ns()
        if wake is not None:
            delay = max(0.0, (wake - self._clock_ns()) / 1e9)
            self._timer = loop.call_later(delay, self._poll)

    def _poll(self) -> None:
        self._timer = None
        self._report(self.host.poll(self._clock_ns()))
        self._arm()
