"""The contract every robot driver passes (src/halfstep/robots/base.py).

A driver's test module subclasses ``RobotContract`` as ``Test<Driver>Contract``
and returns a fresh, unopened driver from ``make_robot()``. The suite calls the
driver only in the documented order: ``open`` once, then any number of
``step``, ``idle``, ``stop`` and ``reinit``, then ``close``.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from halfstep.protocol.model import MOTORS
from halfstep.robots import Robot, RobotError

MS = 1_000_000


class RobotContract:
    """Subclass as ``Test...`` and implement ``make_robot``."""

    def make_robot(self) -> Robot:
        """A fresh driver, built but not opened."""
        raise NotImplementedError

    @pytest.fixture
    def robot(self) -> Iterator[Robot]:
        """A fresh driver; closed at the end whatever the test did."""
        robot = self.make_robot()
        try:
            yield robot
        finally:
            robot.close()

    @pytest.fixture
    def opened(self, robot: Robot) -> Robot:
        robot.open()
        return robot

    def _reinit(self, robot: Robot) -> None:
        """``reinit`` either works or raises ``RobotError``: never anything else."""
        try:
            robot.reinit()
        except RobotError as error:
            assert str(error), "a RobotError says why"

    # -- the interface -------------------------------------------------------

    def test_is_a_robot(self, robot: Robot) -> None:
        assert isinstance(robot, Robot)

    def test_name_is_short_text(self, robot: Robot) -> None:
        assert isinstance(robot.name, str)
        assert 0 < len(robot.name) <= 20
        assert robot.name == robot.name.strip()

    # -- the documented order ------------------------------------------------

    def test_whole_life_in_documented_order(self, robot: Robot) -> None:
        robot.open()
        t_ns = 0
        for motor in MOTORS:
            for direction in (1, -1, 1):
                t_ns += MS
                robot.step(motor, direction, t_ns)
            robot.idle(motor)
        robot.stop()
        self._reinit(robot)
        t_ns += MS
        robot.step(MOTORS[0], -1, t_ns)
        robot.idle(MOTORS[0])
        robot.close()

    def test_steps_in_both_directions_on_every_motor(self, opened: Robot) -> None:
        t_ns = 0
        for motor in MOTORS:
            for direction in (1, -1):
                for _ in range(3):
                    t_ns += MS
                    opened.step(motor, direction, t_ns)

    def test_step_accepts_any_due_time(self, opened: Robot) -> None:
        # Drivers that need no timing ignore due_ns; none may reject a late one.
        opened.step(MOTORS[0], 1, 0)
        opened.step(MOTORS[0], 1, 10**15)
        opened.step(MOTORS[0], -1, 10**15)

    def test_idle_of_a_motor_that_never_moved(self, opened: Robot) -> None:
        for motor in MOTORS:
            opened.idle(motor)

    # -- stop, reinit, close ------------------------------------------------

    def test_stop_never_raises(self, opened: Robot) -> None:
        opened.stop()
        opened.stop()  # twice in a row
        opened.step(MOTORS[1], 1, MS)
        opened.stop()  # mid-move
        self._reinit(opened)
        opened.stop()  # after a re-init, whatever its outcome

    def test_reinit_raises_only_robot_error(self, opened: Robot) -> None:
        for _ in range(3):
            self._reinit(opened)

    def test_steps_after_reinit(self, opened: Robot) -> None:
        opened.step(MOTORS[2], 1, MS)
        self._reinit(opened)
        opened.step(MOTORS[2], -1, 2 * MS)
        opened.idle(MOTORS[2])

    def test_close_twice_is_safe(self, robot: Robot) -> None:
        robot.open()
        robot.step(MOTORS[0], 1, MS)
        robot.close()
        robot.close()

    def test_close_after_stop(self, robot: Robot) -> None:
        robot.open()
        robot.step(MOTORS[3], -1, MS)
        robot.stop()
        robot.close()
