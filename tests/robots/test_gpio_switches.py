"""Homing switches on GPIO input lines, against the fake chip
(tests/robots/fake_gpiod.py): the lines requested (input, bias, active
level, debounce, both edges), the step timer cutting a homing run at the
edge, a press shorter than a step, and ``HOME`` through the ``Session``
(decisions.md 9; docs/hardware.md 5)."""

from __future__ import annotations

import dataclasses
import datetime
from typing import Any

import pytest

from halfstep.config import parse_config
from halfstep.config.gpio import GpioSettings, Level, Pull, SwitchInput
from halfstep.engine.outcomes import Held
from halfstep.engine.plan import Run, RunDone, RunStarted
from halfstep.engine.session import Session
from halfstep.errors import ConfigError
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Status
from halfstep.robots import RobotError, StepTimer

from .contract import VirtualClock
from .fake_gpiod import Bias, Direction, Edge, FakeGpiod
from .test_gpio import robot_on, steps_on_the_lines, uln_settings

MS = 1_000_000
SWITCH = 30  # motor 1's switch: line 30


def settings(**switch: Any) -> GpioSettings:
    switches: list[SwitchInput | None] = [None] * 6
    switches[1] = SwitchInput(SWITCH, **switch)
    return dataclasses.replace(uln_settings(), switches=tuple(switches))


class Rig:
    def __init__(self, gpio: GpioSettings) -> None:
        self.clock = VirtualClock()
        self.fake = FakeGpiod(self.clock)
        self.fake.drive(SWITCH, 1)  # released: the pull-up holds it high
        self.settings = gpio
        self.robot = robot_on(self.fake, gpio)
        self.timer = StepTimer(self.robot, work_clock_ns=self.clock)
        self.timer.open()
        self.done: list[RunDone] = []

    def execute(self, changes: list[Any], t_ns: int) -> None:
        self.clock.now = t_ns
        self.done += self.timer.execute(changes, t_ns)

    def poll(self, t_ns: int) -> None:
        self.clock.now = t_ns
        self.done += self.timer.poll(t_ns)

    def position(self, motor: int) -> int:
        made = steps_on_the_lines(self.fake, self.settings)
        return sum(d for m, d, _ in made if m == motor)


def test_the_switch_is_an_input_with_its_bias_level_and_debounce() -> None:
    rig = Rig(settings(pull=Pull.DOWN, active=Level.HIGH, debounce_us=2000))
    inputs = rig.fake.live_requests[-1]
    line = inputs.config[SWITCH]
    assert (line.direction, line.edge_detection, line.bias, line.active_low) == (
        Direction.INPUT,
        Edge.BOTH,
        Bias.PULL_DOWN,
        False,
    )
    assert line.debounce_period == datetime.timedelta(microseconds=2000)
    assert SWITCH not in rig.fake.live_requests[0].config  # not one of the outputs
    default = Rig(settings()).fake.live_requests[-1].config[SWITCH]
    assert (default.bias, default.active_low) == (Bias.PULL_UP, True)


def test_a_homing_run_is_cut_at_the_edge() -> None:
    rig = Rig(settings())
    run = Run(1, Motor(1), -1, MS, MS, None)
    rig.execute([RunStarted(run, to_switch=True)], 0)
    for t in range(1, 8):
        rig.poll(t * MS)
    assert rig.done == []
    rig.fake.drive(SWITCH, 0)  # pressed: pulled to ground
    for t in range(8, 20):
        rig.poll(t * MS)
    # 7 steps before the press; the 8th, due after it, is not made.
    assert rig.done == [RunDone(1, Motor(1), -1, 7, at_switch=True)]
    assert rig.position(1) == -7
    assert rig.timer.next_wake_ns() is None


def test_a_press_shorter_than_a_step_is_not_missed() -> None:
    rig = Rig(settings())
    rig.execute([RunStarted(Run(1, Motor(1), -1, MS, 10 * MS, None), to_switch=True)], 0)
    rig.poll(MS)
    rig.fake.drive(SWITCH, 0)
    rig.fake.drive(SWITCH, 1)  # a bounce, over before the next step
    rig.poll(11 * MS)
    assert rig.done == [RunDone(1, Motor(1), -1, 1, at_switch=True)]


