"""``[motor.N]``: each motor's name, speed and scale, its soft limits
(``min``, ``max``, ``limits``, ``home_position``), its ramps (``accel``) and
its homing keys (``endstop``, ``home``, ``home_period``, ``home_backoff``,
``home_travel``); and ``[homing]``: ``home_order`` and ``on_start``
(docs/configuration.md).

The switch an ``endstop`` names is read for each driver in
``config/endstops.py``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from decimal import Decimal
from fractions import Fraction

from halfstep.config.table import Table
from halfstep.errors import toml_value
from halfstep.protocol.arm import (
    DEFAULT_HOME_BACKOFF,
    DEFAULT_HOME_PERIOD,
    HomeSpec,
    MotorSpec,
)
from halfstep.protocol.model import Motor

# Bounds on a motor's seconds per half-step at period 1: below a microsecond no
# software step clock keeps up; above an hour is surely a typo.
MIN_INTERVAL = Decimal("0.000001")
MAX_INTERVAL = Decimal(3600)
# More than this many half-steps per degree is no stepper we know of.
MAX_HALFSTEPS_PER_DEGREE = Decimal(1_000_000)
MAX_NAME_LENGTH = 40
_NAME = re.compile(rf"[\x21-\x7e](?:[\x20-\x7e]{{0,{MAX_NAME_LENGTH - 2}}}[\x21-\x7e])?")


MOTOR_KEYS = (
    "name",
    "interval",
    "halfsteps_per_degree",
    "driver",
    "min",
    "max",
    "limits",
    "home_position",
    "accel",
    "endstop",
    "home",
    "home_period",
    "home_backoff",
    "home_travel",
    "endstop_pull",
    "endstop_active",
    "endstop_debounce_us",
)
# Half-steps per second squared an accel may be: a million times what a
# 28BYJ-48 takes; above it is surely a typo (and 0 means no ramps).
MAX_ACCEL = Decimal(1_000_000_000)
# The keys that need an endstop: without one, a motor has nothing to home on.
_HOMING_KEYS = ("home", "home_period", "home_backoff", "home_travel")
ENDSTOP_GPIO_KEYS = ("endstop_pull", "endstop_active", "endstop_debounce_us")
HOMING_TABLE_KEYS = ("home_order", "on_start")
# The slowest seek a configuration may ask: a period of 1000 is a half-step a
# second on the default motor.
MAX_HOME_PERIOD = 1000
# Positions (half-steps) a soft limit or home position may be: far beyond any arm.
MAX_POSITION = 10**12


@dataclass(frozen=True, slots=True)
class HomingSettings:
    """``[homing]`` besides ``home_order`` (which the arm holds): ``on_start``
    makes ``serve`` home every motor with a switch once it listens."""

    on_start: bool = False


def read_motor(table: Table, default: MotorSpec) -> MotorSpec:
    # Names appear inside reply lines (error messages): printable ASCII only,
    # so a name can never break the one-line-per-reply rule.
    name = table.text(
        "name",
        default.name,
        what=f"1 to {MAX_NAME_LENGTH} printable ASCII characters with no space at either end",
        pattern=_NAME,
    )
    interval = default.interval
    if "interval" in table:
        seconds = table.number(
            "interval", 0, low=MIN_INTERVAL, high=MAX_INTERVAL, unit="seconds per half-step"
        )
        interval = Fraction(seconds)
    scale = default.halfsteps_per_degree
    if "halfsteps_per_degree" in table:
        halfsteps = table.number(
            "halfsteps_per_degree",
            0,
            low=0,
            high=MAX_HALFSTEPS_PER_DEGREE,
            unit="half-steps per degree (0: no degree scale)",
        )
        scale = Fraction(halfsteps)
    unit = "half-steps (a position)"
    low = table.integer("min", 0, low=-MAX_POSITION, high=MAX_POSITION, unit=unit)
    high = table.integer("max", 0, low=-MAX_POSITION, high=MAX_POSITION, unit=unit)
    lowest = low if "min" in table else None
    highest = high if "max" in table else None
    if lowest is not None and highest is not None and lowest > highest:
        raise table.error("min", f"must not be above max ({highest}), got {lowest}")
    limits = table.one_of("limits", ("homed", "always"), "homed")
    home = table.integer("home_position", 0, low=-MAX_POSITION, high=MAX_POSITION, unit=unit)
    if (lowest is not None and home < lowest) or (highest is not None and home > highest):
        given = "" if "home_position" in table else " (the default)"
        raise table.error(
            "home_position", f"must be within min and max (HOME HERE sets it), got {home}{given}"
        )
    accel = table.number(
        "accel", 0, low=0, high=MAX_ACCEL, unit="half-steps per second squared (0: no ramps)"
    )
    ramp = Fraction(accel) if accel > 0 else None
    spec = _home_spec(table, lowest, highest)
    return MotorSpec(name, interval, scale, lowest, highest, limits == "always", home, ramp, spec)


def _home_spec(table: Table, lowest: int | None, highest: int | None) -> HomeSpec | None:
    """``endstop``, ``home``, ``home_period``, ``home_backoff``, ``home_travel``."""
    if "endstop" not in table:
        for key in (*_HOMING_KEYS, *ENDSTOP_GPIO_KEYS):
            if key in table:
                raise table.error(key, "needs an endstop (the switch to home on) in this table")
        return None
    raw = table.raw("endstop")
    if isinstance(raw, bool) or not isinstance(raw, int | str) or raw == "":
        raise table.error(
            "endstop",
            "must be the switch: for the sim robot its position (a whole number of "
            'half-steps), for gpio its input line (an offset or a name such as "GPIO17"), '
            f'for klipper its MCU pin (such as "^!PE4"), for avr the board\'s pin (such as "D2"), '
            f"got {toml_value(raw)}",
        )
    table.require("home", 'the direction to seek the switch: "L" or "R"')
    direction = -1 if table.one_of("home", ("L", "R"), "L") == "L" else 1
    period = table.number(
        "home_period", DEFAULT_HOME_PERIOD, low=1, high=MAX_HOME_PERIOD, unit="periods"
    )
    backoff = table.integer(
        "home_backoff", DEFAULT_HOME_BACKOFF, low=1, high=1_000_000, unit="half-steps"
    )
    travel: int | None = None
    if lowest is not None and highest is not None:
        travel = highest - lowest + backoff  # the whole range, and a margin
    if "home_travel" in table:
        travel = table.integer("home_travel", 0, low=1, high=MAX_POSITION, unit="half-steps")
    return HomeSpec(direction, period, backoff, travel)


def read_home_order(table: Table, specs: list[MotorSpec]) -> tuple[tuple[Motor, ...], ...]:
    """``[homing] home_order``: groups of motor numbers, each motor with a switch once."""
    if "home_order" not in table:
        return ()
    what = "a list of groups of motor numbers, such as [[1, 2], [0], [3, 4, 5]]"
    groups = table.array("home_order", (), what=what)
    seen: list[Motor] = []
    order: list[tuple[Motor, ...]] = []
    for group in groups:
        if not isinstance(group, list) or not group:
            raise table.error("home_order", f"must be {what}, got {toml_value(group)} in it")
        motors: list[Motor] = []
        for number in group:
            if isinstance(number, bool) or not isinstance(number, int) or not 0 <= number <= 5:
                raise table.error(
                    "home_order", f"motors are 0 to 5, got {toml_value(number)} in it"
                )
            motor = Motor(number)
            if motor in seen:
                raise table.error("home_order", f"names motor {number} twice")
            if specs[motor].home is None:
                raise table.error(
                    "home_order", f"names motor {number}, which has no endstop to home on"
                )
            seen.append(motor)
            motors.append(motor)
        order.append(tuple(motors))
    missing = [m for m, spec in enumerate(specs) if spec.home is not None and Motor(m) not in seen]
    if missing:
        raise table.error(
            "home_order",
            f"leaves out motor {missing[0]}, which has an endstop: name every such motor once",
        )
    return tuple(order)
