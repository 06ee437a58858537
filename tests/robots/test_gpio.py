"""The GPIO driver against a recording fake of the gpiod API (tests/robots/fake_gpiod.py).

Exact coil and pulse sequences, their due times through the step clock in
virtual time, start-up validation, faults and recovery.
"""

from __future__ import annotations

import errno
import os
import sys
from typing import Any

import pytest
from halfstep.realtime.dispatcher import StepDispatcher

from halfstep.config import parse_config
from halfstep.errors import ConfigError
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots import Robot, RobotError, make_robot
from halfstep.robots.gpio import (
    FULL_STEP_PHASES,
    HALF_STEP_PHASES,
    GpioRobot,
    GpioSettings,
    NotWired,
    StepDir,
    Uln2003,
)

from .contract import RobotContract
from .fake_gpiod import FakeGpiod, Write

MS = 1_000_000
COILS = {m: (4 * m, 4 * m + 1, 4 * m + 2, 4 * m + 3) for m in range(5)}
PLIER_STEP, PLIER_DIR, PLIER_ENABLE = 40, 41, 42


def uln_settings(release: bool = True) -> GpioSettings:
    drivers: list[Any] = [Uln2003(COILS[m]) for m in range(5)]
    drivers.append(Uln2003((20, 21, 22, 23), mode="full"))
    return GpioSettings(release_when_idle=release, drivers=tuple(drivers))


def mixed_settings(release: bool = True, **stepdir: Any) -> GpioSettings:
    drivers: list[Any] = [Uln2003(COILS[m]) for m in range(5)]
    drivers.append(StepDir(PLIER_STEP, PLIER_DIR, PLIER_ENABLE, **stepdir))
    return GpioSettings(release_when_idle=release, drivers=tuple(drivers))


class Clock:
    def __init__(self) -> None:
        self.now = 0

    def __call__(self) -> int:
        return self.now


def robot_on(fake: FakeGpiod, settings: GpioSettings) -> GpioRobot:
    return GpioRobot(
        settings, gpiod_module=fake, wait_ns=lambda ns: None, list_chips=lambda: list(fake.chips)
    )


def coil_writes(fake: FakeGpiod, motor: int) -> list[tuple[int, ...]]:
    offsets = COILS[motor]
    return [
        tuple(w.values[o] for o in offsets) for w in fake.writes if set(w.values) == set(offsets)
    ]


class TestGpioContract(RobotContract):
    def make_robot(self) -> Robot:
        return robot_on(FakeGpiod(), mixed_settings())


# -- waveforms ------------------------------------------------------------------


def test_half_step_sequence_forward_and_back() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, uln_settings())
    robot.open()
    for k in range(9):
        robot.step(Motor.BASE, 1, k)
    for k in range(3):
        robot.step(Motor.BASE, -1, k)
    expected = [HALF_STEP_PHASES[i % 8] for i in range(1, 10)]
    expected += [HALF_STEP_PHASES[0], HALF_STEP_PHASES[7], HALF_STEP_PHASES[6]]
    assert coil_writes(fake, 0) == expected
    assert fake.levels(COILS[0]) == HALF_STEP_PHASES[6]


def test_each_step_writes_all_four_lines_in_one_call() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, uln_settings())
    robot.open()
    robot.step(Motor.WRIST, -1, 0)
    assert fake.writes == [Write(0, dict(zip(COILS[3], HALF_STEP_PHASES[7], strict=True)))]


def test_plier_defaults_to_full_steps() -> None:
    config = parse_config(
        {
            "robot": "gpio",
            "motor": {
                str(m): {"driver": {"kind": "uln2003", "pins": list(range(4 * m, 4 * m + 4))}}
                for m in range(6)
            },
        }
    )
    assert config.gpio is not None
    modes = [d.mode for d in config.gpio.drivers if isinstance(d, Uln2003)]
    assert modes == ["half"] * 5 + ["full"]
    fake = FakeGpiod()
    robot = robot_on(fake, config.gpio)
    robot.open()
    for k in range(5):
        robot.step(Motor.PLIER, 1, k)
    plier = (20, 21, 22, 23)
    written = [tuple(w.values[o] for o in plier) for w in fake.writes]
    assert written == [FULL_STEP_PHASES[i % 4] for i in range(1, 6)]


