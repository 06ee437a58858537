"""``[motor.N] endstop``, ``home``, ``home_period``, ``home_backoff``,
``home_travel`` and ``[homing]`` (docs/configuration.md 2.3)."""

from __future__ import annotations

from decimal import Decimal
from pathlib import Path

import pytest

from halfstep.config import load_config
from halfstep.config.sim import SimSettings, SimSwitch
from halfstep.protocol.arm import HomeSpec
from halfstep.protocol.model import Motor

from .files import config_error, write_config


def test_no_switch_by_default() -> None:
    config = load_config(None)
    assert config.arm.switches == ()
    assert all(spec.home is None for spec in config.arm.motors)
    assert config.homing.on_start is False
    assert config.arm.homing_groups() == []


def test_defaults(tmp_path: Path) -> None:
    config = load_config(write_config(tmp_path, '[motor.1]\nendstop = -1200\nhome = "L"\n'))
    assert config.arm[Motor(1)].home == HomeSpec(-1, Decimal(2), 100, None)
    assert config.arm.switches == (Motor(1),)
    sim = config.robot_settings["sim"]
    assert isinstance(sim, SimSettings)
    assert sim.switches[1] == SimSwitch(-1200, -1)
    assert sim.switches[0] is None


def test_every_key(tmp_path: Path) -> None:
    text = (
        '[motor.2]\nendstop = 300\nhome = "R"\nhome_period = 1.5\nhome_backoff = 40\n'
        "home_travel = 5000\nhome_position = 12\n"
    )
    spec = load_config(write_config(tmp_path, text)).arm[Motor(2)]
    assert spec.home == HomeSpec(1, Decimal("1.5"), 40, 5000)
    assert spec.home.touch_period == Decimal(3)
    assert spec.home.touch_travel == 80
    assert spec.home_position == 12


def test_travel_defaults_to_the_range_and_a_back_off(tmp_path: Path) -> None:
    text = '[motor.1]\nendstop = -1200\nhome = "L"\nmin = -1000\nmax = 500\nhome_backoff = 50\n'
    home = load_config(write_config(tmp_path, text)).arm[Motor(1)].home
    assert home is not None
    assert home.travel == 1550


def test_home_order_and_on_start(tmp_path: Path) -> None:
    text = (
        '[motor.0]\nendstop = 1\nhome = "R"\n[motor.1]\nendstop = 2\nhome = "R"\n'
        '[motor.2]\nendstop = 3\nhome = "R"\n'
        "[homing]\nhome_order = [[1, 2], [0]]\non_start = true\n"
    )
    config = load_config(write_config(tmp_path, text))
    assert config.arm.home_order == ((Motor(1), Motor(2)), (Motor(0),))
    assert config.arm.homing_groups() == [(Motor(1), Motor(2)), (Motor(0),)]
    assert config.arm.homing_groups((Motor(0), Motor(2))) == [(Motor(2),), (Motor(0),)]
    assert config.homing.on_start is True


def test_the_default_order_is_by_motor_number(tmp_path: Path) -> None:
    text = '[motor.4]\nendstop = 1\nhome = "R"\n[motor.1]\nendstop = 2\nhome = "R"\n'
    arm = load_config(write_config(tmp_path, text)).arm
    assert arm.homing_groups() == [(Motor(1),), (Motor(4),)]


ONE = '[motor.1]\nendstop = -10\nhome = "L"\n'


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[motor.1]\nendstop = -10\n",
            'motor.1.home: missing (the direction to seek the switch: "L" or "R")',
        ),
        ('[motor.1]\nendstop = -10\nhome = "U"\n', 'motor.1.home: must be one of L, R, got "U"'),
        (
            '[motor.1]\nhome = "L"\n',
            "motor.1.home: needs an endstop (the switch to home on) in this table",
        ),
        ("[motor.1]\nhome_backoff = 5\n", "motor.1.home_backoff: needs an endstop"),
        ('[motor.1]\nendstop = true\nhome = "L"\n', "motor.1.endstop: must be the switch"),
        ('[motor.1]\nendstop = 1.5\nhome = "L"\n', "motor.1.endstop: must be the switch"),
        (
            ONE + "home_period = 0.5\n",
            "motor.1.home_period: must be between 1 and 1000 periods, got 0.5",
        ),
        (
            ONE + "home_backoff = 0\n",
            "motor.1.home_backoff: must be between 1 and 1000000 half-steps",
        ),
        (ONE + "home_travel = 0\n", "motor.1.home_travel: must be between 1 and"),
        (ONE + "[homing]\nhome_order = [[1], [1]]\n", "homing.home_order: names motor 1 twice"),
        (
            ONE + "[homing]\nhome_order = [[1, 2]]\n",
            "homing.home_order: names motor 2, which has no endstop",
        ),
        (ONE + "[homing]\nhome_order = [[7]]\n", "homing.home_order: motors are 0 to 5, got 7"),
        (ONE + "[homing]\nhome_order = [1]\n", "homing.home_order: must be a list of groups"),
        (
            ONE + '[motor.2]\nendstop = 5\nhome = "R"\n[homing]\nhome_order = [[1]]\n',
            "homing.home_order: leaves out motor 2",
        ),
        (ONE + "[homing]\nwhen = 1\n", "homing.when: unknown key"),
        (ONE + "[homing]\non_start = 1\n", "homing.on_start: must be true or false"),
        (
            '[motor.1]\nendstop = "GPIO17"\nhome = "L"\n',
            'motor.1.endstop: "GPIO17" is no endstop the sim robot reads',
        ),
        (
            'robot = "klipper"\n[klipper]\nserial = "/dev/null"\n' + ONE,
            "motor.1.endstop: must be the MCU's pin of the switch, in Klipper's notation",
        ),
        (
            'robot = "avr"\n[avr]\nserial = "/dev/null"\n' + ONE,
            'motor.1.endstop: must be an Arduino pin: its number (2 or "D2"), "A0".."A15", '
            'or the MCU\'s port and bit ("PE4"), got -10',
        ),
    ],
)
def test_errors(tmp_path: Path, text: str, message: str) -> None:
    assert config_error(tmp_path, text).startswith(message)
