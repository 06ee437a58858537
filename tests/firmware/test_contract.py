"""The robot contract (tests/robots/contract.py) for the avr driver, on the firmware in simavr.

The board runs in lockstep with the contract's virtual clock (board.py).
Steps are read from the coil lines: each is mapped back to the host time of
the tick it was made for, through the driver's clock sync; ``check_made``
allows for that mapping (the midpoint of a get_clock round trip) and the
step interrupt's latency.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from halfstep.engine.plan import RunStarted
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots import Robot
from robots.contract import MS, Made, RobotContract, VirtualClock, due, in_time_order, make_run

from .board import AHEAD, Board, SteppedRobot
from .sim import Built

EARLY_NS = 50_000  # the clock sync's midpoint error (free-running steps of 25 us)
LATE_NS = 200_000  # and the step interrupt's latency with six motors
AHEAD_NS = AHEAD * 1000 // 16  # the board runs this far past each call's time


class TestAvrContract(RobotContract):
    stops_reported_at_once = False

    @pytest.fixture(autouse=True)
    def _boards(self, tmp_path: Path, fast: tuple[Built, int]) -> Iterator[None]:
        self._tmp = tmp_path
        self._fast = fast
        self._boards: list[Board] = []
        yield
        for board in self._boards:
            board.close()

    def make_robot(self, clock: VirtualClock) -> Robot:
        directory = self._tmp / f"board{len(self._boards)}"
        directory.mkdir()
        built, origin = self._fast
        board = Board(built, directory, clock, origin)
        self._boards.append(board)
        return SteppedRobot(board)  # type: ignore[return-value]

    def steps_made(self, robot: Robot) -> list[Made] | None:
        assert isinstance(robot, SteppedRobot)
        return robot.board.steps()

    def check_made(self, robot: Robot, expected: Sequence[Made], *, on_time: bool = True) -> None:
        made = self.steps_made(robot)
        assert made is not None
        for motor in MOTORS:
            mine = [(d, t) for m, d, t in made if m is motor]
            wanted = [(d, t) for m, d, t in in_time_order(expected) if m is motor]
            assert [d for d, _ in mine] == [d for d, _ in wanted], f"motor {motor.value}"
            for (_, t), (_, w) in zip(mine, wanted, strict=True):
                assert w - EARLY_NS <= t <= w + LATE_NS, f"motor {motor.value}: {t} for {w}"

    def test_poll_is_bounded_and_next_wake_says_when_to_come_back(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        pytest.skip(
            "its runs step every microsecond, 200 times faster than the board's fastest "
            "(MIN_INTERVAL); the driver refuses them (test_driver.py)"
        )

    def test_each_step_is_made_at_its_due_time(self, opened: Robot, clock: VirtualClock) -> None:
        # The contract's own version polls a nanosecond either side of each
        # step; a board's step is a tick (62.5 ns) plus the interrupt's latency
        # from it, and the host sees it through the clock sync: here each step
        # is seen by a poll LATE_NS after it, and not by one EARLY_NS before.
        lead = opened.lead_ns
        run = make_run(1, Motor.ELBOW, -1, first_ns=lead + 5 * MS, interval_ns=2 * MS, count=3)
        self.execute(opened, clock, [RunStarted(run)], 0)
        wake = opened.next_wake_ns()
        assert wake is not None
        assert wake <= lead + 5 * MS
        done = []
        for k in range(1, 4):
            due_ns = run.step_ns(k)
            assert self.poll(opened, clock, due_ns - EARLY_NS - AHEAD_NS) == []
            self.check_made(opened, due(run, k - 1))
            done += self.poll(opened, clock, due_ns + LATE_NS)
            self.check_made(opened, due(run, k))
        done += self.drive(opened, clock, lead + 20 * MS)
        assert self.ends(done) == {1: 3}
