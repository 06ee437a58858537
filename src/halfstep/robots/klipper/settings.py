"""The Klipper robot's configuration: ``[klipper]`` and ``[klipper.motor.N]`` (docs/klipper.md).

Plain data, checked here so every mistake is found at start-up with the
file, the key and the reason. Pins are the MCU's own names (``"PF0"`` on an
STM32 or an Arduino Mega's ``"PF0"``, ``"gpio17"`` on an RP2040,
``"gpiochip0/gpio17"`` on Klipper's Linux MCU); they are checked against the
MCU's data dictionary when the port is opened.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from decimal import Decimal
from typing import Any

from halfstep.errors import ConfigError
from halfstep.protocol.model import Motor

_KEYS = (
    "serial",
    "baud",
    "lead_ms",
    "queue_ms",
    "deadman_ms",
    "max_error_us",
    "max_step_rate",
    "connect_timeout_s",
    "motor",
)
_MOTOR_KEYS = (
    "step_pin",
    "dir_pin",
    "enable_pin",
    "invert_step",
    "invert_dir",
    "invert_enable",
    "step_pulse_us",
)

DEFAULT_BAUD = 250_000
# Steps are queued on the MCU this far ahead: what a host stall may last
# before the motors run out of steps (stalls of 5-120 ms were seen on a
# loaded VM). The move queue bounds it too (see docs/klipper.md).
DEFAULT_QUEUE_MS = 250
# The dead man's switch: with the host silent this long, the MCU stops every
# motor by itself. Above the queue, so a stall the queue covers never trips it.
DEFAULT_DEADMAN_MS = 500
# Each step lands within this of its exact time (or one tick, if more).
DEFAULT_MAX_ERROR_US = Decimal(1)
DEFAULT_MAX_STEP_RATE = 40_000
# The driver's lead (docs/klipper.md, "Lead time"): a cut reaches the MCU
# before the tick it names; lower it for snappier cancels on an idle machine.
DEFAULT_LEAD_MS = 5
DEFAULT_STEP_PULSE_US = Decimal(2)


@dataclass(frozen=True, slots=True)
class KlipperMotor:
    """One STEP/DIR driver on the MCU."""

    step_pin: str
    dir_pin: str
    enable_pin: str | None = None
    invert_step: bool = False
    invert_dir: bool = False
    invert_enable: bool = True  # A4988/DRV8825/TMC ENABLE is active low
    step_pulse_ns: int = 2000

    def pins(self) -> tuple[str, ...]:
        pins = (self.step_pin, self.dir_pin)
        return pins if self.enable_pin is None else (*pins, self.enable_pin)


@dataclass(frozen=True, slots=True)
class KlipperSettings:
    """``[klipper]``: the port, the timing and the motors wired to the MCU."""

    serial: str
    baud: int = DEFAULT_BAUD
    motors: tuple[tuple[Motor, KlipperMotor], ...] = ()
    queue_ns: int = DEFAULT_QUEUE_MS * 1_000_000
    deadman_ns: int = DEFAULT_DEADMAN_MS * 1_000_000
    max_error_ns: int = int(DEFAULT_MAX_ERROR_US * 1000)
    max_step_rate: int = DEFAULT_MAX_STEP_RATE
    connect_timeout_ns: int = 10_000_000_000
    lead_ns: int = DEFAULT_LEAD_MS * 1_000_000

    def motor(self, motor: Motor) -> KlipperMotor | None:
        for number, settings in self.motors:
            if number is motor:
                return settings
        return None


def _bool(table: Mapping[str, Any], key: str, default: bool, where: str) -> bool:
    value = table.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(f"{where}.{key}: must be true or false, got {value!r}")
    return value


def _pin(table: Mapping[str, Any], key: str, where: str, *, required: bool) -> str | None:
    if key not in table:
        if required:
            raise ConfigError(f'{where}.{key}: missing (the MCU\'s pin name, e.g. "PF0")')
        return None
    value = table[key]
    if not isinstance(value, str) or not value or value != value.strip():
        raise ConfigError(f'{where}.{key}: must be the MCU\'s pin name, e.g. "PF0", got {value!r}')
    return value


def _number(
    table: Mapping[str, Any], key: str, default: Decimal, where: str, *, low: Decimal, high: Decimal
) -> Decimal:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | Decimal):
        raise ConfigError(f"{where}.{key}: must be a number, got {value!r}")
    number = Decimal(value)
    if not low <= number <= high:
        raise ConfigError(f"{where}.{key}: must be between {low} and {high}, got {value}")
    return number


def _motor(value: object, where: str) -> KlipperMotor:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: must be a table")
    for key in value:
        if key not in _MOTOR_KEYS:
            raise ConfigError(
                f"{where}.{key}: unknown key; known keys are {', '.join(_MOTOR_KEYS)}"
            )
    step = _pin(value, "step_pin", where, required=True)
    direction = _pin(value, "dir_pin", where, required=True)
    assert step is not None and direction is not None
    enable = _pin(value, "enable_pin", where, required=False)
    pulse = _number(
        value, "step_pulse_us", DEFAULT_STEP_PULSE_US, where, low=Decimal(0), high=Decimal(100)
    )
    motor = KlipperMotor(
        step,
        direction,
        enable,
        _bool(value, "invert_step", False, where),
        _bool(value, "invert_dir", False, where),
        _bool(value, "invert_enable", True, where),
        int(pulse * 1000),
    )
    if len(set(motor.pins())) != len(motor.pins()):
        raise ConfigError(f"{where}: a pin is used twice ({', '.join(motor.pins())})")
    return motor


def parse_klipper(value: object, source: str, *, required: bool) -> KlipperSettings | None:
    """Check ``[klipper]``; ``None`` when absent and not required."""
    where = f"{source}: klipper"
    if value is None:
        if required:
            raise ConfigError(
                f'{where}: robot = "klipper" needs a [klipper] table with serial = "/dev/..." '
                "and a [klipper.motor.N] table for each motor wired (docs/klipper.md)"
            )
        return None
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: must be a table")
    for key in value:
        if key not in _KEYS:
            raise ConfigError(f"{where}.{key}: unknown key; known keys are {', '.join(_KEYS)}")
    serial = value.get("serial")
    if not isinstance(serial, str) or not serial:
        raise ConfigError(
            f"{where}.serial: missing or not a path: the MCU's serial port, "
            'e.g. "/dev/serial/by-id/usb-Klipper_stm32f446xx_..."'
        )
    baud = value.get("baud", DEFAULT_BAUD)
    if isinstance(baud, bool) or not isinstance(baud, int) or not 1200 <= baud <= 10_000_000:
        raise ConfigError(
            f"{where}.baud: must be a whole number from 1200 to 10000000, got {baud!r}"
        )
    queue_ms = _number(
        value, "queue_ms", Decimal(DEFAULT_QUEUE_MS), where, low=Decimal(20), high=Decimal(5000)
    )
    deadman_ms = _number(
        value,
        "deadman_ms",
        Decimal(DEFAULT_DEADMAN_MS),
        where,
        low=Decimal(20),
        high=Decimal(60000),
    )
    if deadman_ms < queue_ms:
        raise ConfigError(
            f"{where}.deadman_ms: must be at least queue_ms ({queue_ms}), got {deadman_ms}: "
            "the MCU would stop the motors during a stall the queue covers"
        )
    error_us = _number(
        value, "max_error_us", DEFAULT_MAX_ERROR_US, where, low=Decimal(0), high=Decimal(1000)
    )
    rate = value.get("max_step_rate", DEFAULT_MAX_STEP_RATE)
    if isinstance(rate, bool) or not isinstance(rate, int) or not 1 <= rate <= 10_000_000:
        raise ConfigError(f"{where}.max_step_rate: must be a whole number from 1 to 10000000")
    lead_ms = _number(
        value, "lead_ms", Decimal(DEFAULT_LEAD_MS), where, low=Decimal(1), high=Decimal(1000)
    )
    timeout = _number(
        value, "connect_timeout_s", Decimal(10), where, low=Decimal("0.1"), high=Decimal(600)
    )
    motors_table = value.get("motor", {})
    if not isinstance(motors_table, dict):
        raise ConfigError(f"{where}.motor: must be a table of [klipper.motor.N] tables")
    motors: list[tuple[Motor, KlipperMotor]] = []
    used: dict[str, str] = {}
    for key in sorted(motors_table):
        if key not in {m.char for m in Motor}:
            raise ConfigError(f"{where}.motor.{key}: no such motor; motors are 0 to 5")
        motor = _motor(motors_table[key], f"{where}.motor.{key}")
        for pin in motor.pins():
            if pin in used:
                raise ConfigError(
                    f"{where}.motor.{key}: pin {pin!r} is already used by motor {used[pin]}"
                )
            used[pin] = key
        motors.append((Motor(int(key)), motor))
    return KlipperSettings(
        serial,
        baud,
        tuple(motors),
        int(queue_ms * 1_000_000),
        int(deadman_ms * 1_000_000),
        int(error_us * 1000),
        rate,
        int(timeout * 1_000_000_000),
        int(lead_ms * 1_000_000),
    )


__all__ = ["KlipperMotor", "KlipperSettings", "parse_klipper"]
