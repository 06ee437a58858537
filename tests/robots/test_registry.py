"""Drivers by name (src/halfstep/robots/registry.py)."""

from __future__ import annotations

import pytest

from halfstep.config import ROBOTS
from halfstep.protocol.model import Motor
from halfstep.robots import ROBOT_NAMES, Robot, RobotError, SimRobot, make_robot


def test_sim_by_name() -> None:
    robot = make_robot("sim")
    assert isinstance(robot, SimRobot)
    assert isinstance(robot, Robot)
    assert robot.name == "sim"
    assert not robot.opened  # built, not opened


def test_clock_is_handed_to_the_driver() -> None:
    robot = make_robot("sim", lambda: 1_000)
    assert isinstance(robot, SimRobot)
    robot.step(Motor.BASE, 1, 400)
    assert robot.steps[-1].late_ns == 600


def test_each_call_builds_a_new_driver() -> None:
    assert make_robot("sim") is not make_robot("sim")


@pytest.mark.parametrize("name", ["stepper", "", "SIM", "sim "])
def test_unknown_name_is_a_robot_error_naming_the_drivers(name: str) -> None:
    with pytest.raises(RobotError) as caught:
        make_robot(name)
    message = str(caught.value)
    assert repr(name) in message
    for known in ROBOT_NAMES:
        assert known in message


def test_sim_is_listed() -> None:
    assert "sim" in ROBOT_NAMES


def test_configuration_accepts_exactly_the_registered_drivers() -> None:
    assert set(ROBOTS) == set(ROBOT_NAMES)
