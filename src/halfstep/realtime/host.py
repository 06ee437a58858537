"""Runs one robot driver: plan changes in, reports out, time passed in.

How this works. The step process (and the in-process executor of the tests)
hands the host what arrives from the server, ``execute(changes, now)``, and
calls ``poll(now)`` at ``next_wake_ns()``. Each returns reports for the
server: ``Done`` (runs over, with the steps really made) and ``Fault`` (the
robot failed; every motor is stopped).

Faults. A ``RobotError`` from the driver, or any other exception (a bug), stops
every motor before anything else; the host reports the fault and then, until
``reinit`` succeeds, ends every run it is given at once with no step, so the
server's counters never count a step that was not made. A bug is logged with
its traceback at CRITICAL.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from halfstep.engine.plan import PlanChange, RunDone, RunStarted
from halfstep.robots.base import Progress, Robot, RobotError, Warming

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Done:
    """Runs over in the driver."""

    runs: tuple[RunDone, ...]


@dataclass(frozen=True, slots=True)
class Fault:
    """The robot failed and every motor is stopped; ``R!!`` may recover it."""

    message: str


Report = Done | Fault


class RobotHost:
    """One driver, driven by the time passed in; never raises."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        # A robot that warms the path of its next write times its steps
        # itself (``StepTimer``): its wake-ups are steps, which the step
        # process's longer spin before a far one makes on time. Another's
        # (an MCU's queue, a serial link's timeouts) are not worth a spin.
        self.times_steps = isinstance(robot, Warming)
        self._warm = robot.warm if isinstance(robot, Warming) else robot.poll
        self._fault: str | None = None

    @property
    def fault(self) -> str | None:
        return self._fault

    def execute(self, changes: Sequence[PlanChange], now_ns: int) -> list[Report]:
        if self._fault is not None:
            # Nothing moves until R!!: a run given meanwhile ends with no step.
            runs = tuple(
                RunDone(c.run.run_id, c.run.motor, c.run.direction, 0)
                for c in changes
                if isinstance(c, RunStarted)
            )
            return [Done(runs)] if runs else []
        try:
            return _done(self.robot.execute(changes, now_ns))
        except Exception as error:
            return self._failed(error)

    def poll(self, now_ns: int) -> list[Report]:
        return self._poll(self.robot.poll, now_ns)

    def warm(self, now_ns: int) -> list[Report]:
        """``poll``, warming the path of the robot's next write if it can
        (``Warming``): the step process's call after a sleep."""
        return self._poll(self._warm, now_ns)

    def _poll(self, poll: Callable[[int], list[RunDone]], now_ns: int) -> list[Report]:
        if self._fault is not None:
            return []
        try:
            return _done(poll(now_ns))
        except Exception as error:
            return self._failed(error)

    def progress(self) -> dict[int, int] | None:
        """The robot's runs not over yet, with the steps each has made (``None``:
        this robot cannot say)."""
        robot = self.robot
        if not isinstance(robot, Progress):
            return None
        try:
            return robot.progress()
        except Exception:  # a bug: nothing to report, the rest goes on
            log.critical("the robot's progress failed", exc_info=True)
            return None

    def next_wake_ns(self) -> int | None:
        if self._fault is not None:
            return None
        try:
            return self.robot.next_wake_ns()
        except Exception as error:  # a bug: the next poll reports it
            log.critical("the robot's next_wake_ns failed", exc_info=error)
            return 0

    def reinit(self) -> tuple[str | None, list[Report]]:
        """``R!!``: re-initialise the robot; why it failed (or ``None``), and reports.

        The server has stopped every motor first (``Halt``); should a run
        still be queued, it is stopped too, so nothing planned before the
        re-init is made after it.
        """
        reports = self._halt_robot() if self.robot.next_wake_ns() is not None else []
        try:
            self.robot.reinit()
        except RobotError as error:
            self._fault = f"re-init failed: {error}"
            log.error("robot re-init failed: %s", error)
            return str(error), reports
        except Exception as error:
            self._fault = "re-init failed: internal error"
            log.critical("robot re-init failed with a bug", exc_info=error)
            return f"internal error ({type(error).__name__})", reports
        if self._fault is not None:
            log.info("robot recovered by re-init")
        self._fault = None
        return None, reports

    def halt(self, why: str) -> list[Report]:
        """Stop every motor at once (shutdown, the server gone)."""
        log.warning("all motors stopped: %s", why)
        return self._halt_robot()

    def _failed(self, error: Exception) -> list[Report]:
        """Motors first, then the report."""
        reports = self._halt_robot()
        if isinstance(error, RobotError):
            why = str(error)
            log.error("robot fault, stopping every motor: %s", why)
        else:
            why = f"internal error ({type(error).__name__}) in the step clock"
            log.critical("internal error; every motor stopped", exc_info=error)
        self._fault = why
        return [Fault(why), *reports]

    def _halt_robot(self) -> list[Report]:
        try:
            return _done(self.robot.halt())
        except Exception:
            log.critical("the robot's halt failed", exc_info=True)
            return []


def _done(runs: list[RunDone]) -> list[Report]:
    return [Done(tuple(runs))] if runs else []
