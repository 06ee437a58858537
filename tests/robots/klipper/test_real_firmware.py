"""The klipper driver against Klipper's real firmware (opt-in: HALFSTEP_KLIPPER_MCU).

Klipper's Linux-process MCU runs unmodified on the gpiochip shim, which logs
every STEP and DIR edge: the counts each run ends with must be the pulses on
the lines, the directions the DIR lines'. Timing is measured, not asserted
tightly (bench/klipper.py reports it).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from halfstep.engine.motion import Run
from halfstep.engine.plan import Halt, RunCut, RunDone, RunStarted
from halfstep.protocol.model import Motor
from halfstep.robots import RobotError
from halfstep.robots.klipper.driver import KlipperRobot
from halfstep.robots.klipper.settings import KlipperSettings
from shim.shim import build, read_log, steps

from .real_mcu import firmware, motors, pins, running

MS = 1_000_000


@pytest.fixture
def mcu(tmp_path: Path) -> Iterator[tuple[Path, Path]]:
    elf = firmware()
    shim = build(tmp_path)
    with running(elf, shim, tmp_path) as (port, log):
        yield port, log


def _robot(port: Path) -> KlipperRobot:
    robot = KlipperRobot(KlipperSettings(str(port), motors=motors()))
    robot.open()
    return robot


def _drive(robot: KlipperRobot, seconds: float, done: list[RunDone]) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        done += robot.poll(time.monotonic_ns())
        time.sleep(0.001)


def _edges(log: Path, motor: int) -> list[tuple[int, int]]:
    return steps(read_log(log), *pins(motor))


def test_six_motors_exact_counts_directions_and_timing(mcu: tuple[Path, Path]) -> None:
    port, log = mcu
    robot = _robot(port)
    try:
        now = time.monotonic_ns()
        runs = [
            Run(n + 1, Motor(n), 1 if n % 2 else -1, now + 30 * MS, (1000 + 70 * n) * 1000, 400)
            for n in range(6)
        ]
        done = robot.execute([RunStarted(r) for r in runs], now)
        _drive(robot, 0.8, done)
        assert sorted((d.run_id, d.steps) for d in done) == [(r.run_id, 400) for r in runs]
        worst = 0
        for n, run in enumerate(runs):
            made = _edges(log, n)
            assert len(made) == 400
            assert {d for _, d in made} == {1 if n % 2 else 0}
            worst = max(worst, *(abs(t - run.step_ns(k + 1)) for k, (t, _) in enumerate(made)))
        assert worst < 50 * MS  # measured in bench/klipper.py; a loaded VM is noisy
    finally:
        robot.close()


def test_cuts_and_a_halt_end_with_the_steps_on_the_lines(mcu: tuple[Path, Path]) -> None:
    port, log = mcu
    robot = _robot(port)
    try:
        now = time.monotonic_ns()
        runs = [Run(n + 1, Motor(n), 1, now + 20 * MS, MS, None) for n in range(6)]
        done = robot.execute([RunStarted(r) for r in runs], now)
        _drive(robot, 0.2, done)
        now = time.monotonic_ns()
        at = now + robot.lead_ns
        cuts = [RunCut(r.run_id, r.motor, r.steps_until(at), at) for r in runs[:2]]
        late = now - 20 * MS
        cuts.append(RunCut(runs[2].run_id, runs[2].motor, runs[2].steps_until(late), late))
        done += robot.execute(cuts, now)
        _drive(robot, 0.1, done)
        done += robot.execute([Halt()], time.monotonic_ns())
        _drive(robot, 0.2, done)
        ends = {d.run_id: d.steps for d in done}
        for n, run in enumerate(runs):
            assert ends[run.run_id] == len(_edges(log, n)), n
        # The cuts ahead of time are exact; the late one made steps past it.
        assert ends[runs[0].run_id] == cuts[0].count
        assert ends[runs[1].run_id] == cuts[1].count
        assert ends[runs[2].run_id] > cuts[2].count
    finally:
        robot.close()


def test_reconnect_reuses_the_configuration_and_r_restarts_the_firmware(
    mcu: tuple[Path, Path],
) -> None:
    port, _log = mcu
    robot = _robot(port)
    assert robot.reconfigured == 1
    robot.close()
    robot = _robot(port)
    try:
        assert robot.reconfigured == 0
        robot._send("emergency_stop")
        with pytest.raises(RobotError) as caught:
            _drive(robot, 0.2, [])
        assert "Command request" in str(caught.value)
        robot.halt()
        robot.reinit()  # config_reset: the firmware executes itself again
        assert robot.restarts == 1
        assert robot.reconfigured == 1
        now = time.monotonic_ns()
        run = Run(1, Motor.ELBOW, 1, now + 20 * MS, MS, 50)
        done = robot.execute([RunStarted(run)], now)
        _drive(robot, 0.2, done)
        assert [(d.run_id, d.steps) for d in done] == [(1, 50)]
    finally:
        robot.close()