def test_stepdir_pulse_sequence_and_direction_changes() -> None:
    fake = FakeGpiod()
    waits: list[int] = []
    robot = GpioRobot(
        mixed_settings(pulse_us=7),
        gpiod_module=fake,
        wait_ns=waits.append,
        list_chips=lambda: list(fake.chips),
    )
    robot.open()
    robot.step(Motor.PLIER, 1, 0)
    robot.step(Motor.PLIER, 1, 1)
    robot.step(Motor.PLIER, -1, 2)
    assert [w.values for w in fake.writes] == [
        {PLIER_DIR: 1, PLIER_ENABLE: 1},
        {PLIER_STEP: 1},
        {PLIER_STEP: 0},
        {PLIER_STEP: 1},
        {PLIER_STEP: 0},
        {PLIER_DIR: 0},
        {PLIER_STEP: 1},
        {PLIER_STEP: 0},
    ]
    assert waits == [7000, 7000, 7000]


def test_stepdir_invert_flags_are_active_low_lines() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, mixed_settings(invert_step=True, invert_dir=True, invert_enable=False))
    robot.open()
    (request,) = fake.live_requests
    assert request.config[PLIER_STEP].active_low is True
    assert request.config[PLIER_DIR].active_low is True
    assert request.config[PLIER_ENABLE].active_low is False
    # Idle and inverted: STEP and DIR sit high.
    assert fake.levels((PLIER_STEP, PLIER_DIR, PLIER_ENABLE)) == (1, 1, 0)
    robot.step(Motor.PLIER, 1, 0)
    assert fake.levels((PLIER_STEP, PLIER_DIR, PLIER_ENABLE)) == (1, 0, 1)


def test_every_line_is_an_output_requested_once_and_inactive() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, mixed_settings())
    robot.open()
    (request,) = fake.live_requests
    offsets = {o for m in range(5) for o in COILS[m]} | {PLIER_STEP, PLIER_DIR, PLIER_ENABLE}
    assert set(request.config) == offsets
    assert {s.direction for s in request.config.values()} == {fake.line.Direction.OUTPUT}
    assert request.consumer == "halfstep"
    robot.close()
    assert fake.live_requests == []


# -- through the step clock, in virtual time --------------------------------------


def run_until_idle(dispatcher: StepDispatcher, clock: Clock) -> None:
    while (wake := dispatcher.next_wake_ns()) is not None:
        clock.now = wake
        dispatcher.poll(wake)


def test_writes_happen_at_their_due_times() -> None:
    clock = Clock()
    fake = FakeGpiod(clock)
    robot = robot_on(fake, mixed_settings())
    robot.open()
    dispatcher = StepDispatcher(parse_config({}).arm, robot, 0)
    assert dispatcher.command("C!W!0,R,H,3,1|1,L,H,2,2", 0).__class__.__name__ == "Ok"
    run_until_idle(dispatcher, clock)
    base = [(w.t_ns, tuple(w.values[o] for o in COILS[0])) for w in fake.writes if 0 in w.values]
    shoulder = [
        (w.t_ns, tuple(w.values[o] for o in COILS[1])) for w in fake.writes if 4 in w.values
    ]
    # Steps at t0 + k * interval; then the coils are released when idle.
    assert base == [
        (1 * MS, HALF_STEP_PHASES[1]),
        (2 * MS, HALF_STEP_PHASES[2]),
        (3 * MS, HALF_STEP_PHASES[3]),
        (3 * MS, (0, 0, 0, 0)),
    ]
    assert shoulder == [
        (2 * MS, HALF_STEP_PHASES[7]),
        (4 * MS, HALF_STEP_PHASES[6]),
        (4 * MS, (0, 0, 0, 0)),
    ]
    assert dispatcher.engine.counters()[:2] == (3, -2)


