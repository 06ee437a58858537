"""The GPIO driver's batches: several motors' steps in one request write (BatchDriver).

Against the recording fake of the gpiod API (tests/robots/fake_gpiod.py),
whose ``set_values`` takes any subset of the request's lines in one call, as
libgpiod's does. Exact write sequences in virtual time, and (hypothesis) the
same lines as one ``step`` after another.
"""

from __future__ import annotations

import errno
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine.plan import Run, RunStarted
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots import RobotError, StepTimer
from halfstep.robots.base import BatchDriver
from halfstep.robots.gpio import HALF_STEP_PHASES, GpioRobot, GpioSettings, StepDir, Uln2003

from .contract import MS, VirtualClock
from .fake_gpiod import FakeGpiod
from .test_gpio import (
    COILS,
    PLIER_DIR,
    PLIER_ENABLE,
    PLIER_STEP,
    mixed_settings,
    robot_on,
    steps_on_the_lines,
)


def coils(motors: range, phase: int) -> dict[int, int]:
    return {
        o: bit for m in motors for o, bit in zip(COILS[m], HALF_STEP_PHASES[phase % 8], strict=True)
    }


def two_stepdir_settings() -> GpioSettings:
    """Motors 0-3 on ULN2003 boards; 4 on STEP/DIR 30/31 (no ENABLE, 3 us
    pulses), 5 on STEP/DIR/ENABLE 40/41/42 (7 us pulses)."""
    drivers: list[Any] = [Uln2003(COILS[m]) for m in range(4)]
    drivers.append(StepDir(30, 31, None, pulse_us=3))
    drivers.append(StepDir(40, 41, 42, pulse_us=7))
    return GpioSettings(drivers=tuple(drivers))


def test_the_gpio_robot_is_a_batch_driver() -> None:
    assert isinstance(robot_on(FakeGpiod(), mixed_settings()), BatchDriver)


def test_six_motors_due_together_are_one_write_then_the_pulse() -> None:
    clock = VirtualClock()
    fake = FakeGpiod(clock)
    waits: list[int] = []
    robot = GpioRobot(
        mixed_settings(release=False, pulse_us=5),
        gpiod_module=fake,
        wait_ns=waits.append,
        list_chips=lambda: list(fake.chips),
    )
    timer = StepTimer(robot, work_clock_ns=clock)
    timer.open()
    runs = [Run(m + 1, motor, 1, MS, MS, 2) for m, motor in enumerate(MOTORS)]
    timer.execute([RunStarted(r) for r in runs], 0)
    while (wake := timer.next_wake_ns()) is not None and wake <= 2 * MS:
        clock.now = wake
        timer.poll(wake)
    assert [(w.t_ns, w.values) for w in fake.writes] == [
        # The first step: every coil and the plier's DIR and ENABLE in one
        # write; its STEP edge after them, then back low after the pulse.
        (MS, {**coils(range(5), 1), PLIER_DIR: 1, PLIER_ENABLE: 1}),
        (MS, {PLIER_STEP: 1}),
        (MS, {PLIER_STEP: 0}),
        # DIR and ENABLE as they were: the edge goes with the coils.
        (2 * MS, {**coils(range(5), 2), PLIER_STEP: 1}),
        (2 * MS, {PLIER_STEP: 0}),
    ]
    assert waits == [5000, 5000]  # the pulse width, once a batch
    assert steps_on_the_lines(fake, mixed_settings(release=False)) == [
        (motor, 1, t) for t in (MS, 2 * MS) for motor in MOTORS
    ]


