"""``[klipper]`` in the configuration file (src/halfstep/config/klipper.py)."""

from __future__ import annotations

from decimal import Decimal
from pathlib import Path
from typing import Any

import pytest

from halfstep.config import load_config, parse_config
from halfstep.config.klipper import KlipperEndstop
from halfstep.errors import ConfigError
from halfstep.protocol.model import Motor

EXAMPLE = Path(__file__).parents[2] / "examples" / "klipper-ramps.toml"


def _config(**klipper: Any) -> dict[str, Any]:
    table = {"serial": "/dev/ttyACM0", **klipper}
    return {"robot": "klipper", "klipper": table}


def test_the_example_loads() -> None:
    config = load_config(EXAMPLE)
    assert config.robot == "klipper"
    assert config.klipper is not None
    assert [m for m, _ in config.klipper.motors] == list(Motor)
    motor = config.klipper.motor(Motor.SHOULDER)
    assert motor is not None
    assert (motor.step_pin, motor.dir_pin, motor.enable_pin) == ("PF6", "PF7", "PF2")
    assert motor.invert_dir
    assert motor.invert_enable


def test_defaults() -> None:
    config = parse_config(_config(motor={"2": {"step_pin": "PA0", "dir_pin": "PA1"}}))
    settings = config.klipper
    assert settings is not None
    assert settings.baud == 250_000
    assert settings.lead_ns == 5_000_000
    assert settings.queue_ns == 250_000_000
    assert settings.deadman_ns == 500_000_000
    assert settings.max_error_ns == 1000
    motor = settings.motor(Motor.ELBOW)
    assert motor is not None
    assert motor.step_pulse_ns == 2000
    assert motor.enable_pin is None
    assert settings.motor(Motor.BASE) is None  # not wired: counted only


def test_numbers_in_decimals() -> None:
    config = parse_config(
        _config(lead_ms=Decimal("2.5"), max_error_us=Decimal("0.25"), queue_ms=100, deadman_ms=100)
    )
    assert config.klipper is not None
    assert config.klipper.lead_ns == 2_500_000
    assert config.klipper.max_error_ns == 250


