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

from halfstep.config.klipper import KlipperMotor, KlipperSettings
from halfstep.engine.plan import Halt, Run, RunCut, RunDone, RunStarted
from halfstep.engine.ramp import accel_per_ns2, at_rest, keep_rate, move, slow_to_rest
from halfstep.protocol.model import Motor
from halfstep.robots import RobotError
from halfstep.robots.klipper.driver import KlipperRobot
from shim.shim import Change, build, read_log, steps

from .real_mcu import firmware, firmware_process, motors, pins, running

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
    assert robot.connector.reconfigured == 1
    robot.close()
    robot = _robot(port)
    try:
        assert robot.connector.reconfigured == 0
        robot._send("emergency_stop")
        with pytest.raises(RobotError) as caught:
            _drive(robot, 0.2, [])
        assert "Command request" in str(caught.value)
        robot.halt()
        robot.reinit()  # config_reset: the firmware executes itself again
        assert robot.connector.restarts == 1
        assert robot.connector.reconfigured == 1
        now = time.monotonic_ns()
        run = Run(1, Motor.ELBOW, 1, now + 20 * MS, MS, 50)
        done = robot.execute([RunStarted(run)], now)
        _drive(robot, 0.2, done)
        assert [(d.run_id, d.steps) for d in done] == [(1, 50)]
    finally:
        robot.close()


def _last(log: Path, line: int) -> int | None:
    values = [c.value for c in read_log(log) if c.line == line]
    return values[-1] if values else None


def _falling(changes: list[Change], step: int, direction: int) -> list[tuple[int, int]]:
    """Each falling edge of line ``step`` (an inverted STEP) with the DIR value then."""
    made = []
    dir_value = level = 0
    for change in changes:
        if change.line == direction:
            dir_value = change.value
        elif change.line == step:
            if level and not change.value:
                made.append((change.ns, dir_value))
            level = change.value
    return made


def test_inverted_lines_enable_pins_and_a_motor_not_wired(mcu: tuple[Path, Path]) -> None:
    port, log = mcu
    chip = "gpiochip0/gpio"
    wired = (
        (Motor(0), KlipperMotor(f"{chip}2", f"{chip}3", invert_dir=True)),
        (Motor(2), KlipperMotor(f"{chip}6", f"{chip}7", invert_step=True)),
        (Motor(4), KlipperMotor(f"{chip}10", f"{chip}11", enable_pin=f"{chip}20")),
        (
            Motor(5),
            KlipperMotor(f"{chip}12", f"{chip}13", enable_pin=f"{chip}21", invert_enable=False),
        ),
    )
    robot = KlipperRobot(KlipperSettings(str(port), motors=wired))
    robot.open()
    try:
        assert (_last(log, 20), _last(log, 21)) == (0, 1)  # both drivers enabled
        now = time.monotonic_ns()
        runs = [Run(m + 1, Motor(m), 1, now + 30 * MS, MS, 100) for m in (0, 1, 2, 4, 5)]
        done = robot.execute([RunStarted(r) for r in runs], now)
        _drive(robot, 0.4, done)
        # Motor 1 has no pins: its run is counted all the same.
        assert sorted((d.run_id, d.steps) for d in done) == [(r.run_id, 100) for r in runs]
        changes = read_log(log)
        assert [d for _, d in steps(changes, 2, 3)] == [0] * 100  # R with DIR inverted
        assert [d for _, d in _falling(changes, 6, 7)] == [1] * 100
        assert _last(log, 6) == 1  # an inverted STEP idles high
        for m in (4, 5):
            assert len(_edges(log, m)) == 100
        assert not {c.line for c in changes} & {4, 5, 8, 9}  # motors 1 and 3
    finally:
        robot.close()


def test_another_configuration_restarts_the_firmware_and_configures_it_anew(
    mcu: tuple[Path, Path],
) -> None:
    port, log = mcu
    robot = KlipperRobot(KlipperSettings(str(port), motors=motors(2)))
    robot.open()
    robot.close()
    robot = KlipperRobot(KlipperSettings(str(port), motors=motors(3)))
    robot.open()
    try:
        assert (robot.connector.restarts, robot.connector.reconfigured) == (1, 1)
        now = time.monotonic_ns()
        run = Run(1, Motor(2), -1, now + 20 * MS, MS, 40)  # the motor added
        done = robot.execute([RunStarted(run)], now)
        _drive(robot, 0.2, done)
        assert [(d.run_id, d.steps) for d in done] == [(1, 40)]
        assert [d for _, d in _edges(log, 2)] == [0] * 40
    finally:
        robot.close()