def test_a_batch_sets_each_stepdir_motors_dir_before_its_edge_and_keeps_the_longest_pulse() -> None:
    fake = FakeGpiod()
    waits: list[int] = []
    robot = GpioRobot(
        two_stepdir_settings(),
        gpiod_module=fake,
        wait_ns=waits.append,
        list_chips=lambda: list(fake.chips),
    )
    robot.open()
    robot.step_batch([(Motor.HAND, 1, 0), (Motor.PLIER, 1, 0)])
    robot.step_batch([(Motor.HAND, 1, 1), (Motor.PLIER, -1, 1), (Motor.BASE, -1, 1)])
    robot.step_batch([(Motor.HAND, -1, 2)])
    assert [w.values for w in fake.writes] == [
        {31: 1, 41: 1, 42: 1},  # both DIRs (and the plier's ENABLE)
        {30: 1, 40: 1},  # then both edges
        {30: 0, 40: 0},  # after the longer pulse
        # The hand keeps its direction: its edge goes first, with the coils
        # and the plier's DIR; the plier's edge follows its DIR.
        {30: 1, 41: 0, **dict(zip(COILS[0], HALF_STEP_PHASES[7], strict=True))},
        {40: 1},
        {30: 0, 40: 0},
        {31: 0},
        {30: 1},
        {30: 0},
    ]
    assert waits == [7000, 7000, 3000]


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(("batch", "told", "stale hint", "other hint", "idle")),
            st.lists(
                st.tuples(st.sampled_from(MOTORS), st.sampled_from((1, -1))),
                min_size=1,
                max_size=6,
                unique_by=lambda s: s[0],
            ),
        ),
        min_size=1,
        max_size=30,
    )
)
def test_batches_make_the_lines_one_step_after_another_makes(
    script: list[tuple[str, list[tuple[Motor, int]]]],
) -> None:
    settings_ = two_stepdir_settings()
    batched_fake, single_fake = FakeGpiod(), FakeGpiod()
    batched, single = robot_on(batched_fake, settings_), robot_on(single_fake, settings_)
    batched.open()
    single.open()
    for kind, steps in script:
        told = [(motor, direction, 0) for motor, direction in steps]
        if kind == "idle":
            for motor, _ in steps:
                batched.idle(motor)
                single.idle(motor)
            continue
        if kind == "told":
            batched.prepare_batch(told)  # the very list: only written
        elif kind == "stale hint":
            batched.prepare_batch(told)
            batched.step(steps[0][0], steps[0][1], 0)  # forgets the hint
            single.step(steps[0][0], steps[0][1], 0)
        elif kind == "other hint":
            batched.prepare_batch([(m, -d, 0) for m, d, _ in told])  # not this list: chosen again
        batched.step_batch(told)
        for motor, direction in steps:
            single.step(motor, direction, 0)
    levels = batched_fake.chips["/dev/gpiochip0"].levels
    assert levels == single_fake.chips["/dev/gpiochip0"].levels

    def directions(fake: FakeGpiod) -> dict[Motor, list[int]]:
        made = steps_on_the_lines(fake, settings_)
        return {motor: [d for m, d, _ in made if m is motor] for motor in MOTORS}

    assert directions(batched_fake) == directions(single_fake)
    assert len(batched_fake.writes) <= len(single_fake.writes)


def test_refresh_writes_the_lines_as_they_are_and_changes_none() -> None:
    """``refresh`` (the step process's warm-up before a wake-up): one write
    of the motors' lines at the values they have: a coil motor's phase, or
    its coils off once released (or before its first step); a STEP/DIR
    motor's STEP low, its DIR and ENABLE left alone. Closed: no write."""
    fake = FakeGpiod()
    robot = robot_on(fake, mixed_settings(release=True))
    robot.refresh([Motor.BASE])
    assert fake.writes == []
    robot.open()
    off = dict.fromkeys(COILS[0], 0)
    robot.refresh([Motor.BASE, Motor.PLIER])
    robot.step(Motor.BASE, 1, MS)
    robot.step(Motor.PLIER, -1, MS)
    before = len(fake.writes)
    robot.refresh([Motor.BASE, Motor.PLIER])
    robot.refresh([Motor.ELBOW])
    robot.idle(Motor.BASE)
    robot.refresh([Motor.BASE])
    values = [w.values for w in fake.writes]
    assert values[0] == {**off, PLIER_STEP: 0}
    assert values[before] == {**coils(range(1), 1), PLIER_STEP: 0}
    assert values[before + 1] == dict.fromkeys(COILS[2], 0)
    assert values[-2:] == [off, off]  # the release, then the refresh of it
    made = steps_on_the_lines(fake, mixed_settings())
    assert [(motor, direction) for motor, direction, _ in made] == [
        (Motor.BASE, 1),
        (Motor.PLIER, -1),
    ]


def test_a_batch_told_ahead_is_written_the_same_after_a_refresh() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, two_stepdir_settings())
    robot.open()
    steps = [(Motor.BASE, 1, MS), (Motor.HAND, 1, MS), (Motor.PLIER, -1, MS)]
    robot.prepare_batch(steps)
    robot.refresh([motor for motor, _, _ in steps])
    refreshed = len(fake.writes)
    robot.step_batch(steps)
    other = FakeGpiod()
    plain = robot_on(other, two_stepdir_settings())
    plain.open()
    plain.step_batch(steps)
    assert [w.values for w in fake.writes[refreshed:]] == [w.values for w in other.writes]


def test_a_refresh_that_fails_is_a_robot_error() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, mixed_settings())
    robot.open()
    fake.fail_writes = OSError(errno.EIO, "Input/output error")
    with pytest.raises(RobotError, match="gpio: write failed: input/output error"):
        robot.refresh([Motor.BASE])