@pytest.mark.parametrize(
    ("data", "says"),
    [
        ({"robot": "klipper"}, "needs a [klipper] table with serial ="),
        ({"klipper": {}}, "klipper.serial: missing (the MCU's serial port, e.g. \"/dev/serial/"),
        (_config(serial=""), "klipper.serial: must be the MCU's serial port, e.g. \"/dev/"),
        (_config(speed=3), "klipper.speed: unknown key; known keys are serial"),
        (_config(baud=True), "klipper.baud: must be a whole number"),
        (_config(lead_ms=0), "klipper.lead_ms: must be between 1 and 1000"),
        (_config(queue_ms=Decimal("nan")), "klipper.queue_ms: must be a finite number, got NaN"),
        (_config(max_step_rate=0), "klipper.max_step_rate: must be between 1 and 10000000, got 0"),
        (_config(queue_ms=300, deadman_ms=200), "deadman_ms: must be at least queue_ms"),
        (_config(motor={"7": {}}), "klipper.motor.7: no such motor; motors are 0 to 5"),
        (_config(motor={"0": {"dir_pin": "PA1"}}), "klipper.motor.0.step_pin: missing"),
        (_config(motor={"0": {"step_pin": 3, "dir_pin": "PA1"}}), "must be the MCU's pin name"),
        (
            _config(motor={"0": {"step_pin": "PA0", "dir_pin": "PA0"}}),
            "klipper.motor.0: a pin is used twice",
        ),
        (
            _config(
                motor={
                    "0": {"step_pin": "PA0", "dir_pin": "PA1"},
                    "1": {"step_pin": "PA2", "dir_pin": "PA0"},
                }
            ),
            "klipper.motor.1: pin 'PA0' is already used by motor 0",
        ),
        (
            _config(motor={"0": {"step_pin": "PA0", "dir_pin": "PA1", "invert_dir": "yes"}}),
            "invert_dir: must be true or false",
        ),
        (
            _config(motor={"0": {"step_pin": "PA0", "dir_pin": "PA1", "step_pulse_us": 500}}),
            "step_pulse_us: must be between 0 and 100",
        ),
    ],
)
def test_mistakes_name_the_key(data: dict[str, Any], says: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse_config(data, "arm.toml")
    assert says in str(caught.value)
    assert str(caught.value).startswith("arm.toml: ")


def test_a_klipper_table_is_allowed_with_another_robot() -> None:
    config = parse_config({"robot": "sim", "klipper": {"serial": "/dev/x"}})
    assert config.klipper is not None
    assert config.robot == "sim"


def test_max_error_us_has_a_default_per_kind_of_run_and_one_value_sets_both() -> None:
    config = parse_config(_config())
    assert config.klipper is not None
    assert (config.klipper.max_error_ns, config.klipper.ramp_error_ns) == (1000, 25_000)
    config = parse_config(_config(max_error_us=Decimal("7.5")))
    assert config.klipper is not None
    assert (config.klipper.max_error_ns, config.klipper.ramp_error_ns) == (7500, 7500)


@pytest.mark.parametrize(
    ("value", "says"),
    [
        (-1, "klipper.max_error_us: must be between 0 and 1000"),
        (Decimal("inf"), "klipper.max_error_us: must be a finite number"),
        ("25", "klipper.max_error_us: must be a number of microseconds"),
        (1001, "klipper.max_error_us: must be between 0 and 1000"),
    ],
)
def test_max_error_us_is_checked(value: object, says: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse_config(_config(max_error_us=value))
    assert says in str(caught.value)


# -- homing switches on the MCU's pins ([motor.N] endstop) ---------------------------


def _homing(endstop: object, **motor1: Any) -> dict[str, Any]:
    data = _config(motor={"1": {"step_pin": "PA0", "dir_pin": "PA1"}})
    data["motor"] = {"1": {"endstop": endstop, "home": "L", **motor1}}
    return data


@pytest.mark.parametrize(
    ("endstop", "expected"),
    [
        ("PE4", KlipperEndstop("PE4", 0, False)),
        ("^PE4", KlipperEndstop("PE4", 1, False)),
        ("~PE4", KlipperEndstop("PE4", -1, False)),
        ("!PE4", KlipperEndstop("PE4", 0, True)),
        ("^!PE4", KlipperEndstop("PE4", 1, True)),
        ("^!gpiochip0/gpio17", KlipperEndstop("gpiochip0/gpio17", 1, True)),
    ],
)
def test_an_endstop_is_an_mcu_pin_in_klippers_notation(
    endstop: str, expected: KlipperEndstop
) -> None:
    config = parse_config(_homing(endstop))
    assert config.klipper is not None
    wired = config.klipper.motor(Motor(1))
    assert wired is not None
    assert wired.endstop == expected
    assert expected.pin in wired.pins()
    assert expected.pressed_value == (0 if expected.invert else 1)
    assert config.arm.switches == (Motor(1),)


@pytest.mark.parametrize(
    ("endstop", "motor1", "message"),
    [
        ("!^PE4", {}, 'motor.1.endstop: "!^PE4": write the pull first, as Klipper does: "^!PE4"'),
        (" PE4", {}, 'motor.1.endstop: " PE4": no space around the pin name'),
        ("^", {}, 'motor.1.endstop: "^": must be the MCU\'s pin of the switch'),
        (17, {}, "motor.1.endstop: must be the MCU's pin of the switch, in Klipper's notation"),
        ("PA1", {}, "motor.1.endstop: pin 'PA1' is already used by motor 1"),
        ("^PE4", {"endstop_pull": "up"}, "motor.1.endstop_pull: is for the gpio robot"),
        ("PE4", {"endstop_debounce_us": 10}, "motor.1.endstop_debounce_us: is for the gpio"),
    ],
)
def test_endstop_errors(endstop: object, motor1: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse_config(_homing(endstop, **motor1))
    assert str(caught.value).startswith(f"<config>: {message}"), caught.value


def test_an_endstop_on_a_motor_the_mcu_does_not_drive_is_refused() -> None:
    data = _homing("PE4")
    data["motor"]["2"] = {"endstop": "PE5", "home": "R"}
    with pytest.raises(
        ConfigError, match=r"motor\.2\.endstop: motor 2 has no \[klipper\.motor\.2\]"
    ):
        parse_config(data)


def test_two_switches_on_one_pin_are_refused() -> None:
    data = _homing("PE4")
    data["klipper"]["motor"]["2"] = {"step_pin": "PB0", "dir_pin": "PB1"}
    data["motor"]["2"] = {"endstop": "^PE4", "home": "R"}
    with pytest.raises(ConfigError, match="pin 'PE4' is already used by motor 1's endstop"):
        parse_config(data)


def test_sim_positions_with_a_klipper_table_stay_sims() -> None:
    # robot = "sim" with a [klipper] table: the positions are sim's, not pins.
    data = _homing(-1200)
    data["robot"] = "sim"
    config = parse_config(data)
    assert config.klipper is not None and config.klipper.motor(Motor(1)) is not None
    assert config.klipper.motor(Motor(1)).endstop is None  # type: ignore[union-attr]
