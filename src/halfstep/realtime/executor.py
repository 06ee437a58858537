"""What runs the robot driver, as the step clock sees it (docs/architecture.md).

``Executor`` is the interface both executors share: ``StepProcess`` (the
driver in a process of its own) and ``LocalExecutor`` (in this process, for
tests). ``Hello`` is what one says once its robot is open; ``Listener`` who
hears its reports; ``StepClockStopped`` (``halfstep.errors``) that it is
gone, and the replies a line gets then. Kept apart from the process module,
so the shell uses them without it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

from halfstep.engine.plan import PlanChange
from halfstep.errors import StepClockStopped
from halfstep.protocol.replies import Error
from halfstep.realtime.host import Report
from halfstep.realtime.scheduling import TimingMode
from halfstep.robots.base import Robot

# The replies of a line that comes when nothing runs the robot any more.
SHUTTING_DOWN = Error("the backend is shutting down; nothing was done")
CLOCK_STOPPED = Error("the step clock stopped; every motor is stopped; restart the server")


@dataclass(frozen=True, slots=True)
class Hello:
    """What the executor says once its robot is open."""

    mode: TimingMode
    robot: str
    lead_ns: int
    max_step_rate: int
    pid: int
    reinit_timeout_ns: int = 0  # the robot's: longer silence is allowed during a re-init

    @classmethod
    def of(cls, robot: Robot, mode: TimingMode, pid: int) -> Hello:
        """What ``robot`` (open) declares, in ``mode``, from process ``pid``."""
        return cls(
            mode, robot.name, robot.lead_ns, robot.max_step_rate, pid, robot.reinit_timeout_ns
        )


class Listener(Protocol):
    """Who hears what the executor says (the step clock)."""

    def on_reports(self, reports: Sequence[Report]) -> None: ...

    def on_silent(self, why: str, progress: Mapping[int, int] | None) -> None:
        """The executor has said nothing for a while (it may be frozen);
        ``progress`` as for ``on_dead``. It may still answer, or be found dead."""
        ...

    def on_dead(self, why: str, progress: Mapping[int, int] | None = None) -> None:
        """The executor is gone for good; ``progress``: what it said last of
        its runs not over (run id -> steps made), if it said anything."""
        ...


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


__all__ = [
    "CLOCK_STOPPED",
    "SHUTTING_DOWN",
    "Executor",
    "Hello",
    "Listener",
    "StepClockStopped",
]
