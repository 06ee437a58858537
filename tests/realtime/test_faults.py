"""Robot faults outside ``step``: an ``idle`` that fails is a fault too, not a bug."""

from __future__ import annotations

from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Error
from halfstep.realtime.dispatcher import StepDispatcher
from halfstep.robots import RobotError, SimRobot

MS = 1_000_000


class IdleFails(SimRobot):
    def __init__(self) -> None:
        super().__init__(record=True)
        self.broken = True

    def idle(self, motor: Motor) -> None:
        if self.broken:
            raise RobotError("cannot release the coils")
        super().idle(motor)


def test_a_failing_idle_stops_everything_and_is_reported_until_reinit() -> None:
    robot = IdleFails()
    dispatcher = StepDispatcher(DEFAULT_ARM, robot, 0)
    assert dispatcher.command("C!W!0,R,H,2,1|1,R,U,0,1", 0) == OK
    dispatcher.poll(2 * MS)  # motor 0 ends: idle() raises
    assert dispatcher.fault == "motor 0: cannot release the coils"
    assert robot.stops == 1
    assert dispatcher.engine.idle
    assert dispatcher.next_wake_ns() is None
    assert dispatcher.engine.counters()[:2] == (2, 2)
    assert robot.positions[:2] == [2, 2]
    reply = dispatcher.command("C!W!2,R,H,1,1", 3 * MS)
    assert reply == Error(
        "robot fault: motor 0: cannot release the coils; send R!! to re-initialise it"
    )
    robot.broken = False
    assert dispatcher.command("R!!", 4 * MS) == OK
    assert dispatcher.fault is None
    assert dispatcher.command("C!W!2,R,H,1,1", 5 * MS) == OK