def test_a_ramped_run_is_on_the_lines_at_its_exact_times(mcu: tuple[Path, Path]) -> None:
    """A trapezoid (A = 8,000 half-steps/s^2 up to 2,000 a second), edges against exact times.

    Each edge is compared with its exact instant (``run.step_ns``). The
    driver's commands are never late and at most ``max_error_us`` early (the
    fake MCU checks that tick by tick); on the lines the clock sync's offset
    (tens of us) and the Linux MCU's own timer jitter come on top, so each
    error is taken from the run's median; the firmware's timers are only ever
    late, so the early side is bounded by the driver's ``max_error_us``.
    """
    port, log = mcu
    robot = _robot(port)
    try:
        now = time.monotonic_ns()
        (motion,) = move(at_rest(now + 40 * MS), 1, 1500, 500_000, accel_per_ns2(8000))
        run = Run(1, Motor(1), 1, motion.time_of_step(1), 500_000, 1500, motion)
        done = robot.execute([RunStarted(run)], now)
        _drive(robot, 1.4, done)
        assert [(d.run_id, d.steps, d.error_bound) for d in done] == [(1, 1500, 0)]
        made = _edges(log, 1)
        assert len(made) == 1500
        assert {d for _, d in made} == {1}
        errors = sorted(t - run.step_ns(k + 1) for k, (t, _) in enumerate(made))
        median = errors[len(errors) // 2]
        spread = [e - median for e in errors]
        p01, p99 = spread[len(spread) // 100], spread[-len(spread) // 100]
        print(
            f"ramp edges - exact: median {median / 1000:.1f} us, p1 {p01 / 1000:.1f} us, "
            f"p99 {p99 / 1000:.1f} us, min {spread[0] / 1000:.1f} us, "
            f"max {spread[-1] / 1000:.1f} us"
        )
        # The Linux MCU's timers are only ever late (0.5 ms p99 and 2 ms at
        # worst seen on a loaded VM): the early side is the driver's own.
        assert spread[0] >= -robot.settings.ramp_error_ns - 100_000
        assert p01 >= -robot.settings.ramp_error_ns - 50_000
        assert abs(median) < 5 * MS
    finally:
        robot.close()


def test_a_cut_inside_a_ramp_then_its_slow_down_end_with_the_steps_on_the_lines(
    mcu: tuple[Path, Path],
) -> None:
    port, log = mcu
    # A lead of 20 ms: on a loaded machine the host here was late by up to
    # 5 ms, and a cut that comes too late for its tick ends short of it.
    robot = KlipperRobot(KlipperSettings(str(port), motors=motors(), lead_ns=20 * MS))
    robot.open()
    try:
        accel = accel_per_ns2(6000)
        now = time.monotonic_ns()
        (motion,) = keep_rate(at_rest(now + 30 * MS), -1, 400_000, accel)
        run = Run(1, Motor(3), -1, motion.time_of_step(1), 400_000, None, motion)
        done = robot.execute([RunStarted(run)], now)
        _drive(robot, 0.2, done)  # speeding up: 250 ms of it on the MCU
        now = time.monotonic_ns()
        at = now + robot.lead_ns
        kept, state = motion.cut(at)
        down = slow_to_rest(state, accel)
        stop = Run(2, Motor(3), -1, down.time_of_step(1), 400_000, down.count, down)
        done += robot.execute([RunCut(1, Motor(3), kept, at), RunStarted(stop)], now)
        try:
            _drive(robot, 0.6, done)
            fault = None
        except RobotError as error:
            # The slow-down resumes within milliseconds of the cut; on this
            # loaded VM the Linux MCU now and then takes its first step too
            # late ("Timer too close"). The counts must hold all the same.
            fault = str(error)
            done += robot.halt()
        ends = {d.run_id: (d.steps, d.error_bound) for d in done}
        made = _edges(log, 3)
        assert {d for _, d in made} == {0}
        assert ends[1][0] + ends[2][0] == len(made)
        assert ends[1][1] == ends[2][1] == 0
        if fault is None:
            assert ends == {1: (kept, 0), 2: (down.count, 0)}
    finally:
        robot.close()


def _ramps_and_runs(now: int) -> list[Run]:
    """Three constant runs and a ramped one, without end."""
    runs = [Run(n + 1, Motor(n), 1, now + 20 * MS, (700 + 150 * n) * 1000, None) for n in range(3)]
    (motion,) = keep_rate(at_rest(now + 20 * MS), -1, 400_000, accel_per_ns2(20_000))
    runs.append(Run(4, Motor(3), -1, motion.time_of_step(1), 400_000, None, motion))
    return runs


def test_after_a_shutdown_mid_move_every_count_is_the_pulses_on_the_lines(
    mcu: tuple[Path, Path],
) -> None:
    """The firmware shuts down (here asked to): the positions it still keeps are read."""
    port, log = mcu
    robot = _robot(port)
    try:
        now = time.monotonic_ns()
        runs = _ramps_and_runs(now)
        done = robot.execute([RunStarted(r) for r in runs], now)
        _drive(robot, 0.15, done)
        robot._send("emergency_stop")
        with pytest.raises(RobotError, match="Command request"):
            _drive(robot, 0.2, done)
        done += robot.halt()
        ends = {d.run_id: (d.steps, d.error_bound) for d in done}
        for n, run in enumerate(runs):
            assert ends[run.run_id] == (len(_edges(log, n)), 0), n
        robot.reinit()  # restarts the firmware, as after any shutdown
        assert robot.connector.restarts == 1
    finally:
        robot.close()


def test_a_killed_firmware_leaves_every_count_within_its_bound(tmp_path: Path) -> None:
    elf = firmware()
    shim = build(tmp_path)
    with firmware_process(elf, shim, tmp_path) as (port, log, process):
        robot = _robot(port)
        try:
            now = time.monotonic_ns()
            runs = _ramps_and_runs(now)
            done = robot.execute([RunStarted(r) for r in runs], now)
            _drive(robot, 0.3, done)
            process.kill()
            process.wait(5)
            with pytest.raises(RobotError):
                _drive(robot, 2.0, done)
            done += robot.halt()
            for n, run in enumerate(runs):
                (ended,) = [d for d in done if d.run_id == run.run_id]
                made = len(_edges(log, n))
                assert ended.error_bound is not None, n
                assert abs(ended.steps - made) <= ended.error_bound, (n, ended, made)
        finally:
            robot.close()
