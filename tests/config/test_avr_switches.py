"""``[motor.N] endstop`` with ``robot = "avr"``: a pin of the board
(docs/configuration.md 2.4, docs/firmware.md "Homing")."""

from __future__ import annotations

from pathlib import Path

import pytest

from halfstep.config import avr_pins, load_config
from halfstep.config.avr import AvrSettings, AvrSwitch

from .files import config_error, write_config

AVR = 'robot = "avr"\n[avr]\nserial = "/dev/ttyACM0"\n'


def switch(body: str) -> str:
    return f'{AVR}[motor.1]\nhome = "L"\n{body}'


@pytest.mark.parametrize(
    ("endstop", "pin"),
    [("2", "D2"), ('"D2"', "D2"), ('"d2"', "D2"), ('"A0"', "A0"), ('"PE4"', "PE4"), ("69", "D69")],
)
def test_a_pin_as_an_arduino_user_writes_it(tmp_path: Path, endstop: str, pin: str) -> None:
    config = load_config(write_config(tmp_path, switch(f"endstop = {endstop}\n")))
    avr = config.robot_settings["avr"]
    assert isinstance(avr, AvrSettings)
    assert avr.switches[1] == AvrSwitch(pin, pull_up=True, active_high=False)
    assert avr.switches[0] is None


def test_pull_and_level(tmp_path: Path) -> None:
    text = switch('endstop = "D3"\nendstop_pull = "none"\nendstop_active = "high"\n')
    avr = load_config(write_config(tmp_path, text)).robot_settings["avr"]
    assert isinstance(avr, AvrSettings)
    assert avr.switches[1] == AvrSwitch("D3", pull_up=False, active_high=True)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (
            'endstop = "D22"\n',
            'motor.1.endstop: "D22": D22 (PA0) is motor 0\'s IN1 on an Arduino Mega',
        ),
        ('endstop = "PL7"\n', 'motor.1.endstop: "PL7": PL7 is motor 5\'s IN4 on an Arduino Mega'),
        ("endstop = 1\n", "motor.1.endstop: 1: D1 (PE1) is the serial port's on an Arduino Mega"),
        ("endstop = 70\n", "motor.1.endstop: must be an Arduino pin"),
        ('endstop = "PI0"\n', "motor.1.endstop: must be an Arduino pin"),
        ('endstop = "^!PE4"\n', "motor.1.endstop: must be an Arduino pin: its number (2 or"),
        (
            'endstop = "D2"\nendstop_pull = "down"\n',
            "motor.1.endstop_pull: the AVR has no pull-down",
        ),
        (
            'endstop = "D2"\nendstop_debounce_us = 100\n',
            "motor.1.endstop_debounce_us: the AVR firmware reads the switch before each step",
        ),
        (
            'endstop = "D2"\n[motor.2]\nendstop = "PE4"\nhome = "R"\n',
            'motor.2.endstop: "PE4" is already motor 1\'s endstop',
        ),
    ],
)
def test_errors(tmp_path: Path, body: str, message: str) -> None:
    assert config_error(tmp_path, switch(body)).startswith(message)


def test_the_klipper_notation_gets_a_hint(tmp_path: Path) -> None:
    why = config_error(tmp_path, switch('endstop = "^!PE4"\n'))
    assert "write the pull-up and the level as endstop_pull and endstop_active" in why


def test_the_pins_of_both_boards() -> None:
    assert avr_pins.resolve("D2", avr_pins.MEGA) == "PE4"
    assert avr_pins.resolve("D2", avr_pins.UNO) == "PD2"
    assert avr_pins.resolve("A15", avr_pins.MEGA) == "PK7"
    assert avr_pins.resolve("A0", avr_pins.UNO) == "PC0"
    assert avr_pins.resolve("A6", avr_pins.UNO) is None  # analog only on a Nano
    assert avr_pins.refusal("A0", avr_pins.UNO) == "A0 (PC0) is motor 2's IN1 on an Uno or Nano"
    assert avr_pins.refusal("D12", avr_pins.UNO) is None
    assert avr_pins.refusal("D22", avr_pins.UNO) == "an Uno or Nano has no pin D22"
    # every Arduino number of the Mega is a pin of its own
    mega = [avr_pins.resolve(f"D{n}", avr_pins.MEGA) for n in range(70)]
    assert len(set(mega)) == 70 and None not in mega
