"""What the step clock does when something goes wrong: a bug, a fault, a silent or lost robot.

Each stops every motor in the plan and says why in the log (the step
clock's logger, ``halfstep.realtime.clock``). A silent step
process (it may be frozen) and a lost one leave the runs counted no further
than it last said (``progress``): ``I!!`` never counts a step it did not
report. The ``StepClock`` calls these and sends the changes they leave.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping

from halfstep.engine.plan import Halt
from halfstep.engine.session import Session
from halfstep.realtime.executor import Executor

log = logging.getLogger("halfstep.realtime.clock")  # the step clock's own log, as before


def halt_session(
    session: Session,
    executor: Executor,
    clock_ns: Callable[[], int],
    *,
    bug: Exception | None = None,
    dead: bool = False,
) -> None:
    """Every motor stops in the plan; for a ``bug``, ``Halt`` goes out before anything
    else (``dead``: the executor is gone, nothing is sent to it)."""
    if bug is not None:
        executor.send([Halt()])
        log.critical("internal error; stopping every motor", exc_info=bug)
    try:
        session.halt(clock_ns())
    except Exception:  # a bug too: the motors must stop all the same
        log.critical("could not halt the engine cleanly", exc_info=True)
        session.take_changes()
        if not dead:
            executor.send([Halt()])


def tell_fault(session: Session, message: str, now_ns: int) -> None:
    """The robot reports a fault: logged, then the session's (every motor stops)."""
    log.error("robot fault: %s", message)
    session.robot_fault(message, now_ns)


def tell_silent(
    session: Session, why: str, progress: Mapping[int, int] | None, now_ns: int
) -> None:
    """The step process is not answering: a fault, until ``R!!``."""
    log.error("the step process is not answering (%s): every motor is stopped", why)
    session.robot_silent(f"the step process is not answering ({why})", progress, now_ns)


def tell_lost(session: Session, why: str, progress: Mapping[int, int] | None, now_ns: int) -> None:
    """The step process is gone: its runs count what it last said it made; the
    motors are uncertain."""
    try:
        session.robot_lost(f"the step clock stopped ({why})", progress, now_ns)
    except Exception:  # a bug: the motors must stop all the same
        log.critical("could not account for the lost step process", exc_info=True)
