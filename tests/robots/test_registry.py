"""Drivers by name (src/halfstep/robots/registry.py)."""

from __future__ import annotations

import pytest

from halfstep.config import parse_config
from halfstep.config.drivers import DRIVER_TABLES, SECTIONS
from halfstep.engine.plan import Run, RunStarted
from halfstep.errors import ConfigError
from halfstep.protocol.model import Motor
from halfstep.robots import ROBOT_NAMES, Robot, RobotError, SimRobot, StepTimer, make_robot
from halfstep.robots.registry import BUILDERS
from halfstep.robots.steps import DEFAULT_LEAD_NS, DEFAULT_MAX_STEP_RATE

MS_ = 1_000_000


def test_sim_by_name() -> None:
    robot = make_robot("sim")
    assert isinstance(robot, Robot)
    assert isinstance(robot, StepTimer)  # a per-step driver behind the step timer
    assert isinstance(robot.driver, SimRobot)
    assert robot.name == "sim"
    assert (robot.lead_ns, robot.max_step_rate) == (DEFAULT_LEAD_NS, DEFAULT_MAX_STEP_RATE)
    assert not robot.driver.opened  # built, not opened
    robot.open()
    assert robot.driver.opened


def test_clock_is_handed_to_the_driver() -> None:
    robot = make_robot("sim", lambda: 1_000)
    assert isinstance(robot, StepTimer)
    assert isinstance(robot.driver, SimRobot)
    robot.open()
    robot.execute([RunStarted(Run(1, Motor.BASE, 1, 400, 400, 1))], 0)
    assert robot.poll(1_000) != []
    assert robot.driver.steps[-1].due_ns == 400
    assert robot.driver.steps[-1].late_ns == 600


def test_the_step_timer_reads_the_clock_again_after_a_write() -> None:
    """The clock moves 1 us at every read: once the base's step is written,
    the shoulder's, due 1 ns after it, is due too, and made in the same poll."""
    now = [MS_]

    def clock() -> int:
        now[0] += 1_000
        return now[0]

    robot = make_robot("sim", clock)
    robot.open()
    robot.execute(
        [
            RunStarted(Run(1, Motor.BASE, 1, MS_, MS_, 1)),
            RunStarted(Run(2, Motor.SHOULDER, 1, MS_ + 1, MS_, 1)),
        ],
        0,
    )
    assert len(robot.poll(MS_)) == 2  # both runs over
    assert robot.progress() == {}
    assert isinstance(robot, StepTimer) and robot.steps_made == 2


def test_each_call_builds_a_new_driver() -> None:
    one, two = make_robot("sim"), make_robot("sim")
    assert one is not two
    assert isinstance(one, StepTimer) and isinstance(two, StepTimer)
    assert one.driver is not two.driver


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
    # One list: the configuration's (config/drivers.py), so a driver added
    # there is a robot the configuration accepts, and its table a known key.
    with pytest.raises(ConfigError) as caught:
        parse_config({"robot": "nope"}, "arm.toml")
    assert str(caught.value) == (
        f'arm.toml: robot: must be one of {", ".join(ROBOT_NAMES)}, got "nope"'
    )
    assert parse_config({"robot": "sim"}).settings is None


def test_the_registry_builds_exactly_the_drivers_the_configuration_knows() -> None:
    # The configuration lists the drivers (config/drivers.py), below this
    # package; the registry builds each one, and nothing else.
    assert tuple(BUILDERS) == ROBOT_NAMES == tuple(SECTIONS)
    assert {s.table for s in SECTIONS.values()} - {None} == set(DRIVER_TABLES)


def test_the_configured_step_rate_limit_is_the_one_the_driver_declares() -> None:
    """``simulate`` refuses what ``serve`` would: its limit, read from the
    configuration with no robot built, is the one the built driver declares."""
    from halfstep.config import DEFAULT_CONFIG

    assert DEFAULT_CONFIG.max_step_rate == make_robot("sim").max_step_rate
    assert parse_config({}).max_step_rate == DEFAULT_MAX_STEP_RATE
    klipper = {"serial": "/dev/ttyACM0", "max_step_rate": 12_345}
    assert parse_config({"robot": "klipper", "klipper": klipper}).max_step_rate == 12_345
    assert parse_config({"robot": "klipper", "klipper": {"serial": "/dev/x"}}).max_step_rate == (
        40_000
    )
