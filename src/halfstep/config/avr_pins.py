"""The pins of the boards the AVR firmware runs on, as an Arduino user names them.

``[motor.N] endstop`` with ``robot = "avr"`` is the switch's pin: its Arduino
number (``2``, ``"D2"``, ``"A0"``) or the MCU's port and bit (``"PE4"``, the
notation of the Mega's pinout and of Klipper). Which port an Arduino number
is depends on the board (D2 is PE4 on a Mega, PD2 on an Uno): ``resolve``
says it for the board's MCU, which its firmware names at connection.
Pure data.
"""

from __future__ import annotations

import re

MEGA = "atmega2560"
UNO = "atmega328p"


def _pins(text: str) -> tuple[str, ...]:
    return tuple(text.split())


# Arduino Mega 2560: D0..D69 (A0..A15 are D54..D69).
_MEGA_DIGITAL = _pins(
    "PE0 PE1 PE4 PE5 PG5 PE3 PH3 PH4 PH5 PH6 PB4 PB5 PB6 PB7 PJ1 PJ0 PH1 PH0 PD3 PD2 "
    "PD1 PD0 PA0 PA1 PA2 PA3 PA4 PA5 PA6 PA7 PC7 PC6 PC5 PC4 PC3 PC2 PC1 PC0 PD7 PG2 "
    "PG1 PG0 PL7 PL6 PL5 PL4 PL3 PL2 PL1 PL0 PB3 PB2 PB1 PB0 "
    "PF0 PF1 PF2 PF3 PF4 PF5 PF6 PF7 PK0 PK1 PK2 PK3 PK4 PK5 PK6 PK7"
)
# Uno, Nano: D0..D19 (A0..A5 are D14..D19; a Nano's A6, A7 are analog only).
_UNO_DIGITAL = _pins(
    "PD0 PD1 PD2 PD3 PD4 PD5 PD6 PD7 PB0 PB1 PB2 PB3 PB4 PB5 PC0 PC1 PC2 PC3 PC4 PC5"
)
BOARDS = {MEGA: (_MEGA_DIGITAL, 54), UNO: (_UNO_DIGITAL, 14)}  # pins, D of A0
# The serial port's pins (RX0, TX0): the firmware's link.
SERIAL = {MEGA: ("PE0", "PE1"), UNO: ("PD0", "PD1")}

# Each motor's IN1..IN4 (firmware/avr/board.h, docs/firmware.md "Wiring").
COILS = {
    MEGA: tuple(f"P{port}{bit}" for port in "ACL" for bit in range(8)),
    UNO: ("PD4", "PD5", "PD6", "PD7", "PB0", "PB1", "PB2", "PB3", "PC0", "PC1", "PC2", "PC3"),
}

_PIN = re.compile(r"(?:D(?P<digital>\d{1,2})|A(?P<analog>\d{1,2})|P(?P<port>[A-L])(?P<bit>[0-7]))")
PIN_WHAT = 'an Arduino pin: its number (2 or "D2"), "A0".."A15", or the MCU\'s port and bit ("PE4")'


def canonical(raw: int | str) -> str | None:
    """``raw`` as ``"D2"``, ``"A0"`` or ``"PE4"``; ``None`` if it names no pin of any board."""
    text = f"D{raw}" if isinstance(raw, int) else raw.upper()
    match = _PIN.fullmatch(text)
    if match is None:
        return None
    if match["digital"] is not None:
        number = int(match["digital"])
        return f"D{number}" if number < len(_MEGA_DIGITAL) else None
    if match["analog"] is not None:
        number = int(match["analog"])
        return f"A{number}" if number < 16 else None
    return text if any(text in pins for pins, _ in BOARDS.values()) else None


def resolve(pin: str, mcu: str) -> str | None:
    """A canonical pin as ``"PE4"`` on the board with ``mcu``; ``None`` if it has none."""
    board = BOARDS.get(mcu)
    if board is None:
        return None
    pins, analog0 = board
    if pin.startswith("P"):
        return pin if pin in pins else None
    number = int(pin[1:]) + (analog0 if pin.startswith("A") else 0)
    return pins[number] if number < len(pins) else None


def refusal(pin: str, mcu: str) -> str | None:
    """Why a switch cannot be on ``pin`` of the board with ``mcu`` (``None``: it can)."""
    port = resolve(pin, mcu)
    name = {MEGA: "an Arduino Mega", UNO: "an Uno or Nano"}.get(mcu, mcu)
    if port is None:
        return f"{name} has no pin {pin}"
    if port in SERIAL.get(mcu, ()):
        return f"{describe(pin, mcu)} is the serial port's on {name}"
    coils = COILS.get(mcu, ())
    if port in coils:
        motor, line = divmod(coils.index(port), 4)
        return f"{describe(pin, mcu)} is motor {motor}'s IN{line + 1} on {name}"
    return None


def describe(pin: str, mcu: str = MEGA) -> str:
    """``"D2 (PE4)"``: the pin as the user wrote it and its port on the board."""
    port = resolve(pin, mcu)
    return pin if port is None or port == pin else f"{pin} ({port})"


__all__ = [
    "BOARDS",
    "COILS",
    "MEGA",
    "PIN_WHAT",
    "SERIAL",
    "UNO",
    "canonical",
    "describe",
    "refusal",
    "resolve",
]
