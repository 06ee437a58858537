"""Phases and states of a ramped motion: the exact fractions and step-time integers.

Part of ``halfstep.engine.ramp`` (which re-exports these names): a ``Phase``
of constant acceleration, its integer step-time coefficients (one
``math.isqrt`` per step), the exact-root helpers, and a motor's ``State``.
docs/ramps.md explains the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from decimal import Decimal
from fractions import Fraction

NS_PER_S = 1_000_000_000
NS2_PER_S2 = NS_PER_S * NS_PER_S

# A state's fractions past this denominator are settled onto a 2**-128 grid.
# One plan from rest makes under 2**90, a replacement of a replacement under
# 2**160 (any accel with 3 decimals, any interval): both stay exact.
SETTLE_ABOVE = 1 << 256
SETTLE_GRID = 1 << 128
# The creep's top speed is sqrt(2A) floored onto this grid (half-steps per ns).
CREEP_GRID = 10**18

ZERO = Fraction(0)


def accel_per_ns2(accel: Decimal | Fraction | int) -> Fraction:
    """``[motor.N] accel`` (half-steps per s**2, exact) in half-steps per ns**2."""
    numerator, denominator = accel.as_integer_ratio()
    value = Fraction(numerator, denominator * NS2_PER_S2)
    if value <= 0:
        raise ValueError(f"accel must be positive, got {accel}")
    return value


def rate_of(interval_ns: int) -> Fraction:
    """The instruction's rate, half-steps per ns, for a step interval."""
    if interval_ns < 1:
        raise ValueError(f"interval_ns must be at least 1, got {interval_ns}")
    return Fraction(1, interval_ns)


# ---------------------------------------------------------------- exact roots


def _floor(x: Fraction | int) -> int:
    return x.numerator // x.denominator


