"""The robot contract (tests/robots/contract.py) for the klipper driver, on the fake MCU.

The fake MCU runs at 1 GHz here, so a tick is a nanosecond and the steps it
makes can be checked against their due times exactly. Every call to the
robot is followed by the fake reading what the robot wrote; the calls that
wait for answers (``open``, ``halt``, ``reinit``) run with the fake serving
in a thread.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from halfstep.config.klipper import KlipperSettings
from halfstep.engine.plan import PlanChange, RunDone
from halfstep.protocol.model import MOTORS
from halfstep.robots import Robot
from halfstep.robots.klipper.driver import KlipperRobot

from ..contract import Made, RobotContract, VirtualClock
from .fake_mcu import FakeMcu
from .rig import Waiting, motors, step_pin


class SettledRobot:
    """A KlipperRobot whose fake MCU keeps up with every call."""

    def __init__(self, robot: KlipperRobot, mcu: FakeMcu) -> None:
        self.robot = robot
        self.mcu = mcu

    def __getattr__(self, name: str) -> Any:
        return getattr(self.robot, name)

    @property
    def name(self) -> str:
        return self.robot.name

    @property
    def lead_ns(self) -> int:
        return self.robot.lead_ns

    @property
    def max_step_rate(self) -> int:
        return self.robot.max_step_rate

    @property
    def reinit_timeout_ns(self) -> int:
        return self.robot.reinit_timeout_ns

    def fds(self) -> Sequence[int]:
        return self.robot.fds()

    def open(self) -> None:
        with self.mcu.serving():
            self.robot.open()

    def execute(self, changes: Sequence[PlanChange], now_ns: int) -> list[RunDone]:
        self.mcu.settle()
        done = self.robot.execute(changes, now_ns)
        self.mcu.settle()
        return done

    def poll(self, now_ns: int) -> list[RunDone]:
        self.mcu.settle()
        done = self.robot.poll(now_ns)
        self.mcu.settle()
        return done

    def next_wake_ns(self) -> int | None:
        return self.robot.next_wake_ns()

    def halt(self) -> list[RunDone]:
        with self.mcu.serving():
            return self.robot.halt()

    def reinit(self) -> None:
        with self.mcu.serving():
            self.robot.reinit()

    def close(self) -> None:
        self.robot.close()


class TestKlipperContract(RobotContract):
    stops_reported_at_once = False

    @pytest.fixture(autouse=True)
    def _directory(self, tmp_path: Path) -> Iterator[None]:
        self._tmp = tmp_path
        self._mcus: list[FakeMcu] = []
        yield
        for mcu in self._mcus:
            mcu.close()

    def make_robot(self, clock: VirtualClock) -> Robot:
        directory = self._tmp / f"mcu{len(self._mcus)}"
        directory.mkdir()
        mcu = FakeMcu(directory, clock, freq=1_000_000_000)
        self._mcus.append(mcu)
        robot = KlipperRobot(
            KlipperSettings(str(mcu.path), motors=motors()), Waiting(clock, mcu.settle)
        )
        return SettledRobot(robot, mcu)  # type: ignore[return-value]

    def steps_made(self, robot: Robot) -> list[Made] | None:
        assert isinstance(robot, SettledRobot)
        mcu = robot.mcu
        made: list[Made] = []
        for motor in MOTORS:
            try:
                stepper = mcu.stepper_on(step_pin(motor.value))
            except KeyError:
                continue
            made += [(motor, 1 if s.dir else -1, mcu.ns_of(s.tick)) for s in stepper.steps]
        return sorted(made, key=lambda s: (s[2], s[0]))

    # -- where a hardware-timed driver answers later -----------------------------
    #
    # A stop on the MCU (a trsync trigger) is known only when the MCU says so
    # and the position it then reports has come back, a round trip later: the
    # runs it ends are reported by a later poll, not by the ``execute`` that
    # asked (the brief: counts after a trsync stop come from
    # stepper_get_position). ``stops_reported_at_once = False`` has the
    # contract's stop tests wait for that answer.

    def test_poll_is_bounded_and_next_wake_says_when_to_come_back(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        pytest.skip(
            "steps already due cannot be sent to an MCU (it would shut down: Timer too "
            "close); the klipper driver faults instead (test_wire.py, the stall tests), and "
            "its polls are bounded by SEGMENTS_PER_POLL"
        )
