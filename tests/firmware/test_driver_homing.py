"""The avr driver's homing runs on the firmware in simavr (board.py).

The harness presses motor 1's switch (D2, PE4: pulled low) while the motor's
position, counted from its coils, is at ``SWITCH_AT`` or below: the driver's
``RunDone`` of a homing run must say ``at_switch`` with the steps the coils
made, to the step.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from halfstep.config.avr import AvrSwitch
from halfstep.engine.plan import Halt, Run, RunCut, RunDone, RunStarted
from halfstep.protocol.model import Motor
from halfstep.robots import RobotError
from robots.contract import MS, VirtualClock

from .board import Board, SteppedRobot, drive, stepped_robot
from .sim import Built

SWITCH_AT = -37
ARM = Motor.SHOULDER
SWITCHES = (None, AvrSwitch("D2"))


@pytest.fixture
def robot(fast: tuple[Built, int], tmp_path: Path) -> Iterator[tuple[SteppedRobot, VirtualClock]]:
    clock = VirtualClock()
    built, origin = fast
    harness_args = ("--switch", f"1,E4,{SWITCH_AT},L")
    with stepped_robot(
        built, tmp_path, clock, origin, switches=SWITCHES, harness_args=harness_args
    ) as stepped:
        yield stepped, clock


def coil_steps(stepped: SteppedRobot, motor: Motor = ARM) -> list[int]:
    return [d for m, d, _ in stepped.board.steps() if m is motor]


def home(run: Run) -> RunStarted:
    return RunStarted(run, to_switch=True)


def test_seek_back_off_touch_and_a_stuck_switch(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    stepped, clock = robot
    # seek: no end of its own, toward L; the switch ends it after step 37
    done = stepped.execute([home(Run(1, ARM, -1, 10 * MS, MS, None))], 0)
    done += drive(stepped, clock, 100 * MS)
    assert done == [RunDone(1, ARM, -1, 37, at_switch=True)]
    assert coil_steps(stepped) == [-1] * 37
    # the engine cuts it where the driver said: no effect, it is over
    done = stepped.execute([RunCut(1, ARM, 37, 10 * MS + 36 * MS)], clock.now)
    # pressed at the start: not one step
    start = clock.now + 20 * MS
    done += stepped.execute([home(Run(2, ARM, -1, start, MS, 50))], clock.now)
    done += drive(stepped, clock, start + 20 * MS)
    assert done == [RunDone(2, ARM, -1, 0, at_switch=True)]
    # back off 10 (no homing run: the switch is no concern), touch with travel 20
    start = clock.now + 20 * MS
    back = Run(3, ARM, 1, start, MS, 10)
    touch = Run(4, ARM, -1, start + 12 * MS, 2 * MS, 20)
    done = stepped.execute([RunStarted(back), home(touch)], clock.now)
    done += drive(stepped, clock, start + 80 * MS)
    assert done == [RunDone(3, ARM, 1, 10), RunDone(4, ARM, -1, 10, at_switch=True)]
    assert coil_steps(stepped) == [-1] * 37 + [1] * 10 + [-1] * 10


def test_a_homing_run_that_ends_without_the_switch(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    stepped, clock = robot
    done = stepped.execute([home(Run(1, ARM, -1, 10 * MS, MS, 30))], 0)
    done += drive(stepped, clock, 100 * MS)
    assert done == [RunDone(1, ARM, -1, 30)]
    # and the one that reaches it on its last step counts it
    start = clock.now + 20 * MS
    done = stepped.execute([home(Run(2, ARM, -1, start, MS, 7))], clock.now)
    done += drive(stepped, clock, start + 30 * MS)
    assert done == [RunDone(2, ARM, -1, 7, at_switch=True)]
    assert coil_steps(stepped) == [-1] * 37


def test_a_run_after_the_homing_run_is_counted_from_the_switch(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    stepped, clock = robot
    seek = Run(1, ARM, -1, 10 * MS, MS, 60)
    after = Run(2, ARM, 1, 10 * MS + 62 * MS, MS, 5)
    done = stepped.execute([home(seek), RunStarted(after)], 0)
    done += drive(stepped, clock, 150 * MS)
    assert done == [RunDone(1, ARM, -1, 37, at_switch=True), RunDone(2, ARM, 1, 5)]
    assert coil_steps(stepped) == [-1] * 37 + [1] * 5
    # the counters go on exactly: a cut of a later run lands where asked
    start = clock.now + 20 * MS
    run = Run(3, ARM, 1, start, MS, None)
    done = stepped.execute([RunStarted(run)], clock.now)
    done += drive(stepped, clock, start + 5 * MS)
    done += stepped.execute([RunCut(3, ARM, 12, run.step_ns(12))], clock.now)
    done += drive(stepped, clock, start + 40 * MS)
    assert done == [RunDone(3, ARM, 1, 12)]
    assert len(coil_steps(stepped)) == 37 + 5 + 12


def test_a_halt_during_a_seek_counts_the_coils(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    stepped, clock = robot
    done = stepped.execute([home(Run(1, ARM, -1, 10 * MS, MS, None))], 0)
    done += drive(stepped, clock, 30 * MS)
    done += stepped.execute([Halt()], clock.now)
    done += drive(stepped, clock, 60 * MS)
    (only,) = done
    assert not only.at_switch and only.steps == len(coil_steps(stepped)) > 0


def test_a_switch_on_a_coil_pin_of_the_board_is_refused_at_open(
    fast: tuple[Built, int],
    tmp_path: Path,
) -> None:
    built, origin = fast
    board = Board(built, tmp_path, VirtualClock(), origin, switches=(AvrSwitch("PL3"),))
    try:
        with pytest.raises(RobotError, match=r"motor\.0\.endstop = 'PL3': PL3 is motor 4's IN4"):
            SteppedRobot(board).open()
    finally:
        board.close()
