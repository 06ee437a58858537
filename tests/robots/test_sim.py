"""SimRobot: the contract, and what the tests rely on it to record."""

from __future__ import annotations

import pytest

from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots import (
    Robot,
    RobotError,
    SimRobot,
    StepDriver,
    StepRecord,
    StepTimer,
    make_robot,
)
from halfstep.robots.sim import RECENT_STEPS

from .contract import MS, Made, RobotContract, StepDriverContract, VirtualClock


def sim_steps(robot: Robot) -> list[Made]:
    assert isinstance(robot, StepTimer)
    driver = robot.driver
    assert isinstance(driver, SimRobot)
    assert driver.steps_made == len(driver.steps), "more steps than the sim kept"
    return [(s.motor, s.direction, s.at_ns) for s in driver.steps]


class TestSimContract(RobotContract):
    """The robot ``robot = "sim"`` builds."""

    def make_robot(self, clock: VirtualClock) -> Robot:
        return make_robot("sim", clock)

    def steps_made(self, robot: Robot) -> list[Made] | None:
        return sim_steps(robot)


class TestRecordingSimContract(RobotContract):
    def make_robot(self, clock: VirtualClock) -> Robot:
        return StepTimer(SimRobot(clock, record=True), work_clock_ns=clock)

    def steps_made(self, robot: Robot) -> list[Made] | None:
        return sim_steps(robot)


class TestUnseenSimContract(RobotContract):
    """The contract as a driver whose steps cannot be seen meets it."""

    def make_robot(self, clock: VirtualClock) -> Robot:
        return make_robot("sim")


class TestFailingReinitSimContract(RobotContract):
    def make_robot(self, clock: VirtualClock) -> Robot:
        return StepTimer(SimRobot(clock, fail_reinit="the bus is down"), work_clock_ns=clock)

    def steps_made(self, robot: Robot) -> list[Made] | None:
        return sim_steps(robot)


class TestSimStepDriverContract(StepDriverContract):
    def make_driver(self) -> StepDriver:
        return SimRobot()


class TestFailingReinitSimStepDriverContract(StepDriverContract):
    def make_driver(self) -> StepDriver:
        return SimRobot(fail_reinit="the bus is down")


def test_positions_follow_signed_steps() -> None:
    robot = SimRobot()
    robot.open()
    for _ in range(5):
        robot.step(Motor.BASE, 1, 0)
    for _ in range(3):
        robot.step(Motor.PLIER, -1, 0)
    robot.step(Motor.BASE, -1, 0)
    assert robot.positions == [4, 0, 0, 0, 0, -3]
    assert robot.steps_made == 9


def test_open_and_close_are_seen() -> None:
    robot = SimRobot()
    assert not robot.opened
    assert not robot.closed
    robot.open()
    assert robot.opened
    robot.close()
    robot.close()
    assert robot.closed


def test_record_keeps_every_step_with_its_due_and_arrival_time() -> None:
    now = [0]
    robot = SimRobot(lambda: now[0], record=True)
    count = RECENT_STEPS * 3
    for k in range(count):
        now[0] = k * MS + 7
        robot.step(MOTORS[k % 6], 1 if k % 2 else -1, k * MS)
    assert len(robot.steps) == count
    assert robot.steps[0] == StepRecord(Motor.BASE, -1, 0, 7)
    assert robot.steps[-1].due_ns == (count - 1) * MS
    assert all(record.late_ns == 7 for record in robot.steps)
    assert robot.late_ns_max == 7
    assert robot.late_ns_total == 7 * count


def test_without_record_only_recent_steps_are_kept() -> None:
    robot = SimRobot()
    count = RECENT_STEPS + 500
    for k in range(count):
        robot.step(Motor.ELBOW, 1, k)
    assert len(robot.steps) == RECENT_STEPS
    assert robot.steps[0].due_ns == count - RECENT_STEPS  # the oldest went first
    assert robot.steps[-1].due_ns == count - 1
    # The totals still count every step.
    assert robot.steps_made == count
    assert robot.positions[Motor.ELBOW] == count


def test_without_clock_a_step_arrives_when_due() -> None:
    robot = SimRobot()
    robot.step(Motor.WRIST, 1, 123)
    assert robot.steps[-1] == StepRecord(Motor.WRIST, 1, 123, 123)
    assert robot.late_ns_max == 0


def test_idles_are_recorded_only_when_recording() -> None:
    recording = SimRobot(record=True)
    recording.idle(Motor.HAND)
    recording.idle(Motor.BASE)
    assert recording.idles == [Motor.HAND, Motor.BASE]
    quiet = SimRobot()
    quiet.idle(Motor.HAND)
    assert quiet.idles == []


def test_stops_and_reinits_are_counted() -> None:
    robot = SimRobot()
    robot.idle_all()
    robot.idle_all()
    robot.reinit()
    assert (robot.idle_all_calls, robot.reinits) == (2, 1)


def test_fail_reinit_raises_robot_error_with_the_reason() -> None:
    robot = SimRobot(fail_reinit="the bus is down")
    with pytest.raises(RobotError, match="the bus is down"):
        robot.reinit()
    assert robot.reinits == 0
    robot.fail_reinit = None  # the fault can be cleared
    robot.reinit()
    assert robot.reinits == 1


def test_positions_survive_reinit_and_idle_all() -> None:
    robot = SimRobot()
    robot.step(Motor.SHOULDER, 1, 0)
    robot.idle_all()
    robot.reinit()
    assert robot.positions[Motor.SHOULDER] == 1