def test_coils_held_when_release_when_idle_is_false() -> None:
    clock = Clock()
    fake = FakeGpiod(clock)
    robot = robot_on(fake, uln_settings(release=False))
    robot.open()
    dispatcher = StepDispatcher(parse_config({}).arm, robot, 0)
    dispatcher.command("C!W!2,R,H,2,1", 0)
    run_until_idle(dispatcher, clock)
    assert coil_writes(fake, 2) == [HALF_STEP_PHASES[1], HALF_STEP_PHASES[2]]
    robot.stop()
    assert fake.levels(COILS[2]) == HALF_STEP_PHASES[2]
    robot.close()  # close always de-energises
    assert fake.levels(COILS[2]) == (0, 0, 0, 0)


def test_stepdir_enable_released_when_idle() -> None:
    clock = Clock()
    fake = FakeGpiod(clock)
    robot = robot_on(fake, mixed_settings())
    robot.open()
    dispatcher = StepDispatcher(parse_config({}).arm, robot, 0)
    dispatcher.command("C!W!5,R,H,1,1", 0)
    run_until_idle(dispatcher, clock)
    assert [(w.t_ns, w.values) for w in fake.writes] == [
        (MS, {PLIER_DIR: 1, PLIER_ENABLE: 1}),
        (MS, {PLIER_STEP: 1}),
        (MS, {PLIER_STEP: 0}),
        (MS, {PLIER_ENABLE: 0}),
    ]


# -- start-up validation -------------------------------------------------------------


def test_pin_used_twice_is_a_config_error_naming_motor_and_pin() -> None:
    data = {
        "robot": "gpio",
        "motor": {
            str(m): {"driver": {"kind": "uln2003", "pins": list(range(4 * m, 4 * m + 4))}}
            for m in range(6)
        },
    }
    data["motor"]["5"]["driver"]["pins"] = [20, 21, 22, 3]  # 3 is motor 0's IN4
    with pytest.raises(ConfigError) as caught:
        parse_config(data, "arm.toml")
    assert str(caught.value) == (
        "arm.toml: motor.5.driver: pin 3 (motor 5 IN4) is already used by motor 0 IN4"
    )


def test_name_and_offset_of_the_same_line_are_caught_at_open() -> None:
    fake = FakeGpiod()
    fake.chips["/dev/gpiochip0"].names["GPIO0"] = 0
    drivers = list(uln_settings().drivers)
    drivers[4] = Uln2003(("GPIO0", 17, 18, 19))
    robot = robot_on(fake, GpioSettings(drivers=tuple(drivers)))
    with pytest.raises(RobotError) as caught:
        robot.open()
    assert str(caught.value) == (
        "gpio: line 0 is used twice: motor 0 IN1 (pin 0) and motor 4 IN1 (pin 'GPIO0')"
    )
    assert fake.live_requests == []


def test_missing_chip() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, GpioSettings(chip="/dev/gpiochip9", drivers=uln_settings().drivers))
    with pytest.raises(RobotError, match=r"cannot open chip /dev/gpiochip9: no such file"):
        robot.open()


def test_chip_by_label_and_unknown_label() -> None:
    fake = FakeGpiod()
    fake.add_chip("/dev/gpiochip4", "gpiochip4", "pinctrl-rp1")
    robot = robot_on(fake, GpioSettings(chip="pinctrl-rp1", drivers=uln_settings().drivers))
    robot.open()
    assert fake.requests[0]._state.path == "/dev/gpiochip4"
    robot.close()
    lost = robot_on(fake, GpioSettings(chip="pinctrl-bcm", drivers=uln_settings().drivers))
    with pytest.raises(RobotError) as caught:
        lost.open()
    assert str(caught.value) == (
        "gpio: no chip called 'pinctrl-bcm'; chips here: "
        "/dev/gpiochip0 (pinctrl-fake), /dev/gpiochip4 (pinctrl-rp1)"
    )