def _ceil(x: Fraction | int) -> int:
    return -(-x.numerator // x.denominator)


def _ceil_sqrt(y: Fraction) -> int:
    """``ceil(sqrt(y))`` for a rational ``y >= 0``, exactly."""
    root = math.isqrt(_floor(y))
    return root if root * root == y else root + 1


def _ceil_plus_sqrt(r: Fraction, s: Fraction) -> int:
    """``ceil(r + sqrt(s))`` exactly: ``-floor(-r - sqrt(s))``."""
    p, q = (-r).numerator, (-r).denominator
    return -((p - _ceil_sqrt(s * q * q)) // q)


# --------------------------------------------------------------------- phases


@dataclass(frozen=True, slots=True)
class Phase:
    """Constant acceleration ``acc`` from ``(t_start, u_start, v_start)``.

    ``t_end`` is ``None`` for a cruise without end (unit U). Positions and
    speeds are along the run's direction; the speed stays >= 0 throughout.
    """

    t_start: Fraction
    u_start: Fraction
    v_start: Fraction
    acc: Fraction
    t_end: Fraction | None
    u_end: Fraction | None
    # Integer coefficients of the step time (see _coefficients), made on the
    # first step query unless the planner gave them. Not compared.
    _k: tuple[int, ...] = field(default=(), compare=False, repr=False)

    def _integers(self) -> tuple[int, ...]:
        coefficients = self._k
        if not coefficients:
            coefficients = _coefficients(self)
            object.__setattr__(self, "_k", coefficients)  # a cache: the value is the same
        return coefficients

    @property
    def v_end(self) -> Fraction | None:
        t_end = self.t_end
        if t_end is None:
            return None
        return self.speed(t_end)

    def position(self, t: Fraction) -> Fraction:
        dt = t - self.t_start
        return self.u_start + self.v_start * dt + self.acc * dt * dt / 2

    def speed(self, t: Fraction) -> Fraction:
        return self.v_start + self.acc * (t - self.t_start)

    @property
    def cruise_interval_ns(self) -> int | None:
        """A cruise at a whole number of ns per step: that number (else ``None``)."""
        coefficients = self._integers()
        if len(coefficients) == 3 and coefficients[0] % coefficients[2] == 0:
            return coefficients[0] // coefficients[2]
        return None

    def step_ns(self, k: int) -> int:
        """``floor`` of the instant this phase reaches ``u = k``, in integers."""
        return _step_time(self._k or self._integers(), k)

    def steps_ns(self, first: int, stop: int) -> list[int]:
        """``step_ns(k)`` for ``k`` from ``first`` up to ``stop`` (excluded), in
        one loop: what a fit asks for, a step after the other (``_step_time``
        inlined: a call a step was a tenth of a 10,000-step fit)."""
        coefficients = self._k or self._integers()
        if len(coefficients) == 3:
            n1, n0, d = coefficients
            return [(n1 * k + n0) // d for k in range(first, stop)]
        p, q, a_n, b_n, d, sigma = coefficients
        isqrt = math.isqrt
        times = []
        for k in range(first, stop):
            y = a_n * k + b_n
            root = isqrt(y // d)
            if sigma < 0 and root * root * d != y:
                root += 1
            times.append((p + sigma * root) // q)
        return times


def _step_time(coefficients: tuple[int, ...], k: int) -> int:
    """A phase's step ``k`` from its integer coefficients (``_coefficients``)."""
    if len(coefficients) == 3:  # cruise: floor((n1 * k + n0) / d)
        n1, n0, d = coefficients
        return (n1 * k + n0) // d
    p, q, a_n, b_n, d, sigma = coefficients
    y = a_n * k + b_n  # d * S(k) * q**2 >= 0
    root = math.isqrt(y // d)
    if sigma < 0 and root * root * d != y:
        root += 1
    return (p + sigma * root) // q


def _absolute(coefficients: tuple[int, ...], t0: int) -> tuple[int, ...]:
    """A phase's step-time integers counted from ``t0`` made absolute (``Phase._k``)."""
    if len(coefficients) == 3:  # (n1 k + n0) // d
        n1, n0, d = coefficients
        return (n1, n0 + t0 * d, d)
    p, q, *rest = coefficients  # (p + sigma root) // q
    return (p + t0 * q, q, *rest)


def _phase(t: Fraction, u: Fraction, v: Fraction, acc: Fraction, t_end: Fraction | None) -> Phase:
    """A phase; its step-time coefficients are computed on its first step query."""
    if t_end is None:
        return Phase(t, u, v, acc, None, None)
    dt = t_end - t
    return Phase(t, u, v, acc, t_end, u + v * dt + acc * dt * dt / 2)


def _coefficients(phase: Phase) -> tuple[int, ...]:
    """The integers of ``Phase.step_ns``, from the phase's exact fractions."""
    t, u, v, acc = phase.t_start, phase.u_start, phase.v_start, phase.acc
    if acc == 0:
        # t(k) = t + (k - u) / v
        c1 = 1 / v
        c0 = t - u * c1
        d = math.lcm(c1.denominator, c0.denominator)
        return (int(c1 * d), int(c0 * d), d)
    # Vertex form: u(t) = u_v + acc/2 * (t - t_v)**2, so
    # t(k) = t_v + sigma * sqrt(2 (k - u_v) / acc), sigma the sign of acc.
    t_v = t - v / acc
    u_v = u - v * v / (2 * acc)
    p, q = t_v.numerator, t_v.denominator
    alpha = 2 * q * q / acc
    beta = -alpha * u_v
    d = math.lcm(alpha.denominator, beta.denominator)
    sigma = 1 if acc > 0 else -1
    return (p, q, int(alpha * d), int(beta * d), d, sigma)


def _int_coefficients(  # noqa: PLR0917 (the eight integers of a phase's start)
    tn: int, td: int, un: int, ud: int, vn: int, vd: int, an: int, ad: int
) -> tuple[int, ...]:
    """``ramp_phase._coefficients`` in integers: the same step times, from pairs.

    Every denominator is positive. A cruise: ``t(k) = t + (k - u) / v``. Else
    the vertex ``t_v = t - v / acc``, ``u_v = u - v**2 / (2 acc) = Nv / Dv``,
    and ``y(k) / d = 2 q**2 (k - u_v) / acc``.
    """
    if an == 0:
        n1, n0, d = ud * vd * td, tn * ud * vn - un * vd * td, ud * vn * td
        g = math.gcd(n1, n0, d)
        return (n1 // g, n0 // g, d // g)
    p, q = tn * vd * an - vn * ad * td, td * vd * an
    if q < 0:
        p, q = -p, -q
    g = math.gcd(p, q)
    p, q = p // g, q // g
    dv = 2 * ud * vd * vd * an
    nv = 2 * un * vd * vd * an - vn * vn * ad * ud
    qq = 2 * ad * q * q
    alpha, beta, d = qq * dv, -qq * nv, an * dv  # d = 2 ud vd**2 an**2 > 0
    g = math.gcd(alpha, beta, d)
    return (p, q, alpha // g, beta // g, d // g, 1 if an > 0 else -1)


# ----------------------------------------------------------------- the state


@dataclass(frozen=True, slots=True)
class State:
    """A motor's exact motion at instant ``t`` (ns: an ``int`` or a ``Fraction``).

    ``u`` is the position along ``direction`` past the last half-step made
    (between -1 and 1; 0 at rest, since a motor at rest is on a whole
    half-step), ``v`` the speed (>= 0, half-steps per ns) along ``direction``.
    """

    t: Fraction | int
    direction: int
    u: Fraction = ZERO
    v: Fraction = ZERO

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ValueError(f"direction must be 1 or -1, got {self.direction}")
        if self.v is ZERO and self.u is ZERO:  # at rest (at_rest's state): nothing to check
            return
        v = self.v.numerator
        if v < 0 or (v == 0 and self.u.numerator != 0):
            raise ValueError(f"not a motion state: u={self.u}, v={self.v}")

    @property
    def at_rest(self) -> bool:
        return self.v.numerator == 0

    def settled(self) -> State:
        """This state, its fractions settled onto a ``2**-128`` grid if they grew past ``2**256``.

        Position rounded down, speed up (so a motion stays a motion); a state
        with smaller denominators (every one a plan or two from rest makes)
        is itself.
        """
        u, v = self.u, self.v
        if u.denominator > SETTLE_ABOVE:
            u = Fraction(_floor(u * SETTLE_GRID), SETTLE_GRID)
        if v.denominator > SETTLE_ABOVE:
            v = Fraction(_ceil(v * SETTLE_GRID), SETTLE_GRID)
        if u is self.u and v is self.v:
            return self
        return State(self.t, self.direction, u, v)


def at_rest(t_ns: int | Fraction, direction: int = 1) -> State:
    """A motor at rest at ``t_ns`` (a whole ``t_ns`` stays an ``int``: it is exact).

    Made past the dataclass's checks (only the direction can be wrong):
    every plan from rest starts here, and this is a tenth of its cost.
    """
    if direction not in (1, -1):
        raise ValueError(f"direction must be 1 or -1, got {direction}")
    state: State = _NEW(State)
    _SET_T(state, t_ns)
    _SET_DIRECTION(state, direction)
    _SET_U(state, ZERO)
    _SET_V(state, ZERO)
    return state


_NEW = object.__new__
# The slots' own setters: the fastest way past frozen (State is frozen).
_SET_T: Callable[[State, object], None] = vars(State)["t"].__set__
_SET_DIRECTION: Callable[[State, object], None] = vars(State)["direction"].__set__
_SET_U: Callable[[State, object], None] = vars(State)["u"].__set__
_SET_V: Callable[[State, object], None] = vars(State)["v"].__set__