def test_pressed_already_no_step_and_an_ordinary_run_ignores_it() -> None:
    rig = Rig(settings())
    rig.fake.drive(SWITCH, 0)
    rig.execute([RunStarted(Run(1, Motor(1), 1, MS, MS, 5), to_switch=True)], 0)
    assert rig.done == [RunDone(1, Motor(1), 1, 0, at_switch=True)]
    rig.execute([RunStarted(Run(2, Motor(1), 1, 2 * MS, MS, 3))], MS)
    for t in range(2, 8):
        rig.poll(t * MS)
    assert rig.done[-1] == RunDone(2, Motor(1), 1, 3)


def test_reinit_requests_the_switch_again() -> None:
    rig = Rig(settings())
    rig.robot.reinit()
    assert len(rig.fake.live_requests) == 2
    assert SWITCH in rig.fake.live_requests[-1].config
    rig.robot.close()
    assert rig.fake.live_requests == []


def test_home_through_the_session_on_the_fake_chip() -> None:
    rig = Rig(settings())
    arm = parse_config({"motor": {"1": {"endstop": 0, "home": "L", "home_backoff": 4}}}).arm
    session = Session(arm, 0)
    outcome = session.line("HOME 1", 0)
    assert isinstance(outcome, Held)
    t = 0
    answers: dict[int, Any] = {}
    while outcome.ticket not in answers and t < 10_000 * MS:
        rig.execute(session.take_changes(), t)
        rig.poll(t)
        session.driver_done(rig.done)
        rig.done = []
        # The switch is pressed at position -25 and beyond.
        rig.fake.drive(SWITCH, 0 if rig.position(1) <= -25 else 1)
        t += MS // 2
        session.handle_timer(t)
        answers.update(session.take_answers())
    assert answers[outcome.ticket].reply == OK
    reply = session.answer("STATUS", t)
    assert isinstance(reply, Status)
    assert (reply.get("1.homed"), reply.get("1.position")) == ("true", "0")
    assert rig.position(1) == -25  # seek 25, back 4, touch 4 again
    assert int(reply.get("1.counter") or 0) == -25


# -- the configuration ------------------------------------------------------------


def gpio_config(**motor1: Any) -> dict[str, Any]:
    drivers = {str(m): {"driver": {"kind": "none"}} for m in range(6)}
    drivers["0"]["driver"] = {"kind": "uln2003", "pins": [4, 5, 6, 7]}
    drivers["1"].update(motor1)
    return {"robot": "gpio", "motor": drivers}


def test_config_reads_a_switch_line() -> None:
    config = parse_config(
        gpio_config(
            endstop="GPIO17",
            home="L",
            endstop_pull="none",
            endstop_active="high",
            endstop_debounce_us=500,
        )
    )
    gpio = config.gpio
    assert gpio is not None
    assert gpio.switches[1] == SwitchInput("GPIO17", Pull.NONE, Level.HIGH, 500)
    assert gpio.switches[0] is None
    assert config.arm.switches == (Motor(1),)


@pytest.mark.parametrize(
    ("motor1", "message"),
    [
        ({"endstop": 5, "home": "L"}, "motor.1.endstop: pin 5 is already used by motor 0 IN2"),
        ({"endstop": -1200, "home": "L"}, "motor.1.endstop: line offset must be between 0 and"),
        ({"endstop": 17, "home": "L", "endstop_pull": "sideways"}, "motor.1.endstop_pull: must be"),
        ({"endstop": 17, "home": "L", "endstop_debounce_us": -1}, "motor.1.endstop_debounce_us"),
    ],
)
def test_config_errors(motor1: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_config(gpio_config(**motor1))


def test_a_gpio_switch_option_is_checked_with_sim_too() -> None:
    with pytest.raises(ConfigError, match=r"motor\.1\.endstop_active: must be one of low, high"):
        parse_config({"motor": {"1": {"endstop": 3, "home": "R", "endstop_active": "up"}}})


def test_the_switch_line_read_fails_cleanly() -> None:
    rig = Rig(settings())
    inputs = rig.fake.live_requests[-1]

    def broken(offset: int) -> object:
        raise OSError(5, "Input/output error")

    inputs.get_value = broken  # type: ignore[method-assign]
    with pytest.raises(RobotError, match="gpio: reading motor 1's switch failed: input/output"):
        rig.robot.switch_pressed(Motor(1))