def test_line_out_of_range_names_motor_and_pin() -> None:
    fake = FakeGpiod()
    drivers = list(uln_settings().drivers)
    drivers[2] = Uln2003((8, 9, 10, 99))
    robot = robot_on(fake, GpioSettings(drivers=tuple(drivers)))
    with pytest.raises(RobotError) as caught:
        robot.open()
    assert str(caught.value).startswith("gpio: motor 2 IN4 (pin 99): no such line on this chip")
    assert fake.live_requests == []


def test_busy_line_names_motor_pin_and_user() -> None:
    fake = FakeGpiod()
    fake.chips["/dev/gpiochip0"].busy[9] = "pigpiod"
    robot = robot_on(fake, uln_settings())
    with pytest.raises(RobotError) as caught:
        robot.open()
    assert str(caught.value) == "gpio: line 9 (motor 2 IN2) is busy: used by 'pigpiod'"
    assert fake.live_requests == []


@pytest.mark.parametrize(
    ("driver", "message"),
    [
        (
            {"kind": "l298"},
            "motor.0.driver.kind: must be one of uln2003, stepdir, none, got 'l298'",
        ),
        ({"kind": "uln2003", "pins": [1, 2, 3]}, "motor.0.driver.pins: must be a list of 4 pins"),
        ({"kind": "uln2003", "pins": [1, 2, 3, 4], "mode": "micro"}, "motor.0.driver.mode"),
        ({"kind": "stepdir", "step": 1}, "motor.0.driver.dir: missing"),
        ({"kind": "stepdir", "step": 1, "dir": 2, "pulse_us": 0}, "motor.0.driver.pulse_us"),
        ({"kind": "stepdir", "step": 1, "dir": True}, "motor.0.driver.dir: must be a line offset"),
        ({"kind": "uln2003", "pins": [1, 2, 3, 4], "speed": 3}, "motor.0.driver.speed: unknown"),
    ],
)
def test_bad_driver_tables(driver: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse_config({"motor": {"0": {"driver": driver}}}, "arm.toml")
    assert str(caught.value).startswith("arm.toml: ")
    assert message in str(caught.value)


def test_gpio_robot_needs_every_motor_described() -> None:
    data = {"robot": "gpio", "motor": {"0": {"driver": {"kind": "none"}}}}
    with pytest.raises(ConfigError) as caught:
        parse_config(data, "arm.toml")
    assert "missing: 1, 2, 3, 4, 5" in str(caught.value)
    assert 'kind = "none"' in str(caught.value)


def test_not_wired_motors_count_but_write_nothing() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, GpioSettings(drivers=tuple(NotWired() for _ in MOTORS)))
    robot.open()
    robot.step(Motor.HAND, 1, 0)
    assert fake.writes == []
    assert fake.requests == []


