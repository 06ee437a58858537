"""What the language needs to know about the arm, and the unit arithmetic.

Whether ``D`` is allowed for a motor, and whether a value is too large to
represent, depend on the configured motors (docs/protocol.md, sections 2-3 and
6). The parser checks both with columns; the engine turns the same quantities
into steps and nanoseconds with the same functions, so the two never disagree.

All arithmetic here is exact (``Fraction``); rounding is Python's ``round``,
half to even.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from decimal import Decimal
from fractions import Fraction

from halfstep.protocol.model import Motor

NS_PER_S = 1_000_000_000

# Every duration and step count must fit a signed 64-bit count of nanoseconds
# (about 292 years), so frontends in any language can hold the numbers we use.
MAX_NS = 2**63 - 1

DEFAULT_INTERVAL = Decimal("0.001")  # s per half-step at period 1 (28BYJ-48)
DEFAULT_HALFSTEPS_PER_DEGREE = Fraction(4096, 360)  # 28BYJ-48, half-step mode

_DEFAULT_NAMES = ("base", "shoulder", "elbow", "wrist", "hand", "plier")


# Homing on a switch, when [motor.N] says nothing else (docs/configuration.md 2.3).
DEFAULT_HOME_PERIOD = Decimal(2)  # the seek at half the motor's full speed
DEFAULT_HOME_BACKOFF = 100  # half-steps back off the switch before the second touch


@dataclass(frozen=True, slots=True)
class HomeSpec:
    """How a motor homes on its switch (decisions.md 9): toward ``direction``
    (-1: L, +1: R) at ``period``, then ``backoff`` half-steps back and a
    second touch at twice the period; the seek fails past ``travel``
    half-steps (``None``: it goes on until the switch or a stop)."""

    direction: int
    period: Decimal = DEFAULT_HOME_PERIOD
    backoff: int = DEFAULT_HOME_BACKOFF
    travel: int | None = None

    @property
    def touch_period(self) -> Decimal:
        """The second, slower touch: half the seek's speed."""
        return self.period * 2

    @property
    def touch_travel(self) -> int:
        """The most half-steps the second touch goes: twice the back-off."""
        return 2 * self.backoff


@dataclass(frozen=True, slots=True)
class MotorSpec:
    """One motor as the language sees it.

    ``interval`` is seconds per half-step at period 1. ``halfsteps_per_degree``
    of 0 means the motor has no degree scale, so unit ``D`` is an error for it.
    ``min`` and ``max`` are its soft limits, positions in half-steps (``None``:
    none); they hold once the motor is homed, or always with
    ``limits_always``. ``home_position`` is the position ``HOME HERE`` gives
    it (decisions.md 9, engine/limits.py), and homing gives it at the
    switch. ``accel`` is its acceleration in half-steps per second squared
    (``None``: no ramps, every move at its constant rate; decisions.md 8,
    engine/ramping.py); ``home`` says how it homes on a switch (``None``: it
    has none).
    """

    name: str
    interval: Fraction
    halfsteps_per_degree: Fraction
    min: int | None = None
    max: int | None = None
    limits_always: bool = False
    home_position: int = 0
    accel: Fraction | None = None
    home: HomeSpec | None = None
    interval_ns_exact: Fraction = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "interval_ns_exact", self.interval * NS_PER_S)

    @property
    def has_limits(self) -> bool:
        return self.min is not None or self.max is not None

    @property
    def ramped(self) -> bool:
        return self.accel is not None

    @property
    def has_degrees(self) -> bool:
        return self.halfsteps_per_degree != 0

    def interval_ns(self, period: Decimal | Fraction) -> int:
        """``round(interval * period * 1e9)``: the step interval at ``period``."""
        exact = self.interval_ns_exact
        numerator, denominator = period.as_integer_ratio()
        return round_ratio(exact.numerator * numerator, exact.denominator * denominator)


def default_motor(motor: Motor) -> MotorSpec:
    scale = Fraction(0) if motor is Motor.PLIER else DEFAULT_HALFSTEPS_PER_DEGREE
    return MotorSpec(_DEFAULT_NAMES[motor], Fraction(DEFAULT_INTERVAL), scale)


@dataclass(frozen=True, slots=True)
class ArmSpec:
    """The six motors, indexed by ``Motor``.

    ``home_order`` is the groups homing goes through, in order, each group's
    motors at once (``[homing] home_order``); empty: each motor with a switch
    on its own, by number (``homing_groups``).
    """

    motors: tuple[MotorSpec, ...] = tuple(default_motor(m) for m in Motor)
    home_order: tuple[tuple[Motor, ...], ...] = ()

    def __post_init__(self) -> None:
        if len(self.motors) != len(Motor):
            raise ValueError(f"an arm has {len(Motor)} motors, got {len(self.motors)}")

    @property
    def switches(self) -> tuple[Motor, ...]:
        """The motors that have a switch to home on, by number."""
        return tuple(Motor(i) for i, spec in enumerate(self.motors) if spec.home is not None)

    def homing_groups(self, motors: tuple[Motor, ...] | None = None) -> list[tuple[Motor, ...]]:
        """The groups that home ``motors`` (``None``: every one with a switch), in order."""
        order = self.home_order or tuple((m,) for m in self.switches)
        wanted = set(self.switches if motors is None else motors)
        groups = [tuple(m for m in group if m in wanted) for group in order]
        return [group for group in groups if group]

    def __getitem__(self, motor: Motor) -> MotorSpec:
        return self.motors[motor]


DEFAULT_ARM = ArmSpec()


def seconds_to_ns(seconds: Decimal | Fraction) -> int:
    """Seconds to whole nanoseconds, rounded half to even."""
    numerator, denominator = seconds.as_integer_ratio()
    return round_ratio(numerator * NS_PER_S, denominator)


def round_ratio(numerator: int, denominator: int) -> int:
    """``round(Fraction(numerator, denominator))`` (half to even); ``denominator > 0``.

    The same exact result in plain integers: building a ``Fraction`` costs more
    than everything else the engine does to start an instruction.
    """
    quotient, remainder = divmod(numerator, denominator)
    twice = 2 * remainder
    if twice > denominator or (twice == denominator and quotient & 1):
        quotient += 1
    return quotient


def format_seconds(t_ns: int, decimals: int = 6) -> str:
    """``t_ns`` as seconds with ``decimals`` places, truncated (never rounded up)."""
    if decimals == 6 and t_ns >= 0:  # every reply line of simulate: the short way
        whole, frac = divmod(t_ns, NS_PER_S)
        return f"{whole}.{frac // 1000:06d}"
    sign = "-" if t_ns < 0 else ""
    whole, frac = divmod(abs(t_ns), NS_PER_S)
    if decimals == 0:
        return f"{sign}{whole}"
    frac_text = f"{frac:09d}"[:decimals].ljust(decimals, "0")
    return f"{sign}{whole}.{frac_text}"