def test_without_the_extra_a_clear_message(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gpiod", None)  # import gpiod raises ImportError
    robot = GpioRobot(uln_settings(), list_chips=lambda: ["/dev/gpiochip0"])
    with pytest.raises(RobotError) as caught:
        robot.open()
    assert str(caught.value) == (
        "the gpio robot needs the gpiod package: pip install 'halfstep[gpio]'"
    )


def test_registry_builds_the_gpio_robot_only_with_its_settings() -> None:
    assert isinstance(make_robot("gpio", gpio=uln_settings()), GpioRobot)
    with pytest.raises(RobotError, match=r"\[gpio\] and \[motor.N.driver\]"):
        make_robot("gpio")


# -- faults and recovery ---------------------------------------------------------------


def test_a_failed_write_stops_everything_and_r_recovers() -> None:
    clock = Clock()
    fake = FakeGpiod(clock)
    robot = robot_on(fake, uln_settings())
    robot.open()
    dispatcher = StepDispatcher(parse_config({}).arm, robot, 0)
    dispatcher.command("C!W!0,R,U,0,1|1,R,U,0,1", 0)
    clock.now = 2 * MS
    dispatcher.poll(clock.now)
    fake.fail_writes = OSError(errno.EIO, "Input/output error")
    clock.now = 3 * MS
    dispatcher.poll(clock.now)
    assert dispatcher.fault == "motor 0: gpio: write failed: input/output error"
    assert dispatcher.engine.idle  # every motor stopped, the chain emptied
    assert dispatcher.next_wake_ns() is None
    reply = dispatcher.command("C!W!2,R,H,5,1", 4 * MS)
    assert reply.__class__.__name__ == "Error"
    assert "robot fault: motor 0: gpio: write failed" in getattr(reply, "message", "")
    # R!! while the line is still broken: the lines are requested again, the
    # release fails quietly, and the fault is reported again at the next step.
    fake.fail_writes = None
    assert dispatcher.command("R!!", 5 * MS).__class__.__name__ == "Ok"
    assert dispatcher.fault is None
    assert len(fake.requests) == 2 and fake.requests[0].released
    assert len(fake.live_requests) == 1
    assert dispatcher.command("C!W!2,R,H,1,1", 6 * MS).__class__.__name__ == "Ok"


def test_reinit_failure_is_an_err_with_the_reason() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, uln_settings())
    robot.open()
    dispatcher = StepDispatcher(parse_config({}).arm, robot, 0)
    # Another program grabs a line while ours are released for the re-init.
    fake.chips["/dev/gpiochip0"].busy[0] = "other"
    reply = dispatcher.command("R!!", 0)
    assert getattr(reply, "message", "") == (
        "re-init failed: gpio: line 0 (motor 0 IN1) is busy: used by 'other'"
    )
    assert dispatcher.fault is not None
    del fake.chips["/dev/gpiochip0"].busy[0]
    assert dispatcher.command("R!!", 1).__class__.__name__ == "Ok"


def test_reinit_resets_the_phase() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, uln_settings())
    robot.open()
    robot.step(Motor.BASE, 1, 0)
    robot.step(Motor.BASE, 1, 1)
    robot.reinit()
    robot.step(Motor.BASE, 1, 2)
    assert coil_writes(fake, 0) == [
        HALF_STEP_PHASES[1],
        HALF_STEP_PHASES[2],
        (0, 0, 0, 0),  # de-energised first
        HALF_STEP_PHASES[1],  # phase back to the start
    ]


# -- the kernel's own simulator, where there is one -------------------------------------

GPIO_SIM = "/sys/kernel/config/gpio-sim"


@pytest.mark.skipif(
    not os.path.isdir(GPIO_SIM),
    reason=f"this kernel offers no gpio-sim chip ({GPIO_SIM} is absent: needs "
    "CONFIG_GPIO_SIM and configfs mounted)",
)
def test_against_a_gpio_sim_chip() -> None:  # pragma: no cover - needs the kernel module
    import gpiod

    chips = [p for p in sorted(os.listdir("/dev")) if p.startswith("gpiochip")]
    sim = [f"/dev/{c}" for c in chips if "gpio-sim" in gpiod.Chip(f"/dev/{c}").get_info().label]
    if not sim:
        pytest.skip("gpio-sim is available but no simulated chip is configured")
    robot = GpioRobot(uln_settings(), list_chips=lambda: sim)
    robot.open()
    robot.step(Motor.BASE, 1, 0)
    robot.close()


@pytest.mark.parametrize("name", ["gpio-uln2003.toml", "gpio-stepdir.toml"])
def test_example_configurations_load_and_open(name: str) -> None:
    from pathlib import Path

    from halfstep.config import load_config

    path = Path(__file__).resolve().parents[2] / "examples" / name
    config = load_config(path)
    assert config.robot == "gpio" and config.gpio is not None
    fake = FakeGpiod()
    fake.add_chip("/dev/gpiochip4", "gpiochip4", "pinctrl-rp1")
    robot = GpioRobot(
        config.gpio, gpiod_module=fake, wait_ns=lambda ns: None, list_chips=lambda: list(fake.chips)
    )
    robot.open()
    robot.step(Motor.BASE, 1, 0)
    robot.close()
    assert fake.live_requests == []
